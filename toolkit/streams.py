"""Time-ordered block streams: regrouping the archive's ~1-s blocks into larger batches, pairing two
orientation streams on equal timestamps (the one home of that pairing: `view` and `evaluate` both use it), and
the nearest sample of a stream to each time of a grid (`view`'s 3-D body and the OpenSim export).

Per-block numpy work costs tens of microseconds of overhead; a week at 50 Hz is 600 000 blocks per sensor and
channel.  Batches of ``rows`` samples keep that overhead negligible while memory stays bounded by ``rows``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from toolkit.conventions import increasing_mask
from toolkit.model import ImuBlock, OrientationBlock

B = TypeVar("B", ImuBlock, OrientationBlock)

BATCH_ROWS = 50_000


def nearest(t_src: NDArray[np.int64], t_grid: NDArray[np.int64], tol_ns: int) -> tuple[NDArray[np.intp],
                                                                                      NDArray[np.bool_]]:
    """Index of the sample of ``t_src`` (increasing, ns) nearest each grid time (the earlier one on a tie), and
    whether it lies within ``tol_ns``."""
    if t_src.size == 0:
        return np.zeros(t_grid.size, np.intp), np.zeros(t_grid.size, bool)
    i = np.clip(np.searchsorted(t_src, t_grid), 1, max(t_src.size - 1, 1))
    lo = np.clip(i - 1, 0, t_src.size - 1)
    hi = np.clip(i, 0, t_src.size - 1)
    pick = np.where(np.abs(t_src[lo] - t_grid) <= np.abs(t_src[hi] - t_grid), lo, hi)
    return pick, np.abs(t_src[pick] - t_grid) <= tol_ns


class Dropped:
    """Counts the samples :func:`batch_imu` / :func:`batch_orientation` dropped for not advancing in time."""

    def __init__(self) -> None:
        self.samples = 0


def batch_imu(blocks: Iterable[ImuBlock], rows: int = BATCH_ROWS, dropped: Dropped | None = None) -> Iterator[
        ImuBlock]:
    """Concatenate consecutive blocks of one sensor into blocks of at least ``rows`` samples (the last may be
    shorter), strictly increasing in time (see :func:`toolkit.conventions.increasing_mask`).  A channel
    missing from some blocks is NaN there."""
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
    keep = increasing_mask(b.t_ns, last)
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
    increasing in time (see :func:`toolkit.conventions.increasing_mask`)."""
    return _batched(blocks, rows, dropped, _join_orientation, _forward_orientation)


def _forward_orientation(b: OrientationBlock, last: int | None, dropped: Dropped | None) -> tuple[
        OrientationBlock, int | None]:
    keep = increasing_mask(b.t_ns, last)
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


def _common(ta: NDArray[np.int64], tb: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.intp] | slice,
                                                                    NDArray[np.intp] | slice]:
    """The times both carry and where they are in each: indices, or every row (a slice) when equal."""
    if ta.size == tb.size and np.array_equal(ta, tb):  # the usual case: an estimate at every IMU sample time
        return ta, slice(None), slice(None)  # no gather: the batch is copied once, where it is concatenated
    t, ia, ib = np.intersect1d(ta, tb, assume_unique=True, return_indices=True)
    return t.astype(np.int64), ia, ib


class _Pending:
    """An orientation stream, batched (:func:`batch_orientation`), with the samples read but not taken yet
    (``t``, ``q``: at most one batch)."""

    def __init__(self, blocks: Iterable[OrientationBlock], rows: int):
        self._it = iter(batch_orientation(blocks, rows))
        self.t = np.empty(0, np.int64)
        self.q = np.empty((0, 4))
        self._done = False

    def fill(self) -> bool:
        """True when samples are pending, reading the next batch if none are; False at the stream's end."""
        while self.t.size == 0 and not self._done:
            b = next(self._it, None)
            if b is None:
                self._done = True
            else:
                self.t, self.q = b.t_ns, b.q
        return self.t.size > 0

    def take(self, k: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The first ``k`` pending samples, no longer pending."""
        t, q = self.t[:k], self.q[:k]
        self.t, self.q = self.t[k:], self.q[k:]
        return t, q


def paired_orientations(est: Iterable[OrientationBlock], ref: Iterable[OrientationBlock],
                        rows: int = BATCH_ROWS) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64],
                                                                   NDArray[np.float64]]]:
    """``(t, q_est, q_ref)`` at the sample times both streams carry, in batches of about ``rows``.

    Both inputs are time-ordered block streams of one sensor; they are read in lockstep, so memory holds at
    most one block beyond the batch on each side.
    """
    e, r = _Pending(est, rows), _Pending(ref, rows)
    out_t: list[NDArray[np.int64]] = []
    out_e: list[NDArray[np.float64]] = []
    out_r: list[NDArray[np.float64]] = []
    n = 0
    while e.fill() and r.fill():
        cut = min(int(e.t[-1]), int(r.t[-1]))
        te, qe = e.take(int(np.searchsorted(e.t, cut, "right")))
        tr, qr = r.take(int(np.searchsorted(r.t, cut, "right")))
        t, ie, ir = _common(te, tr)
        if t.size:
            out_t.append(t)
            out_e.append(qe[ie])
            out_r.append(qr[ir])
            n += t.size
        if n >= rows:
            yield np.concatenate(out_t), np.concatenate(out_e), np.concatenate(out_r)
            out_t, out_e, out_r, n = [], [], [], 0
    if out_t:
        yield np.concatenate(out_t), np.concatenate(out_e), np.concatenate(out_r)


class OrientationCursor:
    """Read one orientation stream in consecutive time windows: ``take_until(end)`` returns every sample
    before ``end`` not returned yet.  One streaming pass, no seeking; holds at most one block beyond."""

    def __init__(self, blocks: Iterable[OrientationBlock], sensor: str, source: str, rows: int = BATCH_ROWS):
        self._stream = _Pending(blocks, rows)
        self.sensor, self.source = sensor, source

    def take_until(self, end_ns: int) -> OrientationBlock | None:
        ts: list[NDArray[np.int64]] = []
        qs: list[NDArray[np.float64]] = []
        s = self._stream
        while s.fill():
            t, q = s.take(int(np.searchsorted(s.t, end_ns, "left")))
            ts.append(t)
            qs.append(q)
            if s.t.size:
                break
        n = sum(x.size for x in ts)
        if n == 0:
            return None
        return OrientationBlock(self.sensor, self.source, np.concatenate(ts), np.concatenate(qs))
