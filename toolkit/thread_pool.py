"""Thread pools made on first use and made again in a forked child.

A forked child (multiprocessing's default start method) inherits the parent's pool object but not its
threads: work submitted there would wait forever.  So a :class:`LazyThreadPool` forgets its pool in the
child, which makes its own on first use.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor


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
