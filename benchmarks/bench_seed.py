"""Throughput of ``seed`` against filterpy's ``KalmanFilter`` loop, side by side in one process.

Data: the OpenSim Xsens MTw trial (tests/data/xsens-mtmanager, 100 Hz, 3,369 samples of real acc + mag),
tiled to the lengths below.  Measured interleaved, each the best of ``repeats`` wall times and, separately,
CPU times (:func:`benchmarks.timing.interleaved`; the CPU-time ratios hold on a shared machine), after a
warm-up (numba compiles once):

* ``seed kernel`` — :class:`toolkit.estimators.seed.SeedFilter` (sliding average + adaptive KF, 6 states,
  the filtered states as output);
* ``toolkit.estimate("seed")`` — the whole estimator through the notebook API on all 2·10⁶ samples at
  once: filter, acc/mag frame and quaternion, (n, 4) quaternions out (a fresh 64 MB array each call) — the
  goal's measure (issue 10: ≥ 1000× filterpy).  A call this long runs on two threads when a second core
  is free as it starts (:meth:`toolkit.estimators.seed.SeedFilter.quaternions`; on a busy machine on one),
  so its CPU time may exceed its wall time;
* ``seed, one thread`` — the same work forced onto one thread (``pipeline_block=0``: filter, frame and
  quaternion in one compiled pass per 256-sample chunk);
* ``seed, two threads`` — the same work forced onto two threads (``pipeline_block=PIPELINE_BLOCK``): the
  filter on the calling thread, the frames and the output of earlier blocks on a second one;
* ``seed estimator`` — the same through the ``Estimator`` interface in blocks (what ``gyrofree process``
  runs);
* ``filterpy KalmanFilter`` — the same KF (F = H = I6, Q = 0.2·I6, R = diag(δ, γ) per sample) run step by
  step with ``predict()``/``update()``, fed the *already low-passed* measurements (so the sliding average is
  not even charged to it: the ratio is conservative);
* ``ahrs FQA`` — the ahrs package's factored-quaternion algorithm (instantaneous acc + mag);
* ``VQF offline`` — ``vqf.offlineVQF`` (C++, gyro-aided, 9D), as the cost of the gyro-aided reference.

``run()`` returns the results as a dict; ``python -m benchmarks.bench_seed`` prints them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.timing import interleaved

ROOT = Path(__file__).resolve().parent.parent
TRIAL = "MT_012005D6_031-000_00B421AF.txt"
CANDIDATES = (ROOT / "tests" / "data" / "xsens-mtmanager" / TRIAL, ROOT / "toolkit" / "data" / "sample" / TRIAL)


def load_trial() -> dict[str, np.ndarray]:
    """acc (m/s²), gyr (rad/s), mag (a.u. ≈ 1) of the Xsens trial, (n, 3) each."""
    for path in CANDIDATES:
        if path.exists():
            d = np.genfromtxt(path, delimiter="\t", skip_header=5, names=True)
            return {k: np.c_[d[f"{k}_X"], d[f"{k}_Y"], d[f"{k}_Z"]] for k in ("Acc", "Gyr", "Mag")}
    raise FileNotFoundError(f"benchmark data {TRIAL} not found in {', '.join(map(str, CANDIDATES))}")


def tile(x: np.ndarray, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.resize(x, (n, 3)))


def filterpy_loop(z: np.ndarray) -> np.ndarray:
    """The seed's KF with filterpy, one predict/update per sample (the oracle of the tests)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=6, dim_z=6)
    kf.F = np.eye(6)
    kf.H = np.eye(6)
    kf.Q = 0.2 * np.eye(6)
    kf.P = np.eye(6)
    kf.x = z[0].reshape(6, 1).copy()
    out = np.empty_like(z)
    for k in range(z.shape[0]):
        kf.predict()
        d = abs(np.linalg.norm(z[k, :3]) - 1.0)
        g = abs(np.linalg.norm(z[k, 3:]) - 9.81)
        kf.R = np.diag([d, d, d, g, g, g])
        kf.update(z[k].reshape(6, 1))
        out[k] = kf.x[:, 0]
    return out


def run(n_fast: int = 2_000_000, n_slow: int = 4_000, repeats: int = 7, block: int = 100_000) -> dict[str, Any]:
    """Measure every method; rates in samples/s and ratios to the filterpy loop."""
    import toolkit
    from toolkit.estimators.seed import PIPELINE_BLOCK, Seed, SeedFilter

    d = load_trial()
    acc, mag, gyr = tile(d["Acc"], n_fast), tile(d["Mag"], n_fast), tile(d["Gyr"], n_fast)
    fs = 100.0
    window = 10
    t = np.arange(n_fast, dtype=np.int64) * 10_000_000
    SeedFilter(window).step(acc[:100], mag[:100])  # compile outside the timing

    z_slow, x_kernel = SeedFilter(window).step(acc[:n_slow], mag[:n_slow])

    def kernel() -> None:  # streamed in blocks, as `process` feeds it
        f = SeedFilter(window)
        for i in range(0, n_fast, block):
            f.step(acc[i : i + block], mag[i : i + block], want_z=False)

    def api() -> None:
        toolkit.estimate("seed", acc, mag, fs, window_s=window / fs)

    def one_thread() -> None:
        SeedFilter(window).quaternions(acc, mag, pipeline_block=0)

    def two_threads() -> None:
        SeedFilter(window).quaternions(acc, mag, pipeline_block=PIPELINE_BLOCK)

    def estimator() -> None:
        e = Seed(fs)
        for i in range(0, n_fast, block):
            e.update(t[i : i + block], acc[i : i + block], mag[i : i + block], None)

    # Interleaved runs of similar length (~0.1 s), so that both sides see the same share of a busy machine;
    # best of `repeats` each, wall time and CPU time (the machine may be shared: CPU time is what the process
    # itself spent).
    t = interleaved({"kernel": kernel, "filterpy": lambda: filterpy_loop(z_slow), "api": api,
                     "one thread": one_thread, "two threads": two_threads, "estimator": estimator}, repeats)
    agree = float(np.max(np.abs(filterpy_loop(z_slow) - x_kernel)))

    timings = {'toolkit.estimate("seed")': (n_fast, t["api"]), "seed, one thread": (n_fast, t["one thread"]),
               "seed, two threads": (n_fast, t["two threads"]), "seed kernel": (n_fast, t["kernel"]),
               "seed estimator": (n_fast, t["estimator"]), "filterpy KalmanFilter": (n_slow, t["filterpy"])}
    try:
        from ahrs.filters import FQA

        n_fqa = 2_000
        timings["ahrs FQA"] = (n_fqa, interleaved({"fqa": lambda: FQA(acc=acc[:n_fqa], mag=mag[:n_fqa])}, 3)["fqa"])
    except ImportError:  # dev-only dependency
        pass
    try:
        from vqf import offlineVQF

        n_vqf = min(n_fast, 100_000)
        timings["VQF offline"] = (n_vqf, interleaved(
            {"vqf": lambda: offlineVQF(gyr[:n_vqf], acc[:n_vqf], mag[:n_vqf], 1.0 / fs)}, repeats)["vqf"])
    except ImportError:
        pass
    base_wall = n_slow / t["filterpy"].wall
    base_cpu = n_slow / t["filterpy"].cpu
    methods = {name: {"samples": n, "samples/s": n / tm.wall, "x filterpy": n / tm.wall / base_wall,
                      "samples/s (CPU)": n / tm.cpu, "x filterpy (CPU)": n / tm.cpu / base_cpu}
               for name, (n, tm) in timings.items()}
    ratio = methods['toolkit.estimate("seed")']["x filterpy"]
    return {
        "title": "seed vs filterpy's KalmanFilter (side by side)",
        "data": f"{TRIAL} (Xsens MTw, real acc + mag, 100 Hz) tiled; seed streamed in blocks of {block:,}",
        "methods": methods,
        'toolkit.estimate("seed") / filterpy': ratio,
        'toolkit.estimate("seed") / filterpy (CPU time)': methods['toolkit.estimate("seed")']["x filterpy (CPU)"],
        "seed, one thread / filterpy": methods["seed, one thread"]["x filterpy"],
        "seed, two threads / filterpy": methods["seed, two threads"]["x filterpy"],
        "seed kernel / filterpy": methods["seed kernel"]["x filterpy"],
        "goal": 'toolkit.estimate("seed") >= 1000x filterpy KalmanFilter',
        "goal met": ratio >= 1000.0,
        "max |kernel - filterpy| (state)": agree,
    }


def main() -> None:
    r = run()
    print(f"{r['title']}: {r['data']}")
    width = max(map(len, r["methods"]))
    for name, m in r["methods"].items():
        print(f"  {name:<{width}}  {m['samples/s']:14,.0f} samples/s  {m['x filterpy']:10,.1f}x filterpy"
              f"  (CPU time: {m['samples/s (CPU)']:14,.0f} samples/s, {m['x filterpy (CPU)']:10,.1f}x)")
    print(f"  kernel vs filterpy max |difference|: {r['max |kernel - filterpy| (state)']:.2e}")
    print(f"  goal ({r['goal']}): {'met' if r['goal met'] else 'NOT met'}")


if __name__ == "__main__":
    main()
