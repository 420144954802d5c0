"""``seed`` reproduces the independent implementation of the published method (benchmarks/accuracy.py) on
the BROAD fixture, and both score the same errors against the optical reference."""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.accuracy import seed_reference, trailing_average  # noqa: E402
from toolkit.conventions import quat_to_matrix  # noqa: E402
from toolkit.estimators.seed import Seed  # noqa: E402
from toolkit.metrics.orientation_error import error_angles  # noqa: E402

TRIAL = ROOT / "tests" / "data" / "broad" / "02_undisturbed_slow_rotation_B.hdf5"


def test_trailing_average_by_hand() -> None:
    x = np.array([[1.0], [2.0], [3.0], [4.0], [5.0]])
    np.testing.assert_allclose(trailing_average(x, 3)[:, 0], [1.0, 1.5, 2.0, 3.0, 4.0])


def test_seed_equals_the_independent_filterpy_implementation_on_broad() -> None:
    pytest.importorskip("filterpy")
    with h5py.File(TRIAL, "r") as f:
        acc, mag, ref, mov = f["imu_acc"][()], f["imu_mag"][()], f["opt_quat"][()], f["movement"][()]
        fs = float(f.attrs["sampling_rate"])
    mag = mag / np.median(np.linalg.norm(mag, axis=1))
    q_ind = seed_reference(acc, mag, fs, 0.1)
    est = Seed(fs, window_s=0.1)
    q_seed = np.concatenate([est.update(None, acc[i:i + 300], mag[i:i + 300], None) for i in range(0, len(acc), 300)])
    assert q_seed.shape == q_ind.shape == (acc.shape[0], 4)
    np.testing.assert_allclose(quat_to_matrix(q_seed), quat_to_matrix(q_ind), atol=1e-9, rtol=0)
    ok = mov & np.all(np.isfinite(ref), axis=1)
    e_seed = np.sqrt(np.mean(error_angles(q_seed[ok], ref[ok])[0] ** 2))
    e_ind = np.sqrt(np.mean(error_angles(q_ind[ok], ref[ok])[0] ** 2))
    assert e_seed == pytest.approx(e_ind, abs=1e-9)
