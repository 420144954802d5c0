"""Progress of long commands on stderr: a bar with ETA on a terminal, a log line every so often otherwise.

The library's stages report to a :class:`toolkit.progress.Progress` (see there); a command passes
:func:`cli_progress(quiet)` in the stage's options::

    result = pipeline.evaluate(inputs, EvaluateOptions(..., progress=cli_progress(quiet)))

or, for a loop of its own::

    with progress("simulating", total=n_samples, unit="samples", quiet=quiet) as bar:
        for block in blocks:
            bar.advance(len(block))

Without a terminal (a log file, a pipe, a batch job) a step that takes longer than :data:`LOG_INTERVAL_S`
prints ``evaluating: 1,234,567 / 9,876,543 samples (12 %), 0:00:42 elapsed, about 0:05:06 left`` every
:data:`LOG_INTERVAL_S` and a last line when it ends; ``--quiet`` prints nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.progress import Progress as RichProgress

from toolkit.cli.common import console
from toolkit.progress import SILENT, Progress, Task

LOG_INTERVAL_S = 30.0
"""Seconds between progress lines without a terminal."""


def clock(seconds: float) -> str:
    """``3725.2`` -> ``1:02:05``."""
    s = max(int(round(seconds)), 0)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class BarTask(Task):
    """One rich progress bar (with elapsed time and ETA) on stderr, removed when done."""

    def __init__(self, description: str, total: float | None, unit: str, transient: bool = True):
        # Descriptions hold file and sensor names: formatted literally, never read as markup.
        columns = [TextColumn("{task.description}", style="progress.description", markup=False), BarColumn(),
                   MofNCompleteColumn()]
        if unit:
            columns.append(TextColumn(unit.replace("{", "{{").replace("}", "}}"), markup=False))
        columns += [TimeElapsedColumn(), TimeRemainingColumn()]
        self._p = RichProgress(*columns, console=console, transient=transient)
        self._p.start()
        self._task: TaskID = self._p.add_task(description, total=total)

    enabled = True

    def advance(self, n: float = 1) -> None:
        self._p.advance(self._task, n)

    def update(self, *, completed: float | None = None, total: float | None = None,
               description: str | None = None) -> None:
        self._p.update(self._task, completed=completed, total=total, description=description)

    def log(self, message: str) -> None:
        self._p.console.print(message, highlight=False, markup=False)

    def close(self) -> None:
        self._p.stop()


class LogTask(Task):
    """Progress as plain lines: every ``interval_s`` and, if it printed any, when the step ends; a step shorter
    than ``interval_s`` prints nothing."""

    def __init__(self, description: str, total: float | None, unit: str, interval_s: float = LOG_INTERVAL_S):
        self.description, self.total, self.unit, self.interval_s = description, total, unit, interval_s
        self.done = 0.0
        self.t0 = self._last = time.monotonic()
        self._closed = False
        self.lines = 0

    def _say(self, final: bool = False) -> None:
        elapsed = time.monotonic() - self.t0
        unit = f" {self.unit}" if self.unit else ""
        if self.total:
            pct = 100.0 * self.done / self.total
            line = f"{self.description}: {self.done:,.0f} / {self.total:,.0f}{unit} ({pct:.0f} %)"
        else:
            line = f"{self.description}: {self.done:,.0f}{unit}"
        line += f", {clock(elapsed)} elapsed"
        if final:
            line += ", done"
        elif self.total and self.done > 0 and elapsed > 0:
            line += f", about {clock(elapsed * (self.total - self.done) / self.done)} left"
        console.print(line, markup=False, highlight=False, soft_wrap=True)
        self.lines += 1

    def advance(self, n: float = 1) -> None:
        self.update(completed=self.done + n)

    def update(self, *, completed: float | None = None, total: float | None = None,
               description: str | None = None) -> None:
        if completed is not None:
            self.done = completed
        if total is not None:
            self.total = total
        if description is not None:
            self.description = description
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            self._say()

    def log(self, message: str) -> None:
        console.print(message, markup=False, highlight=False, soft_wrap=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.lines:
                self._say(final=True)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if exc_type is not None:
            self._closed = True  # the error says what happened; no "done" line
        self.close()


class BarProgress(Progress):
    def __init__(self, transient: bool = True):
        self.transient = transient
        """Remove the bar when done (False: leave it, as a record of the run)."""

    def task(self, description: str, total: float | None = None, unit: str = "") -> Task:
        return BarTask(description, total, unit, self.transient)


class LogProgress(Progress):
    def __init__(self, interval_s: float = LOG_INTERVAL_S):
        self.interval_s = interval_s

    def task(self, description: str, total: float | None = None, unit: str = "") -> Task:
        return LogTask(description, total, unit, self.interval_s)


def progress_enabled(quiet: bool) -> bool:
    """Bars are drawn only when not quiet and stderr is a terminal (never into logs or pipes)."""
    return not quiet and sys.stderr.isatty()


def cli_progress(quiet: bool = False, transient: bool = True) -> Progress:
    """What a command shows: nothing with ``--quiet``, bars on a terminal (removed when done unless not
    ``transient``), log lines otherwise."""
    if quiet:
        return SILENT
    return BarProgress(transient) if progress_enabled(quiet) else LogProgress()


@contextmanager
def progress(description: str, total: float | None = None, *, unit: str = "", quiet: bool = False,
             transient: bool = True) -> Iterator[Task]:
    """One step of a command's own loop, shown as :func:`cli_progress` says."""
    with cli_progress(quiet, transient).task(description, total, unit) as task:
        yield task
