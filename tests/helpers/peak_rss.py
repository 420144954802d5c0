"""``gyrofree`` as a child process that reports its own peak RSS.

wait4's ``ru_maxrss`` of a child carries the test runner's high-water mark across fork/exec, so the child
reads its own ``VmHWM`` (peak RSS of its address space since exec) from ``/proc/self/status`` and writes it
to the file named by ``$GYROFREE_HWM_FILE``: the same child command as the benchmarks'
(:data:`benchmarks.timing.GYROFREE`).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

from benchmarks.timing import GYROFREE, HWM_ENV

HAS_PROC = Path("/proc/self/status").exists()
"""Peak RSS is read from /proc (Linux)."""


def run_gyrofree(args: list[str]) -> tuple[int, str]:
    """Run ``gyrofree ARGS``; return its peak RSS in bytes and its stdout (fails on a non-zero exit)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2]) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory() as d:
        env[HWM_ENV] = hwm = os.path.join(d, "hwm")
        r = subprocess.run(GYROFREE + args, capture_output=True, text=True, env=env, check=False)
        assert r.returncode == 0, f"gyrofree {' '.join(args)} failed:\n{r.stderr[-3000:]}"
        return int(Path(hwm).read_text()) * 1024, r.stdout  # VmHWM is in kB
