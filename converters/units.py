"""Unit names met in CSV exports and their factors to gyrofree's units (docs/design.md §2).

Acceleration -> m/s², angular rate -> rad/s, magnetic field -> µT (then normalised by the recording's robust
magnitude, see :class:`converters.csv_stream.RobustMagnitude`) or a.u. (kept: Xsens a.u. are ≈ 1), time -> ns.
Names are matched case-insensitively after removing spaces; ``µ``/``u`` and ``^2``/``²``/``2`` spellings are
equivalent.
"""

from __future__ import annotations

import numpy as np

STANDARD_GRAVITY = 9.80665
"""m/s² per g (the CGPM's standard gravity: what accelerometer datasheets mean by 1 g)."""

ACC = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "ms^-2": 1.0, "g": STANDARD_GRAVITY, "mg": STANDARD_GRAVITY / 1000}
GYR = {"rad/s": 1.0, "deg/s": float(np.pi / 180), "dps": float(np.pi / 180), "°/s": float(np.pi / 180),
       "degrees/s": float(np.pi / 180), "degree/s": float(np.pi / 180)}
MAG_TO_UT = {"ut": 1.0, "mt": 1000.0, "nt": 0.001, "gauss": 100.0, "g": 100.0, "mgauss": 0.1, "mg": 0.1}
MAG_ARBITRARY = ("a.u.", "au", "arbitrary", "normalised", "normalized")
TIME_TO_NS = {"s": 1e9, "ms": 1e6, "us": 1e3, "µs": 1e3, "ns": 1.0}
TABLES = {"acc": ACC, "gyr": GYR, "mag": MAG_TO_UT, "time": TIME_TO_NS}


def norm_unit(unit: str) -> str:
    """Canonical spelling for table look-ups: lower case, no spaces, ``u`` for µ, ``^2`` for ²."""
    u = unit.strip().lower().replace(" ", "").replace("µ", "u").replace("μ", "u").replace("²", "^2")
    return u.replace("sec", "s").replace("m/s/s", "m/s^2")


def factor(kind: str, unit: str) -> float | None:
    """Multiplier from ``unit`` to gyrofree's unit of ``kind`` (``acc`` m/s², ``gyr`` rad/s, ``mag`` µT, ``time``
    ns; both spelt by :func:`norm_unit`), or None for a field in arbitrary units (kept as they are); KeyError for
    an unknown unit."""
    if kind == "mag" and norm_unit(unit) in MAG_ARBITRARY:
        return None
    return {norm_unit(k): v for k, v in TABLES[kind].items()}[norm_unit(unit)]
