"""Accepted ranges of numeric parameters, and the one check that refuses a value outside its range.

A value outside its range (or not finite: ``inf``, ``nan``, ``1e309``) is refused with a
:class:`~toolkit.errors.UserError` that names the parameter and says the accepted range, before any work
is done: an absurd rate, duration, window or sensor count must not loop forever, exhaust memory or
overflow int64 nanoseconds (:data:`toolkit.conventions.TIME_RANGE_TEXT`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from toolkit.conventions import EARLIEST_NS, LATEST_NS
from toolkit.errors import UserError


@dataclass(frozen=True)
class Range:
    """``lo <= value <= hi`` (``lo`` itself excluded when ``lo_open``), in ``unit``."""

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    integer: bool = False
    note: str = ""

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        lo = f"more than {_num(self.lo)}" if self.lo_open else f"from {_num(self.lo)}"
        return f"{lo} up to {_num(self.hi)}{unit}" + (f" ({self.note})" if self.note else "")

    def holds(self, value: float) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if self.integer and not float(value).is_integer():
            return False
        return (value > self.lo if self.lo_open else value >= self.lo) and value <= self.hi


def _num(v: float) -> str:
    if isinstance(v, int):
        return f"{v:,}"
    return f"{int(v):,}" if v.is_integer() and abs(v) < 1e16 else f"{v:g}"


TIME_SPAN_S = (LATEST_NS - EARLIEST_NS) / 1e9
"""Seconds between the earliest and the latest time an archive holds (about 262 years)."""

RATE_HZ = Range(0.001, 100_000.0, "Hz")
"""Sample rates: from one sample in ~17 minutes to 100 kHz."""
DURATION_S = Range(0.0, 400 * 86_400.0, "s", lo_open=True, note="400 days")
"""Simulated durations: up to 400 days."""
DAYS = Range(0.0, 400.0, "days", lo_open=True)
"""Simulated days per subject (``simulate-study --days``)."""
SUBJECTS = Range(1, 10_000, integer=True)
SENSORS = Range(1, 256, integer=True)
WORKERS = Range(0, 1024, integer=True)
WINDOW_S = Range(0.0, float(int(TIME_SPAN_S)), "s", lo_open=True, note="the span int64 nanoseconds hold")
"""Time windows (view's full-rate window, overview bins): positive and within what int64 ns hold."""
FULL_RATE_MAX_S = Range(0.0, float(int(TIME_SPAN_S)), "s", note="the span int64 nanoseconds hold")
"""view's longest full-rate window (0: every window in envelopes)."""
MAX_LAG_S = Range(0.0, 60.0, "s")
DIP_DEG = Range(-90.0, 90.0, "degrees")
SEED = Range(0, 2**64 - 1, integer=True)
PORT = Range(1, 65_535, integer=True)

BY_PARAMETER: dict[str, Range] = {
    "rate": RATE_HZ, "rate_hz": RATE_HZ,
    "duration_s": DURATION_S,
    "sensors": SENSORS,
    "days": DAYS, "subjects": SUBJECTS,
    "workers": WORKERS,
    "window": WINDOW_S, "window_s": WINDOW_S, "overview_interval": WINDOW_S, "overview_interval_s": WINDOW_S,
    "full_rate_max": FULL_RATE_MAX_S, "full_rate_max_s": FULL_RATE_MAX_S,
    "max_lag_s": MAX_LAG_S,
    "dip": DIP_DEG, "dip_deg": DIP_DEG,
    "seed": SEED,
    "web_port": PORT, "grpc_port": PORT,
}
"""The range of each numeric parameter, by its name (the command's keyword, or the options field)."""


def check(name: str, value: float | int | None, accepted: Range | None = None) -> float | int | None:
    """``value`` if it lies in ``accepted`` (default: :data:`BY_PARAMETER` ``[name]``); else a ``UserError``
    naming ``name`` with the accepted range.  ``None`` (not given) passes."""
    if value is None or isinstance(value, bool):
        return value
    accepted = accepted or BY_PARAMETER[name.lstrip("-").replace("-", "_")]
    if not accepted.holds(value):
        shown = f"{value:g}" if isinstance(value, float) else f"{value}"
        unit = f" {accepted.unit}" if accepted.unit and isinstance(value, (int, float)) else ""
        raise UserError(f"{name} {shown}{unit} is outside the accepted range: {accepted.text()}")
    return value


def check_known(values: dict[str, object], names: dict[str, str] | None = None) -> None:
    """Check every numeric entry of ``values`` whose name has a range in :data:`BY_PARAMETER`; ``names`` maps
    a parameter to how the message calls it (a command-line flag)."""
    for key, v in values.items():
        if key in BY_PARAMETER and isinstance(v, (int, float)) and not isinstance(v, bool):
            check((names or {}).get(key, key), v, BY_PARAMETER[key])
