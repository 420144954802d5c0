"""The in-memory recording model every converter yields and every stage consumes.

A :class:`Recording` is *description + a stream of blocks*: the description (recording and sensor
metadata) is small and known before the samples; the samples arrive as an iterator of :class:`ImuBlock`,
:class:`OrientationBlock` and :class:`EventBlock` objects, each holding about a second of one sensor's samples
as numpy columns.  Nothing in the model forces a whole recording into memory.

All arrays follow :mod:`toolkit.conventions`: ``t_ns`` int64 ns since the Unix epoch, acceleration m/s²
with gravity, angular rate rad/s, magnetic field normalised to ≈ 1, quaternions ``(w, x, y, z)`` sensor -> ENU
(y = magnetic north).  Missing samples are NaN rows; missing *time* (dropped packets) is simply absent.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass
class SourceFile:
    """An input file a recording was converted from."""

    name: str
    """File name only (no directory: paths may hold personal information)."""
    sha256: str
    size: int


@dataclass
class SensorInfo:
    """Description of one sensor of a recording.

    ``name`` is the sensor's name in topics (``/<subject>/<name>/imu``): a device id such as ``00B421AF``
    or a body placement such as ``RUA``; it must match ``[A-Za-z0-9_.-]+``.
    """

    name: str
    device_id: str = ""
    product: str = ""
    firmware: str = ""
    nominal_rate_hz: float | None = None
    placement: str = ""
    """Body segment the sensor is strapped to (``pelvis``, ``femur_r``, ``RUA``, ...), empty if unknown."""
    channels: tuple[str, ...] = ()
    """What the sensor carries: any of ``acc``, ``gyr``, ``mag``."""
    orientation_sources: tuple[str, ...] = ()
    """Orientation channels the converter supplies (``reference``, ...)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Format-specific facts (filter profile, option flags, packet gaps, heading detection, ...)."""


def sample_rate_hz(sensor: SensorInfo, stats: Mapping[str, Any] | None = None) -> float | None:
    """The sample rate (Hz) of ``sensor``: its nominal rate, else the rate the archive writer observed
    (``stats["observed_rate_hz"]``, the sensor's statistics record); None when neither is a positive number."""
    for rate in (sensor.nominal_rate_hz, (stats or {}).get("observed_rate_hz")):
        if rate is not None and np.isfinite(rate) and rate > 0:
            return float(rate)
    return None


@dataclass
class RecordingInfo:
    """Description of a whole recording (one session of one subject)."""

    subject: str = "subject"
    session: str = ""
    start_ns: int | None = None
    """Absolute start (ns since epoch) of the first sample."""
    clock_source: str = ""
    """Where absolute time came from: ``header``, ``file-name``, ``--start``, ``utc-columns``, ..."""
    frame: str = "ENU"
    """Global frame of the archive: always ``ENU`` (y = magnetic north) after conversion."""
    source_frame: dict[str, Any] = field(default_factory=dict)
    """What the source said about its frame and what was detected (``header``, ``detected``, ``assumed``)."""
    units: dict[str, str] = field(
        default_factory=lambda: {"acc": "m/s^2", "gyr": "rad/s", "mag": "normalised (|m| ~ 1)"}
    )
    converter: str = ""
    converter_version: str = ""
    sources: list[SourceFile] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class ImuBlock:
    """Consecutive samples of one sensor: ``t_ns`` (n,) and each present channel (n, 3) float64."""

    sensor: str
    t_ns: NDArray[np.int64]
    acc: NDArray[np.float64] | None = None
    gyr: NDArray[np.float64] | None = None
    mag: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass
class OrientationBlock:
    """Orientations of one sensor from one source: ``q`` (n, 4) ``(w, x, y, z)`` sensor -> ENU."""

    sensor: str
    source: str
    t_ns: NDArray[np.int64]
    q: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass
class EventBlock:
    """Labelled intervals on a named track (gaps, disturbances, activity labels, movement masks).

    ``track`` names the channel (``labels``, ``movement``); ``sensor`` is empty for recording-wide events.
    """

    track: str
    start_ns: NDArray[np.int64]
    end_ns: NDArray[np.int64]
    label: list[str]
    sensor: str = ""

    def __len__(self) -> int:
        return int(self.start_ns.shape[0])


Block = ImuBlock | OrientationBlock | EventBlock


@dataclass
class Recording:
    """A recording: its description and the stream of its blocks.

    ``blocks`` may be a one-shot iterator (a converter streaming a file): iterate it once.  Blocks of one
    sensor and channel come in time order; blocks of different sensors may interleave in any order.
    """

    info: RecordingInfo
    sensors: list[SensorInfo]
    blocks: Iterable[Block]
    attachments: list[tuple[str, bytes]] = field(default_factory=list)
    """Files to attach verbatim (``--attach-source``): (name, content)."""

    def sensor(self, name: str) -> SensorInfo:
        for s in self.sensors:
            if s.name == name:
                return s
        raise KeyError(name)

    def iter_blocks(self) -> Iterator[Block]:
        yield from self.blocks


def split_rows(n: int, t_ns: NDArray[np.int64], block_s: float = 1.0) -> list[slice]:
    """Cut ``n`` time-ordered samples into slices of about ``block_s`` seconds each (at least one sample)."""
    if n == 0:
        return []
    dt = np.diff(t_ns[:n])
    step = float(np.median(dt)) if dt.size else 1e9
    per = max(1, int(round(block_s * 1e9 / max(step, 1.0))))
    return [slice(i, min(i + per, n)) for i in range(0, n, per)]
