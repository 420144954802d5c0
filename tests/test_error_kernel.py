"""The compiled error-angle core gives the numpy code's bits: ``|w|`` and ``|z|`` of
:func:`toolkit.metrics.orientation_error.error_quaternion` (the Hamilton product, formed independently), and
the angles of rows holding NaN, zero or infinite quaternions as before."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.metrics.error_kernel import error_wz
from toolkit.metrics.orientation_error import error_angles, error_quaternion

component = st.one_of(st.floats(-2.0, 2.0), st.floats(allow_nan=False, allow_infinity=False, width=32),
                      st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-300, 1e150]))
rows = st.lists(st.tuples(*[component] * 8), min_size=1, max_size=50)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _pairs(pairs: list[tuple[float, ...]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Estimate and reference quaternions of the drawn rows, and their error quaternion (numpy)."""
    v = np.array(pairs, dtype=np.float64)
    with np.errstate(all="ignore"):
        return v[:, :4], v[:, 4:], error_quaternion(v[:, :4], v[:, 4:])


@settings(max_examples=300, deadline=None)
@given(rows)
def test_w_and_z_are_the_error_quaternions(pairs: list[tuple[float, ...]]) -> None:
    p, r, e = _pairs(pairs)
    w, z, nan = error_wz(p, r)
    ok = ~(np.isnan(p).any(axis=1) | np.isnan(r).any(axis=1))
    assert nan == (not ok.all())
    np.testing.assert_array_equal(_bits(w[ok]), _bits(np.abs(e[ok, 0])))
    np.testing.assert_array_equal(_bits(z[ok]), _bits(np.abs(e[ok, 3])))


@settings(max_examples=200, deadline=None)
@given(rows)
def test_angles_match_the_error_quaternion(pairs: list[tuple[float, ...]]) -> None:
    p, r, e = _pairs(pairs)
    with np.errstate(all="ignore"):
        w, z = np.abs(e[:, 0]), np.abs(e[:, 3])
        want = (2.0 * np.arccos(np.clip(w, 0.0, 1.0)), 2.0 * np.arctan2(z, w),
                2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0)))
        got = error_angles(p, r)
    for g, x in zip(got, want, strict=True):
        nan = np.isnan(x)
        np.testing.assert_array_equal(np.isnan(g), nan)
        np.testing.assert_array_equal(_bits(g[~nan]), _bits(x[~nan]))


def test_strided_columns_of_a_wider_array() -> None:
    rng = np.random.default_rng(5)
    v = rng.standard_normal((1000, 10))
    p, r = v[:, 1:5], v[:, 6:10]
    got = error_angles(p, r)
    want = error_angles(p.copy(), r.copy())
    e = error_quaternion(p, r)
    np.testing.assert_array_equal(_bits(got[0]), _bits(2.0 * np.arccos(np.clip(np.abs(e[:, 0]), 0.0, 1.0))))
    for g, x in zip(got, want, strict=True):
        np.testing.assert_array_equal(_bits(g), _bits(x))
