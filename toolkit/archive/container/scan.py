"""A sequential walk over an MCAP file's records that survives damage.

:func:`scan` reads the file record by record from the start (never trusting the summary or the footer),
checks every CRC the file carries (chunk contents, attachments, the data section and the summary) and
reports what it holds and where it stops being readable: a file cut short by a crash, a bad chunk in the
middle of an otherwise sound file, an MCAP file written by another tool.  The records inside a chunk are
listed by the same walker the reader uses (:func:`toolkit.archive.container.records.walk`).

Memory is bounded by the largest single record (a chunk, a few MiB; or an attachment), never by the file.
"""

from __future__ import annotations

import hashlib
import io
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema, Statistics

from toolkit.archive.container.chunks import decompress
from toolkit.archive.container.records import walk
from toolkit.inputs import open_input

MAGIC = b"\x89MCAP0\r\n"
_PREFIX = struct.Struct("<BQ")
_MAX_RECORD = 1 << 32
"""Records longer than 4 GiB are taken as damage (the length field is garbage), not allocated."""


@dataclass
class ChunkReport:
    """One chunk record: where it is, what it claims, whether its contents check out."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    compression: str
    messages: int = 0
    crc: str = "ok"
    """``ok`` (CRC matches), ``none`` (no CRC written, contents parsed) or ``bad`` (damaged, unusable)."""
    error: str = ""

    @property
    def usable(self) -> bool:
        return self.crc != "bad"


@dataclass
class AttachmentReport:
    offset: int
    name: str
    media_type: str
    size: int
    crc: str
    """``ok``, ``none`` or ``bad``."""
    sha256: str = ""
    log_time: int = 0
    create_time: int = 0


@dataclass
class ScanReport:
    """What :func:`scan` found in one file."""

    path: Path
    size: int
    mcap: bool = False
    """The file starts with the MCAP magic."""
    profile: str = ""
    library: str = ""
    chunks: list[ChunkReport] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[AttachmentReport] = field(default_factory=list)
    messages_per_channel: dict[int, int] = field(default_factory=dict)
    """Messages found in usable chunks (and outside chunks), per channel id."""
    statistics: Statistics | None = None
    data_end: bool = False
    data_crc: str = "none"
    footer: bool = False
    summary_crc: str = "none"
    end_magic: bool = False
    readable_until: int = 0
    """Offset of the first byte that is not part of a complete, parseable record."""
    problems: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        """Footer and closing magic present: the writer finished the file."""
        return self.footer and self.end_magic

    @property
    def bad_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if not c.usable]

    @property
    def messages(self) -> int:
        return sum(self.messages_per_channel.values())

    def metadata_record(self, name: str) -> dict[str, str] | None:
        """The first metadata record called ``name``, or None."""
        for n, rec in self.metadata:
            if n == name:
                return rec
        return None

    def topic_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, n in self.messages_per_channel.items():
            ch = self.channels.get(cid)
            topic = ch.topic if ch else f"(unknown channel {cid})"
            out[topic] = out.get(topic, 0) + n
        return dict(sorted(out.items()))

    def time_span(self) -> tuple[int, int] | None:
        good = [c for c in self.chunks if c.usable and c.messages]
        if not good:
            return None
        return min(c.start_ns for c in good), max(c.end_ns for c in good)


class _Reader:
    """A file read sequentially, with a running CRC over every byte consumed."""

    def __init__(self, fh: BinaryIO):
        self.fh = fh
        self.pos = 0
        self.crc = 0

    def read(self, n: int) -> bytes:
        data = self.fh.read(n)
        self.pos += len(data)
        self.crc = zlib.crc32(data, self.crc)
        return data


def _parse(body: bytes, parse: Callable[[ReadDataStream], Any]) -> Any:
    return parse(ReadDataStream(io.BytesIO(body)))


def iter_chunk_records(data: bytes) -> Iterator[Schema | Channel | Message]:
    """The schema, channel and message records inside a decompressed chunk (others are skipped); a chunk
    whose records run past its end raises ValueError."""
    table = walk(data)
    if not table.complete:
        raise ValueError("chunk contents end inside a record")
    for op, start, length in zip(table.ops.tolist(), table.starts.tolist(), table.lengths.tolist(), strict=True):
        body = data[start : start + length]
        if op == Opcode.SCHEMA:
            yield _parse(body, Schema.read)
        elif op == Opcode.CHANNEL:
            yield _parse(body, Channel.read)
        elif op == Opcode.MESSAGE:
            yield _parse(body, lambda s, ln=length: Message.read(s, ln))


def chunk_messages(records: Iterable[Schema | Channel | Message], schemas: dict[int, Schema],
                   channels: dict[int, Channel]) -> Iterator[Message]:
    """The Message records among a chunk's ``records``, in file order; its Schema and Channel records go into
    ``schemas`` and ``channels`` by id as they come (the first of an id is kept), so every message's channel
    is known by the time it is yielded."""
    for rec in records:
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            channels.setdefault(rec.id, rec)
        else:
            yield rec


def scan(path: str | Path, on_chunk: Callable[[ChunkReport, list[Schema | Channel | Message]], None] | None = None,
         on_attachment: Callable[[AttachmentReport, bytes], None] | None = None) -> ScanReport:
    """Walk ``path`` record by record and report what it holds.

    ``on_chunk`` is called with each usable chunk and its records (in file order), so a caller can copy
    them (``gyrofree doctor --recover``) without a second pass; ``on_attachment`` likewise with each sound
    attachment and its bytes (nothing is kept, so memory stays bounded by the largest record).  Damage is reported in
    :attr:`ScanReport.problems`, never raised; only a file that cannot be opened raises
    :class:`~toolkit.errors.UserError`.
    """
    path = Path(path)
    with open_input(path, ", not an MCAP file") as fh:
        size = path.stat().st_size
        rep = ScanReport(path=path, size=size)
        r = _Reader(fh)
        head = r.read(len(MAGIC))
        if head != MAGIC:
            rep.problems.append("empty file (0 bytes)" if size == 0 else
                                "not an MCAP file (it does not start with the MCAP magic bytes)")
            return rep
        rep.mcap = True
        rep.readable_until = r.pos
        summary_crc_start: int | None = None
        while True:
            start = r.pos
            crc_before = r.crc
            prefix = r.read(_PREFIX.size)
            if not prefix:
                rep.problems.append(f"file ends at byte {start} without a footer (truncated, or still being "
                                    "written)")
                break
            if len(prefix) < _PREFIX.size:
                rep.problems.append(f"file ends inside a record header at byte {start}")
                break
            op, length = _PREFIX.unpack(prefix)
            if length > _MAX_RECORD:
                rep.problems.append(f"record at byte {start} claims {length} bytes: damaged from here on")
                break
            if op == Opcode.FOOTER:
                # The summary CRC covers the summary section and the footer's first fields.
                body = r.read(length)
                if len(body) < length:
                    rep.problems.append(f"file ends inside the footer at byte {start}")
                    break
                footer = _parse(body, Footer.read)
                rep.footer = True
                if footer.summary_crc:
                    covered_from = summary_crc_start if summary_crc_start is not None else start
                    crc = _crc32_range(fh, covered_from, start + _PREFIX.size + 16 - covered_from)
                    fh.seek(r.pos)
                    rep.summary_crc = "ok" if crc == footer.summary_crc else "bad"
                    if rep.summary_crc == "bad":
                        rep.problems.append("summary section CRC does not match (index and statistics damaged)")
                rep.readable_until = r.pos
                tail = r.read(len(MAGIC))
                rep.end_magic = tail == MAGIC
                if not rep.end_magic:
                    rep.problems.append("closing MCAP magic missing after the footer")
                else:
                    rep.readable_until = r.pos
                    extra = size - r.pos
                    if extra:
                        rep.problems.append(f"{extra} bytes after the closing magic")
                break
            body = r.read(length)
            if len(body) < length:
                what = "a chunk" if op == Opcode.CHUNK else f"a record (opcode 0x{op:02x})"
                rep.problems.append(f"file ends inside {what} that starts at byte {start} "
                                    f"({len(body)} of {length} bytes present): truncated")
                break
            try:
                _record(rep, op, body, start, crc_before, on_chunk, on_attachment)
            except _Damage as e:
                rep.problems.append(str(e))
                if e.fatal:
                    break
            if op == Opcode.DATA_END:
                summary_crc_start = r.pos
            rep.readable_until = r.pos
    return rep


def _crc32_range(fh: BinaryIO, start: int, n: int) -> int:
    """CRC32 of the ``n`` bytes of ``fh`` from ``start`` (fewer at the end of the file), read in 1 MiB pieces."""
    fh.seek(start)
    crc = 0
    while n > 0:
        piece = fh.read(min(n, 1 << 20))
        if not piece:
            break
        crc = zlib.crc32(piece, crc)
        n -= len(piece)
    return crc


_FOOTER = struct.Struct("<BQQQI")
"""A Footer record: opcode, length (20), summary_start, summary_offset_start, summary_crc."""


def summary_crc_matches(fh: BinaryIO) -> bool | None:
    """Whether the footer's summary CRC matches the summary section (channels, schemas, index, statistics):
    the check :func:`scan` makes, for a reader that trusts the summary.  ``None`` when the file ends in no
    footer, or its footer gives no summary or no CRC (0).  Reads the summary once; keeps ``fh``'s position."""
    here = fh.tell()
    try:
        end = fh.seek(0, io.SEEK_END)
        at = end - len(MAGIC) - _FOOTER.size
        if at < len(MAGIC):
            return None
        fh.seek(at)
        raw = fh.read(_FOOTER.size)
        if len(raw) < _FOOTER.size:
            return None
        op, length, summary_start, _, crc = _FOOTER.unpack(raw)
        if op != Opcode.FOOTER or length != _FOOTER.size - _PREFIX.size or not crc or not 0 < summary_start <= at:
            return None
        # the CRC covers the summary section and the footer up to (not including) summary_crc
        return _crc32_range(fh, summary_start, at + _FOOTER.size - 4 - summary_start) == crc
    finally:
        fh.seek(here)


class _Damage(Exception):
    def __init__(self, message: str, fatal: bool = False):
        super().__init__(message)
        self.fatal = fatal


def _record(rep: ScanReport, op: int, body: bytes, start: int, crc_before: int,
            on_chunk: Callable[[ChunkReport, list[Any]], None] | None,
            on_attachment: Callable[[AttachmentReport, bytes], None] | None) -> None:
    try:
        if op == Opcode.HEADER:
            h = _parse(body, Header.read)
            rep.profile, rep.library = h.profile, h.library
        elif op == Opcode.CHUNK:
            _chunk(rep, body, start, on_chunk)
        elif op == Opcode.SCHEMA:
            s = _parse(body, Schema.read)
            rep.schemas.setdefault(s.id, s)
        elif op == Opcode.CHANNEL:
            c = _parse(body, Channel.read)
            rep.channels.setdefault(c.id, c)
        elif op == Opcode.MESSAGE:
            m = _parse(body, lambda s: Message.read(s, len(body)))
            rep.messages_per_channel[m.channel_id] = rep.messages_per_channel.get(m.channel_id, 0) + 1
        elif op == Opcode.METADATA:
            m = _parse(body, Metadata.read)
            rep.metadata.append((m.name, dict(m.metadata)))
        elif op == Opcode.ATTACHMENT:
            a = _parse(body, Attachment.read)
            (stored,) = struct.unpack_from("<I", body, len(body) - 4)
            crc = "none" if stored == 0 else ("ok" if zlib.crc32(body[:-4]) == stored else "bad")
            digest = hashlib.sha256(a.data).hexdigest() if crc != "bad" else ""
            ar = AttachmentReport(start, a.name, a.media_type, len(a.data), crc, digest, a.log_time, a.create_time)
            rep.attachments.append(ar)
            if on_attachment is not None and crc != "bad":
                on_attachment(ar, a.data)
            if crc == "bad":
                rep.problems.append(f"attachment {a.name!r} at byte {start}: CRC does not match")
        elif op == Opcode.DATA_END:
            rep.data_end = True
            (stored,) = struct.unpack_from("<I", body, 0)
            if stored:
                rep.data_crc = "ok" if stored == crc_before else "bad"
                if rep.data_crc == "bad":
                    rep.problems.append("data section CRC does not match (some bytes before the summary changed)")
        elif op == Opcode.STATISTICS:
            rep.statistics = _parse(body, Statistics.read)
    except _Damage:
        raise
    except Exception as e:  # a record whose fields do not parse: damage, keep walking
        raise _Damage(f"record (opcode 0x{op:02x}) at byte {start} does not parse: {type(e).__name__}: {e}") from None


def _chunk(rep: ScanReport, body: bytes, start: int,
           on_chunk: Callable[[ChunkReport, list[Any]], None] | None) -> None:
    try:
        chunk = _parse(body, Chunk.read)
    except Exception as e:
        rep.chunks.append(ChunkReport(start, len(body), 0, 0, "?", crc="bad", error=f"header: {e}"))
        raise _Damage(f"chunk at byte {start}: its header does not parse") from None
    cr = ChunkReport(start, len(body), chunk.message_start_time, chunk.message_end_time, chunk.compression)
    rep.chunks.append(cr)
    try:
        data, cr.crc = decompress(chunk.compression, chunk.data, chunk.uncompressed_size, chunk.uncompressed_crc)
        records = list(iter_chunk_records(data))
    except Exception as e:
        cr.crc, cr.error = "bad", f"{type(e).__name__}: {e}" if not isinstance(e, ValueError) else str(e)
        raise _Damage(f"chunk {len(rep.chunks)} at byte {start} is damaged ({cr.error}); its messages are lost") \
            from None
    for rec in chunk_messages(records, rep.schemas, rep.channels):
        cr.messages += 1
        rep.messages_per_channel[rec.channel_id] = rep.messages_per_channel.get(rec.channel_id, 0) + 1
    if on_chunk is not None:
        on_chunk(cr, records)


