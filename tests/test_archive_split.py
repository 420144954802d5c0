"""Day- and hour-split archives (``--split``) read back as one recording with no gap or duplicate at seams.

A simulated recording that crosses midnight and several hour boundaries is written once as one file and
once split; every reading path (``read_imu``, ``iter_imu``, ``iter_blocks``, windows across a seam; given
as files, a folder or a glob) must return exactly the samples of the single file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.archive.writer import SplitArchiveWriter, split_name
from toolkit.cli.main import app
from toolkit.conventions import parse_time
from toolkit.model import ImuBlock, OrientationBlock
from toolkit.simulate import SimConfig, Simulator

START = "2024-03-09T22:40:00Z"  # 2 h 30 min: crosses 23:00, midnight, 01:00


def _simulate(out: Path, split: str) -> list[Path]:
    r = CliRunner().invoke(app, ["simulate", "-o", str(out), "--sensors", "2", "--duration", "2h30m",
                                 "--start", START, "--gaps", "--disturbance", "--split", split, "--quiet",
                                 "--seed", "7"])
    assert r.exit_code == 0, r.output
    return sorted(out.parent.glob(out.stem + "*.mcap"))


@pytest.fixture(scope="module")
def archives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    base = tmp_path_factory.mktemp("split")
    out = {}
    for split in ("none", "day", "hour"):
        d = base / split
        d.mkdir()
        out[split] = _simulate(d / "rec.mcap", split)
    return out


def test_file_names_follow_the_periods(archives: dict[str, list[Path]]) -> None:
    assert [p.name for p in archives["none"]] == ["rec.mcap"]
    assert [p.name for p in archives["day"]] == ["rec.20240309.mcap", "rec.20240310.mcap"]
    assert [p.name for p in archives["hour"]] == ["rec.20240309T22.mcap", "rec.20240309T23.mcap",
                                                  "rec.20240310T00.mcap", "rec.20240310T01.mcap"]
    t = parse_time("2024-03-10T00:59:59.999999999Z")
    assert split_name(Path("x/a.mcap"), t, "hour") == Path("x/a.20240310T00.mcap")


@pytest.mark.parametrize("split", ["day", "hour"])
def test_split_reads_back_exactly_as_one_file(archives: dict[str, list[Path]], split: str) -> None:
    with Archive(archives["none"]) as one, Archive(archives[split]) as many:
        assert many.sensor_names == one.sensor_names
        assert many.start_ns == one.start_ns and many.end_ns == one.end_ns
        for s in one.sensor_names:
            a, b = one.read_imu(s), many.read_imu(s)
            assert np.all(np.diff(b.t_ns) > 0)  # in time order, no duplicate at a seam
            np.testing.assert_array_equal(a.t_ns, b.t_ns)  # no sample lost at a seam
            for ch in ("acc", "gyr", "mag"):
                np.testing.assert_array_equal(getattr(a, ch), getattr(b, ch))
            assert many.sensor_stats[s]["samples"] == one.sensor_stats[s]["samples"] == len(a)
            qa, qb = one.read_orientation(s, "reference"), many.read_orientation(s, "reference")
            np.testing.assert_array_equal(qa.t_ns, qb.t_ns)
            np.testing.assert_array_equal(qa.q, qb.q)
            streamed = list(many.iter_imu(s))
            np.testing.assert_array_equal(np.concatenate([x.t_ns for x in streamed]), a.t_ns)
        ev_one = sorted(int(x) for e in one.iter_events("disturbance") for x in e.start_ns)
        ev_many = sorted(int(x) for e in many.iter_events("disturbance") for x in e.start_ns)
        assert ev_one == ev_many and ev_one


def test_every_file_holds_only_its_period(archives: dict[str, list[Path]]) -> None:
    hour = 3600 * 10**9
    for p in archives["hour"]:
        with Archive(p) as a:
            for s in a.sensor_names:
                t = a.read_imu(s).t_ns
                assert t.size and np.all(t // hour == t[0] // hour)
                assert split_name(Path("rec.mcap"), int(t[0]), "hour").name == p.name


def test_windows_across_a_seam(archives: dict[str, list[Path]]) -> None:
    lo, hi = parse_time("2024-03-09T23:59:30Z"), parse_time("2024-03-10T00:00:45.01Z")
    with Archive(archives["none"]) as one, Archive(archives["hour"]) as many:
        for s in one.sensor_names:
            full = one.read_imu(s)
            want = full.t_ns[(full.t_ns >= lo) & (full.t_ns < hi)]
            assert want.size > 3000  # both sides of midnight
            np.testing.assert_array_equal(many.read_imu(s, lo, hi).t_ns, want)
            np.testing.assert_array_equal(np.concatenate([b.t_ns for b in many.iter_imu(s, lo, hi)]), want)
            q = many.read_orientation(s, "reference", lo, hi)
            np.testing.assert_array_equal(q.t_ns, want)


def test_iter_blocks_of_a_split_recording_has_each_sample_once(archives: dict[str, list[Path]]) -> None:
    with Archive(archives["hour"]) as many, Archive(archives["none"]) as one:
        got: dict[tuple[str, str], list[np.ndarray]] = {}
        for b in many.iter_blocks():
            if isinstance(b, ImuBlock):
                got.setdefault((b.sensor, "imu"), []).append(b.t_ns)
            elif isinstance(b, OrientationBlock):
                got.setdefault((b.sensor, b.source), []).append(b.t_ns)
        for s in one.sensor_names:
            np.testing.assert_array_equal(np.concatenate(got[(s, "imu")]), one.read_imu(s).t_ns)
            np.testing.assert_array_equal(np.concatenate(got[(s, "reference")]),
                                          one.read_orientation(s, "reference").t_ns)


def test_a_folder_or_a_glob_is_one_recording(archives: dict[str, list[Path]]) -> None:
    folder = archives["hour"][0].parent
    with Archive(folder) as a, Archive(str(folder / "rec.*.mcap")) as g, Archive(archives["none"]) as one:
        for s in one.sensor_names:
            n = len(one.read_imu(s))
            assert len(a.read_imu(s)) == len(g.read_imu(s)) == n


def test_split_writer_cuts_a_block_that_straddles_midnight(tmp_path: Path) -> None:
    sim = Simulator(SimConfig(sensors=1, duration_s=120.0, start_ns=parse_time("2024-03-09T23:59:00Z")))
    with SplitArchiveWriter(tmp_path / "x.mcap", sim.info(), sim.sensor_infos(), split="day") as w:
        for b in sim.blocks():  # one window of 8192 samples = 163.84 s: straddles midnight
            w.write(b)
    assert [p.name for p in w.paths] == ["x.20240309.mcap", "x.20240310.mcap"]
    with Archive(w.paths[0]) as a, Archive(w.paths[1]) as b:
        ta, tb = a.read_imu("pelvis").t_ns, b.read_imu("pelvis").t_ns
    midnight = parse_time("2024-03-10T00:00:00Z")
    assert ta[-1] < midnight <= tb[0] and len(ta) == len(tb) == 3000
    assert tb[0] - ta[-1] == 20_000_000


def test_iter_blocks_per_chunk_gives_the_same_samples_in_fewer_blocks(archives: dict[str, list[Path]]) -> None:
    with Archive(archives["none"]) as a:
        per_message = list(a.iter_blocks())
        per_chunk = list(a.iter_blocks(per_chunk=True))
    assert len(per_chunk) < len(per_message)

    def gather(blocks: list) -> dict[tuple[str, str], np.ndarray]:
        out: dict[tuple[str, str], list[np.ndarray]] = {}
        for b in blocks:
            key = (type(b).__name__, b.sensor, getattr(b, "source", ""))
            if hasattr(b, "t_ns"):
                out.setdefault(key, []).append(b.t_ns)
        return {k: np.concatenate(v) for k, v in out.items()}

    x, y = gather(per_message), gather(per_chunk)
    assert x.keys() == y.keys()
    for k in x:
        np.testing.assert_array_equal(x[k], y[k])


@pytest.mark.parametrize("window", [(None, None), ("2024-03-09T23:59:50Z", "2024-03-10T00:00:07.5Z")])
def test_iter_imu_and_orientation_per_chunk_give_the_same_samples(archives: dict[str, list[Path]],
                                                                  window: tuple[str | None, str | None]) -> None:
    lo, hi = (None if x is None else parse_time(x) for x in window)
    with Archive(archives["day"]) as a:
        sensor = a.sensor_names[0]
        source = a.orientation_sources(sensor)[0]
        for read in (lambda **kw: a.iter_imu(sensor, lo, hi, **kw),
                     lambda **kw: a.iter_orientation(sensor, source, lo, hi, **kw)):
            per_message, per_chunk = list(read()), list(read(per_chunk=True))
            assert 0 < len(per_chunk) < len(per_message)
            for field in ("t_ns", "acc", "mag", "q"):
                if hasattr(per_message[0], field):
                    np.testing.assert_array_equal(np.concatenate([getattr(b, field) for b in per_chunk]),
                                                  np.concatenate([getattr(b, field) for b in per_message]))
