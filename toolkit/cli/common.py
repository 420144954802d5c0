"""What every command shares: the error boundary (exit 2, no traceback) and console output."""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.text import Text

from toolkit import limits
from toolkit.errors import GyrofreeError

F = TypeVar("F", bound=Callable[..., Any])

NO_TTY_WIDTH = 10_000
"""Console width when the stream is no terminal (a pipe, a log): wide enough that tables keep their natural
width and paths and URLs are never cut or wrapped, instead of rich's default of 80 columns."""


def make_console(stderr: bool, **kw: Any) -> Console:
    """A console on stdout/stderr: the terminal's width on a terminal, :data:`NO_TTY_WIDTH` otherwise."""
    stream = sys.stderr if stderr else sys.stdout
    tty = getattr(stream, "isatty", lambda: False)()
    return Console(stderr=stderr, highlight=False, markup=False, emoji=False,
                   width=None if tty else NO_TTY_WIDTH, **kw)


# Every string gyrofree prints may hold user text (file names, topics, cells, option values): none is ever
# read as rich markup.  Styles are given as (text, style) parts to ``styled``, never as ``[tags]`` in a string.
console = make_console(stderr=True)
"""Messages and progress go to stderr; stdout is for data (tables, JSON)."""
out = make_console(stderr=False, soft_wrap=True)


def wide_console(stderr: bool = False) -> Console:
    """The console for tables: off a terminal :data:`console`/:data:`out` are already :data:`NO_TTY_WIDTH`
    wide, so a table is never cut to 80 columns."""
    return console if stderr else out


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


FLAGS: dict[str, str] = {
    "start_ns": "--start",
    "end_ns": "--end",
    "rate_hz": "--rate",
    "estimators": "--estimator",
    "estimates": "--estimate",
    "sensors": "--sensor",
    "max_lag_s": "--max-lag",
    "window_s": "--window",
    "keep_personal_metadata": "--keep-personal-metadata",
}
"""Library parameter -> command-line flag, where the flag is not ``--`` + the parameter with ``-`` for ``_``
(a command adds its own with ``user_errors(flags=...)``)."""


def flag_namer(flags: dict[str, str] | None = None) -> Callable[[str], str]:
    """The function naming a library parameter by its flag (the command's own ``flags`` first, then
    :data:`FLAGS`, else ``--`` + the name with ``-`` for ``_``)."""
    table = {**FLAGS, **(flags or {})}
    return lambda parameter: table.get(parameter, "--" + parameter.replace("_", "-"))


class Terminated(BaseException):
    """SIGTERM (``kill``, ``timeout``, a batch scheduler) or SIGHUP during a command.  Raised in the main
    thread like ``KeyboardInterrupt`` (a ``BaseException``, so no ``except Exception`` takes it for an error),
    it unwinds the same way: every writer and output set removes its temporaries."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by signal {signum}")
        self.signum = signum


def _terminate(signum: int, _frame: object) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def stop_signals_unwind() -> Iterator[None]:
    """While the block runs, SIGTERM and SIGHUP raise :class:`Terminated` instead of killing the process on
    the spot (which left ``OUT.incomplete`` behind and made every rerun refuse ``OUT``).  A signal that is
    ignored (``nohup``) or handled already stays so; off the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(sig) is signal.SIG_DFL:
            previous[sig] = signal.signal(sig, _terminate)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def user_errors(fn: F | None = None, *, flags: dict[str, str] | None = None) -> Any:
    """The command's error boundary: the library's typed errors (:mod:`toolkit.errors`) become one message,
    with flags for parameters, and exit status 2; an OSError names its file.  Everything else is a bug and
    keeps its traceback.  ``--debug`` shows tracebacks for all.  Use as ``@user_errors`` or
    ``@user_errors(flags={"split": "--split-rrd"})``."""
    if fn is None:
        return functools.partial(user_errors, flags=flags)
    own = _flag_names(fn)
    name = flag_namer({**own, **(flags or {})})

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            limits.check_known(kwargs, own)  # every command's numeric options, before any work
            with stop_signals_unwind():
                return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except GyrofreeError as e:
            if debug_enabled():
                raise
            fail(e.render(name), e.exit_code)
        except OSError as e:
            if debug_enabled():
                raise
            if e.filename:
                fail(f"{e.filename}: {e.strerror or e}")
            fail(f"a read or write failed: {e.strerror or e} (is the disk full, or a file-size limit reached?)")
        except KeyboardInterrupt:
            fail("interrupted; no output was left behind", 130)
        except Terminated as e:
            fail(f"stopped by signal {e.signum}; no output was left behind", 128 + e.signum)

    return wrapper

