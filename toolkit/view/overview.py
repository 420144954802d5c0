"""The overview of a whole recording: per-interval min / mean / max envelopes, kilobytes per sensor-day.

Rerun keeps every logged point in memory, so a week at full rate cannot be shown; the overview can.  The
archive is streamed once, block by block, and reduced into fixed bins of ``interval_ns`` (a minute for long
recordings).  Entities, under ``/overview``:

* ``/overview/signals/<sensor>/<acc|gyr|mag>_norm`` — magnitude envelopes (m/s², rad/s, normalised);
* ``/overview/coverage/<sensor>`` — fraction of the expected samples present in each bin (0 = gap);
* ``/overview/errors/<sensor>/<estimate>/<total|heading|inclination>`` — error-angle envelopes in degrees,
  in the estimate's colour (:mod:`toolkit.view.colors`);
* ``/overview/events/<sensor>/<track>`` (``/overview/events/all/<track>`` for recording-wide tracks) — the
  bins an event interval (a disturbance, a label) touches, drawn as a bar just above the coverage line
  (value ``1.05 + 0.05·k`` for the k-th track, NaN elsewhere).

Each envelope carries three series, min, mean and max; bins without data are NaN, so lines break at gaps.
The last bin is usually cut by the end of the recording: its coverage is counted against the samples expected
up to the last sample, so a complete recording reads 1 to its end.  Memory grows with the number of bins
(4 floats per bin and series), never with the sample count.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.view.bins_kernel import fold, row_norms
from toolkit.view.colors import shades
from toolkit.view.timeline import ROWS_PER_SEND, send_scalars

ENVELOPE = ("min", "mean", "max")
SENSOR_PALETTE = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
                  [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]]
EVENT_COLORS = [[255, 80, 80], [255, 200, 60], [200, 120, 255], [80, 220, 255]]
ALL_SENSORS = "all"
"""Path component of recording-wide event tracks: ``/overview/events/all/<track>``."""


def series_label(path: str) -> tuple[str, str]:
    """``(sensor, label)`` of an overview entity: ``/overview/errors/S0/seed/total`` -> ``("S0", "S0 seed total")``."""
    parts = path.strip("/").split("/")[2:]
    return (parts[0] if parts else ""), " ".join(parts)


def event_overview_path(sensor: str, track: str) -> str:
    return f"/overview/events/{sensor or ALL_SENSORS}/{track}"
NICE_INTERVALS_S = (1, 2, 5, 10, 15, 30, 60)
MAX_BINS_BEFORE_MINUTES = 2000


def auto_interval_ns(span_ns: int) -> int:
    """The smallest of 1, 2, 5, … 60 s giving at most 2000 bins; 60 s for anything longer (a week: 10 080)."""
    for s in NICE_INTERVALS_S:
        if span_ns / (s * 1e9) <= MAX_BINS_BEFORE_MINUTES:
            return s * 10**9
    return 60 * 10**9


class Envelope:
    """min / sum / max / count of one scalar series in fixed time bins."""

    def __init__(self, start_ns: int, interval_ns: int, n_bins: int):
        self.start, self.interval, self.n = int(start_ns), int(interval_ns), int(n_bins)
        self.min = np.full(n_bins, np.inf)
        self.max = np.full(n_bins, -np.inf)
        self.sum = np.zeros(n_bins)
        self.count = np.zeros(n_bins, np.int64)

    def add(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        """Fold time-ordered samples in (NaN values are ignored; samples outside the span are dropped): one
        compiled loop (:func:`toolkit.view.bins_kernel.fold`), numpy's folds for a block holding a zero."""
        v = np.asarray(values, dtype=np.float64)
        t = np.asarray(t_ns, dtype=np.int64)
        if not fold(t, v, self.start, self.interval, self.n, self.min, self.max, self.sum, self.count):
            self.add_numpy(t, v)

    def add_norms(self, t_ns: NDArray[np.int64], rows: NDArray[np.float64]) -> None:
        """:meth:`add` of the rows' Euclidean norms (:func:`toolkit.conventions.row_norm`'s values)."""
        self.add(t_ns, row_norms(np.asarray(rows, dtype=np.float64)))

    def add_numpy(self, t_ns: NDArray[np.int64], v: NDArray[np.float64]) -> None:
        """:meth:`add` with numpy's folds (``reduceat`` per run of one bin, then ``.at``): for blocks holding a
        zero, whose minimum's sign numpy's loops decide, and as the kernel's reference in the tests."""
        b = (t_ns - self.start) // self.interval
        inside = (b >= 0) & (b < self.n) & np.isfinite(v)
        if not inside.any():
            return
        b, v = b[inside], v[inside]
        starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        bins = b[starts]
        np.minimum.at(self.min, bins, np.minimum.reduceat(v, starts))
        np.maximum.at(self.max, bins, np.maximum.reduceat(v, starts))
        np.add.at(self.sum, bins, np.add.reduceat(v, starts))
        np.add.at(self.count, bins, np.diff(np.r_[starts, v.size]))

    def table(self) -> NDArray[np.float64]:
        """(n_bins, 3) min, mean, max; NaN where a bin holds no sample."""
        out = np.full((self.n, 3), np.nan)
        has = self.count > 0
        out[has, 0] = self.min[has]
        out[has, 1] = self.sum[has] / self.count[has]
        out[has, 2] = self.max[has]
        return out

    def bin_times(self) -> NDArray[np.int64]:
        """Start of every bin (ns since the epoch)."""
        return self.start + self.interval * np.arange(self.n, dtype=np.int64)


class Overview:
    """Every envelope of a recording, keyed by entity path; bins cover ``[start_ns, end_ns)``."""

    def __init__(self, start_ns: int, end_ns: int, interval_ns: int | None = None):
        self.start = int(start_ns)
        self.data_end = int(end_ns)
        """End of the data, ``last sample + 1`` ns (the last bin ends later, at :attr:`end`)."""
        self.interval = int(interval_ns or auto_interval_ns(max(int(end_ns) - int(start_ns), 1)))
        self.n_bins = max(1, -(-(int(end_ns) - self.start) // self.interval))
        self.envelopes: dict[str, Envelope] = {}
        self.counts: dict[str, tuple[Envelope, float]] = {}
        self.events: dict[str, NDArray[np.int64]] = {}
        """Event path -> per-bin count of intervals touching the bin."""

    @property
    def end(self) -> int:
        return self.start + self.n_bins * self.interval

    def part(self) -> Overview:
        """An empty overview of the same bins, for one sensor's series (:meth:`merge` adds them back)."""
        return Overview(self.start, self.data_end, self.interval)

    def merge(self, part: Overview) -> None:
        """Add the series of ``part`` (paths this overview does not hold yet), in their order."""
        self.envelopes.update(part.envelopes)
        self.counts.update(part.counts)
        self.events.update(part.events)

    def envelope(self, path: str) -> Envelope:
        if path not in self.envelopes:
            self.envelopes[path] = Envelope(self.start, self.interval, self.n_bins)
        return self.envelopes[path]

    def add(self, path: str, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        self.envelope(path).add(t_ns, values)

    def add_norms(self, path: str, t_ns: NDArray[np.int64], rows: NDArray[np.float64]) -> None:
        """Fold the Euclidean norms of ``rows`` (n, k) in (:meth:`Envelope.add_norms`)."""
        self.envelope(path).add_norms(t_ns, rows)

    def add_samples(self, path: str, t_ns: NDArray[np.int64], rate_hz: float) -> None:
        """Count samples for a coverage series (fraction of ``rate_hz × interval`` expected per bin)."""
        if path not in self.counts:
            self.counts[path] = (Envelope(self.start, self.interval, self.n_bins), float(rate_hz))
        self.counts[path][0].add(t_ns, np.ones(len(t_ns)))

    def add_intervals(self, path: str, start_ns: NDArray[np.int64], end_ns: NDArray[np.int64]) -> None:
        """Mark the bins that the intervals ``[start, end)`` touch (an event track)."""
        if path not in self.events:
            self.events[path] = np.zeros(self.n_bins, np.int64)
        s = np.asarray(start_ns, dtype=np.int64)
        e = np.maximum(np.asarray(end_ns, dtype=np.int64), s + 1)
        b0 = (s - self.start) // self.interval
        b1 = (e - 1 - self.start) // self.interval
        inside = (b1 >= 0) & (b0 < self.n_bins)
        if not inside.any():
            return
        b0 = np.clip(b0[inside], 0, self.n_bins - 1)
        b1 = np.clip(b1[inside], 0, self.n_bins - 1)
        diff = np.zeros(self.n_bins + 1, np.int64)
        np.add.at(diff, b0, 1)
        np.add.at(diff, b1 + 1, -1)
        self.events[path] += np.cumsum(diff[:-1])

    def expected_samples(self, rate_hz: float) -> NDArray[np.float64]:
        """Samples expected per bin at ``rate_hz``: a full interval's worth, and in the last bin those up to the
        end of the data (one per period from the bin's start, the first included)."""
        exp = np.full(self.n_bins, rate_hz * self.interval / 1e9)
        last_start = self.start + (self.n_bins - 1) * self.interval
        tail_ns = self.data_end - 1 - last_start
        if 0 <= tail_ns < self.interval:
            exp[-1] = min(exp[-1], np.floor(tail_ns * rate_hz / 1e9 + 1e-9) + 1.0)
        return exp

    def coverage(self, path: str) -> NDArray[np.float64]:
        """Fraction of the expected samples present in each bin of a coverage series (at most 1)."""
        env, rate = self.counts[path]
        expected = self.expected_samples(rate)
        cov = np.divide(env.count, expected, out=env.count.astype(float), where=expected > 0)
        return np.minimum(cov, 1.0)

    def log(self, rec: rr.RecordingStream, rows: int = ROWS_PER_SEND,
            colors: dict[str, list[int]] | None = None) -> dict[str, int]:
        """Log every envelope, coverage and event series (styles static); returns rows per entity.

        ``colors[source]`` colours the error envelopes of each estimate; signals and coverage take one colour
        per sensor."""
        sent: dict[str, int] = {}
        sensors: dict[str, int] = {}

        def sensor_color(sensor: str) -> list[int]:
            return SENSOR_PALETTE[sensors.setdefault(sensor, len(sensors)) % len(SENSOR_PALETTE)]

        for path, env in self.envelopes.items():
            sensor, label = series_label(path)
            parts = path.strip("/").split("/")
            if parts[1] == "errors" and colors and parts[3] in colors:
                base = colors[parts[3]]
                label = f"{parts[3]} {parts[4]} [deg]"
            else:
                base = sensor_color(sensor)
            rec.log(path, rr.SeriesLines(names=[f"{label} {e}" for e in ENVELOPE], colors=shades(base),
                                         widths=[1.0, 2.0, 1.0]), static=True)
            sent[path] = send_scalars(rec, path, env.bin_times(), env.table(), rows)
        for path in self.counts:
            sensor, _ = series_label(path)
            rec.log(path, rr.SeriesLines(names=[f"{sensor} coverage [fraction]"], colors=[sensor_color(sensor)]),
                    static=True)
            sent[path] = send_scalars(rec, path, self.counts[path][0].bin_times(), self.coverage(path), rows)
        tracks = sorted({p.rsplit("/", 1)[1] for p in self.events})
        for path, hits in self.events.items():
            track = path.rsplit("/", 1)[1]
            k = tracks.index(track)
            rec.log(path, rr.SeriesLines(names=[f"{track} (event)"], colors=[EVENT_COLORS[k % len(EVENT_COLORS)]],
                                         widths=[4.0]), static=True)
            bins = self.start + self.interval * np.arange(self.n_bins, dtype=np.int64)
            marked = hits > 0
            drawn = marked | np.r_[False, marked[:-1]]  # a run of bins is drawn to the start of the next bin
            sent[path] = send_scalars(rec, path, bins, np.where(drawn, 1.05 + 0.05 * k, np.nan), rows)
        return sent
