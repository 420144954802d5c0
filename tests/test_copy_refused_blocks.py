"""An archive holding a block no writer accepts (times that go back along a channel: written before the writer
checked them from block to block) is refused by ``process`` and ``upgrade`` with exit 2 naming the archive,
not a traceback, and nothing is left at the output."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.archive.writer import ArchiveWriter
from toolkit.model import ImuBlock, OrientationBlock, RecordingInfo, SensorInfo, SourceFile

T0 = 1_704_067_200 * 10**9


def _archive_with_time_going_back(path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    n = 400
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    rng = np.random.default_rng(3)
    acc = np.round(rng.normal(0, 5, (n, 3)), 6)
    mag = np.round(rng.normal(0, 0.5, (n, 3)), 6)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    info = RecordingInfo(subject="P01", session="s", start_ns=T0, clock_source="test", converter="test",
                         converter_version="0", sources=[SourceFile("a.txt", "ab" * 32, 12)])
    sensors = [SensorInfo(name="S1", device_id="00B421AF", nominal_rate_hz=100.0, channels=("acc", "mag"),
                          orientation_sources=("reference",))]
    with monkeypatch.context() as m:  # as a writer without the block-to-block check wrote it
        m.setattr(ArchiveWriter, "_check_after_last", lambda self, topic, t: None)
        with ArchiveWriter(path, info, sensors) as w:
            w.write(ImuBlock("S1", t, acc, None, mag))
            w.write(OrientationBlock("S1", "reference", t[200:], q[200:]))
            w.write(OrientationBlock("S1", "reference", t[100:300], q[100:300]))  # goes back 100 samples
    return path


@pytest.mark.parametrize("command", ["process", "upgrade"])
def test_a_channel_whose_time_goes_back_is_refused_with_exit_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               command: str) -> None:
    src = _archive_with_time_going_back(tmp_path / "back.mcap", monkeypatch)
    out = tmp_path / "out.mcap"
    args = [command, str(src), "-o", str(out)] + (["-e", "seed"] if command == "process" else [])
    r = subprocess.run([sys.executable, "-m", "toolkit.cli.main", *args], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert str(src) in r.stderr and "/P01/S1/orientation/reference" in r.stderr and "increase strictly" in r.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["back.mcap"]
