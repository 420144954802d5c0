"""An independent reading of gyrofree.v2 block messages, straight from the rules written in
schemas/gyrofree/v2/blocks.proto, in plain Python over the protobuf message classes: the tests' oracle for the
compiled decoder (toolkit.archive.codec.blocks_v2)."""

from __future__ import annotations

import numpy as np
from google.protobuf.message import Message

from toolkit.archive.codec.blocks import IMU_SCHEMA, ORIENTATION_SCHEMA
from toolkit.archive.codec.schemas import message_class


def column_values(col: Message, integers: bool = False) -> np.ndarray:
    """The values of one Column, by the schema's rules."""
    if col.shuffled:
        raw = np.frombuffer(col.shuffled, dtype=np.uint8)
        n = raw.size // 8
        data = raw.reshape(8, n).T.copy().reshape(-1)
        return data.view("<i8" if integers else "<f8").copy()
    k: list[int] = []
    for i, r in enumerate(col.residual):
        if col.order == 0 or i == 0:
            k.append(int(r) + (k[-1] if (i and col.order) else 0))
        elif col.order == 1 or i == 1:
            k.append(int(r) + k[-1])
        else:
            k.append(int(r) + 2 * k[-1] - k[-2])
    if integers:
        return np.array(k, dtype=np.int64)
    d = col.decimals
    return np.array([ki / 10.0**d if d >= 0 else ki * 10.0**-d for ki in k], dtype=np.float64)


def imu_message(data: bytes) -> dict[str, np.ndarray]:
    m = message_class(IMU_SCHEMA).FromString(data)
    out = {"t_ns": column_values(m.timestamp_ns, integers=True)}
    for ch in ("acc", "gyr", "mag"):
        if m.HasField(f"{ch}_x"):
            out[ch] = np.stack([column_values(getattr(m, f"{ch}_{a}")) for a in "xyz"], axis=1)
    return out


def orientation_message(data: bytes) -> dict[str, np.ndarray]:
    m = message_class(ORIENTATION_SCHEMA).FromString(data)
    return {"t_ns": column_values(m.timestamp_ns, integers=True),
            "q": np.stack([column_values(getattr(m, a)) for a in "wxyz"], axis=1)}


def uvarint(n: int) -> bytes:
    """Protobuf's base-128 varint of ``n >= 0``, least significant group first (written out by hand)."""
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    return bytes(out + bytes([n]))
