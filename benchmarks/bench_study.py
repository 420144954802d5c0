"""``gyrofree study run`` on Dask: scaling from 1 to 2 workers, per-task overhead, worker memory.

A simulated study of 10 recordings (``simulate-study``: 10 subjects x ``hours`` x 3 sensors at 20 Hz, raw
generic CSV, estimator ``seed``; each recording within one UTC day, so 10 convert + 10 day tasks) is run on
fresh copies of its inputs, each time as the command users run, in a child process of its own:

* ``gyrofree study run DIR --serial`` — the same task functions one after another, without Dask (direct),
  with ``OMP_NUM_THREADS=1`` as Dask sets it in every worker process: the tasks run on one thread as in a
  worker (:func:`toolkit.thread_pool.available_cores`), so that the per-task overhead compares the same work;
* ``gyrofree study run DIR --workers 1`` / ``--workers 2`` — the default LocalCluster of that many
  single-threaded worker processes, started by the command (its start-up and the workers' first imports
  are part of the time, as they are for users);
* ``gyrofree study run DIR --scheduler ADDRESS`` on 1 / 2 workers — a cluster that is already running, as
  on a lab's machines: a ``dask scheduler`` and single-threaded ``dask worker`` processes on 127.0.0.1,
  configured as ``docs/study.md`` tells users (``WORKER_CONFIG`` in a YAML file named by ``DASK_CONFIG``),
  started before the clock and having run one study of one recording already (their imports done).

The three run ``repeats`` times, interleaved (serial, 1, 2, serial, 1, 2, ...) so that all see the same
share of a busy machine; the median wall time counts and the spread (min-max) is reported.  CPU time is
the command's process tree's (``wait4``: with a LocalCluster its scheduler and worker processes too); a
running cluster's processes are not its children, so theirs is read from ``/proc`` (psutil) before and
after the command: the scheduler's, and the workers' (nanny and worker process), beside the tasks' own.
Each command prints a line per task (wall and CPU inside the task, the worker's peak RSS) and ``N tasks in
X s`` (the run after the cluster is up), from which the serial part is taken apart:

* *start-up and shut-down* — the command's wall time minus its run phase (interpreter, imports, cluster);
* *inside the tasks* — wall and CPU summed over the tasks;
* *idle worker time in the run phase* — workers x run phase minus the time inside the tasks: the tail (one
  worker busy with the last task), scheduling and result hand-over.

Goals (issue 12): 2 workers ≥ 1.7x faster than 1 (whole command, median; on the running cluster, and
reported for the LocalCluster too, whose start-up is a fixed cost of every command); per-task overhead (the
1-worker run phase against the serial run phase, per task) ≤ 5 %; each worker's peak RSS does not grow with the study
(after its first task against after its last).  The outputs of every run are checked to be the same bytes.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.timing import GYROFREE, run_child

RECORDINGS = 10
SENSORS = 3
RATE_HZ = 20.0
LOCAL = {"serial": ["--serial"], "LocalCluster, 1 worker": ["--workers", "1"],
         "LocalCluster, 2 workers": ["--workers", "2"]}
_TASK = re.compile(r"^(done|up-to-date) (\w+) (\S+) \(([\d.]+) s, ([\d.]+) s CPU, peak RSS (\d+) MB on (\S+)\)$")
_RUN = re.compile(r"^(\d+) tasks in ([\d.]+) s")


def _fresh(src: Path, dst: Path) -> Path:
    from toolkit.study.simulate import copy_study_inputs

    if dst.exists():
        shutil.rmtree(dst)
    return copy_study_inputs(src, dst)


def _outputs(d: Path) -> dict[str, str]:
    """sha256 of every output a run wrote (from its manifests), by path."""
    out = {}
    for m in sorted((d / "state").rglob("*.json")):
        for o in json.loads(m.read_text())["outputs"]:
            out[o["path"]] = o["sha256"]
    return out


def _warm_study(src: Path, dst: Path) -> Path:
    """A one-recording study (the first subject), for a cluster's first run."""
    d = _fresh(src, dst)
    text = (d / "study.toml").read_text()
    head, first, *_ = text.split("[[recording]]")
    (d / "study.toml").write_text(head + "[[recording]]" + first)
    return d


def _cluster(d: Path, n: int) -> tuple[str, list[subprocess.Popen]]:
    """A ``dask scheduler`` and ``n`` ``dask worker --nthreads 1`` processes configured as ``docs/study.md``
    tells users to configure theirs; their address and processes."""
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
    from distributed import Client

    with Client(address, timeout="60s") as client:
        client.wait_for_workers(n, timeout=120)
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


def _tree_cpu(procs: list[subprocess.Popen]) -> dict[str, float]:
    """CPU seconds (user + system) so far of a running cluster's processes: the scheduler's, and the workers'
    (each ``dask worker`` command, its nanny and its worker process)."""
    import psutil

    out = {"scheduler": 0.0, "workers": 0.0}
    for i, p in enumerate(procs):
        try:
            root = psutil.Process(p.pid)
            for q in [root, *root.children(recursive=True)]:
                t = q.cpu_times()
                out["scheduler" if i == 0 else "workers"] += t.user + t.system
        except psutil.NoSuchProcess:
            continue
    return out


def _one(src: Path, d: Path, args: list[str], recordings: int = RECORDINGS,
         cluster: list[subprocess.Popen] | None = None) -> dict[str, Any]:
    """One ``study run`` as a child process: wall, CPU, run phase, per-task figures; with ``cluster`` (the
    running cluster's processes) their CPU time during the run too."""
    if d != src:
        _fresh(src, d)
    env = {**os.environ, "OMP_NUM_THREADS": "1"} if "--serial" in args else None  # one thread, as in a worker
    before = _tree_cpu(cluster or [])
    r = run_child(GYROFREE + ["study", "run", str(d), "--no-dashboard", *args], env=env)
    after = _tree_cpu(cluster or [])
    if r.returncode != 0:
        raise RuntimeError(f"study run {' '.join(args)} failed ({r.returncode}): {r.stdout[-2000:]} {r.stderr[-2000:]}")
    tasks = [m.groups() for m in map(_TASK.match, r.stdout.splitlines() + r.stderr.splitlines()) if m]
    run = [m.groups() for m in map(_RUN.match, r.stdout.splitlines() + r.stderr.splitlines()) if m]
    assert len(tasks) == 2 * recordings and all(t[0] == "done" for t in tasks), (r.stdout, r.stderr)
    per: dict[str, list[tuple[str, float]]] = {}
    for t in tasks:
        per.setdefault(t[6], []).append((t[1], float(t[5])))
    outputs = _outputs(d)
    shutil.rmtree(d)
    return {"wall": r.wall, "cpu": r.cpu, "run": float(run[0][1]), "task wall": sum(float(t[3]) for t in tasks),
            "scheduler cpu": after["scheduler"] - before["scheduler"],
            "worker cpu": after["workers"] - before["workers"],
            "task cpu": sum(float(t[4]) for t in tasks), "rss": per, "outputs": outputs}


def run(hours: float = 1.0, repeats: int = 3) -> dict[str, Any]:
    from toolkit.study.simulate import StudySimConfig, simulate_study

    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-study-"))
    procs: list[subprocess.Popen] = []
    try:
        src = tmp / "src"
        t0 = time.perf_counter()
        simulate_study(src, StudySimConfig(subjects=RECORDINGS, days=hours / 24, sensors=SENSORS, rate_hz=RATE_HZ,
                                           seed=3, estimators=("seed",)))
        sim_s = time.perf_counter() - t0
        variants = dict(LOCAL)
        clusters: dict[str, list[subprocess.Popen]] = {}
        for n in (1, 2):
            address, ps = _cluster(tmp / f"cluster-{n}", n)
            procs += ps
            _one(_warm_study(src, tmp / f"warm-{n}"), tmp / f"warm-run-{n}", ["--scheduler", address], 1)
            name = f"running cluster, {n} worker{'s' if n > 1 else ''}"
            variants[name], clusters[name] = ["--scheduler", address], ps
        runs: dict[str, list[dict[str, Any]]] = {name: [] for name in variants}
        for i in range(repeats):
            for name, args in variants.items():
                runs[name].append(_one(src, tmp / f"run-{i}", args, cluster=clusters.get(name)))
    finally:
        _stop(procs)
        shutil.rmtree(tmp, ignore_errors=True)
    reference = runs["serial"][0]["outputs"]
    identical = all(r["outputs"] == reference for rs in runs.values() for r in rs)
    assert identical, "the runs wrote different bytes"
    tasks = 2 * RECORDINGS

    def med(name: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[name])

    table = {}
    for name in runs:
        walls = [r["wall"] for r in runs[name]]
        workers = 2 if "2 workers" in name else 1
        table[name] = {
            "wall s (median)": med(name, "wall"),
            "wall s min-max": f"{min(walls):.2f}-{max(walls):.2f}",
            "CPU s (the command's processes)": med(name, "cpu"),
            "CPU s: running scheduler": med(name, "scheduler cpu") if name in clusters else None,
            "CPU s: running workers": med(name, "worker cpu") if name in clusters else None,
            "start-up + shut-down s": med(name, "wall") - med(name, "run"),
            "run phase s": med(name, "run"),
            "inside tasks: wall s": med(name, "task wall"),
            "inside tasks: CPU s": med(name, "task cpu"),
            "idle worker s in run phase": workers * med(name, "run") - med(name, "task wall"),
        }
    speed = {}
    for kind in ("running cluster", "LocalCluster"):
        one, two = f"{kind}, 1 worker", f"{kind}, 2 workers"
        ratios = sorted(a["wall"] / b["wall"] for a in runs[one] for b in runs[two])
        speed[kind] = {"whole command (median)": med(one, "wall") / med(two, "wall"),
                       "every pair of runs: min": ratios[0], "max": ratios[-1],
                       "run phase (median)": med(one, "run") / med(two, "run"),
                       "CPU inside the tasks: 2 workers / 1 worker": med(two, "task cpu") / med(one, "task cpu")}
    overhead = {}
    for name in ("running cluster, 1 worker", "LocalCluster, 1 worker"):
        overhead[name] = f"{100 * (med(name, 'run') / med('serial', 'run') - 1):.1f} % " \
                         f"({(med(name, 'run') - med('serial', 'run')) / tasks * 1000:.0f} ms per task)"
    mem = {}
    for i, peaks in enumerate(runs["LocalCluster, 2 workers"][-1]["rss"].values()):
        days = [rss for stage, rss in peaks if stage == "day"]
        mem[f"worker {i + 1}"] = {"tasks": len(peaks), "after its first task MB": peaks[0][1],
                                  "after its first day task MB": days[0], "after its last task MB": peaks[-1][1],
                                  "growth from the first day task": peaks[-1][1] / days[0]}
    return {
        "title": f"study run: {RECORDINGS} recordings x {hours:g} h x {SENSORS} sensors at {RATE_HZ:g} Hz "
                 f"(raw CSV; {tasks} tasks), `gyrofree study run` as a child process, median of {repeats}",
        "runs": table,
        "speed-up, 2 workers / 1 worker (goal >= 1.7)": speed,
        "per-task overhead, 1 worker vs serial, run phase (goal <= 5 %)": overhead,
        "worker peak RSS, LocalCluster of 2 workers, last run": mem,
        "outputs identical (serial, 1 and 2 workers, every run)": identical,
        "simulate-study (s)": sim_s,
    }


if __name__ == "__main__":
    from benchmarks.run import render_result

    print(render_result("bench_study", run(*(float(a) for a in sys.argv[1:2]))))
