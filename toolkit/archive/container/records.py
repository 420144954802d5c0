"""MCAP records inside a decompressed chunk: the one walker every reader uses, and the framing of Message
records for the writer.

A record is ``opcode (u8), length (u64 LE), body``; a Message body is ``channel id (u16), sequence (u32),
log time (u64), publish time (u64), data`` (https://mcap.dev/spec).  :func:`walk` lists the records of a
chunk with a compiled loop (no Python object per record); the reader, ``info --verify`` and
``doctor --recover`` all go through it.  :func:`frame_messages` wraps ready message payloads into Message
records for :meth:`toolkit.archive.container.mcap_writer.McapWriter.add_records`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
MESSAGE_HEAD = 22
"""Bytes of a Message body before its data."""
RECORD_PREFIX = 9
"""Opcode and length."""


@njit(cache=True, inline="always")
def put_u64(out, p, v):  # noqa: ANN001, ANN201
    """Write ``v`` (uint64) little-endian at ``out[p:]``; returns ``p + 8``."""
    for k in range(8):
        out[p + k] = (v >> np.uint64(8 * k)) & np.uint64(0xFF)
    return p + 8


@njit(cache=True, inline="always")
def get_u64(buf, p):  # noqa: ANN001, ANN201
    """The little-endian uint64 at ``buf[p:]``."""
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(buf[p + k]) << np.uint64(8 * k)
    return v


@njit(cache=True)
def _walk(buf, ops, starts, lengths):  # noqa: ANN001, ANN202
    """Fill the record table (when ``ops`` is large enough) and return ``(records, end)``: ``end`` is the
    offset where walking stopped — ``buf.size`` for a sound chunk, less when a record runs past the end."""
    p = 0
    n = 0
    end = buf.size
    while p + RECORD_PREFIX <= end:
        length = get_u64(buf, p + 1)
        if length > np.uint64(end - p - RECORD_PREFIX):
            return n, p
        if n < ops.size:
            ops[n] = buf[p]
            starts[n] = p + RECORD_PREFIX
            lengths[n] = np.int64(length)
        n += 1
        p += RECORD_PREFIX + np.int64(length)
    return n, p


@dataclass(frozen=True)
class RecordTable:
    """The records of one decompressed chunk: opcode, body offset and body length of each, in file order."""

    buf: NDArray[np.uint8]
    ops: NDArray[np.uint8]
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]
    end: int
    """Where the walk stopped: ``buf.size`` unless the last record is cut short."""

    @property
    def complete(self) -> bool:
        return self.end == self.buf.size

    def messages(self, channel_ids: NDArray[np.int64] | list[int] | int) -> MessageSpans:
        """The Message records of some channels, in file order."""
        sel = self.ops == OP_MESSAGE
        s = self.starts[sel]
        ln = self.lengths[sel]
        ok = ln >= MESSAGE_HEAD
        s, ln = s[ok], ln[ok]
        cid = self.buf[s].astype(np.int64) | (self.buf[s + 1].astype(np.int64) << 8)
        keep = np.isin(cid, np.atleast_1d(np.asarray(channel_ids, dtype=np.int64)))
        s, ln, cid = s[keep], ln[keep], cid[keep]
        return MessageSpans(self.buf, cid, s, s + MESSAGE_HEAD, s + ln)


@dataclass(frozen=True)
class MessageSpans:
    """Message records of a chunk: channel id, record body start, data start and data end of each."""

    buf: NDArray[np.uint8]
    channel_ids: NDArray[np.int64]
    bodies: NDArray[np.int64]
    data_starts: NDArray[np.int64]
    data_ends: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.bodies.size)

    def _u64_at(self, offset: int) -> NDArray[np.int64]:
        idx = self.bodies[:, None] + offset + np.arange(8)
        return self.buf[idx].copy().view("<u8").reshape(-1).astype(np.int64)

    @property
    def log_times(self) -> NDArray[np.int64]:
        return self._u64_at(6) if len(self) else np.empty(0, np.int64)

    @property
    def publish_times(self) -> NDArray[np.int64]:
        return self._u64_at(14) if len(self) else np.empty(0, np.int64)

    @property
    def sequences(self) -> NDArray[np.int64]:
        if not len(self):
            return np.empty(0, np.int64)
        idx = self.bodies[:, None] + 2 + np.arange(4)
        return self.buf[idx].copy().view("<u4").reshape(-1).astype(np.int64)

    def data(self, k: int) -> bytes:
        return self.buf[self.data_starts[k] : self.data_ends[k]].tobytes()


def walk(buf: NDArray[np.uint8] | bytes) -> RecordTable:
    """The record table of a decompressed chunk (see :class:`RecordTable`)."""
    b = np.frombuffer(buf, dtype=np.uint8) if isinstance(buf, (bytes, bytearray, memoryview)) else buf
    empty = np.empty(0, dtype=np.uint8)
    n, _ = _walk(b, empty, np.empty(0, np.int64), np.empty(0, np.int64))
    ops = np.empty(n, dtype=np.uint8)
    starts = np.empty(n, dtype=np.int64)
    lengths = np.empty(n, dtype=np.int64)
    n, end = _walk(b, ops, starts, lengths)
    return RecordTable(b, ops, starts, lengths, int(end))


@njit(cache=True, nogil=True)
def _frame(payloads, offsets, channel_id, seq0, log_times, out, rec_offsets):  # noqa: ANN001, ANN202
    p = 0
    for m in range(offsets.size - 1):
        a, b = offsets[m], offsets[m + 1]
        rec_offsets[m] = p
        out[p] = OP_MESSAGE
        p = put_u64(out, p + 1, np.uint64(MESSAGE_HEAD + b - a))
        out[p] = channel_id & 0xFF
        out[p + 1] = (channel_id >> 8) & 0xFF
        seq = seq0 + m
        for k in range(4):
            out[p + 2 + k] = (seq >> (8 * k)) & 0xFF
        t = np.uint64(log_times[m])
        p = put_u64(out, p + 6, t)
        p = put_u64(out, p, t)  # publish time = log time
        out[p : p + b - a] = payloads[a:b]
        p += b - a
    return p


def frame_messages(payloads: NDArray[np.uint8], offsets: NDArray[np.int64], channel_id: int, seq0: int,
                   log_times: NDArray[np.int64]) -> tuple[bytes, NDArray[np.int64]]:
    """Message records for the payloads ``payloads[offsets[i]:offsets[i+1]]`` of one channel, sequences from
    ``seq0``, publish time = log time.  Returns ``(records, record offsets)``."""
    m = int(offsets.size) - 1
    out = np.empty(int(offsets[-1] - offsets[0]) + m * (RECORD_PREFIX + MESSAGE_HEAD), dtype=np.uint8)
    rec = np.empty(m, dtype=np.int64)
    size = _frame(payloads, np.ascontiguousarray(offsets, dtype=np.int64), channel_id, seq0,
                  np.ascontiguousarray(log_times, dtype=np.int64), out, rec)
    return out[:size].tobytes(), rec
