"""BROAD reader: content sniffing, lossless IMU/reference, mag normalisation, movement intervals, time base."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from converters import broad
from converters.registry import ConvertOptions, read_head
from converters.runs import RunTracker
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.errors import ParameterError, UserError

DATA = Path(__file__).parent / "data" / "broad"
TRIAL = DATA / "02_undisturbed_slow_rotation_B.hdf5"
FS = 2000.0 / 7.0  # 285.714... Hz, the attribute's value


def _convert(path: Path, tmp_path: Path, **opts) -> Path:
    rec = broad.BroadConverter().convert([path], ConvertOptions(**opts))
    out = tmp_path / "trial.mcap"
    with ArchiveWriter(out, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    return out


def _raw() -> dict[str, np.ndarray]:
    with h5py.File(TRIAL, "r") as f:
        return {k: f[k][()] for k in f} | {"fs": float(f.attrs["sampling_rate"])}


def test_sniff_recognises_broad_by_content(tmp_path: Path) -> None:
    conv = broad.BroadConverter()
    renamed = tmp_path / "trial.bin"  # the extension must not matter
    shutil.copy(TRIAL, renamed)
    assert conv.sniff(renamed, read_head(renamed))
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f["imu_acc"] = np.zeros((3, 3))
    assert not conv.sniff(other, read_head(other))
    text = tmp_path / "text.hdf5"
    text.write_text("PacketCounter\tAcc_X\n")
    assert not conv.sniff(text, read_head(text))


def test_imu_and_reference_are_lossless_and_mag_is_normalised(tmp_path: Path) -> None:
    raw = _raw()
    assert raw["fs"] == pytest.approx(FS, rel=1e-12)
    with Archive(_convert(TRIAL, tmp_path)) as a:
        imu = a.read_imu("imu")
        ref = a.read_orientation("imu", "reference")
        s = a.sensor("imu")
    n = raw["imu_acc"].shape[0]
    assert len(imu) == n == len(ref)
    np.testing.assert_array_equal(imu.acc, raw["imu_acc"])
    np.testing.assert_array_equal(imu.gyr, raw["imu_gyr"])
    scale = s.extra["mag_scale"]
    assert s.extra["mag_unit"] == "uT"
    assert scale == pytest.approx(float(np.median(np.linalg.norm(raw["imu_mag"], axis=1))), rel=1e-15)
    assert 40.0 < scale < 50.0  # |m| ~ 44 uT in Berlin
    np.testing.assert_allclose(imu.mag * scale, raw["imu_mag"], rtol=1e-15, atol=0)
    assert np.median(np.linalg.norm(imu.mag, axis=1)) == pytest.approx(1.0, abs=1e-12)
    missing = np.isnan(raw["opt_quat"]).any(axis=1)
    assert missing.any()  # the crop keeps an occlusion (about 4.3-4.4 s into the trial)
    np.testing.assert_array_equal(np.isnan(ref.q).any(axis=1), missing)
    # the reference orientation is stored at archive v2's orientation quantum 1e-7 (within 5e-8 per component)
    np.testing.assert_allclose(ref.q[~missing], raw["opt_quat"][~missing], rtol=0, atol=5e-8)


def test_time_base_fallback_and_start(tmp_path: Path) -> None:
    with Archive(_convert(TRIAL, tmp_path)) as a:
        t = a.read_imu("imu").t_ns
        assert a.info.clock_source == "fallback:broad-publication"
        assert a.info.start_ns == broad.FALLBACK_START_NS == 1_625_097_600 * 10**9  # 2021-07-01T00:00:00Z
    i = np.arange(t.size)
    # 1e9 / (2000/7) = 3.5e6 ns exactly: every sample on a 3.5 ms grid
    np.testing.assert_array_equal(t - t[0], i * 3_500_000)
    start = 1_700_000_000 * 10**9
    out2 = tmp_path / "b"
    out2.mkdir()
    with Archive(_convert(TRIAL, out2, start_ns=start)) as a:
        assert a.read_imu("imu").t_ns[0] == start
        assert a.info.clock_source == "--start"
    with pytest.raises(ParameterError, match="before 2000") as e:
        broad.BroadConverter().convert([TRIAL], ConvertOptions(start_ns=10**9))
    assert e.value.parameter == "start_ns"


def test_movement_track_and_trial_description(tmp_path: Path) -> None:
    raw = _raw()
    with Archive(_convert(TRIAL, tmp_path)) as a:
        ev = list(a.iter_events("movement"))
        t = a.read_imu("imu").t_ns
        info = a.info
    starts = np.concatenate([e.start_ns for e in ev])
    ends = np.concatenate([e.end_ns for e in ev])
    mov = raw["movement"]
    # The crop (4-44 s of the trial) has rest, then movement from 40.07 s of the trial to its end.
    first = int(np.argmax(mov))
    assert first > 0 and mov[first:].all() and not mov[:first].any()
    assert starts.tolist() == [t[first]]
    assert ends.tolist() == [t[-1] + 3_500_000]
    inside = (t[:, None] >= starts) & (t[:, None] < ends)
    np.testing.assert_array_equal(inside.any(axis=1), mov)
    trials = json.loads((DATA / "trials.json").read_text())["trials"]
    assert info.extra["trial_description"] == trials["02_undisturbed_slow_rotation_B"]
    assert "slow rotation" in info.extra["trial_description"]["description"]


def test_refuses_several_files_and_non_broad(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="one trial file per archive"):
        broad.BroadConverter().convert([TRIAL, TRIAL], ConvertOptions())
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f["imu_acc"] = np.zeros((3, 3))
    with pytest.raises(UserError, match="missing imu_gyr"):
        broad.BroadConverter().convert([bad], ConvertOptions())


def _runs(mask: list[bool]) -> list[tuple[int, int]]:
    """(first, last) index of each run of True, by grouping (independent of the converter's edge logic)."""
    out, i = [], 0
    for val, grp in itertools.groupby(mask):
        k = len(list(grp))
        if val:
            out.append((i, i + k - 1))
        i += k
    return out


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=60), st.integers(1, 7))
def test_intervals_streamed_in_blocks_equal_runs(mask: list[bool], per: int) -> None:
    """The movement track: [first true sample, last true sample + one period), however the blocks are cut."""
    t = np.arange(len(mask), dtype=np.int64) * 10 + 1000
    t[len(mask) // 2:] += 3  # an irregular step: the end follows the last true sample, not the next sample
    m = np.array(mask, dtype=np.int64)
    runs = RunTracker(0, 10, ends_after_last=True)
    starts, ends = [], []
    for i0 in range(0, len(mask), per):
        s, e, _ = runs.feed(m[i0:i0 + per], t[i0:i0 + per])
        starts += s.tolist()
        ends += e.tolist()
    s, e, _ = runs.finish()
    starts += s.tolist()
    ends += e.tolist()
    assert list(zip(starts, ends, strict=True)) == [(int(t[a]), int(t[b]) + 10) for a, b in _runs(mask)]


def test_convert_cli_recognises_broad_without_format(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from toolkit.cli.main import app

    out = tmp_path / "t.mcap"
    res = CliRunner().invoke(app, ["convert", str(TRIAL), "-o", str(out)])
    assert res.exit_code == 0, res.output
    with Archive(out) as a:
        assert a.info.converter == "broad"
        assert a.orientation_sources("imu") == ["reference"]
        assert len(list(a.iter_events("movement"))) >= 1
