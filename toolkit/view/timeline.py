"""The one timeline of gyrofree's Rerun recordings and columnar sending in bounded pieces.

Every entity is logged on the timestamp timeline :data:`TIMELINE` (ns since the Unix epoch, UTC, sent as
``datetime64[ns]``).  Data go through ``send_columns`` in pieces of at most :data:`ROWS_PER_SEND` rows: never
one ``log`` call per sample, and never a whole recording in one Arrow batch.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.view.options import ROWS_PER_SEND

TIMELINE = "time"
FLUSH_ROWS = 500_000
"""Wait for the recording's writer after this many rows: back-pressure, so data cannot pile up in memory
when the file sink is slower than the archive reader (a loaded machine)."""

_unflushed: dict[int, int] = {}


def time_column(t_ns: NDArray[np.int64]) -> rr.TimeColumn:
    """A timestamp column from int64 ns since the epoch."""
    return rr.TimeColumn(TIMELINE, timestamp=np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]"))


def send_scalars(rec: rr.RecordingStream, path: str, t_ns: NDArray[np.int64], values: NDArray[np.float64],
                 rows: int = ROWS_PER_SEND) -> int:
    """Send ``values`` (n,) or (n, k) as :class:`rr.Scalars` rows at ``t_ns`` (n,); returns rows sent."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    return send_pieces(rec, path, t_ns, lambda sl: rr.Scalars.columns(scalars=values[sl]), rows)


def send_pieces(rec: rr.RecordingStream, path: str, t_ns: NDArray[np.int64],
                make_columns: Callable[[slice], object], rows: int = ROWS_PER_SEND) -> int:
    """Send rows ``[0, n)`` in slices of at most ``rows``; ``make_columns(slice)`` builds the components."""
    n = int(np.asarray(t_ns).shape[0])
    for i in range(0, n, rows):
        sl = slice(i, min(i + rows, n))
        rec.send_columns(path, indexes=[time_column(t_ns[sl])], columns=make_columns(sl))  # type: ignore[arg-type]
        key = id(rec)
        _unflushed[key] = _unflushed.get(key, 0) + (sl.stop - sl.start)
        if _unflushed[key] >= FLUSH_ROWS:
            rec.flush()
            _unflushed[key] = 0
    return n


class BufferedRows:
    """Base of the streams that send rows to Rerun as they arrive in small blocks: rows (times and values)
    are held until at least ``rows`` are pending, then sent together (:meth:`send_rows`), so memory is
    bounded by ``rows`` whatever the length of the series; ``rows_sent`` counts what was sent."""

    def __init__(self, rows: int) -> None:
        self.rows = rows
        self.rows_sent = 0
        self.pending = 0
        self._t: list[NDArray[np.int64]] = []
        self._v: list[NDArray[np.float64]] = []

    def send_rows(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> int:
        """Send these rows now; returns how many rows were sent."""
        raise NotImplementedError

    def _add(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        self._t.append(t_ns)
        self._v.append(values)
        self.pending += int(t_ns.size)
        if self.pending >= self.rows:
            self._send()

    def _send(self) -> None:
        if not self.pending:
            return
        t, v = np.concatenate(self._t), np.concatenate(self._v)
        self._t, self._v, self.pending = [], [], 0
        self.rows_sent += self.send_rows(t, v)


class ScalarStream(BufferedRows):
    """Buffer a time-ordered scalar series arriving in small blocks; send it in pieces of ``rows`` rows.

    Lines break at gaps (see :func:`toolkit.view.gaps.break_lines`), also across block and piece boundaries.
    """

    def __init__(self, rec: rr.RecordingStream, path: str, period_ns: int, rows: int = ROWS_PER_SEND):
        super().__init__(rows)
        self.rec, self.path, self.period = rec, path, int(period_ns)
        self._prev: int | None = None

    def push(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        """Add samples (time-ordered, after every sample pushed before)."""
        from toolkit.view.gaps import break_lines

        if len(t_ns) == 0:
            return
        t, v = break_lines(t_ns, values, self.period, self._prev)
        self._prev = int(t_ns[-1])
        self._add(t, v)

    def send_rows(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> int:
        return send_scalars(self.rec, self.path, t_ns, values, self.rows)

    def flush(self) -> None:
        """Send everything pending."""
        self._send()
