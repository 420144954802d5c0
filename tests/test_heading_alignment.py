"""``evaluate --align heading``: a known constant heading offset between the reference's frame and north
is found exactly and removed; a delay on the search limit is flagged, not printed as a number."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.cli.main import app
from toolkit.conventions import quat_mul
from toolkit.errors import UserError
from toolkit.metrics.evaluate import evaluate_archive
from toolkit.metrics.heading_alignment import HeadingOffset, align_heading, heading_quaternion
from toolkit.metrics.summary import OrientationStats
from toolkit.model import OrientationBlock, RecordingInfo, SensorInfo


def trajectory(n: int, seed: int = 0) -> np.ndarray:
    """Smooth orientations (sensor -> frame) turning about every axis."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    axes = [(np.array([0, 0, 1.0]), 1.5 * np.sin(0.7 * t + rng.uniform(0, 6))),
            (np.array([0, 1.0, 0]), 0.6 * np.sin(1.1 * t + rng.uniform(0, 6))),
            (np.array([1.0, 0, 0]), 0.8 * np.sin(1.7 * t + rng.uniform(0, 6)))]
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    for axis, ang in axes:
        q = quat_mul(q, np.c_[np.cos(ang / 2), np.sin(ang / 2)[:, None] * axis])
    return q


@settings(max_examples=40, deadline=None)
@given(deg=st.floats(-179.9, 180.0), flip=st.booleans())
def test_exact_offset_is_found(deg: float, flip: bool) -> None:
    q_ref = trajectory(500, seed=1)
    q_est = quat_mul(heading_quaternion(np.radians(deg)), q_ref)
    if flip:
        q_est = -q_est  # the other hemisphere is the same rotation
    h = HeadingOffset()
    for i in range(0, 500, 77):  # block-wise, as evaluate feeds it
        h.add(q_est[i:i + 77], q_ref[i:i + 77])
    psi = h.offset()
    assert psi is not None
    err = (np.degrees(psi) - deg + 180.0) % 360.0 - 180.0
    assert abs(err) < 1e-9
    # the aligned reference is the estimate
    np.testing.assert_allclose(np.abs(np.sum(align_heading(q_ref, psi) * q_est, axis=1)), 1.0, atol=1e-12)


def test_symmetric_heading_noise_averages_out_and_nan_rows_are_skipped() -> None:
    """Heading errors ±5° about a 40° offset, equally often: the fit is the 40° exactly (the principal
    axis of a symmetric pair of unit vectors is their bisector)."""
    q_ref = trajectory(1000, seed=2)
    ang = np.radians(40.0 + np.where(np.arange(1000) % 2 == 0, 5.0, -5.0))
    q_est = quat_mul(np.c_[np.cos(ang / 2), np.zeros((1000, 2)), np.sin(ang / 2)], q_ref)
    q_est[::10] = np.nan  # as many of the +5° as of the −5° ones
    q_est[1::10] = np.nan
    h = HeadingOffset()
    h.add(q_est, q_ref)
    assert h.n == 800
    assert np.degrees(h.offset()) == pytest.approx(40.0, abs=1e-9)
    assert HeadingOffset().offset() is None


def _archive(path: Path, q_ref: np.ndarray, estimates: dict[str, np.ndarray]) -> Path:
    t = 1_700_000_000 * 10**9 + np.arange(q_ref.shape[0], dtype=np.int64) * 10_000_000
    sensor = SensorInfo("s", nominal_rate_hz=100.0, orientation_sources=("reference", *estimates))
    with ArchiveWriter(path, RecordingInfo(subject="P1", start_ns=int(t[0])), [sensor], transform_rate_hz=0) as w:
        w.write(OrientationBlock("s", "reference", t, q_ref))
        for name, q in estimates.items():
            w.write(OrientationBlock("s", name, t, q))
    return path


def test_evaluate_removes_a_known_heading_offset(tmp_path: Path) -> None:
    q_ref = trajectory(3000, seed=3)
    tilt = np.array([np.cos(np.radians(1.5)), np.sin(np.radians(1.5)), 0.0, 0.0])  # a constant 3° tilt too
    est = {"turned": quat_mul(heading_quaternion(np.radians(-72.5)), q_ref),
           "tilted": quat_mul(quat_mul(tilt, heading_quaternion(np.radians(120.0))), q_ref)}
    path = _archive(tmp_path / "ref.mcap", q_ref, est)
    with Archive(path) as a:
        plain = evaluate_archive(a)
        aligned = evaluate_archive(a, align="heading")
    turned = aligned.sensors["s"]["turned"]
    assert plain.sensors["s"]["turned"]["heading_rmse_deg"] == pytest.approx(72.5, abs=1e-9)
    assert "heading_offset_deg" not in plain.sensors["s"]["turned"]
    assert turned["heading_offset_deg"] == pytest.approx(-72.5, abs=1e-9)
    assert turned["total_rmse_deg"] == pytest.approx(0.0, abs=1e-5)
    # q_err = tilt ⊗ q_z(120°): its least-squares heading is 120° and what is left is the 3° tilt
    tilted = aligned.sensors["s"]["tilted"]
    assert tilted["heading_offset_deg"] == pytest.approx(120.0, abs=1e-9)
    assert tilted["total_rmse_deg"] == pytest.approx(3.0, abs=1e-9)
    assert tilted["heading_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
    assert aligned.as_dict()["align"] == "heading"
    with Archive(path) as a, pytest.raises(UserError, match="align 'north'"):
        evaluate_archive(a, align="north")


def test_delay_on_the_search_limit_is_flagged() -> None:
    n, lag = 2000, 10
    q = trajectory(n + 200, seed=4)
    q_ref = q[100:100 + n]
    s = OrientationStats(max_lag=lag, period_s=0.01)
    s.add(q[100 - 40:100 - 40 + n], q_ref)  # est(t) = ref(t − 40): beyond the ±10 searched
    r = s.result()
    assert r["delay_at_limit"] is True
    assert r["delay_ms"] is None and r["delay_samples"] is None
    assert r["max_lag_ms"] == pytest.approx(100.0)
    inside = OrientationStats(max_lag=lag, period_s=0.01)
    inside.add(q[100 - 4:100 - 4 + n], q_ref)
    assert inside.result()["delay_at_limit"] is False
    assert inside.result()["delay_ms"] == pytest.approx(40.0)


def test_cli_align_heading_and_delay_flag(tmp_path: Path) -> None:
    q = trajectory(3200, seed=5)
    q_ref = q[100:3100]
    est = {"late": q[100 - 80:3100 - 80],  # 0.8 s late
           "turned": quat_mul(heading_quaternion(np.radians(30.0)), q_ref)}
    path = _archive(tmp_path / "late.mcap", q_ref, est)
    out = tmp_path / "ev.json"
    res = CliRunner().invoke(app, ["evaluate", str(path), "--align", "heading", "--max-lag", "0.3",
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    assert "at ±300 limit" in res.output
    assert "heading aligned" in res.output
    r = json.loads(out.read_text())["sensors"]["s"]
    assert r["late"]["delay_at_limit"] is True and r["late"]["delay_ms"] is None
    assert r["turned"]["delay_at_limit"] is False and r["turned"]["delay_ms"] == pytest.approx(0.0)
    assert r["turned"]["heading_offset_deg"] == pytest.approx(30.0, abs=1e-9)
    assert r["turned"]["total_rmse_deg"] == pytest.approx(0.0, abs=1e-5)
    bad = CliRunner().invoke(app, ["evaluate", str(path), "--align", "sideways"])
    assert bad.exit_code == 2
    assert "align 'sideways'" in bad.output
