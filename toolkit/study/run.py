"""``gyrofree study run``: every recording's convert -> process -> evaluate, as tasks on Dask.

The client submits one :func:`~toolkit.study.tasks.recording_task` per recording: its conversion, and when
that wrote one archive (a recording within one UTC day) its day task right after on the same worker; for a
multi-day recording, as its conversion finishes, one :func:`~toolkit.study.tasks.day_task` per UTC day.
Tasks run on a ``dask.distributed`` cluster: a ``LocalCluster`` of one single-threaded worker process per
core (or ``workers``), or an existing scheduler at ``scheduler``.  ``serial`` runs the same task functions in
this process, one after the other (for debugging, and as the reference the Dask runs must equal byte for
byte).

A task that fails is reported and its recording's later tasks are not submitted; all others go on.  When a
worker dies mid-task, Dask reschedules the task on another worker; outputs appear atomically and manifests
last, so a killed run (client, worker or all) leaves only complete outputs, and running again computes only
what is missing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from toolkit.errors import UserError
from toolkit.study.config import RecordingSpec, Study
from toolkit.study.tasks import CONVERT, TaskResult, day_task, recording_task


@dataclass
class RunSummary:
    """What a study run did: every task's result, and where it ran."""

    results: list[TaskResult] = field(default_factory=list)
    cluster: str = ""
    """``serial``, ``LocalCluster(n workers)`` or the scheduler's address."""
    dashboard: str | None = None
    seconds: float = 0.0

    @property
    def failed(self) -> list[TaskResult]:
        return [r for r in self.results if not r.ok]

    @property
    def ok(self) -> bool:
        return not self.failed

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)


Listener = Callable[[str, Any], None]
"""``listener(event, payload)``: ``("started", RunSummary)`` once the cluster is up, ``("total", n)``
when the number of known tasks grows, ``("result", TaskResult)`` as each finishes."""


# Dask settings for the workers a study runs on (measured on a 1-hour, 3-sensor recording's two tasks:
# 2.25 s inside a default ``dask worker`` against 1.74 s called directly).  Dask's statistical profiler
# samples the task's thread every 10 ms (~12 % of the task's time), and the nanny's default
# ``MALLOC_TRIM_THRESHOLD_=65536`` turns off glibc's dynamic mmap threshold, so every large numpy block is
# mmap'd and unmapped again (~10 %, the same in a direct run given that variable).  The thread limits
# (OMP/MKL/OPENBLAS_NUM_THREADS=1) are kept: they cost nothing here and keep workers from oversubscribing.
# Dask's housekeeping polls too: the event-loop tick monitor every 20 ms, the system monitor every 0.5 s, the
# nanny's memory monitor every 0.1 s.  An idle LocalCluster of 2 workers spent 5.8 % of a core on them for
# nothing (10 s idle: 0.15 s CPU per worker, 0.28 s in the process of the scheduler and nannies); at 1 s /
# 5 s / 1 s it spends 1.3 %, which on a 2-core machine is CPU the tasks get back.
WORKER_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


def _quiet(event: str, payload: Any) -> None:
    pass


def local_workers() -> int:
    """Workers of the default LocalCluster: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _follow_up(root: Path, spec: RecordingSpec, results: list[TaskResult]) -> list[tuple[Any, ...]]:
    """The day tasks a finished recording task leads to: one per archive of a conversion that wrote several
    (none when it failed, or when the recording task ran its one day itself)."""
    res = results[0]
    if res.stage != CONVERT or not res.ok or len(results) > 1:
        return []
    return [(day_task, root, spec, a, res.outputs) for a in res.outputs]


def _as_list(res: TaskResult | list[TaskResult]) -> list[TaskResult]:
    return res if isinstance(res, list) else [res]


def _report(summary: RunSummary, listener: Listener, results: list[TaskResult], more: list[tuple[Any, ...]],
            known: int) -> int:
    """Record a finished task's ``results`` and tell ``listener``; ``more`` follow-up tasks and results beyond
    the one counted change the known task count, which is returned (and announced when it changed)."""
    if len(results) > 1 or more:
        known += len(results) - 1 + len(more)
        listener("total", known)
    for res in results:
        summary.results.append(res)
        listener("result", res)
    return known


def run_serial(study: Study, listener: Listener = _quiet) -> RunSummary:
    """Run every task in this process, in order."""
    import time

    t0 = time.perf_counter()
    summary = RunSummary(cluster="serial")
    listener("started", summary)
    queue: list[tuple[RecordingSpec, tuple[Any, ...]]] = [(s, (recording_task, study.root, s))
                                                          for s in study.recordings]
    known = len(queue)
    listener("total", known)
    while queue:
        spec, (fn, *args) = queue.pop(0)
        results = _as_list(fn(*args))
        more = _follow_up(study.root, spec, results)
        queue[0:0] = [(spec, m) for m in more]
        known = _report(summary, listener, results, more, known)
    summary.seconds = time.perf_counter() - t0
    return summary


def run_on_client(study: Study, client: Any, listener: Listener = _quiet, dashboard: bool = True,
                  label: str | None = None) -> RunSummary:
    """Run every task on the Dask cluster behind ``client`` (a ``distributed.Client``); ``dashboard``: report
    the scheduler's dashboard link (when it serves one); ``label`` names the cluster (default: its address)."""
    import time

    from distributed import as_completed

    t0 = time.perf_counter()
    summary = RunSummary(cluster=label or str(getattr(client.scheduler, "address", "")),
                         dashboard=_dashboard(client) if dashboard else None)
    listener("started", summary)
    specs: dict[str, RecordingSpec] = {}
    pending = as_completed()
    n = 0
    for spec in sorted(study.recordings, key=_input_bytes, reverse=True):  # longest first: a short task ends it
        fut = client.submit(recording_task, study.root, spec, pure=False,
                            key=f"recording-{spec.key}-{os.urandom(4).hex()}")
        specs[fut.key] = spec
        pending.add(fut)
        n += 1
    listener("total", n)
    for fut in pending:
        spec = specs.pop(fut.key)
        results = _result(fut, spec)
        fut.release()  # read: when its worker dies later, Dask must not compute it again for us
        more = _follow_up(study.root, spec, results)
        for fn, *args in more:
            name = Path(args[2]["path"]).name
            # ahead of the recordings still queued: a day task is the longer kind, better not left for the end
            f2 = client.submit(fn, *args, pure=False, key=f"day-{spec.subject}-{name}-{os.urandom(4).hex()}",
                               priority=1)
            specs[f2.key] = spec
            pending.add(f2)
        n = _report(summary, listener, results, more, n)
    summary.seconds = time.perf_counter() - t0
    return summary


def _input_bytes(spec: RecordingSpec) -> int:
    """Size of a recording's raw files: what its tasks' time is proportional to."""
    return sum(p.stat().st_size for p in spec.inputs if p.is_file())


def _result(fut: Any, spec: RecordingSpec) -> list[TaskResult]:
    """The task's own results, or a failed one when Dask could not run it (e.g. its workers kept dying)."""
    try:
        return _as_list(fut.result())
    except Exception as e:  # KilledWorker, CancelledError, a worker's broken environment
        stage = "day" if str(fut.key).startswith("day-") else "convert"
        return [TaskResult(stage, spec.key, spec.session, status="failed", error=f"{type(e).__name__}: {e}")]


def _dashboard(client: Any) -> str | None:
    """The dashboard's link, when the scheduler serves one (bokeh is installed and it was not disabled)."""
    try:
        if not client.scheduler_info().get("services", {}).get("dashboard"):
            return None
        import bokeh  # noqa: F401 - without it the scheduler serves no dashboard pages

        return str(client.dashboard_link)
    except Exception:
        return None


def run_study(study: Study | Callable[[], Study], *, scheduler: str | None = None, workers: int | None = None,
              serial: bool = False, dashboard: bool = True, listener: Listener = _quiet) -> RunSummary:
    """Run the whole study: in this process (``serial``), on an existing cluster (``scheduler``, e.g.
    ``tcp://host:8786``), or on a LocalCluster of ``workers`` single-threaded processes (default: one per
    core), with Dask's dashboard on a free port unless ``dashboard`` is False.  ``study`` may be the function
    that loads it (:func:`~toolkit.study.config.load_study`): with a LocalCluster it is called while the
    workers start, so that its checks (they import the estimators, numba) are not added to their start-up."""
    if serial and scheduler:
        raise UserError("serial: runs in this process; it cannot also use a scheduler")
    if not scheduler and not serial:
        return _run_local(study, workers or local_workers(), dashboard, listener)
    study = study if isinstance(study, Study) else study()
    if serial:
        return run_serial(study, listener)
    from distributed import Client

    try:
        client = Client(scheduler, timeout="20s")
    except OSError as e:
        raise UserError(f"scheduler {scheduler}: cannot connect ({e})") from None
    try:
        if not client.scheduler_info().get("workers"):
            try:
                client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                raise UserError(f"scheduler {scheduler}: no worker joined within 60 s; start some with "
                                f"`dask worker {scheduler}`") from None
        return run_on_client(study, client, listener)
    finally:
        client.close()


def _run_local(study: Study | Callable[[], Study], n: int, dashboard: bool, listener: Listener) -> RunSummary:
    """:func:`run_study` on a LocalCluster of ``n`` workers, started in a thread while ``study`` loads."""
    from concurrent.futures import ThreadPoolExecutor

    import dask
    from distributed import Client, LocalCluster

    # The scheduler's HTTP server always listens (health checks); a free loopback port, never a fixed 8787
    # that another cluster on the machine may hold.  ``dashboard`` says whether it serves the dashboard.
    # The nanny reads ``pre-spawn-environ`` in this process; the workers get this config from the nanny.
    with dask.config.set(WORKER_CONFIG), ThreadPoolExecutor(1, thread_name_prefix="gyrofree-cluster") as pool:
        starting = pool.submit(LocalCluster, n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": dashboard})
        try:
            loaded = study if isinstance(study, Study) else study()
        except BaseException:
            if starting.exception() is None:  # bad study.toml: the cluster is not needed after all
                starting.result().close()
            raise
        with starting.result() as cluster, Client(cluster) as client:
            return run_on_client(loaded, client, listener, dashboard=dashboard, label=f"LocalCluster({n} workers)")
