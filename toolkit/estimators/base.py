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

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray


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
