"""Second implementations of time conventions, written the plain way, for tests to check the real ones against.

The converters unwrap counters with :class:`toolkit.conventions.CounterUnwrapper` (streaming, late packets,
wraps and reboots told apart) and filter time with :func:`toolkit.conventions.increasing_mask`; these are
whole-array versions of the same rules, used only as oracles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


def unwrap_counter(counter: ArrayLike, bits: int) -> NDArray[np.int64]:
    """Every backward step of an unsigned ``bits``-bit counter taken as one wrap:
    ``unwrap_counter([65534, 65535, 0, 1], 16) == [65534, 65535, 65536, 65537]``."""
    c = np.asarray(counter, dtype=np.int64)
    if c.size == 0:
        return c.copy()
    wraps = np.concatenate([[0], np.cumsum(np.diff(c) < 0)]).astype(np.int64)
    return c + wraps * (np.int64(1) << bits)


@dataclass
class CounterResult:
    unwrapped: NDArray[np.int64]
    wraps: int
    reboots: NDArray[np.int64]
    """Indices of the first sample after each reboot."""
    repeats: NDArray[np.int64]
    """Indices of samples whose counter equals the previous one."""


def unwrap_with_reboots(counter: ArrayLike, bits: int) -> CounterResult:
    """A backward step is a wrap when the way forward across the maximum is at most half the range, else a
    reboot after which the counter goes on by one; repeats are reported, not removed."""
    c = np.asarray(counter, dtype=np.int64)
    mod = np.int64(1) << bits
    empty = np.empty(0, np.int64)
    if c.size == 0:
        return CounterResult(c.copy(), 0, empty, empty)
    d = np.diff(c)
    back = d < 0
    across = np.mod(d, mod)
    is_wrap = back & (across <= mod // 2)
    is_reboot = back & ~is_wrap
    step = np.where(is_reboot, 1, np.where(is_wrap, across, d))
    out = np.concatenate([[c[0]], c[0] + np.cumsum(step)]).astype(np.int64)
    return CounterResult(out, int(np.count_nonzero(is_wrap)), np.flatnonzero(is_reboot) + 1,
                         np.flatnonzero(d == 0) + 1)


def increasing_by_loop(t: ArrayLike, last: int | None = None) -> NDArray[np.bool_]:
    """Keep a row when its time is later than every row kept before it (a plain loop)."""
    out = []
    top = last
    for v in np.asarray(t, dtype=np.int64).tolist():
        ok = top is None or v > top
        out.append(ok)
        if ok:
            top = v
    return np.array(out, dtype=bool)


@dataclass
class StreamedCounter:
    unwrapped: list[int]
    keep: list[bool]
    step: list[int]
    """Step from the largest value kept before (1 for the first row)."""
    late: list[int]
    reboots: list[int]
    """Row indices of the late packets and of the rows after a reboot."""
    repeats: int
    top: int


def unwrap_by_loop(raw: ArrayLike, bits: int, late_window: int, reboot_step: int = 1,
                   max_forward: int | None = None) -> StreamedCounter:
    """:class:`toolkit.conventions.CounterUnwrapper`'s documented rule, one row at a time: a step ``d`` from the row
    before is late when ``-late_window <= d < 0`` or ``d >= 2**bits - late_window`` (then taken as ``d - 2**bits``),
    a repeat when 0, a wrap when a larger step back goes forward across the maximum by at most ``max_forward``
    (half the range by default), else a reboot (``reboot_step`` after the row before); a row is kept when it is
    above every row before it."""
    mod = 1 << bits
    forward = mod // 2 if max_forward is None else max_forward
    out = StreamedCounter([], [], [], [], [], 0, 0)
    top = prev_raw = prev = None
    for i, c in enumerate(np.asarray(raw, dtype=np.int64).tolist()):
        if prev_raw is None:
            u = c
        else:
            d = c - prev_raw
            if d >= mod - late_window:
                out.late.append(i)
                d -= mod
            elif -late_window <= d < 0:
                out.late.append(i)
            elif d < 0 and d % mod <= forward:
                d %= mod
            elif d < 0:
                out.reboots.append(i)
                d = reboot_step
            out.repeats += d == 0
            u = prev + d
        out.unwrapped.append(u)
        out.keep.append(top is None or u > top)
        out.step.append(1 if top is None else u - top)
        top = u if top is None else max(top, u)
        prev_raw, prev = c, u
    out.top = top if top is not None else 0
    return out
