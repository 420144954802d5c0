"""Reading gyrofree archives: one file, or several (a day-split recording) as one recording.

Blocks decode straight into numpy arrays (:mod:`toolkit.archive.wire`); time-window reads go through the
MCAP chunk index (``start_ns``/``end_ns``), then samples are trimmed to the window exactly.
"""

from __future__ import annotations

import glob
import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader

from toolkit.archive import blocks as codec
from toolkit.archive import chunk_reader
from toolkit.archive import metadata as md
from toolkit.archive.topics import parse_topic
from toolkit.errors import UserError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo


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


def resolve_inputs(inputs: str | Path | Iterable[str | Path]) -> list[Path]:
    """Files, folders (every ``*.mcap`` inside) and globs -> a list of existing ``.mcap`` files."""
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise UserError(f"{p}: folder holds no .mcap file")
            out += found
        elif p.exists():
            out.append(p)
        elif any(c in str(item) for c in "*?["):
            found = sorted(Path(x) for x in glob.glob(str(item)))
            if not found:
                raise UserError(f"{item}: no file matches")
            out += found
        else:
            raise UserError(f"{p}: no such file")
    return out


class _NoSchema:
    name = ""


_NO_SCHEMA = _NoSchema()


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
        self.decoder = chunk_reader.ChunkDecoder(self.fh, self.summary, path)
        self.topic_ids = {ch.topic: cid for cid, ch in self.summary.channels.items()}
        st = self.summary.statistics
        self.start = int(st.message_start_time) if st and st.message_count else 0
        self.end = int(st.message_end_time) if st and st.message_count else 0
        self.counts = dict(st.channel_message_counts) if st else {}


class Archive:
    """An archive of one or several MCAP files read as one recording (in time order).

    >>> with Archive("trial.mcap") as a:
    ...     imu = a.read_imu("00B421AF")          # ImuBlock of all samples
    ...     q = a.read_orientation("00B421AF", "reference")
    """

    def __init__(self, inputs: str | Path | Iterable[str | Path]):
        self.paths = resolve_inputs(inputs)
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
        for f, m in recs:
            problem = md.check_archive_version(m.metadata.get("archive_version", ""))
            if problem:
                self.close()
                raise UserError(f"{f.path}: {problem}")
        self.info: RecordingInfo = md.recording_from_record(dict(recs[0][1].metadata))
        self.sensors: list[SensorInfo] = []
        self.sensor_stats: dict[str, dict[str, Any]] = {}
        for f in self._files:
            for m in f.metadata:
                if m.name != md.SENSOR:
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
                if m.name == md.CHANNEL:
                    key = json.dumps(dict(m.metadata), sort_keys=True)
                    if key not in seen:
                        seen.add(key)
                        self.channel_records.append({k: md._dec(v, None) for k, v in m.metadata.items()})
        self._max_block_ns = max([int(s.get("max_block_ns") or 0) for s in self.sensor_stats.values()] + [0])

    # -- lifecycle ------------------------------------------------------------------------------------------
    def __enter__(self) -> Archive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for f in self._files:
            f.fh.close()

    # -- description ----------------------------------------------------------------------------------------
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

    # -- raw messages ---------------------------------------------------------------------------------------
    def iter_raw(self, topics: list[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, schema name, log time, data)`` of every message, in log-time order, file by file.

        ``start_ns`` is widened by the longest block so that a block which began earlier but reaches into
        the window is included.
        """
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        for f in self._files:
            if end_ns is not None and f.start >= end_ns:
                continue
            if start_ns is not None and f.end < lo:
                continue
            yield from self._iter_raw_file(f, topics, lo, end_ns)

    @staticmethod
    def _iter_raw_file(f: _File, topics: list[str] | None, lo: int | None, end_ns: int | None) -> Iterator[
            tuple[str, str, int, bytes]]:
        try:
            for schema, channel, msg in f.reader.iter_messages(topics=topics, starting_at=lo, ending_before=end_ns):
                yield channel.topic, schema.name if schema else "", msg.log_time, msg.data
        except (McapError, ValueError, EOFError, KeyError, IndexError, struct.error, zstandard.ZstdError) as e:
            # CRCValidationError is a ValueError; a damaged chunk may also fail to decompress or parse.
            raise UserError(
                f"{f.path}: damaged archive ({type(e).__name__}: {e}); "
                "`gyrofree doctor` reports what it holds and `--recover` rescues the sound chunks"
            ) from None

    # -- typed blocks ---------------------------------------------------------------------------------------
    def _chunks_of(self, topic: str, kind: str, start_ns: int | None, end_ns: int | None) -> Iterator[
            tuple[np.ndarray, list[np.ndarray | None], np.ndarray]]:
        """``(t, arrays, message bounds)`` of one block channel, chunk by chunk, file by file, in time order;
        not yet trimmed to the window.  The compiled chunk decoder is used where it applies; a file it cannot
        handle (lz4, unpacked fields) is read message by message from where the fast path stopped."""
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        for f in self._files:
            if end_ns is not None and f.start >= end_ns:
                continue
            if lo is not None and f.end < lo:
                continue
            cid = f.topic_ids.get(topic)
            if cid is None:
                continue
            last: int | None = None
            try:
                for part in chunk_reader.iter_channel(f.decoder, cid, kind, lo, end_ns):
                    last = int(part[0][-1])
                    yield part
            except chunk_reader.NotFast:
                yield from self._slow_chunks(f, topic, kind, lo, end_ns, last)

    def _read_fast(self, topic: str, kind: str, start_ns: int | None, end_ns: int | None,
                   capacity: int) -> tuple[np.ndarray, list[np.ndarray | None]] | None:
        """A whole channel in the window through the compiled path, or None where it does not apply."""
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        parts = []
        for f in self._files:
            if end_ns is not None and f.start >= end_ns:
                continue
            if lo is not None and f.end < lo:
                continue
            cid = f.topic_ids.get(topic)
            if cid is not None:
                parts.append((f.decoder, cid))
        if not parts:
            return None
        try:
            t, arrays = chunk_reader.read_channel(parts, kind, lo, end_ns, capacity or 1 << 16)
        except chunk_reader.NotFast:
            return None
        sel = _window(t, start_ns, end_ns) if t.size else None
        if sel is None:
            return np.empty(0, np.int64), [None if a is None else a[:0] for a in arrays]
        if sel.start == 0 and sel.stop == t.size:
            return t, arrays
        keep = (sel.stop - sel.start) * 2 < t.size  # a small window of a big read: do not pin the rest
        cut = (lambda x: x[sel].copy()) if keep else (lambda x: x[sel])
        return cut(t), [None if a is None else cut(a) for a in arrays]

    def _slow_chunks(self, f: _File, topic: str, kind: str, lo: int | None, end_ns: int | None,
                     after: int | None) -> Iterator[tuple[np.ndarray, list[np.ndarray | None], np.ndarray]]:
        decode = codec.decode_imu if kind == "imu" else codec.decode_orientation
        try:
            for _, _, msg in f.reader.iter_messages(topics=[topic], starting_at=lo, ending_before=end_ns):
                b = decode(msg.data)
                arrays = [b.acc, b.gyr, b.mag] if kind == "imu" else [b.q]
                t = b.t_ns
                if after is not None:
                    keep = t > after
                    if not keep.any():
                        continue
                    t, arrays = t[keep], [None if a is None else a[keep] for a in arrays]
                if t.size:
                    yield t, arrays, np.array([0, t.size], dtype=np.int64)
        except (McapError, ValueError, EOFError, KeyError, IndexError, struct.error, zstandard.ZstdError) as e:
            raise UserError(f"{f.path}: damaged archive ({type(e).__name__}: {e}); "
                            "`gyrofree doctor` reports what it holds") from None

    def iter_imu(self, sensor: str, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[ImuBlock]:
        """ImuBlocks of one sensor (one per stored message, about a second each), in time order, trimmed to
        ``[start_ns, end_ns)``."""
        topic = f"/{self.subject}/{sensor}/imu"
        for t, arrays, bounds in self._chunks_of(topic, "imu", start_ns, end_ns):
            for a, b in _message_slices(t, bounds, start_ns, end_ns):
                yield ImuBlock(sensor, t[a:b], *(None if x is None else x[a:b] for x in arrays))

    def iter_orientation(self, sensor: str, source: str, start_ns: int | None = None,
                         end_ns: int | None = None) -> Iterator[OrientationBlock]:
        """OrientationBlocks of one sensor and source (one per stored message), trimmed to the window."""
        topic = f"/{self.subject}/{sensor}/orientation/{source}"
        for t, arrays, bounds in self._chunks_of(topic, "orientation", start_ns, end_ns):
            q = arrays[0] if arrays[0] is not None else np.full((t.size, 4), np.nan)
            for a, b in _message_slices(t, bounds, start_ns, end_ns):
                yield OrientationBlock(sensor, source, t[a:b], q[a:b])

    def iter_events(self, track: str | None = None) -> Iterator[EventBlock]:
        """EventBlocks (of one track, or all), file by file; each channel's in time order."""
        for f in self._files:
            yield from self._file_events(f, _event_channels(f, track))

    def _file_events(self, f: _File, cids: set[int]) -> Iterator[EventBlock]:
        if not cids:
            return
        try:
            for _, _, data in chunk_reader.iter_messages(f.decoder, cids):
                yield codec.decode_events(data)
        except chunk_reader.NotFast:
            topics = [f.summary.channels[c].topic for c in cids]
            for _, _, _, data in self._iter_raw_file(f, topics, None, None):
                yield codec.decode_events(data)

    def iter_blocks(self, start_ns: int | None = None, end_ns: int | None = None, *,
                    per_chunk: bool = False) -> Iterator[ImuBlock | OrientationBlock | EventBlock]:
        """Every imu, orientation and event block (transform previews are derived data and left out: a writer
        regenerates them).  Each channel's blocks come in time order; channels interleave chunk by chunk
        (file by file, each file's events first), which is the order they were written in.

        One block per stored message (about a second), or with ``per_chunk`` one block per channel and chunk
        (thousands of samples): the same samples in the same order, with far fewer Python objects for a
        consumer that does not care where messages begin (copying, estimating)."""
        for f in self._files:
            if end_ns is not None and f.start >= end_ns:
                continue
            if start_ns is not None and f.end < int(start_ns) - self._max_block_ns:
                continue
            yield from self._file_events(f, _event_channels(f, None))
            kinds = {}
            for cid, ch in f.summary.channels.items():
                name = (f.summary.schemas.get(ch.schema_id) or _NO_SCHEMA).name
                parts = parse_topic(ch.topic)
                if parts is None:
                    continue
                if name == codec.IMU_SCHEMA:
                    kinds[cid] = ("imu", parts.sensor, "")
                elif name == codec.ORIENTATION_SCHEMA:
                    kinds[cid] = ("orientation", parts.sensor, parts.source)
            if not kinds:
                continue
            try:
                yield from self._file_blocks(f, kinds, start_ns, end_ns, per_chunk)
            except chunk_reader.NotFast:
                yield from self._slow_file_blocks(f, start_ns, end_ns)

    def _file_blocks(self, f: _File, kinds: dict[int, tuple[str, str, str]], start_ns: int | None,
                     end_ns: int | None, per_chunk: bool = False) -> Iterator[ImuBlock | OrientationBlock]:
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        chunks = [ci for ci in f.decoder.chunks_any(lo, end_ns)]
        first = True
        for ci in chunks:
            buf = f.decoder.load(ci)
            parts = []
            for cid in ci.message_index_offsets:
                if cid not in kinds:
                    continue
                kind, sensor, source = kinds[cid]
                try:
                    t, arrays, bounds = chunk_reader.decode_chunk(buf, cid, kind)
                except chunk_reader.NotFast:
                    if first:
                        raise
                    raise UserError(f"{f.path}: mixes message encodings gyrofree cannot stream") from None
                parts.append((kind, sensor, source, t, arrays, bounds))
            first = False
            for kind, sensor, source, t, arrays, bounds in parts:
                slices = _chunk_slice(t, start_ns, end_ns) if per_chunk else _message_slices(t, bounds, start_ns,
                                                                                              end_ns)
                for a, b in slices:
                    if kind == "imu":
                        yield ImuBlock(sensor, t[a:b], *(None if x is None else x[a:b] for x in arrays))
                    else:
                        yield OrientationBlock(sensor, source, t[a:b], arrays[0][a:b])

    def _slow_file_blocks(self, f: _File, start_ns: int | None, end_ns: int | None) -> Iterator[
            ImuBlock | OrientationBlock]:
        lo = None if start_ns is None else int(start_ns) - self._max_block_ns
        for _, schema, _, data in self._iter_raw_file(f, None, lo, end_ns):
            if schema == codec.IMU_SCHEMA:
                b = _trim_imu(codec.decode_imu(data), start_ns, end_ns)
                if b is not None:
                    yield b
            elif schema == codec.ORIENTATION_SCHEMA:
                o = codec.decode_orientation(data)
                sel = _window(o.t_ns, start_ns, end_ns)
                if sel is not None:
                    yield OrientationBlock(o.sensor, o.source, o.t_ns[sel], o.q[sel])

    # -- whole channels as arrays ---------------------------------------------------------------------------
    def read_imu(self, sensor: str, start_ns: int | None = None, end_ns: int | None = None) -> ImuBlock:
        """All samples of one sensor in the window, as one ImuBlock (arrays preallocated from the count)."""
        self.sensor(sensor)
        total = int(self.sensor_stats.get(sensor, {}).get("samples") or 0) if start_ns is None and end_ns is None \
            else 0
        topic = f"/{self.subject}/{sensor}/imu"
        fast = self._read_fast(topic, "imu", start_ns, end_ns, total)
        if fast is not None:
            t, arrays = fast
            return ImuBlock(sensor, t, *arrays)
        it = (ImuBlock(sensor, t[a:b], *(None if x is None else x[a:b] for x in arrays))
              for t, arrays, bounds in self._chunks_of(topic, "imu", start_ns, end_ns)
              for a, b in _chunk_slice(t, start_ns, end_ns))
        return _gather_imu(sensor, it, total)

    def read_orientation(self, sensor: str, source: str, start_ns: int | None = None,
                         end_ns: int | None = None) -> OrientationBlock:
        topic = f"/{self.subject}/{sensor}/orientation/{source}"
        fast = self._read_fast(topic, "orientation", start_ns, end_ns, 0)
        if fast is not None and fast[0].size:
            t, arrays = fast
            return OrientationBlock(sensor, source, t, arrays[0] if arrays[0] is not None
                                    else np.full((t.size, 4), np.nan))
        parts = [OrientationBlock(sensor, source, t[a:b], (arrays[0] if arrays[0] is not None
                                                            else np.full((t.size, 4), np.nan))[a:b])
                 for t, arrays, bounds in self._chunks_of(topic, "orientation", start_ns, end_ns)
                 for a, b in _chunk_slice(t, start_ns, end_ns)]
        if not parts:
            topic = f"/{self.subject}/{sensor}/orientation/{source}"
            if not self.has_channel(topic):
                raise UserError(f"{self.paths[0]}: no channel {topic}")
            return OrientationBlock(sensor, source, np.empty(0, np.int64), np.empty((0, 4)))
        return OrientationBlock(sensor, source, np.concatenate([p.t_ns for p in parts]),
                                np.concatenate([p.q for p in parts]))


def _event_channels(f: _File, track: str | None) -> set[int]:
    """Channel ids of a file's event channels (of one track, or all)."""
    out = set()
    for cid, ch in f.summary.channels.items():
        if (f.summary.schemas.get(ch.schema_id) or _NO_SCHEMA).name != codec.EVENT_SCHEMA:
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


def _trim_imu(b: ImuBlock, start_ns: int | None, end_ns: int | None) -> ImuBlock | None:
    if start_ns is None and end_ns is None:
        return b if len(b) else None
    sel = _window(b.t_ns, start_ns, end_ns)
    if sel is None:
        return None
    if sel.start == 0 and sel.stop == len(b):
        return b
    return ImuBlock(b.sensor, b.t_ns[sel], *(None if a is None else a[sel] for a in (b.acc, b.gyr, b.mag)))


def _gather_imu(sensor: str, blocks: Iterator[ImuBlock], capacity: int) -> ImuBlock:
    cap = max(capacity, 1)
    t = np.empty(cap, np.int64)
    cols: dict[str, np.ndarray | None] = {"acc": None, "gyr": None, "mag": None}
    n = 0
    for b in blocks:
        k = len(b)
        if n + k > t.size:
            new = max(2 * t.size, n + k)
            t = np.resize(t, new)
            for ch, arr in cols.items():
                if arr is not None:
                    grown = np.full((new, 3), np.nan)
                    grown[:n] = arr[:n]
                    cols[ch] = grown
        t[n : n + k] = b.t_ns
        for ch in cols:
            src = getattr(b, ch)
            if src is None:
                if cols[ch] is not None:
                    cols[ch][n : n + k] = np.nan
                continue
            if cols[ch] is None:
                cols[ch] = np.full((t.size, 3), np.nan)
            cols[ch][n : n + k] = src
        n += k
    return ImuBlock(sensor, t[:n].copy() if n < t.size else t,
                    *(None if cols[c] is None else cols[c][:n] for c in ("acc", "gyr", "mag")))
