"""The whole pipeline on a simulated 5-sensor day at 50 Hz (21.6 M samples): wall time and peak memory.

Each step runs as its own ``gyrofree`` process, as a user runs it; its CPU time comes from the kernel
(``wait4``), its peak resident set size from its own ``VmHWM`` (see :mod:`benchmarks.timing`).  The
recording comes from ``gyrofree simulate`` (standing in for ``convert``: a day of five sensors as MT
Manager text would be ~4 GB of text; the text parser's own speed is in ``bench_convert``):

1. ``gyrofree simulate -o day.mcap --sensors 5 --duration 24h --gaps --disturbance``
2. ``gyrofree process day.mcap -o day-seed.mcap -e seed --workers 2``
3. ``gyrofree view day-seed.mcap --rrd day.rrd`` (the overview of the whole span + the default full-rate
   window)

Goals (issue 6): process → view of the day in < 60 s on 2 cores, peak RSS < 2 GB; (issue 11) the simulated day
≤ 25 archive bytes per sample, a sample being one sensor's acc + gyr + mag at one instant (the samples the
archive's sensor statistics count, gaps excluded).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.timing import GYROFREE, run_child


def run(hours: float = 24.0, sensors: int = 5) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-"))
    day, est, rrd = tmp / "day.mcap", tmp / "day-seed.mcap", tmp / "day.rrd"
    steps = {
        "simulate": ["simulate", "-o", str(day), "--sensors", str(sensors), "--duration", f"{hours:g}h", "--gaps",
                     "--disturbance", "--quiet"],
        "process (seed)": ["process", str(day), "-o", str(est), "-e", "seed", "--workers", "2", "--quiet"],
        "view (overview)": ["view", str(est), "--rrd", str(rrd)],
    }
    table: dict[str, dict[str, Any]] = {}
    sizes: dict[str, float] = {}
    per_sample: dict[str, float] = {}
    stored = 0
    try:
        for name, args in steps.items():
            r = run_child(GYROFREE + args)
            table[name] = {"wall s": r.wall, "CPU s": r.cpu, "peak RSS MB": r.max_rss / 1e6,
                           "exit": r.returncode}
            if r.returncode != 0:
                table[name]["error"] = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"
                break
        for label, p in (("archive", day), ("with estimates", est), ("rrd", rrd)):
            if p.exists():
                sizes[label] = p.stat().st_size / 1e6
        if day.exists():
            from toolkit.archive.reader import Archive

            with Archive(day) as a:
                stored = sum(int(a.sensor_stats[s].get("samples") or 0) for s in a.sensor_names)
            for label, p in (("archive", day), ("with estimates (seed at 1e-7)", est)):
                if p.exists() and stored:
                    per_sample[label] = p.stat().st_size / stored
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    samples = int(round(hours * 3600 * 50)) * sensors
    ok = [table[k] for k in ("process (seed)", "view (overview)") if k in table and table[k]["exit"] == 0]
    total = sum(x["wall s"] for x in ok) if len(ok) == 2 else None
    peak = max((x["peak RSS MB"] for x in table.values()), default=None)
    return {
        "title": "Pipeline: simulate → process → view",
        "data": f"{sensors} sensors x {hours:g} h at 50 Hz (~{samples:,} samples before gaps)",
        "steps": table,
        "file sizes MB": sizes,
        "samples stored (gaps excluded)": stored,
        "archive bytes per sample": per_sample,
        "process + view wall s": total,
        "goals": {
            "process + view < 60 s (wall)": "n/a" if total is None else f"{total:.0f} s: "
            f"{'met' if total < 60 else 'not met'}",
            "peak RSS < 2 GB": "n/a" if peak is None else f"{peak:.0f} MB: {'met' if peak < 2000 else 'not met'}",
            "simulated day ≤ 25 bytes per sample": "n/a" if "archive" not in per_sample else
            f"{per_sample['archive']:.1f}: {'met' if per_sample['archive'] <= 25 else 'not met'}",
        },
    }


if __name__ == "__main__":
    from benchmarks.run import render_result

    print(render_result("bench_pipeline", run()))
