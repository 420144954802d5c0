"""Colours of gyrofree's Rerun views: one per orientation source, the same in every panel and in 3-D.

The reference is grey; each estimate gets the next colour of :data:`ESTIMATE_COLORS` in the order the
recording lists its estimates.  Boxes, stick figures, error timelines and error envelopes all take their
colour from :func:`source_colors`, so "orange" means the same estimator everywhere.
"""

from __future__ import annotations

REFERENCE_COLOR = [128, 128, 128]
ESTIMATE_COLORS = [[255, 150, 30], [60, 160, 255], [110, 210, 80], [235, 80, 200], [250, 225, 60],
                   [40, 220, 210], [240, 70, 60], [170, 120, 255]]
"""Distinct on Rerun's dark and light backgrounds (orange, blue, green, magenta, yellow, cyan, red, violet)."""


def source_colors(sources: list[str], reference: str = "reference") -> dict[str, list[int]]:
    """``{source: [r, g, b]}``: the reference grey, the others in order through :data:`ESTIMATE_COLORS`."""
    out: dict[str, list[int]] = {}
    k = 0
    for s in sources:
        if s == reference:
            out[s] = REFERENCE_COLOR
        else:
            out[s] = ESTIMATE_COLORS[k % len(ESTIMATE_COLORS)]
            k += 1
    return out


def shades(base: list[int]) -> list[list[int]]:
    """min (pale), mean (the colour), max (dark) of one envelope in one colour."""
    return [[int(round(v + (255 - v) * 0.55)) for v in base], list(base), [int(round(v * 0.6)) for v in base]]


def sensor_label(sensor: str, placement: str) -> str:
    """``pelvis (00B42279)``; just ``pelvis`` when the sensor is named after its placement, just the name
    without a placement."""
    if not placement or placement.lower() == sensor.lower():
        return sensor
    return f"{placement} ({sensor})"
