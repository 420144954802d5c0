"""``gyrofree info``'s recording span runs from the first sample to the last of any sensor."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def _cli(*args: str) -> str:
    r = subprocess.run([sys.executable, "-m", "toolkit.cli.main", *args], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_the_span_reaches_the_last_sample(tmp_path: Path) -> None:
    # one message per channel: the files' message times end at that message's first sample, the recording at its
    # last (5 samples at 50 Hz: 0.08 s; it said 0.000 s)
    out = tmp_path / "tiny.mcap"
    _cli("simulate", "-o", str(out), "--duration", "0.1s", "--sensors", "1", "-q")
    summary = json.loads(_cli("info", str(out), "--json"))
    assert summary["sensors"][0]["samples"] == 5
    assert summary["span"]["duration_s"] == pytest.approx(0.08)
    assert summary["span"]["start"] == summary["sensors"][0]["start"]
    assert summary["span"]["end"] == summary["sensors"][0]["end"]
