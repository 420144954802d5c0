"""Orientation columns of an MT Manager export -> quaternions sensor -> the export's global frame.

An export carries any of three representations of the same orientation (*checked* on the OpenSim files):

* ``Quat_q0..q3`` = (w, x, y, z), sensor -> global;
* ``Mat[i][j]`` = row i, column j of ``R_GS`` (sensor -> global), written in column order
  ``Mat[1][1] Mat[2][1] Mat[3][1] Mat[1][2] ...`` — the names, not the positions, say which is which;
* ``Roll Pitch Yaw`` in degrees, ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.

The first present of quaternion > matrix > Euler is used.  The result is still in the export's global
frame (ENU/NWU/NED, see :func:`toolkit.conventions.frame_matrix_to_enu` to bring it to ENU).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from converters.xsens_mt_header import EULER_COLUMNS, MAT_COLUMNS, QUAT_COLUMNS
from toolkit import conventions as cv

COLUMNS = {"quat": QUAT_COLUMNS, "mat": MAT_COLUMNS, "euler": EULER_COLUMNS}
"""The columns each representation is read from, in order of preference."""


def representation(columns: list[str] | tuple[str, ...]) -> str | None:
    """The representation to read from an export with these columns (quat > mat > euler), or None."""
    return next((kind for kind, names in COLUMNS.items() if set(names) <= set(columns)), None)


def to_quaternion(columns: Mapping[str, NDArray[np.float64]], kind: str) -> NDArray[np.float64]:
    """(n, 4) unit quaternions (w, x, y, z), sensor -> export global frame; rows with a NaN stay NaN.

    ``columns`` maps column names to float arrays (Euler angles in degrees).
    """
    v = np.stack([columns[c] for c in COLUMNS[kind]], axis=1)
    if kind == "quat":
        with np.errstate(invalid="ignore", divide="ignore"):  # an all-zero row becomes NaN
            return cv.quat_normalize(v)
    if kind == "mat":  # written column by column: (n, 9) -> (n, column j, row i) -> (n, row i, column j)
        return _matrix_to_quat_nan(v.reshape(-1, 3, 3).transpose(0, 2, 1))
    roll, pitch, yaw = np.radians(v).T
    return _matrix_to_quat_nan(cv.euler_zyx_to_matrix(roll, pitch, yaw))


def _matrix_to_quat_nan(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`conventions.matrix_to_quat` with NaN rows passed through as NaN quaternions.

    The printed matrices are orthonormal to about 1e-6; the quaternion is renormalised.  A matrix whose
    determinant is not 1 (within 0.05) is not a rotation and gives NaN.
    """
    with np.errstate(invalid="ignore"):  # the determinant by cofactors, vectorised (NaN rows give NaN)
        det = np.einsum("ni,ni->n", r[:, 0], np.cross(r[:, 1], r[:, 2]))
    ok = np.abs(det - 1.0) < 0.05  # not a rotation (e.g. all zeros) or NaN: NaN, not a guess
    if ok.all():
        return cv.matrix_to_quat(r)
    q = np.full((r.shape[0], 4), np.nan)
    if np.any(ok):
        q[ok] = cv.matrix_to_quat(r[ok])
    return q
