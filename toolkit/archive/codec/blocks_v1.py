"""Compiled (numba) encoder and decoder of the ``gyrofree.v1`` block messages.

A v1 ``ImuBlock`` / ``OrientationBlock`` is a few string fields and packed columns of 8-byte values
(``sfixed64`` times, ``double`` samples).  :func:`encode_payloads` writes the messages of a long block, one
per message-sized piece, with one call; :func:`count_samples` and :func:`decode_into` read the messages of
one channel of a chunk (located by :meth:`toolkit.archive.container.records.RecordTable.messages`) straight
into preallocated arrays, NaN where a message lacks a column.  The decoder takes every legal protobuf
encoding of these fields: packed (wire type 2) or one value per field (wire type 1, as some writers do).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from toolkit.archive.codec.wire import get_varint, put_varint

NAN_BITS = np.uint64(0x7FF8000000000000)

# Field numbers of the packed columns and where they go: (array slot, column) per field.
# ImuBlock: 2 = timestamp_ns, 3..5 acc, 6..8 gyr, 9..11 mag.  OrientationBlock: 3 = timestamp_ns, 4..7 w,x,y,z.
IMU_TIME_FIELD = 2
IMU_FIELDS = np.array([[-1, -1]] * 3 + [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2], [2, 0], [2, 1], [2, 2]]
                      + [[-1, -1]] * 4, dtype=np.int64)
ORIENTATION_TIME_FIELD = 3
ORIENTATION_FIELDS = np.array([[-1, -1]] * 4 + [[0, 0], [0, 1], [0, 2], [0, 3]] + [[-1, -1]] * 8, dtype=np.int64)

ERR_WIRE_TYPE = -1
ERR_UNEQUAL = -2
ERR_MALFORMED = -3


class DecodeError(ValueError):
    """A message this decoder cannot read (a wire type these fields never have, columns of unequal length, a
    field running past the message's end)."""


@njit(cache=True)
def _encode(t_u8, cols_u8, fields, head, starts, out, offsets):  # noqa: ANN001, ANN202
    p = 0
    for m in range(starts.size - 1):
        a, b = starts[m], starts[m + 1]
        n = b - a
        offsets[m] = p
        out[p : p + head.size] = head
        p += head.size
        out[p] = (fields[0] << 3) | 2
        p = put_varint(out, p + 1, 8 * n)
        out[p : p + 8 * n] = t_u8[8 * a : 8 * b]
        p += 8 * n
        for c in range(cols_u8.shape[0]):
            out[p] = (fields[c + 1] << 3) | 2
            p = put_varint(out, p + 1, 8 * n)
            out[p : p + 8 * n] = cols_u8[c, 8 * a : 8 * b]
            p += 8 * n
    offsets[starts.size - 1] = p
    return p


def encode_payloads(head: bytes, t_ns: NDArray[np.int64], columns: list[tuple[int, NDArray[np.float64]]],
                    time_field: int, starts: NDArray[np.int64]) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """The v1 messages of the pieces ``starts[i]:starts[i+1]`` of a block: ``(payloads, offsets)``, message
    ``i`` being ``payloads[offsets[i]:offsets[i+1]]``.

    ``head`` is the message's leading string fields (already serialised), ``columns`` the packed double
    columns as ``(field number, values)`` with field numbers ≤ 15."""
    n = int(t_ns.size)
    k = len(columns)
    cols = np.empty((k, n), dtype="<f8")
    for j, (_, v) in enumerate(columns):
        cols[j] = v
    fields = np.array([time_field] + [f for f, _ in columns], dtype=np.int64)
    if fields.max() > 15:
        raise ValueError("field numbers above 15 need two-byte tags")
    m = int(starts.size) - 1
    out = np.empty(m * (len(head) + (1 + k) * 11) + 8 * n * (1 + k), dtype=np.uint8)
    offsets = np.empty(m + 1, dtype=np.int64)
    _encode(np.ascontiguousarray(t_ns, dtype="<i8").view(np.uint8), cols.view(np.uint8), fields,
            np.frombuffer(head, dtype=np.uint8), np.ascontiguousarray(starts, dtype=np.int64), out, offsets)
    return out, offsets


# -- reading ---------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _next_field(buf, q, end):  # noqa: ANN001, ANN202
    """The field at ``buf[q:end]`` as ``(number, wire type, value start, value end)``, the value of a
    length-delimited field being its payload.  Value end ERR_WIRE_TYPE: a wire type protobuf does not have;
    ERR_MALFORMED: the field runs past ``end``."""
    key, q = get_varint(buf, q, end)
    wt = key & 7
    f = key >> 3
    if q > end:
        return f, wt, q, ERR_MALFORMED
    if wt == 2:
        ln, q = get_varint(buf, q, end)
        e = q + ln if 0 <= ln <= end - q else ERR_MALFORMED
    elif wt == 1:
        e = q + 8
    elif wt == 5:
        e = q + 4
    elif wt == 0:
        e = get_varint(buf, q, end)[1]
    else:
        return f, wt, q, ERR_WIRE_TYPE
    return f, wt, q, e if e <= end else ERR_MALFORMED


@njit(cache=True)
def _message_samples(buf, a, b, time_field):  # noqa: ANN001, ANN202
    """Timestamps in the message ``buf[a:b]`` (8-byte values of the time field, packed or one per field);
    ERR_WIRE_TYPE for a wire type protobuf does not have, ERR_MALFORMED for a field running past ``b``."""
    q = a
    n = 0
    while q < b:
        f, wt, v, q = _next_field(buf, q, b)
        if q < 0:
            return q
        if f == time_field and (wt == 1 or wt == 2):
            n += (q - v) // 8
    return n


@njit(cache=True)
def count_samples(buf, data_starts, data_ends, time_field):  # noqa: ANN001, ANN201
    """Samples (timestamps) in the messages ``buf[data_starts[k]:data_ends[k]]``; negative on a message the
    decoder cannot read."""
    total = 0
    for k in range(data_starts.size):
        n = _message_samples(buf, data_starts[k], data_ends[k], time_field)
        if n < 0:
            return n
        total += n
    return total


@njit(cache=True, inline="always")
def _copy_u64(buf, q, arr, row, col, count):  # noqa: ANN001, ANN202
    for i in range(count):
        v = np.uint64(0)
        for k in range(8):
            v |= np.uint64(buf[q + 8 * i + k]) << np.uint64(8 * k)
        arr[row + i, col] = v


@njit(cache=True)
def decode_into(buf, data_starts, data_ends, time_field, fmap, t_out, outs, pos, seen, bounds):  # noqa: ANN001, ANN201
    """Copy the messages' columns into ``t_out`` (uint64 view, shape (n, 1)) and the arrays of ``outs``
    (uint64 views) from row ``pos``; ``seen[slot]`` is set for arrays that received a column and
    ``bounds[k+1]`` is the row after message ``k`` (``bounds[0] = pos``).  Returns the next free row, or a
    negative error code (ERR_WIRE_TYPE, ERR_UNEQUAL, ERR_MALFORMED)."""
    bounds[0] = pos
    n_slots = len(outs)
    n_fields = fmap.shape[0]
    counts = np.zeros(n_fields, dtype=np.int64)
    for k in range(data_starts.size):
        a, b = data_starts[k], data_ends[k]
        n = _message_samples(buf, a, b, time_field)
        if n < 0:
            return n
        counts[:] = 0
        present = np.zeros((n_slots, 4), dtype=np.bool_)
        q = a
        while q < b:
            f, wt, v, q = _next_field(buf, q, b)
            if wt != 1 and wt != 2:
                continue
            cnt = (q - v) // 8
            if f == time_field:
                _copy_u64(buf, v, t_out, pos + counts[0], 0, cnt)
                counts[0] += cnt
            elif f < n_fields and fmap[f, 0] >= 0 and (q - v) % 8 == 0:
                s, c = fmap[f, 0], fmap[f, 1]
                if counts[f] + cnt > n:
                    return ERR_UNEQUAL
                _copy_u64(buf, v, outs[s], pos + counts[f], c, cnt)
                counts[f] += cnt
                present[s, c] = True
                seen[s] = True
        for f in range(1, n_fields):
            if fmap[f, 0] >= 0 and present[fmap[f, 0], fmap[f, 1]] and counts[f] != n:
                return ERR_UNEQUAL
        for s in range(n_slots):
            arr = outs[s]
            for c in range(arr.shape[1]):
                if not present[s, c]:
                    for i in range(n):
                        arr[pos + i, c] = NAN_BITS
        pos += n
        bounds[k + 1] = pos
    return pos
