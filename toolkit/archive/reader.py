"""Reading gyrofree archives: one file, or several (a day-split recording) as one recording.

Chunks are selected through the MCAP chunk index (``start_ns``/``end_ns``), walked by the container's record
walker and their block messages decoded straight into numpy arrays by the codec's compiled kernels; then
samples are trimmed to the window exactly.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader

from toolkit.archive import metadata as md
from toolkit.archive import topics
from toolkit.archive.codec import blocks as codec
from toolkit.archive.container.chunks import ChunkDecoder
from toolkit.archive.container.records import MessageSpans, RecordTable
from toolkit.archive.container.scan import summary_crc_matches
from toolkit.archive.topics import parse_topic
from toolkit.errors import InputError, UserError
from toolkit.inputs import archive_paths
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo
from toolkit.thread_pool import LazyThreadPool, available_cores


@dataclass
class ChannelInfo:
    """One topic of an archive."""

    topic: str
    schema: str
    kind: str
    """``imu``, ``orientation``, ``transform``, ``events`` or ``other``."""
    sensor: str = ""
    source: str = ""
    messages: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)




_EVENT_POOL = LazyThreadPool(1, "gyrofree-events")
"""The thread that loads every second event chunk (:meth:`Archive._file_events`)."""
SHARED_CHUNKS = 4
"""Chunks a file keeps loaded for readers of other channels (:meth:`_File.shared_tables`)."""


class _File:
    def __init__(self, path: Path):
        self.path = path
        try:
            self.fh = open(path, "rb")  # noqa: SIM115 - closed in Archive.close
        except OSError as e:
            raise UserError(f"{path}: cannot open ({e.strerror})") from None
        try:
            # Chunk CRCs are checked on every read: a flipped bit fails loudly instead of changing samples.
            self.reader: SeekingReader = make_reader(self.fh, validate_crcs=True)  # type: ignore[assignment]
            self.summary = self.reader.get_summary()
            if self.summary is None:
                raise UserError(
                    f"{path}: MCAP file has no summary (truncated or still being written); "
                    "`gyrofree doctor` can recover its complete chunks"
                )
            if summary_crc_matches(self.fh) is False:  # the summary (topics, schemas, index) is trusted below
                raise UserError(
                    f"{path}: the summary section (channels, schemas, chunk index, statistics) is damaged (its CRC "
                    f"does not match); `gyrofree doctor {path} --recover NEW.mcap` rebuilds it from the chunks"
                )
            self.metadata = list(self.reader.iter_metadata())
        except UserError:
            self.fh.close()
            raise
        except (McapError, ValueError, EOFError, OSError, KeyError, IndexError, struct.error,
                zstandard.ZstdError) as e:
            self.fh.close()
            raise UserError(
                f"{path}: not a readable MCAP archive ({type(e).__name__}: {e}); "
                "`gyrofree doctor` reports what it holds"
            ) from None
        self.decoder = ChunkDecoder(self.fh, self.summary, path)
        self.topic_ids = {ch.topic: cid for cid, ch in self.summary.channels.items()}
        st = self.summary.statistics
        self.start = int(st.message_start_time) if st and st.message_count else 0
        self.end = int(st.message_end_time) if st and st.message_count else 0
        self.counts = dict(st.channel_message_counts) if st else {}
        self.version = ""
        """The file's archive_version (set once its recording record is read)."""
        self._recent: dict[int, tuple[Any, RecordTable, Callable[[], None]]] = {}
        self._ahead: ChunkDecoder | None = None

    def forget_chunks(self) -> None:
        """Drop the chunks kept for :meth:`shared_tables` and close the :meth:`prefetcher`'s file."""
        self._recent.clear()
        if self._ahead is not None:
            self._ahead.fh.close()
            self._ahead = None

    def prefetcher(self) -> ChunkDecoder:
        """A chunk decoder of the same file on a file handle of its own, for one thread that loads chunks ahead
        (a file position is not shared between threads); opened on first use."""
        if self._ahead is None:
            try:
                fh = open(self.path, "rb")  # noqa: SIM115 - closed in forget_chunks
            except OSError as e:
                raise UserError(f"{self.path}: cannot open ({e.strerror})") from None
            self._ahead = ChunkDecoder(fh, self.summary, self.path)
        return self._ahead

    def shared_tables(self, cis: list[Any]) -> Iterator[tuple[Any, RecordTable, Callable[[], None]]]:
        """:meth:`ChunkDecoder.tables` of ``cis``, keeping the last :data:`SHARED_CHUNKS` chunks loaded: readers
        of several channels in step (an estimate and its reference, the view's cursors) share the chunks those
        channels share, decompressed and walked once.  Memory: at most that many chunks beyond the readers'."""
        for ci in cis:
            key = int(ci.chunk_start_offset)
            hit = self._recent.pop(key, None)
            if hit is None:
                hit = next(self.decoder.tables([ci]))
            self._recent[key] = hit  # the most recently used last
            while len(self._recent) > SHARED_CHUNKS:
                del self._recent[next(iter(self._recent))]
            yield hit

    def schema_of(self, cid: int) -> str:
        ch = self.summary.channels.get(cid)
        schema = self.summary.schemas.get(ch.schema_id) if ch is not None else None
        return schema.name if schema is not None else ""

    def records(self, ci: Any) -> RecordTable:
        return self.decoder.records(ci)

    def topic_of(self, cid: int) -> str:
        ch = self.summary.channels.get(cid)
        return ch.topic if ch is not None else f"channel id {cid}"

    def _damaged(self, e: Exception, topic: str) -> UserError:
        return UserError(f"{self.path}: damaged archive (channel {topic}: {e}); `gyrofree doctor` reports what it "
                         "holds")

    def count(self, schema: str, spans: MessageSpans, topic: str) -> codec.Counted:
        try:
            return codec.count(schema, spans.buf, spans.data_starts, spans.data_ends)
        except codec.DecodeError as e:
            raise self._damaged(e, topic) from None

    def decode_counted(self, counted: codec.Counted, t: np.ndarray, arrays: list[np.ndarray], pos: int,
                       seen: np.ndarray, topic: str) -> int:
        try:
            return codec.decode_counted(counted, t, arrays, pos, seen, np.zeros(counted.data_starts.size + 1,
                                                                                 dtype=np.int64))
        except codec.DecodeError as e:
            raise self._damaged(e, topic) from None

    def decode(self, schema: str, spans: MessageSpans, topic: str) -> tuple[np.ndarray, list[np.ndarray | None],
                                                                            np.ndarray]:
        try:
            return codec.decode_messages(schema, spans.buf, spans.data_starts, spans.data_ends)
        except codec.DecodeError as e:
            raise self._damaged(e, topic) from None


def check_disjoint(files: list[_File]) -> None:
    """Files read as one recording are its consecutive parts (a day/hour split), so their time spans do not
    overlap; overlapping files are most likely a recording and its processed copy (``week.*.mcap`` matching
    ``week.est.mcap`` too), which would mix every sample twice.  ``files`` are sorted by start."""
    last: _File | None = None
    for f in files:
        if not f.counts:
            continue
        if last is not None and f.start < last.end:
            raise InputError(f.path, f"overlaps {last.path} in time ({md.iso_from_ns(f.start)} to "
                             f"{md.iso_from_ns(min(f.end, last.end))}): files read together must be the parts of "
                             "one split recording, not a recording and its processed copy; name only the archive "
                             "to read (the processed one holds the recording too)")
        if last is None or f.end > last.end:
            last = f


class Archive:
    """An archive of one or several MCAP files read as one recording (in time order).

    >>> with Archive("trial.mcap") as a:
    ...     imu = a.read_imu("00B421AF")          # ImuBlock of all samples
    ...     q = a.read_orientation("00B421AF", "reference")
    """

    def __init__(self, inputs: str | Path | Iterable[str | Path]):
        self.paths = archive_paths(inputs)
        self._files: list[_File] = []
        try:
            for p in self.paths:
                self._files.append(_File(p))
        except Exception:
            self.close()
            raise
        self._files.sort(key=lambda f: f.start)
        self.paths = [f.path for f in self._files]
        recs = [(f, m) for f in self._files for m in f.metadata if m.name == md.RECORDING]
        if not recs:
            self.close()
            raise UserError(f"{self.paths[0]}: MCAP file is not a gyrofree archive (no {md.RECORDING} metadata)")
        try:
            for f, m in recs:
                version = m.metadata.get("archive_version", "")
                problem = md.check_archive_version(version)
                if problem:
                    raise UserError(f"{f.path}: {problem}")
                f.version = version
                for other in f.metadata:  # every record is checked on every open (they carry no MCAP CRC)
                    if other.name.startswith("gyrofree."):
                        md.check_record(f.path, other.name, dict(other.metadata), version)
            check_disjoint(self._files)
        except UserError:
            self.close()
            raise
        self.info: RecordingInfo = md.recording_from_record(dict(recs[0][1].metadata))
        self.sensors: list[SensorInfo] = []
        self.sensor_stats: dict[str, dict[str, Any]] = {}
        for f in self._files:
            for m in f.metadata:
                if not md.is_record(m.name, md.SENSOR):
                    continue
                s, stats = md.sensor_from_record(dict(m.metadata))
                if s.name not in self.sensor_stats:
                    self.sensors.append(s)
                    self.sensor_stats[s.name] = stats
                else:
                    self.sensor_stats[s.name] = _merge_stats(self.sensor_stats[s.name], stats)
        self.channel_records: list[dict[str, Any]] = []
        seen = set()
        for f in self._files:
            for m in f.metadata:
                if md.is_record(m.name, md.CHANNEL):
                    rec = {k: v for k, v in m.metadata.items() if k != md.CHECKSUM}
                    key = json.dumps(rec, sort_keys=True)
                    if key not in seen:
                        seen.add(key)
                        self.channel_records.append({k: md.dec(v) for k, v in rec.items()})
        self._max_block_ns = max([int(s.get("max_block_ns") or 0) for s in self.sensor_stats.values()] + [0])

    # -- lifecycle ------------------------------------------------------------------------------------------
    def __enter__(self) -> Archive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for f in self._files:
            f.fh.close()
            f.forget_chunks()

    # -- description ----------------------------------------------------------------------------------------
    @property
    def version(self) -> str:
        """The archive format of the recording (its first file's ``archive_version``: ``1`` or ``2``)."""
        return self._files[0].version if self._files else ""

    @property
    def subject(self) -> str:
        return self.info.subject

    @property
    def start_ns(self) -> int:
        return min(f.start for f in self._files)

    @property
    def end_ns(self) -> int:
        return max(f.end for f in self._files)

    def sensor(self, name: str) -> SensorInfo:
        for s in self.sensors:
            if s.name == name:
                return s
        raise UserError(f"{self.paths[0]}: no sensor {name!r}; the archive has {', '.join(self.sensor_names)}")

    @property
    def sensor_names(self) -> list[str]:
        return [s.name for s in self.sensors]

    def channels(self) -> list[ChannelInfo]:
        """Every topic of the archive, with its kind, sensor, source and message count."""
        out: dict[str, ChannelInfo] = {}
        for f in self._files:
            for cid, ch in f.summary.channels.items():
                schema = f.summary.schemas.get(ch.schema_id)
                parts = parse_topic(ch.topic)
                info = out.get(ch.topic)
                if info is None:
                    info = ChannelInfo(
                        ch.topic,
                        schema.name if schema else "",
                        parts.kind if parts else "other",
                        parts.sensor if parts else "",
                        parts.source if parts else "",
                        0,
                        dict(ch.metadata),
                    )
                    out[ch.topic] = info
                info.messages += int(f.counts.get(cid, 0))
        return sorted(out.values(), key=lambda c: c.topic)

    def orientation_sources(self, sensor: str | None = None) -> list[str]:
        """Sources with an ``orientation/<source>`` channel (of one sensor, or of any)."""
        return sorted({c.source for c in self.channels()
                       if c.kind == "orientation" and (sensor is None or c.sensor == sensor)})

    def has_channel(self, topic: str) -> bool:
        return any(topic in {c.topic for c in f.summary.channels.values()} for f in self._files)

    def attachments(self) -> Iterator[tuple[str, str, bytes]]:
        """``(name, media_type, data)`` of every attachment."""
        for f in self._files:
            for a in f.reader.iter_attachments():
                yield a.name, a.media_type, a.data

    # -- time windows ---------------------------------------------------------------------------------------
    @property
    def max_block_ns(self) -> int:
        """The longest stored message of any sensor (ns): a sample at time t is in a message that starts at
        or after ``t - max_block_ns``, so time-window reads widen their start by it."""
        return self._max_block_ns

    def _files_in(self, start_ns: int | None, end_ns: int | None) -> Iterator[tuple[_File, int | None]]:
        """The files holding messages that may reach into ``[start_ns, end_ns)``, in time order, each with the
        widened start ``lo`` of its chunk selection."""
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        for f in self._files:
            if end_ns is not None and f.start >= end_ns:
                continue
            if lo is not None and f.end < lo:
                continue
            yield f, lo

    # -- typed blocks ---------------------------------------------------------------------------------------
    def _channel_chunks(self, topic: str, start_ns: int | None, end_ns: int | None) -> Iterator[
            tuple[_File, str, MessageSpans, Any]]:
        """``(file, schema, messages, confirm)`` of each chunk holding messages of ``topic`` that may fall in
        the window, file by file, in time order; ``confirm()`` checks the chunk's CRC (computed while the
        caller decodes: :meth:`ChunkDecoder.tables`) and must pass before the samples are used."""
        for f, lo in self._files_in(start_ns, end_ns):
            cid = f.topic_ids.get(topic)
            if cid is None:
                continue
            schema = f.schema_of(cid)
            for _, table, confirm in f.shared_tables(f.decoder.chunks(lo, end_ns, {cid})):
                yield f, schema, table.messages(cid), confirm

    def _chunks_of(self, topic: str, start_ns: int | None, end_ns: int | None) -> Iterator[
            tuple[np.ndarray, list[np.ndarray | None], np.ndarray]]:
        """``(t, arrays, message bounds)`` of one block channel, chunk by chunk, file by file, in time order;
        not yet trimmed to the window."""
        for f, schema, spans, confirm in self._channel_chunks(topic, start_ns, end_ns):
            t, arrays, bounds = _confirmed(confirm, f.decode, schema, spans, topic)
            confirm()
            if t.size:
                yield t, arrays, bounds

    def _read_channel(self, topic: str, kind: str, start_ns: int | None, end_ns: int | None,
                      capacity: int) -> tuple[np.ndarray, list[np.ndarray | None]]:
        """A whole channel in the window, decoded straight into arrays preallocated for ``capacity`` samples
        (grown if needed)."""
        cap = max(int(capacity), 1)
        t = np.empty(cap, dtype=np.int64)
        arrays = [np.empty((cap, w), dtype=np.float64) for w in codec.WIDTHS[kind]]
        seen = np.zeros(len(arrays), dtype=np.bool_)
        pos = 0
        for f, schema, spans, confirm in self._channel_chunks(topic, start_ns, end_ns):
            counted = _confirmed(confirm, f.count, schema, spans, topic)
            n = counted.total
            if pos + n > t.size:
                new = max(2 * t.size, pos + n)
                t = np.resize(t, new)
                arrays = [np.resize(a, (new, a.shape[1])) for a in arrays]
            pos = _confirmed(confirm, f.decode_counted, counted, t, arrays, pos, seen, topic)
            confirm()  # the samples count only once the chunk's CRC matched
        t, arrays = t[:pos], [a[:pos] if seen[k] else None for k, a in enumerate(arrays)]
        sel = _window(t, start_ns, end_ns) if t.size else None
        if sel is None:
            return np.empty(0, np.int64), [None if a is None else a[:0] for a in arrays]
        if sel.start == 0 and sel.stop == t.size:
            return t, arrays
        keep = (sel.stop - sel.start) * 2 < t.size  # a small window of a big read: do not pin the rest
        cut = (lambda x: x[sel].copy()) if keep else (lambda x: x[sel])
        return cut(t), [None if a is None else cut(a) for a in arrays]

    def iter_imu(self, sensor: str, start_ns: int | None = None, end_ns: int | None = None, *,
                 per_chunk: bool = False) -> Iterator[ImuBlock]:
        """ImuBlocks of one sensor (one per stored message, about a second each; with ``per_chunk`` one per
        chunk, the same samples in far fewer blocks), in time order, trimmed to ``[start_ns, end_ns)``."""
        topic = topics.imu_topic(self.subject, sensor)
        for t, arrays, bounds in self._chunks_of(topic, start_ns, end_ns):
            for a, b in _slices(t, bounds, start_ns, end_ns, per_chunk):
                yield ImuBlock(sensor, t[a:b], *(None if x is None else x[a:b] for x in arrays))

    def iter_orientation(self, sensor: str, source: str, start_ns: int | None = None,
                         end_ns: int | None = None, *, per_chunk: bool = False) -> Iterator[OrientationBlock]:
        """OrientationBlocks of one sensor and source (one per stored message, or per chunk with
        ``per_chunk``), trimmed to the window."""
        topic = topics.orientation_topic(self.subject, sensor, source)
        for t, arrays, bounds in self._chunks_of(topic, start_ns, end_ns):
            q = arrays[0] if arrays[0] is not None else np.full((t.size, 4), np.nan)
            for a, b in _slices(t, bounds, start_ns, end_ns, per_chunk):
                yield OrientationBlock(sensor, source, t[a:b], q[a:b])

    def iter_events(self, track: str | None = None) -> Iterator[EventBlock]:
        """EventBlocks (of one track, or all), file by file; each channel's in time order."""
        for f in self._files:
            yield from self._file_events(f, _event_channels(f, track))

    @staticmethod
    def _file_events(f: _File, cids: set[int]) -> Iterator[EventBlock]:
        """Events of some channels, chunk by chunk and in log-time order within a chunk; only the chunks that
        hold those channels are loaded, two at a time when two cores are available: the second on a thread,
        through a file handle of its own (:meth:`_File.prefetcher`).  An event is a few bytes of a chunk that is
        mostly samples, so loading the chunks is all the work, and nothing else runs while ``iter_blocks``
        reads the events first."""
        if not cids:
            return
        channels = sorted(cids)
        cis = f.decoder.chunks(None, None, cids)
        step = 2 if len(cis) > 1 and available_cores() > 1 else 1
        for k in range(0, len(cis), step):
            ahead = _EVENT_POOL.get().submit(f.prefetcher().records, cis[k + 1]) if step == 2 and k + 1 < len(cis) \
                else None
            try:  # the prefetch is waited for however this ends (an error, the caller stopping early)
                yield from _chunk_events(f.records(cis[k]), channels)
                if ahead is not None:
                    yield from _chunk_events(ahead.result(), channels)
            finally:
                if ahead is not None:
                    wait([ahead])

    def read_messages(self, topic: str) -> list[tuple[int, bytes]]:
        """``(log time, message bytes)`` of every message on a topic, in file order (for channels of their own
        type, such as ``/<subject>/<sensor>/calibration/mag``; decode them with their generated class)."""
        out: list[tuple[int, bytes]] = []
        for f in self._files:
            cid = f.topic_ids.get(topic)
            if cid is None:
                continue
            for ci in f.decoder.chunks(None, None, {cid}):
                spans = f.records(ci).messages(cid)
                times = spans.log_times
                out += [(int(times[k]), spans.data(k)) for k in range(len(spans))]
        return out

    def iter_blocks(self, start_ns: int | None = None, end_ns: int | None = None, *,
                    per_chunk: bool = False) -> Iterator[ImuBlock | OrientationBlock | EventBlock]:
        """Every imu, orientation and event block (transform previews are derived data and left out: a writer
        regenerates them).  Each channel's blocks come in time order; channels interleave chunk by chunk
        (file by file, each file's events first), which is the order they were written in.

        One block per stored message (about a second), or with ``per_chunk`` one block per channel and chunk
        (thousands of samples): the same samples in the same order, with far fewer Python objects for a
        consumer that does not care where messages begin (copying, estimating)."""
        for f, lo in self._files_in(start_ns, end_ns):
            yield from self._file_events(f, _event_channels(f, None))
            kinds = {}
            for cid, ch in f.summary.channels.items():
                kind = codec.KIND.get(f.schema_of(cid))
                parts = parse_topic(ch.topic)
                if parts is not None and kind in ("imu", "orientation"):
                    kinds[cid] = (kind, parts.sensor, parts.source if kind == "orientation" else "")
            if kinds:
                yield from self._file_blocks(f, kinds, lo, start_ns, end_ns, per_chunk)

    @staticmethod
    def _file_blocks(f: _File, kinds: dict[int, tuple[str, str, str]], lo: int | None, start_ns: int | None,
                     end_ns: int | None, per_chunk: bool) -> Iterator[ImuBlock | OrientationBlock]:
        for ci, table, confirm in f.decoder.tables(f.decoder.chunks(lo, end_ns, set(kinds))):
            parts = []
            for cid in ci.message_index_offsets:
                if cid not in kinds:
                    continue
                t, arrays, bounds = _confirmed(confirm, f.decode, f.schema_of(cid), table.messages(cid),
                                               f.topic_of(cid))
                parts.append((*kinds[cid], t, arrays, bounds))
            confirm()
            for kind, sensor, source, t, arrays, bounds in parts:
                for a, b in _slices(t, bounds, start_ns, end_ns, per_chunk):
                    if kind == "imu":
                        yield ImuBlock(sensor, t[a:b], *(None if x is None else x[a:b] for x in arrays))
                    else:
                        q = arrays[0] if arrays[0] is not None else np.full((t.size, 4), np.nan)
                        yield OrientationBlock(sensor, source, t[a:b], q[a:b])

    # -- whole channels as arrays ---------------------------------------------------------------------------
    def read_imu(self, sensor: str, start_ns: int | None = None, end_ns: int | None = None) -> ImuBlock:
        """All samples of one sensor in the window, as one ImuBlock (arrays preallocated from the count)."""
        self.sensor(sensor)
        total = int(self.sensor_stats.get(sensor, {}).get("samples") or 0) if start_ns is None and end_ns is None \
            else 0
        t, arrays = self._read_channel(topics.imu_topic(self.subject, sensor), "imu", start_ns, end_ns,
                                       total or 1 << 16)
        if not t.size:  # no sample says which channels are stored (a window may select no chunk): the sensor does
            declared = self.sensor(sensor).channels
            arrays = [np.empty((0, 3)) if ch in declared else None for ch in ("acc", "gyr", "mag")]
        return ImuBlock(sensor, t, *arrays)

    def read_orientation(self, sensor: str, source: str, start_ns: int | None = None,
                         end_ns: int | None = None) -> OrientationBlock:
        topic = topics.orientation_topic(self.subject, sensor, source)
        if not self.has_channel(topic):
            raise UserError(f"{self.paths[0]}: no channel {topic}")
        t, arrays = self._read_channel(topic, "orientation", start_ns, end_ns, 1 << 16)
        return OrientationBlock(sensor, source, t, arrays[0] if arrays[0] is not None else np.full((t.size, 4), np.nan))


def _confirmed(confirm: Any, decode: Any, *args: Any) -> Any:
    """``decode(*args)``; when it finds damage, the chunk's CRC is checked first, so that a chunk damaged on disk is
    reported as a CRC mismatch rather than by whatever the decoder tripped over."""
    try:
        return decode(*args)
    except UserError:
        confirm()
        raise


def _chunk_events(table: RecordTable, channels: list[int]) -> Iterator[EventBlock]:
    """The event messages of ``channels`` in a chunk's records, in log-time order."""
    spans = table.messages(channels)
    for k in np.argsort(spans.log_times, kind="stable"):
        yield codec.decode_events(spans.data(int(k)))


def _event_channels(f: _File, track: str | None) -> set[int]:
    """Channel ids of a file's event channels (of one track, or all)."""
    out = set()
    for cid, ch in f.summary.channels.items():
        if codec.KIND.get(f.schema_of(cid)) != "events":
            continue
        parts = parse_topic(ch.topic)
        if track is None or (parts is not None and parts.source == track):
            out.add(cid)
    return out


def _merge_stats(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    out["samples"] = int(a.get("samples") or 0) + int(b.get("samples") or 0)
    firsts = [x for x in (a.get("first_ns"), b.get("first_ns")) if x is not None]
    lasts = [x for x in (a.get("last_ns"), b.get("last_ns")) if x is not None]
    out["first_ns"] = min(firsts) if firsts else None
    out["last_ns"] = max(lasts) if lasts else None
    out["gaps"] = int(a.get("gaps") or 0) + int(b.get("gaps") or 0)
    out["gap_total_s"] = float(a.get("gap_total_s") or 0) + float(b.get("gap_total_s") or 0)
    out["max_block_ns"] = max(int(a.get("max_block_ns") or 0), int(b.get("max_block_ns") or 0))
    return out


def _chunk_slice(t: np.ndarray, start_ns: int | None, end_ns: int | None) -> list[tuple[int, int]]:
    """The rows of a chunk's samples inside the window, as at most one ``(a, b)``."""
    sel = _window(t, start_ns, end_ns)
    return [] if sel is None else [(sel.start, sel.stop)]


def _slices(t: np.ndarray, bounds: np.ndarray, start_ns: int | None, end_ns: int | None,
            per_chunk: bool) -> Iterable[tuple[int, int]]:
    """Row ranges of a chunk's samples in the window: the whole chunk (``per_chunk``) or one per message."""
    return _chunk_slice(t, start_ns, end_ns) if per_chunk else _message_slices(t, bounds, start_ns, end_ns)


def _message_slices(t: np.ndarray, bounds: np.ndarray, start_ns: int | None,
                    end_ns: int | None) -> Iterator[tuple[int, int]]:
    """Row ranges of the messages of a chunk, clipped to the window, empty ones dropped."""
    sel = _window(t, start_ns, end_ns)
    if sel is None:
        return
    for k in range(bounds.size - 1):
        a, b = max(int(bounds[k]), sel.start), min(int(bounds[k + 1]), sel.stop)
        if b > a:
            yield a, b


def _window(t: np.ndarray, start_ns: int | None, end_ns: int | None) -> slice | None:
    if t.size == 0:
        return None
    i0 = 0 if start_ns is None else int(np.searchsorted(t, start_ns, "left"))
    i1 = t.size if end_ns is None else int(np.searchsorted(t, end_ns, "left"))
    return slice(i0, i1) if i1 > i0 else None
