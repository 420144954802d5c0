"""Time-ordered block streams: regrouping the archive's ~1-s blocks into larger batches, and pairing two
orientation streams on equal timestamps (the one home of that pairing: `view` and `evaluate` both use it).

Per-block numpy work costs tens of microseconds of overhead; a week at 50 Hz is 600 000 blocks per sensor and
channel.  Batches of ``rows`` samples keep that overhead negligible while memory stays bounded by ``rows``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from toolkit.model import ImuBlock, OrientationBlock

B = TypeVar("B", ImuBlock, OrientationBlock)

BATCH_ROWS = 50_000


def advancing(t_ns: NDArray[np.int64], last_ns: int | None) -> NDArray[np.bool_]:
    """Mask of the samples that move time forward: later than ``last_ns`` and than every sample before them.

    A damaged or duplicated block (time going back) would otherwise draw lines backwards, double-count the
    overview and stall the pairing of two streams; its samples are dropped (and counted by the caller).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return np.ones(0, bool)
    first = np.iinfo(np.int64).min if last_ns is None else int(last_ns)
    prev_max = np.maximum.accumulate(np.concatenate([[first], t[:-1]]))
    return t > prev_max


class Dropped:
    """Counts the samples :func:`batch_imu` / :func:`batch_orientation` dropped for not advancing in time."""

    def __init__(self) -> None:
        self.samples = 0


def batch_imu(blocks: Iterable[ImuBlock], rows: int = BATCH_ROWS, dropped: Dropped | None = None) -> Iterator[
        ImuBlock]:
    """Concatenate consecutive blocks of one sensor into blocks of at least ``rows`` samples (the last may be
    shorter), strictly increasing in time (see :func:`advancing`).  A channel missing from some blocks is NaN
    there."""
    return _batched(blocks, rows, dropped, _join_imu, _forward_imu)


def _batched(blocks: Iterable[B], rows: int, dropped: Dropped | None, join: Callable[[list[B]], B],
             forward: Callable[[B, int | None, Dropped | None], tuple[B, int | None]]) -> Iterator[B]:
    """Join consecutive blocks into batches of at least ``rows`` samples, then keep what moves forward."""
    pending: list[B] = []
    n = 0
    last: int | None = None
    for b in blocks:
        pending.append(b)
        n += len(b)
        if n >= rows:
            out, last = forward(join(pending), last, dropped)
            if len(out):
                yield out
            pending, n = [], 0
    if pending:
        out, last = forward(join(pending), last, dropped)
        if len(out):
            yield out


def _forward_imu(b: ImuBlock, last: int | None, dropped: Dropped | None) -> tuple[ImuBlock, int | None]:
    keep = advancing(b.t_ns, last)
    if not keep.all():
        if dropped is not None:
            dropped.samples += int((~keep).sum())
        b = ImuBlock(b.sensor, b.t_ns[keep], *(None if a is None else a[keep] for a in (b.acc, b.gyr, b.mag)))
    return b, (int(b.t_ns[-1]) if len(b) else last)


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


def batch_orientation(blocks: Iterable[OrientationBlock], rows: int = BATCH_ROWS,
                      dropped: Dropped | None = None) -> Iterator[OrientationBlock]:
    """Concatenate consecutive orientation blocks into blocks of at least ``rows`` samples, strictly
    increasing in time (see :func:`advancing`)."""
    return _batched(blocks, rows, dropped, _join_orientation, _forward_orientation)


def _forward_orientation(b: OrientationBlock, last: int | None, dropped: Dropped | None) -> tuple[
        OrientationBlock, int | None]:
    keep = advancing(b.t_ns, last)
    if not keep.all():
        if dropped is not None:
            dropped.samples += int((~keep).sum())
        b = OrientationBlock(b.sensor, b.source, b.t_ns[keep], b.q[keep])
    return b, (int(b.t_ns[-1]) if len(b) else last)


def _join_orientation(parts: list[OrientationBlock]) -> OrientationBlock:
    if len(parts) == 1:
        return parts[0]
    return OrientationBlock(parts[0].sensor, parts[0].source, np.concatenate([p.t_ns for p in parts]),
                            np.concatenate([p.q for p in parts]))


def _common(ta: NDArray[np.int64], tb: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.intp],
                                                                    NDArray[np.intp]]:
    if ta.size == tb.size and np.array_equal(ta, tb):  # the usual case: an estimate at every IMU sample time
        idx = np.arange(ta.size)
        return ta, idx, idx
    t, ia, ib = np.intersect1d(ta, tb, assume_unique=True, return_indices=True)
    return t.astype(np.int64), ia, ib


def paired_orientations(est: Iterable[OrientationBlock], ref: Iterable[OrientationBlock],
                        rows: int = BATCH_ROWS) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64],
                                                                   NDArray[np.float64]]]:
    """``(t, q_est, q_ref)`` at the sample times both streams carry, in batches of about ``rows``.

    Both inputs are time-ordered block streams of one sensor; they are read in lockstep, so memory holds at
    most one block beyond the batch on each side.
    """
    it_e, it_r = iter(batch_orientation(est, rows)), iter(batch_orientation(ref, rows))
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
        t, ie, ir = _common(te[:ke], tr[:kr])
        if t.size:
            out_t.append(t)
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

    def __init__(self, blocks: Iterable[OrientationBlock], sensor: str, source: str, rows: int = BATCH_ROWS):
        self._it = iter(batch_orientation(blocks, rows))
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
