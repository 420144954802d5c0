"""Shared detection of usable-but-doubtful samples, for every converter (run by :func:`converters.boundary.guarded`).

Samples that can be converted but should not be trusted blindly (non-finite runs, values outside any body-worn
sensor's range) are converted as recorded, and a warning goes into :attr:`toolkit.model.RecordingInfo.warnings`
(stored in the archive's metadata; the CLI prints it).  Time that repeats or goes back is the boundary's
guard's (those rows are dropped and counted before they get here).

:class:`QualityMonitor` runs the checks block by block (memory does not grow with the recording): call
:meth:`QualityMonitor.update` per block and :meth:`QualityMonitor.warnings` at the end.

Units: acc m/s²; gyr rad/s; mag normalised (|m| ≈ 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.quality_kernel import channel_doubts

ACC_LIMIT = 16 * 9.81 * 1.25
"""|a| above this (m/s², 1.25 × the ±16 g range of the widest body-worn IMUs) cannot be a real sample."""
GYR_LIMIT = np.radians(2000.0) * 1.25
"""|ω| above this (rad/s, 1.25 × ±2000 °/s) cannot be a real sample."""
MAG_LIMIT = 8.0
"""|m| above 8 × the local field (normalised units) is beyond any disturbance a body-worn sensor meets."""


@dataclass
class ChannelDoubts:
    """What one channel's samples gave to doubt so far (sample indices count from the sensor's first sample)."""

    limit: float
    unit: str
    nonfinite: int = 0
    open_run: int = -1
    """Start of the run of non-finite rows the samples so far end in (-1: none)."""
    longest_run: int = 0
    longest_run_start: int = -1
    over: int = 0
    over_max: float = 0.0
    over_first: int = -1


class QualityMonitor:
    """Doubts about one sensor's samples, accumulated over a stream of blocks: NaN/inf runs, and values outside
    physical ranges (:data:`ACC_LIMIT`, :data:`GYR_LIMIT`, :data:`MAG_LIMIT`)."""

    def __init__(self, sensor: str):
        self.sensor = sensor
        self.n = 0
        self.ch = {"acc": ChannelDoubts(ACC_LIMIT, "m/s²"), "gyr": ChannelDoubts(float(GYR_LIMIT), "rad/s"),
                   "mag": ChannelDoubts(MAG_LIMIT, "× the local field")}

    def update(self, t_ns: ArrayLike, acc: ArrayLike | None = None, gyr: ArrayLike | None = None,
               mag: ArrayLike | None = None) -> None:
        """Add one block: ``t_ns`` (n,), each channel (n, 3) or None."""
        for name, v in (("acc", acc), ("gyr", gyr), ("mag", mag)):
            if v is not None:
                self._channel(self.ch[name], np.asarray(v, dtype=np.float64))
        self.n += int(np.size(t_ns))

    def _channel(self, c: ChannelDoubts, v: NDArray[np.float64]) -> None:
        nonfinite, c.open_run, run, start, over, top, first = channel_doubts(v, c.limit, self.n, c.open_run)
        c.nonfinite += nonfinite
        if run > c.longest_run:  # the first of the longest (an open one: so far)
            c.longest_run, c.longest_run_start = run, start
        if over:
            c.over_first = self.n + first if c.over_first < 0 else c.over_first
            c.over += over
            c.over_max = max(c.over_max, top)

    def warnings(self) -> list[str]:
        """One line per doubtful finding over everything seen so far (empty when the data look sound)."""
        who = f"sensor {self.sensor}"
        w: list[str] = []
        for name, c in self.ch.items():
            if c.nonfinite:
                w.append(f"{who}: {c.nonfinite} {name} sample(s) are NaN or infinite (longest run "
                         f"{c.longest_run} samples from sample {c.longest_run_start})")
            if c.over:
                w.append(f"{who}: {c.over} {name} sample(s) exceed |{name}| = {c.limit:.4g} {c.unit} (max "
                         f"{c.over_max:.4g}, first at sample {c.over_first}): outside any body-worn sensor's "
                         "range, kept as recorded")
        return w
