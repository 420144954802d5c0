"""Compiled (numba) pass of :class:`converters.quality.QualityMonitor` over one block of a channel: the
non-finite rows, their runs and the rows whose norm exceeds a limit, in one loop instead of a numpy pass per
operation (about 2 µs per 1,000 rows against 70 µs).  Same formula as numpy's row norm: the squares summed in
order, then the square root."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def channel_doubts(v, limit, n0, open_run):  # noqa: ANN001, ANN201
    """Doubts about the rows of ``v`` (n, k), sample ``n0 + i`` being row ``i``; ``open_run``: start of the run of
    non-finite rows the samples before ended in (-1: none).

    Returns ``(non-finite rows, open run at the end (-1: none), longest run's length and start (0, -1: no
    run), rows of finite norm above limit, the largest such norm, the first such row (-1: none))``; the runs are
    ``[start, end)`` with a run still open at the end counting its length so far, the first of equal longest.
    """
    nonfinite = 0
    longest = 0
    longest_start = -1
    over = 0
    over_max = 0.0
    over_first = -1
    cur = open_run
    for i in range(v.shape[0]):
        finite = True
        m = 0.0
        for j in range(v.shape[1]):
            finite &= np.isfinite(v[i, j])
            m += v[i, j] * v[i, j]
        if finite:
            if cur >= 0 and i > 0 and n0 + i - cur > longest:  # (a run the block starts after was counted before)
                longest, longest_start = n0 + i - cur, cur
            cur = -1
            m = np.sqrt(m)
            if np.isfinite(m) and m > limit:  # 1e300 squared overflows: not counted, as numpy's norm
                if over_first < 0:
                    over_first = i
                over += 1
                over_max = max(over_max, m)
        else:
            nonfinite += 1
            if cur < 0:
                cur = n0 + i
    if cur >= 0 and n0 + v.shape[0] - cur > longest:
        longest, longest_start = n0 + v.shape[0] - cur, cur
    return nonfinite, cur, longest, longest_start, over, over_max, over_first
