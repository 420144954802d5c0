"""Per-bin min / mean / max of streamed series: how a long full-resolution window is shown at a size that opens.

A day of five sensors at 50 Hz is about 65 million rows at full rate (3–5 GB of ``.rrd``); in 1-s envelopes it
is 86 400 rows per series.  :class:`EnvelopeStream` reduces a time-ordered series arriving in blocks into bins
of ``bin_ns`` on the absolute timeline (a bin is complete once a later sample arrives, so memory holds one
bin beyond the pending rows), sends one row per bin (``min, mean, max`` per column) and one NaN row after
the last bin before a gap (bins further apart than one bin plus 1.5 sample periods), so lines break at gaps.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.view.colors import shades
from toolkit.view.timeline import ROWS_PER_SEND, BufferedRows, send_scalars

ENVELOPE_PARTS = ("min", "mean", "max")


def envelope_names(names: list[str]) -> list[str]:
    """``["acc x"]`` -> ``["acc x min", "acc x mean", "acc x max"]`` (the column order of the rows)."""
    return [f"{n} {p}" for n in names for p in ENVELOPE_PARTS]


def log_envelope_styles(rec: rr.RecordingStream, path: str, names: list[str], colors: list[list[int]]) -> None:
    """Static SeriesLines: three shades of each column's colour, the mean drawn widest."""
    rec.log(path, rr.SeriesLines(names=envelope_names(names), colors=[c for base in colors for c in shades(base)],
                                 widths=[1.0, 1.5, 1.0] * len(names)), static=True)


def reduce_bins(bins: NDArray[np.int64], values: NDArray[np.float64]) -> tuple[NDArray[np.int64],
                                                                               NDArray[np.float64]]:
    """``(unique bins, (m, 3k) min/mean/max per column)`` of time-ordered samples; NaN values are ignored
    (a bin of only NaN gives NaN)."""
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    ub = bins[starts]
    k = values.shape[1]
    out = np.empty((ub.size, 3 * k))
    finite = np.isfinite(values)
    counts = np.add.reduceat(finite.astype(np.int64), starts, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out[:, 0::3] = np.minimum.reduceat(np.where(finite, values, np.inf), starts, axis=0)
        out[:, 2::3] = np.maximum.reduceat(np.where(finite, values, -np.inf), starts, axis=0)
        out[:, 1::3] = np.add.reduceat(np.where(finite, values, 0.0), starts, axis=0) / counts
    empty = np.repeat(counts == 0, 3, axis=1)
    out[empty] = np.nan
    return ub, out


class EnvelopeStream(BufferedRows):
    """Reduce one series (n, k) into bins of ``bin_ns`` as it streams; send the bins in pieces of ``rows``."""

    def __init__(self, rec: rr.RecordingStream, path: str, bin_ns: int, rows: int = ROWS_PER_SEND,
                 period_ns: int = 0):
        super().__init__(rows)
        self.rec, self.path, self.bin_ns = rec, path, int(bin_ns)
        self.max_step = self.bin_ns + int(1.5 * period_ns)
        """Bins further apart than this (one bin plus 1.5 sample periods) have a gap between them."""
        self._held_t = np.empty(0, np.int64)
        self._held_v: NDArray[np.float64] | None = None
        self._last_bin: int | None = None

    def push(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        """Add time-ordered samples (after every sample pushed before); ``values`` (n,) or (n, k)."""
        v = np.asarray(values, dtype=np.float64)
        v = v[:, None] if v.ndim == 1 else v
        if len(t_ns) == 0:
            return
        t = np.asarray(t_ns, dtype=np.int64)
        if self._held_v is not None:
            t, v = np.r_[self._held_t, t], np.vstack([self._held_v, v])
        bins = t // self.bin_ns
        cut = int(np.searchsorted(bins, bins[-1], "left"))  # the last bin may continue in the next block
        self._held_t, self._held_v = t[cut:], v[cut:]
        if cut:
            self._emit(bins[:cut], v[:cut])

    def _emit(self, bins: NDArray[np.int64], v: NDArray[np.float64]) -> None:
        ub, table = reduce_bins(bins, v)
        prev = np.r_[self._last_bin if self._last_bin is not None else ub[0] - 1, ub[:-1]]
        gap = (ub - prev) * self.bin_ns > self.max_step
        if gap.any():  # one NaN row right after the last bin before each gap
            nan_bins = prev[gap] + 1
            ub = np.concatenate([ub, nan_bins])
            table = np.vstack([table, np.full((nan_bins.size, table.shape[1]), np.nan)])
            order = np.argsort(ub, kind="stable")
            ub, table = ub[order], table[order]
        self._last_bin = int(ub[-1])
        self._add(ub * self.bin_ns, table)

    def send_rows(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> int:
        return send_scalars(self.rec, self.path, t_ns, values, self.rows)

    def flush(self) -> None:
        """Emit the held last bin and send everything pending."""
        if self._held_v is not None and self._held_t.size:
            self._emit(self._held_t // self.bin_ns, self._held_v)
        self._held_t, self._held_v = np.empty(0, np.int64), None
        self._send()
