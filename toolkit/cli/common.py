"""What every command shares: the error boundary (exit 2, no traceback) and console output."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from toolkit.conventions import parse_time
from toolkit.errors import UserError

__all__ = ["parse_time"]  # time parsing lives in toolkit.conventions; commands import it from here too

F = TypeVar("F", bound=Callable[..., Any])

console = Console(stderr=True, highlight=False)
"""Messages and progress go to stderr; stdout is for data (tables, JSON)."""
out = Console(highlight=False, soft_wrap=True)


_debug = False


def set_debug(flag: bool) -> None:
    """Called by the root command for ``gyrofree --debug``: tracebacks instead of one-line errors."""
    global _debug
    _debug = bool(flag)


def debug_enabled() -> bool:
    """``gyrofree --debug ...`` (also when invoked in-process) or the environment variable GYROFREE_DEBUG=1."""
    return _debug or os.environ.get("GYROFREE_DEBUG", "") not in ("", "0") or "--debug" in sys.argv


def fail(message: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {message}", markup=True, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def user_errors(fn: F) -> F:
    """Turn bad input into one clear message and exit status 2 (a traceback only with ``--debug``)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except UserError as e:
            if debug_enabled():
                raise
            fail(str(e), e.exit_code)
        except OSError as e:
            if debug_enabled():
                raise
            if e.filename:
                fail(f"{e.filename}: {e.strerror or e}")
            fail(f"a read or write failed: {e.strerror or e} (is the disk full, or a file-size limit reached?)")
        except ValueError as e:
            if debug_enabled():
                raise
            fail(f"{e}")
        except KeyboardInterrupt:
            fail("interrupted; no output was left behind", 130)

    return wrapper  # type: ignore[return-value]
