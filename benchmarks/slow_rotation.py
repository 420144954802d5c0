"""What `gyrofree`'s error on BROAD's undisturbed slow rotation (02, 03, 05) is made of (docs/accuracy.md).

A developer tool like ``make accuracy`` (reads the shared BROAD trials, calibrated as ``process
--mag-calibration auto`` calibrates them, through :func:`benchmarks.tune_gyrofree.load_trials`).  Per trial:

* the error split into heading and inclination (BROAD's definitions) and, because a gyro-free estimate has
  two sources with different blind axes, into the rotation **about the local field direction** ``m_G``
  (the one the magnetometer cannot see; only the accelerometer resolves it) and the rotation **across** it;
* that split against the angular rate (the IMU's own gyroscope, which ``gyrofree`` never reads);
* ``gyrofree`` (shipped defaults) run on *oracle inputs* — the reference's own gravity direction instead of
  the accelerometer (``perfect acc``), the reference's own field direction instead of the magnetometer
  (``perfect mag``), the magnetometer advanced by its latency (``mag −4 samples``) — to bound what the
  model could reach with better inputs.

Usage::

    python -m benchmarks.slow_rotation [--data DIR] [--trials 02 03 05] [--params '{"qw": 100}']

``--params`` (JSON) overrides ``gyrofree``'s parameters in every run (the oracle runs included).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

SLOW = ("02", "03", "05")
RATE_BINS = (0.0, 0.5, 1.0, 2.0, math.inf)
"""Angular-rate bins (rad/s, the IMU's gyroscope norm) of the rate table."""
MAG_LATENCY = 4
"""Samples by which the oracle run advances BROAD's magnetometer (its lag behind the accelerometer)."""


def error_axes(q_est: np.ndarray, q_ref: np.ndarray, dip_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation angle (radians) of the error ``q_est ⊗ q_ref*`` (global frame, ENU) about the field direction
    ``m_G = (0, cos dip, sin dip)`` and across it (the norm of the rest of the rotation vector), each (n,)."""
    from scipy.spatial.transform import Rotation

    from toolkit.metrics.orientation_error import error_quaternion

    e = error_quaternion(q_est, q_ref)
    rv = Rotation.from_quat(e[:, [1, 2, 3, 0]]).as_rotvec()
    d = math.radians(dip_deg)
    m = np.array([0.0, math.cos(d), math.sin(d)])
    about = rv @ m
    across = np.linalg.norm(rv - about[:, None] * m, axis=1)
    return about, across


def _rms_deg(x: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(x ** 2)))) if x.size else float("nan")


def split(q: np.ndarray, tr: dict[str, Any], dip_deg: float, sel: np.ndarray | None = None) -> dict[str, float]:
    """RMSE (degrees) total / heading / inclination / about the field / across it over the scored samples."""
    from toolkit.metrics.orientation_error import error_angles

    ok = tr["mov"] & np.all(np.isfinite(tr["ref"]), axis=1) & np.all(np.isfinite(q), axis=1)
    if sel is not None:
        ok &= sel
    tot, hd, inc = error_angles(q[ok], tr["ref"][ok])
    about, across = error_axes(q[ok], tr["ref"][ok], dip_deg)
    return {"total": _rms_deg(tot), "heading": _rms_deg(hd), "inclination": _rms_deg(inc),
            "about_field": _rms_deg(about), "across_field": _rms_deg(across), "share": float(ok.mean())}


def oracle_inputs(tr: dict[str, Any], dip_deg: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(acc, mag) of each oracle run: the reference's gravity (m/s²) and field direction in the sensor frame."""
    from toolkit.conventions import GRAVITY, quat_to_matrix

    ref = np.where(np.all(np.isfinite(tr["ref"]), axis=1)[:, None], tr["ref"], [[1.0, 0.0, 0.0, 0.0]])
    r_gs = quat_to_matrix(ref)
    d = math.radians(dip_deg)
    up_s = r_gs[:, 2, :] * GRAVITY  # R_GSᵀ e_up
    m_s = np.einsum("nji,j->ni", r_gs, np.array([0.0, math.cos(d), math.sin(d)]))
    n = tr["mag"].shape[0]
    ahead = tr["mag"][np.minimum(np.arange(n) + MAG_LATENCY, n - 1)]
    acc, mag = tr["acc"], tr["mag"]
    return {"as recorded": (acc, mag), f"mag -{MAG_LATENCY} samples": (acc, ahead), "perfect acc": (up_s, mag),
            f"perfect acc, mag -{MAG_LATENCY} samples": (up_s, ahead), "perfect mag": (acc, m_s),
            "perfect acc and mag": (up_s, m_s)}


def run(data: Path, keys: tuple[str, ...] = SLOW, params: dict[str, Any] | None = None) -> dict[str, Any]:
    import h5py

    import toolkit
    from benchmarks.tune_gyrofree import GROUPS, load_trials
    from toolkit.estimators.gyrofree import local_field

    params = params or {}
    names = [t for ts in GROUPS.values() for t in ts if t[:2] in keys]
    trials = {t: v for t, v in load_trials(data).items() if t in names}
    out: dict[str, Any] = {}
    for t, tr in trials.items():
        with h5py.File(data / "broad" / f"{t}.hdf5", "r") as f:
            gyr = np.asarray(f["imu_gyr"][()], dtype=np.float64)
        fs = tr["fs"]
        dip = local_field(tr["acc"][: int(10 * fs)], tr["mag"][: int(10 * fs)])[1]
        q_gf = toolkit.estimate("gyrofree", tr["acc"], tr["mag"], fs, **params)
        q_vqf = toolkit.estimate("vqf", tr["acc"], tr["mag"], fs, gyr=gyr)
        rate = np.linalg.norm(gyr, axis=1)
        bins = []
        for lo, hi in zip(RATE_BINS[:-1], RATE_BINS[1:], strict=True):
            sel = (rate >= lo) & (rate < hi)
            bins.append({"lo": lo, "hi": hi, "gyrofree": split(q_gf, tr, dip, sel), "vqf": split(q_vqf, tr, dip, sel)})
        oracle = {k: split(toolkit.estimate("gyrofree", a, m, fs, **params), tr, dip)
                  for k, (a, m) in oracle_inputs(tr, dip).items()}
        out[t] = {"dip_deg": dip, "gyrofree": split(q_gf, tr, dip), "vqf": split(q_vqf, tr, dip), "rate_bins": bins,
                  "oracle": oracle}
    return out


def markdown(res: dict[str, Any]) -> str:
    lines = ["| trial | estimate | total | heading | inclination | about the field | across it |",
             "|---|---|---:|---:|---:|---:|---:|"]
    row = "| {t} | {k} | {total:.2f} | {heading:.2f} | {inclination:.2f} | {about_field:.2f} | {across_field:.2f} |"
    for t, r in res.items():
        lines.append(row.format(t=t[:2], k="gyrofree", **r["gyrofree"]))
        lines.append(row.format(t=t[:2], k="vqf (gyro)", **r["vqf"]))
        for k, s in r["oracle"].items():
            if k != "as recorded":
                lines.append(row.format(t=t[:2], k=f"gyrofree, {k}", **s))
    lines += ["", "| trial | rate (rad/s) | share | gyrofree about / across the field | vqf about / across |",
              "|---|---|---:|---:|---:|"]
    for t, r in res.items():
        for b in r["rate_bins"]:
            g, v = b["gyrofree"], b["vqf"]
            hi = "" if math.isinf(b["hi"]) else f"{b['hi']:g}"
            lines.append(f"| {t[:2]} | {b['lo']:g}–{hi} | {g['share']:.2f} | {g['about_field']:.2f} / "
                         f"{g['across_field']:.2f} | {v['about_field']:.2f} / {v['across_field']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="shared data folder (default $GYROFREE_SHARED_DATA or /work/shared/data)")
    ap.add_argument("--trials", nargs="*", default=list(SLOW), help="BROAD trial numbers (default 02 03 05)")
    ap.add_argument("--params", default="{}", help="gyrofree parameters as JSON (default: the shipped ones)")
    args = ap.parse_args(argv)
    from benchmarks.accuracy import shared_data

    res = run(shared_data(args.data), tuple(args.trials), json.loads(args.params))
    if not res:
        print("no BROAD trials found", file=sys.stderr)
        return 1
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
