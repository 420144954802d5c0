"""Decimated ``foxglove.FrameTransform`` previews of orientation channels, encoded straight into MCAP
message records by a compiled kernel.

Selection is greedy in time, as before: the first finite sample at or after ``next`` is taken and ``next``
moves to its time plus the period, carried across blocks.  Each selected sample becomes one
``foxglove.FrameTransform`` (timestamp, ``parent_frame_id`` ``world``, the channel's ``child_frame_id``
and translation, rotation ``(x, y, z, w)``), serialised byte for byte as protobuf's deterministic
serialisation would (proto3: zero scalars omitted, present sub-messages always written), wrapped in an
MCAP Message record (opcode 0x05).  Building these in Python cost ~5 µs per preview, more than the samples
themselves.
"""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from numba import njit
from numpy.typing import NDArray

from toolkit.archive.fastcodec import _put_u64, _put_varint, _varint_len, put_message_head

MAX_PREFIX = 256


def channel_prefix(parent: str, child: str, translation: tuple[float, float, float]) -> bytes:
    """Fields 2–4 of the channel's FrameTransform (frame ids, translation), serialised by protobuf."""
    msg = FrameTransform()
    msg.parent_frame_id = parent
    msg.child_frame_id = child
    msg.translation.x, msg.translation.y, msg.translation.z = translation
    return msg.SerializeToString(deterministic=True)


@njit(cache=True)
def encode_transform_records(t_ns, qbits, nxt, period, prefix, channel_id, seq0, out, rec_offsets,
                             rec_times):  # noqa: ANN001, ANN201
    """Select preview samples and write their MCAP Message records into ``out``.

    ``qbits`` (n, 4) are the uint64 bit patterns of the float64 quaternions ``(w, x, y, z)``; rows with a
    non-finite component are skipped.  Returns ``(records, bytes written, next selection time)``; the
    records' offsets in ``out`` and log times go to ``rec_offsets`` and ``rec_times``.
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
        ts_len = 1 + _varint_len(sec) + (1 + _varint_len(nanos) if nanos != 0 else 0)
        rot_len = 0
        for c in range(4):
            if qbits[i, c] != 0:
                rot_len += 9
        data_len = 2 + ts_len + prefix.size + 2 + rot_len
        rec_offsets[m] = p
        rec_times[m] = t
        p = put_message_head(out, p, channel_id, seq0 + m, data_len)
        p = _put_u64(out, p + 6, np.uint64(t))
        p = _put_u64(out, p, np.uint64(t))
        # field 1: timestamp {1: seconds, 2: nanos}
        out[p] = 0x0A
        out[p + 1] = ts_len
        out[p + 2] = 0x08
        p = _put_varint(out, p + 3, sec)
        if nanos != 0:
            out[p] = 0x10
            p = _put_varint(out, p + 1, nanos)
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
                p = _put_u64(out, p + 1, bits)
        m += 1
    return m, p, nxt


def record_capacity(n: int, prefix_len: int) -> int:
    """Bytes enough for ``n`` preview records."""
    return n * (31 + 2 + 16 + prefix_len + 2 + 36)


def encode_previews(t_ns: NDArray[np.int64], q: NDArray[np.float64], nxt: int, period: int, prefix: bytes,
                    channel_id: int, seq0: int) -> tuple[bytes, NDArray[np.int64], NDArray[np.int64], int]:
    """MCAP records of the previews of one orientation block: ``(records, offsets, log times, next)``."""
    n = int(t_ns.size)
    qb = np.ascontiguousarray(q, dtype=np.float64).view(np.uint64)
    pre = np.frombuffer(prefix, dtype=np.uint8)
    out = np.empty(record_capacity(n, pre.size), dtype=np.uint8)
    offs = np.empty(n, dtype=np.int64)
    times = np.empty(n, dtype=np.int64)
    m, nbytes, nxt = encode_transform_records(np.ascontiguousarray(t_ns, dtype=np.int64), qb, np.int64(nxt),
                                              np.int64(period), pre, channel_id, seq0, out, offs, times)
    return out[:nbytes].tobytes(), offs[:m], times[:m], int(nxt)
