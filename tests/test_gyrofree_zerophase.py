"""The ``zerophase`` estimator (gyrofree v1): exact static poses, zero lag, rejection + hold, streaming."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.estimators_data import broad_trial, run_in_blocks
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.conventions import quat_rotate, quat_to_matrix
from toolkit.estimators import registry
from toolkit.estimators.gyrofree_zerophase import ZeroPhase, dip_angle_deg, estimate_array, gaussian_kernel
from toolkit.estimators.seed import Seed
from toolkit.metrics.orientation_error import error_angles

G = 9.81


def _trial() -> tuple[np.ndarray, np.ndarray, float]:
    d = broad_trial()
    return d["acc"].copy(), d["mag"].copy(), d["fs"]


def _field(incl_deg: float, size: float = 1.0) -> np.ndarray:
    """Earth field in ENU (y = magnetic north), pointing down by ``incl_deg``."""
    i = np.radians(incl_deg)
    return size * np.array([0.0, np.cos(i), -np.sin(i)])


def _sensor_readings(q: np.ndarray, field_enu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """acc and mag in the sensor frame for orientations q (sensor -> ENU) at rest: v_s = R^T v_g."""
    r = quat_to_matrix(q)
    acc = np.einsum("nji,j->ni", r, np.array([0.0, 0.0, G]))
    mag = np.einsum("nji,j->ni", r, field_enu)
    return acc, mag


def test_registered_with_its_inputs_and_parameters() -> None:
    assert registry.get("zerophase") is ZeroPhase and ZeroPhase.inputs == ("acc", "mag")  # never the gyroscope
    with pytest.raises(ValueError, match="unknown parameter"):
        ZeroPhase(100.0, window_s=0.1)
    with pytest.raises(ValueError, match="sigma_acc_s must be >= 0"):
        ZeroPhase(100.0, sigma_acc_s=-1.0)


def test_kernel_is_a_normalised_symmetric_gaussian() -> None:
    k = gaussian_kernel(2.0, 10)
    assert k.sum() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_array_equal(k, k[::-1])
    assert np.count_nonzero(k) == 17  # truncated at ±4σ = ±8 samples
    # ratio of neighbouring taps of a Gaussian: exp(-((t+1)² - t²) / (2σ²))
    assert k[11] / k[10] == pytest.approx(np.exp(-1 / 8), rel=1e-14)
    np.testing.assert_array_equal(gaussian_kernel(0.0, 3), [0, 0, 0, 1, 0, 0, 0])


def test_static_pose_is_recovered_exactly_including_the_edges() -> None:
    q_true = np.array([0.8, 0.2, -0.4, 0.4])
    q_true /= np.linalg.norm(q_true)
    n = 2000
    acc, mag = _sensor_readings(np.tile(q_true, (n, 1)), _field(66.0, 0.95))
    q = estimate_array(acc, mag, 100.0)
    assert q.shape == (n, 4)
    total, _, _ = error_angles(q, np.tile(q_true, (n, 1)))
    assert np.max(total) < 1e-7  # radians; arccos near 1 limits the resolution of the angle itself
    np.testing.assert_allclose(quat_to_matrix(q), quat_to_matrix(np.tile(q_true, (n, 1))), atol=1e-13)


def test_learned_field_and_dip_match_the_hand_values() -> None:
    n = 3000
    rng = np.random.default_rng(1)
    q = rng.normal(size=(n, 4))
    acc, mag = _sensor_readings(q / np.linalg.norm(q, axis=1, keepdims=True), _field(60.0, 0.95))
    est = ZeroPhase(100.0)
    est.update(np.zeros(n, np.int64), acc, mag, None)
    assert est.field0 == pytest.approx(0.95, abs=1e-12)
    assert est.dip0 == pytest.approx(-60.0, abs=1e-9)
    np.testing.assert_allclose(dip_angle_deg(acc, mag), -60.0, atol=1e-9)


def test_zero_phase_a_turning_sensor_has_no_heading_lag() -> None:
    # A level sensor turning about the vertical at 90 deg/s.  A symmetric kernel averages a rotating unit
    # vector to one that points exactly at the centre sample's direction (the sines cancel pairwise), so
    # the heading error is zero; the seed's trailing window lags by (W - 1)/2 samples of rotation.
    fs, n = 100.0, 1500
    yaw = np.radians(90.0) * np.arange(n) / fs
    q = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    acc, mag = _sensor_readings(q, _field(66.0))
    est = estimate_array(acc, mag, fs)
    _, heading, incl = error_angles(est, q)
    core = slice(100, n - 100)
    assert np.max(heading[core]) < 1e-6
    assert np.max(incl[core]) < 1e-6
    seed = Seed(fs).update(np.zeros(n, np.int64), acc, mag, None)
    _, h_seed, _ = error_angles(seed, q)
    w = 10  # round(0.1 s * 100 Hz): the trailing average alone lags by 4.5 samples = 4.05 deg here, and the
    # Kalman stage adds a little more (the averaged vectors are shorter than 1, so R > 0 and K < 1)
    lag = np.radians(90.0) * (w - 1) / 2 / fs
    assert lag <= np.median(h_seed[core]) < 1.01 * lag


def test_a_magnet_and_an_impact_are_rejected_and_the_direction_held() -> None:
    q_true = np.array([0.9, 0.1, 0.3, -0.3])
    q_true /= np.linalg.norm(q_true)
    n, fs = 3000, 100.0
    qs = np.tile(q_true, (n, 1))
    acc, mag = _sensor_readings(qs, _field(66.0))
    mag[1500:1800] += np.array([0.5, 0.2, 0.0])  # a magnet for 3 s: longer than the kernel
    acc[1000:1003] += np.array([40.0, 0.0, 0.0])  # a sideways impact: |a| >= 30 m/s², beyond the 2 g tolerance
    q = estimate_array(acc, mag, fs)
    total, _, _ = error_angles(q, qs)
    assert np.max(total) < 1e-7
    q_plain = estimate_array(acc, mag, fs, mag_tol=np.inf, dip_tol_deg=np.inf, acc_tol=np.inf)
    total_plain, _, _ = error_angles(q_plain, qs)
    assert np.degrees(np.max(total_plain[1500:1800])) > 10.0
    assert np.degrees(np.max(total_plain[990:1010])) > 1.0  # the impact tilts the unguarded estimate


def test_missing_rows_are_filled_from_their_neighbours() -> None:
    q_true = np.array([1.0, 0.0, 0.0, 0.0])
    acc, mag = _sensor_readings(np.tile(q_true, (500, 1)), _field(66.0))
    acc[200:205] = np.nan
    mag[300] = np.nan
    q = estimate_array(acc, mag, 100.0)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.abs(q[:, 0]), 1.0, atol=1e-13)


def test_the_gyroscope_is_never_used() -> None:
    acc, mag, fs = _trial()
    a, m = acc[:3000], mag[:3000]
    est1, est2 = ZeroPhase(fs), ZeroPhase(fs)
    t = np.zeros(3000, np.int64)
    gyr = np.random.default_rng(0).normal(size=(3000, 3))
    q1 = np.concatenate([est1.update(t, a, m, gyr), est1.finish()])
    q2 = np.concatenate([est2.update(t, a, m, None), est2.finish()])
    np.testing.assert_array_equal(q1, q2)


def test_real_trial_orientation_is_plausible() -> None:
    acc, mag, fs = _trial()
    q = estimate_array(acc, mag, fs)
    # The estimate's own gravity: rotating acc into ENU gives about +g on the vertical at rest.
    up = quat_rotate(q[:2000], acc[:2000])
    assert np.median(up[:, 2]) == pytest.approx(G, abs=0.2)
    np.testing.assert_allclose(np.linalg.det(quat_to_matrix(q)), 1.0, atol=1e-12)


@settings(max_examples=12, deadline=None)
@given(st.lists(st.integers(1, 700), min_size=1, max_size=5))
def test_streaming_in_any_blocks_equals_all_at_once(sizes: list[int]) -> None:
    acc, mag, fs = _trial()
    acc, mag = acc[:6000].copy(), mag[:6000].copy()
    acc[2500:2600] *= 1.6  # a stretch of rejected acc samples, and a missing row, inside the streamed part
    mag[4000] = np.nan
    t = np.arange(6000, dtype=np.int64) * 3_500_000
    t[4500:] += 2 * 10**9  # and a 2 s outage: a segment break
    whole = estimate_array(acc, mag, fs, t_ns=t, dip_init_s=5.0)
    streamed = run_in_blocks(ZeroPhase(fs, dip_init_s=5.0), acc, mag, sizes, t=t)
    assert streamed.shape == whole.shape == (6000, 4)
    np.testing.assert_allclose(quat_to_matrix(streamed), quat_to_matrix(whole), atol=1e-12, rtol=0)


def test_a_time_gap_ends_the_segment() -> None:
    # Pose A for 10 s, a 5 s outage, then pose B: nothing is smoothed across the outage, so every sample
    # is exact; treating the samples as contiguous (max_gap_s = inf) blends the two poses at the seam.
    fs, n = 100.0, 1000
    qa = np.array([1.0, 0.0, 0.0, 0.0])
    qb = np.array([np.cos(0.5), 0.0, 0.0, np.sin(0.5)])  # 57° about the vertical
    q_true = np.vstack([np.tile(qa, (n, 1)), np.tile(qb, (n, 1))])
    acc, mag = _sensor_readings(q_true, _field(66.0))
    t = np.arange(2 * n, dtype=np.int64) * 10_000_000
    t[n:] += 5 * 10**9
    total, _, _ = error_angles(estimate_array(acc, mag, fs, t_ns=t), q_true)
    assert np.max(total) < 1e-7
    blended, _, _ = error_angles(estimate_array(acc, mag, fs, t_ns=t, max_gap_s=np.inf), q_true)
    assert np.degrees(blended[n - 1]) > 20.0
    with pytest.raises(ValueError, match="max_gap_s must be > 0"):
        ZeroPhase(fs, max_gap_s=0.0)
