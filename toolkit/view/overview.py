"""The overview of a whole recording: per-interval min / mean / max envelopes, kilobytes per sensor-day.

Rerun keeps every logged point in memory, so a week at full rate cannot be shown; the overview can.  The
archive is streamed once, block by block, and reduced into fixed bins of ``interval_ns`` (a minute for long
recordings).  Entities, under ``/overview``:

* ``/overview/signals/<sensor>/<acc|gyr|mag>_norm`` — magnitude envelopes (m/s², rad/s, normalised);
* ``/overview/coverage/<sensor>`` — fraction of the expected samples present in each bin (0 = gap);
* ``/overview/errors/<sensor>/<estimate>/<total|heading|inclination>`` — error-angle envelopes in degrees.

Each entity carries three series, min, mean and max; bins without data are NaN, so lines break at gaps.
Memory grows with the number of bins (4 floats per bin and series), never with the sample count.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.view.timeline import ROWS_PER_SEND, send_scalars

ENVELOPE = ("min", "mean", "max")
SENSOR_PALETTE = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
                  [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]]


def envelope_colors(base: list[int]) -> list[list[int]]:
    """min (pale), mean (the colour), max (dark) of one series."""
    b = np.asarray(base, dtype=float)
    return [[int(v) for v in c] for c in (b + (255 - b) * 0.55, b, b * 0.55)]


def series_label(path: str) -> tuple[str, str]:
    """``(sensor, label)`` of an overview entity: ``/overview/errors/S0/seed/total`` -> ``("S0", "S0 seed total")``."""
    parts = path.strip("/").split("/")[2:]
    return (parts[0] if parts else ""), " ".join(parts)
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
        """Fold time-ordered samples in (NaN values are ignored; samples outside the span are dropped)."""
        v = np.asarray(values, dtype=np.float64)
        b = (np.asarray(t_ns, dtype=np.int64) - self.start) // self.interval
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
        self.interval = int(interval_ns or auto_interval_ns(max(int(end_ns) - int(start_ns), 1)))
        self.n_bins = max(1, -(-(int(end_ns) - self.start) // self.interval))
        self.envelopes: dict[str, Envelope] = {}
        self.counts: dict[str, tuple[Envelope, float]] = {}

    @property
    def end(self) -> int:
        return self.start + self.n_bins * self.interval

    def envelope(self, path: str) -> Envelope:
        if path not in self.envelopes:
            self.envelopes[path] = Envelope(self.start, self.interval, self.n_bins)
        return self.envelopes[path]

    def add(self, path: str, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> None:
        self.envelope(path).add(t_ns, values)

    def add_samples(self, path: str, t_ns: NDArray[np.int64], rate_hz: float) -> None:
        """Count samples for a coverage series (fraction of ``rate_hz × interval`` expected per bin)."""
        if path not in self.counts:
            self.counts[path] = (Envelope(self.start, self.interval, self.n_bins), float(rate_hz))
        self.counts[path][0].add(t_ns, np.ones(len(t_ns)))

    def log(self, rec: rr.RecordingStream, rows: int = ROWS_PER_SEND) -> dict[str, int]:
        """Log every envelope and coverage series (styles static); returns rows per entity."""
        sent: dict[str, int] = {}
        sensors: dict[str, int] = {}
        for path, env in self.envelopes.items():
            sensor, label = series_label(path)
            color = SENSOR_PALETTE[sensors.setdefault(sensor, len(sensors)) % len(SENSOR_PALETTE)]
            rec.log(path, rr.SeriesLines(names=[f"{label} {e}" for e in ENVELOPE], colors=envelope_colors(color),
                                         widths=[1.0, 1.5, 1.0]), static=True)
            sent[path] = send_scalars(rec, path, env.bin_times(), env.table(), rows)
        for path, (env, rate) in self.counts.items():
            expected = rate * self.interval / 1e9
            cov = env.count / expected if expected > 0 else env.count.astype(float)
            sensor, _ = series_label(path)
            color = SENSOR_PALETTE[sensors.setdefault(sensor, len(sensors)) % len(SENSOR_PALETTE)]
            rec.log(path, rr.SeriesLines(names=[f"{sensor} coverage [fraction]"], colors=[color]), static=True)
            sent[path] = send_scalars(rec, path, env.bin_times(), np.minimum(cov, 1.0), rows)
        return sent
