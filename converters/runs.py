"""Runs of equal values in a stream of chunks -> labelled intervals (label tracks, missing samples, movement)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class RunTracker:
    """Runs of equal integer values across chunks -> half-open intervals ``[first row, first row after)``, or
    ``[first row, last row + period_ns)`` with ``ends_after_last``.

    ``null`` values (no label / not missing / no movement) make no interval.  The run still open at the end
    of the data ends one ``period_ns`` after its last row (:meth:`finish`).
    """

    null: int = 0
    period_ns: int = 0
    ends_after_last: bool = False
    value: int | None = None
    start: int = 0
    last_t: int = 0

    def feed(self, v: NDArray[np.int64], t: NDArray[np.int64]) -> tuple[NDArray, NDArray, NDArray]:
        """Intervals closed within this chunk: ``(starts, ends, values)``."""
        if v.size == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64)
        if self.value is None:
            self.value, self.start = int(v[0]), int(t[0])
        ch = np.flatnonzero(np.diff(v, prepend=self.value))  # rows whose value differs from the row before
        before = np.concatenate([[self.last_t], t[:-1]])  # time of the row before each row
        self.last_t = int(t[-1])
        if ch.size == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64)
        vals = np.concatenate([[self.value], v[ch[:-1]]]).astype(np.int64)
        starts = np.concatenate([[self.start], t[ch[:-1]]]).astype(np.int64)
        ends = (before[ch] + self.period_ns if self.ends_after_last else t[ch]).astype(np.int64)
        self.value, self.start = int(v[ch[-1]]), int(t[ch[-1]])
        keep = vals != self.null
        return starts[keep], ends[keep], vals[keep]

    def finish(self) -> tuple[NDArray, NDArray, NDArray]:
        if self.value is None or self.value == self.null:
            return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.int64)
        return (np.array([self.start], np.int64), np.array([self.last_t + self.period_ns], np.int64),
                np.array([self.value], np.int64))
