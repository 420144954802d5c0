"""Build the synthetic MVNX fixtures ``walk_v4.mvnx`` and ``walk_v3.mvnx`` (deterministic; run to rewrite).

No real MVNX recording with a licence allowing redistribution is at hand, so these files follow the
element structure of the MVN User Manual's "MVNX file format" section and carry a physically consistent
motion computed with scipy's ``Rotation`` (independently of gyrofree's conventions module).  MVN's global
frame is x = magnetic north, y = west, z = up (NWU):

* ``sensorOrientation`` q_GS (w x y z) of 3 sensors, smooth yaw/pitch/roll;
* v4: ``sensorFreeAcceleration`` = global acceleration without gravity (a small linear motion); v3:
  ``sensorAcceleration`` = Rᵀ (a_lin + g ẑ) and ``sensorAngularVelocity`` (body rate, rad/s) in the sensor frame;
* ``sensorMagneticField`` = Rᵀ m, |m| = 1 a.u., 64° dip;
* ``orientation`` of 4 segments: segment = sensor ⊗ a fixed sensor-to-segment offset (and one segment
  without a sensor, which turns on its own).

Quirks exercised: a commented-out ``<mvnx>`` root before the real one, the v4 XML namespace, calibration
frames (identity, tpose, tpose-isb; v3 also npose), personal metadata (a person's name as subject label
and in a comment, a Windows path in ``originalFilename``), dropped frames (v4: indices 50-54 missing),
absolute time from the frames' ``ms`` (v4) or only ``recDate`` (v3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

HERE = Path(__file__).resolve().parent
RATE_HZ = 60.0
N_FRAMES = 120
DROPPED = range(50, 55)
G = 9.81
DIP_DEG = 64.0
SENSORS = ("Pelvis", "T8", "RightUpperLeg")
SEGMENTS = ("Pelvis", "T8", "Head", "RightUpperLeg")
SEGMENT_SENSOR = {"Pelvis": 0, "T8": 1, "RightUpperLeg": 2}
EPOCH_MS = 1_600_000_000_000  # 2020-09-13T12:26:40Z, the ms of frame time 0 (v4)
REC_DATE_V3 = "Thu Jun 09 12:02:17.583 2016"
PERSON = "Jane Doe"
WINDOWS_PATH = r"C:\Users\jdoe\Documents\Jane-Doe-walk-001.mvn"


def frame_indices(version: int) -> np.ndarray:
    idx = np.arange(N_FRAMES)
    return np.array([i for i in idx if i not in DROPPED]) if version == 4 else idx


def time_ms(index: np.ndarray) -> np.ndarray:
    """MVN writes ``time`` as whole ms since the start."""
    return np.floor(index * 1000.0 / RATE_HZ + 0.5).astype(np.int64)


def sensor_rotation(k: int, t: np.ndarray) -> Rotation:
    yaw = 0.3 + 0.9 * k + 0.7 * np.sin(2 * np.pi * 0.5 * t + k)
    pitch = 0.25 * np.sin(2 * np.pi * 0.7 * t + 0.3 * k)
    roll = 0.15 * np.cos(2 * np.pi * 0.6 * t) - 0.1 * k
    return Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1))


def offset(seg: str) -> Rotation:
    """Fixed sensor-to-segment rotation (what MVN's calibration finds)."""
    return Rotation.from_euler("xyz", [0.1 * len(seg), -0.2, 0.05 * len(seg)])


def truth(t: np.ndarray) -> dict[str, np.ndarray]:
    """Per frame: q_sensor (n, 3, 4), acc_free (n, 3, 3) global, acc (n, 3, 3) sensor, gyr, mag, q_segment."""
    n = t.size
    out = {k: np.empty((n, len(SENSORS), 3)) for k in ("acc_free", "acc", "gyr", "mag")}
    out["q_sensor"] = np.empty((n, len(SENSORS), 4))
    out["q_segment"] = np.empty((n, len(SEGMENTS), 4))
    dip = np.radians(DIP_DEG)
    m_g = np.array([np.cos(dip), 0.0, -np.sin(dip)])
    h = 1e-4
    for k in range(len(SENSORS)):
        r = sensor_rotation(k, t)
        a_lin = 0.5 * np.stack([np.sin(2 * np.pi * 1.1 * t + k), np.cos(2 * np.pi * 0.9 * t), 0.2 * np.sin(t)], 1)
        out["acc_free"][:, k] = a_lin
        out["acc"][:, k] = r.inv().apply(a_lin + np.array([0.0, 0.0, G]))
        out["mag"][:, k] = r.inv().apply(m_g)
        out["gyr"][:, k] = (sensor_rotation(k, t - h).inv() * sensor_rotation(k, t + h)).as_rotvec() / (2 * h)
        out["q_sensor"][:, k] = _wxyz(r)
    for j, seg in enumerate(SEGMENTS):
        if seg in SEGMENT_SENSOR:
            r = sensor_rotation(SEGMENT_SENSOR[seg], t) * offset(seg)
        else:
            r = Rotation.from_euler("z", 0.4 * np.sin(t)[:, None])
        out["q_segment"][:, j] = _wxyz(r)
    return out


def _wxyz(r: Rotation) -> np.ndarray:
    xyzw = r.as_quat()
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def _fmt(a: np.ndarray) -> str:
    return " ".join(f"{x:.6f}" for x in np.asarray(a).ravel())


def render(version: int) -> str:
    idx = frame_indices(version)
    tms = time_ms(idx)
    v = truth(idx / RATE_HZ)
    ns = ' xmlns="http://www.xsens.com/mvn/mvnx"' if version == 4 else ""
    out = ['<?xml version="1.0" encoding="UTF-8" standalone="no" ?>',
           f'<!-- <mvnx version="{version}"> an old root, commented out by hand -->',
           f'<mvnx version="{version}"{ns}>',
           '<mvn version="2019.2.1" build="Version 2019.2.1. Build 1234."/>' if version == 4 else
           '<mvn version="4.2.1" build="56 2016-03-01"/>',
           f"<comment>walk recorded by {PERSON}</comment>"]
    rec = f' recDateMSecsSinceEpoch="{EPOCH_MS}"' if version == 4 else ""
    rec_date = "Sun Sep 13 14:26:40.000 2020" if version == 4 else REC_DATE_V3
    out.append(f'<subject label="{PERSON}" torsoColor="#ea6852" frameRate="{RATE_HZ:g}" '
               f'segmentCount="{len(SEGMENTS)}" recDate="{rec_date}"{rec} originalFilename="{WINDOWS_PATH}" '
               'configuration="FullBody" userScenario="noLevel" processingQuality="HD">')
    out.append(f"<comment>{PERSON}, left knee injury</comment>")
    out.append("<segments>")
    for j, seg in enumerate(SEGMENTS):
        out.append(f'<segment label="{seg}" id="{j + 1}"><points><point label="p{seg}Origin">'
                   "<pos_b>0 0 0</pos_b></point></points></segment>")
    out.append("</segments>")
    out.append("<sensors>" + "".join(f'<sensor label="{s}"/>' for s in SENSORS) + "</sensors>")
    out.append('<joints><joint label="jL5S1"><connector1>Pelvis/jL5S1</connector1><connector2>T8/jL5S1'
               '</connector2></joint><joint label="jRightHip"><connector1>Pelvis/jRightHip</connector1>'
               "<connector2>RightUpperLeg/jRightHip</connector2></joint></joints>")
    out.append(f'<frames segmentCount="{len(SEGMENTS)}" sensorCount="{len(SENSORS)}" jointCount="2">')
    calib = ["identity", "tpose", "tpose-isb"] + (["npose"] if version == 3 else [])
    ident = _fmt(np.tile([1.0, 0, 0, 0], len(SEGMENTS)))
    for c in calib:
        out.append(f'<frame time="0" type="{c}">\n<orientation>{ident}</orientation>\n'
                   f"<position>{_fmt(np.zeros(3 * len(SEGMENTS)))}</position>\n</frame>")
    for i, (fi, tm) in enumerate(zip(idx, tms, strict=True)):
        hh, rest = divmod(int(tm), 3_600_000)
        mm, rest = divmod(rest, 60_000)
        ss, msr = divmod(rest, 1000)
        tc = f"{hh:02d}:{mm:02d}:{ss:02d}:{int(msr * RATE_HZ / 1000):02d}"
        ms = f' ms="{EPOCH_MS + int(tm)}"' if version == 4 else ""
        body = [f"<orientation>{_fmt(v['q_segment'][i])}</orientation>",
                f"<position>{_fmt(np.zeros(3 * len(SEGMENTS)) + 0.01 * i)}</position>"]
        if version == 4:
            body += [f"<sensorFreeAcceleration>{_fmt(v['acc_free'][i])}</sensorFreeAcceleration>",
                     f"<sensorMagneticField>{_fmt(v['mag'][i])}</sensorMagneticField>",
                     f"<sensorOrientation>{_fmt(v['q_sensor'][i])}</sensorOrientation>"]
        else:
            body += [f"<sensorAcceleration>{_fmt(v['acc'][i])}</sensorAcceleration>",
                     f"<sensorAngularVelocity>{_fmt(v['gyr'][i])}</sensorAngularVelocity>",
                     f"<sensorMagneticField>{_fmt(v['mag'][i])}</sensorMagneticField>",
                     f"<sensorOrientation>{_fmt(v['q_sensor'][i])}</sensorOrientation>"]
        body.append(f"<jointAngle>{_fmt(np.zeros(6))}</jointAngle>")
        out.append(f'<frame time="{int(tm)}" index="{int(fi)}" tc="{tc}"{ms} type="normal">\n'
                   + "\n".join(body) + "\n</frame>")
    out += ["</frames>", "</subject>", '<securityCode code="ABCDEF"/>', "</mvnx>", ""]
    return "\n".join(out)


if __name__ == "__main__":
    for version in (4, 3):
        p = HERE / f"walk_v{version}.mvnx"
        p.write_text(render(version), encoding="utf-8")
        print(f"wrote {p}")
