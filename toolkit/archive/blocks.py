"""Encode and decode the archive's block messages (``gyrofree.v1.ImuBlock``, ``OrientationBlock``,
``EventBlock``) to and from the in-memory model, with the field numbers of ``schemas/``."""

from __future__ import annotations

import numpy as np

from toolkit.archive import wire
from toolkit.archive.pb.gyrofree.v1 import events_pb2, imu_pb2, orientation_pb2
from toolkit.model import EventBlock, ImuBlock, OrientationBlock

IMU_SCHEMA = "gyrofree.v1.ImuBlock"
ORIENTATION_SCHEMA = "gyrofree.v1.OrientationBlock"
EVENT_SCHEMA = "gyrofree.v1.EventBlock"

_F8 = np.dtype("<f8")
_I8 = np.dtype("<i8")

# field numbers of ImuBlock: channel -> (x, y, z)
IMU_FIELDS = {"acc": (3, 4, 5), "gyr": (6, 7, 8), "mag": (9, 10, 11)}


def encode_imu(block: ImuBlock) -> bytes:
    """Serialise an ImuBlock as ``gyrofree.v1.ImuBlock`` (packed columns, absent channels omitted)."""
    cols: list[tuple[int, np.ndarray]] = [(2, block.t_ns)]
    for ch, nums in IMU_FIELDS.items():
        arr = getattr(block, ch)
        if arr is not None:
            cols += [(num, arr[:, k]) for k, num in enumerate(nums)]
    return wire.encode_string(1, block.sensor) + wire.encode_columns(cols, len(block))


def decode_imu(data: bytes) -> ImuBlock:
    f = wire.decode_fields(data)
    if f is None:
        return _decode_imu_slow(data)
    t = wire.as_i8(f.get(2))
    chans = {}
    for ch, nums in IMU_FIELDS.items():
        cols = [wire.as_f8(f.get(n)) for n in nums]
        chans[ch] = np.stack(cols, axis=1) if cols[0].size else None
    return ImuBlock(wire.as_str(f.get(1)), t, chans["acc"], chans["gyr"], chans["mag"])


def _decode_imu_slow(data: bytes) -> ImuBlock:
    m = imu_pb2.ImuBlock.FromString(data)
    chans = {}
    for ch in IMU_FIELDS:
        cols = [np.asarray(getattr(m, f"{ch}_{a}"), dtype=np.float64) for a in "xyz"]
        chans[ch] = np.stack(cols, axis=1) if cols[0].size else None
    return ImuBlock(m.sensor, np.asarray(m.timestamp_ns, dtype=np.int64), chans["acc"], chans["gyr"], chans["mag"])


def encode_orientation(block: OrientationBlock) -> bytes:
    """Serialise an OrientationBlock as ``gyrofree.v1.OrientationBlock``."""
    cols: list[tuple[int, np.ndarray]] = [(3, block.t_ns)] + [(4 + k, block.q[:, k]) for k in range(4)]
    return wire.encode_string(1, block.sensor) + wire.encode_string(2, block.source) + wire.encode_columns(
        cols, len(block))


def decode_orientation(data: bytes) -> OrientationBlock:
    f = wire.decode_fields(data)
    if f is None:
        m = orientation_pb2.OrientationBlock.FromString(data)
        q = np.stack([np.asarray(getattr(m, a), dtype=np.float64) for a in "wxyz"], axis=1)
        return OrientationBlock(m.sensor, m.source, np.asarray(m.timestamp_ns, dtype=np.int64), q)
    t = wire.as_i8(f.get(3))
    q = np.stack([wire.as_f8(f.get(4 + k)) for k in range(4)], axis=1) if t.size else np.empty((0, 4))
    return OrientationBlock(wire.as_str(f.get(1)), wire.as_str(f.get(2)), t, q)


def encode_events(block: EventBlock) -> bytes:
    m = events_pb2.EventBlock(
        track=block.track,
        sensor=block.sensor,
        start_ns=[int(v) for v in block.start_ns],
        end_ns=[int(v) for v in block.end_ns],
        label=list(block.label),
    )
    return m.SerializeToString(deterministic=True)


def decode_events(data: bytes) -> EventBlock:
    m = events_pb2.EventBlock.FromString(data)
    return EventBlock(
        m.track,
        np.asarray(m.start_ns, dtype=np.int64),
        np.asarray(m.end_ns, dtype=np.int64),
        list(m.label),
        m.sensor,
    )
