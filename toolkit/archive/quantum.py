"""The quantum each channel of an archive is stored at (schema v2).

A channel's limit is the most decimals its values are stored with: per message and column the writer
keeps the fewest decimals ``d ≤ limit`` at which every value is exact, so a value parsed from printed text
(``9.645108``) reads back as that very double.  Where no such ``d`` exists the values are rounded to the
quantum ``10^-limit`` when one is declared, and stored as lossless float64 otherwise (``exact`` tries up to 9
decimals).  :class:`Quantum` () — every channel exact — is what the writer does unless told otherwise;
``gyrofree convert`` stores orientations at 1e-7 (:data:`CONVERTED`), ``gyrofree simulate`` at
:data:`SIMULATED`.  ``gyrofree process`` copies every channel of its input exactly and stores the estimates
it adds at 1e-7 (:data:`PROCESSED`, :meth:`Quantum.for_estimates`): a quantum of its own per orientation
channel.

At the quantum 1e-7 a quaternion component rounded to ``10^-d`` moves by at most
``10^-d / 2``, the quaternion by at most ``10^-d``, so the rotation read back is within
``2·asin(10^-d) ≈ 2·10^-d`` rad of the one written (1e-7: 2e-7 rad, 1.15e-5°).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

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
    sources: tuple[tuple[str, str, int], ...] = ()
    """Orientation channels stored at a limit of their own instead of ``orientation``, as sorted
    ``(sensor, source, decimals)``: the estimates ``process`` adds (:meth:`for_estimates`)."""
    stated: tuple[tuple[str, str, int], ...] = ()
    """Orientation channels copied from an archive that stated them at ``10^-decimals``, as sorted
    ``(sensor, source, decimals)``: stored at their limit (exact: bit for bit as read), their metadata keeps the
    quantum and angle error they were first stored at (:meth:`orientation_metadata`)."""

    def limit(self, channel: str, sensor: str = "", source: str = "") -> int:
        """The most decimals of ``channel`` (for ``orientation``: of the channel ``sensor``/``source``)."""
        if channel == "orientation":
            for s, name, d in self.sources:
                if (s, name) == (sensor, source):
                    return int(d)
        return int(getattr(self, channel))

    def describe(self, channel: str, sensor: str = "", source: str = "") -> str:
        """``exact`` or the quantum as text (``1e-06``)."""
        return _text(self.limit(channel, sensor, source))

    def orientation_metadata(self, sensor: str, source: str) -> dict[str, str]:
        """What an orientation channel's metadata says of its quantum: ``quantum`` (``1e-07`` or ``exact``) and
        ``angle_error_max_rad``, the worst-case rotation angle its rounding implies (``2e-07``; ``""`` when
        exact) — for a copied channel, what its input stated (:attr:`stated`)."""
        d = next((d for s, name, d in self.stated if (s, name) == (sensor, source)),
                 self.limit("orientation", sensor, source))
        return {"quantum": _text(d), "angle_error_max_rad": "" if d == EXACT else f"{angle_error_rad(d):.3g}"}

    def as_dict(self) -> dict[str, str]:
        return {c: self.describe(c) for c in CHANNELS}

    def for_estimates(self, estimates: Iterable[tuple[str, str]],
                      copied: Iterable[tuple[str, str, str]] = ()) -> Quantum:
        """Read as ``gyrofree process``'s quantum (only ``orientation`` set: the estimates'): the writer's quantum
        that stores every copied channel exactly — bit for bit as its input stored it, a value once rounded to
        ``10^-d`` being exact at ``d`` decimals — and the orientation channels ``estimates`` (``(sensor,
        source)``) at ``orientation``.  ``copied``: ``(sensor, source, quantum)`` of the orientation channels
        copied, the quantum as their input's metadata states it (``1e-07``; anything else reads as exact):
        their metadata keeps it.  Raises :class:`ParameterError` (parameter ``quantum``) when ``acc``, ``gyr``
        or ``mag`` is set: process copies those as stored."""
        given = [c for c in ("acc", "gyr", "mag") if self.limit(c) != EXACT]
        if given:
            raise ParameterError("quantum", f"process copies {', '.join(given)} exactly as the input stored "
                                 "them; only orientation= (the quantum of the estimates it adds) can be chosen",
                                 ",".join(f"{c}={self.describe(c)}" for c in given))
        stated = []
        for sensor, source, text in copied:
            try:
                d = _decimals("orientation", str(text))
            except ParameterError:
                continue  # no quantum stated (a v1 archive's channel): exact as stored
            if d != EXACT:
                stated.append((sensor, source, d))
        return Quantum(sources=tuple(sorted({(s, n, self.orientation) for s, n in estimates})),
                       stated=tuple(sorted(stated)))

    @classmethod
    def parse(cls, text: str, base: Quantum | None = None) -> Quantum:
        """``acc=1e-6,mag=1e-6,orientation=1e-7`` (or ``=exact``) over ``base`` (default: the defaults).

        A quantum is a power of ten from 1 to 1e-15; raises :class:`ParameterError` (parameter ``quantum``)."""
        kw = {c: getattr(base or cls(), c) for c in CHANNELS}
        for part in (p.strip() for p in text.split(",") if p.strip()):
            name, sep, value = part.partition("=")
            name, value = name.strip(), value.strip()
            if not sep or name not in kw:
                raise ParameterError("quantum", f"{part!r} is not CHANNEL=VALUE with CHANNEL one of "
                                     f"{', '.join(CHANNELS)}", text)
            kw[name] = _decimals(name, value)
        return replace(base or cls(), **kw)


def _text(decimals: int) -> str:
    return "exact" if decimals == EXACT else f"{10.0 ** -decimals:g}"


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

PROCESSED = Quantum(orientation=7)
"""What ``gyrofree process`` stores the estimates it adds at unless ``--quantum orientation=...`` says otherwise:
1e-7, a rotation within 2·asin(1e-7) ≈ 2e-7 rad (1.15e-5°) of the float64 estimate — under 1e-5 of the best
estimator's error against a reference (vqf, 2.3° RMSE on the demo) — and the ~7 bytes a lossless float64
value took after zstd become ~3 (measured on a simulated day, docs/performance.md).  The channels it copies
stay exact (:meth:`Quantum.for_estimates`)."""
