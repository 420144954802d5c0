"""Chunks of an MCAP file: selected through the summary's chunk index, read with one ``read`` each,
decompressed and CRC-checked (:func:`decompress`, also used by the sequential scan), then walked by
:func:`toolkit.archive.container.records.walk`.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from typing import IO, Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from toolkit.archive.container.records import RecordTable, walk
from toolkit.errors import UserError
from toolkit.thread_pool import LazyThreadPool, available_cores

_CHUNK_FIXED = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, crc
_local = threading.local()


def _dctx() -> zstandard.ZstdDecompressor:
    """This thread's zstd decompressor (one is not safe to share between threads)."""
    d = getattr(_local, "dctx", None)
    if d is None:
        d = _local.dctx = zstandard.ZstdDecompressor()
    return d



_CHUNK_POOL = LazyThreadPool(2, "gyrofree-chunk")
"""Threads that check CRCs and decompress ahead of the decoder."""


class ChunkError(ValueError):
    """A chunk that does not decompress, has the wrong size or fails its CRC."""


def decompress(compression: str, payload: bytes | memoryview, uncompressed_size: int, crc: int) -> tuple[bytes, str]:
    """A chunk's records, and its CRC state: ``ok`` (checked) or ``none`` (no CRC written).

    Raises :class:`ChunkError` for an unknown compression, a payload that does not decompress to
    ``uncompressed_size`` bytes, or contents that fail the CRC."""
    try:
        if compression == "zstd":
            data = _dctx().decompress(payload, max_output_size=uncompressed_size)
        elif compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(bytes(payload))
        elif compression == "":
            data = bytes(payload)
        else:
            raise ChunkError(f"unknown chunk compression {compression!r}")
    except (zstandard.ZstdError, RuntimeError) as e:
        raise ChunkError(f"{type(e).__name__}: {e}") from None
    if len(data) != uncompressed_size:
        raise ChunkError(f"decompressed to {len(data)} bytes, the chunk says {uncompressed_size}")
    if crc == 0:
        return data, "none"
    if zlib.crc32(data) != crc:
        raise ChunkError("CRC of the chunk's contents does not match")
    return data, "ok"


class ChunkDecoder:
    """Decompressed chunks of one open MCAP file, located through its summary."""

    def __init__(self, fh: IO[bytes], summary: Any, path: Any):
        self.fh = fh
        self.summary = summary
        self.path = path
        self.by_offset = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def chunks(self, lo: int | None, hi: int | None, channel_ids: set[int] | None = None) -> list[Any]:
        """Chunk indexes with messages in ``[lo, hi)`` (None: unbounded), of some channels (None: any), in
        file order (which for one channel is time order: a writer writes one channel's blocks in order)."""
        return [ci for ci in self.by_offset
                if not (hi is not None and ci.message_start_time >= hi)
                and not (lo is not None and ci.message_end_time < lo)
                and (channel_ids is None or not channel_ids.isdisjoint(ci.message_index_offsets))]

    def _damage(self, ci: Any, e: Exception) -> UserError:
        return UserError(f"{self.path}: damaged archive (chunk at offset {ci.chunk_start_offset}: {e}); `gyrofree "
                         "doctor` reports what it holds and `--recover` rescues the sound chunks")

    def _read(self, ci: Any) -> tuple[str, memoryview, int, int]:
        """A chunk's compression, compressed records, uncompressed size and CRC (one ``read``)."""
        try:
            self.fh.seek(ci.chunk_start_offset)
            raw = self.fh.read(ci.chunk_length)
            op, _, _, _, usize, crc = _CHUNK_FIXED.unpack_from(raw, 0)
            if op != 0x06:
                raise UserError(f"{self.path}: damaged archive (no chunk record at offset {ci.chunk_start_offset}); "
                                "`gyrofree doctor` reports what it holds")
            (clen,) = struct.unpack_from("<I", raw, _CHUNK_FIXED.size)
            p = _CHUNK_FIXED.size + 4
            compression = raw[p : p + clen].decode()
            p += clen
            (rlen,) = struct.unpack_from("<Q", raw, p)
            p += 8
        except (struct.error, UnicodeDecodeError, ValueError) as e:
            raise self._damage(ci, e) from None
        return compression, memoryview(raw)[p : p + rlen], usize, crc

    def _inflate(self, ci: Any, raw: tuple[str, memoryview, int, int]) -> bytes:
        try:
            data, _ = decompress(raw[0], raw[1], raw[2], 0)
        except ChunkError as e:
            raise self._damage(ci, e) from None
        return data

    def load(self, ci: Any) -> NDArray[np.uint8]:
        """The uncompressed records of a chunk, CRC checked; damage is a :class:`UserError`."""
        raw = self._read(ci)
        data = self._inflate(ci, raw)
        if raw[3] and zlib.crc32(data) != raw[3]:
            raise self._damage(ci, ChunkError("CRC of the chunk's contents does not match"))
        return np.frombuffer(data, dtype=np.uint8)

    def tables(self, cis: list[Any]) -> Iterator[tuple[Any, RecordTable, Callable[[], None]]]:
        """``(chunk index, record table, confirm)`` of each chunk in turn.  While the caller decodes a chunk, its
        CRC is computed on a thread (zlib releases the GIL; here when :func:`available_cores` is 1); the
        caller calls ``confirm()`` before it uses what it decoded (it raises on a CRC mismatch), and a damaged
        table is reported as the CRC's error when the CRC is what failed.  Decompression stays on the caller's thread:
        decompressing the next chunk on a pool thread put each chunk's buffer in that thread's malloc arena,
        and a day-long ``process`` then peaked 18 % above an hour-long one (tests/test_streaming_memory.py)."""
        pool = _CHUNK_POOL.get() if available_cores() > 1 else None
        for ci in cis:
            raw = self._read(ci)
            data = self._inflate(ci, raw)
            crc: Future[int] | int | None = None
            if raw[3]:
                crc = pool.submit(zlib.crc32, data) if pool is not None else zlib.crc32(data)

            def confirm(crc: Future[int] | int | None = crc, want: int = raw[3], ci: Any = ci) -> None:
                if crc is not None and (crc if isinstance(crc, int) else crc.result()) != want:
                    raise self._damage(ci, ChunkError("CRC of the chunk's contents does not match"))

            table = walk(np.frombuffer(data, dtype=np.uint8))
            if not table.complete:
                confirm()
                raise self._damage(ci, ChunkError("its records end early"))
            yield ci, table, confirm

    def records(self, ci: Any) -> RecordTable:
        """The record table of a chunk; a chunk whose records run past its end is damage."""
        table = walk(self.load(ci))
        if not table.complete:
            raise UserError(f"{self.path}: damaged archive (chunk at offset {ci.chunk_start_offset}: its records "
                            "end early); `gyrofree doctor` reports what it holds and `--recover` rescues the sound "
                            "chunks")
        return table
