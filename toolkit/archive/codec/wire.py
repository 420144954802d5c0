"""Protobuf wire format primitives of the archive's messages: string fields in Python, varints compiled.

The block messages are defined in ``schemas/gyrofree/v*/*.proto``; their columns are packed, so each is
one length-delimited field.  The result is ordinary protobuf: any protobuf decoder (mcap's, Foxglove's)
reads it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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


def encode_string(number: int, text: str) -> bytes:
    return encode_bytes_field(number, text.encode("utf-8")) if text else b""


# -- compiled primitives (numba), for the kernels that encode and decode whole blocks ----------------------


@njit(cache=True, inline="always")
def put_varint(out, p, v):  # noqa: ANN001, ANN201
    """Write the unsigned varint ``v`` at ``out[p:]``; returns the position after it."""
    while v >= 0x80:
        out[p] = (v & 0x7F) | 0x80
        v >>= 7
        p += 1
    out[p] = v
    return p + 1


@njit(cache=True, inline="always")
def varint_len(v):  # noqa: ANN001, ANN201
    """Bytes of the unsigned varint ``v``."""
    n = 1
    while v >= 0x80:
        v >>= 7
        n += 1
    return n


@njit(cache=True, inline="always")
def get_varint(buf, p, end):  # noqa: ANN001, ANN201
    """``(value, next position)`` of the unsigned varint at ``buf[p:end]`` (at most 10 bytes); a varint that
    runs to ``end`` unfinished gives position ``end + 1``, past ``end``, and reads nothing beyond it."""
    v = np.int64(0)
    shift = 0
    while p < end:
        b = buf[p]
        p += 1
        v |= (np.int64(b) & 0x7F) << shift
        if b < 0x80 or shift >= 63:
            return v, p
        shift += 7
    return v, end + 1
