"""``gyrofree view`` streams: its peak memory is flat from a 1-hour to a 1-day recording.

Both runs show the same full-rate window (the first hour) plus the overview of the whole span, so a view that
kept the recording (or its overview input) in memory would need far more for the day, which holds 24x the
samples.  Each command runs as its own process; peak RSS comes from the kernel (``wait4``).  No time is
measured.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from view_rrd import Rrd

GYROFREE = [sys.executable, "-c", "from toolkit.cli.main import main; main()"]
SLACK = 32 * 2**20  # bytes: allocator and import noise between two runs


def _run(args: list[str]) -> int:
    """Run ``gyrofree ARGS`` as a child process; return its peak RSS in bytes."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(GYROFREE + args, stdout=subprocess.DEVNULL, stderr=err, env=env, text=True)
        _, status, usage = os.wait4(p.pid, 0)
        err.seek(0)
        assert os.waitstatus_to_exitcode(status) == 0, f"gyrofree {' '.join(args)} failed:\n{err.read()[-3000:]}"
    return int(usage.ru_maxrss) * 1024  # Linux: KiB


@pytest.mark.slow
def test_view_memory_is_flat_from_an_hour_to_a_day(tmp_path: Path) -> None:
    peaks: dict[str, int] = {}
    for label, duration in (("hour", "1h"), ("day", "24h")):
        raw, est, rrd = tmp_path / f"{label}.mcap", tmp_path / f"{label}-seed.mcap", tmp_path / f"{label}.rrd"
        _run(["simulate", "-o", str(raw), "--sensors", "1", "--duration", duration, "--gaps", "--quiet"])
        _run(["process", str(raw), "-o", str(est), "-e", "seed", "--quiet"])
        raw.unlink()
        peaks[label] = _run(["view", str(est), "--rrd", str(rrd)])
        est.unlink()
        r = Rrd(rrd)
        t, cov = r.scalars(r_path := next(e for e in sorted(r.entities) if e.startswith("/overview/coverage/")))
        span_s = {"hour": 3600, "day": 86400}[label]
        assert (t[-1] - t[0]) / 1e9 >= span_s - 120, r_path  # the overview covers the whole span
        assert any(e.startswith("/overview/errors/") for e in r.entities)
        sig = next(e for e in sorted(r.entities) if e.startswith("/signals/") and e.endswith("/acc"))
        ts, _ = r.scalars(sig)
        assert (ts[-1] - ts[0]) / 1e9 <= 3600  # full rate only for the first hour
        rrd.unlink()
    assert peaks["day"] <= 1.10 * peaks["hour"] + SLACK, peaks
