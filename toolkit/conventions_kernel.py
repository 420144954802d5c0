"""Compiled (numba) loops of :mod:`toolkit.conventions`' array functions, one pass over the rows instead of a
numpy pass per operation; each gives the numpy formula's very bits (same operations in the same order).
Imported where they are used, so importing the conventions does not load numba."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _quat_of(a00, a01, a02, a10, a11, a12, a20, a21, a22):  # noqa: ANN001, ANN202
    """The unit quaternion ``(w, x, y, z)``, ``w >= 0``, of one rotation matrix by Shepperd's method (the largest
    of ``tr``, ``a00``, ``a11``, ``a22``; NaN never the largest), renormalised."""
    tr = a00 + a11 + a22
    best, k = -np.inf, 0
    for j, c in enumerate((tr, a00, a11, a22)):
        if c > best:  # the first of equal largest, as numpy's argmax
            best, k = c, j
    if k == 0:
        s = np.sqrt(1.0 + tr) * 2.0
        w, x, y, z = 0.25 * s, (a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s
    elif k == 1:
        s = np.sqrt(1.0 + a00 - a11 - a22) * 2.0
        w, x, y, z = (a21 - a12) / s, 0.25 * s, (a01 + a10) / s, (a02 + a20) / s
    elif k == 2:
        s = np.sqrt(1.0 + a11 - a00 - a22) * 2.0
        w, x, y, z = (a02 - a20) / s, (a01 + a10) / s, 0.25 * s, (a12 + a21) / s
    else:
        s = np.sqrt(1.0 + a22 - a00 - a11) * 2.0
        w, x, y, z = (a10 - a01) / s, (a02 + a20) / s, (a12 + a21) / s, 0.25 * s
    n = np.sqrt(w * w + x * x + y * y + z * z)  # numpy's norm sums the four squares in this order
    w, x, y, z = w / n, x / n, y / n, z / n
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    return w, x, y, z


@njit(cache=True, nogil=True)
def matrix_to_quat_rows(m, out):  # noqa: ANN001, ANN201
    """``out[i]`` = the unit quaternion ``(w, x, y, z)``, ``w >= 0``, of the rotation matrix ``m[i]`` (n, 3, 3)
    (:func:`_quat_of`)."""
    for i in range(m.shape[0]):
        a = m[i]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _quat_of(a[0, 0], a[0, 1], a[0, 2], a[1, 0], a[1, 1], a[1, 2],
                                                              a[2, 0], a[2, 1], a[2, 2])


@njit(cache=True, inline="always")
def _mul(pw, px, py, pz, qw, qx, qy, qz):  # noqa: ANN001, ANN202
    """The Hamilton product ``p ⊗ q`` (scalar first), term by term as :func:`toolkit.conventions.quat_mul`."""
    return (pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw)


@njit(cache=True, nogil=True)
def cells_to_quat_rows(cells, out, left):  # noqa: ANN001, ANN201
    """:func:`matrix_to_quat_rows` of the matrices whose element ``(i, j)`` is ``cells[3 * j + i][row]`` (nine
    (n,) columns, as text exports list them), without stacking them; NaN where the determinant (by cofactors)
    is not within 0.05 of 1: not a rotation (all zeros, a NaN).  With a quaternion ``left`` (4,) (else an
    empty array) each row is ``left ⊗ q`` instead (:func:`toolkit.conventions.frame_to_enu`'s product)."""
    c00, c10, c20, c01, c11, c21, c02, c12, c22 = cells
    rotate = left.size == 4
    for r in range(out.shape[0]):
        a00, a10, a20, a01, a11, a21, a02, a12, a22 = (c00[r], c10[r], c20[r], c01[r], c11[r], c21[r], c02[r],
                                                       c12[r], c22[r])
        det = a00 * (a11 * a22 - a12 * a21) + a01 * (a12 * a20 - a10 * a22) + a02 * (a10 * a21 - a11 * a20)
        if abs(det - 1.0) < 0.05:
            w, x, y, z = _quat_of(a00, a01, a02, a10, a11, a12, a20, a21, a22)
            if rotate:
                w, x, y, z = _mul(left[0], left[1], left[2], left[3], w, x, y, z)
            out[r, 0], out[r, 1], out[r, 2], out[r, 3] = w, x, y, z
        else:
            out[r] = np.nan


@njit(cache=True, nogil=True)
def quat_mul_left_rows(left, q, out):  # noqa: ANN001, ANN201
    """``out[i] = left ⊗ q[i]`` for one quaternion ``left`` (4,) and rows ``q`` (n, 4)
    (:func:`toolkit.conventions.quat_mul`'s very bits, in one pass)."""
    for r in range(q.shape[0]):
        out[r, 0], out[r, 1], out[r, 2], out[r, 3] = _mul(left[0], left[1], left[2], left[3],
                                                          q[r, 0], q[r, 1], q[r, 2], q[r, 3])
