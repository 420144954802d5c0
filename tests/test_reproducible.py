"""Reproducibility: the same inputs and options give a byte-identical archive.

Whatever the wall clock, the output path, the working directory, the input's folder or modification time:
archives can be compared and deduplicated by their bytes.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import re
import shutil
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.archive.verify import scan
from toolkit.cli.main import app

DATA = Path(__file__).parent / "data"
MT = DATA / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
DOT = DATA / "xsens-dot" / "Pelvis_20210820_202113_836.csv"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run(*args: str) -> None:
    r = CliRunner().invoke(app, list(args))
    assert r.exit_code == 0, r.output


def no_wall_clock(path: Path) -> None:
    """No metadata value holds today's date (the clock of the machine that wrote the file)."""
    today = {dt.datetime.now(dt.UTC).strftime(f) for f in ("%Y-%m-%d", "%Y%m%d")}
    rep = scan(path)
    for name, rec in rep.metadata:
        for k, v in rec.items():
            assert not any(d in v for d in today), f"{name}.{k} = {v!r} looks like the time of writing"
    assert rep.library.startswith("gyrofree ")
    assert not re.search(r"\d{4}-\d\d-\d\dT", rep.library)


@pytest.mark.parametrize("extra", [[], ["--attach-source"], ["--start", "2024-01-31T08:00:00Z"]])
def test_convert_twice_gives_identical_bytes(tmp_path, extra, monkeypatch):
    a, b = tmp_path / "a.mcap", tmp_path / "elsewhere" / "b.mcap"
    b.parent.mkdir()
    run("convert", str(MT), "-o", str(a), *extra)
    # a copy of the input in another folder, with another modification time, a relative path, another cwd
    other = tmp_path / "copy" / MT.name
    other.parent.mkdir()
    shutil.copyfile(MT, other)
    os.utime(other, (time.time() - 86_400 * 400, time.time() - 86_400 * 400))
    monkeypatch.chdir(other.parent)
    time.sleep(1.1)  # a different second on the wall clock
    run("convert", MT.name, "-o", str(b), *extra)
    assert sha(a) == sha(b)
    no_wall_clock(a)


def test_other_formats_and_split_outputs_are_reproducible(tmp_path):
    run("convert", str(DOT), "-o", str(tmp_path / "d1.mcap"))
    run("convert", str(DOT), "-o", str(tmp_path / "d2.mcap"))
    assert sha(tmp_path / "d1.mcap") == sha(tmp_path / "d2.mcap")
    for d in ("s1", "s2"):
        (tmp_path / d).mkdir()
        run("simulate", "--duration", "150m", "--rate", "2", "--sensors", "2", "--split", "hour", "--seed", "3",
            "-q", "-o", str(tmp_path / d / "sim.mcap"))
    one = sorted(p.name for p in (tmp_path / "s1").iterdir())
    assert len(one) == 3 and one == sorted(p.name for p in (tmp_path / "s2").iterdir())
    for name in one:
        assert sha(tmp_path / "s1" / name) == sha(tmp_path / "s2" / name)
        no_wall_clock(tmp_path / "s1" / name)


def test_processing_is_reproducible(tmp_path):
    run("convert", str(MT), "-o", str(tmp_path / "in.mcap"))
    r = CliRunner().invoke(app, ["process", "--help"])
    if r.exit_code != 0:
        pytest.skip("gyrofree process is not there yet")
    for out in ("p1.mcap", "p2.mcap"):
        run("process", str(tmp_path / "in.mcap"), "-o", str(tmp_path / out))
    assert sha(tmp_path / "p1.mcap") == sha(tmp_path / "p2.mcap")
    no_wall_clock(tmp_path / "p1.mcap")


def test_recovery_is_reproducible(tmp_path):
    import numpy as np

    from toolkit.archive.writer import ArchiveWriter
    from toolkit.model import ImuBlock, RecordingInfo, SensorInfo

    t0 = 1_704_067_200 * 10**9
    with ArchiveWriter(tmp_path / "in.mcap", RecordingInfo(subject="r", start_ns=t0),
                       [SensorInfo("S", channels=("acc",))], chunk_size=16 * 1024) as w:
        for k in range(50):
            acc = np.random.default_rng(k).normal(size=(100, 3))
            w.write(ImuBlock("S", t0 + (np.arange(100) + 100 * k) * 10**7, acc))
    data = (tmp_path / "in.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    for out in ("r1.mcap", "r2.mcap"):
        r = CliRunner().invoke(app, ["doctor", str(tmp_path / "cut.mcap"), "--recover", str(tmp_path / out)])
        assert r.exit_code == 0, r.output
    assert sha(tmp_path / "r1.mcap") == sha(tmp_path / "r2.mcap")
    no_wall_clock(tmp_path / "r1.mcap")


def test_different_options_give_different_archives(tmp_path):
    """The check above is not vacuous: a different subject changes the bytes."""
    run("convert", str(MT), "-o", str(tmp_path / "a.mcap"))
    run("convert", str(MT), "-o", str(tmp_path / "b.mcap"), "--subject", "P02")
    assert sha(tmp_path / "a.mcap") != sha(tmp_path / "b.mcap")
