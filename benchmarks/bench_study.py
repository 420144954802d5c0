"""``gyrofree study run`` on Dask: scaling from 1 to 2 workers, per-task overhead, worker memory.

A simulated study of 10 recordings (``simulate-study``: 10 subjects x ``hours`` x 3 sensors at 20 Hz, raw
generic CSV, estimator ``seed``; each recording within one UTC day, so 10 convert + 10 day tasks) is run on
fresh copies of its inputs:

* **direct**: the same task functions called one after another in this process (``run_serial``), after a
  warm-up run of one recording (imports, numba's cache) — the steps without Dask;
* **1 worker** / **2 workers**: a ``LocalCluster`` of single-threaded worker processes, started and warmed up
  (the same warm-up recording) before the clock starts, then ``run_on_client``.

Each variant runs ``repeats`` times, interleaved (direct, 1, 2, direct, 1, 2, ...) so that all see the same
share of a busy machine; the best wall time counts.  Goals (issue 12): 2 workers ≥ 1.7x faster than 1; the
per-task overhead (1 worker against direct) ≤ 5 %; each worker's peak RSS does not grow with the study (its
peak after its first task against after its last).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

RECORDINGS = 10
SENSORS = 3
RATE_HZ = 20.0


def _fresh(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    shutil.copy2(src / "study.toml", dst / "study.toml")
    shutil.copytree(src / "raw", dst / "raw")
    return dst


def _warm_study(src: Path, dst: Path) -> Path:
    """A one-recording study (the first subject) for warming a process or a cluster up."""
    from toolkit.study.config import load_study

    d = _fresh(src, dst)
    first = load_study(d).recordings[0].subject
    text = (d / "study.toml").read_text()
    head, *recs = text.split("[[recording]]")
    keep = [r for r in recs if f'subject = "{first}"' in r]
    (d / "study.toml").write_text(head + "[[recording]]" + "[[recording]]".join(keep))
    return d


def _rss_growth(results: list[Any]) -> dict[str, dict[str, float]]:
    """Per worker: peak RSS (MB) after its first task and after its last, in completion order."""
    per: dict[str, list[int]] = {}
    for r in results:
        per.setdefault(r.worker, []).append(r.peak_rss_bytes)
    return {w: {"tasks": len(v), "first MB": v[0] / 1e6, "last MB": v[-1] / 1e6, "growth": v[-1] / v[0]}
            for w, v in per.items()}


def run(hours: float = 1.0, repeats: int = 2) -> dict[str, Any]:
    from distributed import Client, LocalCluster

    from toolkit.study.config import load_study
    from toolkit.study.run import run_on_client, run_serial
    from toolkit.study.simulate import StudySimConfig, simulate_study

    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-study-"))
    try:
        src = tmp / "src"
        t0 = time.perf_counter()
        simulate_study(src, StudySimConfig(subjects=RECORDINGS, days=hours / 24, sensors=SENSORS, rate_hz=RATE_HZ,
                                           seed=3, estimators=("seed",)))
        sim_s = time.perf_counter() - t0
        run_serial(load_study(_warm_study(src, tmp / "warm-direct")))
        clusters = {}
        for n in (1, 2):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False})
            client = Client(cluster)
            run_on_client(load_study(_warm_study(src, tmp / f"warm-{n}")), client, dashboard=False)
            clusters[n] = (cluster, client)
        best: dict[str, float] = {}
        last: dict[str, Any] = {}
        for i in range(repeats):
            for name in ("direct", "1 worker", "2 workers"):
                study = load_study(_fresh(src, tmp / f"run-{name.replace(' ', '')}-{i}"))
                t = time.perf_counter()
                if name == "direct":
                    summary = run_serial(study)
                else:
                    summary = run_on_client(study, clusters[int(name[0])][1], dashboard=False)
                wall = time.perf_counter() - t
                assert summary.ok and summary.count("done") == 2 * RECORDINGS, [r.error for r in summary.failed]
                best[name] = min(best.get(name, float("inf")), wall)
                last[name] = summary
                shutil.rmtree(study.root)
        for cluster, client in clusters.values():
            client.close()
            cluster.close()
        tasks = 2 * RECORDINGS
        task_s = sum(r.seconds for r in last["direct"].results)
        table = {name: {"wall s": best[name], "tasks": tasks, "s per task": best[name] / tasks}
                 for name in ("direct", "1 worker", "2 workers")}
        mem = _rss_growth(last["2 workers"].results)
        return {
            "title": f"study run: {RECORDINGS} recordings x {hours:g} h x {SENSORS} sensors at {RATE_HZ:g} Hz "
                     f"(raw CSV; {tasks} tasks), best of {repeats}",
            "runs": table,
            "speed-up 2 workers / 1 worker (goal >= 1.7)": best["1 worker"] / best["2 workers"],
            "per-task overhead, 1 worker vs direct (goal <= 5 %)":
                f"{100 * (best['1 worker'] / best['direct'] - 1):.1f} % "
                f"({(best['1 worker'] - best['direct']) / tasks * 1000:.0f} ms per task)",
            "task time inside the tasks, direct run (s)": task_s,
            "worker peak RSS, 2 workers (first task -> last task)": mem,
            "simulate-study (s)": sim_s,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(*(float(a) for a in sys.argv[1:2])), indent=1, default=str))
