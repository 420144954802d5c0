"""Per-sensor statistics an archive records (``stats.*`` of ``gyrofree.sensor``), measured on the sample
times as they are written (:class:`SensorStats`) — by the writer and by ``doctor --recover``."""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit


@njit(cache=True)
def time_steps(t, last, has_last, threshold):  # noqa: ANN001, ANN201
    """Steps of a block of sample times (and from the previous block's last time, when ``has_last``):
    ``(smallest step inside the block, steps > threshold, their sum, sum of all steps, number of steps)``;
    the smallest step is ``1`` for a block of one sample."""
    min_step = np.int64(1)
    n_big = 0
    big_sum = np.int64(0)
    for i in range(1, t.size):
        d = t[i] - t[i - 1]
        if i == 1 or d < min_step:
            min_step = d
        if d > threshold:
            n_big += 1
            big_sum += d
    total = t[t.size - 1] - t[0]
    n_d = t.size - 1
    if has_last:
        d = t[0] - last
        total += d
        n_d += 1
        if d > threshold:
            n_big += 1
            big_sum += d
    return min_step, n_big, big_sum, total, n_d


class SensorStats:
    """Per-sensor statistics measured while writing: samples, span, observed rate, gaps."""

    def __init__(self, nominal_rate_hz: float | None, message_spans: bool = False):
        self.nominal = nominal_rate_hz
        self.message_spans = message_spans
        """True: ``max_block_ns`` is the longest stored *message* (the writer reports it), not input block."""
        self.samples = 0
        self.first: int | None = None
        self.last: int | None = None
        self.gaps = 0
        self.gap_ns = 0
        self.dt_sum = 0
        self.dt_n = 0
        self.max_block_ns = 0

    def add(self, t: np.ndarray, sensor: str = "") -> None:
        """Account for the block with times ``t``; refuses times that do not increase strictly within it (the
        archive writer checks them from block to block)."""
        if t.size == 0:
            return
        if self.nominal:
            period = 1e9 / self.nominal
        elif self.dt_n:
            period = self.dt_sum / self.dt_n
        else:  # first block without a nominal rate: the median step of what we have
            d = np.diff(t) if self.last is None else np.diff(np.append(self.last, t))
            period = float(np.median(d)) if d.size else 0.0
        thr = 1.5 * period if period > 0 else float(2**62)
        min_step, n_big, big_sum, total, n_d = time_steps(
            t, np.int64(self.last if self.last is not None else 0), self.last is not None, np.float64(thr))
        if t.size > 1 and min_step <= 0:
            raise ValueError(f"sensor {sensor}: sample times must increase strictly within a block")
        if n_d and period > 0:
            self.gaps += int(n_big)
            self.gap_ns += int(big_sum) - int(n_big) * int(round(period))
            self.dt_sum += int(total) - int(big_sum)
            self.dt_n += int(n_d) - int(n_big)
        self.first = int(t[0]) if self.first is None else self.first
        self.last = int(t[-1])
        self.samples += int(t.size)
        if not self.message_spans:
            self.max_block_ns = max(self.max_block_ns, int(t[-1] - t[0]))

    def as_dict(self) -> dict[str, Any]:
        rate = 1e9 * self.dt_n / self.dt_sum if self.dt_sum > 0 else None
        return {
            "samples": self.samples,
            "first_ns": self.first,
            "last_ns": self.last,
            "observed_rate_hz": round(rate, 6) if rate else None,
            "gaps": self.gaps,
            "gap_total_s": round(self.gap_ns / 1e9, 9),
            "max_block_ns": self.max_block_ns,
        }
