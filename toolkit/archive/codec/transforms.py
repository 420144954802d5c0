"""Decimated ``foxglove.FrameTransform`` previews of orientation channels, encoded by a compiled kernel.

Selection is greedy in time, as before: the first finite sample at or after ``next`` is taken and ``next``
moves to its time plus the period, carried across blocks.  Each selected sample becomes one
``foxglove.FrameTransform`` (timestamp, ``parent_frame_id`` ``world``, the channel's ``child_frame_id``
and translation, rotation ``(x, y, z, w)``), serialised byte for byte as protobuf's deterministic
serialisation would (proto3: zero scalars omitted, present sub-messages always written).  Building these
in Python cost ~5 µs per preview, more than the samples themselves.
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from numba import njit
from numpy.typing import NDArray

from toolkit.archive.codec.wire import put_varint, varint_len


def channel_prefix(parent: str, child: str, translation: tuple[float, float, float]) -> bytes:
    """Fields 2–4 of the channel's FrameTransform (frame ids, translation), serialised by protobuf."""
    msg = FrameTransform()
    msg.parent_frame_id = parent
    msg.child_frame_id = child
    msg.translation.x, msg.translation.y, msg.translation.z = translation
    return msg.SerializeToString(deterministic=True)


@njit(cache=True, inline="always")
def _put_f64_bits(out, p, v):  # noqa: ANN001, ANN202
    for k in range(8):
        out[p + k] = (v >> np.uint64(8 * k)) & np.uint64(0xFF)
    return p + 8


@njit(cache=True)
def encode_transform_payloads(t_ns, qbits, nxt, period, prefix, out, offsets, times):  # noqa: ANN001, ANN201
    """Select preview samples and write their FrameTransform messages into ``out``.

    ``qbits`` (n, 4) are the uint64 bit patterns of the float64 quaternions ``(w, x, y, z)``; rows with a
    non-finite component are skipped.  Returns ``(messages, next selection time)``; message ``k`` is
    ``out[offsets[k]:offsets[k+1]]`` for the sample at ``times[k]``.
    """
    exp_mask = np.uint64(0x7FF0000000000000)
    p = 0
    m = 0
    for i in range(t_ns.size):
        t = t_ns[i]
        if t < nxt:
            continue
        finite = True
        for c in range(4):
            if (qbits[i, c] & exp_mask) == exp_mask:
                finite = False
        if not finite:
            continue
        nxt = t + period
        sec = t // 1_000_000_000
        nanos = t - sec * 1_000_000_000
        ts_len = 1 + varint_len(sec) + (1 + varint_len(nanos) if nanos != 0 else 0)
        rot_len = 0
        for c in range(4):
            if qbits[i, c] != 0:
                rot_len += 9
        offsets[m] = p
        times[m] = t
        # field 1: timestamp {1: seconds, 2: nanos}
        out[p] = 0x0A
        out[p + 1] = ts_len
        out[p + 2] = 0x08
        p = put_varint(out, p + 3, sec)
        if nanos != 0:
            out[p] = 0x10
            p = put_varint(out, p + 1, nanos)
        for k in range(prefix.size):
            out[p + k] = prefix[k]
        p += prefix.size
        # field 5: rotation {1: x, 2: y, 3: z, 4: w}; our quaternion is (w, x, y, z)
        out[p] = 0x2A
        out[p + 1] = rot_len
        p += 2
        for f in range(4):
            bits = qbits[i, (f + 1) % 4]
            if bits != 0:
                out[p] = ((f + 1) << 3) | 1
                p = _put_f64_bits(out, p + 1, bits)
        m += 1
    offsets[m] = p
    return m, nxt


def encode_previews(t_ns: NDArray[np.int64], q: NDArray[np.float64], nxt: int, period: int,
                    prefix: bytes) -> tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64], int]:
    """The previews of one orientation block: ``(payloads, offsets, times, next)``, message ``k`` being
    ``payloads[offsets[k]:offsets[k+1]]`` for the sample at ``times[k]``."""
    n = int(t_ns.size)
    qb = np.asarray(q, dtype=np.float64).view(np.uint64)  # (any strides: a writer's stage is column by column)
    pre = np.frombuffer(prefix, dtype=np.uint8)
    out = np.empty(n * (2 + 16 + pre.size + 2 + 36), dtype=np.uint8)
    offs = np.empty(n + 1, dtype=np.int64)
    times = np.empty(n, dtype=np.int64)
    m, nxt = encode_transform_payloads(np.ascontiguousarray(t_ns, dtype=np.int64), qb, np.int64(nxt),
                                       np.int64(period), pre, out, offs, times)
    return out, offs[: m + 1], times[:m], int(nxt)
