"""Opening a written ``.rrd``: the native viewer (``--spawn``) or Rerun's web viewer (``--serve-web``).

Both run the ``rerun`` executable shipped in the ``rerun-sdk`` wheel.  The web viewer and its gRPC server are
bound to ``127.0.0.1`` unless another address is asked for.  :func:`serve_web` reports the address only once
rerun listens, fails with rerun's own message when it does not start, and stops the ``rerun`` child (its
whole process group) however it ends: rerun's exit, Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from toolkit.errors import UserError

DEFAULT_BIND = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


def rerun_executable() -> str:
    """Path of the ``rerun`` binary of the installed rerun-sdk (the one matching the SDK's version)."""
    try:
        import rerun_cli
    except ImportError:  # pragma: no cover - rerun-sdk always ships it
        rerun_cli = None
    if rerun_cli is not None:
        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.exists():
            return str(exe)
    found = shutil.which("rerun")
    if not found:
        raise UserError("the rerun viewer executable was not found (is rerun-sdk installed?)")
    return found


def web_command(rrd: Path | list[Path], bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT,
                grpc_port: int = DEFAULT_GRPC_PORT) -> list[str]:
    """Command line hosting the web viewer with ``rrd`` loaded."""
    files = [str(p) for p in (rrd if isinstance(rrd, list) else [rrd])]
    return [rerun_executable(), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port),
            "--port", str(grpc_port), *files]


def web_url(bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT) -> str:
    """The address to open in a browser for :func:`web_command`."""
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}%2Fproxy"


def spawn_viewer(rrd: Path | list[Path]) -> subprocess.Popen:
    """Start the native viewer on ``rrd`` (returns at once; the viewer keeps running)."""
    files = [str(p) for p in (rrd if isinstance(rrd, list) else [rrd])]
    return subprocess.Popen([rerun_executable(), *files], start_new_session=True)


STARTUP_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.settimeout(0.5)
            return s.connect_ex((host, port)) == 0
    except OSError:  # an address that does not resolve: rerun will not listen there either
        return False


def stop_process(proc: subprocess.Popen, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM the child's whole process group (rerun and what it started), SIGKILL after ``timeout_s``."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


class Stopped(Exception):
    """The serving process got SIGTERM (or SIGHUP) while the web viewer ran."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by signal {signum}")
        self.signum = signum


def serve_web(rrd: Path | list[Path], bind: str = DEFAULT_BIND, web_port: int = DEFAULT_WEB_PORT,
              grpc_port: int = DEFAULT_GRPC_PORT, *, on_ready: Callable[[str], None] | None = None,
              startup_timeout_s: float = STARTUP_TIMEOUT_S) -> int:
    """Run Rerun's web viewer on ``rrd`` until it exits or this process is stopped; returns rerun's status.

    ``on_ready(url)`` is called once both ports accept connections.  Raises :class:`UserError` (with rerun's
    own message) when rerun exits before that — a bad address, a port in use — or does not come up within
    ``startup_timeout_s``; raises :class:`Stopped` on SIGTERM/SIGHUP and ``KeyboardInterrupt`` on Ctrl-C.
    Whichever way it ends, the ``rerun`` child and its process group are stopped (its ports are free).
    """
    cmd = web_command(rrd, bind, web_port, grpc_port)
    host = "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind
    previous = {}

    def stop(signum: int, _frame: object) -> None:
        raise Stopped(signum)

    for sig in (signal.SIGTERM, signal.SIGHUP):
        previous[sig] = signal.signal(sig, stop)
    log = tempfile.TemporaryFile()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        t_end = time.monotonic() + startup_timeout_s
        while not (_port_open(host, web_port) and _port_open(host, grpc_port)):
            if proc.poll() is not None:
                log.seek(0)
                said = " ".join(log.read().decode(errors="replace").split())[-600:]
                raise UserError(f"the rerun web viewer did not start on {bind} (web port {web_port}, gRPC port "
                                f"{grpc_port}; rerun exited with status {proc.returncode}): {said or 'no message'}")
            if time.monotonic() > t_end:
                raise UserError(f"the rerun web viewer did not open {host}:{web_port} and :{grpc_port} within "
                                f"{startup_timeout_s:g} s (bind address {bind}); stopped it")
            time.sleep(0.2)
        if on_ready is not None:
            on_ready(web_url(bind, web_port, grpc_port))
        return proc.wait()
    finally:
        stop_process(proc)
        log.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
