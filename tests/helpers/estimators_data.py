"""Real recordings for the estimator tests, loaded with plain numpy (independent of the converters).

* ``xsens_trial()``: the OpenSim MT Manager export ``MT_012005D6_031-000_00B421AF.txt`` (Xsens MTw Awinda,
  100 Hz): raw acc (m/s²), gyr (rad/s), mag (a.u. ≈ 1) and the Xsens filter's orientation, re-expressed
  from the export's NWU frame (x = magnetic north, see tests/data/xsens-mtmanager) to ENU.
* ``vqf_recording()``: VQF's own test recording (285.7 Hz, mag in µT).
* ``broad_trial()``: the cropped BROAD trial 02 (undisturbed slow rotation B, 285.7 Hz) with its optical
  reference.
* ``run_in_blocks()``: feed an estimator a recording in blocks of given sizes, as ``process`` streams it.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from toolkit.estimators.base import Estimator

DATA = Path(__file__).parents[1] / "data"
XSENS_FILE = DATA / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
VQF_FILE = DATA / "vqf" / "imu_data.npz"
BROAD_FILE = DATA / "broad" / "02_undisturbed_slow_rotation_B.hdf5"


@functools.cache
def xsens_trial() -> dict[str, np.ndarray]:
    """Columns of the Xsens trial (cached: copy before modifying).

    acc, gyr, mag (n, 3), q_ref (n, 4) sensor -> ENU, fs (Hz)."""
    from toolkit.conventions import frame_to_enu, matrix_to_quat

    d = np.genfromtxt(XSENS_FILE, delimiter="\t", skip_header=5, names=True)
    col = lambda p: np.c_[d[f"{p}_X"], d[f"{p}_Y"], d[f"{p}_Z"]]  # noqa: E731
    # Mat[i][j] is written in column order Mat11 Mat21 Mat31 Mat12 ...: reshape gives R^T.
    mat = np.c_[tuple(d[f"Mat{i}{j}"] for j in (1, 2, 3) for i in (1, 2, 3))].reshape(-1, 3, 3)
    r = mat.transpose(0, 2, 1)
    return {"acc": col("Acc"), "gyr": col("Gyr"), "mag": col("Mag"), "fs": 100.0,
            "q_ref": frame_to_enu(matrix_to_quat(r), "NWU"), "counter": d["PacketCounter"].astype(np.int64)}


@functools.cache
def vqf_recording() -> dict[str, np.ndarray]:
    """VQF's test recording as float64: acc (m/s²), gyr (rad/s), mag (normalised to ≈ 1), fs (Hz)."""
    from toolkit.conventions import robust_field_scale

    z = np.load(VQF_FILE)
    mag = z["mag"].astype(np.float64)
    return {"acc": z["acc"].astype(np.float64), "gyr": z["gyr"].astype(np.float64),
            "mag": mag / robust_field_scale(mag), "fs": float(z["sampling_rate"])}


@functools.cache
def broad_trial() -> dict[str, np.ndarray]:
    """The BROAD trial (cached: copy before modifying): acc (m/s²), mag (normalised by its median norm),
    q_ref (the optical reference as stored), movement (the dataset's movement mask), fs (Hz)."""
    import h5py

    with h5py.File(BROAD_FILE, "r") as f:
        acc, mag, ref, moving = f["imu_acc"][()], f["imu_mag"][()], f["opt_quat"][()], f["movement"][()]
        fs = float(f.attrs["sampling_rate"])
    return {"acc": acc, "mag": mag / np.median(np.linalg.norm(mag, axis=1)), "q_ref": ref, "movement": moving,
            "fs": fs}


def run_in_blocks(est: Estimator, acc: np.ndarray, mag: np.ndarray, sizes: list[int],
                  t: np.ndarray | None = None) -> np.ndarray:
    """Quaternions of ``est`` fed ``acc``/``mag`` (and times ``t``) in blocks cycling through ``sizes``,
    then finished."""
    out, i, j = [], 0, 0
    while i < acc.shape[0]:
        n = sizes[j % len(sizes)]
        out.append(est.update(None if t is None else t[i:i + n], acc[i:i + n], mag[i:i + n], None))
        i += n
        j += 1
    out.append(est.finish())
    return np.concatenate(out)
