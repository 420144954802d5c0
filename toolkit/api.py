"""The notebook API: estimate orientation from arrays, read an archive into arrays.

>>> import toolkit
>>> rec = toolkit.read("trial.mcap")                    # {sensor: SensorArrays}
>>> s = rec["00B421AF"]
>>> q = toolkit.estimate("seed", s.acc, s.mag, s.fs)   # (N, 4) w, x, y, z; sensor -> ENU (y = magnetic north)
>>> q_ref = s.orientation["reference"].q

Conventions are those of :mod:`toolkit.conventions`: acc m/s² with gravity, mag normalised to ≈ 1, gyr
rad/s, all in the sensor frame; quaternions ``(w, x, y, z)`` sensor -> ENU; times int64 ns since the epoch.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import ns_to_seconds
from toolkit.estimators import registry
from toolkit.model import OrientationBlock, SensorInfo


def _vectors(x: ArrayLike | None, what: str, n: int | None) -> NDArray[np.float64] | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{what} must be an (N, 3) array, not shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{what} has {a.shape[0]} rows but acc has {n}")
    return a


def estimate(name: str, acc: ArrayLike, mag: ArrayLike | None, fs: float, gyr: ArrayLike | None = None,
             t_ns: ArrayLike | None = None, **params: Any) -> NDArray[np.float64]:
    """Run the registered estimator ``name`` over whole arrays; returns (N, 4) quaternions sensor -> ENU.

    ``acc`` (N, 3) m/s², ``mag`` (N, 3) normalised (≈ 1) or None, ``gyr`` (N, 3) rad/s or None, ``fs`` the
    sample rate in Hz; ``t_ns`` sample times (default: uniform at ``fs`` from 0); ``params`` the estimator's
    parameters (``estimate("seed", acc, mag, 100, window_s=0.2)``).  NaN rows mark missing samples.
    Raises ValueError when the estimator needs an input that is None.
    """
    cls = registry.get(name)
    a = _vectors(acc, "acc", None)
    n = a.shape[0]
    m = _vectors(mag, "mag", n)
    g = _vectors(gyr, "gyr", n)
    given = {"acc": a, "mag": m, "gyr": g}
    miss = [c for c in cls.inputs if given[c] is None]
    if miss:
        raise ValueError(f"estimator {cls.name} needs {', '.join(cls.inputs)}; {', '.join(miss)} is missing")
    step = int(round(1e9 / fs))
    t = np.arange(0, n * step, step, dtype=np.int64) if t_ns is None else np.asarray(t_ns, dtype=np.int64)
    if t.shape != (n,):
        raise ValueError(f"t_ns must have {n} entries, not shape {t.shape}")
    est = cls(float(fs), **params)
    use = set(cls.inputs) | set(cls.optional_inputs)
    q = np.asarray(est.update(t, *(given[c] if c in use else None for c in ("acc", "mag", "gyr")))).reshape(-1, 4)
    rest = np.asarray(est.finish()).reshape(-1, 4)
    return np.concatenate([q, rest]) if rest.shape[0] else q  # a causal filter holds nothing back: no copy


@dataclass
class SensorArrays:
    """One sensor of an archive as arrays (all samples of the window)."""

    name: str
    info: SensorInfo
    fs: float | None
    """Nominal sample rate (Hz), else the observed one."""
    t_ns: NDArray[np.int64]
    acc: NDArray[np.float64] | None = None
    gyr: NDArray[np.float64] | None = None
    mag: NDArray[np.float64] | None = None
    orientation: dict[str, OrientationBlock] = field(default_factory=dict)
    """Every orientation channel by source (``reference``, ``seed``, ...): ``.t_ns`` and ``.q`` (n, 4)."""

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Sample times in seconds from the first sample."""
        return ns_to_seconds(self.t_ns, int(self.t_ns[0]) if self.t_ns.size else 0)


def read(path: str | Path | Iterable[str | Path], sensors: Sequence[str] | None = None,
         start_ns: int | None = None, end_ns: int | None = None) -> dict[str, SensorArrays]:
    """Read an archive (file, files or folder) into :class:`SensorArrays` per sensor name.

    Loads everything of the selected sensors in ``[start_ns, end_ns)`` into memory: for multi-day
    recordings pick a window (or stream with :class:`toolkit.archive.reader.Archive`).
    """
    from toolkit.archive.reader import Archive

    out: dict[str, SensorArrays] = {}
    with Archive(path) as a:
        for name in (sensors or a.sensor_names):
            info = a.sensor(name)
            stats = a.sensor_stats.get(name, {})
            imu = a.read_imu(name, start_ns, end_ns)
            s = SensorArrays(name, info, info.nominal_rate_hz or stats.get("observed_rate_hz"), imu.t_ns,
                             imu.acc, imu.gyr, imu.mag)
            for src in a.orientation_sources(name):
                s.orientation[src] = a.read_orientation(name, src, start_ns, end_ns)
            out[name] = s
    return out
