"""Per-sample orientation errors, as defined by the BROAD benchmark (Laidig et al., 2021).

``q_err = q_est ⊗ q_ref*`` (both sensor -> ENU), so ``q_err`` is a rotation of the global frame; its
heading part is the rotation about the global vertical z and its inclination part the rest:

* total       = 2·acos|w|
* heading     = 2·atan(|z| / |w|)
* inclination = 2·acos(√(w² + z²))

All angles in radians; NaN where either quaternion is NaN.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import quat_conj, quat_mul, quat_normalize
from toolkit.metrics.error_kernel import error_wz


def error_quaternion(q_est: ArrayLike, q_ref: ArrayLike) -> NDArray[np.float64]:
    """``q_est ⊗ q_ref*`` for (N, 4) arrays."""
    return quat_mul(quat_normalize(q_est), quat_conj(quat_normalize(q_ref)))


def error_angles(q_est: ArrayLike, q_ref: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                               NDArray[np.float64]]:
    """(total, heading, inclination) error angles in radians, each (N,)."""
    # |w| and |z| of error_quaternion(q_est, q_ref) (the Hamilton product's w and z rows with q_ref conjugated,
    # the same bits), without forming x and y; (N, 4) pairs in one compiled loop (error_kernel.error_wz).
    pe = np.asarray(q_est, dtype=np.float64)
    pr = np.asarray(q_ref, dtype=np.float64)
    if pe.ndim == 2 and pe.shape == pr.shape and pe.shape[1] == 4:
        w, z, nan = error_wz(pe, pr)
        if nan:
            rows = np.isnan(pe).any(axis=1) | np.isnan(pr).any(axis=1)
            w[rows], z[rows] = _error_wz(pe[rows], pr[rows])
    else:
        w, z = _error_wz(pe, pr)
    total = 2.0 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2.0 * np.arctan2(z, w)
    inclination = 2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0))
    return total, heading, inclination


def _error_wz(q_est: NDArray[np.float64],
              q_ref: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``|w|`` and ``|z|`` of the error quaternion with numpy (any shapes that broadcast; rows holding NaN)."""
    p = quat_normalize(q_est)
    r = quat_normalize(q_ref)
    pw, px, py, pz = (p[..., k] for k in range(4))
    rw, rx, ry, rz = (r[..., k] for k in range(4))
    return np.abs(pw * rw + px * rx + py * ry + pz * rz), np.abs(-(pw * rz) - px * ry + py * rx + pz * rw)
