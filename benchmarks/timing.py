"""Timing helpers shared by the benchmarks: best-of-N wall and CPU time, peak RSS of a child process.

The machine may be shared (other processes competing for the cores), so every measurement reports both
the wall time and the process's CPU time, each the best of several runs, and candidates are measured
interleaved with their baselines so that both see the same share of the machine.
"""

from __future__ import annotations

import os
import resource
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass
class Timing:
    """Best wall and CPU seconds over the runs."""

    wall: float = float("inf")
    cpu: float = float("inf")

    def add(self, wall: float, cpu: float) -> None:
        self.wall = min(self.wall, wall)
        self.cpu = min(self.cpu, cpu)


def measure(fn: Callable[[], Any]) -> tuple[float, float]:
    """Wall and CPU (user + system, all threads of this process) seconds of one call."""
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def interleaved(candidates: dict[str, Callable[[], Any]], repeats: int = 3) -> dict[str, Timing]:
    """Run every candidate once per round, ``repeats`` rounds; best wall and CPU time of each."""
    out = {name: Timing() for name in candidates}
    for _ in range(repeats):
        for name, fn in candidates.items():
            out[name].add(*measure(fn))
    return out


@dataclass
class ChildRun:
    """A finished child process: exit status, wall seconds, CPU seconds, peak resident set size in bytes."""

    returncode: int
    wall: float
    cpu: float
    max_rss: int
    stdout: str
    stderr: str


def run_child(argv: Sequence[str], env: dict[str, str] | None = None, cwd: str | None = None) -> ChildRun:
    """Run ``argv`` and measure it with ``wait4``: its own peak RSS and CPU time (not this process's)."""
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        p = subprocess.Popen(list(argv), stdout=fo, stderr=fe, env=env, cwd=cwd, text=True)
        _, status, ru = os.wait4(p.pid, 0)  # reap it ourselves: wait4 gives the child's own rusage
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    # ru_maxrss is in KiB on Linux
    return ChildRun(p.returncode, wall, ru.ru_utime + ru.ru_stime, int(ru.ru_maxrss) * 1024, out, err)


def rusage_self_maxrss() -> int:
    """Peak RSS of this process in bytes (Linux: ru_maxrss in KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
