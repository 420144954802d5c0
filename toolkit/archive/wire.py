"""Protobuf wire format of the archive's block messages, encoded and decoded with numpy.

The messages are defined in ``schemas/gyrofree/v1/*.proto``; their repeated numeric fields are packed,
so each column is one length-delimited field whose payload is the little-endian array itself.  Writing
is ``tag + length + array.tobytes()``; reading is a walk over the (few) fields of a message and one
``numpy.frombuffer`` per column: no Python object per sample.  The result is ordinary protobuf: any
protobuf decoder (mcap's, Foxglove's) reads it, and :func:`decode_fields` falls back to the generated
classes when it meets an encoding it does not handle itself (unpacked repeated fields).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_LE_F8 = np.dtype("<f8")
_LE_I8 = np.dtype("<i8")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def encode_bytes_field(number: int, payload: bytes) -> bytes:
    """One length-delimited field (wire type 2)."""
    return _varint((number << 3) | 2) + _varint(len(payload)) + payload


def encode_packed(number: int, values: NDArray, dtype: np.dtype) -> bytes:
    """A packed repeated fixed-width field (double or sfixed64); empty arrays are omitted (proto3)."""
    if values.size == 0:
        return b""
    return encode_bytes_field(number, np.ascontiguousarray(values, dtype=dtype).tobytes())


def encode_columns(columns: list[tuple[int, NDArray]], n: int) -> bytes:
    """Packed fixed-width fields of ``n`` 8-byte values each (double or sfixed64, by the array's dtype),
    in the order given: one buffer of ``[tag, length, values]`` rows filled with a few numpy copies."""
    if n == 0 or not columns:
        return b""
    k = len(columns)
    vals = np.empty((k, n), dtype=_LE_F8)
    ints = vals.view(_LE_I8)
    for j, (number, values) in enumerate(columns):
        if number > 15:
            raise ValueError("encode_columns handles field numbers up to 15 (one-byte tags)")
        v = np.asarray(values)
        if v.dtype.kind in "iu":
            ints[j] = v
        else:
            vals[j] = v
    length = _varint(8 * n)
    h = 1 + len(length)
    rows = np.empty((k, h + 8 * n), dtype=np.uint8)
    rows[:, 0] = [(number << 3) | 2 for number, _ in columns]
    rows[:, 1:h] = np.frombuffer(length, dtype=np.uint8)
    rows[:, h:] = vals.view(np.uint8)
    return rows.tobytes()


def encode_string(number: int, text: str) -> bytes:
    return encode_bytes_field(number, text.encode("utf-8")) if text else b""


def _read_varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = 0
    result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def decode_fields(buf: bytes) -> dict[int, list[memoryview]] | None:
    """Split a message into ``{field number: [payloads]}`` for length-delimited fields.

    Returns None when the message holds a wire type other than length-delimited (an unpacked repeated
    field written by another tool): the caller then decodes it with the generated protobuf class.
    """
    fields: dict[int, list[memoryview]] = {}
    mv = memoryview(buf)
    i = 0
    n = len(buf)
    while i < n:
        key, i = _read_varint(buf, i)
        if key & 7 != 2:
            return None
        length, i = _read_varint(buf, i)
        fields.setdefault(key >> 3, []).append(mv[i : i + length])
        i += length
    return fields


def as_f8(parts: list[memoryview] | None) -> NDArray[np.float64]:
    if not parts:
        return np.empty(0, dtype=np.float64)
    if len(parts) == 1:
        return np.frombuffer(parts[0], dtype=_LE_F8)
    return np.concatenate([np.frombuffer(p, dtype=_LE_F8) for p in parts])


def as_i8(parts: list[memoryview] | None) -> NDArray[np.int64]:
    if not parts:
        return np.empty(0, dtype=np.int64)
    if len(parts) == 1:
        return np.frombuffer(parts[0], dtype=_LE_I8)
    return np.concatenate([np.frombuffer(p, dtype=_LE_I8) for p in parts])


def as_str(parts: list[memoryview] | None) -> str:
    return bytes(parts[-1]).decode("utf-8") if parts else ""
