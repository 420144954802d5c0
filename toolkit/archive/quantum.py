"""The quantum each channel of an archive is stored at (schema v2).

A channel's limit is the most decimals its values are stored with: per message and column the writer
keeps the fewest decimals ``d ≤ limit`` at which every value is exact, so a value parsed from printed text
(``9.645108``) reads back as that very double.  Where no such ``d`` exists the values are rounded to the
quantum ``10^-limit`` when one is declared, and stored as lossless float64 otherwise (``exact`` tries up to 9
decimals).  :class:`Quantum` () — every channel exact — is what the writer does unless told otherwise;
``gyrofree convert`` stores orientations at 1e-7 (:data:`CONVERTED`), ``gyrofree simulate`` at
:data:`SIMULATED`.

At the quantum 1e-7 a quaternion component rounded to ``10^-d`` moves by at most
``10^-d / 2``, the quaternion by at most ``10^-d``, so the rotation read back is within
``2·asin(10^-d) ≈ 2·10^-d`` rad of the one written (1e-7: 2e-7 rad, 1.15e-5°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from toolkit.archive.codec.blocks_v2 import EXACT, MAX_DECIMALS
from toolkit.errors import ParameterError

CHANNELS = ("acc", "gyr", "mag", "orientation")


def angle_error_rad(decimals: int) -> float:
    """Worst-case rotation angle (rad) between a unit quaternion and its components rounded to ``10^-decimals``."""
    return 2.0 * math.asin(min(1.0, 10.0 ** -decimals))


@dataclass(frozen=True)
class Quantum:
    """Per channel: the most decimals stored (``EXACT``: up to 9 where exact, else lossless float64)."""

    acc: int = EXACT
    gyr: int = EXACT
    mag: int = EXACT
    orientation: int = EXACT

    def limit(self, channel: str) -> int:
        return int(getattr(self, channel))

    def describe(self, channel: str) -> str:
        """``exact`` or the quantum as text (``1e-06``)."""
        d = self.limit(channel)
        return "exact" if d == EXACT else f"{10.0 ** -d:g}"

    def as_dict(self) -> dict[str, str]:
        return {c: self.describe(c) for c in CHANNELS}

    @classmethod
    def parse(cls, text: str, base: Quantum | None = None) -> Quantum:
        """``acc=1e-6,mag=1e-6,orientation=1e-7`` (or ``=exact``) over ``base`` (default: the defaults).

        A quantum is a power of ten from 1 to 1e-15; raises :class:`ParameterError` (parameter ``quantum``)."""
        kw = {f.name: getattr(base or cls(), f.name) for f in fields(cls)}
        for part in (p.strip() for p in text.split(",") if p.strip()):
            name, sep, value = part.partition("=")
            name, value = name.strip(), value.strip()
            if not sep or name not in kw:
                raise ParameterError("quantum", f"{part!r} is not CHANNEL=VALUE with CHANNEL one of "
                                     f"{', '.join(CHANNELS)}", text)
            kw[name] = _decimals(name, value)
        return cls(**kw)


def _decimals(name: str, value: str) -> int:
    if value == "exact":
        return EXACT
    try:
        q = float(value)
    except ValueError:
        q = float("nan")
    d = round(-math.log10(q)) if q > 0 and math.isfinite(q) else -1
    if not 0 <= d <= MAX_DECIMALS or float(f"1e-{d}") != q:
        raise ParameterError("quantum", f"{name}={value!r} must be 'exact' or a power of ten from 1 to "
                             f"1e-{MAX_DECIMALS} (1e-6, 0.001, ...)")
    return d


CONVERTED = Quantum(orientation=7)
"""What ``gyrofree convert`` stores unless ``--quantum`` says otherwise: sensor channels exact (a text export at
its printed precision), the reference orientation at 1e-7 (2e-7 rad, 1.15e-5° at most)."""

SIMULATED = Quantum(acc=3, gyr=4, mag=4, orientation=7)
"""What ``gyrofree simulate`` stores: acc at 1e-3 m/s², gyr at 1e-4 rad/s, mag at 1e-4 — finer than a real
MEMS sensor's resolution (a 16-bit ±16 g accelerometer resolves 5e-3 m/s², ±2000 °/s gyroscope 1e-3 rad/s;
Xsens MTw magnetometers print multiples of 1/4096), 1/20 to 1/50 of the simulator's noise (0.02, 0.005,
0.005), so rounding adds at most 2e-4 of its variance — and the true orientation at 1e-7."""
