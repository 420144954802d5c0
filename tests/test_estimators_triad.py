"""The instantaneous acc + mag frame against the ``ahrs`` package's TRIAD, and its properties."""

from __future__ import annotations

import numpy as np
import pytest
from ahrs.filters import TRIAD
from helpers.estimators_data import xsens_trial
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from toolkit.conventions import quat_conj, quat_to_matrix
from toolkit.estimators import registry
from toolkit.estimators.triad import Triad, acc_mag_matrix, acc_mag_quaternion


def test_registered() -> None:
    assert registry.get("triad") is Triad
    assert Triad.inputs == ("acc", "mag")


@pytest.mark.parametrize("dip_deg", [0.0, 64.0, -30.0])
def test_matches_ahrs_triad_on_real_data(dip_deg: float) -> None:
    """ahrs's TRIAD returns A = Mb·Mrᵀ, which maps *reference* vectors to *body* vectors (w1 = A v1): that is
    R_SG, the transpose of our R_GS, and its quaternion (ahrs: Chiaverini's method, scalar first) is the
    conjugate of ours.  Its reference frame is whatever v1, v2 are written in: we give gravity's direction
    in ENU, v1 = up = (0, 0, 1) (ahrs's own default is NED's (0, 0, 1) = down, or ENU's (0, 0, −1) — the
    direction of the gravitational pull, opposite to what an accelerometer at rest reads), and the magnetic
    field v2 = (0, cos d, −sin d) (north and down by the dip d).  With gravity primary the dip does not
    matter: only the plane of v1, v2 (north–up) does."""
    d = xsens_trial()
    acc, mag = d["acc"][::7], d["mag"][::7]
    dip = np.radians(dip_deg)
    triad = TRIAD(v1=np.array([0.0, 0.0, 1.0]), v2=np.array([0.0, np.cos(dip), -np.sin(dip)]), frame="ENU")
    a_ref = np.stack([triad.estimate(acc[k], mag[k]) for k in range(len(acc))])
    q_ref = np.stack([triad.estimate(acc[k], mag[k], representation="quaternion") for k in range(len(acc))])
    r = acc_mag_matrix(acc, mag)
    np.testing.assert_allclose(r, a_ref.transpose(0, 2, 1), atol=1e-9)
    q = Triad(100.0).update(np.arange(len(acc)), acc, mag, None)
    np.testing.assert_allclose(np.abs(np.sum(q * quat_conj(q_ref), axis=1)), 1.0, atol=1e-9)


def test_missing_and_degenerate_rows_are_nan() -> None:
    acc = np.array([[0, 0, 9.81], [np.nan, 0, 9.81], [0, 0, 9.81], [0, 0, 0.0]])
    mag = np.array([[0, 0.4, -0.9], [0, 0.4, -0.9], [0, 0, -1.0], [0, 0.4, -0.9]])
    q = acc_mag_quaternion(acc, mag)
    np.testing.assert_allclose(q[0], [1, 0, 0, 0], atol=1e-15)
    assert np.isnan(q[1:]).all()


vec = arrays(np.float64, 3, elements=st.floats(-20, 20, allow_nan=False))


@settings(max_examples=200, deadline=None)
@given(a=vec, m=vec)
def test_right_handed_frame_properties(a: np.ndarray, m: np.ndarray) -> None:
    """For any non-degenerate pair: R_GS is a rotation (det +1), maps a to +up and m into the north–up plane
    with a positive north component."""
    na, nm = np.linalg.norm(a), np.linalg.norm(m)
    assume(na > 1e-3 and nm > 1e-3)
    assume(np.linalg.norm(np.cross(a / na, m / nm)) > 1e-3)
    r = acc_mag_matrix(a, m)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r @ (a / na), [0, 0, 1], atol=1e-12)
    mg = r @ (m / nm)
    assert abs(mg[0]) < 1e-12 and mg[1] > 0
    np.testing.assert_allclose(quat_to_matrix(acc_mag_quaternion(a, m)), r, atol=1e-12)
