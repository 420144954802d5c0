"""A small archive from real data (15 s of the Xsens trial): sensor ``A`` with acc, gyr, mag and the Xsens
reference, sensor ``B`` with acc and gyr only, a 50 ms gap, NaN samples, an event and an attachment."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from helpers.estimators_data import xsens_trial
from toolkit.archive.writer import ArchiveWriter
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo, split_rows

T0 = 1_700_000_000_000_000_000
N = 1500  # 15 s of the 100 Hz trial


def build(path: Path) -> dict[str, np.ndarray]:
    """Sensor ``A`` (acc, gyr, mag + Xsens reference), sensor ``B`` (acc, gyr only), an event, an attachment."""
    d = xsens_trial()
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    t[800:] += 50_000_000  # a 50 ms gap: kept as a gap
    acc, gyr, mag, q_ref = d["acc"][:N].copy(), d["gyr"][:N], d["mag"][:N], d["q_ref"][:N]
    acc[300:305] = np.nan
    info = RecordingInfo(subject="s1", start_ns=int(t[0]), converter="test")
    sensors = [SensorInfo("A", nominal_rate_hz=100.0, channels=("acc", "gyr", "mag"),
                          orientation_sources=("reference",)),
               SensorInfo("B", nominal_rate_hz=100.0, channels=("acc", "gyr"))]
    with ArchiveWriter(path, info, sensors) as w:
        for sl in split_rows(N, t, 1.0):
            w.write(ImuBlock("A", t[sl], acc=acc[sl], gyr=gyr[sl], mag=mag[sl]))
            w.write(OrientationBlock("A", "reference", t[sl], q_ref[sl]))
            w.write(ImuBlock("B", t[sl], acc=acc[sl], gyr=gyr[sl]))
        w.write(EventBlock("labels", np.array([t[100]]), np.array([t[900]]), ["walk"]))
        w.attach("notes.txt", b"hello")
        w.add_channel_metadata({"topic": "/s1/A/orientation/reference", "source": "reference", "note": "xsens"})
    return {"t": t, "acc": acc, "gyr": gyr, "mag": mag, "q_ref": q_ref}
