"""Magnetometer calibrations in the archive: one record per sensor on ``/<subject>/<sensor>/calibration/mag``.

The record is a ``gyrofree.v2.MagCalibration`` protobuf message (``schemas/gyrofree/v2/calibration.proto``)
on a channel of its own, written by :meth:`toolkit.archive.writer.ArchiveWriter.write_message` and read back
with the official ``mcap`` reader (one message per sensor, so no block machinery).  It holds the
correction, its fit quality and what it was fitted on (:class:`toolkit.calibration.mag.MagCalibration`);
a calibration whose distortion changed during the recording lists its stretches instead
(``segments``, :class:`toolkit.calibration.segments.SegmentedMagCalibration`).  A one-stretch calibration is
written exactly as before stretches existed, and such (old) records read back as one stretch.

:func:`fit_sensors` fits the calibration of every sensor of an archive that carries acc and mag, streaming
each sensor's imu channel twice (change points, then one fit per stretch).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator

import numpy as np
from google.protobuf.message import Message
from mcap.reader import make_reader
from numpy.typing import NDArray

from toolkit.archive.codec.schemas import message_class
from toolkit.archive.reader import Archive
from toolkit.archive.topics import calibration_topic, imu_topic, parse_topic
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration.latency import MagDelay, describe_rotation
from toolkit.calibration.mag import MagCalibration, MagCalibrationWarning
from toolkit.calibration.segments import (
    ChangePoint,
    MagCalibrationSegment,
    SegmentedMagCalibration,
    fit_streamed,
    with_delay,
)

SCHEMA = "gyrofree.v2.MagCalibration"
"""The record's schema (full protobuf name)."""
_MESSAGE = message_class(SCHEMA)
_SEGMENT = message_class("gyrofree.v2.MagCalibrationSegment")


def to_message(sensor: str, cal: MagCalibration, fitted_on: str) -> Message:
    """The record of ``cal`` (sensor ``sensor``, fitted on the imu topic ``fitted_on``)."""
    return _MESSAGE(
        sensor=sensor, offset=[float(v) for v in cal.offset], soft_iron=[float(v) for v in cal.soft_iron.ravel()],
        model=cal.model, norm_spread_before=cal.norm_spread_before, norm_spread_after=cal.norm_spread_after,
        dip_spread_before_deg=cal.dip_spread_before_deg, dip_spread_after_deg=cal.dip_spread_after_deg,
        dip_deg=cal.dip_deg, coverage=cal.coverage, spread_ratio=cal.spread_ratio, inlier_share=cal.inlier_share,
        samples=cal.samples, static_samples=cal.static_samples, cells=cal.cells, span_s=cal.span_s,
        start_ns=cal.start_ns or 0, end_ns=cal.end_ns or 0, fitted_on=fitted_on)


def to_record(sensor: str, cal: SegmentedMagCalibration, fitted_on: str) -> Message:
    """The record of a (segmented) calibration: one stretch without time bounds is written as a plain
    :func:`to_message` record; several stretches go to ``segments`` with the top-level correction empty.
    A magnetometer delay that is corrected goes to the top level (``mag_delay_s``); none leaves those fields
    unset.  The misalignment's estimate and standard errors go there when it was estimated
    (``mag_rotation_estimate``, ``mag_rotation_se``), the rotation corrected only when one is
    (``mag_rotation``).  A record without either is byte for byte what it was before they existed."""
    msg = _record(sensor, cal, fitted_on)
    d = cal.delay
    if d is not None and d.delay_s:
        msg.mag_delay_s, msg.mag_delay_se_s, msg.mag_delay_estimate_s = d.delay_s, d.se_s, d.estimate_s
    if d is not None and np.all(np.isfinite(d.rotation_estimate_rad)):
        msg.mag_rotation_estimate.extend(d.rotation_estimate_rad)
        msg.mag_rotation_se.extend(d.rotation_se_rad)
    if d is not None and d.rotated:
        msg.mag_rotation.extend(d.rotation_rad)
    return msg


def _record(sensor: str, cal: SegmentedMagCalibration, fitted_on: str) -> Message:
    if len(cal.segments) == 1 and cal.segments[0].calibration is not None:
        return to_message(sensor, cal.segments[0].calibration, fitted_on)
    steps = {c.t_ns: c.step for c in cal.change_points}
    segs = []
    for seg in cal.segments:
        m = _SEGMENT(start_ns=seg.start_ns or 0, end_ns=seg.end_ns or 0,
                                                  reason=seg.reason, step=steps.get(seg.start_ns or 0, 0.0))
        if seg.calibration is not None:
            m.calibration.CopyFrom(to_message(sensor, seg.calibration, fitted_on))
        segs.append(m)
    fitted = [s.calibration for s in cal.segments if s.calibration is not None]
    return _MESSAGE(
        sensor=sensor, model="segmented", fitted_on=fitted_on, segments=segs, start_ns=cal.first_ns or 0,
        end_ns=cal.last_ns or 0, span_s=((cal.last_ns - cal.first_ns) / 1e9 if cal.first_ns and cal.last_ns else 0.0),
        samples=sum(c.samples for c in fitted), static_samples=sum(c.static_samples for c in fitted),
        cells=sum(c.cells for c in fitted))


def from_record(msg: Message) -> SegmentedMagCalibration:
    """The (segmented) calibration a record holds; a record without ``segments`` is one stretch, one without
    ``mag_delay_s`` corrects no delay, one without ``mag_rotation`` no misalignment (every record from before
    they existed reads so)."""
    nan = float("nan")

    def three(values: Iterable[float], default: float) -> tuple[float, float, float]:
        v = [float(x) for x in values]
        return (v[0], v[1], v[2]) if len(v) == 3 else (default, default, default)

    rot, se, est = three(msg.mag_rotation, 0.0), three(msg.mag_rotation_se, nan), three(msg.mag_rotation_estimate, nan)
    known = bool(np.all(np.isfinite(est)))
    delay = None
    if msg.mag_delay_s or any(rot) or known:
        on = bool(msg.mag_delay_s)
        why = "" if any(rot) or not known else f"{describe_rotation(est, se)}; not corrected"
        delay = MagDelay(msg.mag_delay_s, msg.mag_delay_se_s if on else nan, msg.mag_delay_estimate_s if on else nan,
                         nan, "" if on else "mag delay: not corrected", rot, se, est if known else rot, why)
    if not msg.segments:
        return with_delay(SegmentedMagCalibration.single(from_message(msg)), delay)
    segs, cps = [], []
    for k, m in enumerate(msg.segments):
        cal = from_message(m.calibration) if m.HasField("calibration") else None
        segs.append(MagCalibrationSegment(int(m.start_ns) or None, int(m.end_ns) or None, cal, m.reason))
        if k:
            cps.append(ChangePoint(int(m.start_ns), float(m.step)))
    return SegmentedMagCalibration(tuple(segs), tuple(cps), int(msg.start_ns) or None, int(msg.end_ns) or None,
                                   delay)


def from_message(msg: Message) -> MagCalibration:
    """The calibration a one-stretch record (or a stretch of a segmented one) holds."""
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


def write_record(writer: ArchiveWriter, subject: str, sensor: str,
                 cal: MagCalibration | SegmentedMagCalibration) -> str:
    """Write ``cal`` as the sensor's record; returns its topic.  Log time: the first sample fitted on."""
    topic = calibration_topic(subject, sensor)
    seg = cal if isinstance(cal, SegmentedMagCalibration) else SegmentedMagCalibration.single(cal)
    msg = to_record(sensor, seg, imu_topic(subject, sensor))
    first = next((s.calibration.start_ns for s in seg.segments if s.calibration is not None), None)
    writer.write_message(topic, msg, int(first or 0), sensor=sensor,
                         metadata={"gyrofree.kind": "calibration", "gyrofree.calibrates": "mag"})
    return topic


def read_records(paths: Iterable[str | object]) -> dict[str, SegmentedMagCalibration]:
    """Every stored magnetometer calibration of the archive files ``paths``, by sensor (the last one of a
    sensor wins: a later file's record replaces an earlier one); an old, whole-recording record is one
    stretch."""
    out: dict[str, SegmentedMagCalibration] = {}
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
                out[msg.sensor] = from_record(msg)
    return out


def fit_sensors(archive: Archive, sensors: Iterable[str]) -> tuple[dict[str, SegmentedMagCalibration], list[str]]:
    """Fit the magnetometer calibration of each of ``sensors`` (those carrying mag): change points over the
    recording, then one fit per stretch, then the magnetometer's delay (:func:`~toolkit.calibration.segments.
    fit_streamed`: a sensor without a change point is read once for the fit, plus once for the delay).
    Returns the calibrations with at least one calibrated stretch, by sensor, and one line per sensor saying
    what happened (each stretch fitted with its quality, or why it was left uncalibrated)."""
    cals: dict[str, SegmentedMagCalibration] = {}
    notes: list[str] = []
    for name in sensors:
        info = archive.sensor(name)
        fs = info.nominal_rate_hz or archive.sensor_stats.get(name, {}).get("observed_rate_hz") or 100.0

        def blocks(name: str = name) -> Iterator[tuple[NDArray[np.float64] | None, NDArray[np.float64],
                                                       NDArray[np.int64]]]:
            return ((b.acc, b.mag, b.t_ns) for b in archive.iter_imu(name) if b.mag is not None)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MagCalibrationWarning)  # the reason is reported in the note instead
            cal = fit_streamed(blocks, float(fs))
        if cal.calibrated:
            cals[name] = cal
        if len(cal.segments) > 1:
            notes.append(f"{name}: {describe(cal)}")
        elif cal.calibrated:
            notes.append(f"{name}: mag calibration fitted ({describe(cal)})")
        else:
            notes.append(f"{name}: mag left uncalibrated: {cal.segments[0].reason}")
    return cals, notes


def describe(cal: MagCalibration | SegmentedMagCalibration) -> str:
    """One line: per stretch, its time range and either model, offset and the norm and dip spreads before ->
    after, or why it was left uncalibrated; then the magnetometer delay."""
    if isinstance(cal, MagCalibration):
        return describe_fit(cal)
    return _describe_stretches(cal) + describe_delay(cal.delay)


def describe_delay(delay: MagDelay | None) -> str:
    """``; mag delay ...; mag alignment ...`` for the note ('' when neither was estimated)."""
    if delay is None:
        return ""
    out = (f"; mag delay {delay.delay_s * 1e3:.1f} ms (± {delay.se_s * 1e3:.1f}) corrected" if delay.delay_s
           else "; " + delay.reason)
    if delay.rotated:
        return out + f"; {describe_rotation(delay.rotation_rad, delay.rotation_se_rad)}, corrected"
    return out + ("; " + delay.rotation_reason if delay.rotation_reason else "")


def _describe_stretches(cal: SegmentedMagCalibration) -> str:
    if len(cal.segments) == 1:
        s = cal.segments[0]
        return describe_fit(s.calibration) if s.calibration is not None else f"uncalibrated: {s.reason}"
    t0 = cal.first_ns
    parts = []
    for k, s in enumerate(cal.segments):
        span = _span(s.start_ns, s.end_ns, t0)
        parts.append(f"[{k + 1}] {span}: " + (describe_fit(s.calibration) if s.calibration is not None
                                              else "uncalibrated (" + s.reason.split(": ", 1)[-1] + ")"))
    steps = ", ".join(f"{c.step:.3f}" for c in cal.change_points)
    return (f"mag calibration in {len(cal.segments)} stretches (the distortion changed {len(cal.change_points)} "
            f"times, norm steps {steps}): " + "; ".join(parts))


def _span(start: int | None, end: int | None, t0: int | None) -> str:
    def at(t: int | None, edge: str) -> str:
        if t is None:
            return edge
        return f"{(t - t0) / 1e9:.1f} s" if t0 is not None else f"{t} ns"
    return f"{at(start, 'start')} - {at(end, 'end')}"


def describe_fit(cal: MagCalibration) -> str:
    """One line: model, offset, and the norm and dip spreads before -> after."""
    off = ", ".join(f"{v:+.3f}" for v in cal.offset)
    return (f"{cal.model}, offset ({off}), norm spread {cal.norm_spread_before:.4f} -> {cal.norm_spread_after:.4f}, "
            f"dip spread {cal.dip_spread_before_deg:.2f} -> {cal.dip_spread_after_deg:.2f} deg, "
            f"coverage {cal.coverage:.0%}")
