"""Timing helpers shared by the benchmarks: best-of-N wall and CPU time, peak RSS of a child process.

The machine may be shared (other processes competing for the cores), so every measurement reports both
the wall time and the process's CPU time, each the best of several runs, and candidates are measured
interleaved with their baselines so that both see the same share of the machine.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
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


# Peak memory of a child: ``ru_maxrss`` from wait4 is not it on Linux — at exec the kernel keeps the
# high-water mark of the memory the child was forked from (the parent's, hundreds of MB for a benchmark
# runner).  So the child reports its own VmHWM (high-water RSS of its address space since exec) itself.
HWM_ENV = "GYROFREE_HWM_FILE"
GYROFREE = [sys.executable, "-c", (
    "import os\n"
    "from toolkit.cli.main import main\n"
    "try:\n"
    "    main()\n"
    "finally:\n"
    "    hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
    "    open(os.environ['" + HWM_ENV + "'], 'w').write(hwm[0] if hwm else '')\n")]
"""``gyrofree`` as a child process that writes its peak RSS (KiB) to the file named by $GYROFREE_HWM_FILE."""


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
    """Run ``argv``; its CPU time comes from ``wait4``, its peak RSS from the child's own VmHWM report when
    it is started with :data:`GYROFREE` (else ``ru_maxrss``, which may include the parent's memory)."""
    env = dict(os.environ if env is None else env)
    env.setdefault("PYTHONPATH", str(Path(__file__).resolve().parent.parent))
    fd, hwm_file = tempfile.mkstemp(prefix="gyrofree-hwm-")
    os.close(fd)
    env[HWM_ENV] = hwm_file
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t0 = time.perf_counter()
        p = subprocess.Popen(list(argv), stdout=fo, stderr=fe, env=env, cwd=cwd, text=True)
        _, status, ru = os.wait4(p.pid, 0)  # reap it ourselves: wait4 gives the child's own rusage
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    text = Path(hwm_file).read_text().strip()
    os.unlink(hwm_file)
    peak_kib = int(text) if text.isdigit() else int(ru.ru_maxrss)  # both KiB on Linux
    return ChildRun(p.returncode, wall, ru.ru_utime + ru.ru_stime, peak_kib * 1024, out, err)


def rusage_self_maxrss() -> int:
    """Peak RSS of this process in bytes (Linux: ru_maxrss in KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
