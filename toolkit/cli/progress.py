"""Progress bars for long commands: a rich Progress on stderr, silent with ``--quiet`` or without a TTY.

Usage::

    from toolkit.cli.progress import progress

    with progress("simulating", total=n_samples, unit="samples", quiet=quiet) as bar:
        for block in blocks:
            ...
            bar.advance(len(block))

``bar`` always has ``advance(n)``, ``update(completed=..., total=..., description=...)`` and ``log(msg)``;
when progress is disabled they do nothing (``log`` still prints unless quiet), so callers never branch.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from toolkit.cli.common import console


class Bar:
    """Handle on one progress task; a no-op when ``progress`` is None."""

    def __init__(self, progress: Progress | None, task: TaskID | None, quiet: bool):
        self._p = progress
        self._task = task
        self._quiet = quiet

    @property
    def enabled(self) -> bool:
        return self._p is not None

    def advance(self, n: float = 1) -> None:
        if self._p is not None and self._task is not None:
            self._p.advance(self._task, n)

    def update(self, *, completed: float | None = None, total: float | None = None,
               description: str | None = None) -> None:
        if self._p is not None and self._task is not None:
            self._p.update(self._task, completed=completed, total=total, description=description)

    def log(self, message: str) -> None:
        """Print a line above the bar (or plainly on stderr); nothing when quiet."""
        if self._quiet:
            return
        (self._p.console if self._p is not None else console).print(message, highlight=False, markup=False)


def progress_enabled(quiet: bool) -> bool:
    """Bars are drawn only when not quiet and stderr is a terminal (never into logs or pipes)."""
    return not quiet and sys.stderr.isatty()


@contextmanager
def progress(description: str, total: float | None = None, *, unit: str = "", quiet: bool = False,
             transient: bool = True) -> Iterator[Bar]:
    """A progress bar on stderr for one long task; ``total=None`` shows an indeterminate bar."""
    if not progress_enabled(quiet):
        yield Bar(None, None, quiet)
        return
    # Descriptions hold file and sensor names: formatted literally, never read as markup.
    columns = [TextColumn("{task.description}", style="progress.description", markup=False), BarColumn(),
               MofNCompleteColumn()]
    if unit:
        columns.append(TextColumn(unit.replace("{", "{{").replace("}", "}}"), markup=False))
    columns += [TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns, console=console, transient=transient) as p:
        task = p.add_task(description, total=total)
        yield Bar(p, task, quiet)
