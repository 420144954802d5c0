"""Small synthetic archives for the view tests, written with the real ArchiveWriter.

Sensor ``i`` turns about the vertical at a constant ``OMEGA[i]`` rad/s; the estimate ``seed`` is the
reference rotated by a fixed ``ERR_DEG`` about the global x axis (pure inclination error), so every error
sample is known exactly: total = inclination = ERR_DEG, heading = 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.archive.writer import ArchiveWriter
from toolkit.conventions import quat_conj, quat_mul, quat_rotate
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

START_NS = 1_700_000_000_000_000_000  # 2023-11-14T22:13:20Z
RATE_HZ = 100.0
PERIOD_NS = 10_000_000
OMEGA = (0.2, -0.3, 0.5)
PLACEMENTS = ("pelvis", "femur_r", "torso")
ERR_DEG = 5.0
GAP = (2000, 2300)
"""Sensor S1 misses samples [2000, 2300): a 3-s gap starting 20 s in."""
MAG_GLOBAL = np.array([0.0, 0.5, -np.sqrt(0.75)])


def yaw_quat(angle: np.ndarray) -> np.ndarray:
    z = np.zeros_like(angle)
    return np.stack([np.cos(angle / 2), z, z, np.sin(angle / 2)], axis=1)


def write_trial(path: Path, seconds: float = 60.0, with_estimate: bool = True, sensors: int = 3,
                rate_hz: float = RATE_HZ, placements: tuple[str, ...] = PLACEMENTS, block_s: float = 1.0) -> Path:
    """Write the synthetic trial; returns ``path``."""
    n = int(seconds * rate_hz)
    period = int(round(1e9 / rate_hz))
    infos = [SensorInfo(name=f"S{i}", device_id=f"00B4000{i}", product="synthetic", nominal_rate_hz=rate_hz,
                        placement=placements[i], channels=("acc", "gyr", "mag"), orientation_sources=("reference",))
             for i in range(sensors)]
    info = RecordingInfo(subject="synth", session="trial1", start_ns=START_NS, clock_source="synthetic")
    err = np.radians(ERR_DEG)
    q_err = np.array([np.cos(err / 2), np.sin(err / 2), 0.0, 0.0])
    with ArchiveWriter(path, info, infos, transform_rate_hz=0) as w:
        for i in range(sensors):
            idx = np.arange(n)
            if i == 1:
                idx = idx[(idx < GAP[0]) | (idx >= GAP[1])]
            t = START_NS + idx.astype(np.int64) * period
            ts = idx / rate_hz
            q = yaw_quat(OMEGA[i] * ts)
            acc = quat_rotate(quat_conj(q), np.array([0.0, 0.0, 9.81]))
            mag = quat_rotate(quat_conj(q), MAG_GLOBAL)
            gyr = np.tile([0.0, 0.0, OMEGA[i]], (idx.size, 1))
            qe = quat_mul(q_err, q)
            step = max(1, int(rate_hz * block_s))
            for b in range(0, idx.size, step):
                sl = slice(b, b + step)
                w.write(ImuBlock(f"S{i}", t[sl], acc[sl], gyr[sl], mag[sl]))
                w.write(OrientationBlock(f"S{i}", "reference", t[sl], q[sl]))
                if with_estimate:
                    w.write(OrientationBlock(f"S{i}", "seed", t[sl], qe[sl]))
        w.write(EventBlock("labels", np.array([START_NS + 5 * 10**9, START_NS + 30 * 10**9]),
                           np.array([START_NS + 10 * 10**9, START_NS + 40 * 10**9]), ["walk", "sit"]))
    return path
