"""The VQF reference: its frame is ours (ENU, y = magnetic north), it streams, it handles missing rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.estimators_data import vqf_recording, xsens_trial

from toolkit.conventions import quat_rotate, robust_field_scale
from toolkit.estimators import registry
from toolkit.estimators.vqf_ref import Vqf
from toolkit.metrics.orientation_error import error_angles

BROAD02 = Path(__file__).parent / "data" / "broad" / "02_undisturbed_slow_rotation_B.hdf5"


def run(d: dict, **kw: object) -> np.ndarray:
    n = len(d["acc"])
    return Vqf(d["fs"], **kw).update(np.arange(n), d["acc"], d.get("mag"), d["gyr"])


def test_registered() -> None:
    assert registry.get("vqf") is Vqf
    assert Vqf.inputs == ("gyr", "acc") and Vqf.optional_inputs == ("mag",)


def test_gravity_up_and_field_north_on_vqf_recording() -> None:
    """Rotated by the estimate into the global frame, the accelerometer points up (+z) and the horizontal
    magnetic field along +y (magnetic north of ENU): VQF's earth frame is ours."""
    d = vqf_recording()
    q = run(d)
    settle = int(5 * d["fs"])
    acc_g = quat_rotate(q[settle:], d["acc"][settle:])
    mag_g = quat_rotate(q[settle:], d["mag"][settle:])
    up = np.median(acc_g / np.linalg.norm(acc_g, axis=1, keepdims=True), axis=0)
    assert up[2] > 0.999
    h = np.median(mag_g[:, :2], axis=0)
    assert abs(np.degrees(np.arctan2(h[0], h[1]))) < 2.0
    # 6D: gravity still up, heading free.
    q6 = run({k: v for k, v in d.items() if k != "mag"})
    acc6 = quat_rotate(q6[settle:], d["acc"][settle:])
    assert np.median(acc6[:, 2] / np.linalg.norm(acc6, axis=1)) > 0.999


def test_close_to_xsens_filter() -> None:
    """On the Xsens trial VQF agrees with Xsens's own filter (measured: mean 1.5° after 5 s)."""
    d = xsens_trial()
    q = run(d)
    total, _, _ = error_angles(q[500:], d["q_ref"][500:])
    assert np.degrees(np.mean(total)) < 3.0


def test_close_to_optical_truth_on_broad() -> None:
    """Against BROAD's optical reference (ENU, y = magnetic north) on the cropped trial 02 (measured on the
    full trials: RMSE 1.4° on 02, 1.8° on 07)."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(BROAD02) as f:
        fs = float(f.attrs["sampling_rate"])
        acc, gyr, mag = f["imu_acc"][:], f["imu_gyr"][:], f["imu_mag"][:]
        q_ref, movement = f["opt_quat"][:], f["movement"][:].astype(bool)
    q = run({"acc": acc, "gyr": gyr, "mag": mag / robust_field_scale(mag), "fs": fs})
    total, _, _ = error_angles(q, q_ref)
    sel = movement & np.isfinite(total)
    sel[: int(5 * fs)] = False
    assert sel.sum() > 1000
    assert np.degrees(np.sqrt(np.mean(total[sel] ** 2))) < 4.0


def test_streaming_equals_one_shot() -> None:
    d = vqf_recording()
    one = run(d)
    est = Vqf(d["fs"])
    edges = [0, 1, 700, 701, 5000, len(d["acc"])]
    parts = [est.update(np.arange(a, b), d["acc"][a:b], d["mag"][a:b], d["gyr"][a:b])
             for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate(parts), one)
    assert est.mode == "9D"


def test_missing_rows() -> None:
    d = dict(vqf_recording())
    acc, gyr, mag = d["acc"].copy(), d["gyr"].copy(), d["mag"].copy()
    acc[1000:1010] = np.nan
    gyr[2000] = np.nan
    mag[3000:3100] = np.nan
    q = Vqf(d["fs"]).update(np.arange(len(acc)), acc, mag, gyr)
    bad = np.zeros(len(acc), bool)
    bad[1000:1010] = True
    bad[2000] = True
    assert np.isnan(q[bad]).all()
    assert np.isfinite(q[~bad]).all()
    # missing mag only skips those heading updates: the estimate stays close to the complete run
    total, _, _ = error_angles(q[~bad], run(d)[~bad])
    assert np.degrees(np.max(total[3200:])) < 2.0


def test_needs_gyr() -> None:
    with pytest.raises(ValueError, match="needs gyr"):
        Vqf(100.0).update(np.arange(3), np.ones((3, 3)), None, None)
