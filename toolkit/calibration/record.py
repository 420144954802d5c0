"""Magnetometer calibrations in the archive: one record per sensor on ``/<subject>/<sensor>/calibration/mag``.

The record is a ``gyrofree.v2.MagCalibration`` protobuf message (``schemas/gyrofree/v2/calibration.proto``)
on a channel of its own, written by :meth:`toolkit.archive.writer.ArchiveWriter.write_message` and read back
with the official ``mcap`` reader (one message per sensor, so no block machinery).  It holds the
correction, its fit quality and what it was fitted on (:class:`toolkit.calibration.mag.MagCalibration`).

:func:`fit_sensors` fits the calibration of every sensor of an archive that carries acc and mag, streaming
each sensor's imu channel once.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import numpy as np
from google.protobuf.message import Message
from mcap.reader import make_reader

from toolkit.archive.codec.schemas import message_class
from toolkit.archive.reader import Archive
from toolkit.archive.topics import calibration_topic, imu_topic, parse_topic
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration.mag import MagCalibration, MagCalibrationFitter, MagCalibrationWarning

SCHEMA = "gyrofree.v2.MagCalibration"
"""The record's schema (full protobuf name)."""
_MESSAGE = message_class(SCHEMA)


def to_message(sensor: str, cal: MagCalibration, fitted_on: str) -> Message:
    """The record of ``cal`` (sensor ``sensor``, fitted on the imu topic ``fitted_on``)."""
    return _MESSAGE(
        sensor=sensor, offset=[float(v) for v in cal.offset], soft_iron=[float(v) for v in cal.soft_iron.ravel()],
        model=cal.model, norm_spread_before=cal.norm_spread_before, norm_spread_after=cal.norm_spread_after,
        dip_spread_before_deg=cal.dip_spread_before_deg, dip_spread_after_deg=cal.dip_spread_after_deg,
        dip_deg=cal.dip_deg, coverage=cal.coverage, spread_ratio=cal.spread_ratio, inlier_share=cal.inlier_share,
        samples=cal.samples, static_samples=cal.static_samples, cells=cal.cells, span_s=cal.span_s,
        start_ns=cal.start_ns or 0, end_ns=cal.end_ns or 0, fitted_on=fitted_on)


def from_message(msg: Message) -> MagCalibration:
    """The calibration a record holds."""
    if len(msg.offset) != 3 or len(msg.soft_iron) != 9:
        raise ValueError(f"calibration record of {msg.sensor!r}: expected 3 offsets and 9 soft-iron values, got "
                         f"{len(msg.offset)} and {len(msg.soft_iron)}")
    return MagCalibration(
        offset=np.array(msg.offset, dtype=np.float64),
        soft_iron=np.array(msg.soft_iron, dtype=np.float64).reshape(3, 3),
        model=msg.model, norm_spread_before=msg.norm_spread_before, norm_spread_after=msg.norm_spread_after,
        dip_spread_before_deg=msg.dip_spread_before_deg, dip_spread_after_deg=msg.dip_spread_after_deg,
        dip_deg=msg.dip_deg, coverage=msg.coverage, spread_ratio=msg.spread_ratio, inlier_share=msg.inlier_share,
        samples=int(msg.samples), static_samples=int(msg.static_samples), cells=int(msg.cells), span_s=msg.span_s,
        start_ns=int(msg.start_ns) or None, end_ns=int(msg.end_ns) or None)


def write_record(writer: ArchiveWriter, subject: str, sensor: str, cal: MagCalibration) -> str:
    """Write ``cal`` as the sensor's record; returns its topic.  Log time: the first sample fitted on."""
    topic = calibration_topic(subject, sensor)
    msg = to_message(sensor, cal, imu_topic(subject, sensor))
    writer.write_message(topic, msg, int(cal.start_ns or 0), sensor=sensor,
                         metadata={"gyrofree.kind": "calibration", "gyrofree.calibrates": "mag"})
    return topic


def read_records(paths: Iterable[str | object]) -> dict[str, MagCalibration]:
    """Every stored magnetometer calibration of the archive files ``paths``, by sensor (the last one of a
    sensor wins: a later file's record replaces an earlier one)."""
    out: dict[str, MagCalibration] = {}
    for path in paths:
        with open(path, "rb") as fh:  # type: ignore[arg-type]
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is None:
                continue
            topics = [ch.topic for ch in summary.channels.values()
                      if (p := parse_topic(ch.topic)) is not None and p.kind == "calibration" and p.source == "mag"]
            if not topics:
                continue
            for schema, _, message in reader.iter_messages(topics=topics):
                if schema is None or schema.name != SCHEMA:
                    continue
                msg = _MESSAGE.FromString(message.data)
                out[msg.sensor] = from_message(msg)
    return out


def fit_sensors(archive: Archive, sensors: Iterable[str]) -> tuple[dict[str, MagCalibration], list[str]]:
    """Fit the magnetometer calibration of each of ``sensors`` (those carrying mag) over the whole
    recording; returns the accepted calibrations by sensor and one line per sensor saying what happened
    (fitted with its quality, or why it was left uncalibrated)."""
    cals: dict[str, MagCalibration] = {}
    notes: list[str] = []
    for name in sensors:
        info = archive.sensor(name)
        fs = info.nominal_rate_hz or archive.sensor_stats.get(name, {}).get("observed_rate_hz") or 100.0
        fitter = MagCalibrationFitter(float(fs))
        for block in archive.iter_imu(name):
            if block.mag is not None:
                fitter.add(block.acc, block.mag, block.t_ns)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MagCalibrationWarning)  # the reason is reported in the note instead
            cal = fitter.finish()
        if cal is None:
            notes.append(f"{name}: mag left uncalibrated: {fitter.reason}")
        else:
            cals[name] = cal
            notes.append(f"{name}: mag calibration fitted ({describe(cal)})")
    return cals, notes


def describe(cal: MagCalibration) -> str:
    """One line: model, offset, and the norm and dip spreads before -> after."""
    off = ", ".join(f"{v:+.3f}" for v in cal.offset)
    return (f"{cal.model}, offset ({off}), norm spread {cal.norm_spread_before:.4f} -> {cal.norm_spread_after:.4f}, "
            f"dip spread {cal.dip_spread_before_deg:.2f} -> {cal.dip_spread_after_deg:.2f} deg, "
            f"coverage {cal.coverage:.0%}")
