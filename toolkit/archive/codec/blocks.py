"""The archive's block messages and the in-memory model: which schema holds which kind of block, and the
one decoding path from message bytes to numpy arrays (the compiled kernels of :mod:`.blocks_v1` and
:mod:`.blocks_v2`, chosen by the channel's schema name).

Decoding works on the messages of one channel in a buffer (a decompressed chunk, or one message):
``data_starts``/``data_ends`` locate each message's bytes.  Samples go straight into preallocated arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolkit.archive.codec import blocks_v1, blocks_v2
from toolkit.archive.codec.schemas import message_class
from toolkit.model import EventBlock, ImuBlock, OrientationBlock
from toolkit.thread_pool import LazyThreadPool, available_cores

IMU_SCHEMA_V1 = "gyrofree.v1.ImuBlock"
ORIENTATION_SCHEMA_V1 = "gyrofree.v1.OrientationBlock"
EVENT_SCHEMA_V1 = "gyrofree.v1.EventBlock"
IMU_SCHEMA = "gyrofree.v2.ImuBlock"
ORIENTATION_SCHEMA = "gyrofree.v2.OrientationBlock"
EVENT_SCHEMA = "gyrofree.v2.EventBlock"
"""The schemas this gyrofree writes (``gyrofree.v2``); it reads v1 too."""
_EVENT_MESSAGE = message_class(EVENT_SCHEMA)

KIND = {IMU_SCHEMA: "imu", ORIENTATION_SCHEMA: "orientation", EVENT_SCHEMA: "events",
        IMU_SCHEMA_V1: "imu", ORIENTATION_SCHEMA_V1: "orientation", EVENT_SCHEMA_V1: "events"}
"""Kind of block each schema holds."""
WIDTHS = {"imu": (3, 3, 3), "orientation": (4,)}
"""Arrays of a decoded block of each kind: imu -> acc, gyr, mag (n, 3); orientation -> q (n, 4)."""

# field numbers of ImuBlock: channel -> (x, y, z)
IMU_FIELDS = {"acc": (3, 4, 5), "gyr": (6, 7, 8), "mag": (9, 10, 11)}

# v1 and v2 share the field numbers: time field and (array slot, column) per field number.
_FIELDS = {IMU_SCHEMA_V1: (blocks_v1.IMU_TIME_FIELD, blocks_v1.IMU_FIELDS),
           ORIENTATION_SCHEMA_V1: (blocks_v1.ORIENTATION_TIME_FIELD, blocks_v1.ORIENTATION_FIELDS),
           IMU_SCHEMA: (blocks_v1.IMU_TIME_FIELD, blocks_v1.IMU_FIELDS),
           ORIENTATION_SCHEMA: (blocks_v1.ORIENTATION_TIME_FIELD, blocks_v1.ORIENTATION_FIELDS)}
_V2 = {IMU_SCHEMA, ORIENTATION_SCHEMA}


class DecodeError(blocks_v1.DecodeError):
    """Message bytes this gyrofree cannot decode."""


def _check(code: int) -> int:
    if code == blocks_v1.ERR_WIRE_TYPE:
        raise DecodeError("a message field has a wire type its schema does not allow")
    if code == blocks_v1.ERR_UNEQUAL:
        raise DecodeError("a message's columns have unequal lengths")
    if code in (blocks_v1.ERR_MALFORMED, blocks_v2.ERR_MALFORMED):
        raise DecodeError("a message is cut short or malformed")
    if code == blocks_v2.ERR_CAPACITY:
        raise DecodeError("a message holds more samples than counted for it (a damaged sample count)")
    return code


def sample_count(schema: str, buf: NDArray[np.uint8], data_starts: NDArray[np.int64],
                 data_ends: NDArray[np.int64]) -> int:
    """Samples in the messages ``buf[data_starts[k]:data_ends[k]]`` of a block schema."""
    tf, _ = _FIELDS[schema]
    kernel = blocks_v2 if schema in _V2 else blocks_v1
    return _check(int(kernel.count_samples(buf, data_starts, data_ends, tf)))


@dataclass(frozen=True)
class Counted:
    """The messages of one channel in a buffer, with the samples of each (v2; v1 counts as it decodes)."""

    schema: str
    buf: NDArray[np.uint8]
    data_starts: NDArray[np.int64]
    data_ends: NDArray[np.int64]
    counts: NDArray[np.int64] | None
    total: int


def count(schema: str, buf: NDArray[np.uint8], data_starts: NDArray[np.int64],
          data_ends: NDArray[np.int64]) -> Counted:
    """Count the samples of the messages ``buf[data_starts[k]:data_ends[k]]`` (of a v2 schema: per message, the
    parts on threads at once), for :func:`decode_counted`."""
    if schema not in _V2:
        return Counted(schema, buf, data_starts, data_ends, None, sample_count(schema, buf, data_starts, data_ends))
    tf, _ = _FIELDS[schema]
    counts = np.empty(data_starts.size, dtype=np.int64)
    cuts = _cuts(int(data_starts.size))
    totals = _on_threads([lambda a=a, b=b: int(blocks_v2.message_counts(buf, data_starts[a:b], data_ends[a:b], tf,
                                                                         counts[a:b]))
                          for a, b in zip(cuts, cuts[1:], strict=False)])
    for n in totals:
        _check(n)
    return Counted(schema, buf, data_starts, data_ends, counts, sum(totals))


def decode_counted(c: Counted, t: NDArray[np.int64], arrays: list[NDArray[np.float64]], pos: int,
                   seen: NDArray[np.bool_], bounds: NDArray[np.int64]) -> int:
    """:func:`decode_into` of counted messages: v2 messages are split into consecutive parts decoded on threads
    at once, each from the row its counts give; same bytes in, same values out.  Returns the next free row."""
    if c.counts is None:
        return decode_into(c.schema, c.buf, c.data_starts, c.data_ends, t, arrays, pos, seen, bounds)
    tf, fmap = _FIELDS[c.schema]
    cuts = _cuts(int(c.data_starts.size))
    rows = [pos + int(c.counts[:a].sum()) for a in cuts]
    seens = [np.zeros_like(seen) for _ in cuts[1:]]
    arrs = tuple(arrays)
    ends = _on_threads([lambda i=i, a=a, b=b: int(blocks_v2.decode_counted(
        c.buf, c.data_starts[a:b], c.data_ends[a:b], c.counts[a:b], tf, fmap, t, arrs, rows[i], seens[i], bounds[a:]))
        for i, (a, b) in enumerate(zip(cuts, cuts[1:], strict=False))])
    for e in ends:
        _check(e)
    for x in seens:
        seen |= x
    return ends[-1] if ends else pos


def decode_into(schema: str, buf: NDArray[np.uint8], data_starts: NDArray[np.int64], data_ends: NDArray[np.int64],
                t: NDArray[np.int64], arrays: list[NDArray[np.float64]], pos: int, seen: NDArray[np.bool_],
                bounds: NDArray[np.int64]) -> int:
    """Decode the messages into ``t`` and ``arrays`` (of :data:`WIDTHS`) from row ``pos``; ``seen[k]`` is set
    for arrays some message carried (the others are NaN), ``bounds[k+1]`` is the row after message ``k``.
    Returns the next free row.  Arrays too short for the samples are a :class:`DecodeError`."""
    tf, fmap = _FIELDS[schema]
    if schema in _V2:
        return decode_counted(count(schema, buf, data_starts, data_ends), t, arrays, pos, seen, bounds)
    end = blocks_v1.decode_into(buf, data_starts, data_ends, tf, fmap, t.view(np.uint64).reshape(-1, 1),
                                tuple(a.view(np.uint64) for a in arrays), pos, seen, bounds)
    return _check(int(end))


_PARTS = max(1, min(available_cores(), 4))
"""Threads one v2 count or decode is split over (its kernels release the GIL)."""
_MIN_PART_MESSAGES = 64
_DECODE_POOL = LazyThreadPool(_PARTS - 1, "gyrofree-decode")


def _cuts(m: int) -> list[int]:
    """Message indexes where the parts of ``m`` messages begin (and the end)."""
    parts = max(1, min(_PARTS, m // _MIN_PART_MESSAGES))
    return [m * i // parts for i in range(parts + 1)]


def _on_threads(jobs: list[Any]) -> list[int]:
    """Run the jobs (GIL-free kernels) at once: the first on this thread, the others on the pool."""
    if len(jobs) < 2:
        return [job() for job in jobs]
    futures = [_DECODE_POOL.get().submit(job) for job in jobs[1:]]
    first = jobs[0]()
    return [first] + [f.result() for f in futures]


def decode_messages(schema: str, buf: NDArray[np.uint8], data_starts: NDArray[np.int64],
                    data_ends: NDArray[np.int64]) -> tuple[NDArray[np.int64], list[NDArray[np.float64] | None],
                                                           NDArray[np.int64]]:
    """``(t_ns, arrays, bounds)`` of some messages: arrays per :data:`WIDTHS` (None when no message carried
    it); message ``k`` is rows ``bounds[k]:bounds[k+1]``."""
    c = count(schema, buf, data_starts, data_ends)
    n = c.total
    t = np.empty(n, dtype=np.int64)
    arrays = [np.empty((n, w), dtype=np.float64) for w in WIDTHS[KIND[schema]]]
    seen = np.zeros(len(arrays), dtype=np.bool_)
    bounds = np.zeros(data_starts.size + 1, dtype=np.int64)
    decode_counted(c, t, arrays, 0, seen, bounds)
    return t, [a if seen[k] else None for k, a in enumerate(arrays)], bounds


def decode_message(schema: str, data: bytes, sensor: str, source: str = "") -> ImuBlock | OrientationBlock | EventBlock:
    """One message as a block of the model (``sensor``/``source`` as its topic names them)."""
    if KIND.get(schema) == "events":
        return decode_events(data)
    buf = np.frombuffer(data, dtype=np.uint8)
    t, arrays, _ = decode_messages(schema, buf, np.array([0]), np.array([buf.size]))
    if KIND[schema] == "imu":
        return ImuBlock(sensor, t, *arrays)
    q = arrays[0] if arrays[0] is not None else np.full((t.size, 4), np.nan)
    return OrientationBlock(sensor, source, t, q)


def encode_events(block: EventBlock) -> bytes:
    m = _EVENT_MESSAGE(
        track=block.track,
        sensor=block.sensor,
        start_ns=[int(v) for v in block.start_ns],
        end_ns=[int(v) for v in block.end_ns],
        label=list(block.label),
    )
    return m.SerializeToString(deterministic=True)


def decode_events(data: bytes) -> EventBlock:
    """An EventBlock of either version (v1 and v2 have the same fields)."""
    m = _EVENT_MESSAGE.FromString(data)
    return EventBlock(
        m.track,
        np.asarray(m.start_ns, dtype=np.int64),
        np.asarray(m.end_ns, dtype=np.int64),
        list(m.label),
        m.sensor,
    )
