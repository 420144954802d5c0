"""The seed estimator (docs/design.md §3) against filterpy's KalmanFilter, hand-derived poses and its own streaming."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from concurrent.futures import Future

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from helpers.estimators_data import xsens_trial
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.conventions import quat_to_matrix
from toolkit.estimators import registry
from toolkit.estimators.seed import Seed, SeedFilter, seed_orientation, window_samples


def trailing_mean(raw: np.ndarray, w: int) -> np.ndarray:
    """Independent low-pass: trailing mean of the finite rows among the last w (fewer at the start)."""
    out = np.empty_like(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows -> NaN, as intended
        for k in range(raw.shape[0]):
            win = raw[max(0, k - w + 1) : k + 1]
            for v in (slice(0, 3), slice(3, 6)):
                ok = np.all(np.isfinite(win[:, v]), axis=1)
                out[k, v] = win[ok, v].mean(axis=0) if ok.any() else np.nan
    return out


def filterpy_seed(z: np.ndarray, q: float = 0.2, p0: float = 1.0) -> np.ndarray:
    """The seed's KF with filterpy's KalmanFilter, step by step (predict, then update unless z is missing).

    Runs the mag and acc halves as one 6-state filter when both are present from the start.
    """
    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.F = np.eye(6)
    kf.H = np.eye(6)
    kf.Q = q * np.eye(6)
    kf.P = p0 * np.eye(6)
    kf.x = z[0].reshape(6, 1).copy()
    out = np.empty_like(z)
    for k in range(z.shape[0]):
        kf.predict()
        if np.all(np.isfinite(z[k])):
            delta = abs(np.linalg.norm(z[k, :3]) - 1.0)
            gamma = abs(np.linalg.norm(z[k, 3:]) - 9.81)
            kf.R = np.diag([delta] * 3 + [gamma] * 3)
            kf.update(z[k].reshape(6, 1))
        out[k] = kf.x[:, 0]
    return out


@pytest.fixture(scope="module")
def trial() -> dict[str, np.ndarray]:
    return xsens_trial()


def test_registered() -> None:
    cls = registry.get("seed")
    assert cls is Seed
    assert cls.inputs == ("acc", "mag")
    assert cls.defaults["window_s"] == 0.1


@pytest.mark.parametrize("window_s", [0.0, 0.1, 0.25])
def test_equals_filterpy_on_real_data(trial: dict[str, np.ndarray], window_s: float) -> None:
    w = window_samples(window_s, trial["fs"])
    assert w == max(1, round(window_s * 100))
    z, x = SeedFilter(w).step(trial["acc"], trial["mag"])
    z_ref = trailing_mean(np.c_[trial["mag"], trial["acc"]], w)
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-12)
    x_ref = filterpy_seed(z_ref)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)
    # The orientation is the frame of the filtered state.
    q = Seed(trial["fs"], window_s=window_s).update(np.arange(len(z)), trial["acc"], trial["mag"], None)
    np.testing.assert_allclose(np.abs(np.sum(q * seed_orientation(x_ref), axis=1)), 1.0, atol=1e-9)


def test_close_to_xsens_filter(trial: dict[str, np.ndarray]) -> None:
    """Sanity of the frame conventions: the seed is within a few degrees of Xsens's own (gyro-aided) filter
    on this slow trial (measured: mean 3.1°), after the export's NWU -> ENU mapping."""
    from toolkit.metrics.orientation_error import error_angles

    q = Seed(trial["fs"]).update(np.arange(len(trial["acc"])), trial["acc"], trial["mag"], None)
    total, _, _ = error_angles(q, trial["q_ref"])
    assert np.degrees(np.mean(total)) < 5.0


def test_det_plus_one_for_every_output(trial: dict[str, np.ndarray]) -> None:
    q = Seed(trial["fs"]).update(np.arange(len(trial["acc"])), trial["acc"], trial["mag"], None)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(quat_to_matrix(q)), 1.0, atol=1e-12)


DIP = np.radians(64.0)


@pytest.mark.parametrize(
    ("acc", "mag", "q_expected"),
    [
        # Level, x toward magnetic north, y west, z up: R_GS columns are the sensor axes in ENU,
        # x_s = (0,1,0), y_s = (-1,0,0), z_s = (0,0,1): +90° about up -> (cos 45°, 0, 0, sin 45°).
        ([0.0, 0.0, 9.81], [np.cos(DIP), 0.0, -np.sin(DIP)], [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]),
        # Upside down, x east, y south, z down: 180° about east -> (0, 1, 0, 0).
        ([0.0, 0.0, -9.81], [0.0, -np.cos(DIP), np.sin(DIP)], [0.0, 1.0, 0.0, 0.0]),
        # Aligned with ENU but the magnitudes are off (a scaled, not rotated): still the identity.
        ([0.0, 0.0, 9.3], [0.0, 1.1 * np.cos(DIP), -1.1 * np.sin(DIP)], [1.0, 0.0, 0.0, 0.0]),
    ],
)
def test_exact_orientation_on_static_pose(acc: list[float], mag: list[float], q_expected: list[float]) -> None:
    n = 50
    a = np.tile(acc, (n, 1))
    m = np.tile(mag, (n, 1))
    q = Seed(100.0).update(np.arange(n), a, m, None)
    dots = np.abs(q @ np.asarray(q_expected))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_zero_measurement_noise() -> None:
    """γ = 0 exactly (|a| = 9.81): K = 1, the acc state follows the measurement, P = 0 after each update;
    filterpy (which inverts P⁻ + R, fine since P⁻ > 0) agrees."""
    n = 30
    rng = np.random.default_rng(3)
    a = np.tile([0.0, 0.0, 9.81], (n, 1))
    m = np.tile([0.0, 0.6, -0.8], (n, 1)) + 0.01 * rng.standard_normal((n, 3))
    f = SeedFilter(1)
    z, x = f.step(a, m)
    np.testing.assert_array_equal(x[:, 3:], a)
    np.testing.assert_array_equal(f.p[3:], 0.0)
    np.testing.assert_allclose(x, filterpy_seed(z), atol=1e-12)


def test_missing_samples(trial: dict[str, np.ndarray]) -> None:
    """NaN rows: left out of the average; an empty window -> predict only; own-row NaN -> NaN estimate."""
    n = 800
    acc = trial["acc"][:n].copy()
    mag = trial["mag"][:n].copy()
    acc[[100, 130, 131, 400]] = np.nan
    mag[[250, 600]] = np.nan
    acc[500:520] = np.nan  # longer than the 10-sample window: the acc measurement is missing for 11 samples
    mag[500:520] = np.nan
    f = SeedFilter(10)
    z, x = f.step(acc, mag)
    z_ref = trailing_mean(np.c_[mag, acc], 10)
    np.testing.assert_allclose(z, z_ref, atol=1e-12)
    assert np.isnan(z[509:520]).all() and np.isfinite(z[508]).all()
    np.testing.assert_allclose(x, filterpy_seed(z_ref), atol=1e-9)
    q = seed_orientation(x, acc, mag)
    missing = ~(np.isfinite(acc).all(1) & np.isfinite(mag).all(1))
    assert np.isnan(q[missing]).all()
    assert np.isfinite(q[~missing]).all()


def test_compiled_frame_equals_numpy_frame(trial: dict[str, np.ndarray]) -> None:
    """The kernel's fused frame + quaternion gives what the numpy path (filter states, then
    :func:`toolkit.estimators.triad.acc_mag_quaternion`) gives: same hemisphere (w >= 0), to rounding,
    with missing rows and nearly degenerate frames (mag parallel to acc, acc decaying toward zero)."""
    acc = np.concatenate([trial["acc"], np.tile([0.0, 0.0, 9.81], (30, 1)), np.zeros((30, 3))])
    mag = np.concatenate([trial["mag"], np.tile([0.0, 0.0, 0.7], (30, 1)), np.tile([0.0, 0.5, -0.8], (30, 1))])
    acc[[7, 300, 301]] = np.nan
    mag[[40, 2000]] = np.nan
    _, x = SeedFilter(10).step(acc, mag)
    expected = seed_orientation(x, acc, mag)
    q = Seed(100.0).update(np.arange(len(acc)), acc, mag, None)
    np.testing.assert_array_equal(np.isnan(q), np.isnan(expected))
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("block", [1, 100, 256, 1000, 3368])
def test_two_thread_pipeline_equals_one_pass(trial: dict[str, np.ndarray], block: int) -> None:
    """Filtering here while a second thread computes the frames of the previous block gives the one-pass
    kernel's quaternions bit for bit (missing rows, blocks shorter than, equal to and across the kernel's
    chunks), and so does the state the filter carries on with."""
    acc, mag = trial["acc"].copy(), trial["mag"].copy()
    acc[[3, 255, 256, 900]] = np.nan
    mag[1000:1030] = np.nan
    one, piped = SeedFilter(10), SeedFilter(10)
    expected = one.quaternions(acc, mag, pipeline_block=0)
    q = piped.quaternions(acc, mag, pipeline_block=block)
    np.testing.assert_array_equal(q, expected)
    assert np.isnan(q[[3, 255, 256, 900, 1000, 1029]]).all() and np.isfinite(q[2000:]).all()
    np.testing.assert_array_equal(piped.quaternions(acc[:500], mag[:500], pipeline_block=0),
                                  one.quaternions(acc[:500], mag[:500], pipeline_block=0))


class _Executor:
    """Stands in for the pipeline's thread pool: runs each job at once (a second thread that always keeps
    up) or never starts it (one that never gets a core)."""

    def __init__(self, runs: bool) -> None:
        self.runs, self.submitted = runs, 0

    def get(self) -> _Executor:
        return self

    def submit(self, fn: Callable[..., None], *args: object) -> Future[None]:
        self.submitted += 1
        f: Future[None] = Future()
        if self.runs:
            f.set_running_or_notify_cancel()
            fn(*args)
            f.set_result(None)
        return f


@pytest.mark.parametrize("runs", [True, False])
def test_pipeline_whether_or_not_the_second_thread_keeps_up(trial: dict[str, np.ndarray],
                                                            monkeypatch: pytest.MonkeyPatch, runs: bool) -> None:
    """A second thread that keeps up gets every block; one that never starts gets four, whose frames this
    thread then computes itself before filtering the rest in one pass: the same quaternions either way."""
    import toolkit.estimators.seed as seed_module

    acc, mag = trial["acc"].copy(), trial["mag"].copy()
    acc[[3, 700, 2000]] = np.nan
    expected = SeedFilter(10).quaternions(acc, mag, pipeline_block=0)
    pool = _Executor(runs)
    monkeypatch.setattr(seed_module, "FRAME_POOL", pool)
    np.testing.assert_array_equal(SeedFilter(10).quaternions(acc, mag, pipeline_block=100), expected)
    assert pool.submitted == (34 if runs else seed_module.PIPELINE_BUFFERS)


def test_long_call_pipelined_by_default() -> None:
    """A call of >= 4 pipeline blocks (the default path of ``toolkit.estimate`` on long arrays) equals the
    one-pass kernel."""
    from toolkit.estimators.seed import PIPELINE_BLOCK

    trial = xsens_trial()
    n = 4 * PIPELINE_BLOCK + 77
    acc, mag = np.resize(trial["acc"], (n, 3)), np.resize(trial["mag"], (n, 3))
    acc[PIPELINE_BLOCK - 5 : PIPELINE_BLOCK + 5] = np.nan
    np.testing.assert_array_equal(SeedFilter(10).quaternions(acc, mag),
                                  SeedFilter(10).quaternions(acc, mag, pipeline_block=0))


@pytest.mark.parametrize("window", [1, 10, 37])
def test_clean_path_gives_way_to_bad_rows(trial: dict[str, np.ndarray], window: int) -> None:
    """The kernel's clean path (tried on every chunk whose window is finite) gives the states the history path
    computes (``want_z`` forces it everywhere) bit for bit, whatever the bad rows of the chunk are: NaN in one
    component, ±inf, a finite value whose square overflows, at the first and last sample of a chunk."""
    n = 20 * 256
    acc, mag = np.resize(trial["acc"], (n, 3)), np.resize(trial["mag"], (n, 3))
    acc[3 * 256, 1] = np.nan
    mag[5 * 256 - 1, 2] = np.inf
    acc[7 * 256 + 100, 0] = -np.inf
    acc[9 * 256 + 7] = 1e300
    mag[11 * 256 + 30, 0] = 1e200
    mag[13 * 256 + 3 : 13 * 256 + 60] = np.nan
    acc[16 * 256 + 255, 2] = np.nan
    _, x_clean = SeedFilter(window).step(acc, mag, want_z=False)
    _, x_history = SeedFilter(window).step(acc, mag, want_z=True)
    np.testing.assert_array_equal(x_clean, x_history)
    assert np.isfinite(x_clean[4 * 256]).all() and np.isfinite(x_clean[-1]).all()


def test_starts_after_leading_nan() -> None:
    acc = np.tile([0.0, 0.0, 9.81], (20, 1))
    mag = np.tile([0.0, 0.5, -0.8], (20, 1))
    acc[:5] = np.nan
    q = Seed(100.0, window_s=0.03).update(np.arange(20), acc, mag, None)
    assert np.isnan(q[:5]).all()
    np.testing.assert_allclose(np.abs(q[5:, 0]), 1.0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=3369), max_size=8), window_s=st.sampled_from([0.05, 0.1, 0.37]))
def test_streaming_equals_one_shot(cuts: list[int], window_s: float) -> None:
    trial = xsens_trial()
    acc, mag = trial["acc"], trial["mag"]
    t = np.arange(len(acc))
    one = Seed(100.0, window_s=window_s).update(t, acc, mag, None)
    est = Seed(100.0, window_s=window_s)
    edges = [0, *sorted(cuts), len(acc)]
    parts = [est.update(t[a:b], acc[a:b], mag[a:b], None) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate(parts), one)
    assert est.finish().shape == (0, 4)


def test_bad_parameters() -> None:
    with pytest.raises(ValueError, match="unknown parameter"):
        Seed(100.0, windw_s=0.1)
    with pytest.raises(ValueError, match="window_s"):
        Seed(100.0, window_s=-1)
    with pytest.raises(ValueError, match="sample rate"):
        Seed(0.0)
