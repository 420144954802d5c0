"""A fast MCAP writer for the archive: chunked, zstd, message indexes, summary, statistics and CRCs.

The ``mcap`` package's :class:`mcap.writer.Writer` builds every message record through a dataclass and a
``BytesIO`` stream, about 15–30 µs per message, which limited the archive to ~0.5·10⁶ samples/s.  This
writer produces the same file layout (MCAP spec, https://mcap.dev/spec) with one ``struct.pack`` per
message into a ``bytearray``; chunks are compressed on a worker thread (zstd releases the GIL) while the
next chunk is built.  The summary section reuses the record classes of ``mcap.records``.

Layout written: magic, Header, then per chunk ``Chunk`` (holding any Schema and Channel records first seen
in it, then its Messages) followed by its ``MessageIndex`` records; Metadata and Attachment records
between chunks; DataEnd; summary (Schemas, Channels, Statistics, ChunkIndexes, AttachmentIndexes,
MetadataIndexes, SummaryOffsets); Footer; magic.  Everything before the chunk being built is on disk
(``flush`` after every chunk), so a killed writer leaves a file whose complete chunks are readable.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from toolkit.thread_pool import available_cores

MAGIC = b"\x89MCAP0\r\n"
ZSTD_LEVEL = 3
"""zstd level of the chunks, chosen on the real files (docs/archive.md, "Measured sizes"): with archive v2's
scaled-integer columns, level 3 against -3 gives 0.89 of the size on the MTw demo trial, 0.74 on BROAD 02
and 0.88 on a simulated recording, at about the same write time; levels 6 and 9 save under 2 % more
(7-9 % on BROAD) and cost up to twice the compression time."""

_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MSG_HEAD_LEN = 22  # record body bytes before the message data
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, length, start, end, uncompressed size, uncompressed crc


class _Chunk:
    """A chunk being built: its records, message index (flat ``[t, offset, ...]`` per channel), time span
    and the schemas already written into it."""

    __slots__ = ("buf", "index", "t_min", "t_max", "schemas")

    def __init__(self) -> None:
        self.buf = bytearray()
        self.index: dict[int, list[int]] = {}
        self.t_min: int | None = None
        self.t_max = 0
        self.schemas: set[int] = set()


class McapWriter:
    """Write one MCAP file to a binary stream.

    Channels are registered with a ``group`` (the archive uses the sensor name): each group fills its own
    chunks, so reading one sensor decompresses only that sensor's chunks.  Chunks of different groups may
    overlap in time, which MCAP allows (readers merge them by log time through the chunk index).

    ``on_chunk`` is called after each chunk is written (the archive writer flushes the file there);
    ``before_round`` before the chunks are closed (the archive writer encodes the blocks it holds).
    ``threads``: compress each chunk on a thread while the next fills (default: when
    :func:`toolkit.thread_pool.available_cores` is more than 1).
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 4 * 1024 * 1024, zstd_level: int = ZSTD_LEVEL,
                 on_chunk: Callable[[], None] | None = None, before_round: Callable[[], None] | None = None,
                 threads: bool | None = None):
        self._out = stream
        self._chunk_size = chunk_size
        self._level = zstd_level
        self._on_chunk = on_chunk
        self._before_round = before_round
        self._in_round = False
        threads = available_cores() > 1 if threads is None else threads
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mcap-zstd") if threads else None
        self._pending: Future | None = None
        self._pending_meta: tuple | None = None
        self._pos = 0
        self._crc = 0
        self._schemas: dict[int, Schema] = {}
        self._schema_records: dict[int, bytes] = {}
        self._channels: dict[int, Channel] = {}
        self._channel_group: dict[int, str] = {}
        self._chunks: dict[str, _Chunk] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._n_messages = 0
        self._t_min: int | None = None
        self._t_max = 0

    # -- low level -----------------------------------------------------------------------------------------
    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self._out.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _write_record(self, record) -> int:  # noqa: ANN001 - an mcap.records record
        """Write a record outside chunks; returns its length in bytes."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._write(data)
        return len(data)

    def room(self, group: str) -> int:
        """Bytes that can still go into ``group``'s chunk before it is full (and every chunk is closed)."""
        c = self._chunks.get(group)
        return self._chunk_size - (len(c.buf) if c is not None else 0)

    def _chunk(self, group: str) -> _Chunk:
        c = self._chunks.get(group)
        if c is None:
            c = self._chunks[group] = _Chunk()
        return c

    # -- records -------------------------------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        schema = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = schema
        b = RecordBuilder()
        schema.write(b)
        self._schema_records[sid] = b.end()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None, group: str = "") -> int:
        """A new channel; its Schema (again, if needed) and Channel records go into its group's chunk."""
        cid = len(self._channels) + 1
        channel = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata or {}))
        self._channels[cid] = channel
        self._channel_group[cid] = group
        self._counts[cid] += 0
        c = self._chunk(group)
        if schema_id and schema_id not in c.schemas:
            c.buf += self._schema_records[schema_id]
            c.schemas.add(schema_id)
        b = RecordBuilder()
        channel.write(b)
        c.buf += b.end()
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        group = self._channel_group[channel_id]
        c = self._chunk(group)
        buf = c.buf
        idx = c.index.setdefault(channel_id, [])
        idx.append(log_time)
        idx.append(len(buf))
        buf += _MSG_HEAD.pack(5, _MSG_HEAD_LEN + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        self._counts[channel_id] += 1
        if c.t_min is None or log_time < c.t_min:
            c.t_min = log_time
        if log_time > c.t_max:
            c.t_max = log_time
        self._after_add(group, c)

    def add_records(self, channel_id: int, records: bytes, offsets: np.ndarray, log_times: np.ndarray) -> None:
        """Append ready-made Message records of one channel (``offsets`` into ``records``, their log times)."""
        if len(offsets) == 0:
            return
        group = self._channel_group[channel_id]
        c = self._chunk(group)
        buf = c.buf
        idx = c.index.setdefault(channel_id, [])
        pairs = np.empty((len(offsets), 2), dtype=np.int64)
        pairs[:, 0] = log_times
        pairs[:, 1] = offsets + len(buf)
        idx.extend(pairs.ravel().tolist())
        buf += records
        self._counts[channel_id] += len(offsets)
        lo, hi = int(log_times.min()), int(log_times.max())
        if c.t_min is None or lo < c.t_min:
            c.t_min = lo
        if hi > c.t_max:
            c.t_max = hi
        self._after_add(group, c)

    def _after_add(self, group: str, c: _Chunk) -> None:
        if len(c.buf) >= self._chunk_size:
            self._round()
        elif self._pending is not None and self._pending.done():
            self._drain()  # a compressed chunk is ready: put it on disk now, not when the next one is

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush_chunk()
        offset = self._pos
        length = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self.flush_chunk()
        offset = self._pos
        length = self._write_record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                               media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=length, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    # -- chunks --------------------------------------------------------------------------------------------
    def _round(self) -> None:
        """One group's chunk is full: close the chunks of *every* group together (after ``before_round``
        has pushed data held upstream into them), so that everything written before this point reaches the
        disk at once — a crash never leaves one sensor's data only in a chunk that was still being built."""
        if self._in_round:
            return
        self._in_round = True
        try:
            if self._before_round is not None:
                self._before_round()
            self._close_chunks()
        finally:
            self._in_round = False

    def flush_chunk(self) -> None:
        """Close every chunk being built (those holding messages) and write them."""
        self._close_chunks()
        self._drain()

    def _close_chunks(self) -> None:
        jobs = []
        for group in list(self._chunks):
            c = self._chunks[group]
            if not c.index:
                continue
            del self._chunks[group]
            jobs.append((c.buf, (c.t_min, c.t_max, c.index)))  # (the chunk is gone: its buffer, not a copy)
            self._n_messages += sum(len(v) // 2 for v in c.index.values())
            self._t_min = c.t_min if self._t_min is None else min(self._t_min, c.t_min)
            self._t_max = max(self._t_max, c.t_max)
        if not jobs:
            return
        self._drain()
        if self._pool is None:
            for data, meta in jobs:
                self._write_chunk(data, self._compress(data), meta)
            return
        self._pending = self._pool.submit(lambda: [self._compress(d) for d, _ in jobs])
        self._pending_meta = jobs

    def _compress(self, data: bytes | bytearray) -> tuple[bytes, int]:
        return zstandard.ZstdCompressor(level=self._level).compress(data), zlib.crc32(data)

    def _drain(self) -> None:
        """Write the chunks being compressed, if any."""
        if self._pending is None:
            return
        results = self._pending.result()
        jobs = self._pending_meta
        self._pending = self._pending_meta = None
        for (data, meta), result in zip(jobs, results, strict=True):
            self._write_chunk(data, result, meta)

    def _write_chunk(self, data: bytes | bytearray, compressed: tuple[bytes, int], meta: tuple) -> None:
        comp, crc = compressed
        t0, t1, index = meta
        start = self._pos
        compression = b"zstd"
        body_len = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(comp)
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, body_len, t0, t1, len(data), crc)
        self._write(head + struct.pack("<I", len(compression)) + compression + struct.pack("<Q", len(comp)))
        self._write(comp)
        chunk_len = self._pos - start
        offsets: dict[int, int] = {}
        mi_start = self._pos
        parts = []
        pos = mi_start
        for cid, flat in index.items():
            arr = np.asarray(flat, dtype=np.uint64).reshape(-1, 2)
            order = np.argsort(arr[:, 0], kind="stable")  # index entries sorted by log time (spec)
            entries = arr[order].astype("<u8").tobytes()
            rec = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), cid, len(entries)) + entries
            offsets[cid] = pos
            pos += len(rec)
            parts.append(rec)
        self._write(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=start, chunk_length=chunk_len,
            message_index_offsets=offsets, message_index_length=self._pos - mi_start, compression="zstd",
            compressed_size=len(comp), uncompressed_size=len(data)))
        if self._on_chunk is not None:
            self._on_chunk()

    # -- finishing -----------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Write the last chunks, DataEnd, the summary and the footer (the stream stays open)."""
        self.flush_chunk()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        self._write_record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list) -> None:
            start = b.count
            for r in records:
                r.write(b)
            if records or opcode == Opcode.STATISTICS:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=b.count - start))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        stats = Statistics(
            message_count=self._n_messages, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes), metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes), message_start_time=self._t_min or 0,
            message_end_time=self._t_max, channel_message_counts=dict(self._counts))
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._out.write(summary)
        self._out.write(footer_head + struct.pack("<I", crc))
        self._out.write(MAGIC)
        self._pos += len(summary) + len(footer_head) + 4 + len(MAGIC)

    def abort(self) -> None:
        """Stop the compressor thread without writing anything more."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
