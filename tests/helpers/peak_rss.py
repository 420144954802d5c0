"""``gyrofree`` as a child process that reports its own peak RSS.

wait4's ``ru_maxrss`` of a child carries the test runner's high-water mark across fork/exec, so the child
reads its own ``VmHWM`` (peak RSS of its address space since exec) from ``/proc/self/status`` and writes it
to the file named by ``$GYROFREE_HWM_FILE``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

HWM_ENV = "GYROFREE_HWM_FILE"
GYROFREE = [sys.executable, "-c", (
    "import os\n"
    "from toolkit.cli.main import main\n"
    "try:\n"
    "    main()\n"
    "finally:\n"
    "    hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')]\n"
    "    open(os.environ['" + HWM_ENV + "'], 'w').write(hwm[0] if hwm else '')\n")]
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
