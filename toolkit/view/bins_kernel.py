"""Compiled (numba) folds of time-ordered samples into the overview's fixed time bins
(:class:`toolkit.view.overview.Envelope`): one loop per block instead of a numpy pass per operation.

The results are numpy's bit for bit.  :func:`fold` keeps, as :meth:`Envelope.add` did with numpy, the finite
samples inside the span, splits them into runs of one bin and folds each run's min, max, sum and count into
the bins; a run's sum is added exactly as ``np.add.reduceat`` adds it (the first value plus numpy's pairwise
sum of the rest, :func:`_pairwise`).  Runs holding a zero are left to numpy (the sign of a zero minimum
depends on numpy's loops), and so is all of a block holding one.  :func:`row_norms` is
:func:`toolkit.conventions.row_norm` for every row it does not make NaN (rows holding a NaN, which the folds
drop).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_BLOCK = 128
"""numpy's ``PW_BLOCKSIZE``: the largest run summed with eight accumulators before splitting in two."""
_DEPTH = 128
"""Room on :func:`_pairwise`'s stack (halving 2**63 values takes 57 levels)."""


@njit(cache=True, nogil=True)
def _leaf(a, lo, n):  # noqa: ANN001, ANN202
    """numpy's pairwise sum of ``a[lo:lo+n]`` for ``n <= 128``: in order below 8, else eight accumulators."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    m = n - n % 8
    i = 8
    while i < m:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise(a, lo, n):  # noqa: ANN001, ANN202
    """``a[lo:lo+n]`` summed as numpy's pairwise sum (``DOUBLE_pairwise_sum``) sums it: above 128 values the
    sum of the two halves (the first rounded down to a multiple of 8), each summed the same way.  The recursion
    runs on an explicit stack (numba's cache does not load self-recursive functions reliably)."""
    if n <= _BLOCK:
        return _leaf(a, lo, n)
    starts = np.empty(_DEPTH, np.int64)
    sizes = np.empty(_DEPTH, np.int64)
    stage = np.empty(_DEPTH, np.int64)
    sums = np.empty(_DEPTH)
    sp, vp = 1, 0
    starts[0], sizes[0], stage[0] = lo, n, 0
    while sp:
        top = sp - 1
        m = sizes[top]
        if m <= _BLOCK:
            sums[vp] = _leaf(a, starts[top], m)
            vp += 1
            sp -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[top] == 2:  # both halves summed
            sums[vp - 2] = sums[vp - 2] + sums[vp - 1]
            vp -= 1
            sp -= 1
            continue
        first = stage[top] == 0
        stage[top] += 1
        starts[sp] = starts[top] if first else starts[top] + half
        sizes[sp] = half if first else m - half
        stage[sp] = 0
        sp += 1
    return sums[0]


@njit(cache=True, nogil=True)
def fold(t, v, start, interval, n_bins, lo, hi, total, count):  # noqa: ANN001, ANN201
    """Fold samples ``v`` (n,) at times ``t`` (n,) ns into bins ``(t - start) // interval`` of ``[0, n_bins)``:
    ``lo``/``hi`` take each bin's min/max, ``total`` its sum, ``count`` its samples (NaN and infinite values
    and samples outside the bins are skipped).  Returns False, having changed nothing, when a kept sample is
    zero (the caller folds such a block with numpy)."""
    n = t.size
    for i in range(n):
        x = v[i]
        if x == 0.0:
            b = (t[i] - start) // interval
            if 0 <= b < n_bins:
                return False
    run = np.empty(n)
    k = 0
    cur = -1
    for i in range(n + 1):
        b = -1
        if i < n:
            x = v[i]
            if not np.isfinite(x):
                continue
            b = (t[i] - start) // interval
            if b < 0 or b >= n_bins:
                continue
        if b != cur and k:
            mn = run[0]
            mx = run[0]
            for j in range(1, k):
                if run[j] < mn:
                    mn = run[j]
                if run[j] > mx:
                    mx = run[j]
            s = run[0] + _pairwise(run, 1, k - 1) if k > 1 else run[0]
            if mn < lo[cur]:
                lo[cur] = mn
            if mx > hi[cur]:
                hi[cur] = mx
            total[cur] += s
            count[cur] += k
            k = 0
        if i < n:
            cur = b
            run[k] = v[i]
            k += 1
    return True


@njit(cache=True, nogil=True)
def row_norms(v):  # noqa: ANN001, ANN201
    """Euclidean norm of each row of ``v`` (n, k): the rows scaled by their largest absolute component (1 when
    it is zero or infinite), the squares added in column order, the square root taken and scaled back, as
    :func:`toolkit.conventions.row_norm` does; NaN for a row holding a NaN."""
    n, m = v.shape
    out = np.empty(n)
    for i in range(n):
        s = 0.0
        nan = False
        for j in range(m):
            a = abs(v[i, j])
            if np.isnan(a):
                nan = True
            elif a > s:
                s = a
        if nan:
            out[i] = np.nan
            continue
        if not (s > 0.0 and np.isfinite(s)):
            s = 1.0
        u = v[i, 0] / s
        tot = u * u
        for j in range(1, m):
            u = v[i, j] / s
            tot = tot + u * u
        out[i] = np.sqrt(tot) * s
    return out
