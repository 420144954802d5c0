"""Writing gyrofree archives (MCAP, docs/design.md §4).

:class:`ArchiveWriter` writes one file: protobuf block messages on ``/<subject>/<sensor>/imu``,
``…/orientation/<source>`` and event topics, decimated ``foxglove.FrameTransform`` previews of every
orientation channel, metadata records (recording, sensors with measured statistics, derived channels) and
optional attachments.  zstd chunks, message indexes, summary, statistics and CRCs are on.

The file is written as ``<name>.incomplete`` and renamed to its final name by :meth:`ArchiveWriter.close`;
each finished chunk is flushed to disk, so a killed run leaves a readable ``.incomplete`` file of every
chunk before the last.  The checks and the temporary file are :mod:`toolkit.safe_output`'s: an existing
final file is never replaced unless ``force=True``, a crash leftover or an input never.

:class:`SplitArchiveWriter` cuts a recording into one file per day or hour (``--split``).
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Self

import numpy as np
from google.protobuf.message import Message

from toolkit import __version__
from toolkit.archive import metadata as md
from toolkit.archive import topics
from toolkit.archive.codec import blocks as codec
from toolkit.archive.codec import blocks_v1, blocks_v2, wire
from toolkit.archive.codec.schemas import TRANSFORM_SCHEMA, descriptor_set_of, file_descriptor_set
from toolkit.archive.codec.transforms import channel_prefix, encode_previews
from toolkit.archive.container.mcap_writer import McapWriter
from toolkit.archive.container.records import MESSAGE_HEAD, RECORD_PREFIX, frame_messages
from toolkit.archive.quantum import Quantum
from toolkit.archive.stats import SensorStats
from toolkit.errors import InputFormatError, ParameterError, UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo
from toolkit.safe_output import INCOMPLETE_SUFFIX, Outputs, check_folder, check_output, incomplete_path
from toolkit.thread_pool import available_cores

__all__ = ["INCOMPLETE_SUFFIX", "ArchiveWriter", "SplitArchiveWriter", "check_output", "incomplete_path"]

DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
MESSAGE_S = 1.0
"""Target span of one block message in seconds (docs/design.md §4: about one second of samples per message)."""
BATCH_SAMPLES = 16384
"""Samples encoded per kernel call: bounds the memory of one call for arbitrarily long blocks."""
TRANSFORM_RATE_HZ = 5.0
"""Rate of the ``foxglove.FrameTransform`` previews: a preview costs a message record and an index entry
(~45 bytes after compression), so at 10 Hz the previews of a 50 Hz recording cost a third of its samples."""
FSYNC_EVERY_S = 5.0
"""Chunks are flushed to the OS as soon as they are written (a killed process loses only the chunk being
built) and fsynced at most this often (a power cut loses at most this many seconds of chunks)."""


class _AllOrNothing:
    """A writer whose files appear complete or not at all.  As a context manager it closes them when the
    block ends normally and aborts (removes the partial files) when it raises."""

    def close(self) -> Path | list[Path]:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class ArchiveWriter(_AllOrNothing):
    """Write one archive file.  Use as a context manager: an exception removes the partial file.

    Parameters
    ----------
    path:
        Final ``.mcap`` path.
    info, sensors:
        The recording's description (docs/design.md §4 metadata).
    force:
        Replace an existing final file (only once the new one is complete).
    transform_rate_hz:
        Rate of the ``foxglove.FrameTransform`` previews of orientation channels (0 disables them).
    inputs, replace_inputs:
        The command's input files: ``path`` must not be one of them (unless ``replace_inputs`` and ``force``).
    outputs:
        The command's :class:`~toolkit.safe_output.Outputs` when it writes several files: :meth:`close`
        then only completes the file and the set renames all files together.
    quantum:
        The most decimals each channel is stored with (:class:`~toolkit.archive.quantum.Quantum`; default:
        every channel exact — ``convert`` and ``simulate`` declare quanta, ``process`` one per estimate
        channel).
    """

    def __init__(
        self,
        path: str | Path,
        info: RecordingInfo,
        sensors: list[SensorInfo],
        *,
        force: bool = False,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        transform_rate_hz: float = TRANSFORM_RATE_HZ,
        inputs: Iterable[str | Path] = (),
        replace_inputs: bool = False,
        outputs: Outputs | None = None,
        quantum: Quantum | None = None,
    ):
        self.path = Path(path)
        self.quantum = quantum or Quantum()
        self._own_outputs = outputs is None
        self._outputs = outputs if outputs is not None else Outputs(force=force, inputs=inputs,
                                                                    replace_inputs=replace_inputs)
        self._outputs.check(self.path)
        self.info = info
        self.sensors = {s.name: s for s in sensors}
        self.subject = topics.check_name(info.subject, "subject")
        for s in sensors:
            topics.check_name(s.name, "sensor")
        self._f = self._outputs.open(self.path)  # closed in close()/abort()
        self.tmp = self._outputs.temporary(self.path)
        self._w = McapWriter(self._f, chunk_size=chunk_size, on_chunk=self._chunk_written, before_round=self.flush)
        # Blocks wait in memory for a batch of at most this many samples (about a quarter chunk of IMU data).
        self._batch = max(64, min(BATCH_SAMPLES, chunk_size // 352))
        self._w.start(profile="", library=f"gyrofree {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._channel_sensor: dict[int, str] = {}
        self._seq: dict[int, int] = {}
        self._stats = {name: SensorStats(s.nominal_rate_hz, message_spans=True) for name, s in self.sensors.items()}
        self._channel_meta: list[dict[str, str]] = []
        self._tf_period = int(1e9 / transform_rate_hz) if transform_rate_hz > 0 else 0
        self._tf_next: dict[tuple[str, str], int] = {}
        self._layout: dict[str, int] = {}
        self._src_layout: dict[str, int] = {}
        self._tf_prefix: dict[str, bytes] = {}
        self._stage: dict[int, _Stage | None] = {}
        self._last_ns: dict[str, int] = {}
        """Per block topic: the time of its last sample written (the next block must start after it)."""
        self._storage: dict[tuple[str, tuple[str, ...]], np.ndarray] = {}
        """Per sensor and column names: the values stored with each number of decimals (or as float64)."""
        self._synced_at = time.monotonic()
        self._closed = False
        # At one core (OMP_NUM_THREADS=1, as in a Dask worker) the messages are encoded in line: a thread
        # would only take the core from the caller, or from the worker next to it.
        self._encoder = ThreadPoolExecutor(1, thread_name_prefix="archive-encode") if available_cores() > 1 else None
        self._encoding: deque[tuple[int, int, Future, list[str] | None, np.ndarray]] = deque()
        """Messages being encoded on the encoder thread: (channel, bound of their records' bytes, result, ...)."""

    # -- registration --------------------------------------------------------------------------------------
    def _schema(self, name: str) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._w.register_schema(name, "protobuf", file_descriptor_set(name))
        return self._schemas[name]

    def _channel(self, topic: str, schema: str, meta: dict[str, str]) -> int:
        if topic not in self._channels:
            self._add_encoded()  # its Channel record goes into the chunk after them
            cid = self._w.register_channel(topic, "protobuf", self._schema(schema), meta, group=meta.get("sensor", ""))
            self._channel_sensor[cid] = meta.get("sensor", "")
            self._channels[topic] = cid
            self._seq[cid] = 0
        return self._channels[topic]

    def _emit(self, cid: int, t_ns: int, data: bytes) -> None:
        self._add_encoded()
        seq = self._seq[cid]
        self._seq[cid] = seq + 1
        self._w.add_message(cid, t_ns, data, t_ns, seq)

    def _emit_columns(self, cid: int, head: bytes, t: np.ndarray, cols: list[tuple[int, np.ndarray]],
                      time_field: int, starts: np.ndarray, limits: list[int], names: list[str],
                      owned: bool = False) -> None:
        """Write samples as the messages ``starts[i]:starts[i+1]``, encoded by the compiled kernel in
        batches of at most :data:`BATCH_SAMPLES` samples.  ``owned``: the arrays are the writer's alone (a
        stage's buffers handed over), so the encoder thread reads them without a copy; what is encoded here,
        before this returns, is never copied."""
        own = (lambda x: x) if owned else np.copy
        i = 0
        while i < starts.size - 1:
            j = int(np.searchsorted(starts, starts[i] + BATCH_SAMPLES, side="right")) - 1
            j = max(j, i + 1)
            a, z = int(starts[i]), int(starts[j])
            st = starts[i : j + 1]
            span = int(np.max(t[st[1:] - 1] - t[st[:-1]]))
            stats = self._stats.get(self._channel_sensor[cid])
            if stats is not None and span > stats.max_block_ns:
                stats.max_block_ns = span  # readers widen time windows by the longest message
            bound = blocks_v2.payload_bound(len(head), z - a, len(cols), j - i) + (j - i) * (RECORD_PREFIX +
                                                                                             MESSAGE_HEAD)
            k, held = self._deferrable(cid, j - i, bound,
                                       lambda a=a, z=z, st=st: blocks_v2.message_bounds(
                                           len(head), t[a:z], [(f, v[a:z]) for f, v in cols], limits, st - a))
            for lo, hi, defer in ((i, i + k, held), (i + k, j, 0)):  # the first k on the encoder thread, the rest
                if hi > lo:                                          # here meanwhile
                    a, z, st = int(starts[lo]), int(starts[hi]), starts[lo : hi + 1]
                    keep = own if defer else (lambda x: x)
                    args = (head, keep(t[a:z]), [(f, keep(v[a:z])) for f, v in cols], limits, time_field, st - a)
                    self._encode(cid, defer, lambda args=args: blocks_v2.encode_payloads(*args), names, t[st[:-1]])
            i = j

    def _deferrable(self, cid: int, n: int, bound: int, bounds: Callable[[], np.ndarray]) -> tuple[int, int]:
        """How many of the next ``n`` messages of channel ``cid`` may be encoded on the encoder thread while the
        caller goes on, and at most their records' bytes: those whose records cannot fill their chunk.  ``bound``
        is at most the records' bytes of all ``n``, ``bounds()`` at most each payload's, more closely (asked for
        only when ``bound`` does not fit; none without an encoder thread).  A full chunk closes every chunk after
        the blocks held are flushed into them, so it must happen exactly where a writer encoding in line would
        have it."""
        if self._encoder is None:
            return 0, 0
        group = self._channel_sensor[cid]
        if bound >= self._w.room(group) - self._held(group):  # the bounds of those encoded by now are too much:
            self._add_encoded(done=True)  # their records instead (a fraction of it)
        room = self._w.room(group) - self._held(group)
        if bound < room:
            return n, bound
        each = np.cumsum(bounds() + RECORD_PREFIX + MESSAGE_HEAD)
        k = int(np.searchsorted(each, room))  # each[k - 1] < room
        return k, int(each[k - 1]) if k else 0

    def _encode(self, cid: int, defer: int, encode: Callable[[], tuple], names: list[str] | None,
                log_times: np.ndarray) -> None:
        """Add the messages ``encode()`` returns as ``(payloads, offsets, storage counts or None)``: encoded and
        framed on the encoder thread when ``defer`` (at most their records' bytes, which :meth:`_deferrable`
        allowed; their sequence numbers follow those of the channel's messages before them), their records
        added in order before anything else reaches the MCAP writer; else encoded here (while the encoder thread
        works on what it was given) and added after those."""
        if defer and self._encoder is not None:
            seq0 = self._seq[cid] + sum(len(e[4]) for e in self._encoding if e[0] == cid)
            job = self._encoder.submit(lambda: _framed(encode(), cid, seq0, log_times))
            self._encoding.append((cid, defer, job, names, log_times))
            return
        result = encode()
        self._add_encoded()
        self._add_result(cid, _framed(result, cid, self._seq[cid], log_times), names, log_times)

    def _held(self, group: str) -> int:
        """At most the records' bytes of the messages of sensor ``group`` being encoded."""
        return sum(b for c, b, *_ in self._encoding if self._channel_sensor[c] == group)

    def _add_encoded(self, done: bool = False) -> None:
        """Add the records of the messages being encoded, in the order they were written (``done``: only those
        encoded by now, up to the first that is not)."""
        while self._encoding and not (done and not self._encoding[0][2].done()):
            cid, _, result, names, log_times = self._encoding.popleft()
            self._add_result(cid, result.result(), names, log_times)

    def _add_result(self, cid: int, result: tuple, names: list[str] | None, log_times: np.ndarray) -> None:
        """Add the framed records :func:`_framed` made (the channel's next sequence numbers)."""
        records, rec_offsets, used = result
        if names is not None:
            self._note_storage(self._channel_sensor[cid], names, used)
        self._seq[cid] += len(rec_offsets)
        self._w.add_records(cid, records, rec_offsets, log_times)

    def _note_storage(self, sensor: str, names: list[str], used: np.ndarray) -> None:
        """Count, per sensor and column, the values stored with each number of decimals (or as float64)."""
        key = (sensor, tuple(names))
        if (counts := self._storage.get(key)) is None:
            self._storage[key] = used.copy()
        else:
            counts += used

    def _queue(self, cid: int, block: ImuBlock | OrientationBlock) -> None:
        """Stage a small block in its channel's buffer until a batch of samples is waiting (one kernel call
        for many small blocks; each stays one message); a long block is written at once, cut into messages
        of about :data:`MESSAGE_S`.  Staging copies, so callers may reuse their arrays."""
        layout = _layout(block)
        st = self._stage.get(cid)
        if st is not None and st.layout != layout:
            self._flush_channel(cid)
            st = self._stage[cid] = None
        n = len(block)
        if n >= self._batch:
            self._flush_channel(cid)
            self._emit_block(cid, block)
            return
        if st is None:
            st = self._stage[cid] = _Stage(layout, block, self._batch, self.quantum)
        elif st.n + n > st.cap:
            self._flush_channel(cid)
        st.add(block)

    def _flush_channel(self, cid: int) -> None:
        st = self._stage.get(cid)
        if st is None or st.n == 0:
            return
        n, ends = st.n, np.asarray(st.ends, dtype=np.int64)
        # Empty the stage first: emitting may close a chunk round, whose flush must not see these samples again.
        # The stage takes new buffers, so its old ones go to the encoder thread as they are.
        t, cols = st.t[:n], st.cols[:, :n]
        st.reset()
        self._emit_columns(cid, st.head, t, [(f, cols[j]) for j, f in enumerate(st.fields)],
                           st.time_field, ends, st.limits, st.names, owned=True)
        if st.kind == "orientation" and self._tf_period:
            self._write_transforms(OrientationBlock(st.sensor, st.source, t, cols.T), t)

    def _emit_block(self, cid: int, b: ImuBlock | OrientationBlock) -> None:
        t = np.asarray(b.t_ns, dtype=np.int64)
        starts = np.asarray([0] + _pieces(t, 0), dtype=np.int64)
        layout = _Layout(b, self.quantum)
        self._emit_columns(cid, layout.head, t, layout.columns_of(b), layout.time_field, starts, layout.limits,
                           layout.names)
        if isinstance(b, OrientationBlock) and self._tf_period:
            self._write_transforms(b, t)

    def flush(self) -> None:
        """Encode every block still waiting in memory and add its records (done by :meth:`close`)."""
        for cid in list(self._stage):
            self._flush_channel(cid)
        self._add_encoded()

    def _chunk_written(self) -> None:
        """A chunk is complete: hand it to the OS now, make it durable every few seconds."""
        self._f.flush()
        now = time.monotonic()
        if now - self._synced_at >= FSYNC_EVERY_S:
            os.fsync(self._f.fileno())
            self._synced_at = now

    def _sensor(self, name: str) -> SensorInfo:
        if name not in self.sensors:
            raise ValueError(f"block for sensor {name!r}, which the recording does not describe")
        return self.sensors[name]

    # -- writing -------------------------------------------------------------------------------------------
    def write(self, block: Block) -> None:
        """Write one block (any :data:`~toolkit.model.Block`); empty blocks are skipped."""
        if len(block) == 0:
            return
        try:
            if isinstance(block, ImuBlock | OrientationBlock):
                _check_rows(block)
            if isinstance(block, ImuBlock):
                self._write_imu(block)
            elif isinstance(block, OrientationBlock):
                self._write_orientation(block)
            elif isinstance(block, EventBlock):
                self._write_events(block)
            else:
                raise TypeError(f"not a block: {type(block).__name__}")
        except OSError as e:
            raise self._io_failed(e) from None

    def write_copied(self, block: Block, source: object) -> None:
        """Write a block read from the archive ``source`` (``process``, ``upgrade``).  What :meth:`write` refuses
        as no valid block (times that do not increase along a channel, rows that do not match) cannot be copied:
        it is the source's damage, an :class:`~toolkit.errors.InputFormatError` naming it, not a bug."""
        try:
            self.write(block)
        except ValueError as e:
            raise InputFormatError(source, f"cannot be copied, it holds a block no archive may hold: {e}") from None

    def _io_failed(self, e: OSError) -> UserError:
        """A write failed (disk full, file too large, device gone): drop the partial file, say so."""
        self.abort()
        return UserError(f"{self.path}: writing failed ({e.strerror or e}); nothing was written there and an "
                         "existing file at that path is untouched")

    def write_all(self, blocks: Iterable[Block]) -> None:
        for b in blocks:
            self.write(b)

    def _write_imu(self, b: ImuBlock) -> None:
        self._sensor(b.sensor)
        t = b.t_ns if isinstance(b.t_ns, np.ndarray) and b.t_ns.dtype == np.int64 else \
            np.asarray(b.t_ns, dtype=np.int64)
        topic = topics.imu_topic(self.subject, b.sensor)
        self._check_after_last(topic, t)
        self._stats[b.sensor].add(t, b.sensor)  # (refuses times that do not increase within the block)
        self._last_ns[topic] = int(t[-1])
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic, codec.IMU_SCHEMA, {"sensor": b.sensor, "kind": "imu",
                                                           "quantum": md.enc({c: self.quantum.describe(c)
                                                                              for c in ("acc", "gyr", "mag")})})
        self._queue(cid, b)

    def _write_orientation(self, b: OrientationBlock) -> None:
        s = self._sensor(b.sensor)
        topics.check_name(b.source, "orientation source")
        topic = topics.orientation_topic(self.subject, b.sensor, b.source)
        t = np.asarray(b.t_ns, dtype=np.int64)
        self._check_after_last(topic, t)
        if t.size > 1 and np.min(np.diff(t)) <= 0:
            raise ValueError(f"{topic}: sample times must increase strictly within a block")
        self._last_ns[topic] = int(t[-1])
        if not s.channels and b.source == (s.orientation_sources[0] if s.orientation_sources else "reference"):
            # A sensor without imu channels (an MVN body segment): its statistics describe its orientations.
            self._stats[b.sensor].add(t, b.sensor)
        cid = self._channels.get(topic)
        if cid is None:
            meta = {"sensor": b.sensor, "kind": "orientation", **self.quantum.orientation_metadata(b.sensor, b.source),
                    "source": b.source}
            cid = self._channel(topic, codec.ORIENTATION_SCHEMA, meta)
        self._queue(cid, b)

    def _check_after_last(self, topic: str, t: np.ndarray) -> None:
        """Refuse a block of ``topic`` that does not start after the channel's last sample: sample times increase
        strictly along a channel (time-window reads rely on it), from block to block too."""
        last = self._last_ns.get(topic)
        if last is not None and int(t[0]) <= last:
            raise ValueError(f"{topic}: sample times must increase strictly: a block starts at {int(t[0])} ns, not "
                             f"after the previous block's last sample at {last} ns")

    def _write_transforms(self, b: OrientationBlock, t: np.ndarray) -> None:
        key = (b.sensor, b.source)
        nxt = self._tf_next.get(key, int(t[0]))
        topic = topics.transform_topic(self.subject, b.sensor, b.source)
        cid = self._channels.get(topic)
        prefix = self._tf_prefix.get(topic)
        if prefix is None:
            ix = self._layout.setdefault(b.sensor, len(self._layout))
            iy = self._src_layout.setdefault(b.source, len(self._src_layout))
            prefix = self._tf_prefix[topic] = channel_prefix("world", f"{self.subject}/{b.sensor}/{b.source}",
                                                             (0.5 * ix, 0.5 * iy, 0.0))
        if cid is None:
            # The channel id goes into the records: register it once a block has a finite orientation.
            if not np.any(np.all(np.isfinite(b.q), axis=1)):
                self._tf_next[key] = nxt
                return
            cid = self._channel(topic, TRANSFORM_SCHEMA, {"sensor": b.sensor, "kind": "transform",
                                                          "source": b.source})
        payloads, offsets, times, nxt = encode_previews(t, b.q, nxt, self._tf_period, prefix)
        self._tf_next[key] = nxt
        if len(times):
            k, held = self._deferrable(cid, len(times), int(offsets[-1] - offsets[0]) + len(times) * (
                RECORD_PREFIX + MESSAGE_HEAD), lambda: np.diff(offsets))
            self._encode(cid, held if k == len(times) else 0, lambda: (payloads, offsets, None), None, times)

    def _write_events(self, b: EventBlock) -> None:
        topics.check_name(b.track, "event track")
        if not len(b.start_ns) == len(b.end_ns) == len(b.label):
            raise ValueError(f"event track {b.track}: {len(b.start_ns)} start times, {len(b.end_ns)} end times and "
                             f"{len(b.label)} labels; expected one of each per event")
        topic = topics.events_topic(self.subject, b.track, b.sensor)
        cid = self._channel(topic, codec.EVENT_SCHEMA, {"sensor": b.sensor, "kind": "events", "track": b.track})
        self._emit(cid, int(np.min(b.start_ns)), codec.encode_events(b))

    def write_message(self, topic: str, message: Message, log_time_ns: int, sensor: str = "",
                      metadata: dict[str, str] | None = None) -> None:
        """Write one message of any generated protobuf class on ``topic``, a channel of its own whose schema
        (the class's full name) is embedded as a FileDescriptorSet like every other — for example a sensor's
        magnetometer calibration on ``topics.calibration_topic(subject, sensor, "mag")``.  ``sensor`` keeps it
        in that sensor's chunks; ``metadata`` goes into the channel record.  Read it back with
        :meth:`toolkit.archive.reader.Archive.read_messages`."""
        if sensor:
            self._sensor(sensor)
        name = message.DESCRIPTOR.full_name
        if name not in self._schemas:
            self._schemas[name] = self._w.register_schema(name, "protobuf", descriptor_set_of(type(message)))
        meta = {"sensor": sensor, "kind": (topics.parse_topic(topic) or topics.TopicParts("", "", "other")).kind,
                **(metadata or {})}
        cid = self._channel(topic, name, meta)
        try:
            self._emit(cid, int(log_time_ns), message.SerializeToString(deterministic=True))
        except OSError as e:
            raise self._io_failed(e) from None

    def add_channel_metadata(self, record: dict[str, Any]) -> None:
        """Describe a derived channel (estimator name, parameters, inputs): a ``gyrofree.channel`` record."""
        self._channel_meta.append({k: md.enc(v) for k, v in record.items()})

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream") -> None:
        """Attach a file verbatim (``--attach-source``); times are the recording's start, not the clock."""
        t = int(self.info.start_ns or 0)
        self._add_encoded()
        self._w.add_attachment(create_time=t, log_time=t, name=name, media_type=media_type, data=data)

    def sensor_stats(self) -> dict[str, dict[str, Any]]:
        """Per sensor: what :class:`SensorStats` measured, and ``storage``: per channel, how many values were
        stored with each number of decimals (``"6"``) or as ``"float64"``."""
        self._add_encoded()
        storage: dict[str, dict[str, dict[str, int]]] = {}
        for (sensor, names), counts in self._storage.items():
            for name, row in zip(names, counts, strict=True):
                hist = storage.setdefault(sensor, {}).setdefault(name, {})
                for d in np.flatnonzero(row):
                    key = "float64" if d == blocks_v2.MAX_DECIMALS + 1 else str(int(d))
                    hist[key] = hist.get(key, 0) + int(row[d])
        out = {}
        for name, st in self._stats.items():
            d = st.as_dict()
            if mine := storage.get(name):
                d["storage"] = {ch: dict(sorted(h.items())) for ch, h in sorted(mine.items())}
            out[name] = d
        return out

    # -- finishing -----------------------------------------------------------------------------------------
    def close(self) -> Path:
        """Write metadata and the summary, make the file durable and give it its final name."""
        if self._closed:
            return self.path
        try:
            self.flush()
            stats = self.sensor_stats()
            for name, rec in md.archive_records(self.info, [(s, stats[n]) for n, s in self.sensors.items()],
                                                self._channel_meta):
                self._w.add_metadata(name, rec)
            self._w.finish()
            self._w = None
            if self._encoder is not None:
                self._encoder.shutdown()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()
            if self._own_outputs:
                self._outputs.commit()
        except OSError as e:
            raise self._io_failed(e) from None
        except BaseException:
            self.abort()
            raise
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the partial file; nothing at the final path is touched."""
        if self._closed:
            return
        self._closed = True
        if self._encoder is not None:
            self._encoder.shutdown(cancel_futures=True)
        self._encoding.clear()
        try:
            if self._w is not None:
                self._w.abort()
            self._f.close()
        except OSError:
            pass  # closing flushes what is buffered, which fails again on a full disk; the file goes anyway
        finally:
            if self._own_outputs:
                self._outputs.discard()
            else:
                self._outputs.forget(self.path)


def _framed(result: tuple, cid: int, seq0: int, log_times: np.ndarray) -> tuple[bytes, np.ndarray, Any]:
    """``(records, record offsets, storage counts)`` of the encoded messages ``result`` (``(payloads, offsets,
    counts)``) of channel ``cid`` as MCAP Message records, sequence numbers from ``seq0``."""
    payloads, offsets, used = result
    records, rec_offsets = frame_messages(payloads, offsets, cid, seq0, log_times)
    return records, rec_offsets, used


def _check_rows(b: ImuBlock | OrientationBlock) -> None:
    """Refuse a block whose arrays are not one row per sample time: ``t_ns`` (n,) integer ns, each channel (n, 3),
    ``q`` (n, 4) (numpy would broadcast one row, or a flat array, over every sample and axis)."""
    n = len(b)
    shapes = [("t_ns", np.shape(b.t_ns), (n,))]
    if isinstance(b, ImuBlock):
        shapes += [(ch, np.shape(a), (n, 3)) for ch in ("acc", "gyr", "mag") if (a := getattr(b, ch)) is not None]
    else:
        shapes.append(("q", np.shape(b.q), (n, 4)))
    for name, got, want in shapes:
        if got != want:
            raise ValueError(f"sensor {b.sensor}: {name} has shape {got}, expected {want} for {n} sample times")
    dtype = np.asarray(b.t_ns).dtype
    if dtype.kind not in "iu":  # a float64 holds epoch ns only to 256 ns: casting would move the samples silently
        raise ValueError(f"sensor {b.sensor}: t_ns must be integer nanoseconds (int64), not {dtype}")


def _layout(b: ImuBlock | OrientationBlock) -> tuple:
    """What a block's message looks like: blocks are batched only with blocks of the same layout."""
    if isinstance(b, ImuBlock):
        return ("imu", b.acc is None, b.gyr is None, b.mag is None)
    return ("orientation", b.source)


class _Layout:
    """The message layout of a block: its leading string fields, time field, and per stored column the field
    number, the channel it belongs to and that channel's limit of decimals."""

    def __init__(self, b: ImuBlock | OrientationBlock, quantum: Quantum):
        if isinstance(b, ImuBlock):
            self.kind, self.source = "imu", ""
            self.head = wire.encode_string(1, b.sensor)
            self.time_field = blocks_v1.IMU_TIME_FIELD
            present = [ch for ch in codec.IMU_FIELDS if getattr(b, ch) is not None]
            self.fields = [f for ch in present for f in codec.IMU_FIELDS[ch]]
            self.names = [ch for ch in present for _ in range(3)]
        else:
            self.kind, self.source = "orientation", b.source
            self.head = wire.encode_string(1, b.sensor) + wire.encode_string(2, b.source)
            self.time_field = blocks_v1.ORIENTATION_TIME_FIELD
            self.fields = [4, 5, 6, 7]
            self.names = [f"orientation/{b.source}"] * 4
        self.limits = [quantum.limit(n.split("/")[0], b.sensor, self.source) for n in self.names]

    def columns_of(self, b: ImuBlock | OrientationBlock) -> list[tuple[int, np.ndarray]]:
        if isinstance(b, OrientationBlock):
            return [(4 + k, b.q[:, k]) for k in range(4)]
        arrays = [a for a in (b.acc, b.gyr, b.mag) if a is not None]
        return [(f, arrays[j // 3][:, j % 3]) for j, f in enumerate(self.fields)]


class _Stage(_Layout):
    """A channel's staging buffer: small blocks copied in until a batch is full, column by column (``cols[j]``
    the values of field ``fields[j]``: the rows the encoder reads)."""

    def __init__(self, layout: tuple, b: ImuBlock | OrientationBlock, cap: int, quantum: Quantum):
        super().__init__(b, quantum)
        self.layout, self.cap = layout, cap
        self.sensor = b.sensor
        self.reset()

    def add(self, b: ImuBlock | OrientationBlock) -> None:
        a, n = self.n, len(b)
        self.t[a : a + n] = b.t_ns
        if self.kind == "orientation":
            self.cols[:, a : a + n] = np.asarray(b.q).T
        else:
            j = 0
            for arr in (b.acc, b.gyr, b.mag):
                if arr is not None:
                    self.cols[j : j + 3, a : a + n] = np.asarray(arr).T
                    j += 3
        self.ends += _pieces(self.t[a : a + n], a)
        self.n = a + n

    def reset(self) -> None:
        """Empty, with new buffers (the old ones belong to what was emitted from them)."""
        self.t = np.empty(self.cap, dtype=np.int64)
        self.cols = np.empty((len(self.fields), self.cap), dtype=np.float64)
        self.n = 0
        self.ends: list[int] = [0]


def _pieces(t: np.ndarray, offset: int) -> list[int]:
    """Message ends (offset by ``offset``) of one block: the whole block, or pieces of about
    :data:`MESSAGE_S` when it spans more than 1.5 of them."""
    n = int(len(t))
    span = int(t[-1] - t[0]) if n > 1 else 0
    if span <= 1.5 * MESSAGE_S * 1e9:
        return [offset + n]
    per = max(1, int(round(MESSAGE_S * 1e9 * (n - 1) / span)))
    return [offset + e for e in range(per, n, per)] + [offset + n]


SPLITS = ("none", "day", "hour")


def split_name(path: Path, period_start_ns: int, split: str) -> Path:
    """``OUT.mcap`` -> ``OUT.20240131.mcap`` (day) or ``OUT.20240131T05.mcap`` (hour), in UTC."""
    iso = md.iso_from_ns(period_start_ns)
    tag = iso[0:4] + iso[5:7] + iso[8:10]
    if split == "hour":
        tag += "T" + iso[11:13]
    return path.with_name(f"{path.stem}.{tag}{path.suffix}")


class SplitArchiveWriter(_AllOrNothing):
    """Write a recording as one archive per UTC day or hour; blocks that straddle a boundary are cut there,
    so the files together hold every sample exactly once.  With ``split='none'`` it is one plain file."""

    def __init__(self, path: str | Path, info: RecordingInfo, sensors: list[SensorInfo], *, split: str = "none",
                 force: bool = False, inputs: Iterable[str | Path] = (), **kw: Any):
        if split not in SPLITS:
            raise ParameterError("split", f"expected one of {', '.join(SPLITS)}", split)
        self.path = Path(path)
        self.info, self.sensors, self.split, self.force, self.kw = info, sensors, split, force, kw
        self.period_ns = {"day": 86_400 * 10**9, "hour": 3_600 * 10**9}.get(split, 0)
        self._writers: dict[int, ArchiveWriter] = {}
        self._channel_meta: list[dict[str, Any]] = []
        self._attachments: list[tuple[str, bytes, str]] = []
        self.paths: list[Path] = []
        # One set for all files: they appear together when every one is complete, or not at all.
        self.outputs = Outputs(force=force, inputs=inputs)
        if split == "none":
            self.outputs.check(self.path)
        else:
            check_folder(self.path)

    def _writer(self, key: int) -> ArchiveWriter:
        if key not in self._writers:
            path = self.path if self.split == "none" else split_name(self.path, key, self.split)
            self._writers[key] = ArchiveWriter(path, self.info, self.sensors, outputs=self.outputs, **self.kw)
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

    def write_message(self, topic: str, message: Message, log_time_ns: int, sensor: str = "",
                      metadata: dict[str, str] | None = None) -> None:
        """:meth:`ArchiveWriter.write_message` into the file of the period holding ``log_time_ns``."""
        key = int(log_time_ns) // self.period_ns * self.period_ns if self.period_ns else 0
        self._writer(key).write_message(topic, message, log_time_ns, sensor, metadata)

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
        try:
            paths = [w.close() for _, w in sorted(self._writers.items())]
            self.outputs.commit()
        except BaseException:
            self.abort()  # every file, the complete ones too: all or nothing
            raise
        self.paths = paths
        return self.paths

    def abort(self) -> None:
        try:
            for w in self._writers.values():
                w.abort()
        finally:
            self.outputs.discard()


def _slice_block(block: Block, sl: slice) -> Block:
    if isinstance(block, ImuBlock):
        return ImuBlock(block.sensor, block.t_ns[sl],
                        *(None if a is None else a[sl] for a in (block.acc, block.gyr, block.mag)))
    if isinstance(block, OrientationBlock):
        return OrientationBlock(block.sensor, block.source, block.t_ns[sl], block.q[sl])
    raise TypeError(type(block).__name__)
