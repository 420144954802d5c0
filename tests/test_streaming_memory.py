"""Streaming end to end: peak memory of each command is flat from a 1-hour to a 1-day recording.

Each command runs as its own process (the CLI, as a user runs it) and reports its own peak resident set
size, ``VmHWM`` of ``/proc/self/status`` (``wait4``'s ``ru_maxrss`` would not do: at exec Linux keeps the
high-water mark of the memory the child was forked from, i.e. this test process's).  A day holds 24x the
samples of an hour, so a command that kept its input or output in memory would need far more than the
10 % (+ a small allowance for allocator noise) the test tolerates.  No time is measured.
"""

from __future__ import annotations

import json

import pytest
from helpers.peak_rss import HAS_PROC, run_gyrofree

pytestmark = pytest.mark.skipif(not HAS_PROC, reason="peak RSS is read from /proc")

SLACK = 48 * 2**20
"""Bytes: allocator and import noise between two runs of the same command, plus a growth with the length that
is not yet explained (index entries the MCAP summary needs grow with the messages; not measured apart).
Measured day - hour: process 27-60 MiB (with the default mag calibration), export ~21, simulate ~8; a day's
samples kept in memory would be >= 300 MiB more."""


@pytest.fixture(scope="module")
def peaks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, int]]:
    tmp = tmp_path_factory.mktemp("rss")
    result: dict[str, dict[str, int]] = {}
    for label, duration in (("hour", "1h"), ("day", "24h")):
        arch = tmp / f"{label}.mcap"
        rss: dict[str, int] = {}
        rss["simulate"], _ = run_gyrofree(["simulate", "-o", str(arch), "--sensors", "1", "--duration", duration,
                                   "--gaps", "--disturbance", "--quiet"])
        rss["info"], text = run_gyrofree(["info", str(arch), "--json"])
        samples = sum(int(s.get("samples") or 0) for s in json.loads(text)["sensors"])
        rss["export"], _ = run_gyrofree(["export", str(arch), "-o", str(tmp / f"{label}-parquet"), "--quiet"])
        rss["process"], _ = run_gyrofree(["process", str(arch), "-o", str(tmp / f"{label}-seed.mcap"), "-e", "seed",
                                  "--quiet"])
        result[label] = rss | {"samples": samples}
        for p in (arch, tmp / f"{label}-seed.mcap"):
            p.unlink(missing_ok=True)
    print("peak RSS MiB:", {k: {c: v >> 20 for c, v in r.items() if c != "samples"} for k, r in result.items()})
    return result


@pytest.mark.slow
@pytest.mark.parametrize("command", ["simulate", "info", "process", "export"])
def test_peak_rss_is_flat_from_an_hour_to_a_day(peaks: dict[str, dict[str, int]], command: str) -> None:
    hour, day = peaks["hour"], peaks["day"]
    assert day["samples"] > 20 * hour["samples"]  # the day really is ~24x the data (gaps aside)
    mib = 2**20
    assert day[command] <= 1.10 * hour[command] + SLACK, (
        f"{command}: peak RSS {day[command] / mib:.0f} MiB for a day vs {hour[command] / mib:.0f} MiB for an hour")
