"""Shared detection of usable-but-doubtful data, for every converter.

Data that can be converted but should not be trusted blindly (a sensor that rebooted, duplicated rows,
non-finite runs, values outside any body-worn sensor's range) is converted as recorded, and a warning goes
into :attr:`toolkit.model.RecordingInfo.warnings` (stored in the archive's metadata; the CLI prints it).

Two ways in:

* :func:`check_samples` — one call on a whole channel set (small files), returns warning strings.
* :class:`QualityMonitor` — the same checks block by block for streamed files (memory does not grow with
  the recording); call :meth:`QualityMonitor.update` per block and :meth:`QualityMonitor.warnings` at the end.

Counters: :func:`unwrap_with_reboots` unwraps an ``n``-bit sample counter like
:func:`toolkit.conventions.unwrap_counter` but tells a wrap (the counter passed its maximum) from a reboot
(it jumped back to a small value), :class:`CounterUnwrapper` does the same block by block and also tells late
(swapped) packets within a window from either, and :func:`strictly_increasing` drops repeated or backward time
stamps.

Units: ``t_ns`` int64 ns; acc m/s²; gyr rad/s; mag normalised (|m| ≈ 1) unless ``mag_unit`` says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

ACC_LIMIT = 16 * 9.81 * 1.25
"""|a| above this (m/s², 1.25 × the ±16 g range of the widest body-worn IMUs) cannot be a real sample."""
GYR_LIMIT = np.radians(2000.0) * 1.25
"""|ω| above this (rad/s, 1.25 × ±2000 °/s) cannot be a real sample."""
MAG_LIMIT = 8.0
"""|m| above 8 × the local field (normalised units) is beyond any disturbance a body-worn sensor meets."""


@dataclass
class CounterResult:
    """What :func:`unwrap_with_reboots` found."""

    unwrapped: NDArray[np.int64]
    """Monotone non-decreasing counter; after a reboot it continues one step after the last value before it."""
    wraps: int
    reboots: NDArray[np.int64]
    """Indices of the first sample after each reboot (the counter jumped backwards, not across its maximum)."""
    repeats: NDArray[np.int64]
    """Indices of samples whose counter equals the previous one (duplicated rows)."""
    warnings: list[str] = field(default_factory=list)


def unwrap_with_reboots(counter: ArrayLike, bits: int, *, sensor: str = "", max_forward: int | None = None
                        ) -> CounterResult:
    """Unwrap an unsigned ``bits``-bit counter, telling wraps from reboots.

    A backward step from ``c[i-1]`` to ``c[i]`` is a wrap when the forward distance across the maximum,
    ``(c[i] - c[i-1]) mod 2**bits``, is at most ``max_forward`` (default: half the counter range); otherwise
    the counter jumped back (a sensor reboot or a restarted recording).  The time between the last sample
    before a reboot and the first after it is unknown: the unwrapped counter continues one step after the
    last value, and a warning says so.  Repeated values (duplicated rows) are reported, not removed.
    """
    c = np.asarray(counter, dtype=np.int64)
    mod = np.int64(1) << bits
    if max_forward is None:
        max_forward = int(mod // 2)
    empty = np.empty(0, np.int64)
    if c.size == 0:
        return CounterResult(c.copy(), 0, empty, empty)
    d = np.diff(c)
    back = d < 0
    forward_across = np.mod(d, mod)
    is_wrap = back & (forward_across <= max_forward)
    is_reboot = back & ~is_wrap
    step = np.where(is_wrap, forward_across, d)
    step = np.where(is_reboot, 1, step)
    out = np.concatenate([[c[0]], c[0] + np.cumsum(step)]).astype(np.int64)
    reboots = np.flatnonzero(is_reboot) + 1
    repeats = np.flatnonzero(d == 0) + 1
    res = CounterResult(out, int(np.count_nonzero(is_wrap)), reboots.astype(np.int64), repeats.astype(np.int64))
    who = f"sensor {sensor}: " if sensor else ""
    if reboots.size:
        first = int(reboots[0])
        res.warnings.append(
            f"{who}the sample counter jumps backwards {reboots.size} time(s) (first at sample {first}: "
            f"{int(c[first - 1])} -> {int(c[first])}), which looks like a sensor reboot; the time between is "
            "unknown, so samples after it continue one counter step later (check the recording there)")
    if repeats.size:
        res.warnings.append(f"{who}{repeats.size} sample(s) repeat the previous counter value (duplicated rows, "
                            f"first at sample {int(repeats[0])})")
    return res


class CounterUnwrapper:
    """Unwrap a ``bits``-bit sample counter chunk by chunk, telling wraps from reboots and late packets.

    For a step ``d`` from one row's counter to the next:

    * ``d > 0`` is a step forward (``d - 1`` packets dropped when ``d > 1``), unless it is within
      ``late_window`` of a whole turn (a late packet from just before a wrap): then it is a step back;
    * ``d == 0`` repeats the previous packet;
    * ``-late_window <= d < 0`` is a late (swapped) packet;
    * a larger step back is a **wrap** when the way forward across the maximum, ``d mod 2**bits``, is at most
      ``max_forward`` (default half the range, as :func:`toolkit.conventions.unwrap_counter` would take it), else
      a **reboot** (the counter restarted; the time in between is unknown, so the next row continues
      ``reboot_step`` later), as :func:`converters.quality.unwrap_with_reboots` decides.

    Each call returns the unwrapped counter ``u``, the rows to ``keep`` (those above every earlier row: late
    and repeated packets are dropped, never reordered) and each row's ``step`` from the last kept row
    (1 for the very first row).  Counts of wraps, reboots, late and repeated packets accumulate.
    """

    def __init__(self, bits: int, late_window: int, reboot_step: int = 1, max_forward: int | None = None):
        self.bits = bits
        self.late_window = late_window
        self.max_forward = (1 << (bits - 1)) if max_forward is None else int(max_forward)
        """Longest way forward across the maximum still taken for a wrap (default half the range)."""
        self.reboot_step = int(reboot_step)
        """Counter steps the row after a reboot is placed after the row before it (one sample period in counts
        for a time counter keeps the axis regular; 1 for a packet counter)."""
        self.last_raw: int | None = None
        self.last: int | None = None
        """Unwrapped value of the previous row."""
        self.top: int | None = None
        """Largest unwrapped value kept so far."""
        self.reboots = self.late = self.repeats = 0
        self.chunk_reboots = np.zeros(0, np.int64)
        """Row indices (in the last chunk) where a reboot was taken."""
        self.chunk_late = np.zeros(0, np.int64)
        """Row indices (in the last chunk) of late packets."""
        self.before_first_row: int | None = None
        """Raw counter of the row before the last chunk's first row."""

    @property
    def wraps(self) -> int:
        """How often the kept counter passed its maximum (a late packet across a wrap does not count twice)."""
        return 0 if self.top is None else int(self.top >> self.bits)

    def __call__(self, raw: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        c = np.asarray(raw, dtype=np.int64)
        if c.size == 0:
            z = np.zeros(0, np.int64)
            return z, np.zeros(0, bool), z
        m = np.int64(1) << self.bits
        first_call = self.last_raw is None
        self.before_first_row = self.last_raw
        d = np.diff(c) if first_call else np.diff(c, prepend=self.last_raw)
        back = d < 0
        late = (back & (d >= -self.late_window)) | (d >= m - self.late_window)
        across = np.mod(d, m)
        wrap = back & ~late & (across <= self.max_forward)
        reboot = back & ~late & ~wrap
        step = d.copy()
        step[d >= m - self.late_window] -= m
        step[wrap] = across[wrap]
        step[reboot] = self.reboot_step
        start = int(c[0]) if first_call else int(self.last)  # type: ignore[arg-type]
        u = start + np.cumsum(step)
        if first_call:
            u = np.concatenate([[start], u])
        low = np.iinfo(np.int64).min if self.top is None else self.top
        before = np.maximum.accumulate(np.concatenate([[low], u[:-1]]))
        keep = u > before
        stepped = u - before
        if first_call:
            keep[0] = True
            stepped[0] = 1
        shift = 1 if first_call else 0
        self.chunk_reboots = np.flatnonzero(reboot) + shift
        self.chunk_late = np.flatnonzero(late) + shift
        self.reboots += int(np.count_nonzero(reboot))
        self.late += int(np.count_nonzero(late))
        self.repeats += int(np.count_nonzero(d == 0))
        self.last_raw, self.last = int(c[-1]), int(u[-1])
        self.top = int(max(before[-1], u[-1]))
        return u.astype(np.int64), keep, stepped.astype(np.int64)


def strictly_increasing(t_ns: ArrayLike, previous_ns: int | None = None) -> NDArray[np.bool_]:
    """Mask of samples whose time is later than every earlier one (drops repeats and backward steps).

    ``previous_ns`` is the last time kept from an earlier block, so a stream can be filtered block by block.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return np.zeros(0, bool)
    lo = np.iinfo(np.int64).min if previous_ns is None else int(previous_ns)
    before = np.maximum.accumulate(np.concatenate([[lo], t[:-1]]))
    keep = t > before
    if previous_ns is None:
        keep[0] = True
    return keep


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
    """The checks of :func:`check_samples`, accumulated over a stream of blocks of one sensor."""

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
        with np.errstate(invalid="ignore"):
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


def check_samples(sensor: str, t_ns: ArrayLike, *, acc: ArrayLike | None = None, gyr: ArrayLike | None = None,
                  mag: ArrayLike | None = None, mag_unit: str = "normalised") -> list[str]:
    """Warnings about one sensor's samples (all at once): time going backwards or repeating, duplicated
    rows, NaN/inf runs, and values outside physical ranges (:data:`ACC_LIMIT`, :data:`GYR_LIMIT`,
    :data:`MAG_LIMIT`; pass ``mag_unit`` other than ``normalised`` to skip the magnetometer range check)."""
    m = QualityMonitor(sensor, mag_unit=mag_unit, mag_limit=None if mag_unit == "normalised" else np.inf)
    m.update(t_ns, acc, gyr, mag)
    return m.warnings()
