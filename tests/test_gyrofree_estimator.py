"""The ``gyrofree`` motion-model smoother: exact static poses, rates, translation, bridging, streaming."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.estimators_data import broad_trial, run_in_blocks

from toolkit.conventions import quat_conj, quat_mul, quat_to_matrix
from toolkit.estimators import registry
from toolkit.estimators.gyrofree import GyroFree, estimate_array, local_field
from toolkit.estimators.triad import acc_mag_quaternion
from toolkit.metrics.orientation_error import error_angles

G = 9.81
DIP = -65.0


def _trial() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    d = broad_trial()
    return d["acc"].copy(), d["mag"].copy(), d["q_ref"].copy(), d["fs"]


def _field_enu(dip_deg: float = DIP) -> np.ndarray:
    d = np.radians(dip_deg)
    return np.array([0.0, np.cos(d), np.sin(d)])


def _readings(q: np.ndarray, lin_enu: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame acc (gravity + linear acceleration) and mag for orientations q (sensor -> ENU)."""
    r = quat_to_matrix(q)
    f = np.array([0.0, 0.0, G]) + (0.0 if lin_enu is None else lin_enu)
    acc = np.einsum("nji,nj->ni", r, np.broadcast_to(f, (q.shape[0], 3)))
    mag = np.einsum("nji,j->ni", r, _field_enu())
    return acc, mag


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return np.column_stack([np.cos(angle / 2), np.outer(np.sin(angle / 2), axis)])


def _deg(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    return np.degrees(error_angles(q, q_ref)[0])


def test_registered_with_its_inputs_and_parameters() -> None:
    cls = registry.get("gyrofree")
    assert cls is GyroFree
    assert cls.inputs == ("acc", "mag")  # never the gyroscope
    assert registry.get("zerophase").name == "zerophase"  # the previous gyrofree, kept under its own name
    with pytest.raises(ValueError, match="unknown parameter"):
        GyroFree(100.0, sigma_acc_s=0.1)
    with pytest.raises(ValueError, match="sigma_acc must be > 0"):
        GyroFree(100.0, sigma_acc=0.0)
    with pytest.raises(ValueError, match="qw_par must be >= 0"):
        GyroFree(100.0, qw_par=-1.0)


def test_static_sensor_gives_the_triad_orientation_exactly() -> None:
    # Noise-free readings of a fixed pose: the filter starts at TRIAD with ω = 0 and every innovation is 0.
    q0 = np.array([0.8, 0.2, -0.4, 0.4]) / np.linalg.norm([0.8, 0.2, -0.4, 0.4])
    n, fs = 3000, 100.0
    acc, mag = _readings(np.tile(q0, (n, 1)))
    q = estimate_array(acc, mag, fs)
    assert q.shape == (n, 4)
    triad = acc_mag_quaternion(acc, mag)
    assert np.max(_deg(q, triad)) < 1e-5
    assert np.max(_deg(q, np.tile(q0, (n, 1)))) < 1e-5


def test_local_field_is_learned_from_still_samples() -> None:
    q0 = np.array([[1.0, 0.0, 0.0, 0.0]])
    acc, mag = _readings(np.tile(q0, (100, 1)))
    acc[::2] *= 1.5  # moving samples are left out
    field, dip = local_field(acc, 0.9 * mag)
    assert field == pytest.approx(0.9, abs=1e-12)
    assert dip == pytest.approx(DIP, abs=1e-9)


def test_constant_rate_rotation_recovers_the_rate() -> None:
    # A pure rotation at 1 rad/s about a fixed sensor axis (sensor at the centre: acc is gravity only).
    fs, n, rate = 100.0, 4000, 1.0
    axis = np.array([0.3, -0.5, 0.8])
    axis /= np.linalg.norm(axis)
    q_start = np.array([0.9, 0.1, 0.3, -0.3]) / np.linalg.norm([0.9, 0.1, 0.3, -0.3])
    t = np.arange(n) / fs
    q_true = quat_mul(np.tile(q_start, (n, 1)), _axis_angle(axis, rate * t))  # body-frame rotation
    acc, mag = _readings(q_true)
    q = estimate_array(acc, mag, fs)
    mid = slice(500, n - 500)
    # the model's rate decays towards rest (tau_w_s): a constant rate is pulled back by a steady ~0.3°
    assert np.max(_deg(q[mid], q_true[mid])) < 0.5
    exact = estimate_array(acc, mag, fs, tau_w_s=1e9)  # without the decay: a constant rate is the model
    assert np.max(_deg(exact[mid], q_true[mid])) < 0.05
    # the rate between consecutive estimates, in the sensor frame: q_k⁻¹ ⊗ q_{k+1} = Exp(ω dt)
    d = quat_mul(quat_conj(q[:-1]), q[1:])[mid]
    d = np.where(d[:, :1] < 0, -d, d)
    omega = 2.0 * d[:, 1:] * fs  # small-angle: vector part = sin(θ/2)·axis
    np.testing.assert_allclose(omega, np.tile(rate * axis, (omega.shape[0], 1)), atol=2e-3)


def test_pure_translation_keeps_the_orientation() -> None:
    # Shaking back and forth without turning: 1 g peak linear acceleration at 1.3 Hz along a tilted axis.
    fs, n = 100.0, 6000
    q0 = np.array([0.95, 0.2, 0.1, 0.2]) / np.linalg.norm([0.95, 0.2, 0.1, 0.2])
    t = np.arange(n) / fs
    lin = np.outer(G * np.sin(2 * np.pi * 1.3 * t), np.array([0.8, 0.0, 0.6]))
    lin[: int(10 * fs)] = 0.0  # still for the first 10 s (the local field is learned there)
    q_true = np.tile(q0, (n, 1))
    acc, mag = _readings(q_true, lin)
    q = estimate_array(acc, mag, fs)
    # steady state: from 3 s after the shaking starts (the linear-acceleration level is a causal average) to
    # 5 s before the end (where the backward pass has nothing after it)
    moving = slice(int(13 * fs), n - int(5 * fs))
    err = _deg(q[moving], q_true[moving])
    triad = _deg(acc_mag_quaternion(acc, mag)[moving], q_true[moving])
    assert np.sqrt(np.mean(triad**2)) > 25.0  # the raw frame is far off
    # measured with the shipped defaults (linear-acceleration level from the norm and the dip, lin_dip 0.33,
    # sigma_acc 0.029): 0.45° at most, rms 0.32°; the same with lin_dip 0: 0.68° (rms 0.50°: a norm-only
    # level misses the acceleration across gravity; with lin_dip 0 and the previous tuning's other values,
    # tau_lin_s 0.67 s, 2.10°); the previous defaults (norm only, sigma_acc 0.15): 1.25°
    assert np.max(err) < 1.0
    assert np.max(err[int(2 * fs):]) < 0.6


def test_a_disturbed_stretch_is_bridged_with_both_ends_known() -> None:
    # Turning about the vertical at 0.5 rad/s; for 2 s a magnet near the sensor adds a large field.
    fs, n, rate = 100.0, 4000, 0.5
    t = np.arange(n) / fs
    q_true = _axis_angle(np.array([0.0, 0.0, 1.0]), rate * t)
    acc, mag = _readings(q_true)
    dist = slice(2000, 2200)
    r = quat_to_matrix(q_true[dist])
    mag[dist] += np.einsum("nji,j->ni", r, np.array([0.9, -0.6, 0.4]))
    q = estimate_array(acc, mag, fs)
    err = _deg(q[dist], q_true[dist])
    # holding the last trusted direction would be rate × 2 s = 57° off at the end of the stretch; the
    # smoother carries the rate through from both ends (measured 3.7° with the shipped defaults, 36° with the
    # previous ones (qw_par 0.052): the model's rate decays towards rest over tau_w_s, so it under-turns in the
    # middle of the stretch, and a larger qw_par lets the disturbed field turn it about the field direction)
    assert np.max(err) < 0.75 * np.degrees(rate * 2.0)
    # This magnet keeps the field's norm (1.05): only the dip tells it, against both verticals, so the
    # linear-acceleration level must not read it as acceleration (measured 26.4° off with the dip term
    # counted without that check — acc distrusted, the tilt handed to the disturbed field; 3.7° with it;
    # with lin_dip 1 and the previous tuning's other values 104.8° against 5.2°)
    assert np.max(err) < 15.0
    triad = _deg(acc_mag_quaternion(acc, mag)[dist], q_true[dist])
    assert np.min(triad) > 20.0


def test_block_size_independence_on_the_broad_excerpt() -> None:
    acc, mag, _, fs = _trial()
    whole = estimate_array(acc, mag, fs)
    for sizes in ([1, 7, 1000, 3], [4096], [997, 13, 5000, 1, 2]):
        np.testing.assert_array_equal(run_in_blocks(GyroFree(fs), acc, mag, sizes), whole)


def test_accuracy_on_the_broad_excerpt_against_the_seed() -> None:
    acc, mag, ref, fs = _trial()
    ok = broad_trial()["movement"] & np.all(np.isfinite(ref), axis=1)  # the crop's 4 s of movement
    q = estimate_array(acc, mag, fs)
    seed = registry.get("seed")(fs)
    q_seed = seed.update(None, acc, mag, None)

    def rmse(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(_deg(x[ok], ref[ok]) ** 2)))

    assert rmse(q) < 0.6 * rmse(q_seed)  # the target ratio


def test_a_time_gap_starts_a_new_segment() -> None:
    acc, mag, _, fs = _trial()
    n = 6000
    t = (np.arange(n) * (1e9 / fs)).astype(np.int64)
    t[3000:] += 5_000_000_000  # 5 s without samples
    q = run_in_blocks(GyroFree(fs, dip_deg=-68.0, field=1.0), acc[:n], mag[:n], [512], t=t)
    a = estimate_array(acc[:3000], mag[:3000], fs, dip_deg=-68.0, field=1.0)
    b = estimate_array(acc[3000:n], mag[3000:n], fs, dip_deg=-68.0, field=1.0)
    np.testing.assert_array_equal(q, np.concatenate([a, b]))


def test_the_gyroscope_is_never_read() -> None:
    acc, mag, _, fs = _trial()
    est1, est2 = GyroFree(fs), GyroFree(fs)
    gyr = np.random.default_rng(0).normal(size=acc.shape)
    q1 = np.concatenate([est1.update(None, acc, mag, None), est1.finish()])
    q2 = np.concatenate([est2.update(None, acc, mag, gyr), est2.finish()])
    np.testing.assert_array_equal(q1, q2)


def test_missing_rows_are_bridged_and_nothing_before_the_first_pose() -> None:
    acc, mag, ref, fs = _trial()
    acc, mag = acc[:4000].copy(), mag[:4000].copy()
    acc[:10] = np.nan  # no pose can be formed before sample 10
    mag[2000:2100] = np.nan
    q = estimate_array(acc, mag, fs)
    assert np.all(np.isnan(q[:9]))
    assert np.all(np.isfinite(q[12:]))
    ok = np.all(np.isfinite(ref[2000:2100]), axis=1)
    assert np.max(_deg(q[2000:2100][ok], ref[:4000][2000:2100][ok])) < 15.0


@pytest.mark.parametrize("lin_dip", [0.0, 1.0, 2.5])
def test_linear_acceleration_level_by_hand(lin_dip: float) -> None:
    # Sensor frame = ENU.  Node 0 still (level 0, the pose exact), node 1 with 0.3 g of linear acceleration
    # toward north (in the plane of gravity and the field): the norm sees (sqrt(1 + 0.3²) − 1)² g², the raw
    # acc's dip against the undisturbed field (asin(â·m̂) − dip)² rad² ≈ g² (the field's own dip against
    # the predicted vertical is exact, so nothing is subtracted); the level is the first step of the average.
    from toolkit.estimators import gyrofree_kernel as kern

    d = np.radians(DIP)
    a_h = 0.3 * G
    acc = np.array([[0.0, 0.0, G], [0.0, a_h, G]])
    mag = np.tile(_field_enu(), (2, 1))
    prm = GyroFree(100.0, lin_dip=lin_dip).kernel_parameters(1.0, DIP)
    st = np.zeros(9)
    st[8] = -1.0
    out = [np.empty((2, 4)), np.empty((2, 3)), np.empty((2, 6, 6)), np.empty((2, 6, 6))]
    kern.forward(acc, mag, prm, st, np.zeros((6, 6)), *out)
    na = np.hypot(a_h, G)
    dip_a = np.arcsin((a_h * np.cos(d) + G * np.sin(d)) / na)
    expected = prm[kern.P_EMA] * (((na - G) / G) ** 2 + lin_dip * (dip_a - d) ** 2)
    assert st[8] == pytest.approx(expected, rel=1e-9)
    assert (dip_a - d) ** 2 > 30 * ((na - G) / G) ** 2  # the norm alone all but misses it


def test_a_field_off_against_both_verticals_is_no_linear_acceleration() -> None:
    # The same node 1 with the acc still and the field turned by 10° toward the vertical (a disturbance
    # that keeps the norm): the dip is off against the raw acc and the predicted vertical alike, so the level
    # stays 0.
    from toolkit.estimators import gyrofree_kernel as kern

    acc = np.array([[0.0, 0.0, G], [0.0, 0.0, G]])
    mag = np.vstack([_field_enu(), _field_enu(DIP - 10.0)])
    prm = GyroFree(100.0, lin_dip=1.0).kernel_parameters(1.0, DIP)
    st = np.zeros(9)
    st[8] = -1.0
    out = [np.empty((2, 4)), np.empty((2, 3)), np.empty((2, 6, 6)), np.empty((2, 6, 6))]
    kern.forward(acc, mag, prm, st, np.zeros((6, 6)), *out)
    assert st[8] == pytest.approx(0.0, abs=1e-20)
