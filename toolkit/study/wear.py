"""Wear time, completeness and gaps of one sensor, in 15-minute blocks of UTC clock time.

Non-wear follows GGIR's default ("2013") rule (van Hees et al. 2013, PLoS ONE 8(4):e61691; GGIR's
``detect_nonwear_clipping`` with ``windowsizes = c(5, 900, 3600)``, ``sdcriter = 0.013``,
``racriter = 0.05`` and ``g.weardec``'s ``wearthreshold = 2``):

* the recording is cut into 15-minute blocks;
* each block is judged on the 60-minute window centred on it (at the recording's ends the window is moved
  inside, as GGIR does);
* an axis of the accelerometer meets the non-wear criterion when, over that window, its value range is below
  **50 mg** *and* its standard deviation is below **13 mg** (1 mg = 9.80665e-3 m/s²);
* the block is non-wear when **at least 2 of the 3 axes** meet it.

A block without samples is neither worn nor non-wear: it is missing (a gap).  Wear time is the time covered
by the samples of the worn blocks (samples / nominal rate), so gaps never count as wear.

Blocks are aligned to UTC midnight, so a day has 96.  Everything is computed from per-block sufficient
statistics (count, mean, sum of squared deviations, min, max per axis, combined with Chan's formula), one
streaming pass over the samples: memory does not depend on the recording's length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolkit.conventions import NS_PER_S

BLOCK_S = 900
"""GGIR's medium window (ws2): the resolution of the wear classification, seconds."""
WINDOW_S = 3600
"""GGIR's long window (ws): the span each block is judged on, seconds."""
SD_CRITERION_G = 0.013
RANGE_CRITERION_G = 0.05
MIN_AXES = 2
STANDARD_GRAVITY = 9.80665
"""m/s² per g (the definition of 1 g, which is how accelerometers' mg are meant)."""
MIN_GAP_S = 10.0
"""Gaps at least this long are listed as intervals (shorter ones, such as lost packets, are only counted)."""
MAX_GAP_INTERVALS = 10_000

DAY_NS = 86_400 * NS_PER_S
BLOCK_NS = BLOCK_S * NS_PER_S
SUB_S = BLOCK_S // 2
SUB_NS = SUB_S * NS_PER_S


@dataclass
class BlockStats:
    """Sufficient statistics per 7.5-minute half-block (``n`` of them from ``origin_ns``), acc in g.

    Half-blocks, because GGIR centres the 60-minute window on the 15-minute block: it reaches 1.5 blocks
    to either side, i.e. exactly 8 half-blocks.  Sums are of ``acc - shift`` (the sensor's first sample) so
    that the variance does not cancel catastrophically."""

    origin_ns: int
    count: NDArray[np.int64]
    s1: NDArray[np.float64]  # (n, 3) sum of (x - shift)
    s2: NDArray[np.float64]  # (n, 3) sum of (x - shift)^2
    lo: NDArray[np.float64]  # (n, 3)
    hi: NDArray[np.float64]  # (n, 3)
    shift: NDArray[np.float64] | None = None

    @classmethod
    def empty(cls, origin_ns: int, n: int) -> BlockStats:
        return cls(origin_ns, np.zeros(n, np.int64), np.zeros((n, 3)), np.zeros((n, 3)),
                   np.full((n, 3), np.inf), np.full((n, 3), -np.inf))

    def add(self, t_ns: NDArray[np.int64], acc_g: NDArray[np.float64]) -> None:
        """Account for time-ordered samples (acc in g); samples outside the half-blocks are ignored."""
        ok = np.all(np.isfinite(acc_g), axis=1)
        idx = (t_ns - self.origin_ns) // SUB_NS
        ok &= (idx >= 0) & (idx < self.count.size)
        if not ok.any():
            return
        idx, x = idx[ok], acc_g[ok]
        if self.shift is None:
            self.shift = x[0].copy()
        x = x - self.shift
        starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        which = idx[starts]  # unique: the samples are time-ordered
        self.count[which] += np.diff(np.r_[starts, idx.size])
        self.s1[which] += np.add.reduceat(x, starts, axis=0)
        self.s2[which] += np.add.reduceat(x * x, starts, axis=0)
        self.lo[which] = np.minimum(self.lo[which], np.minimum.reduceat(x, starts, axis=0))
        self.hi[which] = np.maximum(self.hi[which], np.maximum.reduceat(x, starts, axis=0))


def pooled(stats: BlockStats, a: int, b: int) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
    """Count, SD (per axis, ddof 1) and range (per axis) of half-blocks ``a .. b-1`` taken together."""
    n = int(stats.count[a:b].sum())
    if n < 2:
        return n, np.full(3, np.nan), np.full(3, np.nan)
    s1 = stats.s1[a:b].sum(axis=0)
    m2 = np.maximum(stats.s2[a:b].sum(axis=0) - s1 * s1 / n, 0.0)
    sd = np.sqrt(m2 / (n - 1))
    rng = stats.hi[a:b].max(axis=0) - stats.lo[a:b].min(axis=0)
    return n, sd, rng


def nonwear_axes(stats: BlockStats, first: int, last: int) -> NDArray[np.int64]:
    """Per 15-minute block, how many axes meet GGIR's non-wear criterion on the 60-minute window centred on
    the block (half-blocks ``2h-3 .. 2h+4``).

    ``first .. last`` (inclusive) are the half-blocks of the recording's first and last samples: near them
    the window is moved inside the recording, as GGIR does.  Blocks outside get 0.
    """
    per = WINDOW_S // SUB_S  # 8 half-blocks per window
    n_blocks = stats.count.size // 2
    out = np.zeros(n_blocks, np.int64)
    for h in range(first // 2, last // 2 + 1):
        a = 2 * h + 1 - per // 2
        a = max(first, min(a, last + 1 - per))
        b = min(a + per, last + 1)
        n, sd, rng = pooled(stats, a, b)
        if n < 2:
            continue
        out[h] = int(np.count_nonzero((rng < RANGE_CRITERION_G) & (sd < SD_CRITERION_G)))
    return out


def sensor_blocks(stats: BlockStats, rate_hz: float, first_ns: int, last_ns: int, lo_block: int,
                  hi_block: int) -> dict[str, Any]:
    """15-minute blocks ``lo_block .. hi_block-1`` of one sensor as JSON-ready lists: the first block's
    start, samples, non-wear axes and flag, worn seconds and completeness (samples / expected samples).

    ``first_ns`` and ``last_ns`` are the sensor's first and last sample in the whole recording."""
    first = int((first_ns - stats.origin_ns) // SUB_NS)
    last = int((last_ns - stats.origin_ns) // SUB_NS)
    axes = nonwear_axes(stats, max(first, 0), min(last, stats.count.size - 1))
    count = stats.count.reshape(-1, 2).sum(axis=1)[lo_block:hi_block]
    axes = axes[lo_block:hi_block]
    nonwear = (axes >= MIN_AXES) & (count > 0)
    worn_s = np.where(~nonwear & (count > 0), count / rate_hz, 0.0) if rate_hz > 0 else np.zeros(count.size)
    expected = rate_hz * BLOCK_S
    return {
        "origin_ns": int(stats.origin_ns + lo_block * BLOCK_NS),
        "block_s": BLOCK_S,
        "samples": count.tolist(),
        "nonwear_axes": axes.tolist(),
        "nonwear": nonwear.tolist(),
        "worn_s": [round(float(v), 6) for v in worn_s],
        "completeness": [round(min(float(c) / expected, 1.0), 6) if expected > 0 else None for c in count],
    }


def gap_intervals(t_ns: NDArray[np.int64], prev_ns: int | None, rate_hz: float, lo_ns: int,
                  hi_ns: int) -> tuple[int, list[list[int]]]:
    """Gaps in time-ordered sample times (steps above 1.5 periods, as the archive writer counts them) that
    end in ``[lo_ns, hi_ns)``: their number, and ``[start_ns, end_ns]`` (the last sample before, the first
    after) of those at least :data:`MIN_GAP_S` long.  ``prev_ns`` is the sample before ``t_ns[0]``."""
    if t_ns.size == 0 or not rate_hz > 0:
        return 0, []
    t = t_ns if prev_ns is None else np.r_[np.int64(prev_ns), t_ns]
    d = np.diff(t)
    ends = t[1:]
    big = np.flatnonzero((d > 1.5e9 / rate_hz) & (ends >= lo_ns) & (ends < hi_ns))
    long = big[d[big] >= MIN_GAP_S * NS_PER_S]
    return int(big.size), [[int(t[i]), int(t[i + 1])] for i in long]


def day_bounds(start_ns: int, end_ns: int) -> tuple[int, int]:
    """UTC midnight at or before ``start_ns`` and at or after ``end_ns`` (half-open, at least one day)."""
    lo = (start_ns // DAY_NS) * DAY_NS
    hi = max(-(-(end_ns + 1) // DAY_NS) * DAY_NS, lo + DAY_NS)
    return int(lo), int(hi)


def wear_summary(archive_paths: list, own_start_ns: int, own_end_ns: int, rate_of: dict[str, float]) -> dict[
        str, dict[str, Any]]:
    """Wear, completeness and gaps per sensor for the UTC days spanned by ``[own_start_ns, own_end_ns]``.

    ``archive_paths`` are all the files of the recording (its other days give the windows at the day's edges
    their full hour, so a day file's result does not depend on where the days were cut); ``rate_of`` maps
    each sensor to its nominal (else observed) rate in Hz.
    """
    from toolkit.archive.reader import Archive
    from toolkit.model import ImuBlock

    day_lo, day_hi = day_bounds(own_start_ns, own_end_ns)
    margin = WINDOW_S * NS_PER_S
    out: dict[str, dict[str, Any]] = {}
    with Archive(archive_paths) as a:
        rec_lo, rec_hi = day_bounds(a.start_ns, a.end_ns)
        n_sub = int((rec_hi - rec_lo) // SUB_NS)
        sensors = [s for s in a.sensor_names if "acc" in (a.sensor(s).channels or ())]
        stats = {s: BlockStats.empty(rec_lo, n_sub) for s in sensors}
        acc: dict[str, dict[str, Any]] = {s: {"gaps": 0, "intervals": [], "prev": None, "first": None, "last": None,
                                              "samples": 0} for s in sensors}
        # One pass over every sensor, a block per channel and chunk (not per one-second message).
        for b in a.iter_blocks(max(rec_lo, day_lo - margin), min(rec_hi, day_hi + margin), per_chunk=True):
            if not isinstance(b, ImuBlock) or b.sensor not in stats or b.acc is None or len(b) == 0:
                continue
            st, c = stats[b.sensor], acc[b.sensor]
            st.add(b.t_ns, b.acc / STANDARD_GRAVITY)
            g, iv = gap_intervals(b.t_ns, c["prev"], float(rate_of.get(b.sensor) or 0.0), day_lo, day_hi)
            c["gaps"] += g
            c["intervals"] += iv[: max(MAX_GAP_INTERVALS - len(c["intervals"]), 0)]
            c["prev"] = int(b.t_ns[-1])
            own = b.t_ns[(b.t_ns >= day_lo) & (b.t_ns < day_hi)]
            if own.size:
                c["first"] = int(own[0]) if c["first"] is None else c["first"]
                c["last"] = int(own[-1])
                c["samples"] += int(own.size)
        lo_block = int((day_lo - rec_lo) // BLOCK_NS)
        hi_block = int((day_hi - rec_lo) // BLOCK_NS)
        for s in sensors:
            whole = a.sensor_stats.get(s, {})
            c = acc[s]
            out[s] = {"samples": c["samples"], "first_ns": c["first"], "last_ns": c["last"], "gaps": c["gaps"],
                      "gap_intervals": c["intervals"],
                      "blocks": sensor_blocks(stats[s], float(rate_of.get(s) or 0.0),
                                              int(whole.get("first_ns") or a.start_ns),
                                              int(whole.get("last_ns") or a.end_ns), lo_block, hi_block)}
    return out
