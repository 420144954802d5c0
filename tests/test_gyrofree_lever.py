"""``gyrofree``'s optional lever-arm stage (``lever_window_s`` > 0): a sensor turning about an offset pivot.

The readings are made independently of the stage's formula: the sensor's position is ``p(t) = R(t) r``
(pivot at the origin) and its linear acceleration the second difference of ``p`` on a fine time grid.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.estimators_data import run_in_blocks

from toolkit.conventions import quat_mul, quat_to_matrix
from toolkit.estimators.gyrofree import GyroFree, estimate_array
from toolkit.estimators.gyrofree_lever import LeverArmSmoother, fit, rate_terms
from toolkit.metrics.orientation_error import error_angles

G = 9.81
DIP = -65.0
R_TRUE = np.array([0.12, -0.05, 0.03])  # m, sensor frame


def _orientation(t: np.ndarray) -> np.ndarray:
    """A wobbling rotation: rotation vector with three sinusoids (rad), sensor -> ENU."""
    rv = np.column_stack([0.6 * np.sin(2 * np.pi * 0.45 * t), 0.5 * np.sin(2 * np.pi * 0.31 * t + 1.0),
                          1.2 * np.sin(2 * np.pi * 0.23 * t + 2.0)])
    ang = np.linalg.norm(rv, axis=1)
    axis = rv / np.maximum(ang, 1e-12)[:, None]
    q = np.column_stack([np.cos(ang / 2), axis * np.sin(ang / 2)[:, None]])
    q0 = np.array([0.9, 0.1, 0.3, -0.3]) / np.linalg.norm([0.9, 0.1, 0.3, -0.3])
    return quat_mul(np.tile(q0, (t.size, 1)), q)


def _readings(fs: float, n: int, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / fs
    h = 1e-3
    pos = [np.einsum("nij,j->ni", quat_to_matrix(_orientation(t + d)), r) for d in (-h, 0.0, h)]
    lin = (pos[0] - 2 * pos[1] + pos[2]) / h ** 2  # ENU, m/s²
    q = _orientation(t)
    rm = quat_to_matrix(q)
    d = np.radians(DIP)
    acc = np.einsum("nji,nj->ni", rm, lin + np.array([0.0, 0.0, G]))
    mag = np.einsum("nji,j->ni", rm, np.array([0.0, np.cos(d), np.sin(d)]))
    return acc, mag, q


def test_the_lever_arm_is_recovered_from_the_true_orientation() -> None:
    fs, n = 100.0, 3000
    acc, mag, q = _readings(fs, n, R_TRUE)
    amat = np.empty((n - 20, 3, 3))
    rate_terms(q, 1.0 / fs, 3, 11, amat)  # nodes 10 … n − 11
    r = np.zeros(3)
    fit(acc[10:n - 10], q[10:n - 10], amat, G, 0.0, r)
    np.testing.assert_allclose(r, R_TRUE, atol=2e-3)


def test_the_stage_lowers_the_error_of_a_sensor_off_its_pivot() -> None:
    fs, n = 100.0, 6000
    acc, mag, q = _readings(fs, n, R_TRUE)

    def worst(params: dict[str, float]) -> float:
        est = estimate_array(acc, mag, fs, dip_deg=DIP, field=1.0, **params)
        return float(np.degrees(np.sqrt(np.mean(error_angles(est[500:-500], q[500:-500])[0] ** 2))))

    # the stage is off in the shipped defaults (lever_window_s 0); on with 20-s chunks: 2.84° against 4.82°
    with_stage, without = worst({"lever_window_s": 20.0}), worst({})
    assert with_stage < 0.7 * without
    # the lever arm the stage fits from the first pass's orientation (its last chunk's)
    core = GyroFree(fs, lever_window_s=20.0).make_smoother(1.0, DIP)
    assert isinstance(core, LeverArmSmoother)
    core.push(acc, mag)
    np.testing.assert_allclose(core.r, R_TRUE, atol=0.03)


def test_off_by_default_and_bad_values_are_refused() -> None:
    assert GyroFree.defaults["lever_window_s"] == 0.0
    assert not isinstance(GyroFree(100.0).make_smoother(1.0, DIP), LeverArmSmoother)
    with pytest.raises(ValueError, match="lever_node_rate_hz must be > 0"):
        GyroFree(100.0, lever_window_s=20.0, lever_node_rate_hz=0.0)
    with pytest.raises(ValueError, match="lever_ridge must be >= 0"):
        GyroFree(100.0, lever_ridge=-1.0)


def test_block_size_independence_over_several_chunks() -> None:
    fs, n = 100.0, 2500
    acc, mag, _ = _readings(fs, n, R_TRUE)
    whole = estimate_array(acc, mag, fs, lever_window_s=3.0)
    assert np.all(np.isfinite(whole[200:]))
    for sizes in ([1, 7, 1000, 3], [333], [997, 13, 50, 1, 2]):
        np.testing.assert_array_equal(run_in_blocks(GyroFree(fs, lever_window_s=3.0), acc, mag, sizes), whole)


def test_without_a_ridge_a_chunk_that_does_not_determine_r_keeps_it() -> None:
    # lever_ridge 0 is accepted; a chunk with no usable rows (or no turn) gives a singular system, which must
    # keep the previous r instead of failing inside the compiled solve
    r = np.array([0.1, -0.2, 0.05])
    acc = np.full((5, 3), np.nan)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1))
    fit(acc, q, np.zeros((5, 3, 3)), 9.81, 0.0, r)
    np.testing.assert_array_equal(r, [0.1, -0.2, 0.05])
    acc = np.tile([0.0, 0.0, 9.81], (5, 1))
    fit(acc, q, np.zeros((5, 3, 3)), 9.81, 0.0, r)
    np.testing.assert_array_equal(r, [0.1, -0.2, 0.05])
    fs, n = 100.0, 1500
    acc, mag, _ = _readings(fs, n, R_TRUE)
    assert np.isfinite(estimate_array(acc, mag, fs, lever_window_s=3.0, lever_ridge=0.0)[200:]).all()


def test_each_chunk_gets_the_rate_terms_of_the_whole_segment(monkeypatch: pytest.MonkeyPatch) -> None:
    # A chunk's edge nodes need context beyond it (α differences the averaged rate half nodes away, which
    # averages the rate half nodes further): the terms a chunk is fitted and corrected with must be those of
    # one rate_terms call over the segment's every first-pass node, bit for bit.
    from toolkit.estimators import gyrofree_lever

    fs, n = 100.0, 4000
    acc, mag, _ = _readings(fs, n, R_TRUE)
    est = GyroFree(fs, lever_window_s=3.0, lever_rate_s=0.4)
    core = est.make_smoother(1.0, DIP)
    assert isinstance(core, LeverArmSmoother) and core.half >= 2
    nodes = np.concatenate([core.first.push(acc, mag), core.first.flush()])
    whole = np.empty((nodes.shape[0], 3, 3))
    rate_terms(np.ascontiguousarray(nodes[:, :4]), core.dt, core.half, 1, whole)  # nodes 0 … N − 1

    seen: list[tuple[np.ndarray, int, np.ndarray]] = []

    def recording(q: np.ndarray, dt: float, half: int, lo: int, out: np.ndarray) -> None:
        rate_terms(q, dt, half, lo, out)
        seen.append((q.copy(), lo, out.copy()))

    monkeypatch.setattr(gyrofree_lever, "rate_terms", recording)
    core = est.make_smoother(1.0, DIP)
    for i in range(0, n, 700):
        core.push(acc[i:i + 700], mag[i:i + 700])
    core.flush()
    assert len(seen) >= 5
    for q, lo, out in seen:
        at = np.flatnonzero(np.all(nodes[:, :4] == q[0], axis=1))
        assert at.size == 1
        first = int(at[0]) + lo - 1  # the node of out[0]
        rows = [j for j in range(out.shape[0]) if 0 <= first + j < nodes.shape[0]]
        np.testing.assert_array_equal(out[rows], whole[[first + j for j in rows]])
