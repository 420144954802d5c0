"""How the generic-csv fixtures were made (run from the repository root; kept for provenance).

* ``vqf_semicolon_decimal_comma.csv``: the first 2 s (571 samples) of VQF's test recording
  (``tests/data/vqf/imu_data.npz``, MIT) as a semicolon-separated export with decimal commas, two preamble
  lines, time in ms from the start, acc in g, gyr in deg/s, mag in µT.
* ``apdm_two_sensors.tsv``: the first 256 samples (2 s) of sensors Upper and Lower of OpenSim's APDM export
  (``tests/data/apdm/imuData01.csv``, Apache-2.0) as a tab-separated file with epoch µs time (the APDM file
  has none: 2024-01-31T08:00:00Z is added), Upper in m/s², rad/s, gauss, quaternion x,y,z,w global -> sensor;
  Lower in mg, deg/s, field in µT / 50 labelled a.u., quaternion w,x,y,z sensor -> global; both NWU.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
G = 9.80665


def vqf() -> None:
    d = np.load(HERE.parent / "vqf" / "imu_data.npz")
    fs = float(d["sampling_rate"])
    n = 571
    lines = ["Gerät;IMU-Logger 3", "Aufnahme;31.01.2024 08:00 MEZ",
             "Zeit [ms];AccX [g];AccY [g];AccZ [g];GyrX [°/s];GyrY [°/s];GyrZ [°/s];MagX [µT];MagY [µT];MagZ [µT]"]
    acc, gyr, mag = d["acc"][:n].astype(float) / G, np.degrees(d["gyr"][:n].astype(float)), d["mag"][:n]
    for i in range(n):
        cells = [f"{i * 1000.0 / fs:.3f}"] + [f"{v:.6f}" for v in acc[i]] + [f"{v:.4f}" for v in gyr[i]] + \
            [f"{v:.3f}" for v in mag[i]]
        lines.append(";".join(c.replace(".", ",") for c in cells))
    (HERE / "vqf_semicolon_decimal_comma.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def apdm() -> None:
    with open(HERE.parent / "apdm" / "imuData01.csv", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    names = rows[2]
    vals = np.array([[float(x) for x in r] for r in rows[4:260]])
    col = {nm: i for i, nm in enumerate(names)}
    t0_us = 1706688000000000  # 2024-01-31T08:00:00Z

    def v(s: str, q: str) -> np.ndarray:
        axes = ("Scalar", "X", "Y", "Z") if q == "Orientation" else ("X", "Y", "Z")
        return vals[:, [col[f"{s}/{q}/{a}"] for a in axes]]

    header = ["unix_us", "up_ax", "up_ay", "up_az", "up_gx", "up_gy", "up_gz", "up_mx", "up_my", "up_mz",
              "up_qx", "up_qy", "up_qz", "up_qw",
              "lo_ax", "lo_ay", "lo_az", "lo_gx", "lo_gy", "lo_gz", "lo_mx", "lo_my", "lo_mz",
              "lo_qw", "lo_qx", "lo_qy", "lo_qz"]
    q_up = v("Upper", "Orientation") * [1, -1, -1, -1]  # global -> sensor
    q_lo = v("Lower", "Orientation")
    out = ["\t".join(header)]
    for i in range(vals.shape[0]):
        t = t0_us + int(round(vals[i, 0] * 1e6))
        cells = [str(t)]
        cells += [f"{x:.9g}" for x in v("Upper", "Acceleration")[i]]
        cells += [f"{x:.9g}" for x in v("Upper", "Angular Velocity")[i]]
        cells += [f"{x / 100:.9g}" for x in v("Upper", "Magnetic Field")[i]]
        cells += [f"{x:.9g}" for x in q_up[i, [1, 2, 3, 0]]]
        cells += [f"{x / G * 1000:.9g}" for x in v("Lower", "Acceleration")[i]]
        cells += [f"{np.degrees(x):.9g}" for x in v("Lower", "Angular Velocity")[i]]
        cells += [f"{x / 50:.9g}" for x in v("Lower", "Magnetic Field")[i]]
        cells += [f"{x:.9g}" for x in q_lo[i]]
        out.append("\t".join(cells))
    (HERE / "apdm_two_sensors.tsv").write_text("\n".join(out) + "\n", encoding="utf-8")


if __name__ == "__main__":
    vqf()
    apdm()
