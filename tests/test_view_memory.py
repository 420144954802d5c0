"""``gyrofree view`` streams: its peak memory is flat from a 1-hour to a 1-day recording.

Both runs show the same full-rate window (the first hour) plus the overview of the whole span, so a view that
kept the recording (or its overview input) in memory would need far more for the day, which holds 24x the
samples.  Each command runs as its own process; its peak RSS is its own ``VmHWM`` from /proc, read as it
exits (``wait4``'s ``ru_maxrss`` would carry the test runner's high-water mark across ``fork``/``exec``).
No time is measured.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.peak_rss import HAS_PROC, run_gyrofree
from helpers.view_rrd import Rrd

SLACK = 32 * 2**20  # bytes: allocator and import noise between two runs


def _run(args: list[str]) -> int:
    """Run ``gyrofree ARGS`` as a child process; return its peak RSS in bytes."""
    return run_gyrofree(args)[0]


@pytest.mark.slow
@pytest.mark.skipif(not HAS_PROC, reason="peak RSS is read from /proc")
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
