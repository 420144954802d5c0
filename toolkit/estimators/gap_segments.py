"""Feeding a streaming smoother across time gaps: a gap longer than the limit ends the smoother's segment."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray


class SegmentSmoother(Protocol):
    """A streaming smoother: ``push`` rows (acc m/s², mag normalised, sensor frame) and get the quaternions
    ``(w, x, y, z)`` it has finished; ``flush`` ends the current segment and returns the rest."""

    def push(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def flush(self) -> NDArray[np.float64]: ...


def push_across_gaps(core: SegmentSmoother, t: NDArray[np.int64] | None, acc: NDArray[np.float64],
                     mag: NDArray[np.float64], last_t: int | None,
                     max_gap_ns: float) -> tuple[NDArray[np.float64], int | None]:
    """Push the rows to ``core``, flushing it at every step of ``t`` (int64 ns) longer than ``max_gap_ns``,
    the step from ``last_t`` (the previous block's last time) included.  Returns the finished quaternions
    and the new ``last_t``.  Without times the rows are pushed as one run."""
    if t is None or acc.shape[0] == 0:
        return core.push(acc, mag), last_t
    t = np.asarray(t, dtype=np.int64)
    prev = np.concatenate([[t[0] if last_t is None else last_t], t[:-1]])
    cuts = np.flatnonzero((t - prev).astype(np.float64) > max_gap_ns)
    out = []
    edges = [0, *cuts.tolist(), t.size]
    for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
        if i0 in cuts:
            out.append(core.flush())
        if i1 > i0:
            out.append(core.push(acc[i0:i1], mag[i0:i1]))
    return (np.concatenate(out) if out else np.empty((0, 4))), int(t[-1])
