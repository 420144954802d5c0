"""``triad``: the instantaneous accelerometer + magnetometer orientation (no filtering).

Every sample on its own: gravity gives the vertical, the magnetic field's horizontal part gives north.
This is the solution TRIAD (with gravity as the primary vector), FQA, SAAM and their relatives all reduce to
for one accelerometer and one magnetometer sample, and the frame step of the seed's method.

The frame, in the sensor frame (right-handed, see docs/design.md §3):

* ``up    = a / ‖a‖``                 (an accelerometer at rest reads +g on its up axis)
* ``east  = (m × a) / ‖m × a‖``       (m points north and, in the northern hemisphere, down)
* ``north = up × east``

``R_GS`` has rows ``east, north, up`` (row i of R_GS is global axis i written in sensor coordinates), and the
quaternion is sensor -> ENU with y = magnetic north.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import matrix_to_quat, scaled_rows
from toolkit.estimators.base import Estimator
from toolkit.estimators.registry import register

DEGENERATE_NORM = 1e-12
"""A frame is degenerate (no estimate) when ‖a‖ or ‖m × a‖ (relative to max(‖a‖, 1)) is not above this."""


def acc_mag_matrix(acc: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
    """``R_GS`` (..., 3, 3) of the right-handed east/north/up frame built from ``acc`` and ``mag`` (..., 3).

    Units do not matter (only directions are used).  Rows where either vector is missing (NaN), zero, or
    the two are parallel (no horizontal field) are NaN.
    """
    # Only directions matter: rows scaled to a largest component of 1 cannot overflow (values of 1e300).
    a, _ = scaled_rows(acc)
    m, _ = scaled_rows(mag)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    e = np.cross(m, a)
    ne = np.linalg.norm(e, axis=-1, keepdims=True)
    # A degenerate frame is no estimate: NaN rather than an arbitrary axis.
    bad = ~((na > DEGENERATE_NORM) & (ne > DEGENERATE_NORM * np.maximum(na, 1.0)))
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate rows: NaN/inf here, set to NaN below
        up = a / na
        east = e / ne
        north = np.cross(up, east)
    r = np.stack([east, north, up], axis=-2)
    r[np.broadcast_to(bad[..., None], r.shape)] = np.nan
    return r


def acc_mag_quaternion(acc: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
    """Quaternions (..., 4) ``(w, x, y, z)``, sensor -> ENU, ``w >= 0``, of :func:`acc_mag_matrix`."""
    return matrix_to_quat(acc_mag_matrix(acc, mag))


@register
class Triad(Estimator):
    """Instantaneous acc + mag orientation, sample by sample (no state, no filtering)."""

    name: ClassVar[str] = "triad"
    inputs: ClassVar[tuple[str, ...]] = ("acc", "mag")
    defaults: ClassVar[dict[str, Any]] = {}
    description: ClassVar[str] = "instantaneous accelerometer + magnetometer frame (TRIAD with gravity primary)"

    def update(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Quaternions (n, 4) for the n samples of the block; NaN where acc or mag is missing."""
        if acc is None or mag is None:
            raise ValueError("triad needs acc and mag")
        return acc_mag_quaternion(acc, mag).reshape(-1, 4)
