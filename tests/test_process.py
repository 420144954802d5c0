"""``gyrofree process`` / :func:`toolkit.processing.process` on a small archive built from real data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.estimators_data import xsens_trial
from helpers.small_archive import T0, N
from helpers.stored_estimates import assert_stored_at
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.cli.main import app
from toolkit.estimators.base import Estimator
from toolkit.estimators.seed import Seed
from toolkit.estimators.triad import acc_mag_quaternion
from toolkit.estimators.vqf_ref import Vqf
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo, split_rows
from toolkit.processing import process


def test_defaults_add_seed_and_vqf_and_copy_everything(small_archive: tuple[Path, dict], tmp_path: Path) -> None:
    src, d = small_archive
    out = tmp_path / "out.mcap"
    rep = process(src, out)
    made = {(c.sensor, c.estimator) for c in rep.channels}
    assert {("A", "seed"), ("A", "vqf"), ("B", "vqf")} <= made
    assert ("B", "seed") not in made and any(s.startswith("seed on B") for s in rep.skipped)
    with Archive(out) as a, Archive(src) as b:
        # superset: every input block is there, unchanged
        for s in ("A", "B"):
            x, y = a.read_imu(s), b.read_imu(s)
            np.testing.assert_array_equal(x.t_ns, y.t_ns)
            np.testing.assert_array_equal(x.acc, y.acc)
        np.testing.assert_array_equal(a.read_orientation("A", "reference").q, d["q_ref"])
        assert [e.label for e in a.iter_events()] == [["walk"]]
        assert [(n, data) for n, _, data in a.attachments()] == [("notes.txt", b"hello")]
        # the estimate is the estimator run on the arrays at the quantum 1e-7, aligned with the input timestamps
        seed = a.read_orientation("A", "seed")
        np.testing.assert_array_equal(seed.t_ns, d["t"])
        expect = Seed(100.0).update(d["t"], d["acc"], d["mag"], None)
        assert_stored_at(seed.q, expect)
        assert np.isnan(seed.q[300:305]).all()
        vqf_b = a.read_orientation("B", "vqf")
        assert_stored_at(vqf_b.q, Vqf(100.0).update(d["t"], d["acc"], None, d["gyr"]))
        recs = {r["topic"]: r for r in a.channel_records}
        assert recs["/s1/A/orientation/seed"]["estimator"] == "seed"
        assert recs["/s1/A/orientation/seed"]["parameters"]["window_s"] == 0.1
        assert recs["/s1/A/orientation/seed"]["inputs"] == ["acc", "mag"]
        assert recs["/s1/A/orientation/vqf"]["inputs"] == ["gyr", "acc", "mag"]
        assert recs["/s1/B/orientation/vqf"]["inputs"] == ["gyr", "acc"]
        assert recs["/s1/A/orientation/reference"]["note"] == "xsens"
        assert "/s1/A/transform/seed" in {c.topic for c in a.channels()}


def test_rerun_replaces_channel(small_archive: tuple[Path, dict], tmp_path: Path) -> None:
    src, d = small_archive
    first = tmp_path / "p1.mcap"
    process(src, first, [("seed", {})], sensors=["A"])
    second = tmp_path / "p2.mcap"
    rep = process(first, second, [("seed", {"window_s": 0.3})], sensors=["A"])
    assert rep.replaced == ["/s1/A/orientation/seed"]
    with Archive(second) as a:
        seed = a.read_orientation("A", "seed")
        assert seed.t_ns.size == N  # not duplicated
        assert_stored_at(seed.q, Seed(100.0, window_s=0.3).update(d["t"], d["acc"], d["mag"], None))
        recs = [r for r in a.channel_records if r.get("topic") == "/s1/A/orientation/seed"]
        assert len(recs) == 1 and recs[0]["parameters"]["window_s"] == 0.3


def test_workers_give_identical_output(small_archive: tuple[Path, dict], tmp_path: Path) -> None:
    src, _ = small_archive
    outs = []
    for k in (1, 2):
        out = tmp_path / f"w{k}.mcap"
        process(src, out, [("vqf", {}), ("triad", {})], sensors=["A"], workers=k)
        outs.append(out)
    with Archive(outs[0]) as a, Archive(outs[1]) as b:
        for src_name in ("vqf", "triad"):
            np.testing.assert_array_equal(a.read_orientation("A", src_name).q, b.read_orientation("A", src_name).q)


def test_cli_process(small_archive: tuple[Path, dict], tmp_path: Path) -> None:
    src, d = small_archive
    out = tmp_path / "cli.mcap"
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "--estimator", "seed:window_s=0.2",
                                 "--sensor", "A", "--quiet"])
    assert r.exit_code == 0, r.output
    with Archive(out) as a:
        assert a.orientation_sources("A") == ["reference", "seed"]
        assert_stored_at(a.read_orientation("A", "seed").q,
                         Seed(100.0, window_s=0.2).update(d["t"], d["acc"], d["mag"], None))
    # the output exists now: refused without --force, accepted with it
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "--sensor", "A"])
    assert r.exit_code == 2 and "--force" in r.output
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "--sensor", "A", "--force"])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-e", "seed"], "sensor B has no mag"),  # explicit estimator, input absent
        (["-e", "vqf", "--sensor", "A", "-e", "vqf"], "twice"),
        (["-e", "nosuch"], "unknown estimator"),
        (["-e", "seed:windw=1"], "unknown parameter"),
        (["-e", "seed:window_s=-1", "--sensor", "A"], "window_s"),
        (["--sensor", "C"], "no sensor 'C'"),
    ],
)
def test_cli_refuses_clearly(small_archive: tuple[Path, dict], tmp_path: Path, args: list[str], message: str) -> None:
    src, _ = small_archive
    out = tmp_path / "bad.mcap"
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), *args])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "Traceback" not in r.output
    assert not out.exists() and not list(tmp_path.glob("bad.mcap*"))


class _Delayed(Estimator):
    """Test estimator that returns triad's answer 37 samples late (as an offline smoother holds back)."""

    name = "delayed_test"
    inputs = ("acc", "mag")
    defaults = {"lag": 37}

    def __init__(self, fs: float, **params: object):
        super().__init__(fs, **params)
        self._held = np.empty((0, 4))

    def update(self, t_ns, acc, mag, gyr):  # noqa: ANN001, ANN201
        q = np.concatenate([self._held, acc_mag_quaternion(acc, mag)])
        k = max(0, q.shape[0] - int(self.params["lag"]))
        self._held = q[k:]
        return q[:k]

    def finish(self):  # noqa: ANN201
        out, self._held = self._held, np.empty((0, 4))
        return out


def test_delayed_outputs_are_paired_with_their_timestamps(small_archive: tuple[Path, dict], tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from toolkit.estimators import registry

    monkeypatch.setitem(registry._REGISTRY, _Delayed.name, _Delayed)
    src, d = small_archive
    out = tmp_path / "delayed.mcap"
    process(src, out, [("delayed_test", {"lag": 250}), ("triad", {})], sensors=["A"])
    with Archive(out) as a:
        got = a.read_orientation("A", "delayed_test")
        np.testing.assert_array_equal(got.t_ns, d["t"])
        np.testing.assert_array_equal(got.q, a.read_orientation("A", "triad").q)
        # one orientation block per input block, at the same times
        starts = [int(b.t_ns[0]) for b in a.iter_orientation("A", "delayed_test")]
        assert starts == [int(b.t_ns[0]) for b in a.iter_imu("A")]


def test_channels_inferred_when_metadata_is_empty(tmp_path: Path) -> None:
    d = xsens_trial()
    t = T0 + np.arange(300, dtype=np.int64) * 10_000_000
    src = tmp_path / "bare.mcap"
    info = RecordingInfo(subject="s", start_ns=int(t[0]))
    with ArchiveWriter(src, info, [SensorInfo("X", nominal_rate_hz=100)]) as w:
        for sl in split_rows(300, t, 1.0):
            w.write(ImuBlock("X", t[sl], acc=d["acc"][sl], gyr=d["gyr"][sl]))
    rep = process(src, tmp_path / "bare_out.mcap")
    assert [(c.sensor, c.estimator, c.inputs) for c in rep.channels] == [("X", "vqf", ["gyr", "acc"])]
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(tmp_path / "no.mcap"), "-e", "triad"])
    assert r.exit_code == 2 and "sensor X has no mag (it has acc, gyr)" in r.output



def test_process_keeps_the_typed_records_it_does_not_write(small_archive: tuple[Path, dict], tmp_path: Path) -> None:
    """A record written with ``write_message`` on a topic ``process`` does not write itself is copied, through
    two runs (it was dropped)."""
    from google.protobuf.timestamp_pb2 import Timestamp

    src, _ = small_archive
    with Archive(src) as a:
        info, sensors, blocks = a.info, a.sensors, list(a.iter_blocks(per_chunk=True))
    marked = tmp_path / "marked.mcap"
    topic = f"/{info.subject}/A/notes/annotation"
    with ArchiveWriter(marked, info, sensors) as w:
        for b in blocks:
            w.write(b)
        w.write_message(topic, Timestamp(seconds=5, nanos=7), T0 + 3, sensor="A", metadata={"by": "a rater"})
    process(marked, tmp_path / "out.mcap", ["seed"], sensors=["A"])
    process(tmp_path / "out.mcap", tmp_path / "again.mcap", ["seed"], sensors=["A"])
    with Archive(tmp_path / "again.mcap") as a:
        assert a.read_messages(topic) == [(T0 + 3, Timestamp(seconds=5, nanos=7).SerializeToString())]
        ch = next(c for c in a.channels() if c.topic == topic)
        assert ch.metadata["by"] == "a rater" and ch.metadata["sensor"] == "A"
