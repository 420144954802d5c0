"""For tests of ``process``: an estimate read back from an archive against the float64 estimate it was computed
as, by the bounds its stated quantum implies (toolkit.archive.quantum), derived here independently."""

from __future__ import annotations

import math

import numpy as np

ESTIMATE_DECIMALS = 7
"""The quantum ``process`` stores estimates at by default: 1e-7."""


def rotation_angle(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Per row, the angle (rad) of the rotation between the unit quaternion ``want`` and ``got`` (normalised),
    as ``2·atan2(|vector part|, |scalar part|)`` of ``want* ⊗ got``: accurate for tiny angles, where
    ``2·acos(dot)`` loses half its digits."""
    g = got / np.linalg.norm(got, axis=1, keepdims=True)
    w0, wv = want[:, :1], -want[:, 1:]  # conjugate of want
    g0, gv = g[:, :1], g[:, 1:]
    scalar = (w0 * g0 - np.sum(wv * gv, axis=1, keepdims=True))[:, 0]
    vector = w0 * gv + g0 * wv + np.cross(wv, gv)
    return 2.0 * np.arctan2(np.linalg.norm(vector, axis=1), np.abs(scalar))


def assert_stored_at(got: np.ndarray, want: np.ndarray, decimals: int = ESTIMATE_DECIMALS,
                     atol: float = 0.0) -> float:
    """``got`` is ``want`` rounded to ``10^-decimals``: every component within half a quantum, the same rows
    NaN, and every rotation within ``2·asin(10^-decimals)`` of the float64 one (a component off by at most half
    a quantum moves the quaternion by at most one quantum; a message with a NaN in a column keeps that column
    lossless, within any bound).  ``atol``: how far ``want``, computed another way
    (whole arrays instead of blocks), may be from the float64 estimate the archive rounded, per component.
    Returns the largest angle (rad)."""
    assert got.shape == want.shape
    nan = np.isnan(want)
    assert np.array_equal(np.isnan(got), nan)
    ok = ~nan.any(axis=1)
    half = 0.5 * 10.0**-decimals
    assert np.all(np.abs(got[ok] - want[ok]) <= half * (1 + 1e-9) + atol), np.abs(got[ok] - want[ok]).max()
    angle = rotation_angle(got[ok], want[ok])
    bound = 2.0 * math.asin(10.0**-decimals + 2 * atol)
    assert np.all(angle <= bound), (angle.max(), bound)
    return float(angle.max(initial=0.0))
