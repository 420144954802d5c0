"""Finding gaps in sample times and breaking plotted lines at them.

A *gap* is a step between consecutive samples longer than :data:`GAP_FACTOR` nominal periods.  A plotted
series must not draw a straight line across it, so :func:`break_lines` inserts one NaN row one period after
the last sample before each gap: Rerun's time-series plots leave NaN points out and draw no line through them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

GAP_FACTOR = 1.5


def period_ns(t_ns: NDArray[np.int64], nominal_rate_hz: float | None = None) -> int:
    """Sample period in ns: from the nominal rate when known, else the median step of ``t_ns`` (0 if unknown)."""
    if nominal_rate_hz:
        return int(round(1e9 / float(nominal_rate_hz)))
    d = np.diff(np.asarray(t_ns, dtype=np.int64))
    return int(np.median(d)) if d.size else 0


def find_gaps(t_ns: NDArray[np.int64], period: int, prev_ns: int | None = None) -> tuple[NDArray[np.int64],
                                                                                       NDArray[np.int64]]:
    """Gaps in time-ordered ``t_ns`` (and between ``prev_ns``, the last sample before it, and ``t_ns[0]``).

    Returns ``(last_before, first_after)`` int64 arrays: the sample times that enclose each gap.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if prev_ns is not None and t.size:
        t = np.concatenate([[np.int64(prev_ns)], t])
    if period <= 0 or t.size < 2:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    i = np.flatnonzero(np.diff(t) > GAP_FACTOR * period)
    return t[i], t[i + 1]


def break_lines(t_ns: NDArray[np.int64], values: NDArray[np.float64], period: int,
                prev_ns: int | None = None) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``(t, values)`` with a NaN row inserted one period after the last sample before every gap.

    ``values`` is (n,) or (n, k).  ``prev_ns`` is the last sample time of the previous piece of the same
    series, so a gap at a piece boundary breaks the line too.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    before, _ = find_gaps(t, period, prev_ns)
    if before.size == 0:
        return t, v
    at = before + period
    pos = np.searchsorted(t, at, "left")
    t_out = np.insert(t, pos, at)
    nan = np.full((at.size,) + v.shape[1:], np.nan)
    v_out = np.insert(v, pos, nan, axis=0)
    return t_out, v_out


class GapTracker:
    """Collect the gaps of one sensor's sample times arriving block by block (bounded: gaps only)."""

    def __init__(self, period: int, min_gap_ns: int = 0):
        self.period, self.min_gap_ns = int(period), int(min_gap_ns)
        self._prev: int | None = None
        self._before: list[NDArray[np.int64]] = []
        self._after: list[NDArray[np.int64]] = []
        self.count = 0
        """Every gap seen, also those shorter than ``min_gap_ns`` (which are counted, not kept)."""
        self.missing_ns = 0

    def push(self, t_ns: NDArray[np.int64]) -> None:
        if len(t_ns) == 0:
            return
        before, after = find_gaps(t_ns, self.period, self._prev)
        self._prev = int(t_ns[-1])
        if before.size == 0:
            return
        self.count += int(before.size)
        self.missing_ns += int(np.sum(after - before - self.period))
        keep = (after - before) >= self.min_gap_ns
        self._before.append(before[keep])
        self._after.append(after[keep])

    def gaps(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(last_before, first_after)`` of every kept gap."""
        if not self._before:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        return np.concatenate(self._before), np.concatenate(self._after)
