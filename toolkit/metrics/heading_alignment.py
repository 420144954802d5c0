"""A constant heading offset between a reference's global frame and magnetic north, estimated and removed.

Optical motion capture and Xsens MVN give orientations in a global frame whose vertical is up but whose
horizontal axes point wherever the lab or the calibration put them; gyrofree's estimates are in ENU with
y = magnetic north.  The two then differ by a constant rotation ``q_z(ψ)`` about the vertical:
``q_est ≈ q_z(ψ) ⊗ q_ref``, so the error quaternion ``q_err = q_est ⊗ q_ref*`` is ≈ ``q_z(ψ)``.

**Estimate.**  ``ψ`` is the chordal least-squares fit over the scored samples: the unit quaternion
``q_z(ψ) = (cos ψ/2, 0, 0, sin ψ/2)`` that maximises ``Σ (q_z(ψ) · q_err,i)²`` (squared: ``q`` and ``−q``
are one rotation).  With ``c = cos ψ/2``, ``s = sin ψ/2`` that is the principal eigenvector of the 2 × 2
matrix ``Σ [w² wz; wz z²]`` of the error quaternions' ``w`` and ``z`` — three sums, accumulated block by
block (:class:`HeadingOffset`).  Samples with a large inclination error (small ``w² + z²``) weigh little.
For errors that are pure heading rotations it is the circular mean of the heading errors (exactly, when
they are all equal).

**Removal.**  The aligned reference is ``q_z(ψ) ⊗ q_ref`` (:func:`align_heading`): the reference's frame
turned onto the estimate's magnetic north.  ``ψ`` is in ``(−π, π]``, positive counter-clockwise seen from
above (a rotation about +z, up).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import quat_mul
from toolkit.metrics.orientation_error import error_quaternion


def heading_quaternion(psi: float) -> NDArray[np.float64]:
    """``q_z(ψ)``: the rotation by ``psi`` radians about the global vertical (ENU z, up)."""
    return np.array([np.cos(psi / 2.0), 0.0, 0.0, np.sin(psi / 2.0)])


def align_heading(q_ref: ArrayLike, psi: float) -> NDArray[np.float64]:
    """The reference ``q_ref`` (..., 4) re-expressed in the frame turned by ``psi`` about the vertical:
    ``q_z(ψ) ⊗ q_ref``."""
    return quat_mul(heading_quaternion(psi), np.asarray(q_ref, dtype=np.float64))


class HeadingOffset:
    """Streaming least-squares estimate of the heading offset ``ψ`` with ``q_est ≈ q_z(ψ) ⊗ q_ref``."""

    def __init__(self) -> None:
        self.n = 0
        self._ww = self._wz = self._zz = 0.0

    def add(self, q_est: ArrayLike, q_ref: ArrayLike) -> None:
        """Add paired samples (n, 4) each; rows with a NaN in either are skipped."""
        e = error_quaternion(np.asarray(q_est, dtype=np.float64).reshape(-1, 4),
                             np.asarray(q_ref, dtype=np.float64).reshape(-1, 4))
        e = e[np.all(np.isfinite(e), axis=1)]
        w, z = e[:, 0], e[:, 3]
        self.n += int(w.size)
        self._ww += float(w @ w)
        self._wz += float(w @ z)
        self._zz += float(z @ z)

    def offset(self) -> float | None:
        """``ψ`` in radians, in ``(−π, π]``; None without samples."""
        if self.n == 0:
            return None
        vals, vecs = np.linalg.eigh(np.array([[self._ww, self._wz], [self._wz, self._zz]]))
        c, s = vecs[:, int(np.argmax(vals))]
        psi = 2.0 * float(np.arctan2(s, c))  # (c, s) and (−c, −s) give ψ and ψ ± 2π: one rotation
        return float(np.arctan2(np.sin(psi), np.cos(psi)))
