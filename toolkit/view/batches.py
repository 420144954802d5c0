"""Regrouping the archive's ~1-s blocks into larger batches, and pairing two orientation streams in time.

Per-block numpy work costs tens of microseconds of overhead; a week at 50 Hz is 600 000 blocks per sensor and
channel.  Batches of ``rows`` samples keep that overhead negligible while memory stays bounded by ``rows``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np
from numpy.typing import NDArray

from toolkit.model import ImuBlock, OrientationBlock

BATCH_ROWS = 50_000


def batch_imu(blocks: Iterable[ImuBlock], rows: int = BATCH_ROWS) -> Iterator[ImuBlock]:
    """Concatenate consecutive blocks of one sensor into blocks of at least ``rows`` samples (the last may be
    shorter).  A channel missing from some blocks is NaN there."""
    pending: list[ImuBlock] = []
    n = 0
    for b in blocks:
        pending.append(b)
        n += len(b)
        if n >= rows:
            yield _join_imu(pending)
            pending, n = [], 0
    if pending:
        yield _join_imu(pending)


def _join_imu(parts: list[ImuBlock]) -> ImuBlock:
    if len(parts) == 1:
        return parts[0]
    cols = []
    for ch in ("acc", "gyr", "mag"):
        if all(getattr(p, ch) is None for p in parts):
            cols.append(None)
            continue
        cols.append(np.concatenate([getattr(p, ch) if getattr(p, ch) is not None else np.full((len(p), 3), np.nan)
                                    for p in parts]))
    return ImuBlock(parts[0].sensor, np.concatenate([p.t_ns for p in parts]), *cols)


def paired_orientations(est: Iterable[OrientationBlock], ref: Iterable[OrientationBlock],
                        rows: int = BATCH_ROWS) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64],
                                                                   NDArray[np.float64]]]:
    """``(t, q_est, q_ref)`` at the sample times both streams carry, in batches of about ``rows``.

    Both inputs are time-ordered block streams of one sensor; they are read in lockstep, so memory holds at
    most one block beyond the batch on each side.
    """
    it_e, it_r = iter(est), iter(ref)
    te = tr = np.empty(0, np.int64)
    qe = qr = np.empty((0, 4))
    done_e = done_r = False
    out_t: list[NDArray[np.int64]] = []
    out_e: list[NDArray[np.float64]] = []
    out_r: list[NDArray[np.float64]] = []
    n = 0
    while True:
        if te.size == 0 and not done_e:
            b = next(it_e, None)
            if b is None:
                done_e = True
            else:
                te, qe = b.t_ns, b.q
        if tr.size == 0 and not done_r:
            b = next(it_r, None)
            if b is None:
                done_r = True
            else:
                tr, qr = b.t_ns, b.q
        if (te.size == 0 and done_e) or (tr.size == 0 and done_r):
            break
        if te.size == 0 or tr.size == 0:
            continue
        cut = min(int(te[-1]), int(tr[-1]))
        ke = int(np.searchsorted(te, cut, "right"))
        kr = int(np.searchsorted(tr, cut, "right"))
        t, ie, ir = np.intersect1d(te[:ke], tr[:kr], assume_unique=True, return_indices=True)
        if t.size:
            out_t.append(t.astype(np.int64))
            out_e.append(qe[ie])
            out_r.append(qr[ir])
            n += t.size
        te, qe, tr, qr = te[ke:], qe[ke:], tr[kr:], qr[kr:]
        if n >= rows:
            yield np.concatenate(out_t), np.concatenate(out_e), np.concatenate(out_r)
            out_t, out_e, out_r, n = [], [], [], 0
    if out_t:
        yield np.concatenate(out_t), np.concatenate(out_e), np.concatenate(out_r)


class OrientationCursor:
    """Read one orientation stream in consecutive time windows: ``take_until(end)`` returns every sample
    before ``end`` not returned yet.  One streaming pass, no seeking; holds at most one block beyond."""

    def __init__(self, blocks: Iterable[OrientationBlock], sensor: str, source: str):
        self._it = iter(blocks)
        self.sensor, self.source = sensor, source
        self._t = np.empty(0, np.int64)
        self._q = np.empty((0, 4))
        self._done = False

    def take_until(self, end_ns: int) -> OrientationBlock | None:
        ts: list[NDArray[np.int64]] = []
        qs: list[NDArray[np.float64]] = []
        while True:
            if self._t.size == 0:
                b = None if self._done else next(self._it, None)
                if b is None:
                    self._done = True
                    break
                self._t, self._q = b.t_ns, b.q
            k = int(np.searchsorted(self._t, end_ns, "left"))
            ts.append(self._t[:k])
            qs.append(self._q[:k])
            self._t, self._q = self._t[k:], self._q[k:]
            if self._t.size:
                break
        n = sum(x.size for x in ts)
        if n == 0:
            return None
        return OrientationBlock(self.sensor, self.source, np.concatenate(ts), np.concatenate(qs))
