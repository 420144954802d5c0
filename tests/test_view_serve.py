"""``view --serve-web`` against the real ``rerun`` binary: the address is printed only once rerun listens, a
bad address exits non-zero with rerun's message, and SIGTERM stops the rerun child (its ports free again) and
removes the temporary .rrd."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.view_archives import write_trial

GYROFREE = [sys.executable, "-m", "toolkit.cli.main"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True, check=False)
    return [int(x) for x in out.stdout.split()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return stat.exists() and stat.read_text().split()[2] != "Z"


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_trial(tmp_path_factory.mktemp("serve") / "trial.mcap", seconds=10)


def _env(tmp: Path) -> dict[str, str]:
    home = tmp / "home"
    home.mkdir(exist_ok=True)
    return {**os.environ, "TMPDIR": str(tmp), "HOME": str(home), "COLUMNS": "200"}


def test_a_bad_address_exits_non_zero_with_rerun_s_message(trial: Path, tmp_path: Path) -> None:
    res = subprocess.run([*GYROFREE, "view", str(trial), "--serve-web", "--bind", "256.1.2.3", "--web-port",
                          str(_free_port()), "--grpc-port", str(_free_port())], capture_output=True, text=True,
                         env=_env(tmp_path), timeout=120, check=False)
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "did not start" in out and "rerun exited with status" in out
    assert "serving the web viewer at" not in out
    assert not list(tmp_path.glob("gyrofree-view-*"))  # the temporary .rrd and its folder are gone


def test_sigterm_stops_rerun_frees_its_ports_and_removes_the_temporary_rrd(trial: Path, tmp_path: Path) -> None:
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen([*GYROFREE, "view", str(trial), "--serve-web", "--web-port", str(web), "--grpc-port",
                             str(grpc)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=_env(tmp_path))
    try:
        lines: list[str] = []
        t_end = time.monotonic() + 120
        while time.monotonic() < t_end:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "serving the web viewer at" in line:
                break
        assert any("serving the web viewer at" in x for x in lines), "".join(lines)
        assert _listening(web) and _listening(grpc)  # rerun listens by the time the address is printed
        rerun = _children(proc.pid)
        assert rerun and all(_alive(p) for p in rerun)
        assert len(list(tmp_path.glob("gyrofree-view-*/*.rrd"))) == 1
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, "".join(lines) + rest
    assert "stopped the web viewer" in rest
    assert not any(_alive(p) for p in rerun)
    assert not _listening(web) and not _listening(grpc)
    assert not list(tmp_path.glob("gyrofree-view-*"))
