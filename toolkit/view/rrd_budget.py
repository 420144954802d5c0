"""The size of a ``.rrd`` before it is written: the resolution chosen by the span and the size budget.

Rerun's web viewer holds the whole recording in memory; a day of five sensors at 50 Hz at full rate is several
GB, which it cannot load.  So a full-resolution window longer than ``full_rate_max_s`` is shown in envelopes
of ``envelope_bin_s`` (min / mean / max per bin, :mod:`toolkit.view.envelopes`), and every file is estimated
before writing from its rows and the bytes Rerun stores per row (:data:`BYTES_PER_ROW`, measured on gyrofree's
recordings: Arrow bytes per row before compression; the file is about :data:`FILE_PER_ARROW` of that).  A
file whose estimate exceeds ``max_rrd_bytes`` is refused with the arithmetic, before anything is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

BYTES_PER_ROW = {"scalar1": 36, "scalar3": 52, "scalar9": 100, "transform": 60, "body": 560}
"""Arrow bytes per row (row id, time, values) measured in gyrofree's ``.rrd`` files (rerun-sdk 0.41):
Scalars of k values take 28 + 8·k; a box transform 60; a stick figure's line strips 560."""
FILE_PER_ARROW = 0.65
"""Measured file size / Arrow bytes (LZ4-compressed chunks): 74.2 MB / 118.9 MB for a 10-min, 5-sensor trial."""


def scalar_row(k: int) -> int:
    return 28 + 8 * k


@dataclass
class SizeEstimate:
    """Rows and bytes of one ``.rrd``, by part, with the arithmetic in words."""

    parts: dict[str, tuple[float, int, str]] = field(default_factory=dict)
    """part -> (rows, bytes per row, how the rows were counted)."""

    def add(self, part: str, rows: float, bytes_per_row: int, how: str) -> None:
        if rows > 0:
            self.parts[part] = (rows, bytes_per_row, how)

    @property
    def arrow_bytes(self) -> float:
        return sum(r * b for r, b, _ in self.parts.values())

    @property
    def file_bytes(self) -> float:
        return self.arrow_bytes * FILE_PER_ARROW

    def explain(self) -> str:
        """``signals: 5 sensors × 3 channels × 86 400 s × 50 Hz = 64.8 M rows × 52 B = 3.37 GB; …``."""
        items = [f"{name}: {how} = {_count(rows)} rows × {b} B = {size_text(rows * b)}"
                 for name, (rows, b, how) in self.parts.items()]
        return "; ".join(items) + f"; total {size_text(self.arrow_bytes)} × {FILE_PER_ARROW} (compression) ≈ " \
            f"{size_text(self.file_bytes)}"


def _count(n: float) -> str:
    return f"{n / 1e6:.3g} M" if n >= 1e6 else f"{n:,.0f}".replace(",", " ")


def size_text(b: float) -> str:
    """``3.37 GB``, ``2.8 MB``."""
    return f"{b / 1e9:.2f} GB" if b >= 1e9 else f"{b / 1e6:.1f} MB"


def parse_size(text: str) -> int:
    """``1GB``, ``500MB``, ``2.5G``, ``800000000`` -> bytes (decimal units).  Raises ValueError."""
    t = text.strip().upper().replace(" ", "").removesuffix("B")
    scale = {"K": 10**3, "M": 10**6, "G": 10**9, "T": 10**12}
    mult = 1
    if t and t[-1] in scale:
        mult, t = scale[t[-1]], t[:-1]
    value = float(t)
    if not (value > 0 and math.isfinite(value * mult)):  # 1e400 reads as inf: int() would overflow
        raise ValueError("a size must be a positive, finite number of bytes")
    return int(value * mult)
