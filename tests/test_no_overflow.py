"""Extreme but finite samples (1e300) give results, not numpy RuntimeWarnings (issue 14, class 5).

Norms and frames are computed on rows scaled to a largest component of 1: compared here with Python's
``math.hypot`` (exact to an ulp and free of overflow) and with the frame of the unscaled vectors.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.conventions import row_norm
from toolkit.estimators.triad import acc_mag_matrix

FINITE = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False)
VEC = st.tuples(FINITE, FINITE, FINITE)


@settings(max_examples=300, deadline=None)
@given(rows=st.lists(VEC, min_size=1, max_size=8))
def test_row_norm_is_hypot_without_overflow(rows):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = row_norm(np.array(rows))
    want = np.array([math.hypot(*r) for r in rows])
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)


@settings(max_examples=200, deadline=None)
@given(a=st.tuples(*[st.floats(-1, 1)] * 3), m=st.tuples(*[st.floats(-1, 1)] * 3),
       ka=st.sampled_from([1e-300, 1e-3, 1.0, 9.81, 1e150, 1e300]), km=st.sampled_from([1e-300, 1.0, 1e300]))
def test_triad_frames_do_not_depend_on_the_scale(a, m, ka, km):
    a, m = np.array([a]), np.array([m])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scaled = acc_mag_matrix(a * ka, m * km)
    unit = acc_mag_matrix(a, m)
    if np.all(np.isfinite(scaled)) and np.all(np.isfinite(unit)):
        np.testing.assert_allclose(scaled, unit, atol=1e-9)
        np.testing.assert_allclose(scaled[0] @ scaled[0].T, np.eye(3), atol=1e-9)  # a rotation
