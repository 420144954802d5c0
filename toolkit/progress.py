"""How a long stage tells its caller how far it got, without knowing who is watching.

A stage gets a :class:`Progress` in its options and opens one :class:`Task` per long step::

    with options.progress.task("evaluating", total=n_samples, unit="samples") as task:
        for block in blocks:
            ...
            task.advance(len(block))

The base classes do nothing, so a library call is silent unless its caller passes a progress that shows
something (the command line: a bar on a terminal, periodic log lines otherwise; see
:mod:`toolkit.cli.progress`).
"""

from __future__ import annotations

from types import TracebackType


class Task:
    """One step of known (or unknown, ``total=None``) size; this base ignores everything."""

    def advance(self, n: float = 1) -> None:
        """``n`` more units are done."""

    enabled = False
    """True when something is drawn (a bar)."""

    def update(self, *, completed: float | None = None, total: float | None = None,
               description: str | None = None) -> None:
        """Set the units done, the total (when it becomes known) and/or the description."""

    def log(self, message: str) -> None:
        """A message for whoever watches (printed above a bar); this base drops it."""

    def close(self) -> None:
        """The step is over (also on error)."""

    def __enter__(self) -> Task:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class Progress:
    """Where a stage reports progress; this base shows nothing."""

    def task(self, description: str, total: float | None = None, unit: str = "") -> Task:
        """Start a step called ``description`` (``"evaluating"``) of ``total`` ``unit`` (``"samples"``)."""
        return Task()


SILENT = Progress()
"""The default of every stage: no progress shown."""
