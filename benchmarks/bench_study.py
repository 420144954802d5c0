"""``gyrofree study run`` on Dask: scaling from 1 to 2 workers, per-task overhead, worker memory.

A simulated study of 10 recordings (``simulate-study``: 10 subjects x ``hours`` x 3 sensors at 20 Hz, raw
generic CSV, estimator ``seed``; each recording within one UTC day, so 10 convert + 10 day tasks) is run on
fresh copies of its inputs:

* **direct**: the same task functions called one after another in this process (``run_serial``), after a
  warm-up run of one recording (imports, numba's cache) — the steps without Dask;
* **1 worker** / **2 workers**: a ``dask scheduler`` and single-threaded ``dask worker`` processes started
  as separate processes on 127.0.0.1 and warmed up (the same warm-up recording) before the clock starts,
  then ``run_on_client`` from a client connected for the run only.  (A LocalCluster would run its scheduler
  in this process, and its event loop would then compete with the direct run for the GIL.)  The workers
  get ``toolkit.study.run.WORKER_CONFIG`` through a ``DASK_CONFIG`` YAML file, as ``docs/study.md`` tells
  users to configure theirs: with Dask's defaults (profiler on, the nanny's ``MALLOC_TRIM_THRESHOLD_``)
  the tasks ran 18 % slower inside a worker than here.

Each variant runs ``repeats`` times, interleaved (direct, 1, 2, direct, 1, 2, ...) so that all see the same
share of a busy machine; the best wall time counts.  Goals (issue 12): 2 workers ≥ 1.7x faster than 1; the
per-task overhead (1 worker against direct) ≤ 5 %; each worker's peak RSS does not grow with the study (its
peak after its first task against after its last).  The wall time of a Dask run minus the time spent inside
its tasks is what Dask itself costs per task (submitting, scheduling, moving the small results); a task that
runs slower inside a worker process than in this one shows up in the 1-worker-vs-direct ratio instead.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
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


def _cluster(d: Path, n: int) -> tuple[str, list[subprocess.Popen]]:
    """A ``dask scheduler`` and ``n`` ``dask worker --nthreads 1`` processes, configured as ``docs/study.md``
    tells users to configure theirs (``WORKER_CONFIG`` in a YAML file named by ``DASK_CONFIG``); their
    address and processes."""
    import yaml

    from toolkit.study.run import WORKER_CONFIG

    dask = str(Path(sys.executable).parent / "dask")
    d.mkdir(parents=True)
    nested: dict[str, Any] = {}
    for key, value in WORKER_CONFIG.items():
        *parents, leaf = key.split(".")
        node = nested
        for k in parents:
            node = node.setdefault(k, {})
        node[leaf] = value
    (d / "dask").mkdir()
    (d / "dask" / "gyrofree-workers.yaml").write_text(yaml.safe_dump(nested))
    env = {**os.environ, "DASK_CONFIG": str(d / "dask")}
    f = d / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(f)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True, env=env)]
    while not f.exists() or not f.read_text().strip():
        time.sleep(0.2)
    address = json.loads(f.read_text())["address"]
    for i in range(n):
        procs.append(subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                       "--no-dashboard", "--local-directory", str(d / f"w{i}")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                      env=env))
    return address, procs


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def run(hours: float = 1.0, repeats: int = 2) -> dict[str, Any]:
    from distributed import Client

    from toolkit.study.config import load_study
    from toolkit.study.run import run_on_client, run_serial
    from toolkit.study.simulate import StudySimConfig, simulate_study

    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-study-"))
    procs: list[subprocess.Popen] = []
    try:
        src = tmp / "src"
        t0 = time.perf_counter()
        simulate_study(src, StudySimConfig(subjects=RECORDINGS, days=hours / 24, sensors=SENSORS, rate_hz=RATE_HZ,
                                           seed=3, estimators=("seed",)))
        sim_s = time.perf_counter() - t0
        run_serial(load_study(_warm_study(src, tmp / "warm-direct")))
        addresses = {}
        for n in (1, 2):
            address, ps = _cluster(tmp / f"cluster-{n}", n)
            procs += ps
            with Client(address, timeout="60s") as client:
                client.wait_for_workers(n, timeout=120)
                run_on_client(load_study(_warm_study(src, tmp / f"warm-{n}")), client, dashboard=False)
            addresses[n] = address
        best: dict[str, float] = {}
        last: dict[str, Any] = {}
        for i in range(repeats):
            for name in ("direct", "1 worker", "2 workers"):
                study = load_study(_fresh(src, tmp / f"run-{name.replace(' ', '')}-{i}"))
                if name == "direct":
                    t = time.perf_counter()
                    summary = run_serial(study)
                    wall = time.perf_counter() - t
                else:
                    with Client(addresses[int(name[0])], timeout="60s") as client:
                        t = time.perf_counter()
                        summary = run_on_client(study, client, dashboard=False)
                        wall = time.perf_counter() - t
                assert summary.ok and summary.count("done") == 2 * RECORDINGS, [r.error for r in summary.failed]
                best[name] = min(best.get(name, float("inf")), wall)
                last[name] = summary
                shutil.rmtree(study.root)
        tasks = 2 * RECORDINGS
        task_s = sum(r.seconds for r in last["direct"].results)
        table = {name: {"wall s": best[name], "tasks": tasks, "s per task": best[name] / tasks,
                        "task s (inside the tasks, last run)": sum(r.seconds for r in last[name].results)}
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
            "scheduling overhead, 1 worker: (wall - time inside the tasks) / tasks":
                f"{(best['1 worker'] - sum(r.seconds for r in last['1 worker'].results)) / tasks * 1000:.1f} ms "
                f"per task ({100 * (best['1 worker'] / sum(r.seconds for r in last['1 worker'].results) - 1):.1f} %)",
            "task time inside the tasks, direct run (s)": task_s,
            "worker peak RSS, 2 workers (first task -> last task)": mem,
            "simulate-study (s)": sim_s,
        }
    finally:
        _stop(procs)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run(*(float(a) for a in sys.argv[1:2])), indent=1, default=str))
