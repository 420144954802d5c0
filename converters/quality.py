"""Shared detection of usable-but-doubtful data, for every converter.

Data that can be converted but should not be trusted blindly (a sensor that rebooted, duplicated rows,
non-finite runs, values outside any body-worn sensor's range) is converted as recorded, and a warning goes
into :attr:`toolkit.model.RecordingInfo.warnings` (stored in the archive's metadata; the CLI prints it).

:class:`QualityMonitor` runs the checks block by block (memory does not grow with the recording): call
:meth:`QualityMonitor.update` per block and :meth:`QualityMonitor.warnings` at the end.  Counter unwrapping
and the strictly-increasing time mask are time conventions: :mod:`toolkit.conventions`.

Units: ``t_ns`` int64 ns; acc m/s²; gyr rad/s; mag normalised (|m| ≈ 1) unless ``mag_unit`` says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

ACC_LIMIT = 16 * 9.81 * 1.25
"""|a| above this (m/s², 1.25 × the ±16 g range of the widest body-worn IMUs) cannot be a real sample."""
GYR_LIMIT = np.radians(2000.0) * 1.25
"""|ω| above this (rad/s, 1.25 × ±2000 °/s) cannot be a real sample."""
MAG_LIMIT = 8.0
"""|m| above 8 × the local field (normalised units) is beyond any disturbance a body-worn sensor meets."""


@dataclass
class _Channel:
    limit: float
    unit: str
    nonfinite: int = 0
    run: int = 0
    longest_run: int = 0
    longest_run_start: int = -1
    over: int = 0
    over_max: float = 0.0
    over_first: int = -1


class QualityMonitor:
    """Doubts about one sensor's samples, accumulated over a stream of blocks: time going backwards or
    repeating, duplicated rows, NaN/inf runs, and values outside physical ranges (:data:`ACC_LIMIT`,
    :data:`GYR_LIMIT`, :data:`MAG_LIMIT`)."""

    def __init__(self, sensor: str, *, mag_unit: str = "normalised", mag_limit: float | None = None):
        self.sensor = sensor
        self.n = 0
        self.t_last: int | None = None
        self.backward = 0
        self.backward_first = -1
        self.repeated_t = 0
        self.duplicate_rows = 0
        self.duplicate_first = -1
        self._last_row: NDArray[np.float64] | None = None
        self.ch = {
            "acc": _Channel(ACC_LIMIT, "m/s²"),
            "gyr": _Channel(float(GYR_LIMIT), "rad/s"),
            "mag": _Channel(MAG_LIMIT if mag_limit is None else mag_limit,
                            "× the local field" if mag_unit == "normalised" else mag_unit),
        }

    def update(self, t_ns: ArrayLike, acc: ArrayLike | None = None, gyr: ArrayLike | None = None,
               mag: ArrayLike | None = None) -> None:
        """Add one block: ``t_ns`` (n,), each channel (n, 3) or None."""
        t = np.asarray(t_ns, dtype=np.int64)
        n = t.size
        if n == 0:
            return
        full_t = t if self.t_last is None else np.concatenate([[self.t_last], t])
        d = np.diff(full_t)
        off = self.n - (0 if self.t_last is None else 1)  # sample index of full_t[0]
        back = np.flatnonzero(d < 0)
        if back.size and self.backward_first < 0:
            self.backward_first = int(back[0]) + 1 + off
        self.backward += int(back.size)
        self.repeated_t += int(np.count_nonzero(d == 0))
        chans = {k: (None if v is None else np.asarray(v, dtype=np.float64)) for k, v in
                 (("acc", acc), ("gyr", gyr), ("mag", mag))}
        present = [v for v in chans.values() if v is not None]
        row = np.concatenate([t[:, None].astype(np.float64)] + present, axis=1) if present else t[:, None] * 1.0
        full = row if self._last_row is None or self._last_row.shape[0] != row.shape[1] else \
            np.concatenate([self._last_row[None, :], row])
        same = np.all((full[1:] == full[:-1]) | (np.isnan(full[1:]) & np.isnan(full[:-1])), axis=1)
        dup = np.flatnonzero(same)
        if dup.size and self.duplicate_first < 0:
            self.duplicate_first = int(dup[0]) + 1 + self.n - (full.shape[0] - n)
        self.duplicate_rows += int(dup.size)
        self._last_row = row[-1].copy()
        for name, v in chans.items():
            if v is not None:
                self._channel(self.ch[name], v)
        self.t_last = int(t[-1])
        self.n += n

    def _channel(self, c: _Channel, v: NDArray[np.float64]) -> None:
        bad = ~np.all(np.isfinite(v), axis=1)
        c.nonfinite += int(np.count_nonzero(bad))
        # longest run of non-finite rows, continuing a run from the previous block
        if bad.any():
            edges = np.diff(np.concatenate([[0], bad.view(np.int8), [0]]))
            starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
            lengths = ends - starts
            if starts[0] == 0:
                lengths[0] += c.run
            k = int(np.argmax(lengths))
            if lengths[k] > c.longest_run:
                c.longest_run = int(lengths[k])
                c.longest_run_start = self.n + int(starts[k]) - (c.run if starts[k] == 0 else 0)
            c.run = int(lengths[-1]) if ends[-1] == bad.size else 0
        else:
            c.run = 0
        with np.errstate(invalid="ignore", over="ignore"):  # 1e300 overflows to inf: still "exceeds"
            mag = np.linalg.norm(v, axis=1)
            over = np.flatnonzero(np.isfinite(mag) & (mag > c.limit))  # non-finite rows are counted above
        if over.size:
            if c.over_first < 0:
                c.over_first = self.n + int(over[0])
            c.over += int(over.size)
            c.over_max = max(c.over_max, float(np.max(mag[over])))

    def warnings(self) -> list[str]:
        """One line per doubtful finding over everything seen so far (empty when the data look sound)."""
        who = f"sensor {self.sensor}"
        w: list[str] = []
        if self.backward:
            w.append(f"{who}: time goes backwards {self.backward} time(s) (first at sample {self.backward_first})")
        if self.duplicate_rows:
            w.append(f"{who}: {self.duplicate_rows} duplicated row(s) (same time and values as the row before, "
                     f"first at sample {self.duplicate_first})")
        elif self.repeated_t:
            w.append(f"{who}: {self.repeated_t} sample(s) repeat the previous time stamp")
        for name, c in self.ch.items():
            if c.nonfinite:
                w.append(f"{who}: {c.nonfinite} {name} sample(s) are NaN or infinite (longest run "
                         f"{c.longest_run} samples from sample {c.longest_run_start})")
            if c.over:
                w.append(f"{who}: {c.over} {name} sample(s) exceed |{name}| = {c.limit:.4g} {c.unit} (max "
                         f"{c.over_max:.4g}, first at sample {c.over_first}): outside any body-worn sensor's "
                         "range, kept as recorded")
        return w
