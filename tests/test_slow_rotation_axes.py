"""The error split of benchmarks/slow_rotation.py: a known error rotation about and across the field direction."""

import math

import numpy as np

from benchmarks.slow_rotation import error_axes
from toolkit.conventions import quat_mul


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def test_error_about_and_across_the_field() -> None:
    dip = -68.0
    d = math.radians(dip)
    m = np.array([0.0, math.cos(d), math.sin(d)])
    across = np.array([1.0, 0.0, 0.0])  # east is perpendicular to the field (it lies in the north-up plane)
    ref = _axis_angle(np.array([0.3, -0.2, 0.9]), 1.1)[None, :]
    cases = [(m, 0.05, 0.05, 0.0), (-m, 0.05, -0.05, 0.0), (across, 0.07, 0.0, 0.07)]
    for axis, angle, want_about, want_across in cases:
        q_err = _axis_angle(axis, angle)[None, :]
        est = quat_mul(q_err, ref)  # est ⊗ ref* = q_err: a rotation of the global frame
        about, acr = error_axes(est, ref, dip)
        assert math.isclose(about[0], want_about, abs_tol=1e-12)
        assert math.isclose(acr[0], want_across, abs_tol=1e-12)
