"""Fast reading of block channels: whole MCAP chunks decoded into numpy by a compiled kernel.

The ``mcap`` package's reader builds a Python object per record of every chunk it opens (including the
records of other channels), about 1.3·10⁶ samples/s.  Here the chunk index in the summary selects the
chunks that hold a channel in a time window; each chunk is read with one ``read``, its CRC checked,
decompressed with zstd and walked by :func:`toolkit.archive.fastcodec.decode_samples`, which copies the
channel's packed columns into preallocated arrays.  Chunks are visited in file order, which for one
channel is time order (a writer writes one sensor's blocks in time order).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from typing import IO, Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from toolkit.archive import fastcodec
from toolkit.errors import UserError

_CHUNK_FIXED = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, crc


class NotFast(Exception):
    """The chunk or message layout is one the compiled path does not handle (lz4, unpacked fields)."""


class ChunkDecoder:
    """Decompressed chunks of one open MCAP file, located through its summary."""

    def __init__(self, fh: IO[bytes], summary: Any, path: Any):
        self.fh = fh
        self.summary = summary
        self.path = path
        self._dctx = zstandard.ZstdDecompressor()
        self._by_offset = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def chunks(self, channel_id: int, lo: int | None, hi: int | None) -> list[Any]:
        """Chunk indexes holding ``channel_id`` with messages in ``[lo, hi)`` (None: unbounded), file order."""
        out = []
        for ci in self._by_offset:
            if channel_id not in ci.message_index_offsets:
                continue
            if hi is not None and ci.message_start_time >= hi:
                continue
            if lo is not None and ci.message_end_time < lo:
                continue
            out.append(ci)
        return out

    def chunks_any(self, lo: int | None, hi: int | None) -> list[Any]:
        """Chunk indexes with messages in ``[lo, hi)``, file order."""
        return [ci for ci in self._by_offset
                if not (hi is not None and ci.message_start_time >= hi) and not (lo is not None
                                                                                 and ci.message_end_time < lo)]

    def load(self, ci: Any) -> NDArray[np.uint8]:
        """The uncompressed records of a chunk, CRC checked."""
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
            payload = memoryview(raw)[p : p + rlen]
            if compression == "zstd":
                data = self._dctx.decompress(payload, max_output_size=usize)
            elif compression == "":
                data = bytes(payload)
            else:
                raise NotFast(compression)
        except (struct.error, zstandard.ZstdError, UnicodeDecodeError, ValueError) as e:
            raise UserError(f"{self.path}: damaged archive (chunk at offset {ci.chunk_start_offset}: "
                            f"{type(e).__name__}: {e}); `gyrofree doctor` reports what it holds and `--recover` "
                            "rescues the sound chunks") from None
        if len(data) != usize or (crc and zlib.crc32(data) != crc):
            raise UserError(f"{self.path}: damaged archive (chunk at offset {ci.chunk_start_offset} fails its CRC "
                            "check); `gyrofree doctor` reports what it holds and `--recover` rescues the sound chunks")
        return np.frombuffer(data, dtype=np.uint8)


def decode_chunk(buf: NDArray[np.uint8], channel_id: int, kind: str) -> tuple[
        NDArray[np.int64], list[NDArray[np.float64] | None], NDArray[np.int64]]:
    """``(t_ns, [arrays], bounds)`` of one channel in one decompressed chunk: ``imu`` -> acc, gyr, mag
    (n, 3) or None when absent; ``orientation`` -> q (n, 4); message ``k`` is rows
    ``bounds[k]:bounds[k+1]``."""
    if kind == "imu":
        tf, fmap, widths = fastcodec.IMU_TIME_FIELD, fastcodec.IMU_FIELDS, (3, 3, 3)
    else:
        tf, fmap, widths = fastcodec.ORIENTATION_TIME_FIELD, fastcodec.ORIENTATION_FIELDS, (4,)
    n, msgs = fastcodec.count_samples(buf, channel_id, tf)
    if n < 0:
        raise NotFast("not length-delimited")
    t = np.empty(n, dtype=np.int64)
    arrays = [np.empty((n, w), dtype=np.float64) for w in widths]
    seen = np.zeros(len(widths), dtype=np.bool_)
    bounds = np.zeros(msgs + 1, dtype=np.int64)
    end = fastcodec.decode_samples(buf, channel_id, tf, fmap, t.view(np.uint64),
                                   tuple(a.view(np.uint64) for a in arrays), 0, seen, bounds)
    if end != n:
        raise NotFast("columns of unequal length")
    return t, [a if seen[k] else None for k, a in enumerate(arrays)], bounds


def iter_channel(dec: ChunkDecoder, channel_id: int, kind: str, lo: int | None, hi: int | None) -> Iterator[
        tuple[NDArray[np.int64], list[NDArray[np.float64] | None], NDArray[np.int64]]]:
    """Per chunk: the channel's samples in it and its message bounds (not yet trimmed to a window)."""
    for ci in dec.chunks(channel_id, lo, hi):
        t, arrays, bounds = decode_chunk(dec.load(ci), channel_id, kind)
        if t.size:
            yield t, arrays, bounds


def read_channel(parts: list[tuple[ChunkDecoder, int]], kind: str, lo: int | None, hi: int | None,
                 capacity: int) -> tuple[NDArray[np.int64], list[NDArray[np.float64] | None]]:
    """All samples of one channel over several files (``(decoder, channel id)`` in time order), decoded
    straight into arrays preallocated for ``capacity`` samples (grown if needed); not yet trimmed to the
    window.  Raises :class:`NotFast` if a chunk needs the message-by-message path."""
    if kind == "imu":
        tf, fmap, widths = fastcodec.IMU_TIME_FIELD, fastcodec.IMU_FIELDS, (3, 3, 3)
    else:
        tf, fmap, widths = fastcodec.ORIENTATION_TIME_FIELD, fastcodec.ORIENTATION_FIELDS, (4,)
    cap = max(int(capacity), 1)
    t = np.empty(cap, dtype=np.int64)
    arrays = [np.empty((cap, w), dtype=np.float64) for w in widths]
    seen = np.zeros(len(widths), dtype=np.bool_)
    pos = 0
    for dec, cid in parts:
        for ci in dec.chunks(cid, lo, hi):
            buf = dec.load(ci)
            n, msgs = fastcodec.count_samples(buf, cid, tf)
            if n < 0:
                raise NotFast("not length-delimited")
            if pos + n > t.size:
                new = max(2 * t.size, pos + n)
                t = np.resize(t, new)
                arrays = [np.resize(a, (new, a.shape[1])) for a in arrays]
            end = fastcodec.decode_samples(buf, cid, tf, fmap, t.view(np.uint64),
                                           tuple(a.view(np.uint64) for a in arrays), pos, seen,
                                           np.zeros(msgs + 1, dtype=np.int64))
            if end != pos + n:
                raise NotFast("columns of unequal length")
            pos = end
    return t[:pos], [a[:pos] if seen[k] else None for k, a in enumerate(arrays)]


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def iter_messages(dec: ChunkDecoder, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """``(channel id, log time, data)`` of the messages of a few channels (events), chunk by chunk and in
    log-time order within a chunk.  Only the chunks that hold those channels are loaded (CRC checked), and
    their records are walked by offset: no record object per message of the other channels."""
    for ci in dec._by_offset:
        if not channel_ids.intersection(ci.message_index_offsets):
            continue
        buf = dec.load(ci).tobytes()
        found = []
        p, n = 0, len(buf)
        while p + 9 <= n:
            op = buf[p]
            (length,) = struct.unpack_from("<Q", buf, p + 1)
            if op == 0x05:
                cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(buf, p + 9)
                if cid in channel_ids:
                    found.append((log_time, cid, buf[p + 9 + _MESSAGE_HEAD.size : p + 9 + length]))
            p += 9 + length
        found.sort(key=lambda m: m[0])
        for log_time, cid, data in found:
            yield cid, log_time, data

