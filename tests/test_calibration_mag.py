"""Magnetometer calibration from the recording: known hard/soft-iron distortions of a hand-built rotation
sequence are recovered to the noise level; too short / too still recordings warn and give none; a large norm
gain is accepted even when the dip check misjudges, a small one is not."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from helpers.calibration_data import B_HARD, D_SOFT, FIELD_ENU, FS, recording

from toolkit.calibration.mag import (
    NORM_GAIN_WAIVES_DIP,
    MagCalibration,
    MagCalibrationFitter,
    MagCalibrationWarning,
    fit_mag_calibration,
)
from toolkit.conventions import GRAVITY


def test_hard_and_soft_iron_recovered_to_noise_level() -> None:
    noise = 0.005
    acc, raw, m = recording(30_000, D_SOFT, B_HARD, noise)
    cal = fit_mag_calibration(acc, raw, FS)
    assert isinstance(cal, MagCalibration)
    assert cal.model == "hard+soft-iron"
    # the exact answer: b and W = D⁻¹ (D symmetric, |m| = 1)
    np.testing.assert_allclose(cal.offset, B_HARD, atol=noise)
    np.testing.assert_allclose(cal.soft_iron, np.linalg.inv(D_SOFT), atol=noise)
    corrected = cal.apply(raw)
    # per sample the corrected field is the true one up to the noise
    err = np.linalg.norm(corrected - m, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 2 * noise * np.sqrt(3)
    assert cal.norm_spread_after < 2 * noise < cal.norm_spread_before
    assert cal.dip_spread_after_deg < cal.dip_spread_before_deg
    assert abs(cal.dip_deg - 65.0) < 0.5
    assert cal.samples == 30_000 and cal.static_samples == 30_000
    assert cal.span_s == pytest.approx((30_000 - 1) / FS)
    assert cal.coverage > 0.5 and cal.spread_ratio > 0.15


def test_attached_magnet_is_a_hard_iron_offset() -> None:
    # a magnet fixed to the sensor adds a constant vector 1.5x the earth's field; the converter divides by
    # the median norm, so the archive's field is (m + b) / k: the fit must give offset b / k and W = k·I
    b = np.array([1.2, -0.6, 0.6])
    acc, raw, m = recording(20_000, np.eye(3), b, 0.0)
    k = float(np.median(np.linalg.norm(raw, axis=1)))
    cal = fit_mag_calibration(acc, raw / k, FS)
    assert cal is not None
    # noise-free, so what is left is that the fit is on grid-cell means (edge 0.03): a cell's mean lies
    # inside the sphere by ~ edge² / (12 r) with r = 1/k ≈ 0.53 here, i.e. ~1.5e-4 of the radius
    np.testing.assert_allclose(cal.offset, b / k, atol=1e-4)
    np.testing.assert_allclose(cal.soft_iron, k * np.eye(3), atol=3e-4 * k)
    np.testing.assert_allclose(cal.apply(raw / k), m, atol=3e-4)
    assert cal.norm_spread_before > 0.1 and cal.norm_spread_after < 3e-4
    assert cal.dip_spread_before_deg > 5.0 and cal.dip_spread_after_deg < 0.01


def test_streaming_equals_all_at_once_and_memory_is_bounded() -> None:
    acc, raw, _ = recording(20_000, D_SOFT, B_HARD, 0.003, seed=2)
    t = np.arange(raw.shape[0], dtype=np.int64) * 10_000_000 + 1_700_000_000_000_000_000
    whole = fit_mag_calibration(acc, raw, FS, t_ns=t)
    fitter = MagCalibrationFitter(FS)
    rng = np.random.default_rng(0)
    i = 0
    while i < raw.shape[0]:
        j = min(raw.shape[0], i + int(rng.integers(1, 3000)))
        fitter.add(acc[i:j], raw[i:j], t[i:j])
        i = j
    part = fitter.finish()
    assert whole is not None and part is not None
    np.testing.assert_allclose(part.offset, whole.offset, atol=1e-9)
    np.testing.assert_allclose(part.soft_iron, whole.soft_iron, atol=1e-9)
    assert (part.start_ns, part.end_ns) == (int(t[0]), int(t[-1]))
    assert part.span_s == pytest.approx(199.99)
    # the fit keeps one point per visited grid cell, not the samples
    assert part.cells < raw.shape[0] / 2


def test_nan_rows_are_skipped() -> None:
    acc, raw, _ = recording(20_000, D_SOFT, B_HARD, 0.003)
    raw[::7] = np.nan
    acc[::11] = np.nan
    cal = fit_mag_calibration(acc, raw, FS)
    assert cal is not None
    assert cal.samples == int(np.all(np.isfinite(raw), axis=1).sum())
    np.testing.assert_allclose(cal.offset, B_HARD, atol=0.003)


def _warned(fn) -> tuple[object, list[str]]:  # noqa: ANN001
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = fn()
    return out, [str(x.message) for x in w if issubclass(x.category, MagCalibrationWarning)]


def test_too_short_warns_and_gives_none() -> None:
    acc, raw, _ = recording(300, D_SOFT, B_HARD, 0.003)  # 3 s
    cal, msgs = _warned(lambda: fit_mag_calibration(acc, raw, FS))
    assert cal is None
    assert len(msgs) == 1 and "too short" in msgs[0]


def test_still_sensor_warns_and_gives_none() -> None:
    n = 20_000
    rng = np.random.default_rng(3)
    raw = np.tile(FIELD_ENU @ D_SOFT.T + B_HARD, (n, 1)) + 0.003 * rng.standard_normal((n, 3))
    acc = np.tile([0.0, 0.0, GRAVITY], (n, 1))
    cal, msgs = _warned(lambda: fit_mag_calibration(acc, raw, FS))
    assert cal is None
    assert len(msgs) == 1 and "too still" in msgs[0]


def test_turning_about_the_vertical_only_is_too_still() -> None:
    # the field then traces one circle in the sensor frame: any sphere through it fits, no offset is known
    acc, raw, _ = recording(20_000, np.eye(3), B_HARD, 0.002, kind="yaw")
    cal, msgs = _warned(lambda: fit_mag_calibration(acc, raw, FS))
    assert cal is None
    assert len(msgs) == 1 and "too still" in msgs[0]


def test_no_quasi_static_samples_warns() -> None:
    acc, raw, _ = recording(20_000, D_SOFT, B_HARD, 0.003)
    cal, msgs = _warned(lambda: fit_mag_calibration(acc * 1.5, raw, FS))
    assert cal is None
    assert len(msgs) == 1 and "quasi-static" in msgs[0]


def test_a_magnet_attached_half_way_is_no_single_calibration() -> None:
    # BROAD's attached-magnet trials: the magnet sits on the sensor for part of the recording only, so two
    # hard-iron offsets apply; no single correction makes the field constant, and none is returned
    acc, raw, _ = recording(30_000, np.eye(3), np.zeros(3), 0.003)
    raw[10_000:20_000] += np.array([0.0, 0.1, 1.3])
    cal, msgs = _warned(lambda: fit_mag_calibration(acc, raw, FS))
    assert cal is None
    # the robust fit takes the majority's (undisturbed) field as the ellipsoid: the identity, which changes
    # nothing, so the check refuses it
    assert len(msgs) == 1 and "does not make the field more constant" in msgs[0]


def _acc_following_the_distortion(acc: np.ndarray, m: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """``acc`` turned, sample by sample, by the smallest rotation that takes the true field's direction to the
    raw field's: its dip to the *raw* field is the true, constant one, so the dip check judges the raw field
    perfectly constant and every correct fit worse (an accelerometer error that follows the distortion, as
    linear acceleration did on BROAD 35 and 36)."""
    x, y = m / np.linalg.norm(m, axis=1, keepdims=True), raw / np.linalg.norm(raw, axis=1, keepdims=True)
    v, c = np.cross(x, y), np.einsum("ij,ij->i", x, y)
    vx = np.zeros((v.shape[0], 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx -= vx.transpose(0, 2, 1)
    return np.einsum("nij,nj->ni", np.eye(3) + vx + vx @ vx / (1.0 + c)[:, None, None], acc)


def test_a_large_norm_gain_is_accepted_when_the_dip_check_misjudges() -> None:
    noise = 0.003
    b = np.array([0.0, 0.05, 0.2])
    acc, raw, m = recording(30_000, np.eye(3), b, noise)
    cal, msgs = _warned(lambda: fit_mag_calibration(_acc_following_the_distortion(acc, m, raw), raw, FS))
    assert isinstance(cal, MagCalibration) and msgs == []
    # the dip check says worse (the raw field's dip is the constant one here) ...
    assert cal.dip_spread_before_deg < 0.01 < 5.0 < cal.dip_spread_after_deg
    # ... but the norm's spread fell far below half (0.129 -> 0.002), and the fit is the exact answer
    assert cal.norm_spread_after < NORM_GAIN_WAIVES_DIP * cal.norm_spread_before
    np.testing.assert_allclose(cal.offset, b, atol=noise)
    np.testing.assert_allclose(cal.soft_iron, np.eye(3), atol=2 * noise)


def test_a_small_norm_gain_with_a_worse_dip_is_refused() -> None:
    # a distortion at the noise level (norm spread 0.0032 -> 0.0020: not below half) cannot overrule the dip
    acc, raw, m = recording(30_000, np.eye(3), np.array([0.0, 0.0, 0.004]), 0.003)
    cal, msgs = _warned(lambda: fit_mag_calibration(_acc_following_the_distortion(acc, m, raw), raw, FS))
    assert cal is None
    assert len(msgs) == 1 and "does not make the field more constant" in msgs[0]
