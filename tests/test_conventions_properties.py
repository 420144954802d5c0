"""Property tests (hypothesis) for :mod:`toolkit.conventions`.

Each property is checked against a second, independent construction: rotation matrices built from
elementary axis rotations, the quaternion sandwich product written out with ``quat_mul``, wrapped counters
produced by ``%`` from a known monotone sequence, and so on.
"""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest
from helpers.counter_oracles import unwrap_by_loop, unwrap_counter
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from toolkit import conventions as cv
from toolkit.errors import ParameterError, UserError

FINITE = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)
ANGLE = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


@st.composite
def quats(draw, n: int | None = None) -> np.ndarray:
    """Non-degenerate (not necessarily unit) quaternions, shape (n, 4) or (4,)."""
    shape = (4,) if n is None else (n, 4)
    q = draw(hnp.arrays(np.float64, shape, elements=FINITE))
    norms = np.linalg.norm(q, axis=-1)
    assume(np.all(norms > 1e-3))
    return q


@st.composite
def vectors(draw, n: int = 5) -> np.ndarray:
    return draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-100, 100, allow_nan=False)))


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _same_rotation(p: np.ndarray, q: np.ndarray, tol: float = 1e-9) -> bool:
    """q and -q are the same rotation: |<p, q>| = 1 for unit quaternions."""
    d = np.abs(np.sum(cv.quat_normalize(p) * cv.quat_normalize(q), axis=-1))
    return bool(np.all(np.abs(d - 1.0) < tol))


# -- quaternions and matrices ------------------------------------------------------------------------------


@given(quats(n=6))
def test_matrix_is_a_proper_rotation(q):
    r = cv.quat_to_matrix(q)
    eye = np.broadcast_to(np.eye(3), r.shape)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


@given(quats(n=6))
@settings(deadline=None)  # the first call loads the compiled matrix_to_quat
def test_quat_matrix_quat_round_trip(q):
    back = cv.matrix_to_quat(cv.quat_to_matrix(q))
    assert np.all(back[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-12)
    assert _same_rotation(back, q)


@given(quats(n=4), vectors(n=4))
def test_rotation_equals_the_sandwich_product(q, v):
    """``quat_rotate`` (through the matrix) equals ``q ⊗ (0, v) ⊗ q*`` written with quat_mul."""
    u = cv.quat_normalize(q)
    pure = np.concatenate([np.zeros((v.shape[0], 1)), v], axis=1)
    sandwich = cv.quat_mul(cv.quat_mul(u, pure), cv.quat_conj(u))
    np.testing.assert_allclose(sandwich[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(cv.quat_rotate(q, v), sandwich[:, 1:], atol=1e-9)


@given(quats(), quats(), quats())
def test_quat_mul_is_associative_and_matches_matrix_product(p, q, r):
    np.testing.assert_allclose(cv.quat_mul(cv.quat_mul(p, q), r), cv.quat_mul(p, cv.quat_mul(q, r)), atol=1e-12)
    np.testing.assert_allclose(cv.quat_to_matrix(cv.quat_mul(p, q)), cv.quat_to_matrix(p) @ cv.quat_to_matrix(q),
                               atol=1e-12)
    # |p q| = |p| |q|
    np.testing.assert_allclose(np.linalg.norm(cv.quat_mul(p, q)), np.linalg.norm(p) * np.linalg.norm(q), rtol=1e-12)


@given(quats(n=3))
def test_conjugate_is_the_inverse(q):
    u = cv.quat_normalize(q)
    ident = cv.quat_mul(u, cv.quat_conj(u))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (3, 1)), atol=1e-12)


@given(hnp.arrays(np.float64, 3, elements=FINITE), st.floats(0.0, math.pi))
def test_axis_angle_quaternion_matches_rodrigues(axis, angle):
    """q = (cos θ/2, sin θ/2 · n) against Rodrigues' formula R = I + sinθ K + (1 − cosθ) K²; angle back."""
    assume(np.linalg.norm(axis) > 1e-3)
    n = axis / np.linalg.norm(axis)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    rod = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
    q = _axis_angle_quat(n, angle)
    np.testing.assert_allclose(cv.quat_to_matrix(q), rod, atol=1e-12)
    assert abs(float(cv.quat_angle(q)) - angle) < 1e-6
    # the matrix trace gives the same angle: tr R = 1 + 2 cos θ
    tr_angle = math.acos(max(-1.0, min(1.0, (np.trace(rod) - 1) / 2)))
    assert abs(float(cv.quat_angle(q)) - tr_angle) < 1e-6


def test_matrix_to_quat_near_180_degrees_is_accurate():
    """Shepperd's branches: rotations by π about each axis (trace = −1) come back exactly."""
    for axis in np.eye(3):
        q = _axis_angle_quat(axis, math.pi)
        back = cv.matrix_to_quat(cv.quat_to_matrix(q))
        assert _same_rotation(back, q, 1e-12)


def test_matrix_to_quat_keeps_nan_rows_nan():
    r = np.stack([np.eye(3), np.full((3, 3), np.nan)])
    q = cv.matrix_to_quat(r)
    np.testing.assert_array_equal(q[0], [1.0, 0, 0, 0])
    assert np.all(np.isnan(q[1]))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), odd=st.sampled_from(["none", "zeros", "nan", "scaled", "reflection"]),
       frame=st.sampled_from(["", *cv.GLOBAL_FRAMES]))
def test_cells_to_quat_rows_equals_the_stacked_numpy_path(seed, odd, frame):
    """The xsens-mt converter's matrix columns to quaternions without stacking: bit for bit the quaternions of
    ``matrix_to_quat`` on the stacked matrices, NaN exactly where the cofactor determinant is not within 0.05
    of 1 (the numpy formula it replaced); with a frame, bit for bit ``frame_to_enu`` of those (the product in
    the same pass), and ``quat_mul_left_rows`` the same bits as ``frame_to_enu``."""
    from toolkit.conventions_kernel import cells_to_quat_rows, quat_mul_left_rows

    rng = np.random.default_rng(seed)
    q0 = rng.normal(size=(300, 4))
    r = cv.quat_to_matrix(q0 / np.linalg.norm(q0, axis=1, keepdims=True))
    rows = rng.integers(0, 300, 30)
    scaled = r[rows] * 1.01 ** rng.integers(-2, 3, (30, 1, 1))  # determinants 0.94 to 1.06: both sides of 0.05
    r[rows] = {"none": r[rows], "zeros": 0.0, "nan": np.nan, "scaled": scaled, "reflection": -r[rows]}[odd]
    r = np.round(r, 6)  # as printed
    got = np.empty((300, 4))
    left = cv.matrix_to_quat(cv.frame_matrix_to_enu(frame)) if frame else np.empty(0)
    cells_to_quat_rows(tuple(np.ascontiguousarray(r[:, i, j]) for j in range(3) for i in range(3)), got, left)
    with np.errstate(invalid="ignore", divide="ignore"):
        want = cv.matrix_to_quat(r)
        want[~(np.abs(np.einsum("ni,ni->n", r[:, 0], np.cross(r[:, 1], r[:, 2])) - 1.0) < 0.05)] = np.nan
    if frame:
        rotated = np.empty_like(want)
        quat_mul_left_rows(left, want, rotated)
        assert rotated.view(np.int64).tolist() == cv.frame_to_enu(want, frame).view(np.int64).tolist()
        want = cv.frame_to_enu(want, frame)  # (NaN rows too: the bits the converter wrote before)
    assert got.view(np.int64).tolist() == want.view(np.int64).tolist()


# -- Euler ZYX ---------------------------------------------------------------------------------------------


PITCH = st.floats(min_value=-math.pi / 2 + 1e-3, max_value=math.pi / 2 - 1e-3, allow_nan=False)


@given(ANGLE, PITCH, ANGLE)
def test_euler_matrix_is_rz_ry_rx(roll, pitch, yaw):
    np.testing.assert_allclose(cv.euler_zyx_to_matrix(roll, pitch, yaw), _rz(yaw) @ _ry(pitch) @ _rx(roll),
                               atol=1e-12)


@given(ANGLE, PITCH, ANGLE)
def test_euler_round_trip(roll, pitch, yaw):
    rpy = cv.matrix_to_euler_zyx(cv.euler_zyx_to_matrix(roll, pitch, yaw))
    # angles come back modulo 2π (±π are the same yaw/roll)
    for got, want in zip(rpy, (roll, pitch, yaw), strict=True):
        assert abs(math.remainder(float(got) - want, 2 * math.pi)) < 1e-9


@given(quats(n=5))
@settings(deadline=None)  # the first call loads the compiled matrix_to_quat
def test_quat_euler_quat_round_trip(q):
    """quaternion -> matrix -> Euler -> matrix -> quaternion is the same rotation (away from gimbal lock)."""
    r = cv.quat_to_matrix(q)
    assume(np.all(np.abs(r[:, 2, 0]) < 0.999))
    rpy = cv.matrix_to_euler_zyx(r)
    r2 = cv.euler_zyx_to_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    np.testing.assert_allclose(r2, r, atol=1e-9)
    assert _same_rotation(cv.matrix_to_quat(r2), q, 1e-9)


@given(hnp.arrays(np.float64, 7, elements=ANGLE), ANGLE, ANGLE)
def test_euler_broadcasts_scalars_against_arrays(pitch, roll, yaw):
    pitch = np.clip(pitch, -1.5, 1.5)
    r = cv.euler_zyx_to_matrix(roll, pitch, yaw)
    assert r.shape == (7, 3, 3)
    for i in range(7):
        np.testing.assert_allclose(r[i], _rz(yaw) @ _ry(pitch[i]) @ _rx(roll), atol=1e-12)


def test_euler_of_a_published_example():
    """Xsens/aerospace ZYX by hand: yaw 90° turns sensor x (forward) to global y; roll 90° turns sensor y
    to global z."""
    r = cv.euler_zyx_to_matrix(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    r = cv.euler_zyx_to_matrix(math.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-15)


# -- frames ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("frame", cv.GLOBAL_FRAMES)
def test_frame_maps_are_proper_rotations_sending_north_and_up_to_enu(frame):
    m = cv.frame_matrix_to_enu(frame)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=0)
    assert np.linalg.det(m) == pytest.approx(1.0)
    north = {"ENU": [0, 1, 0], "NWU": [1, 0, 0], "NED": [1, 0, 0]}[frame]
    up = {"ENU": [0, 0, 1], "NWU": [0, 0, 1], "NED": [0, 0, -1]}[frame]
    np.testing.assert_array_equal(m @ north, [0, 1, 0])
    np.testing.assert_array_equal(m @ up, [0, 0, 1])
    assert np.array_equal(cv.frame_matrix_to_enu(frame.lower()), m)


def test_unknown_frame_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="ENU, NWU, NED"):
        cv.frame_matrix_to_enu("XYZ")


@given(quats(n=4), vectors(n=4), st.sampled_from(cv.GLOBAL_FRAMES))
@settings(deadline=None)  # the first call loads the compiled matrix_to_quat
def test_frame_to_enu_rotates_into_enu(q, v, frame):
    """``q_enu`` maps a sensor vector to M · (q_frame applied to it)."""
    m = cv.frame_matrix_to_enu(frame)
    q_enu = cv.frame_to_enu(q, frame)
    np.testing.assert_allclose(cv.quat_rotate(q_enu, v), (m @ cv.quat_rotate(q, v).T).T, atol=1e-9)


@given(quats(n=20), st.floats(-80, 80), st.sampled_from(["ENU", "NWU"]))
@settings(max_examples=60, deadline=None)
def test_heading_detection_finds_the_frame_a_field_was_rotated_into(q_enu, dip_deg, frame):
    """Synthetic export: sensor field = R_enu^T · (0, cos dip, −sin dip); orientations expressed in ``frame``."""
    dip = math.radians(dip_deg)
    m_enu = np.array([0.0, math.cos(dip), -math.sin(dip)])
    r_enu = cv.quat_to_matrix(q_enu)
    m_sensor = np.einsum("nji,j->ni", r_enu, m_enu)
    q_frame_to_enu = cv.matrix_to_quat(cv.frame_matrix_to_enu(frame))
    q_export = cv.quat_mul(cv.quat_conj(q_frame_to_enu), cv.quat_normalize(q_enu))
    got, off = cv.detect_heading_frame(q_export, m_sensor)
    assert got == frame
    assert off < 1e-6


def test_heading_detection_refuses_without_usable_samples():
    with pytest.raises(ValueError, match="no sample"):
        cv.detect_heading_frame(np.full((3, 4), np.nan), np.ones((3, 3)))


# -- units and time ----------------------------------------------------------------------------------------


@given(hnp.arrays(np.float64, (9, 3), elements=st.integers(-2000, 2000).map(lambda i: i / 1000)),
       st.floats(1e-3, 1e3))
def test_field_scale_is_scale_equivariant(m, k):
    assume(np.sum(np.linalg.norm(m, axis=1) > 0) >= 1)
    assert cv.robust_field_scale(k * m) == pytest.approx(k * cv.robust_field_scale(m), rel=1e-12)


def test_field_scale_ignores_nan_and_zero_rows_and_refuses_none():
    m = np.array([[3.0, 4, 0], [np.nan, 0, 0], [0, 0, 0], [0, 6, 8], [0, 0, 7]])
    assert cv.robust_field_scale(m) == 7.0  # median of 5, 10, 7
    with pytest.raises(ValueError):
        cv.robust_field_scale(np.zeros((4, 3)))


@given(st.integers(4, 32), st.integers(0, 2**40),
       st.lists(st.integers(0, 2**32), min_size=0, max_size=200), st.lists(st.integers(1, 199), max_size=4))
def test_counter_unwrapper_recovers_a_monotone_sequence_however_chunked(bits, start, raw_steps, cuts):
    mod = 1 << bits
    steps = [s % (mod // 2) for s in raw_steps]  # every step shorter than half a wrap (repeats allowed)
    seq = np.cumsum([start] + steps, dtype=np.int64)
    wrapped = seq % mod
    un = cv.CounterUnwrapper(bits, late_window=0)
    edges = [0, *sorted(c for c in cuts if c < wrapped.size), wrapped.size]
    parts = [un(wrapped[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    got = np.concatenate([p[0] for p in parts])
    keep = np.concatenate([p[1] for p in parts])
    assert got.dtype == np.int64
    assert got[0] == wrapped[0]
    np.testing.assert_array_equal(got - got[0], seq - seq[0])
    np.testing.assert_array_equal(got, unwrap_counter(wrapped, bits))  # the plain oracle agrees
    np.testing.assert_array_equal(keep[1:], np.diff(seq) > 0)  # repeats dropped, nothing else
    assert un.repeats == steps.count(0) and un.reboots == 0


@st.composite
def counter_runs(draw) -> tuple[int, int, int, int | None, np.ndarray]:
    """``(bits, late_window, reboot_step, max_forward, raw)``: a counter stepping forward by 1, with gaps, repeats,
    late packets (steps back within the window, also across a wrap), reboots and wraps, as the device writes it."""
    bits, late = draw(st.sampled_from([(16, 64), (32, 10_000), (8, 4)]))
    mod = 1 << bits
    moves = st.one_of(st.just(1), st.integers(2, max(2, mod // 3)), st.just(0), st.integers(-late, -1),
                      st.integers(-mod + 1, -late - 1), st.integers(mod - late, mod - 1))
    steps = draw(st.lists(st.one_of(st.just(1), moves), min_size=0, max_size=120))
    raw = np.cumsum([draw(st.integers(0, mod - 1)), *steps], dtype=np.int64) % mod
    forward = draw(st.one_of(st.none(), st.integers(1, mod - 1)))
    return bits, late, draw(st.integers(1, 100)), forward, raw


@settings(max_examples=150, deadline=None)
@given(counter_runs(), st.lists(st.integers(1, 120), max_size=6, unique=True))
def test_counter_unwrapper_in_any_chunks_follows_its_rule_row_by_row(run, cuts):
    """Late, repeated, wrapped and rebooted counters split anywhere: the same unwrapped values, kept rows, steps
    and counts as one call, and as the documented rule applied one row at a time (a plain loop)."""
    bits, late, reboot_step, forward, raw = run
    edges = [0, *sorted(c for c in cuts if c < raw.size), raw.size]
    whole = cv.CounterUnwrapper(bits, late, reboot_step, forward)
    one = whole(raw)
    un = cv.CounterUnwrapper(bits, late, reboot_step, forward)
    parts, late_rows, reboot_rows = [], [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        parts.append(un(raw[a:b]))
        late_rows += (un.chunk_late + a).tolist()
        reboot_rows += (un.chunk_reboots + a).tolist()
        if b > a:
            assert un.before_first_row == (None if a == 0 else int(raw[a - 1]))
    oracle = unwrap_by_loop(raw, bits, late, reboot_step, forward)
    for k, expected in enumerate((oracle.unwrapped, oracle.keep, oracle.step)):
        got = np.concatenate([p[k] for p in parts]) if parts else np.zeros(0)
        np.testing.assert_array_equal(got, np.asarray(expected, dtype=got.dtype))
        np.testing.assert_array_equal(one[k], got)
    assert late_rows == oracle.late == whole.chunk_late.tolist()
    assert reboot_rows == oracle.reboots == whole.chunk_reboots.tolist()
    for u in (un, whole):
        assert (u.late, u.reboots, u.repeats) == (len(oracle.late), len(oracle.reboots), oracle.repeats)
        assert u.wraps == (oracle.top >> bits if raw.size else 0)


def test_counter_unwrapper_documented_example_and_16_bit_packet_counter():
    np.testing.assert_array_equal(cv.CounterUnwrapper(16, 0)([65534, 65535, 0, 1])[0], [65534, 65535, 65536, 65537])
    c = np.arange(60000, 60000 + 3 * 65536, 7) % 65536
    np.testing.assert_array_equal(cv.CounterUnwrapper(16, 64)(c)[0], np.arange(60000, 60000 + 3 * 65536, 7))
    assert cv.CounterUnwrapper(16, 64)(np.array([], dtype=np.int64))[0].size == 0


@given(st.integers(-(10**15), 10**15))
def test_ns_seconds_round_trip(t_ns):
    t0 = 1_600_000_000 * cv.NS_PER_S
    back = cv.seconds_to_ns(cv.ns_to_seconds(np.array([t0 + t_ns]), t0)) + t0
    assert abs(int(back[0]) - (t0 + t_ns)) <= 1


@given(st.integers(-(2**70), 2**70))
def test_log_times_outside_int64_ns_from_2000_are_refused_with_the_range(t):
    if t < cv.EARLIEST_NS:
        with pytest.raises(UserError, match="before 2000.*2262-04-11"):
            cv.check_log_time(t)
    elif t > 2**63 - 1:
        with pytest.raises(UserError, match="after 2262-04-11.*2000-01-01T00:00:00Z to 2262"):
            cv.check_log_time(t)
    else:
        assert cv.check_log_time(t) == t


@given(st.datetimes(timezones=st.just(dt.UTC)))
def test_parse_time_of_any_date_is_exact_or_refused_with_the_range(d):
    text = d.isoformat()
    ns = (d - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)) // dt.timedelta(microseconds=1) * 1000
    if cv.EARLIEST_NS <= ns <= 2**63 - 1:
        assert cv.parse_time(text) == ns
    else:
        with pytest.raises(UserError, match="2000-01-01T00:00:00Z to 2262-04-11"):
            cv.parse_time(text)


@pytest.mark.parametrize("text", ["inf", "1e300", "9999-12-31T23:59:59Z", "2262-04-12T00:00:00Z", "fast", "-1",
                                  "99999999999999999999999"])
def test_parse_time_refuses_nonsense_with_a_message(text):
    with pytest.raises(ParameterError, match="^start_ns ") as e:
        cv.parse_time(text)
    assert e.value.parameter == "start_ns"


@given(st.lists(st.integers(-50, 50), max_size=30), st.none() | st.integers(-60, 60))
def test_increasing_mask_keeps_each_row_later_than_every_row_before(t: list[int], last: int | None) -> None:
    """Row i is kept iff it is later than ``last`` and than all rows before it, kept or not (a dropped row is
    never above the running maximum), by a loop; and with ``keep`` all True the mask is the same."""
    arr = np.array(t, dtype=np.int64)
    expected = [(last is None or v > last) and all(v > u for u in t[:i]) for i, v in enumerate(t)]
    assert cv.increasing_mask(arr, last).tolist() == expected
    assert cv.increasing_mask(arr, last, keep=np.ones(arr.size, bool)).tolist() == expected


# Any float (NaN of either sign, with payloads, ±inf, 1e300, subnormals, zeros) in rows of 1-4 columns, up
# to 2 leading axes of up to 10 (past numpy's 8-wide vector loops, whose tails keep a different NaN).
ANY_FLOAT = st.one_of(st.sampled_from([0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300,
                                       1.7976931348623157e308, 5e-324]), st.floats(width=64))
ANY_ROWS = st.integers(1, 4).flatmap(lambda n: hnp.arrays(
    np.float64, hnp.array_shapes(min_dims=0, max_dims=2, max_side=10).map(lambda lead: (*lead, n)),
    elements=ANY_FLOAT))


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


@settings(max_examples=600, deadline=None)
@given(v=ANY_ROWS)
def test_row_norm_and_quat_normalize_have_the_bits_of_np_linalg_norm(v):
    # row_norm and quat_normalize add squares column by column for speed; they must keep exactly the bits
    # of np.linalg.norm over the last axis (of the scaled rows for row_norm), NaN signs and payloads too.
    with np.errstate(all="ignore"):
        s = np.max(np.abs(v), axis=-1, keepdims=True)
        s = np.where((s > 0) & np.isfinite(s), s, 1.0)
        want_norm = np.linalg.norm(v / s, axis=-1) * s[..., 0]
        want_unit = v / np.linalg.norm(v, axis=-1, keepdims=True)
        assert np.array_equal(_bits(cv.row_norm(v)), _bits(want_norm))
        assert np.array_equal(_bits(cv.quat_normalize(v)), _bits(want_unit))
