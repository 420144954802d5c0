"""What every command shares: the error boundary (exit 2, no traceback) and console output."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.text import Text

from toolkit import limits
from toolkit.conventions import parse_time
from toolkit.errors import UserError

__all__ = ["parse_time"]  # time parsing lives in toolkit.conventions; commands import it from here too

F = TypeVar("F", bound=Callable[..., Any])

# Every string gyrofree prints may hold user text (file names, topics, cells, option values): none is ever
# read as rich markup.  Styles are given as (text, style) parts to ``styled``, never as ``[tags]`` in a string.
console = Console(stderr=True, highlight=False, markup=False, emoji=False)
"""Messages and progress go to stderr; stdout is for data (tables, JSON)."""
out = Console(highlight=False, soft_wrap=True, markup=False, emoji=False)


def wide_console(stderr: bool = False, width: int = 120) -> Console:
    """A console for tables when output is piped (no terminal width): as literal as :data:`console`."""
    base = console if stderr else out
    if base.is_terminal:
        return base
    return Console(stderr=stderr, highlight=False, soft_wrap=True, markup=False, emoji=False, width=width)


def styled(*parts: str | tuple[str, str]) -> Text:
    """Literal text with styled pieces: ``styled(("warning:", "yellow"), " ", message)``."""
    return Text.assemble(*parts)


def say(message: str, con: Console | None = None) -> None:
    """Print one message literally (stderr by default)."""
    (con or console).print(Text(message), soft_wrap=True)


def warn(message: str, con: Console | None = None) -> None:
    """``warning: <message>``, the message printed literally."""
    (con or console).print(styled(("warning:", "yellow"), " ", message), soft_wrap=True)


_debug = False


def set_debug(flag: bool) -> None:
    """Called by the root command for ``gyrofree --debug``: tracebacks instead of one-line errors."""
    global _debug
    _debug = bool(flag)


def debug_enabled() -> bool:
    """``gyrofree --debug ...`` (also when invoked in-process) or the environment variable GYROFREE_DEBUG=1."""
    return _debug or os.environ.get("GYROFREE_DEBUG", "") not in ("", "0") or "--debug" in sys.argv


def fail(message: str, code: int = 2) -> None:
    console.print(styled(("error:", "bold red"), " ", message), soft_wrap=True)
    raise typer.Exit(code)


def _flag_names(fn: Callable[..., Any]) -> dict[str, str]:
    """Parameter name -> its command-line flag (``max_lag_s`` -> ``--max-lag``), from the typer options."""
    import inspect

    from typer.models import OptionInfo

    names = {}
    for name, p in inspect.signature(fn).parameters.items():
        if isinstance(p.default, OptionInfo):
            long = [d for d in (p.default.param_decls or ()) if d.startswith("--")]
            names[name] = long[0] if long else name
    return names


def user_errors(fn: F) -> F:
    """Turn bad input into one clear message and exit status 2 (a traceback only with ``--debug``)."""

    flags = _flag_names(fn)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            limits.check_known(kwargs, flags)  # every command's numeric options, before any work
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
