"""Compiled (numba) encoding and decoding of block messages inside MCAP records.

Writing: :func:`encode_messages` turns a long block of samples into consecutive MCAP Message records
(opcode 0x05), one per message-sized piece, each holding a ``gyrofree.v1.ImuBlock`` or
``OrientationBlock`` whose packed columns are written byte by byte — the same bytes as
:func:`toolkit.archive.blocks.encode_imu` / ``encode_orientation`` (tests compare them) with one call per
block instead of a dozen numpy calls per message.

Reading: :func:`count_samples` and :func:`decode_samples` walk the records of a decompressed chunk, pick
the messages of one channel and copy the packed columns straight into preallocated arrays (NaN where a
message lacks a column).  A message with another wire type than length-delimited (unpacked repeated
fields, written by some other tool) makes them return -1; the reader then takes the generated-class path.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

NAN_BITS = np.uint64(0x7FF8000000000000)

# Field numbers of the packed columns and where they go: (array slot, column) per field.
# ImuBlock: 2 = timestamp_ns, 3..5 acc, 6..8 gyr, 9..11 mag.  OrientationBlock: 3 = timestamp_ns, 4..7 w,x,y,z.
IMU_TIME_FIELD = 2
IMU_FIELDS = np.array([[-1, -1]] * 3 + [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2], [2, 0], [2, 1], [2, 2]]
                      + [[-1, -1]] * 4, dtype=np.int64)
ORIENTATION_TIME_FIELD = 3
ORIENTATION_FIELDS = np.array([[-1, -1]] * 4 + [[0, 0], [0, 1], [0, 2], [0, 3]] + [[-1, -1]] * 8, dtype=np.int64)


@njit(cache=True, inline="always")
def _put_u64(out, p, v):  # noqa: ANN001, ANN202
    for k in range(8):
        out[p + k] = (v >> np.uint64(8 * k)) & np.uint64(0xFF)
    return p + 8


@njit(cache=True, inline="always")
def _put_varint(out, p, v):  # noqa: ANN001, ANN202
    while v >= 0x80:
        out[p] = (v & 0x7F) | 0x80
        v >>= 7
        p += 1
    out[p] = v
    return p + 1


@njit(cache=True, inline="always")
def _varint_len(v):  # noqa: ANN001, ANN202
    n = 1
    while v >= 0x80:
        v >>= 7
        n += 1
    return n


@njit(cache=True, inline="always")
def put_message_head(out, p, channel_id, seq, data_len):  # noqa: ANN001, ANN201
    """An MCAP Message record's opcode, length, channel id and sequence at ``out[p:]``; returns the position
    of its channel id, so that the log time goes at +6, the publish time at +14 and the data at +22."""
    out[p] = 5
    p = _put_u64(out, p + 1, np.uint64(22 + data_len))
    out[p] = channel_id & 0xFF
    out[p + 1] = (channel_id >> 8) & 0xFF
    for k in range(4):
        out[p + 2 + k] = (seq >> (8 * k)) & 0xFF
    return p


@njit(cache=True)
def _encode(t_u8, cols_u8, fields, head, starts, channel_id, seq0, out, rec_offsets, rec_times):  # noqa: ANN001, ANN202
    p = 0
    for m in range(starts.size - 1):
        a, b = starts[m], starts[m + 1]
        n = b - a
        col_len = 1 + _varint_len(8 * n) + 8 * n
        data_len = head.size + col_len * (1 + cols_u8.shape[0])
        rec_offsets[m] = p
        p = put_message_head(out, p, channel_id, seq0 + m, data_len)
        out[p + 6 : p + 14] = t_u8[8 * a : 8 * a + 8]  # log time = first sample's time
        out[p + 14 : p + 22] = t_u8[8 * a : 8 * a + 8]  # publish time
        t0 = np.uint64(0)
        for k in range(8):
            t0 |= np.uint64(t_u8[8 * a + k]) << np.uint64(8 * k)
        rec_times[m] = np.int64(t0)
        p += 22
        out[p : p + head.size] = head
        p += head.size
        out[p] = (fields[0] << 3) | 2
        p = _put_varint(out, p + 1, 8 * n)
        out[p : p + 8 * n] = t_u8[8 * a : 8 * b]
        p += 8 * n
        for c in range(cols_u8.shape[0]):
            out[p] = (fields[c + 1] << 3) | 2
            p = _put_varint(out, p + 1, 8 * n)
            out[p : p + 8 * n] = cols_u8[c, 8 * a : 8 * b]
            p += 8 * n
    return p


def encode_messages(head: bytes, t_ns: NDArray[np.int64], columns: list[tuple[int, NDArray[np.float64]]],
                    time_field: int, starts: NDArray[np.int64], channel_id: int,
                    seq0: int) -> tuple[bytes, NDArray[np.int64], NDArray[np.int64]]:
    """MCAP Message records for the pieces ``starts[i]:starts[i+1]`` of a block.

    ``head`` is the message's leading string fields (already serialised), ``columns`` the packed double
    columns as ``(field number, values)`` with field numbers ≤ 15.  Returns ``(records, record offsets,
    log times)``; each record's log and publish time is its first sample's time.
    """
    n = int(t_ns.size)
    k = len(columns)
    cols = np.empty((k, n), dtype="<f8")
    for j, (_, v) in enumerate(columns):
        cols[j] = v
    fields = np.array([time_field] + [f for f, _ in columns], dtype=np.int64)
    if fields.max() > 15:
        raise ValueError("field numbers above 15 need two-byte tags")
    m = int(starts.size) - 1
    per_msg = 31 + len(head) + (1 + k) * 4
    out = np.empty(m * per_msg + 8 * n * (1 + k), dtype=np.uint8)
    offs = np.empty(m, dtype=np.int64)
    times = np.empty(m, dtype=np.int64)
    size = _encode(np.ascontiguousarray(t_ns, dtype="<i8").view(np.uint8), cols.view(np.uint8), fields,
                   np.frombuffer(head, dtype=np.uint8), np.ascontiguousarray(starts, dtype=np.int64), channel_id,
                   seq0, out, offs, times)
    return out[:size].tobytes(), offs, times


# -- reading ---------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _u64(buf, p):  # noqa: ANN001, ANN202
    v = np.uint64(0)
    for k in range(8):
        v |= np.uint64(buf[p + k]) << np.uint64(8 * k)
    return v


@njit(cache=True, inline="always")
def _varint(buf, p):  # noqa: ANN001, ANN202
    v = 0
    shift = 0
    while True:
        b = buf[p]
        p += 1
        v |= (np.int64(b) & 0x7F) << shift
        if b < 0x80:
            return v, p
        shift += 7


@njit(cache=True)
def count_samples(buf, channel_id, time_field):  # noqa: ANN001, ANN201
    """Samples (timestamps) in the messages of ``channel_id`` in a decompressed chunk, and their number of
    messages; ``(-1, 0)`` if a message holds a field that is not length-delimited."""
    p = 0
    total = 0
    msgs = 0
    end = buf.size
    while p + 9 <= end:
        op = buf[p]
        length = np.int64(_u64(buf, p + 1))
        body = p + 9
        p = body + length
        if op != 5:
            continue
        cid = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
        if cid != channel_id:
            continue
        msgs += 1
        q = body + 22
        while q < p:
            key, q = _varint(buf, q)
            if key & 7 != 2:
                return -1, 0
            ln, q = _varint(buf, q)
            if key >> 3 == time_field:
                total += ln // 8
            q += ln
    return total, msgs


@njit(cache=True, inline="always")
def _copy_u64(buf, q, n, scratch):  # noqa: ANN001, ANN202
    """The ``n`` little-endian 8-byte values at ``buf[q:]`` as an aligned uint64 view (via ``scratch``)."""
    scratch[: 8 * n] = buf[q : q + 8 * n]
    return scratch[: 8 * n].view(np.uint64)


@njit(cache=True)
def decode_samples(buf, channel_id, time_field, fmap, t_out, outs, pos, seen, bounds):  # noqa: ANN001, ANN201
    """Copy the columns of ``channel_id``'s messages into ``t_out`` and the arrays of ``outs`` (bit patterns,
    uint64 views) from row ``pos``; ``seen[slot]`` is set for arrays that received a column and
    ``bounds[k+1]`` is the row after message ``k`` (``bounds[0] = pos``).  Returns the next free row or -1
    (not length-delimited, or columns of unequal length).  Little-endian hosts only (as numpy's views)."""
    bounds[0] = pos
    nm = 0
    p = 0
    end = buf.size
    n_slots = len(outs)
    scratch = np.empty(0, dtype=np.uint8)
    while p + 9 <= end:
        op = buf[p]
        length = np.int64(_u64(buf, p + 1))
        body = p + 9
        p = body + length
        if op != 5:
            continue
        cid = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
        if cid != channel_id:
            continue
        # first pass: the number of samples
        q = body + 22
        n = -1
        while q < p:
            key, q = _varint(buf, q)
            if key & 7 != 2:
                return -1
            ln, q = _varint(buf, q)
            if key >> 3 == time_field:
                n = ln // 8
            q += ln
        if n <= 0:
            continue
        if scratch.size < 8 * n:
            scratch = np.empty(8 * n, dtype=np.uint8)
        present = np.zeros((n_slots, 4), dtype=np.bool_)
        q = body + 22
        while q < p:
            key, q = _varint(buf, q)
            ln, q = _varint(buf, q)
            f = key >> 3
            if f == time_field:
                v = _copy_u64(buf, q, n, scratch)
                t_out[pos : pos + n] = v
            elif f < fmap.shape[0] and fmap[f, 0] >= 0:
                if ln != 8 * n:
                    return -1
                s, c = fmap[f, 0], fmap[f, 1]
                v = _copy_u64(buf, q, n, scratch)
                arr = outs[s]
                for i in range(n):
                    arr[pos + i, c] = v[i]
                present[s, c] = True
                seen[s] = True
            q += ln
        for s in range(n_slots):
            arr = outs[s]
            for c in range(arr.shape[1]):
                if not present[s, c]:
                    for i in range(n):
                        arr[pos + i, c] = NAN_BITS
        pos += n
        nm += 1
        bounds[nm] = pos
    return pos


@njit(cache=True)
def time_steps(t, last, has_last, threshold):  # noqa: ANN001, ANN201
    """Steps of a block of sample times (and from the previous block's last time, when ``has_last``):
    ``(smallest step inside the block, steps > threshold, their sum, sum of all steps, number of steps)``;
    the smallest step is ``1`` for a block of one sample."""
    min_step = np.int64(1)
    n_big = 0
    big_sum = np.int64(0)
    for i in range(1, t.size):
        d = t[i] - t[i - 1]
        if i == 1 or d < min_step:
            min_step = d
        if d > threshold:
            n_big += 1
            big_sum += d
    total = t[t.size - 1] - t[0]
    n_d = t.size - 1
    if has_last:
        d = t[0] - last
        total += d
        n_d += 1
        if d > threshold:
            n_big += 1
            big_sum += d
    return min_step, n_big, big_sum, total, n_d
