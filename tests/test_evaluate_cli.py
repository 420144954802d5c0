"""Archive evaluation and ``gyrofree evaluate``: the streamed measures equal a direct computation on arrays."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from converters import broad
from converters.registry import ConvertOptions
from toolkit.archive.quantum import Quantum
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.cli.main import app
from toolkit.estimators.gyrofree_zerophase import estimate_array
from toolkit.estimators.seed import Seed
from toolkit.metrics.evaluate import evaluate_archive
from toolkit.metrics.orientation_error import error_angles
from toolkit.model import OrientationBlock
from toolkit.processing import process
from toolkit.streams import paired_orientations

TRIAL = Path(__file__).parent / "data" / "broad" / "02_undisturbed_slow_rotation_B.hdf5"


@pytest.fixture(scope="module")
def processed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("eval")
    rec = broad.BroadConverter().convert([TRIAL], ConvertOptions())
    raw = d / "trial.mcap"
    with ArchiveWriter(raw, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    out = d / "processed.mcap"
    # estimates lossless (not process's 1e-7), so the streamed measures can equal the direct ones to 1e-9
    process(raw, out, [("seed", {}), ("zerophase", {})], quantum=Quantum())
    return out


def _direct() -> dict[str, tuple[float, float, float, float]]:
    """RMSEs and mean deviation computed straight from the HDF5 arrays (no archive, no streaming)."""
    with h5py.File(TRIAL, "r") as f:
        acc, mag, ref, mov = f["imu_acc"][()], f["imu_mag"][()], f["opt_quat"][()], f["movement"][()]
        fs = float(f.attrs["sampling_rate"])
    mag = mag / np.median(np.linalg.norm(mag, axis=1))
    ok = mov & np.all(np.isfinite(ref), axis=1)
    out = {}
    for name, q in (("seed", Seed(fs).update(None, acc, mag, None)), ("zerophase", estimate_array(acc, mag, fs))):
        t, h, i = (np.degrees(x) for x in error_angles(q[ok], ref[ok]))
        out[name] = (float(np.sqrt(np.mean(t ** 2))), float(np.sqrt(np.mean(h ** 2))),
                     float(np.sqrt(np.mean(i ** 2))), float(np.mean(t)))
    return out


def test_archive_evaluation_equals_direct_computation(processed: Path) -> None:
    with Archive(processed) as a:
        ev = evaluate_archive(a)
    assert ev.movement_mask and ev.estimates == ["seed", "zerophase"]
    with h5py.File(TRIAL, "r") as f:
        n_scored = int(np.sum(f["movement"][()] & np.all(np.isfinite(f["opt_quat"][()]), axis=1)))
    direct = _direct()
    for name, (tot, head, incl, dev) in direct.items():
        r = ev.sensors["imu"][name]
        assert r["scored"] == n_scored
        assert r["total_rmse_deg"] == pytest.approx(tot, rel=1e-9)
        assert r["heading_rmse_deg"] == pytest.approx(head, rel=1e-9)
        assert r["inclination_rmse_deg"] == pytest.approx(incl, rel=1e-9)
        assert r["deviation_mean_deg"] == pytest.approx(dev, rel=1e-9)
        assert ev.overall[name]["total_rmse_deg"] == pytest.approx(tot, rel=1e-9)
    # The seed's trailing window (29 samples) lags by about 14 samples (13 on the 4 s of movement of this
    # crop, 17 on the whole trial); zerophase is zero-phase: its delay is the sensor-vs-optical offset.
    assert ev.sensors["imu"]["seed"]["delay_samples"] - ev.sensors["imu"]["zerophase"]["delay_samples"] >= 10
    assert abs(ev.sensors["imu"]["zerophase"]["delay_ms"]) < 20.0
    assert direct["zerophase"][0] < direct["seed"][0]


def test_cli_writes_table_json_and_plot(processed: Path, tmp_path: Path) -> None:
    js, png = tmp_path / "r.json", tmp_path / "r.png"
    res = CliRunner().invoke(app, ["evaluate", str(processed), "--estimate", "seed", "--json", str(js),
                                   "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert "seed" in res.stdout and "RMSE" in res.stdout
    data = json.loads(js.read_text())
    assert data["estimates"] == ["seed"]
    assert data["sensors"]["imu"]["seed"]["total_rmse_deg"] == pytest.approx(_direct()["seed"][0], rel=1e-9)
    assert len(data["timelines"]["imu"]["seed"]["t_s"]) > 100
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.parametrize(("args", "message"), [
    (["--estimate", "vqf"], "no orientation/vqf channel"),
    (["--reference", "optical"], "no orientation/optical channel"),
    (["--plot", "x.pdf"], "expected a .png"),
])
def test_cli_refuses_clearly(processed: Path, args: list[str], message: str) -> None:
    res = CliRunner().invoke(app, ["evaluate", str(processed), *args])
    assert res.exit_code == 2
    assert message in res.output


def test_json_is_never_written_over_an_archive_or_another_file(processed: Path, tmp_path: Path) -> None:
    # evaluate replaces its report files without --force (docs/reliability.md), so --json must name one:
    # `--json other.mcap` replaced a recording with the JSON report, with exit status 0
    other = tmp_path / "other.mcap"
    other.write_bytes(processed.read_bytes())
    before = other.read_bytes()
    for name in (other, tmp_path / "notes.txt"):
        res = CliRunner().invoke(app, ["evaluate", str(processed), "-e", "seed", "--json", str(name)])
        assert res.exit_code == 2 and "expected a .json file name" in res.output, res.output
        assert "Traceback" not in res.output
    assert other.read_bytes() == before and not (tmp_path / "notes.txt").exists()
    res = CliRunner().invoke(app, ["evaluate", str(processed), "-e", "seed", "--json", "-", "--quiet"])
    assert res.exit_code == 0 and json.loads(res.stdout)["estimates"] == ["seed"]


def _blocks(t: np.ndarray, q: np.ndarray, cuts: list[int], source: str) -> list[OrientationBlock]:
    edges = sorted({0, t.size, *[c % (t.size + 1) for c in cuts]})
    return [OrientationBlock("s", source, t[a:b], q[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)
            if b > a]


@settings(max_examples=80, deadline=None)
@given(st.sets(st.integers(0, 200), min_size=1, max_size=120), st.sets(st.integers(0, 200), max_size=120),
       st.lists(st.integers(0, 300), max_size=8), st.lists(st.integers(0, 300), max_size=8))
def test_pairing_streams_equals_intersection(ta: set[int], tb: set[int], ca: list[int], cb: list[int]) -> None:
    a = np.array(sorted(ta), dtype=np.int64)
    b = np.array(sorted(tb), dtype=np.int64)
    qa = np.stack([a, a + 1, a + 2, a + 3], axis=1).astype(float)
    qb = -np.stack([b, b + 1, b + 2, b + 3], axis=1).astype(float)
    got = list(paired_orientations(_blocks(a, qa, ca, "e"), _blocks(b, qb, cb, "r"), rows=7))
    t = np.concatenate([g[0] for g in got]) if got else np.empty(0, np.int64)
    np.testing.assert_array_equal(t, np.intersect1d(a, b))
    if got:
        np.testing.assert_array_equal(np.concatenate([g[1] for g in got])[:, 0], t)
        np.testing.assert_array_equal(np.concatenate([g[2] for g in got])[:, 0], -t)


def test_estimate_on_other_timestamps_is_refused(tmp_path: Path) -> None:
    from toolkit.errors import UserError
    from toolkit.model import RecordingInfo, SensorInfo

    t = 1_700_000_000 * 10**9 + np.arange(200, dtype=np.int64) * 10_000_000
    q = np.tile([1.0, 0.0, 0.0, 0.0], (200, 1))
    path = tmp_path / "shifted.mcap"
    with ArchiveWriter(path, RecordingInfo(start_ns=int(t[0])), [SensorInfo("s", orientation_sources=("reference",))],
                       transform_rate_hz=0) as w:
        w.write(OrientationBlock("s", "reference", t, q))
        w.write(OrientationBlock("s", "est", t + 5_000_000, q))  # half a period later: never the same time
    with Archive(path) as a, pytest.raises(UserError, match="no estimate sample has a reference sample"):
        evaluate_archive(a)
