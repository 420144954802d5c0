"""Build ``S0-synthetic.dat``: a synthetic OPPORTUNITY run in the dataset's documented 250-column layout.

No OPPORTUNITY data rows may be shared, so this fixture is made from a physically consistent motion of the
five Xsens IMUs (BACK, RUA, RLA, LUA, LLA) and rounded to the stored units of ``column_names.txt``:
acc ``round(v / 9.8 * 1000)``, gyro/magnetic/quaternion ``round(v * 1000)``.  The motion is computed with
scipy's ``Rotation`` (independently of gyrofree's conventions module):

* orientation sensor -> global (x = magnetic north, y = west, z = up: the Xsens MTx default),
  ``R = Rz(yaw) Ry(pitch) Rx(roll)`` with smooth angles per IMU;
* acc = Rᵀ (a_lin + g ẑ), g = 9.81 m/s²; mag = Rᵀ m with |m| = 1 a.u. and a 64° dip;
* gyro = body angular rate (rad/s) from a central difference of R.

Lost samples: LLA starts late (rows 0-29 NaN), RLA stops early (last 45 rows NaN), RUA drops rows
100-109, BACK loses its quaternion on row 150.  Labels follow a small script (stand, walk, sit; open the
fridge).  Run ``python make_synthetic.py`` to rewrite the file (deterministic).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

N_ROWS = 240
RATE_HZ = 30.0
G = 9.81
DIP_DEG = 64.0
IMUS = {"BACK": 37, "RUA": 50, "RLA": 63, "LUA": 76, "LLA": 89}
LABEL_COLUMNS = {"Locomotion": 243, "HL_Activity": 244, "LL_Left_Arm": 245, "LL_Left_Arm_Object": 246,
                 "LL_Right_Arm": 247, "LL_Right_Arm_Object": 248, "ML_Both_Arms": 249}
LOST = {"LLA": slice(0, 30), "RLA": slice(N_ROWS - 45, N_ROWS), "RUA": slice(100, 110)}
BACK_QUAT_LOST_ROW = 150
HERE = Path(__file__).resolve().parent
OUT = HERE / "S0-synthetic.dat"


def times_ms() -> np.ndarray:
    """Column 1: ms since the start, as the dataset writes it (integers, 33/34 ms apart)."""
    return np.rint(np.arange(N_ROWS) * 1000.0 / RATE_HZ)


def _angles(i: int, t: np.ndarray) -> np.ndarray:
    yaw = 0.4 + 1.1 * i + 0.6 * np.sin(2 * np.pi * 0.2 * t + i)
    pitch = 0.3 * np.sin(2 * np.pi * 0.3 * t + 0.5 * i)
    roll = 0.2 * np.cos(2 * np.pi * 0.25 * t) + 0.1 * i
    return np.stack([yaw, pitch, roll], axis=1)


def rotation(i: int, t: np.ndarray) -> Rotation:
    """Sensor -> NWU rotation of IMU number ``i`` at times ``t`` (s)."""
    return Rotation.from_euler("ZYX", _angles(i, t))


def truth(i: int, t: np.ndarray) -> dict[str, np.ndarray]:
    """Physical values of IMU ``i``: acc m/s², gyr rad/s, mag a.u. (sensor frame), quat (w, x, y, z) -> NWU."""
    r = rotation(i, t)
    a_lin = 0.3 * np.stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.4 * t), 0 * t], axis=1)
    acc = r.inv().apply(a_lin + np.array([0.0, 0.0, G]))
    dip = np.radians(DIP_DEG)
    mag = r.inv().apply(np.array([np.cos(dip), 0.0, -np.sin(dip)]))
    h = 1e-4
    d = rotation(i, t - h).inv() * rotation(i, t + h)
    gyr = d.as_rotvec() / (2 * h)
    xyzw = r.as_quat()
    quat = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
    return {"acc": acc, "gyr": gyr, "mag": mag, "quat": quat}


def label_columns() -> dict[str, np.ndarray]:
    z = np.zeros(N_ROWS, dtype=np.int64)
    loc = z.copy()
    loc[0:60], loc[60:180], loc[180:] = 1, 2, 4  # Stand, Walk, Sit
    hl = z.copy()
    hl[30:] = 102  # Coffee time
    left = z.copy()
    left[90:100], left[120:135] = 205, 206  # reach, open
    left_obj = z.copy()
    left_obj[90:135] = 320  # Fridge
    both = z.copy()
    both[90:135] = 406520  # Open Fridge
    return {"Locomotion": loc, "HL_Activity": hl, "LL_Left_Arm": left, "LL_Left_Arm_Object": left_obj,
            "LL_Right_Arm": z.copy(), "LL_Right_Arm_Object": z.copy(), "ML_Both_Arms": both}


def table() -> np.ndarray:
    """The 250 stored columns (float; NaN where lost)."""
    rng = np.random.default_rng(20101)
    t = np.arange(N_ROWS) / RATE_HZ
    rows = np.rint(rng.normal(0.0, 300.0, size=(N_ROWS, 250)))  # the other sensors: plausible integers
    rows[:, 194:207] = rng.integers(0, 2, size=(N_ROWS, 13))  # reed switches 0/1
    rows[rng.random((N_ROWS, 250)) < 0.02] = np.nan
    rows[:, 0] = times_ms()
    for i, (imu, c0) in enumerate(IMUS.items()):
        v = truth(i, t)
        rows[:, c0:c0 + 3] = np.rint(v["acc"] / 9.8 * 1000)
        rows[:, c0 + 3:c0 + 6] = np.rint(v["gyr"] * 1000)
        rows[:, c0 + 6:c0 + 9] = np.rint(v["mag"] * 1000)
        rows[:, c0 + 9:c0 + 13] = np.rint(v["quat"] * 1000)
        if imu in LOST:
            rows[LOST[imu], c0:c0 + 13] = np.nan
    rows[BACK_QUAT_LOST_ROW, IMUS["BACK"] + 9:IMUS["BACK"] + 13] = np.nan
    for name, col in LABEL_COLUMNS.items():
        rows[:, col] = label_columns()[name]
    return rows


def render(rows: np.ndarray) -> str:
    def cell(x: float) -> str:
        return "NaN" if np.isnan(x) else str(int(x))

    return "".join(" ".join(cell(x) for x in row) + "\n" for row in rows)


if __name__ == "__main__":
    OUT.write_text(render(table()), encoding="ascii")
    print(f"wrote {OUT} ({N_ROWS} rows)")
