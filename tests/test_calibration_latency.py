"""The magnetometer's delay behind the accelerometer: a known delay of a synthetic tumbling sensor is
recovered to the noise level (sub-sample), no delay gives none, the streaming correction equals the
whole-array one whatever the blocks, and the delay round-trips through the archive record and is applied by
``process`` (a record without it is byte-identical to one from before delays existed).  The misalignment of
the mag axes to the acc axes: a known one is recovered to its standard error, is reported but not applied
by default, is applied once (``R W (m − b)``, before the shift) when it is, and round-trips; records
without it read as none."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers.calibration_data import B_HARD, D_SOFT, FIELD_ENU, FS
from helpers.stored_estimates import assert_stored_at
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike

import toolkit
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration import latency
from toolkit.calibration.latency import FieldRealigner, MagDelayEstimator, shift_field
from toolkit.calibration.mag import MagCalibrationWarning
from toolkit.calibration.record import describe, from_record, read_records, to_message, to_record, write_record
from toolkit.calibration.segments import SegmentedMagCalibration, fit_segmented_mag_calibration, with_delay
from toolkit.conventions import GRAVITY, euler_zyx_to_matrix
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo
from toolkit.processing import process

T0 = 1_700_000_000 * 10**9
N = 30_000


def rotation_matrix(rotvec: ArrayLike) -> np.ndarray:
    """``exp([r]×)`` of a rotation vector ``r`` (radians) by Rodrigues' formula: the oracle for the library's
    quaternion path (``quat_to_matrix(qexp(r))``)."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(r))
    if angle == 0.0:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def _rot(t: np.ndarray) -> np.ndarray:
    """R_GS of the calibration tests' tumbling motion (tests/helpers/calibration_data.py) at times t (s)."""
    return euler_zyx_to_matrix(np.pi * np.sin(2 * np.pi * t / 23.0), 0.5 * np.pi * np.sin(2 * np.pi * t / 17.0 + 0.3),
                               2 * np.pi * t / 37.0)


def delayed(delay_s: float, noise: float = 0.005, seed: int = 5, misalignment_deg: ArrayLike = (0.0, 0.0, 0.0)) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(acc, raw mag, true mag at the acc's times): the field is that of ``delay_s`` earlier, exactly (the
    rotation evaluated at t − delay), on magnetometer axes turned by ``Rᵀ`` against the accelerometer's
    (``R = exp([misalignment]×)``, so ``R`` turns them back), distorted by the tests' hard and soft iron."""
    t = np.arange(N) / FS
    rng = np.random.default_rng(seed)
    acc = np.einsum("nji,j->ni", _rot(t), np.array([0.0, 0.0, GRAVITY])) + 0.02 * rng.standard_normal((N, 3))
    late = np.einsum("nji,j->ni", _rot(t - delay_s), FIELD_ENU) @ rotation_matrix(np.radians(misalignment_deg))
    raw = late @ D_SOFT.T + B_HARD + noise * rng.standard_normal((N, 3))
    return acc, raw, np.einsum("nji,j->ni", _rot(t), FIELD_ENU)


def _fit(acc: np.ndarray, raw: np.ndarray) -> SegmentedMagCalibration:
    with warnings.catch_warnings():
        warnings.simplefilter("error", MagCalibrationWarning)  # a tumbling, undisturbed sensor: no warning
        return fit_segmented_mag_calibration(acc, raw, FS, T0 + np.arange(N, dtype=np.int64) * 10_000_000)


@pytest.mark.parametrize("delay_s", [0.023, -0.012, 0.0061])
def test_a_known_delay_is_recovered_to_the_noise_level(delay_s: float) -> None:
    acc, raw, m = delayed(delay_s)
    cal = _fit(acc, raw)
    assert cal.delay is not None and cal.delay.reason == ""
    # the estimate's own standard error is ~0.07 ms here (0.007 sample); the exact answer is delay_s
    assert abs(cal.delay.delay_s - delay_s) < max(5 * cal.delay.se_s, 2e-4)
    assert cal.delay.se_s < 5e-4
    # the corrected field is the true field at the accelerometer's times, to the noise level (0.005 raw)
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    err = np.linalg.norm(cal.apply(t, raw) - m, axis=1)[10:-10]
    late = np.linalg.norm(cal.correct(t, raw) - m, axis=1)[10:-10]
    rms, rms_late = float(np.sqrt(np.mean(err ** 2))), float(np.sqrt(np.mean(late ** 2)))
    assert rms < 0.0095  # the noise: 0.005 per axis through W ≈ D⁻¹, √3 · 0.005 ≈ 0.0087
    assert rms < rms_late


@pytest.mark.parametrize(("rotvec_deg", "delay_s"), [((1.5, 0.0, 0.0), 0.014), ((1.0, -0.6, 0.8), 0.023),
                                                     ((0.0, 2.0, 0.0), 0.0), ((-0.4, 0.0, -1.5), -0.008)])
def test_a_known_misalignment_is_recovered_to_its_standard_error(monkeypatch: pytest.MonkeyPatch,
                                                                 rotvec_deg: tuple[float, float, float],
                                                                 delay_s: float) -> None:
    monkeypatch.setattr(latency, "APPLY_ROTATION", True)
    acc, raw, m = delayed(delay_s, misalignment_deg=rotvec_deg)
    cal = _fit(acc, raw)
    d = cal.delay
    assert d is not None and d.rotation_reason == "" and d.rotation is not None
    assert d.rotation_rad == d.rotation_estimate_rad
    # the exact answer is rotvec_deg: within 3 standard errors (here 0.002-0.03°) plus what one Gauss-Newton
    # step from no rotation neglects, the second-order term of exp([θ]x), ½ |θ|² (0.035° at 2°)
    theta = np.radians(rotvec_deg)
    err, se = np.abs(np.array(d.rotation_rad) - theta), np.array(d.rotation_se_rad)
    assert np.all(err < 3 * se + 0.5 * float(theta @ theta)), (np.degrees(err), np.degrees(se))
    assert np.all(np.degrees(se) < 0.05)
    assert abs(d.delay_s - delay_s) < 3e-4  # estimated together (after the rotation, once more)
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    fixed = np.linalg.norm(cal.apply(t, raw) - m, axis=1)[10:-10]
    assert np.sqrt(np.mean(fixed ** 2)) < 0.0095  # the noise, as for the delay alone
    # applied once, after the stretch's correction and before the shift: R (W (m − b))
    np.testing.assert_allclose(d.rotation, rotation_matrix(d.rotation_rad), rtol=0, atol=1e-15)  # exp([θ]x)
    turned = cal.stretch_corrected(t, raw) @ d.rotation.T
    np.testing.assert_array_equal(cal.correct(t, raw), turned)


def test_a_misalignment_is_estimated_and_reported_but_not_applied_by_default() -> None:
    assert latency.APPLY_ROTATION is False
    acc, raw, _ = delayed(0.014, misalignment_deg=(1.5, 0.0, 0.0))
    cal = _fit(acc, raw)
    d = cal.delay
    assert d is not None and d.rotation is None and d.rotation_rad == (0.0, 0.0, 0.0)
    assert abs(np.degrees(d.rotation_estimate_rad[0]) - 1.5) < 0.1 and "reported only" in d.rotation_reason
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    np.testing.assert_array_equal(cal.correct(t, raw), cal.stretch_corrected(t, raw))
    assert "mag alignment (+1.4" in describe(cal) and "reported only" in describe(cal)


def test_no_delay_gives_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(latency, "APPLY_ROTATION", True)  # no misalignment: none applied, even with it on
    acc, raw, _ = delayed(0.0)
    cal = _fit(acc, raw)
    assert cal.delay is not None and cal.delay.delay_s == 0.0
    d = cal.delay
    assert d.rotation is None and d.rotation_reason.endswith("; not corrected")
    assert "reported only" not in d.rotation_reason  # refused by its own tests (here: the cross-validation)
    assert np.degrees(np.linalg.norm(d.rotation_estimate_rad)) < 0.05
    assert abs(cal.delay.estimate_s) < 3 * cal.delay.se_s + 1e-3 and "not distinguishable from 0" in cal.delay.reason
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    np.testing.assert_array_equal(cal.apply(t, raw), cal.correct(t, raw))
    assert cal.realigner() is None


def test_a_still_sensor_gets_no_delay() -> None:
    est = MagDelayEstimator(FS)
    n = 5000
    est.add(np.tile([0.0, 0.0, GRAVITY], (n, 1)), np.tile(FIELD_ENU, (n, 1)))
    d = est.finish()
    assert d.delay_s == 0.0 and d.reason  # the dip is constant whatever the shift: no minimum inside the range


def _blocks(n: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    out, i = [], 0
    while i < n:
        j = min(n, i + int(rng.integers(1, 400)))
        out.append((i, j))
        i = j
    return out


@settings(max_examples=30, deadline=None)
@given(delay_ms=st.floats(-30, 30), seed=st.integers(0, 10_000))
def test_streaming_realignment_equals_the_whole_array_whatever_the_blocks(delay_ms: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 1500
    t = T0 + np.cumsum(rng.integers(9_000_000, 11_000_000, n)).astype(np.int64)
    mag = rng.standard_normal((n, 3))
    mag[rng.integers(0, n, 5)] = np.nan
    acc = rng.standard_normal((n, 3))
    whole = shift_field(t, mag, delay_ms / 1e3)
    r = FieldRealigner(delay_ms / 1e3)
    got_t, got_a, got_m = [], [], []
    for i, j in _blocks(n, rng):
        tt, (a, m, g) = r.feed(t[i:j], acc[i:j], mag[i:j], None)
        assert g is None
        got_t.append(tt), got_a.append(a), got_m.append(m)
    tt, (a, m, _) = r.flush()
    got_t.append(tt), got_a.append(a), got_m.append(m)
    np.testing.assert_array_equal(np.concatenate(got_t), t)
    np.testing.assert_array_equal(np.concatenate(got_a), acc)  # the other columns travel with their rows
    np.testing.assert_array_equal(np.concatenate(got_m), whole)


def test_shift_field_interpolates_linearly_and_holds_the_ends() -> None:
    t = np.array([0, 10, 20, 30], dtype=np.int64) * 1_000_000  # 10 ms apart
    m = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    np.testing.assert_allclose(shift_field(t, m, 0.004)[:, 0], [0.4, 1.4, 2.4, 3.0])
    np.testing.assert_allclose(shift_field(t, m, -0.015)[:, 0], [0.0, 0.0, 0.5, 1.5])


def _archive(path: Path, acc: np.ndarray, mag: np.ndarray) -> np.ndarray:
    t = T0 + np.arange(acc.shape[0], dtype=np.int64) * 10_000_000
    sensor = SensorInfo("imu", nominal_rate_hz=FS, channels=("acc", "mag"))
    with ArchiveWriter(path, RecordingInfo(subject="s1", start_ns=T0), [sensor]) as w:
        for i in range(0, t.size, 1000):
            w.write(ImuBlock("imu", t[i : i + 1000], acc=acc[i : i + 1000], mag=mag[i : i + 1000]))
    return t


def test_the_delay_round_trips_through_the_record_and_process_applies_it(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(latency, "APPLY_ROTATION", True)  # and the misalignment, when it is applied
    acc, raw, _ = delayed(0.023, misalignment_deg=(0.5, 0.0, -1.0))
    src = tmp_path / "rec.mcap"
    t = _archive(src, acc, raw)
    out = tmp_path / "rec.est.mcap"
    process(src, out, ["triad", "gyrofree"], mag_calibration="auto")
    stored = read_records([out])["imu"]
    fitted = _fit(acc, raw)
    assert stored.delay is not None and stored.delay.delay_s == pytest.approx(fitted.delay.delay_s, abs=1e-12)
    assert stored.delay.se_s == pytest.approx(fitted.delay.se_s, abs=1e-12)
    assert stored.delay.rotation_rad == fitted.delay.rotation_rad and any(stored.delay.rotation_rad)
    assert stored.delay.rotation_se_rad == fitted.delay.rotation_se_rad
    # process streams ~1-s blocks through the realigner; the result equals the estimator on the whole array
    corrected = fitted.apply(t, raw)
    with Archive(out) as a:
        for name in ("triad", "gyrofree"):
            q = a.read_orientation("imu", name).q
            assert_stored_at(q, toolkit.estimate(name, acc, corrected, FS), atol=1e-9)  # process stores 1e-7


def test_a_record_without_a_corrected_delay_is_written_as_before(tmp_path: Path) -> None:
    acc, raw, _ = delayed(0.0)
    cal = _fit(acc, raw)
    d = cal.delay
    assert d is not None and d.delay_s == 0.0 and d.rotation is None
    one = cal.segments[0].calibration
    assert one is not None
    # the bytes of a record from before delays existed (the plain one-calibration message), plus the
    # misalignment's estimate and standard errors: nothing corrected
    old = to_message("imu", one, "/s1/imu/imu")
    want = to_message("imu", one, "/s1/imu/imu")
    want.mag_rotation_estimate.extend(d.rotation_estimate_rad)
    want.mag_rotation_se.extend(d.rotation_se_rad)
    assert to_record("imu", cal, "/s1/imu/imu").SerializeToString() == want.SerializeToString()
    assert to_record("imu", with_delay(cal, None), "/s1/imu/imu").SerializeToString() == old.SerializeToString()
    back = from_record(to_record("imu", cal, "/s1/imu/imu"))
    assert back.delay is not None and back.delay_s == 0.0 and back.delay.rotation is None
    assert back.delay.rotation_estimate_rad == d.rotation_estimate_rad
    assert back.delay.rotation_se_rad == d.rotation_se_rad
    assert "not corrected" in describe(back)
    # an old record (no delay, no rotation fields) reads as neither
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    plain = from_record(old)
    assert plain.delay is None and plain.delay_s == 0.0
    np.testing.assert_array_equal(plain.apply(t, raw), one.apply(raw))
    # and one with a delay reads back with it, and without a rotation
    late = _fit(*delayed(0.023)[:2])
    msg = to_record("imu", late, "/s1/imu/imu")
    assert msg.mag_delay_s == late.delay_s != 0 and len(msg.mag_rotation) == 0
    msg.ClearField("mag_rotation_estimate"), msg.ClearField("mag_rotation_se")  # as written before they existed
    back = from_record(msg)
    assert back.delay_s == late.delay_s and back.delay is not None and back.delay.rotation is None
    np.testing.assert_array_equal(back.correct(t, raw), back.stretch_corrected(t, raw))
    with ArchiveWriter(tmp_path / "c.mcap", RecordingInfo(subject="s1", start_ns=T0),
                       [SensorInfo("imu", nominal_rate_hz=FS)]) as w:
        write_record(w, "s1", "imu", late)
    assert read_records([tmp_path / "c.mcap"])["imu"].delay_s == late.delay_s


def test_the_estimate_does_not_depend_on_the_blocks_and_stops_when_it_has_enough(
        monkeypatch: pytest.MonkeyPatch) -> None:
    acc, raw, _ = delayed(0.023)
    m = (raw - B_HARD) @ np.linalg.inv(D_SOFT).T  # the late field, undistorted with the known iron
    whole = MagDelayEstimator(FS)
    whole.add(acc, m)
    ref = whole.finish()
    parts = MagDelayEstimator(FS)
    for i, j in _blocks(N, np.random.default_rng(3)):
        parts.add(acc[i:j], m[i:j])
    got = parts.finish()
    assert got.delay_s == pytest.approx(ref.delay_s, abs=1e-12) and got.se_s == pytest.approx(ref.se_s, abs=1e-12)
    assert abs(ref.delay_s - 0.023) < 2e-4
    # a long recording: feeding stops once ENOUGH_STATIC_S of quasi-static samples went in
    monkeypatch.setattr(latency, "ENOUGH_STATIC_S", 120.0)
    monkeypatch.setattr(latency, "EVAL_ROWS", 2048)  # rows are evaluated in batches; this recording is short
    early = MagDelayEstimator(FS)
    fed = 0
    for i in range(0, N, 100):
        early.add(acc[i : i + 100], m[i : i + 100])
        fed = i + 100
        if early.enough:
            break
    assert fed < N and early.static * early.step / FS >= 120.0
    assert abs(early.finish().delay_s - 0.023) < 5e-4
