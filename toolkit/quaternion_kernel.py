"""Scalar quaternion and rotation helpers for numba kernels (inlined into their callers).

Quaternions are ``(w, x, y, z)`` Hamilton products, sensor -> ENU as in :mod:`toolkit.conventions`
(``R = R_GS``); rotation vectors are in radians.  The kernels of :mod:`toolkit.simulate_kernel` and
:mod:`toolkit.estimators.gyrofree_kernel` call these, so the simulator and the estimator share one
definition of each operation.
"""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True, nogil=True, inline="always")
def qmul(a0, a1, a2, a3, b0, b1, b2, b3):  # pragma: no cover - compiled
    """Hamilton product ``a ⊗ b``."""
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@numba.njit(cache=True, nogil=True, inline="always")
def qexp(x, y, z):  # pragma: no cover - compiled
    """Unit quaternion of the rotation vector ``(x, y, z)`` (rad).  Below 1e-8 rad the series
    ``cos(θ/2) ≈ 1 − θ²/8``, ``sin(θ/2)/θ ≈ 1/2 − θ²/48`` (which round to 1 and 1/2 there)."""
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-8:
        s = 0.5 - th * th / 48.0
        c = 1.0 - th * th / 8.0
    else:
        s = math.sin(0.5 * th) / th
        c = math.cos(0.5 * th)
    return c, s * x, s * y, s * z


@numba.njit(cache=True, nogil=True, inline="always")
def qlog(w, x, y, z):  # pragma: no cover - compiled
    """Rotation vector (rad) of a unit quaternion (the shortest: the ``w >= 0`` hemisphere)."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    f = 2.0 * math.atan2(n, w) / n
    return f * x, f * y, f * z


@numba.njit(cache=True, nogil=True, inline="always")
def rotate_to_sensor(q0, q1, q2, q3, v0, v1, v2):  # pragma: no cover - compiled
    """``R(q)ᵀ v``: a global (ENU) vector ``v`` in the sensor frame of the orientation ``q``."""
    r00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
    r01 = 2.0 * (q1 * q2 - q0 * q3)
    r02 = 2.0 * (q1 * q3 + q0 * q2)
    r10 = 2.0 * (q1 * q2 + q0 * q3)
    r11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
    r12 = 2.0 * (q2 * q3 - q0 * q1)
    r20 = 2.0 * (q1 * q3 - q0 * q2)
    r21 = 2.0 * (q2 * q3 + q0 * q1)
    r22 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    return (r00 * v0 + r10 * v1 + r20 * v2, r01 * v0 + r11 * v1 + r21 * v2, r02 * v0 + r12 * v1 + r22 * v2)
