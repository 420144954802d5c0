"""MCAP metadata records of an archive and their mapping to the in-memory model.

Record names (values are strings; structured values are JSON):

* ``gyrofree.recording`` — one per file: :class:`~toolkit.model.RecordingInfo` plus ``archive_version``.
* ``gyrofree.sensor`` — one per sensor: :class:`~toolkit.model.SensorInfo` plus the statistics the writer
  measured (``samples``, ``first_ns``, ``last_ns``, ``observed_rate_hz``, ``gaps``, ``gap_total_s``).
* ``gyrofree.channel`` — one per derived channel (an estimate): ``topic``, ``source``, ``parameters``, ...
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import asdict, fields
from typing import Any

from toolkit.model import RecordingInfo, SensorInfo, SourceFile

ARCHIVE_VERSION = "1"
RECORDING = "gyrofree.recording"
SENSOR = "gyrofree.sensor"
CHANNEL = "gyrofree.channel"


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
