"""What every estimator is: a named, parameterised, *streaming* orientation estimator.

An estimator is created once per sensor with its parameters and the sample rate, then fed the sensor's
samples block by block in time order; it returns one quaternion ``(w, x, y, z)`` (sensor -> ENU,
y = magnetic north) per input sample, NaN where it has no estimate.  State is carried across blocks, so
feeding a recording in blocks gives the same result as one big array (offline smoothers may hold back
samples and return them later: :meth:`Estimator.update` then returns fewer rows than it got, and
:meth:`Estimator.finish` returns the rest; the caller pairs outputs with the input timestamps in order).

Inputs follow :mod:`toolkit.conventions`: acc m/s² with gravity, mag normalised (≈ 1), gyr rad/s, in the
sensor frame; rows may be NaN (missing samples).  ``t_ns`` is given so that estimators can see gaps.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from numbers import Real
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

MAX_SPAN_SAMPLES = 1_000_000
"""The most samples (or filter nodes) one time parameter of an estimator may span (:func:`span_samples`):
its buffers grow with the span (a gyrofree node holds ~630 bytes), so ``window_s=1e9`` must be refused, not
tried.  At 100 Hz that is 2.8 hours."""


def span_samples(estimator: str, key: str, seconds: float, rate_hz: float) -> int:
    """``round(seconds · rate_hz)``: the samples (or nodes at ``rate_hz``) a time parameter ``key`` spans.

    Raises ValueError naming ``key`` when ``seconds`` is not a finite number >= 0 or the span exceeds
    :data:`MAX_SPAN_SAMPLES` (the largest accepted time, in seconds at this rate, is in the message)."""
    if not (seconds >= 0.0 and math.isfinite(seconds)):
        raise ValueError(f"{estimator}: {key} must be a finite number >= 0 seconds, not {seconds!r}")
    n = seconds * rate_hz
    if not n <= MAX_SPAN_SAMPLES:
        raise ValueError(f"{estimator}: {key} = {seconds:g} s spans {n:.3g} samples at {rate_hz:g} Hz; "
                         f"expected at most {MAX_SPAN_SAMPLES:,} ({MAX_SPAN_SAMPLES / rate_hz:g} s)")
    return int(round(n))


class Estimator(ABC):
    name: ClassVar[str]
    """Registry name, also the channel name: ``/<subject>/<sensor>/orientation/<name>``."""
    inputs: ClassVar[tuple[str, ...]]
    """Channels it needs, of ``acc``, ``gyr``, ``mag``."""
    optional_inputs: ClassVar[tuple[str, ...]] = ()
    """Channels it uses when the sensor has them (``vqf`` uses ``mag`` for heading when present)."""
    defaults: ClassVar[dict[str, Any]]
    """Parameters and their defaults (``--estimator NAME:key=value``)."""
    reads_time: ClassVar[bool] = True
    """Whether :meth:`update` reads ``t_ns``.  ``toolkit.estimate`` called without times builds the uniform
    time axis only for estimators that do, and passes ``None`` to the others."""
    description: ClassVar[str] = ""

    def __init__(self, fs: float, **params: Any):
        unknown = set(params) - set(self.defaults)
        if unknown:
            raise ValueError(f"estimator {self.name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
                             f"it takes {', '.join(sorted(self.defaults)) or 'none'}")
        for key, value in params.items():
            default = self.defaults[key]
            numeric = isinstance(default, Real) and not isinstance(default, bool)
            if numeric and (isinstance(value, bool) or not isinstance(value, Real)):
                raise ValueError(f"{self.name}: {key} must be a number, not {value!r}")
            if isinstance(default, bool) and not isinstance(value, bool):
                raise ValueError(f"{self.name}: {key} must be true or false, not {value!r}")
        self.fs = float(fs)
        self.params = {**self.defaults, **params}

    @abstractmethod
    def update(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Consume one block; return (k, 4) quaternions for the oldest k not yet returned samples."""

    def uses_mag_calibration(self) -> bool:
        """Whether ``process --mag-calibration auto`` feeds this estimator the calibrated magnetometer: every
        estimator that reads mag does, unless its ``mag_calibration`` parameter says ``off`` (``seed``'s
        default: the published method reads the field as measured)."""
        if "mag" not in (*self.inputs, *self.optional_inputs):
            return False
        return str(self.params.get("mag_calibration", "on")).strip().lower() in ("on", "true", "1", "yes")

    def finish(self) -> NDArray[np.float64]:
        """Return the samples still held back (offline smoothers); (0, 4) for causal filters."""
        return np.empty((0, 4))
