"""Compiled (numba) loops of :mod:`toolkit.conventions`' array functions, one pass over the rows instead of a
numpy pass per operation; each gives the numpy formula's very bits (same operations in the same order).
Imported where they are used, so importing the conventions does not load numba."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def matrix_to_quat_rows(m, out):  # noqa: ANN001, ANN201
    """``out[i]`` = the unit quaternion ``(w, x, y, z)``, ``w >= 0``, of the rotation matrix ``m[i]`` (n, 3, 3) by
    Shepperd's method (the largest of ``tr``, ``m00``, ``m11``, ``m22``; NaN never the largest), renormalised."""
    for i in range(m.shape[0]):
        a = m[i]
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        best, k = -np.inf, 0
        for j, c in enumerate((tr, a[0, 0], a[1, 1], a[2, 2])):
            if c > best:  # the first of equal largest, as numpy's argmax
                best, k = c, j
        if k == 0:
            s = np.sqrt(1.0 + tr) * 2.0
            w, x, y, z = 0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s
        elif k == 1:
            s = np.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2]) * 2.0
            w, x, y, z = (a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s
        elif k == 2:
            s = np.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2]) * 2.0
            w, x, y, z = (a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s
        else:
            s = np.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1]) * 2.0
            w, x, y, z = (a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s
        n = np.sqrt(w * w + x * x + y * y + z * z)  # numpy's norm sums the four squares in this order
        w, x, y, z = w / n, x / n, y / n, z / n
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = w, x, y, z
