"""Writing gyrofree archives (MCAP, DESIGN §4).

:class:`ArchiveWriter` writes one file: protobuf block messages on ``/<subject>/<sensor>/imu``,
``…/orientation/<source>`` and event topics, decimated ``foxglove.FrameTransform`` previews of every
orientation channel, metadata records (recording, sensors with measured statistics, derived channels) and
optional attachments.  zstd chunks, message indexes, summary, statistics and CRCs are on.

The file is written as ``<name>.incomplete`` and renamed to its final name by :meth:`ArchiveWriter.close`;
each finished chunk is flushed to disk, so a killed run leaves a readable ``.incomplete`` file of every
chunk before the last.  An existing final file is never replaced unless ``force=True``.

:class:`SplitArchiveWriter` cuts a recording into one file per day or hour (``--split``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from mcap.writer import CompressionType, IndexType, Writer

from toolkit import __version__
from toolkit.archive import blocks as codec
from toolkit.archive import metadata as md
from toolkit.archive import topics
from toolkit.archive.schemas import TRANSFORM_SCHEMA, file_descriptor_set
from toolkit.errors import UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
INCOMPLETE_SUFFIX = ".incomplete"


def incomplete_path(path: Path) -> Path:
    """Where the file being written lives until it is complete."""
    return path.with_name(path.name + INCOMPLETE_SUFFIX)


def check_output(path: Path, force: bool) -> None:
    """Refuse an output that exists (without ``force``) or whose folder cannot be written."""
    if path.exists() and not force:
        raise UserError(f"{path}: exists; pass --force to replace it (nothing was written)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{path}: the folder {parent} is not writable")


class _SensorStats:
    """Per-sensor statistics measured while writing: samples, span, observed rate, gaps."""

    def __init__(self, nominal_rate_hz: float | None):
        self.nominal = nominal_rate_hz
        self.samples = 0
        self.first: int | None = None
        self.last: int | None = None
        self.gaps = 0
        self.gap_ns = 0
        self.dt_sum = 0
        self.dt_n = 0
        self.max_block_ns = 0

    def add(self, t: np.ndarray) -> None:
        if t.size == 0:
            return
        full = np.concatenate([[self.last], t]) if self.last is not None else t
        d = np.diff(full)
        if self.nominal:
            period = 1e9 / self.nominal
        elif self.dt_n:
            period = self.dt_sum / self.dt_n
        else:
            period = float(np.median(d)) if d.size else 0.0
        if d.size and period > 0:
            big = d > 1.5 * period
            self.gaps += int(np.count_nonzero(big))
            self.gap_ns += int(np.sum(d[big] - int(round(period))))
            normal = d[~big]
            self.dt_sum += int(normal.sum())
            self.dt_n += int(normal.size)
        self.first = int(t[0]) if self.first is None else self.first
        self.last = int(t[-1])
        self.samples += int(t.size)
        self.max_block_ns = max(self.max_block_ns, int(t[-1] - t[0]))

    def as_dict(self) -> dict[str, Any]:
        rate = 1e9 * self.dt_n / self.dt_sum if self.dt_sum > 0 else None
        return {
            "samples": self.samples,
            "first_ns": self.first,
            "last_ns": self.last,
            "observed_rate_hz": round(rate, 6) if rate else None,
            "gaps": self.gaps,
            "gap_total_s": round(self.gap_ns / 1e9, 9),
            "max_block_ns": self.max_block_ns,
        }


class ArchiveWriter:
    """Write one archive file.  Use as a context manager: an exception removes the partial file.

    Parameters
    ----------
    path:
        Final ``.mcap`` path.
    info, sensors:
        The recording's description (DESIGN §4 metadata).
    force:
        Replace an existing final file (only once the new one is complete).
    transform_rate_hz:
        Rate of the ``foxglove.FrameTransform`` previews of orientation channels (0 disables them).
    """

    def __init__(
        self,
        path: str | Path,
        info: RecordingInfo,
        sensors: list[SensorInfo],
        *,
        force: bool = False,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        transform_rate_hz: float = 10.0,
    ):
        self.path = Path(path)
        check_output(self.path, force)
        self.info = info
        self.sensors = {s.name: s for s in sensors}
        self.subject = topics.check_name(info.subject, "subject")
        for s in sensors:
            topics.check_name(s.name, "sensor")
        self.tmp = incomplete_path(self.path)
        self._f = open(self.tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        self._w = Writer(
            self._f,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._w.start(profile="", library=f"gyrofree {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._stats = {name: _SensorStats(s.nominal_rate_hz) for name, s in self.sensors.items()}
        self._channel_meta: list[dict[str, str]] = []
        self._tf_period = int(1e9 / transform_rate_hz) if transform_rate_hz > 0 else 0
        self._tf_next: dict[tuple[str, str], int] = {}
        self._layout: dict[str, int] = {}
        self._src_layout: dict[str, int] = {}
        self._flushed_at = 0
        self._closed = False

    # -- context manager ---------------------------------------------------------------------------------
    def __enter__(self) -> ArchiveWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    # -- registration --------------------------------------------------------------------------------------
    def _schema(self, name: str) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._w.register_schema(name, "protobuf", file_descriptor_set(name))
        return self._schemas[name]

    def _channel(self, topic: str, schema: str, meta: dict[str, str]) -> int:
        if topic not in self._channels:
            cid = self._w.register_channel(topic, "protobuf", self._schema(schema), meta)
            self._channels[topic] = cid
            self._seq[cid] = 0
        return self._channels[topic]

    def _emit(self, cid: int, t_ns: int, data: bytes) -> None:
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        pos = self._f.tell()
        if pos != self._flushed_at:  # a chunk was written: make it durable
            self._f.flush()
            os.fsync(self._f.fileno())
            self._flushed_at = pos

    def _sensor(self, name: str) -> SensorInfo:
        if name not in self.sensors:
            raise ValueError(f"block for sensor {name!r}, which the recording does not describe")
        return self.sensors[name]

    # -- writing -------------------------------------------------------------------------------------------
    def write(self, block: Block) -> None:
        """Write one block (any :data:`~toolkit.model.Block`); empty blocks are skipped."""
        if len(block) == 0:
            return
        if isinstance(block, ImuBlock):
            self._write_imu(block)
        elif isinstance(block, OrientationBlock):
            self._write_orientation(block)
        elif isinstance(block, EventBlock):
            self._write_events(block)
        else:
            raise TypeError(f"not a block: {type(block).__name__}")

    def write_all(self, blocks: Iterable[Block]) -> None:
        for b in blocks:
            self.write(b)

    def _write_imu(self, b: ImuBlock) -> None:
        self._sensor(b.sensor)
        t = np.asarray(b.t_ns, dtype=np.int64)
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError(f"sensor {b.sensor}: sample times must increase strictly within a block")
        self._stats[b.sensor].add(t)
        topic = topics.imu_topic(self.subject, b.sensor)
        cid = self._channel(topic, codec.IMU_SCHEMA, {"sensor": b.sensor, "kind": "imu"})
        self._emit(cid, int(t[0]), codec.encode_imu(b))

    def _write_orientation(self, b: OrientationBlock) -> None:
        self._sensor(b.sensor)
        topics.check_name(b.source, "orientation source")
        t = np.asarray(b.t_ns, dtype=np.int64)
        topic = topics.orientation_topic(self.subject, b.sensor, b.source)
        cid = self._channel(topic, codec.ORIENTATION_SCHEMA, {"sensor": b.sensor, "kind": "orientation",
                                                               "source": b.source})
        self._emit(cid, int(t[0]), codec.encode_orientation(b))
        if self._tf_period:
            self._write_transforms(b, t)

    def _write_transforms(self, b: OrientationBlock, t: np.ndarray) -> None:
        key = (b.sensor, b.source)
        nxt = self._tf_next.get(key, int(t[0]))
        ix = self._layout.setdefault(b.sensor, len(self._layout))
        iy = self._src_layout.setdefault(b.source, len(self._src_layout))
        topic = topics.transform_topic(self.subject, b.sensor, b.source)
        cid = None
        finite = np.all(np.isfinite(b.q), axis=1)
        for i in range(t.size):
            if t[i] < nxt:
                continue
            if not finite[i]:
                continue
            nxt = int(t[i]) + self._tf_period
            if cid is None:
                cid = self._channel(topic, TRANSFORM_SCHEMA,
                                    {"sensor": b.sensor, "kind": "transform", "source": b.source})
            msg = FrameTransform()
            msg.timestamp.FromNanoseconds(int(t[i]))
            msg.parent_frame_id = "world"
            msg.child_frame_id = f"{self.subject}/{b.sensor}/{b.source}"
            msg.translation.x = 0.5 * ix
            msg.translation.y = 0.5 * iy
            w, x, y, z = b.q[i]
            msg.rotation.w, msg.rotation.x, msg.rotation.y, msg.rotation.z = float(w), float(x), float(y), float(z)
            self._emit(cid, int(t[i]), msg.SerializeToString(deterministic=True))
        self._tf_next[key] = nxt

    def _write_events(self, b: EventBlock) -> None:
        topics.check_name(b.track, "event track")
        topic = topics.events_topic(self.subject, b.track, b.sensor)
        cid = self._channel(topic, codec.EVENT_SCHEMA, {"sensor": b.sensor, "kind": "events", "track": b.track})
        self._emit(cid, int(np.min(b.start_ns)), codec.encode_events(b))

    def add_channel_metadata(self, record: dict[str, Any]) -> None:
        """Describe a derived channel (estimator name, parameters, inputs): a ``gyrofree.channel`` record."""
        self._channel_meta.append({k: md._enc(v) for k, v in record.items()})

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Attach a file verbatim (``--attach-source``); times are the recording's start, not the clock."""
        t = int(self.info.start_ns or 0)
        self._w.add_attachment(create_time=t, log_time=t, name=name, media_type=media_type, data=data)

    def sensor_stats(self) -> dict[str, dict[str, Any]]:
        return {name: st.as_dict() for name, st in self._stats.items()}

    # -- finishing -----------------------------------------------------------------------------------------
    def close(self) -> Path:
        """Write metadata and the summary, make the file durable and give it its final name."""
        if self._closed:
            return self.path
        self._w.add_metadata(md.RECORDING, md.recording_record(self.info))
        for name, s in self.sensors.items():
            self._w.add_metadata(md.SENSOR, md.sensor_record(s, self._stats[name].as_dict()))
        for rec in self._channel_meta:
            self._w.add_metadata(md.CHANNEL, rec)
        self._w.finish()
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        os.replace(self.tmp, self.path)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the partial file; nothing at the final path is touched."""
        if self._closed:
            return
        self._closed = True
        try:
            self._f.close()
        finally:
            self.tmp.unlink(missing_ok=True)


SPLITS = ("none", "day", "hour")


def split_name(path: Path, period_start_ns: int, split: str) -> Path:
    """``OUT.mcap`` -> ``OUT.20240131.mcap`` (day) or ``OUT.20240131T05.mcap`` (hour), in UTC."""
    iso = md.iso_from_ns(period_start_ns)
    tag = iso[0:4] + iso[5:7] + iso[8:10]
    if split == "hour":
        tag += "T" + iso[11:13]
    return path.with_name(f"{path.stem}.{tag}{path.suffix}")


class SplitArchiveWriter:
    """Write a recording as one archive per UTC day or hour; blocks that straddle a boundary are cut there,
    so the files together hold every sample exactly once.  With ``split='none'`` it is one plain file."""

    def __init__(self, path: str | Path, info: RecordingInfo, sensors: list[SensorInfo], *, split: str = "none",
                 force: bool = False, **kw: Any):
        if split not in SPLITS:
            raise UserError(f"--split must be one of {', '.join(SPLITS)}, not {split!r}")
        self.path = Path(path)
        self.info, self.sensors, self.split, self.force, self.kw = info, sensors, split, force, kw
        self.period_ns = {"day": 86_400 * 10**9, "hour": 3_600 * 10**9}.get(split, 0)
        self._writers: dict[int, ArchiveWriter] = {}
        self._channel_meta: list[dict[str, Any]] = []
        self._attachments: list[tuple[str, bytes, str]] = []
        self.paths: list[Path] = []
        check_output(self.path, force=force or split != "none")

    def __enter__(self) -> SplitArchiveWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _writer(self, key: int) -> ArchiveWriter:
        if key not in self._writers:
            path = self.path if self.split == "none" else split_name(self.path, key, self.split)
            self._writers[key] = ArchiveWriter(path, self.info, self.sensors, force=self.force, **self.kw)
            for rec in self._channel_meta:
                self._writers[key].add_channel_metadata(rec)
            for a in self._attachments:
                self._writers[key].attach(*a)
        return self._writers[key]

    def write(self, block: Block) -> None:
        if len(block) == 0:
            return
        if not self.period_ns:
            self._writer(0).write(block)
            return
        if isinstance(block, EventBlock):
            key = int(np.min(block.start_ns)) // self.period_ns * self.period_ns
            self._writer(key).write(block)
            return
        t = block.t_ns
        keys = t // self.period_ns
        cuts = np.flatnonzero(np.diff(keys)) + 1
        for piece in np.split(np.arange(t.size), cuts):
            sl = slice(int(piece[0]), int(piece[-1]) + 1)
            self._writer(int(keys[sl.start]) * self.period_ns).write(_slice_block(block, sl))

    def write_all(self, blocks: Iterable[Block]) -> None:
        for b in blocks:
            self.write(b)

    def add_channel_metadata(self, record: dict[str, Any]) -> None:
        self._channel_meta.append(record)
        for w in self._writers.values():
            w.add_channel_metadata(record)

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        self._attachments.append((name, data, media_type))
        for w in self._writers.values():
            w.attach(name, data, media_type)

    def close(self) -> list[Path]:
        if not self._writers:
            self._writer(0 if not self.period_ns else (self.info.start_ns or 0) // self.period_ns * self.period_ns)
        self.paths = [w.close() for _, w in sorted(self._writers.items())]
        return self.paths

    def abort(self) -> None:
        for w in self._writers.values():
            w.abort()


def _slice_block(block: Block, sl: slice) -> Block:
    if isinstance(block, ImuBlock):
        return ImuBlock(block.sensor, block.t_ns[sl],
                        *(None if a is None else a[sl] for a in (block.acc, block.gyr, block.mag)))
    if isinstance(block, OrientationBlock):
        return OrientationBlock(block.sensor, block.source, block.t_ns[sl], block.q[sl])
    raise TypeError(type(block).__name__)
