"""MCAP metadata records of an archive and their mapping to the in-memory model.

Record names (values are strings; structured values are JSON):

* ``gyrofree.recording`` — one per file: :class:`~toolkit.model.RecordingInfo` plus ``archive_version``.
* ``gyrofree.sensor/<name>`` — one per sensor: :class:`~toolkit.model.SensorInfo` plus the statistics the
  writer measured (``samples``, ``first_ns``, ``last_ns``, ``observed_rate_hz``, ``gaps``, ...).
* ``gyrofree.channel/<topic>`` — one per derived channel (an estimate): ``topic``, ``source``, ``parameters``.

Archive v1 named the last two ``gyrofree.sensor`` and ``gyrofree.channel`` (Rerun's MCAP loader collapses
records that share a name, hence the suffixes since v2).  Since v2 every record carries ``checksum``, a
CRC-32 of its other keys and values (:func:`checksum`): MCAP metadata records have no CRC of their own, and
every open checks it (:func:`check_record`), so a flipped bit in a rate or a start time is an error naming
the record instead of a silently different recording.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import zlib
from dataclasses import asdict, fields
from typing import Any

from toolkit.errors import UserError
from toolkit.model import RecordingInfo, SensorInfo, SourceFile

ARCHIVE_VERSION = "2"
RECORDING = "gyrofree.recording"
SENSOR = "gyrofree.sensor"
CHANNEL = "gyrofree.channel"
CHECKSUM = "checksum"


class MetadataDamaged(UserError):
    """A metadata record whose checksum does not match its contents (or that lost its checksum)."""


def record_name(kind: str, key: str) -> str:
    """The unique name of a sensor or channel record: ``gyrofree.sensor/<sensor>``, ``gyrofree.channel/<topic>``."""
    return f"{kind}/{key}"


def is_record(name: str, kind: str) -> bool:
    """Whether a metadata record's name is of ``kind`` (v2 ``kind/<key>`` or v1 plain ``kind``)."""
    return name == kind or name.startswith(kind + "/")


def checksum(name: str, record: dict[str, str]) -> str:
    """CRC-32 (hex) of a record's name, keys and values (all but ``checksum``), in key order."""
    body = json.dumps([name, sorted((k, v) for k, v in record.items() if k != CHECKSUM)], separators=(",", ":"),
                      ensure_ascii=False)
    return f"crc32:{zlib.crc32(body.encode('utf-8')):08x}"


def signed(name: str, record: dict[str, str]) -> dict[str, str]:
    """The record with its ``checksum``."""
    out = {k: v for k, v in record.items() if k != CHECKSUM}
    out[CHECKSUM] = checksum(name, out)
    return out


def record_intact(name: str, record: dict[str, str], version: str) -> bool:
    """Whether a record passes :func:`check_record` (without raising)."""
    try:
        check_record("", name, record, version)
    except MetadataDamaged:
        return False
    return True


def check_record(where: object, name: str, record: dict[str, str], version: str) -> None:
    """Raise :class:`MetadataDamaged` (naming ``where`` and the record) when a record of an archive of
    ``version`` ≥ 2 has no checksum or one that does not match; v1 records carry none."""
    if version.isdigit() and int(version) < 2:
        return
    stored = record.get(CHECKSUM)
    if stored is None:
        raise MetadataDamaged(f"{where}: metadata record {name!r} has no checksum (damaged, or written by "
                              "another tool); `gyrofree doctor` reports what the file holds")
    if stored != checksum(name, record):
        raise MetadataDamaged(f"{where}: metadata record {name!r} is damaged (its checksum does not match its "
                              "contents); `gyrofree doctor` reports what the file holds")


def check_archive_version(version: str) -> str:
    """'' when this gyrofree reads archives of ``version``, else why not (a newer or unknown format)."""
    if version == "":
        return f"{RECORDING} has no archive_version; expected {ARCHIVE_VERSION}"
    if not version.isdigit():
        return f"archive_version {version!r} is not a version gyrofree knows (expected {ARCHIVE_VERSION})"
    if int(version) > int(ARCHIVE_VERSION):
        return (f"written in archive format {version} by a newer gyrofree; this gyrofree reads format "
                f"{ARCHIVE_VERSION} and older: upgrade gyrofree to read it")
    return ""


def iso_from_ns(t_ns: int | None) -> str:
    """ISO 8601 UTC with ns precision (``2021-08-20T12:21:13.835000000Z``), '' for None."""
    if t_ns is None:
        return ""
    s, ns = divmod(int(t_ns), 1_000_000_000)
    base = _dt.datetime.fromtimestamp(s, tz=_dt.UTC).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{base}.{ns:09d}Z"


def _finite(value: Any) -> Any:
    """Standard JSON has no NaN or infinity: they are written as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def enc(value: Any) -> str:
    """A metadata value as a string: strings as they are, anything else compact JSON."""
    return _enc(value)


def dec(value: str) -> Any:
    """A metadata value back: JSON where it parses, else the string."""
    return _dec(value, None)


def _enc(value: Any) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(_finite(value), sort_keys=True, separators=(",", ":"), default=str, allow_nan=False)


def recording_record(info: RecordingInfo) -> dict[str, str]:
    d = asdict(info)
    out = {k: _enc(v) for k, v in d.items() if v is not None}
    out["start_time"] = iso_from_ns(info.start_ns)
    out["archive_version"] = ARCHIVE_VERSION
    return out


def sensor_record(sensor: SensorInfo, stats: dict[str, Any] | None = None) -> dict[str, str]:
    d = asdict(sensor)
    out = {k: _enc(v) for k, v in d.items() if v is not None}
    for k, v in (stats or {}).items():
        out[f"stats.{k}"] = _enc(v)
    return out


def _dec(value: str, kind: type | None) -> Any:
    if kind is str:
        return value
    try:
        return json.loads(value)
    except (ValueError, TypeError):
        return value


def recording_from_record(rec: dict[str, str]) -> RecordingInfo:
    kw: dict[str, Any] = {}
    for f in fields(RecordingInfo):
        if f.name not in rec:
            continue
        v = rec[f.name]
        if f.name == "start_ns":
            kw[f.name] = int(v)
        elif f.name == "sources":
            kw[f.name] = [SourceFile(**s) for s in json.loads(v)]
        elif f.type in ("str", str):
            kw[f.name] = v
        else:
            kw[f.name] = _dec(v, None)
    return RecordingInfo(**kw)


def sensor_from_record(rec: dict[str, str]) -> tuple[SensorInfo, dict[str, Any]]:
    kw: dict[str, Any] = {}
    for f in fields(SensorInfo):
        if f.name not in rec:
            continue
        v = rec[f.name]
        if f.type in ("str", str):
            kw[f.name] = v
        elif f.name in ("channels", "orientation_sources"):
            kw[f.name] = tuple(json.loads(v))
        else:
            kw[f.name] = _dec(v, None)
    stats = {k[6:]: _dec(v, None) for k, v in rec.items() if k.startswith("stats.")}
    return SensorInfo(**kw), stats


def archive_records(info: RecordingInfo, sensors: list[tuple[SensorInfo, dict[str, Any]]],
                    channels: list[dict[str, str]]) -> list[tuple[str, dict[str, str]]]:
    """Every metadata record of one archive file, named and signed: the recording, each sensor with its
    statistics, each derived channel's description (already string-valued)."""
    out = [(RECORDING, recording_record(info))]
    out += [(record_name(SENSOR, s.name), sensor_record(s, stats)) for s, stats in sensors]
    out += [(record_name(CHANNEL, rec.get("topic", str(k))), dict(rec)) for k, rec in enumerate(channels)]
    return [(name, signed(name, rec)) for name, rec in out]
