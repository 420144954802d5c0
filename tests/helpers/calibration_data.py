"""A hand-built rotation sequence with a known magnetometer distortion (calibration tests)."""

from __future__ import annotations

import numpy as np

from toolkit.conventions import GRAVITY, euler_zyx_to_matrix

FS = 100.0
DIP = np.radians(65.0)
FIELD_ENU = np.array([0.0, np.cos(DIP), -np.sin(DIP)])  # north and down, |m| = 1


def rotations(n: int, kind: str = "tumble") -> np.ndarray:
    """R_GS (n, 3, 3) of a smooth motion: ``tumble`` turns through every orientation (roll and pitch over
    their whole range, yaw round and round), ``yaw`` only turns about the vertical."""
    t = np.arange(n) / FS
    yaw = 2 * np.pi * t / 37.0
    if kind == "yaw":
        return euler_zyx_to_matrix(np.zeros(n), np.zeros(n), yaw)
    roll = np.pi * np.sin(2 * np.pi * t / 23.0)
    pitch = 0.5 * np.pi * np.sin(2 * np.pi * t / 17.0 + 0.3)
    return euler_zyx_to_matrix(roll, pitch, yaw)


def sensor_frame(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Global vector v seen in the sensor frame: R_GSᵀ v."""
    return np.einsum("nji,j->ni", r, v)


def recording(n: int, d: np.ndarray, b: np.ndarray, noise: float, kind: str = "tumble",
              seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(acc m/s², raw mag = D m + b + noise, true mag) of a slow (quasi-static) motion."""
    r = rotations(n, kind)
    m = sensor_frame(r, FIELD_ENU)
    acc = sensor_frame(r, np.array([0.0, 0.0, GRAVITY]))
    rng = np.random.default_rng(seed)
    raw = m @ d.T + b + noise * rng.standard_normal(m.shape)
    return acc, raw, m


D_SOFT = np.array([[1.10, 0.05, -0.03], [0.05, 0.93, 0.02], [-0.03, 0.02, 1.04]])
B_HARD = np.array([0.30, -0.20, 0.45])
