"""The notebook API: estimate orientation from arrays, read an archive into arrays, score estimates.

>>> import toolkit
>>> rec = toolkit.read("trial.mcap", start="2024-01-01T09:00:00Z")   # {sensor: SensorArrays}
>>> s = rec["00B421AF"]
>>> q = toolkit.estimate("seed", s.acc, s.mag, s.fs)   # (N, 4) w, x, y, z; sensor -> ENU (y = magnetic north)
>>> q_ref = s.orientation["reference"].q
>>> df = s.to_pandas()                                  # or rec.to_polars(): one row per sample
>>> toolkit.evaluate("trial.est.mcap").to_pandas()      # RMSE etc. per sensor and estimate

Conventions are those of :mod:`toolkit.conventions`: acc m/s² with gravity, mag normalised to ≈ 1, gyr
rad/s, all in the sensor frame; quaternions ``(w, x, y, z)`` sensor -> ENU; times int64 ns since the epoch.
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import ns_to_seconds, parse_time
from toolkit.errors import ParameterError
from toolkit.estimators import registry
from toolkit.inputs import Inputs
from toolkit.model import OrientationBlock, SensorInfo, sample_rate_hz

if TYPE_CHECKING:
    from toolkit.pipeline.evaluate import EvaluateResult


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
    sample rate in Hz; ``t_ns`` sample times (default: uniform at ``fs`` from 0, made only for an estimator
    that reads them); ``params`` the estimator's parameters (``estimate("seed", acc, mag, 100,
    window_s=0.2)``).  NaN rows mark missing samples.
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
    t: NDArray[np.int64] | None = None  # an estimator that does not read the times gets none made up
    if t_ns is not None:
        t = np.asarray(t_ns, dtype=np.int64)
        if t.shape != (n,):
            raise ValueError(f"t_ns must have {n} entries, not shape {t.shape}")
    elif cls.reads_time:
        step = int(round(1e9 / fs))
        t = np.arange(0, n * step, step, dtype=np.int64)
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

    def to_arrow(self, orientation: bool = True) -> pa.Table:
        """One row per imu sample: ``time`` (timestamp[ns, UTC]), ``timestamp_ns``, ``acc_x`` … ``mag_z``
        (the channels the sensor has) and, with ``orientation``, ``<source>_qw`` … ``<source>_qz`` per
        orientation source at the same times (null where a source has no sample at that time)."""
        cols: dict[str, Any] = {"time": pa.array(self.t_ns, pa.timestamp("ns", tz="UTC")),
                                "timestamp_ns": pa.array(self.t_ns, pa.int64())}
        for ch in ("acc", "gyr", "mag"):
            v = getattr(self, ch)
            if v is not None:
                for i, axis in enumerate("xyz"):
                    cols[f"{ch}_{axis}"] = pa.array(v[:, i])
        if orientation:
            for src, block in self.orientation.items():
                _, i_here, i_src = np.intersect1d(self.t_ns, block.t_ns, assume_unique=True, return_indices=True)
                for k, part in enumerate("wxyz"):
                    col = np.full(self.t_ns.size, np.nan)
                    col[i_here] = block.q[i_src, k]
                    mask = np.ones(self.t_ns.size, dtype=bool)
                    mask[i_here] = False
                    cols[f"{src}_q{part}"] = pa.array(col, mask=mask)
        return pa.table(cols)

    def to_pandas(self, orientation: bool = True) -> Any:
        """:meth:`to_arrow` as a pandas DataFrame indexed by ``time`` (needs pandas)."""
        return self.to_arrow(orientation).to_pandas().set_index("time")

    def to_polars(self, orientation: bool = True) -> Any:
        """:meth:`to_arrow` as a polars DataFrame (needs polars)."""
        import polars as pl

        return pl.from_arrow(self.to_arrow(orientation))


class Recording(dict[str, SensorArrays]):
    """The sensors of an archive by name (a dict), with whole-recording DataFrame views."""

    def to_arrow(self, orientation: bool = True) -> pa.Table:
        """Every sensor's :meth:`SensorArrays.to_arrow` stacked, with a leading ``sensor`` column (columns a
        sensor lacks are null)."""
        tables = []
        for name, s in self.items():
            t = s.to_arrow(orientation)
            tables.append(t.add_column(0, "sensor", pa.array([name] * t.num_rows, pa.string())))
        if not tables:
            return pa.table({"sensor": pa.array([], pa.string())})
        return pa.concat_tables(tables, promote_options="default")

    def to_pandas(self, orientation: bool = True) -> Any:
        """:meth:`to_arrow` as a pandas DataFrame (needs pandas)."""
        return self.to_arrow(orientation).to_pandas()

    def to_polars(self, orientation: bool = True) -> Any:
        """:meth:`to_arrow` as a polars DataFrame (needs polars)."""
        import polars as pl

        return pl.from_arrow(self.to_arrow(orientation))


TimeLike = str | int | datetime.datetime
"""ISO 8601 text (``"2024-01-31T08:00:00Z"``; naive is UTC), ns since the epoch, or a datetime."""


def read(path: Inputs, sensors: Sequence[str] | None = None, start: TimeLike | None = None,
         end: TimeLike | None = None) -> Recording:
    """Read an archive (file, files, folder or glob) into :class:`SensorArrays` per sensor name.

    ``start``/``end`` bound the window ``[start, end)`` (see :data:`TimeLike`).  Loads everything of the
    selected sensors in the window into memory: for multi-day recordings pick a window (or stream with
    :class:`toolkit.archive.reader.Archive`).
    """
    from toolkit.archive.reader import Archive

    start_ns, end_ns = parse_time(start, "start"), parse_time(end, "end")
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise ParameterError("end", "must be after start", end)
    out = Recording()
    with Archive(path) as a:
        for name in (sensors or a.sensor_names):
            info = a.sensor(name)
            stats = a.sensor_stats.get(name, {})
            imu = a.read_imu(name, start_ns, end_ns)
            s = SensorArrays(name, info, sample_rate_hz(info, stats), imu.t_ns, imu.acc, imu.gyr, imu.mag)
            for src in a.orientation_sources(name):
                s.orientation[src] = a.read_orientation(name, src, start_ns, end_ns)
            out[name] = s
    return out


def evaluate(path: Inputs, reference: str = "reference", estimates: Sequence[str] | None = None,
             max_lag_s: float = 0.5) -> EvaluateResult:
    """Score the archive's estimates against ``reference`` (the ``gyrofree evaluate`` measures, see
    ``docs/accuracy.md``); ``result.to_pandas()`` is the table, ``result.evaluation`` everything."""
    from toolkit.pipeline.evaluate import EvaluateOptions
    from toolkit.pipeline.evaluate import evaluate as evaluate_stage

    return evaluate_stage(path, EvaluateOptions(reference=reference, estimates=list(estimates) if estimates else None,
                                                max_lag_s=max_lag_s))
