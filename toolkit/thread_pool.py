"""Thread pools made on first use and made again in a forked child, and how many cores they may use.

A forked child (multiprocessing's default start method) inherits the parent's pool object but not its
threads: work submitted there would wait forever.  So a :class:`LazyThreadPool` forgets its pool in the
child, which makes its own on first use.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor


def available_cores() -> int:
    """Cores this process's threads may use: the CPUs it may run on (its CPU affinity where the OS reports
    one), at most ``OMP_NUM_THREADS`` when that is set to a positive integer — the limit BLAS and pyarrow's
    thread pool honour, and which Dask's nanny sets to 1 in every worker process so that a cluster of one
    single-threaded worker per core does not oversubscribe the cores.  At 1, gyrofree's helper threads
    (archive decoding, CRC, chunk compression, seed's second thread) leave their work on the caller's thread."""
    n = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    try:
        limit = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        return n
    return min(n, limit) if limit > 0 else n


LOADAVG = "/proc/loadavg"
"""Linux's load average and, as ``running/total``, the tasks runnable at this instant."""


def spare_cores() -> int:
    """Cores with nothing to run at this instant besides the calling thread: the logical cores less the
    runnable tasks that Linux counts in ``/proc/loadavg`` (the caller among them); 0 where it cannot tell.
    A snapshot, for deciding whether a second thread would get a core of its own (as libgomp's
    ``OMP_DYNAMIC`` does with the load average)."""
    try:
        with open(LOADAVG) as f:
            runnable = int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return 0
    return max(0, (os.cpu_count() or 1) - runnable)


class LazyThreadPool:
    """A :class:`~concurrent.futures.ThreadPoolExecutor` of ``workers`` threads named ``name``, made by the first
    :meth:`get` of each process."""

    def __init__(self, workers: int, name: str) -> None:
        self.workers, self.name = workers, name
        self._forget()
        if hasattr(os, "register_at_fork"):
            os.register_at_fork(after_in_child=self._forget)

    def _forget(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def get(self) -> ThreadPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix=self.name)
            return self._pool
