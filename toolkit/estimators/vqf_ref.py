"""``vqf``: the VQF filter (Laidig & Seel 2023, PyPI ``vqf``) — the gyro-aided reference.

It shows what dropping the gyroscope costs; it needs ``gyr`` and ``acc`` and uses ``mag`` when the sensor
has one (9D: heading from the magnetometer), else 6D (heading drifts from wherever it started).

Conventions (checked, see tests/test_estimators_vqf.py): VQF's quaternions are scalar first and map the
sensor frame to its earth frame (``getQuat9D`` = ``ᴱ_S q``; VQF itself rotates the magnetometer into the
earth frame with it).  The earth frame has z up, and in 9D mode its heading correction ``δ`` is
``atan2(m_E,x, m_E,y)``, which drives the horizontal field onto **+y**: the earth frame is ENU with y toward
magnetic north — ours, so the quaternion is used as it is.  In 6D mode the heading is arbitrary (the
earth frame's x axis is the sensor's initial heading).

Missing samples: VQF assumes a fixed rate and ignores all-zero acc / mag samples, so a missing acc or mag row
is fed as zeros (that update is skipped) and a missing gyr row as zeros (no rotation for that sample); the
estimate of a row with missing gyr or acc is NaN.  Streaming uses one ``vqf.VQF`` object per sensor, so its
state is carried across blocks.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from toolkit.estimators.base import Estimator
from toolkit.estimators.registry import register


def _filled(x: NDArray[np.float64] | None, n: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Contiguous float64 copy with missing rows as zeros, and the mask of the finite rows."""
    if x is None:
        return np.zeros((n, 3)), np.zeros(n, bool)
    a = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 3)
    ok = np.all(np.isfinite(a), axis=1)
    if not ok.all():
        a = np.where(ok[:, None], a, 0.0)
    return a, ok


@register
class Vqf(Estimator):
    """VQF (gyr + acc, and mag when present) with its default tuning; ``tau_acc``/``tau_mag`` in seconds."""

    name: ClassVar[str] = "vqf"
    inputs: ClassVar[tuple[str, ...]] = ("gyr", "acc")
    optional_inputs: ClassVar[tuple[str, ...]] = ("mag",)
    defaults: ClassVar[dict[str, Any]] = {"tau_acc": 3.0, "tau_mag": 9.0, "use_mag": True,
                                          "mag_dist_rejection": True}
    description: ClassVar[str] = "VQF (PyPI vqf): gyro-aided reference, 9D with mag, else 6D"

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        if not (self.fs > 0 and np.isfinite(self.fs)):
            raise ValueError(f"vqf: the sample rate must be > 0 Hz, not {fs}")
        if not float(self.params["tau_acc"]) > 0:  # VQF asserts it in C++: the process would abort
            raise ValueError(f"vqf: tau_acc must be > 0 seconds, not {self.params['tau_acc']!r}")
        from vqf import VQF

        p = self.params
        self._vqf = VQF(1.0 / self.fs, tauAcc=float(p["tau_acc"]), tauMag=float(p["tau_mag"]),
                        magDistRejectionEnabled=bool(p["mag_dist_rejection"]))
        self._mode: str | None = None

    def update(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Quaternions (n, 4) sensor -> ENU for the n samples of the block (causal)."""
        if gyr is None or acc is None:
            raise ValueError("vqf needs gyr and acc")
        n = int(np.asarray(t_ns).shape[0])
        g, g_ok = _filled(gyr, n)
        a, a_ok = _filled(acc, n)
        use_mag = bool(self.params["use_mag"]) and mag is not None
        mode = "9D" if use_mag else "6D"
        if self._mode is None:
            self._mode = mode
        elif self._mode != mode:
            raise ValueError(f"vqf: a block {'with' if use_mag else 'without'} mag after {self._mode} blocks")
        if n == 0:
            return np.empty((0, 4))
        if use_mag:
            m, _ = _filled(mag, n)
            q = np.array(self._vqf.updateBatch(g, a, m)["quat9D"], dtype=np.float64)
        else:
            q = np.array(self._vqf.updateBatch(g, a)["quat6D"], dtype=np.float64)
        q[~(g_ok & a_ok)] = np.nan
        return q

    @property
    def mode(self) -> str | None:
        """``9D`` or ``6D`` once the first block has been seen."""
        return self._mode
