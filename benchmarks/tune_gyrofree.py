"""Leave-one-group-out tuning of ``gyrofree`` on the shared BROAD trials (part of ``make accuracy``).

One parameter set for all recordings, chosen honestly: for each BROAD group (undisturbed rotation,
undisturbed translation, tapping/vibration, stationary magnet, attached magnet) the parameters are tuned
on the trials of the *other* groups and then scored on the held-out group's trials; those scores are the
**cross-validated** numbers.  Tuning on all 17 trials gives the shipped defaults and the **in-sample**
numbers.

The search is coordinate descent, coarse to fine: starting from :data:`START`, each parameter in
turn is multiplied by each factor of a step set (×1/3, ×3 in the first round, ×1/√3, ×√3 in the second;
gates and the mag cut take values from :data:`GATE_STEPS`),
keeping a change when it lowers the objective, the mean total RMSE (degrees, movement mask) over the
training trials.  Every (parameters, trial) score is computed once and cached, so the folds share work.

The trials are read from the shared data folder's HDF5 files exactly as ``gyrofree convert`` reads them
(mag divided by its median norm, ``opt_quat`` as the reference, ``movement`` as the mask), their
magnetometer calibrated as ``gyrofree process --mag-calibration auto`` calibrates it (change points, then one
fit per stretch: :func:`toolkit.calibration.segments.fit_segmented_mag_calibration`; it does not depend on
the estimator's parameters, so it is computed once per trial), and run through :func:`toolkit.estimate`
(the same streaming estimator ``gyrofree process`` runs).

Usage::

    python -m benchmarks.tune_gyrofree [--data DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

GROUPS: dict[str, tuple[str, ...]] = {
    "undisturbed rotation": ("02_undisturbed_slow_rotation_B", "03_undisturbed_slow_rotation_C",
                             "05_undisturbed_slow_rotation_with_breaks_B", "07_undisturbed_fast_rotation_B",
                             "09_undisturbed_fast_rotation_with_breaks_B"),
    "undisturbed translation": ("10_undisturbed_slow_translation_A", "12_undisturbed_slow_translation_C",
                                "14_undisturbed_slow_translation_with_breaks_B",
                                "15_undisturbed_fast_translation_A",
                                "18_undisturbed_fast_translation_with_breaks_B"),
    "tapping and vibration": ("24_disturbed_tapping_A", "27_disturbed_phone_vibration_B"),
    "stationary magnet": ("31_disturbed_stationary_magnet_D",),
    "attached magnet": ("32_disturbed_attached_magnet_1cm", "34_disturbed_attached_magnet_3cm",
                        "35_disturbed_attached_magnet_4cm", "36_disturbed_attached_magnet_5cm"),
}
TUNED = ("qw", "qw_par", "tau_w_s", "sigma_acc", "k_lin", "tau_lin_s", "acc_gate", "sigma_mag", "mag_norm_tol",
         "mag_gate", "mag_cut", "lin_dip")
FIXED = ("mag_dip_tol_deg",)
"""Parameters held at :data:`START`, not searched.  The dip tolerance: tuned on the calibrated BROAD trials it
rises to 26°, because BROAD's magnetometer lags its accelerometer by ~5 samples and the dip measured during
motion is noisy; with 26° a magnet near a turning sensor (tests/test_gyrofree_estimator.py, held-out
synthetic data) pulls the heading 105° off, against 14° at 5°.  An undisturbed, calibrated field's dip is
constant to a few degrees (BROAD's slow trials: robust spread 2–4°), so the tolerance stays at 5°."""
START: dict[str, float] = {"qw": 1000.0, "qw_par": 0.01, "tau_w_s": 1.0, "sigma_acc": 0.05, "k_lin": 1.0,
                           "tau_lin_s": 2.0, "acc_gate": 0.0, "sigma_mag": 0.02, "mag_norm_tol": 0.05,
                           "mag_dip_tol_deg": 5.0, "mag_gate": 3.0, "mag_cut": 3.0,
                           "lin_dip": 1.0}
"""Where every search starts: round values picked by hand while the model was built (fixed here, so that
no fold starts from a point tuned on its held-out group)."""
ROUNDS = ((1 / 3, 3.0), (1 / math.sqrt(3), math.sqrt(3)))
"""Step factors of the rounds.  A wider search (×1/9 … ×9, then two fine rounds) was measured and rejected:
it raised the cross-validated mean from 25.5° to 27.0° (in-sample 22.7° either way): on five groups, a
wider search mostly fits the training groups closer."""
GATE_STEPS = (0.0, 1.5, 2.0, 3.0, 4.0, 6.0)
"""Innovation gates and the mag rejection cut are tried at these values (0 = off) instead of multiplied."""


def load_trials(data: Path, mag_calibration: str = "auto") -> dict[str, dict[str, Any]]:
    """The shared BROAD trials as ``convert`` reads them; ``mag_calibration`` ``auto``: mag calibrated as
    ``process --mag-calibration auto`` does, ``none``: as stored."""
    import warnings

    import h5py

    from toolkit.calibration.mag import MagCalibrationWarning
    from toolkit.calibration.segments import fit_segmented_mag_calibration
    from toolkit.conventions import robust_field_scale

    out = {}
    for trials in GROUPS.values():
        for t in trials:
            p = data / "broad" / f"{t}.hdf5"
            if not p.exists():
                continue
            with h5py.File(p, "r") as f:
                mag = np.asarray(f["imu_mag"][()], dtype=np.float64)
                acc = np.asarray(f["imu_acc"][()], dtype=np.float64)
                fs = float(f.attrs["sampling_rate"])
                mag = mag / robust_field_scale(mag)
                if mag_calibration == "auto":
                    t_ns = np.round(np.arange(mag.shape[0]) * (1e9 / fs)).astype(np.int64)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", MagCalibrationWarning)
                        mag = fit_segmented_mag_calibration(acc, mag, fs, t_ns).apply(t_ns, mag)
                out[t] = {"acc": acc, "mag": mag, "ref": f["opt_quat"][()], "mov": f["movement"][()].astype(bool),
                          "fs": fs}
    return out


def total_rmse(q: np.ndarray, tr: dict[str, Any]) -> float:
    from toolkit.metrics.orientation_error import error_angles

    ok = tr["mov"] & np.all(np.isfinite(tr["ref"]), axis=1) & np.all(np.isfinite(q), axis=1)
    tot = error_angles(q[ok], tr["ref"][ok])[0]
    return float(np.degrees(np.sqrt(np.mean(tot ** 2))))


class Scorer:
    """Total RMSE of ``gyrofree`` with given parameters on one trial, cached."""

    def __init__(self, trials: dict[str, dict[str, Any]]):
        self.trials = trials
        self.cache: dict[tuple[tuple[str, float], ...], dict[str, float]] = {}
        self.runs = 0

    def __call__(self, params: dict[str, float], trial: str) -> float:
        import toolkit

        key = tuple(sorted(params.items()))
        row = self.cache.setdefault(key, {})
        if trial not in row:
            tr = self.trials[trial]
            q = toolkit.estimate("gyrofree", tr["acc"], tr["mag"], tr["fs"], **params)
            row[trial] = total_rmse(q, tr)
            self.runs += 1
        return row[trial]

    def mean(self, params: dict[str, float], trials: list[str]) -> float:
        return float(np.mean([self(params, t) for t in trials]))


def _candidates(name: str, value: float, steps: tuple[float, float]) -> list[float]:
    if name.endswith(("_gate", "_cut")):
        return [g for g in GATE_STEPS if g != value]
    return [value * s for s in steps]


def tune(scorer: Scorer, trials: list[str], start: dict[str, float], log: Any = None) -> tuple[dict[str, float],
                                                                                                float]:
    """Coordinate descent, coarse to fine; returns the best parameters and their mean RMSE on ``trials``."""
    best = dict(start)
    best_val = scorer.mean(best, trials)
    for steps in ROUNDS:
        for name in TUNED:
            for v in _candidates(name, best[name], steps):
                cand = {**best, name: float(f"{v:.6g}")}
                val = scorer.mean(cand, trials)
                if val < best_val - 1e-6:
                    best, best_val = cand, val
                    if log:
                        print(f"    {name} = {cand[name]:.4g}: {val:.3f}°", file=log, flush=True)
    return best, best_val


def run(data: Path, log: Any = sys.stderr) -> dict[str, Any]:
    trials = load_trials(data)
    if not trials:
        return {"skipped": f"no BROAD trials under {data / 'broad'}"}
    groups = {g: [t for t in ts if t in trials] for g, ts in GROUPS.items()}
    groups = {g: ts for g, ts in groups.items() if ts}
    start = dict(START)
    scorer = Scorer(trials)
    t0 = time.perf_counter()
    folds = {}
    cv = {}
    for g, held in groups.items():
        train = [t for gg, ts in groups.items() if gg != g for t in ts]
        print(f"fold: hold out {g} ({len(held)} trials), tune on {len(train)}", file=log, flush=True)
        params, val = tune(scorer, train, start, log)
        folds[g] = {"params": params, "train_mean_rmse_deg": val}
        for t in held:
            cv[t] = scorer(params, t)
    print(f"all {len(trials)} trials (in-sample, the shipped defaults)", file=log, flush=True)
    params_all, val_all = tune(scorer, list(trials), start, log)
    insample = {t: scorer(params_all, t) for t in trials}
    at_start = {t: scorer(start, t) for t in trials}
    return {"groups": groups, "folds": folds, "cv_rmse_deg": cv, "insample_params": params_all,
            "insample_rmse_deg": insample, "start_params": start, "start_rmse_deg": at_start,
            "cv_mean_deg": float(np.mean(list(cv.values()))), "insample_mean_deg": val_all,
            "estimator_runs": scorer.runs, "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="shared data folder (default $GYROFREE_SHARED_DATA or /work/shared/data)")
    ap.add_argument("--json", help="write the result to this JSON file")
    args = ap.parse_args(argv)
    from benchmarks.accuracy import shared_data

    res = run(shared_data(args.data))
    text = json.dumps(res, indent=2)
    if args.json:
        Path(args.json).write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
