"""error_angles takes |w| and |z| of the error quaternion without forming it whole: the same bits as the
angles computed from :func:`error_quaternion` (hypothesis: any finite floats, ±inf, 1e300, subnormals, and
NaN of either sign). NaNs carrying payloads are left out: nothing in gyrofree makes them, and which of two
payloads numpy's vector loops keep differs between their bodies and tails."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from toolkit.metrics.orientation_error import error_angles, error_quaternion

ANY_FLOAT = st.one_of(st.sampled_from([0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300,
                                       5e-324, 1.0]), st.floats(width=64, allow_nan=False), st.floats(-1, 1))
PAIRS = st.integers(0, 40).flatmap(lambda n: st.tuples(hnp.arrays(np.float64, (n, 4), elements=ANY_FLOAT),
                                                       hnp.arrays(np.float64, (n, 4), elements=ANY_FLOAT)))


@settings(max_examples=600, deadline=None)
@given(pair=PAIRS)
def test_error_angles_have_the_bits_of_the_error_quaternion(pair):
    q_est, q_ref = pair
    with np.errstate(all="ignore"):
        e = error_quaternion(q_est, q_ref)
        w, z = np.abs(e[:, 0]), np.abs(e[:, 3])
        want = (2.0 * np.arccos(np.clip(w, 0.0, 1.0)), 2.0 * np.arctan2(z, w),
                2.0 * np.arccos(np.clip(np.sqrt(w * w + z * z), 0.0, 1.0)))
        got = error_angles(q_est, q_ref)
    for g, x in zip(got, want, strict=True):
        assert np.array_equal(g.view(np.uint64), x.view(np.uint64))
