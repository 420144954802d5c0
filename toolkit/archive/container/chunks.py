"""Chunks of an MCAP file: selected through the summary's chunk index, read with one ``read`` each,
decompressed and CRC-checked (:func:`decompress`, also used by the sequential scan), then walked by
:func:`toolkit.archive.container.records.walk`.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO, Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from toolkit.archive.container.records import RecordTable, walk
from toolkit.errors import UserError

_CHUNK_FIXED = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, crc
_DCTX = zstandard.ZstdDecompressor()


class ChunkError(ValueError):
    """A chunk that does not decompress, has the wrong size or fails its CRC."""


def decompress(compression: str, payload: bytes | memoryview, uncompressed_size: int, crc: int) -> tuple[bytes, str]:
    """A chunk's records, and its CRC state: ``ok`` (checked) or ``none`` (no CRC written).

    Raises :class:`ChunkError` for an unknown compression, a payload that does not decompress to
    ``uncompressed_size`` bytes, or contents that fail the CRC."""
    try:
        if compression == "zstd":
            data = _DCTX.decompress(payload, max_output_size=uncompressed_size)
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

    def load(self, ci: Any) -> NDArray[np.uint8]:
        """The uncompressed records of a chunk, CRC checked; damage is a :class:`UserError`."""
        where = f"chunk at offset {ci.chunk_start_offset}"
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
            data, _ = decompress(compression, memoryview(raw)[p : p + rlen], usize, crc)
        except (struct.error, UnicodeDecodeError, ValueError) as e:
            raise UserError(f"{self.path}: damaged archive ({where}: {e}); `gyrofree doctor` reports what it "
                            "holds and `--recover` rescues the sound chunks") from None
        return np.frombuffer(data, dtype=np.uint8)

    def records(self, ci: Any) -> RecordTable:
        """The record table of a chunk; a chunk whose records run past its end is damage."""
        table = walk(self.load(ci))
        if not table.complete:
            raise UserError(f"{self.path}: damaged archive (chunk at offset {ci.chunk_start_offset}: its records "
                            "end early); `gyrofree doctor` reports what it holds and `--recover` rescues the sound "
                            "chunks")
        return table
