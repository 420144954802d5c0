"""Non-wear (GGIR's 2013 rule), completeness and gaps from per-half-block statistics, checked against a direct
computation on the samples (numpy std/ptp over each block's 60-min window, found by time, not by blocks)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.study.wear import (
    BLOCK_NS,
    DAY_NS,
    SUB_NS,
    BlockStats,
    gap_intervals,
    nonwear_axes,
    sensor_blocks,
)

G = 9.80665
ORIGIN = 19_723 * DAY_NS  # 2024-01-01T00:00Z


def direct_axes(t: np.ndarray, acc_g: np.ndarray, h: int) -> int:
    """GGIR 2013 for block h, from the samples: window of 60 min centred on the block's centre, moved inside
    the recording at its ends (half-block boundaries, as the recording's first/last half-block bound it)."""
    first = (t[0] - ORIGIN) // SUB_NS * SUB_NS + ORIGIN
    last_end = ((t[-1] - ORIGIN) // SUB_NS + 1) * SUB_NS + ORIGIN
    centre = ORIGIN + h * BLOCK_NS + BLOCK_NS // 2
    lo = centre - 30 * 60 * 10**9
    lo = max(first, min(lo, last_end - 60 * 60 * 10**9))
    hi = min(lo + 60 * 60 * 10**9, last_end)
    sel = (t >= lo) & (t < hi)
    x = acc_g[sel]
    if x.shape[0] < 2:
        return 0
    ok = (np.ptp(x, axis=0) < 0.05) & (np.std(x, axis=0, ddof=1) < 0.013)
    return int(ok.sum())


def recording(seed: int, hours: float = 6.0, rate: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Still periods (2 mg noise) and moving periods (0.3 g swings), one axis sometimes quiet while moving."""
    rng = np.random.default_rng(seed)
    n = int(hours * 3600 * rate)
    t = ORIGIN + 3 * BLOCK_NS + 123_000_000 + np.round(np.arange(n) * (1e9 / rate)).astype(np.int64)
    acc = np.tile([0.0, 0.0, 1.0], (n, 1)) + 0.002 * rng.standard_normal((n, 3))
    moving = np.zeros(n, bool)
    for a, b in rng.uniform(0, hours * 3600 * rate, (4, 2)).astype(int):
        moving[min(a, b):min(a, b) + int(rng.uniform(600, 4000) * rate)] = True
    acc[moving, 0] += 0.3 * np.sin(np.arange(moving.sum()) / 3.0)
    acc[moving, 1] += 0.015 * rng.standard_normal(moving.sum())  # SD ~15 mg: just not still
    keep = rng.random(n) > 0.01
    return t[keep], acc[keep]


def stats_of(t: np.ndarray, acc_g: np.ndarray, pieces: int) -> BlockStats:
    s = BlockStats.empty(ORIGIN, 2 * 96)
    for part_t, part_a in zip(np.array_split(t, pieces), np.array_split(acc_g, pieces), strict=True):
        s.add(part_t, part_a * 1.0)
    return s


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("pieces", [1, 7, 500])
def test_nonwear_axes_equal_direct_computation(seed: int, pieces: int) -> None:
    t, acc = recording(seed)
    s = stats_of(t, acc, pieces)
    first, last = (int((t[0] - ORIGIN) // SUB_NS)), int((t[-1] - ORIGIN) // SUB_NS)
    got = nonwear_axes(s, first, last)
    want = [direct_axes(t, acc, h) if first // 2 <= h <= last // 2 else 0 for h in range(96)]
    assert got.tolist() == want
    assert 0 < sum(1 for w in want if w >= 2) < len([w for w in want if w])  # both classes occur


def test_still_sensor_is_not_worn_and_moving_is() -> None:
    n = 4 * 3600
    t = ORIGIN + np.arange(n, dtype=np.int64) * 10**9  # 1 Hz, 00:00-04:00
    acc = np.tile([0.0, 0.0, 1.0], (n, 1))
    acc[:, 0] += np.where(np.arange(n) < 2 * 3600, 0.1 * np.sin(np.arange(n)), 0.0)  # x moves 00-02 h
    acc[:, 1] += np.where(np.arange(n) < 2 * 3600, 0.1 * np.cos(np.arange(n)), 0.0)  # y too
    s = stats_of(t, acc, 3)
    b = sensor_blocks(s, 1.0, int(t[0]), int(t[-1]), 0, 96)
    # Blocks whose centred hour (moved inside the recording at its end) is still: 02:30-04:00.
    assert [i for i, x in enumerate(b["nonwear"]) if x] == list(range(10, 16))
    assert b["nonwear_axes"][:8] == [1] * 8  # z is still the whole time; x and y move
    assert b["samples"][:16] == [900] * 16 and sum(b["samples"]) == n
    assert b["completeness"][0] == 1.0 and b["completeness"][20] == 0.0
    assert sum(b["worn_s"]) == pytest.approx(10 * 900.0)  # worn: samples / rate of the worn blocks


def test_empty_block_is_neither_worn_nor_nonwear() -> None:
    t = ORIGIN + np.r_[np.arange(0, 3600), np.arange(3 * 3600, 4 * 3600)].astype(np.int64) * 10**9
    acc = np.tile([0.0, 0.0, 1.0], (t.size, 1))
    b = sensor_blocks(stats_of(t, acc, 2), 1.0, int(t[0]), int(t[-1]), 0, 96)
    assert b["samples"][4:12] == [0] * 8
    assert not any(b["nonwear"][4:12]) and sum(b["worn_s"][4:12]) == 0


def test_gap_intervals_by_hand() -> None:
    t = np.array([0, 1, 2, 4, 5, 20, 21, 40], dtype=np.int64) * 10**9  # 1 Hz: steps 2 s, 15 s, 19 s
    n, iv = gap_intervals(t, None, 1.0, 0, 10**12)
    assert n == 3
    assert iv == [[5 * 10**9, 20 * 10**9], [21 * 10**9, 40 * 10**9]]  # >= 10 s listed
    n, iv = gap_intervals(t[3:], 2 * 10**9, 1.0, 10 * 10**9, 10**12)  # only gaps ending from 10 s on
    assert (n, len(iv)) == (2, 2)
