"""Throughput and memory of the ``gyrofree`` smoother, side by side with ``seed`` and ``zerophase``.

Data: the cropped BROAD trial in tests/data/broad (285.7 Hz, real acc + mag) tiled to 2·10⁶ samples, and
the same samples declared as 100 Hz (``gyrofree`` then filters every sample instead of every third: its
per-sample cost at rates ≤ ``node_rate_hz``).  Each candidate runs through ``toolkit.estimate`` (all at
once), interleaved with the others, best of ``repeats`` after a warm-up; samples/s from the CPU time (the
machine is shared) and from the wall time.  The issue's goal is ≥ 10⁶ samples/s on one core.

Memory: the estimator fed the 2·10⁶ samples in 10-s blocks; the peak of numpy's traced allocations
(``tracemalloc``) while streaming, against the size of the input itself.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.timing import interleaved

ROOT = Path(__file__).resolve().parent.parent
TRIAL = ROOT / "tests" / "data" / "broad" / "02_undisturbed_slow_rotation_B.hdf5"
N = 2_000_000


def load(n: int = N) -> tuple[np.ndarray, np.ndarray, float]:
    import h5py

    with h5py.File(TRIAL, "r") as f:
        acc, mag, fs = f["imu_acc"][()], f["imu_mag"][()], float(f.attrs["sampling_rate"])
    mag = mag / np.median(np.linalg.norm(mag, axis=1))
    return np.ascontiguousarray(np.resize(acc, (n, 3))), np.ascontiguousarray(np.resize(mag, (n, 3))), fs


def streaming_peak(acc: np.ndarray, mag: np.ndarray, fs: float, block_s: float = 10.0) -> int:
    """Peak traced bytes while streaming the estimator block by block (input arrays not counted)."""
    from toolkit.estimators.gyrofree import GyroFree

    est = GyroFree(fs)
    b = int(block_s * fs)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    for i in range(0, acc.shape[0], b):
        est.update(None, acc[i:i + b], mag[i:i + b], None)
    est.finish()
    peak = tracemalloc.get_traced_memory()[1] - base
    tracemalloc.stop()
    return int(peak)


def run(hours: float | None = None, repeats: int = 3) -> dict[str, Any]:
    import toolkit

    n = N if hours is None else max(100_000, int(hours * 3600 * 285.714))
    acc, mag, fs = load(n)
    for name in ("gyrofree", "zerophase", "seed"):
        toolkit.estimate(name, acc[:20000], mag[:20000], fs)  # compile
    cands = {
        f"gyrofree ({fs:.1f} Hz)": lambda: toolkit.estimate("gyrofree", acc, mag, fs),
        "gyrofree (100 Hz)": lambda: toolkit.estimate("gyrofree", acc, mag, 100.0),
        f"zerophase ({fs:.1f} Hz)": lambda: toolkit.estimate("zerophase", acc, mag, fs),
        f"seed ({fs:.1f} Hz)": lambda: toolkit.estimate("seed", acc, mag, fs),
    }
    t = interleaved(cands, repeats)
    table = {k: {"samples": n, "cpu s": round(v.cpu, 3), "wall s": round(v.wall, 3),
                 "samples/s (cpu)": f"{n / v.cpu:.3g}", "samples/s (wall)": f"{n / v.wall:.3g}"}
             for k, v in t.items()}
    peak = streaming_peak(acc, mag, fs)
    return {"title": "gyrofree smoother: throughput (toolkit.estimate, one core) and streaming memory",
            "throughput": table,
            "memory": {"input bytes (acc + mag)": int(acc.nbytes + mag.nbytes),
                       "peak traced bytes while streaming 10-s blocks": peak}}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
