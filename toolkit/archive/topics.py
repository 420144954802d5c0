"""Topic names of the archive (docs/design.md §4) and their parsing."""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_name(name: str, what: str) -> str:
    """A subject, sensor or source name must be one topic segment: ``[A-Za-z0-9_.-]+``."""
    if not _NAME.match(name):
        raise ValueError(f"{what} name {name!r} must match [A-Za-z0-9_.-]+ (it becomes a topic segment)")
    return name


def sanitize_name(name: str) -> str:
    """Turn free text (a subject's label, a segment name) into a valid topic segment."""
    s = re.sub(r"[^A-Za-z0-9_.\-]+", "_", name.strip()).strip("_")
    return s or "unnamed"


def imu_topic(subject: str, sensor: str) -> str:
    return f"/{subject}/{sensor}/imu"


def orientation_topic(subject: str, sensor: str, source: str) -> str:
    return f"/{subject}/{sensor}/orientation/{source}"


def transform_topic(subject: str, sensor: str, source: str) -> str:
    """Decimated ``foxglove.FrameTransform`` preview of ``orientation/<source>``."""
    return f"/{subject}/{sensor}/transform/{source}"


def calibration_topic(subject: str, sensor: str, what: str = "mag") -> str:
    """A sensor's calibration record (``what`` = ``mag``: :mod:`toolkit.calibration.record`)."""
    return f"/{subject}/{sensor}/calibration/{what}"


def events_topic(subject: str, track: str, sensor: str = "") -> str:
    return f"/{subject}/{sensor}/events/{track}" if sensor else f"/{subject}/events/{track}"


@dataclass(frozen=True)
class TopicParts:
    subject: str
    sensor: str
    kind: str
    """``imu``, ``orientation``, ``transform``, ``events`` or ``calibration``."""
    source: str = ""
    """Orientation source, the event track, or what is calibrated (``mag``)."""


def parse_topic(topic: str) -> TopicParts | None:
    parts = topic.strip("/").split("/")
    if len(parts) == 3 and parts[2] == "imu":
        return TopicParts(parts[0], parts[1], "imu")
    if len(parts) == 4 and parts[2] in ("orientation", "transform", "events", "calibration"):
        return TopicParts(parts[0], parts[1], parts[2], parts[3])
    if len(parts) == 3 and parts[1] == "events":
        return TopicParts(parts[0], "", "events", parts[2])
    return None
