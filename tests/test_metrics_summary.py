"""Summary metrics: hand-computed RMSEs, deviation, Pearson correlation, recovered delays, masks, pooling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.conventions import quat_mul, quat_to_matrix
from toolkit.metrics.summary import LagCorrelator, Moments, OrientationStats, combine, in_intervals


def _axis_angle(axis: list[float], deg: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    h = np.radians(deg) / 2
    return np.concatenate([[np.cos(h)], np.sin(h) * a])


def _trajectory(n: int, seed: int = 0) -> np.ndarray:
    """A smooth random orientation trajectory (sensor -> ENU), w >= 0 not enforced."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    yaw = 1.5 * np.sin(0.7 * t + rng.uniform(0, 6)) + 0.4 * np.sin(2.3 * t)
    pitch = 0.5 * np.sin(1.1 * t + rng.uniform(0, 6))
    roll = 0.6 * np.sin(1.7 * t + rng.uniform(0, 6))
    q = quat_mul(quat_mul(np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], 1),
                          np.stack([np.cos(pitch / 2), 0 * t, np.sin(pitch / 2), 0 * t], 1)),
                 np.stack([np.cos(roll / 2), np.sin(roll / 2), 0 * t, 0 * t], 1))
    return q


def _stats(q_est: np.ndarray, q_ref: np.ndarray, scored=None, sizes=(10**9,), max_lag=0) -> dict:
    s = OrientationStats(max_lag=max_lag, period_s=0.01)
    i, j = 0, 0
    while i < q_est.shape[0]:
        n = sizes[j % len(sizes)]
        s.add(q_est[i:i + n], q_ref[i:i + n], None if scored is None else scored[i:i + n])
        i, j = i + n, j + 1
    return s.result()


def test_constant_offset_about_the_vertical_is_pure_heading() -> None:
    q_ref = _trajectory(3000)
    q_est = quat_mul(_axis_angle([0, 0, 1], 10.0), q_ref)  # a global rotation: q_err = q_off exactly
    r = _stats(q_est, q_ref)
    assert r["scored"] == 3000
    assert r["total_rmse_deg"] == pytest.approx(10.0, abs=1e-9)
    assert r["heading_rmse_deg"] == pytest.approx(10.0, abs=1e-9)
    assert r["inclination_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
    assert r["deviation_mean_deg"] == pytest.approx(10.0, abs=1e-9)
    assert r["deviation_std_deg"] == pytest.approx(0.0, abs=1e-6)


def test_constant_tilt_offset_is_pure_inclination() -> None:
    q_ref = _trajectory(2000, seed=3)
    q_est = quat_mul(_axis_angle([1, 1, 0], 4.0), q_ref)
    r = _stats(q_est, q_ref)
    assert r["inclination_rmse_deg"] == pytest.approx(4.0, abs=1e-9)
    assert r["heading_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert r["total_rmse_deg"] == pytest.approx(4.0, abs=1e-9)


def test_rmse_of_a_two_level_error_is_the_hand_value() -> None:
    # 100 samples at 3 deg and 300 at 5 deg about z: RMSE = sqrt((100*9 + 300*25) / 400) = sqrt(21)
    # deviation mean = (300 + 1500) / 400 = 4.5, std = sqrt(21 - 4.5²) = sqrt(0.75)
    q_ref = _trajectory(400, seed=5)
    off = np.concatenate([np.tile(_axis_angle([0, 0, 1], 3.0), (100, 1)), np.tile(_axis_angle([0, 0, 1], 5.0),
                                                                                   (300, 1))])
    r = _stats(quat_mul(off, q_ref), q_ref, sizes=(37,))
    assert r["heading_rmse_deg"] == pytest.approx(np.sqrt(21.0), abs=1e-9)
    assert r["deviation_mean_deg"] == pytest.approx(4.5, abs=1e-9)
    assert r["deviation_std_deg"] == pytest.approx(np.sqrt(0.75), abs=1e-7)


def test_identical_and_sign_flipped_estimates_correlate_perfectly() -> None:
    q_ref = _trajectory(1500, seed=1)
    flip = np.where(np.arange(1500)[:, None] % 3 == 0, -1.0, 1.0)  # q and -q are the same rotation
    r = _stats(q_ref * flip, q_ref, max_lag=20)
    assert r["correlation"] == pytest.approx(1.0, abs=1e-12)
    assert r["correlation_quat"] == pytest.approx(1.0, abs=1e-12)
    assert r["total_rmse_deg"] == pytest.approx(0.0, abs=1e-5)
    assert r["delay_samples"] == 0


def test_correlation_is_pearson_per_matrix_element() -> None:
    q_ref = _trajectory(2500, seed=2)
    rng = np.random.default_rng(7)
    q_est = q_ref + rng.normal(scale=0.05, size=q_ref.shape)
    r = _stats(q_est, q_ref, sizes=(101, 7, 999))
    re = quat_to_matrix(q_est).reshape(-1, 9)
    rr = quat_to_matrix(q_ref).reshape(-1, 9)
    expected = np.mean([np.corrcoef(re[:, j], rr[:, j])[0, 1] for j in range(9)])
    assert r["correlation"] == pytest.approx(expected, abs=1e-12)
    assert 0.5 < r["correlation"] < 1.0


@pytest.mark.parametrize("k", [-7, -1, 0, 3, 12])
def test_a_known_delay_is_recovered_exactly(k: int) -> None:
    n, lag = 3000, 25
    q = _trajectory(n + 2 * lag, seed=11)
    q_ref = q[lag:lag + n]
    q_est = q[lag - k:lag - k + n]  # est(t) = ref(t - k): positive k = the estimate lags
    r = _stats(q_est, q_ref, sizes=(97, 250, 13), max_lag=lag)
    assert r["delay_samples"] == k
    assert r["delay_ms"] == pytest.approx(10.0 * k)


def test_unscored_and_missing_samples_do_not_count() -> None:
    q_ref = _trajectory(1000, seed=4)
    q_est = quat_mul(_axis_angle([0, 0, 1], 2.0), q_ref)
    q_est[100:200] = quat_mul(_axis_angle([1, 0, 0], 90.0), q_ref[100:200])  # huge errors, but not scored
    scored = np.ones(1000, dtype=bool)
    scored[100:200] = False
    q_ref = q_ref.copy()
    q_ref[500:550] = np.nan  # occluded reference
    r = _stats(q_est, q_ref, scored=scored, sizes=(64,))
    assert r["samples"] == 1000 and r["scored"] == 850
    assert r["total_rmse_deg"] == pytest.approx(2.0, abs=1e-9)


def test_combine_pools_sensors_by_sample_count() -> None:
    a = {"samples": 100, "scored": 100, "total_rmse_deg": 3.0, "heading_rmse_deg": 3.0, "inclination_rmse_deg": 0.0,
         "deviation_mean_deg": 3.0, "deviation_std_deg": 0.0, "correlation": 0.9, "delay_ms": 10.0}
    b = {"samples": 300, "scored": 300, "total_rmse_deg": 5.0, "heading_rmse_deg": 5.0, "inclination_rmse_deg": 0.0,
         "deviation_mean_deg": 5.0, "deviation_std_deg": 0.0, "correlation": 0.7, "delay_ms": 30.0}
    c = combine([a, b])
    assert c["total_rmse_deg"] == pytest.approx(np.sqrt(21.0))
    assert c["deviation_mean_deg"] == pytest.approx(4.5)
    assert c["deviation_std_deg"] == pytest.approx(np.sqrt(0.75))
    assert c["correlation"] == pytest.approx(0.8)
    assert c["delay_ms"] == pytest.approx(20.0)


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 200), st.lists(st.integers(1, 50), min_size=1, max_size=6), st.integers(0, 2**31))
def test_moments_merged_in_blocks_equal_numpy(n: int, sizes: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3)) * 10 + 5
    y = x + rng.normal(size=(n, 3))
    m = Moments(3)
    i, j = 0, 0
    while i < n:
        m.add(x[i:i + sizes[j % len(sizes)]], y[i:i + sizes[j % len(sizes)]])
        i, j = i + sizes[j % len(sizes)], j + 1
    np.testing.assert_allclose(m.mx, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(m.cxx / n, x.var(axis=0), rtol=1e-9)
    expected = [np.corrcoef(x[:, c], y[:, c])[0, 1] for c in range(3)]
    np.testing.assert_allclose(m.pearson(), expected, rtol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 6), st.lists(st.integers(1, 40), min_size=1, max_size=5), st.integers(0, 2**31))
def test_lag_correlation_streamed_equals_direct(max_lag: int, sizes: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 120
    x = rng.normal(size=(n, 2))
    y = rng.normal(size=(n, 2))
    v = rng.uniform(size=n) > 0.2
    lc = LagCorrelator(2, max_lag)
    i, j = 0, 0
    while i < n:
        s = sizes[j % len(sizes)]
        lc.add(x[i:i + s], y[i:i + s], v[i:i + s])
        i, j = i + s, j + 1
    for li, k in enumerate(range(-max_lag, max_lag + 1)):
        s_idx = np.arange(max(0, k), min(n, n + k))  # pairs (x[s], y[s - k])
        m = v[s_idx] & v[s_idx - k]
        a, b = x[s_idx][m], y[s_idx - k][m]
        cov = ((a - a.mean(0)) * (b - b.mean(0))).sum()
        den = np.sqrt(((a - a.mean(0)) ** 2).sum() * ((b - b.mean(0)) ** 2).sum())
        assert lc.correlation()[li] == pytest.approx(cov / den, rel=1e-9, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 100), st.integers(0, 30)), max_size=6), st.integers(0, 2**31))
def test_in_intervals_equals_brute_force(iv: list[tuple[int, int]], seed: int) -> None:
    starts = np.array([a for a, _ in iv], dtype=np.int64)
    ends = starts + np.array([d for _, d in iv], dtype=np.int64)
    t = np.random.default_rng(seed).integers(-5, 140, size=50)
    expected = np.array([any(s <= x < e for s, e in zip(starts, ends, strict=True)) for x in t], dtype=bool)
    np.testing.assert_array_equal(in_intervals(t, starts, ends), expected)
