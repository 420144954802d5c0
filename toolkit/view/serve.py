"""Opening a written ``.rrd``: the native viewer (``--spawn``) or Rerun's web viewer (``--serve-web``).

Both run the ``rerun`` executable shipped in the ``rerun-sdk`` wheel.  The web viewer and its gRPC server are
bound to ``127.0.0.1`` unless another address is asked for.
"""

from __future__ import annotations

import os
import shutil
import subprocess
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
