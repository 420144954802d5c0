"""Orientation columns of an MT Manager export -> quaternions sensor -> the export's global frame.

An export carries any of three representations of the same orientation (*checked* on the OpenSim files):

* ``Quat_q0..q3`` = (w, x, y, z), sensor -> global;
* ``Mat[i][j]`` = row i, column j of ``R_GS`` (sensor -> global), written in column order
  ``Mat[1][1] Mat[2][1] Mat[3][1] Mat[1][2] ...`` — the names, not the positions, say which is which;
* ``Roll Pitch Yaw`` in degrees, ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.

The first present of quaternion > matrix > Euler is used.  The result is still in the export's global
frame (ENU/NWU/NED, see :func:`toolkit.conventions.frame_to_enu` to bring it to ENU).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from converters.xsens_mt_header import EULER_COLUMNS, QUAT_COLUMNS
from toolkit import conventions as cv

REPRESENTATIONS = ("quat", "mat", "euler")


def representation(columns: list[str] | tuple[str, ...]) -> str | None:
    """The representation to read from an export with these columns (quat > mat > euler), or None."""
    cols = set(columns)
    if all(c in cols for c in QUAT_COLUMNS):
        return "quat"
    if all(f"Mat[{i}][{j}]" in cols for i in (1, 2, 3) for j in (1, 2, 3)):
        return "mat"
    if all(c in cols for c in EULER_COLUMNS):
        return "euler"
    return None


def needed_columns(kind: str) -> list[str]:
    """Column names one representation is read from."""
    if kind == "quat":
        return list(QUAT_COLUMNS)
    if kind == "mat":
        return [f"Mat[{i}][{j}]" for j in (1, 2, 3) for i in (1, 2, 3)]
    if kind == "euler":
        return list(EULER_COLUMNS)
    raise ValueError(f"unknown orientation representation {kind!r}; expected one of {REPRESENTATIONS}")


def to_quaternion(columns: Mapping[str, NDArray[np.float64]], kind: str) -> NDArray[np.float64]:
    """(n, 4) unit quaternions (w, x, y, z), sensor -> export global frame; rows with a NaN stay NaN.

    ``columns`` maps column names to float arrays (Euler angles in degrees).
    """
    if kind == "quat":
        q = np.stack([columns[c] for c in QUAT_COLUMNS], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):  # an all-zero row becomes NaN
            return cv.quat_normalize(q)
    if kind == "mat":
        n = len(columns["Mat[1][1]"])
        r = np.empty((n, 3, 3))
        for i in (1, 2, 3):
            for j in (1, 2, 3):
                r[:, i - 1, j - 1] = columns[f"Mat[{i}][{j}]"]
        return _matrix_to_quat_nan(r)
    if kind == "euler":
        roll, pitch, yaw = (np.radians(columns[c]) for c in EULER_COLUMNS)
        return _matrix_to_quat_nan(cv.euler_zyx_to_matrix(roll, pitch, yaw))
    raise ValueError(f"unknown orientation representation {kind!r}; expected one of {REPRESENTATIONS}")


def _matrix_to_quat_nan(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`conventions.matrix_to_quat` with NaN rows passed through as NaN quaternions.

    The printed matrices are orthonormal to about 1e-6; the quaternion is renormalised.  A matrix whose
    determinant is not 1 (within 0.05) is not a rotation and gives NaN.
    """
    ok = np.all(np.isfinite(r), axis=(1, 2))
    ok[ok] = np.abs(np.linalg.det(r[ok]) - 1.0) < 0.05  # not a rotation (e.g. all zeros): NaN, not a guess
    q = np.full((r.shape[0], 4), np.nan)
    if np.any(ok):
        q[ok] = cv.matrix_to_quat(r[ok])
    return q
