"""Compiled (numba) encoder and decoder of the ``gyrofree.v2`` block messages (``schemas/gyrofree/v2``).

Every column of a v2 ``ImuBlock`` / ``OrientationBlock`` is a ``Column`` sub-message: scaled integers
``k / 10^decimals`` given as zigzag-varint residuals of an order-1 or order-2 predictor (protobuf's packed
``sint64``), or lossless float64, byte-shuffled.  Per message and column the encoder finds the fewest
decimals ``d ≤ limit`` for which every value ``v`` satisfies ``round(v·10^d) / 10^d == v`` exactly (bit for
bit): a value parsed from printed text reads back as the same double.  When none does, it rounds to the
channel's quantum ``10^-limit`` if one is declared (:data:`EXACT` declares none) and otherwise stores the
values as float64; NaN, infinities and ``-0.0`` always go the float64 way.  Of the two predictors it keeps
the one with the smaller sum of absolute residuals.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from toolkit.archive.codec.wire import put_varint, varint_len

EXACT = -1
"""Channel limit meaning "exact": up to :data:`MAX_EXACT_DECIMALS` decimals, else lossless float64."""
MAX_EXACT_DECIMALS = 9
MAX_DECIMALS = 15
NAN_VALUE = np.nan
POW10 = np.array([10.0**k for k in range(23)])
TWO53 = 9007199254740992.0

ERR_WIRE_TYPE = -1
ERR_UNEQUAL = -2
ERR_MALFORMED = -3
ERR_CAPACITY = -4
"""A message holds more samples than counted for it, or than the output arrays have rows for."""

# Column sub-message fields: 1 decimals (sint32), 2 order (uint32), 3 residual (packed sint64), 4 shuffled.
_TAG_DECIMALS = 0x08
_TAG_ORDER = 0x10
_TAG_RESIDUAL = 0x1A
_TAG_SHUFFLED = 0x22


@njit(cache=True, inline="always")
def _zigzag(v):  # noqa: ANN001, ANN202
    return np.uint64((v << 1) ^ (v >> 63))


@njit(cache=True, inline="always")
def _unzigzag(u):  # noqa: ANN001, ANN202
    return np.int64(u >> 1) ^ -np.int64(u & 1)


@njit(cache=True, inline="always")
def _uvarint_len(u):  # noqa: ANN001, ANN202
    n = 1
    for b in range(7, 64, 7):  # branch-free: one comparison per possible byte
        n += u >= np.uint64(1) << np.uint64(b)
    return n


@njit(cache=True, inline="always")
def _put_uvarint(out, p, u):  # noqa: ANN001, ANN202
    while u >= np.uint64(0x80):
        out[p] = np.uint8((u & np.uint64(0x7F)) | np.uint64(0x80))
        u >>= np.uint64(7)
        p += 1
    out[p] = np.uint8(u)
    return p + 1


@njit(cache=True, inline="always")
def _get_uvarint(buf, p, end):  # noqa: ANN001, ANN202
    u = np.uint64(0)
    shift = np.uint64(0)
    while p < end:
        b = buf[p]
        p += 1
        u |= np.uint64(b & 0x7F) << shift
        if b < 0x80:
            return u, p
        shift += np.uint64(7)
        if shift > np.uint64(63):
            return u, -1
    return u, -1


@njit(cache=True)
def _exact_scaled(v, limit, k):  # noqa: ANN001, ANN202
    """The fewest decimals ``d ≤ limit`` at which every value of ``v`` is exact (see the module docstring), with
    ``k[i] = round(v[i]·10^d)`` filled in, in one pass (the values before the last step up of ``d`` again at
    the final ``d``); -1 when there is none (a non-finite value, ``-0.0``, more decimals than ``limit``, or an
    earlier value that is 2^53 or more, or not exact, at the final ``d``: near 2^53 units a value exact at fewer
    decimals may not be, and then it is at no more decimals either)."""
    d = 0
    stale = 0  # k[:stale] was scaled at a smaller d
    for i in range(v.size):
        x = v[i]
        if not np.isfinite(x) or (x == 0.0 and np.signbit(x)):
            return -1
        while True:
            s = POW10[d]
            r = np.floor(x * s + 0.5)
            if abs(r) < TWO53 and r / s == x:
                break
            d += 1
            stale = i
            if d > limit:
                return -1
        k[i] = np.int64(r)
    s = POW10[d]
    for i in range(stale):
        r = np.floor(v[i] * s + 0.5)
        if abs(r) >= TWO53 or r / s != v[i]:  # exact at fewer decimals is not always exact at these
            return -1
        k[i] = np.int64(r)
    return d


@njit(cache=True)
def decimals_of(v, limit):  # noqa: ANN001, ANN201
    """The fewest decimals ``d ≤ limit`` at which every value of ``v`` is exact (see the module docstring), or
    -1; also -1 for a non-finite value or ``-0.0``."""
    return _exact_scaled(v, limit, np.empty(v.size, dtype=np.int64))


@njit(cache=True)
def _scaled(v, d, k):  # noqa: ANN001, ANN202
    """``k = round(v·10^d)``; False when a value is not finite or too large for an exact integer."""
    s = POW10[d]
    for i in range(v.size):
        x = v[i] * s
        if not np.isfinite(x):
            return False
        r = np.floor(x + 0.5)
        if abs(r) >= TWO53:
            return False
        k[i] = np.int64(r)
    return True


@njit(cache=True, inline="always")
def _residual(k, i, order):  # noqa: ANN001, ANN202
    """Residual of ``k[i]`` from the order-1 or order-2 predictor (``k[i-1]``, ``2·k[i-1] - k[i-2]``)."""
    if i == 0:
        return k[0]
    if order == 2 and i >= 2:
        return k[i] - 2 * k[i - 1] + k[i - 2]
    return k[i] - k[i - 1]


@njit(cache=True)
def _put_int_column(out, p, field, k, n, d):  # noqa: ANN001, ANN202
    """One Column of the scaled integers ``k[:n]``: the predictor with the smaller sum of absolute residuals
    (order 2 only when strictly smaller).  Its zigzag varints are written once, after room for the longest
    header they could need, and moved down to the header written after them (whose lengths they give)."""
    c1 = 0.0
    c2 = 0.0
    for i in range(2, n):
        c1 += abs(_residual(k, i, 1))
        c2 += abs(_residual(k, i, 2))
    order = 2 if c2 < c1 else 1
    zd = _zigzag(np.int64(d))
    fixed = (1 + _uvarint_len(zd) if d != 0 else 0) + 2 + 1  # decimals, order, the residuals' tag
    top = 10 * n  # at most 10 bytes a varint
    q0 = p + 1 + varint_len(fixed + varint_len(top) + top) + fixed + varint_len(top)
    q = q0
    for i in range(n):
        q = _put_uvarint(out, q, _zigzag(_residual(k, i, order)))
    packed = q - q0
    inner = fixed + varint_len(packed) + packed
    out[p] = (field << 3) | 2
    p = put_varint(out, p + 1, inner)
    if d != 0:
        out[p] = _TAG_DECIMALS
        p = _put_uvarint(out, p + 1, zd)
    out[p] = _TAG_ORDER
    out[p + 1] = order
    out[p + 2] = _TAG_RESIDUAL
    p = put_varint(out, p + 3, packed)
    for j in range(packed):  # down (p <= q0): in order
        out[p + j] = out[q0 + j]
    return p + packed


@njit(cache=True)
def _put_float_column(out, p, field, bits, n):  # noqa: ANN001, ANN202
    inner = 1 + varint_len(8 * n) + 8 * n
    out[p] = (field << 3) | 2
    p = put_varint(out, p + 1, inner)
    out[p] = _TAG_SHUFFLED
    p = put_varint(out, p + 1, 8 * n)
    for b in range(8):
        sh = np.uint64(8 * b)
        for i in range(n):
            out[p + i] = np.uint8((bits[i] >> sh) & np.uint64(0xFF))
        p += n
    return p


@njit(cache=True, nogil=True)
def _encode(t, vals, bits, fields, limits, head, starts, out, offsets, used):  # noqa: ANN001, ANN202
    n_max = 0
    for m in range(starts.size - 1):
        n_max = max(n_max, starts[m + 1] - starts[m])
    k = np.empty(n_max, dtype=np.int64)
    p = 0
    for m in range(starts.size - 1):
        a, b = starts[m], starts[m + 1]
        n = b - a
        offsets[m] = p
        out[p : p + head.size] = head
        p += head.size
        for i in range(n):
            k[i] = t[a + i]
        p = _put_int_column(out, p, fields[0], k, n, 0)
        for c in range(vals.shape[0]):
            v = vals[c, a:b]
            lim = limits[c]
            d = _exact_scaled(v, MAX_EXACT_DECIMALS if lim < 0 else lim, k)
            if d < 0 and lim >= 0 and _scaled(v, lim, k):
                d = lim
            if d < 0:
                p = _put_float_column(out, p, fields[c + 1], bits[c, a:b], n)
                used[c, MAX_DECIMALS + 1] += n
            else:
                p = _put_int_column(out, p, fields[c + 1], k, n, d)
                used[c, d] += n
    offsets[starts.size - 1] = p
    return p


def payload_bound(head_bytes: int, n: int, n_columns: int, n_messages: int) -> int:
    """At most the bytes of the messages :func:`encode_payloads` makes of ``n`` samples of ``n_columns``
    columns cut into ``n_messages`` messages (a varint takes at most 10 bytes)."""
    return n_messages * (head_bytes + (1 + n_columns) * 24) + 10 * n * (1 + n_columns)


def message_bounds(head_bytes: int, t_ns: NDArray[np.int64], columns: list[tuple[int, NDArray[np.float64]]],
                   limits: list[int], starts: NDArray[np.int64]) -> NDArray[np.int64]:
    """At most the bytes of each message :func:`encode_payloads` makes of the same arguments, from the values
    (tighter than :func:`payload_bound`): a value takes at most 8 bytes (a scaled integer is below 2^53, so a
    residual of either predictor is below 2^55; a float64 8), fewer in a column of finite values rounded to its
    quantum (every residual is at most 4·(max|v|·10^limit + 1)); a time after the message's first at most the
    varint of 4× the largest step."""
    steps = np.diff(t_ns)
    per_sample = (int(np.max(np.abs(steps))) * 4).bit_length() // 7 + 1 if steps.size else 1
    for (_, v), lim in zip(columns, limits, strict=True):
        top = float(np.max(np.abs(v))) * 10.0**lim + 1.0 if lim >= 0 and v.size and np.all(np.isfinite(v)) else TWO53
        per_sample += min(8, int(8.0 * top + 1.0).bit_length() // 7 + 1) if top < TWO53 else 8
    return head_bytes + (1 + len(columns)) * 24 + 10 + per_sample * np.diff(starts)


def _rows_of(values: list[NDArray[np.float64]], n: int) -> NDArray[np.float64]:
    """The columns ``values`` (each (n,)) as the rows of one (k, n) array: a view when they already are the
    consecutive rows of one array (the writer's staged columns), else a copy."""
    first = values[0] if values else None
    if (first is not None and first.dtype == np.float64 and first.base is not None
            and all(v.base is first.base and v.shape == (n,) and v.strides == (8,) for v in values)):
        p0 = first.__array_interface__["data"][0]
        step = values[1].__array_interface__["data"][0] - p0 if len(values) > 1 else 8 * n
        if step >= 8 * n and all(v.__array_interface__["data"][0] == p0 + j * step for j, v in enumerate(values)):
            return np.lib.stride_tricks.as_strided(first, (len(values), n), (step, 8), writeable=False)
    vals = np.empty((len(values), n), dtype=np.float64)
    for j, v in enumerate(values):
        vals[j] = v
    return vals


def encode_payloads(head: bytes, t_ns: NDArray[np.int64], columns: list[tuple[int, NDArray[np.float64]]],
                    limits: list[int], time_field: int,
                    starts: NDArray[np.int64]) -> tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64]]:
    """The v2 messages of the pieces ``starts[i]:starts[i+1]`` of a block: ``(payloads, offsets, used)``,
    message ``i`` being ``payloads[offsets[i]:offsets[i+1]]``.

    ``columns`` are ``(field number ≤ 15, values)``, ``limits`` per column the most decimals (its quantum
    ``10^-limit``) or :data:`EXACT`.  ``used[c, d]`` counts the values of column ``c`` stored with ``d``
    decimals, ``used[c, MAX_DECIMALS + 1]`` those stored as float64."""
    n = int(t_ns.size)
    kcols = len(columns)
    vals = _rows_of([v for _, v in columns], n)
    fields = np.array([time_field] + [f for f, _ in columns], dtype=np.int64)
    if fields.max() > 15:
        raise ValueError("field numbers above 15 need two-byte tags")
    lim = np.array(limits, dtype=np.int64)
    if lim.size != kcols or lim.max(initial=-1) > MAX_DECIMALS:
        raise ValueError(f"one limit per column, at most {MAX_DECIMALS} decimals")
    m = int(starts.size) - 1
    out = np.empty(payload_bound(len(head), n, kcols, m), dtype=np.uint8)
    offsets = np.empty(m + 1, dtype=np.int64)
    used = np.zeros((kcols, MAX_DECIMALS + 2), dtype=np.int64)
    _encode(np.ascontiguousarray(t_ns, dtype=np.int64), vals, vals.view(np.uint64), fields, lim,
            np.frombuffer(head, dtype=np.uint8), np.ascontiguousarray(starts, dtype=np.int64), out, offsets, used)
    return out, offsets, used


# -- reading ---------------------------------------------------------------------------------------------------


@njit(cache=True)
def _skip(buf, q, wt, end):  # noqa: ANN001, ANN202
    """Position after a field's value of wire type ``wt`` at ``q``, or -1."""
    if wt == 0:
        _, q = _get_uvarint(buf, q, end)
        return q
    if wt == 1:
        return q + 8 if q + 8 <= end else -1
    if wt == 5:
        return q + 4 if q + 4 <= end else -1
    if wt == 2:
        ln, q = _get_uvarint(buf, q, end)
        if q < 0 or ln > np.uint64(end - q):
            return -1
        return q + np.int64(ln)
    return -1


@njit(cache=True, inline="always")
def _next_field(buf, q, end):  # noqa: ANN001, ANN202
    """The field at ``buf[q:end]`` as ``(number, wire type, value start, value end)``, the value of a
    length-delimited field being its payload.  Value end -1: the field is malformed or runs past ``end``;
    value start -1 too: its key is."""
    key, q = _get_uvarint(buf, q, end)
    f = np.int64(key >> np.uint64(3))
    wt = np.int64(key & np.uint64(7))
    if q < 0:
        return f, wt, q, q
    if wt == 2:
        ln, p = _get_uvarint(buf, q, end)
        if p < 0 or ln > np.uint64(end - p):  # unsigned: a length of 2^63 or more is not a step back
            return f, wt, q, -1
        return f, wt, p, p + np.int64(ln)
    if wt == 0:
        return f, wt, q, _get_uvarint(buf, q, end)[1]
    return f, wt, q, _skip(buf, q, wt, end)


@njit(cache=True)
def _column_count(buf, a, b):  # noqa: ANN001, ANN202
    """Values in the Column sub-message ``buf[a:b]``, or a negative error."""
    q = a
    n = 0
    while q < b:
        f, wt, s, q = _next_field(buf, q, b)
        if q < 0:
            return ERR_MALFORMED
        if f == 3 and wt == 2:
            for i in range(s, q):
                if buf[i] < 0x80:
                    n += 1
        elif f == 3 and wt == 0:
            n += 1
        elif f == 4 and wt == 2:
            n += (q - s) // 8
    return n


@njit(cache=True)
def _message_samples(buf, a, b, time_field):  # noqa: ANN001, ANN202
    q = a
    n = 0
    while q < b:
        f, wt, s, q = _next_field(buf, q, b)
        if s >= 0 and f == time_field and wt != 2:
            return ERR_WIRE_TYPE
        if q < 0:
            return ERR_MALFORMED
        if f == time_field:
            c = _column_count(buf, s, q)
            if c < 0:
                return c
            n += c
    return n


@njit(cache=True, nogil=True)
def count_samples(buf, data_starts, data_ends, time_field):  # noqa: ANN001, ANN201
    """Samples in the messages ``buf[data_starts[k]:data_ends[k]]``; negative on a message it cannot read."""
    total = 0
    for k in range(data_starts.size):
        n = _message_samples(buf, data_starts[k], data_ends[k], time_field)
        if n < 0:
            return n
        total += n
    return total


@njit(cache=True, inline="always")
def _varints(buf, q, e, out, i, n):  # noqa: ANN001, ANN202
    """Decode the zigzag varints in ``buf[q:e]`` into ``out[i:]``; returns the count after, or -1 (more
    than ``n`` values, or a varint running past ``e``)."""
    while q < e:
        if i >= n:
            return -1
        if q + 1 < e:  # fast path without data-dependent branches: a 1- or 2-byte varint
            b0 = np.uint64(buf[q])
            b1 = np.uint64(buf[q + 1])
            c0 = b0 >> np.uint64(7)
            if (c0 & (b1 >> np.uint64(7))) == np.uint64(0):
                out[i] = _unzigzag((b0 & np.uint64(0x7F)) | (((b1 & np.uint64(0x7F)) << np.uint64(7)) * c0))
                i += 1
                q += 1 + np.int64(c0)
                continue
        b0 = buf[q]
        if b0 < 0x80:
            u = np.uint64(b0)
            q += 1
        else:
            u = np.uint64(b0 & 0x7F)
            shift = np.uint64(7)
            q += 1
            while True:
                if q >= e or shift > np.uint64(63):
                    return -1
                bb = buf[q]
                q += 1
                u |= np.uint64(bb & 0x7F) << shift
                if bb < 0x80:
                    break
                shift += np.uint64(7)
        out[i] = _unzigzag(u)
        i += 1
    return i


@njit(cache=True)
def _decode_column(buf, a, b, n, ints, floats, row, col, scratch):  # noqa: ANN001, ANN202
    """Decode the Column ``buf[a:b]`` of ``n`` values into ``ints[row:]`` (a time column) or
    ``floats[row:, col]``; ``scratch`` holds at least ``n`` int64.  Returns 0 or a negative error."""
    d = 0
    order = 0
    i = 0
    shuffled = False
    unequal = False
    q = a
    # One pass: decimals and order, wherever they are, are applied after every residual has been read.  A
    # column holding more values than counted stops decoding but is still walked to its end, so that damage
    # anywhere in it (ERR_MALFORMED) is reported before the count (ERR_UNEQUAL), as two passes did.
    while q < b:
        f, wt, s, q = _next_field(buf, q, b)
        if q < 0:
            return ERR_MALFORMED
        if f == 1 and wt == 0:
            d = _unzigzag(_get_uvarint(buf, s, q)[0])
        elif f == 2 and wt == 0:
            order = np.int64(_get_uvarint(buf, s, q)[0])
        elif unequal:
            continue
        elif f == 3 and (wt == 2 or wt == 0):  # packed residuals, or one residual
            i = _varints(buf, s, q, scratch, i, n)
            unequal = i < 0
        elif f == 4 and wt == 2:
            m = (q - s) // 8
            if i + m > n:
                unequal = True
                continue
            for j in range(m):
                v = np.uint64(0)
                for byte in range(8):
                    v |= np.uint64(buf[s + byte * m + j]) << np.uint64(8 * byte)
                scratch[i + j] = np.int64(v)  # the bits, reinterpreted below
            shuffled = True
            i += m
    if d > 22 or d < -22 or order > 2:
        return ERR_MALFORMED
    if unequal:
        return ERR_UNEQUAL
    if i != n:
        return ERR_UNEQUAL
    if shuffled:
        if col < 0:
            for j in range(n):
                ints[row + j] = scratch[j]
        else:
            bits = scratch[:n].view(np.float64)
            for j in range(n):
                floats[row + j, col] = bits[j]
        return 0
    if col >= 0 and d >= 0 and n >= 2:  # predictor and scaling in one pass
        scale = POW10[d]
        k1 = scratch[0]
        floats[row, col] = k1 / scale
        if order == 0:
            for j in range(1, n):
                floats[row + j, col] = scratch[j] / scale
        elif order == 1:
            for j in range(1, n):
                k1 += scratch[j]
                floats[row + j, col] = k1 / scale
        else:
            k0 = k1
            k1 += scratch[1]
            floats[row + 1, col] = k1 / scale
            for j in range(2, n):
                k2 = scratch[j] + 2 * k1 - k0
                floats[row + j, col] = k2 / scale
                k0 = k1
                k1 = k2
        return 0
    if order == 1:
        for j in range(1, n):
            scratch[j] += scratch[j - 1]
    elif order == 2 and n >= 2:
        scratch[1] += scratch[0]
        for j in range(2, n):
            scratch[j] += 2 * scratch[j - 1] - scratch[j - 2]
    if col < 0:
        for j in range(n):
            ints[row + j] = scratch[j]
    elif d >= 0:
        scale = POW10[d]
        for j in range(n):
            floats[row + j, col] = scratch[j] / scale
    else:
        scale = POW10[-d]
        for j in range(n):
            floats[row + j, col] = scratch[j] * scale
    return 0


@njit(cache=True, nogil=True)
def message_counts(buf, data_starts, data_ends, time_field, counts):  # noqa: ANN001, ANN201
    """``counts[k]`` = samples of message ``k``; returns their sum, or a negative error."""
    total = 0
    for k in range(data_starts.size):
        n = _message_samples(buf, data_starts[k], data_ends[k], time_field)
        if n < 0:
            return n
        counts[k] = n
        total += n
    return total


@njit(cache=True)
def _decode_message(buf, a, b, n, time_field, fmap, t_out, outs, pos, seen, present, scratch):  # noqa: ANN001, ANN202
    """Decode one message of ``n`` samples into rows ``pos:pos + n``; 0 or a negative error.  The rows are
    checked against every output array first: a count that does not fit is an error, never a write past
    an array."""
    if n < 0 or pos < 0 or pos + n > t_out.shape[0]:
        return ERR_CAPACITY
    for s in range(len(outs)):
        if pos + n > outs[s].shape[0]:
            return ERR_CAPACITY
    n_fields = fmap.shape[0]
    dummy = np.empty((0, 1), dtype=np.float64)
    present[:] = False
    q = a
    while q < b:
        key, q = _get_uvarint(buf, q, b)
        if q < 0:
            return ERR_MALFORMED
        f = np.int64(key >> np.uint64(3))
        wt = np.int64(key & np.uint64(7))
        if wt == 2 and (f == time_field or (f < n_fields and fmap[f, 0] >= 0)):
            ln, q = _get_uvarint(buf, q, b)
            e = q + np.int64(ln)
            if q < 0 or e > b:
                return ERR_MALFORMED
            if f == time_field:
                err = _decode_column(buf, q, e, n, t_out, dummy, pos, -1, scratch)
            else:
                s, c = fmap[f, 0], fmap[f, 1]
                err = _decode_column(buf, q, e, n, t_out, outs[s], pos, c, scratch)
                present[s, c] = True
                seen[s] = True
            if err < 0:
                return err
            q = e
        else:
            q = _skip(buf, q, wt, b)
            if q < 0:
                return ERR_MALFORMED
    for s in range(len(outs)):
        arr = outs[s]
        for c in range(arr.shape[1]):
            if not present[s, c]:
                for i in range(n):
                    arr[pos + i, c] = NAN_VALUE
    return 0


@njit(cache=True, nogil=True)
def decode_counted(buf, data_starts, data_ends, counts, time_field, fmap, t_out, outs, pos, seen, bounds):  # noqa: ANN001, ANN201
    """:func:`decode_into` with the samples of each message given (``counts``, from :func:`message_counts`):
    no second count.  A message whose columns do not hold ``counts[k]`` values is an error (ERR_UNEQUAL),
    as are rows beyond the output arrays (ERR_CAPACITY)."""
    bounds[0] = pos
    scratch = np.empty(0, dtype=np.int64)
    present = np.zeros((len(outs), 4), dtype=np.bool_)
    for k in range(data_starts.size):
        n = counts[k]
        if scratch.size < n:
            scratch = np.empty(n, dtype=np.int64)
        err = _decode_message(buf, data_starts[k], data_ends[k], n, time_field, fmap, t_out, outs, pos, seen, present,
                              scratch)
        if err < 0:
            return err
        pos += n
        bounds[k + 1] = pos
    return pos


@njit(cache=True, nogil=True)
def decode_into(buf, data_starts, data_ends, time_field, fmap, t_out, outs, pos, seen, bounds):  # noqa: ANN001, ANN201
    """Decode the messages into ``t_out`` (int64) and the float64 arrays of ``outs`` from row ``pos``;
    ``seen[slot]`` is set for arrays that received a column and ``bounds[k+1]`` is the row after message
    ``k``.  Returns the next free row, or a negative error (ERR_*; ERR_CAPACITY when the arrays are too short
    for the samples)."""
    bounds[0] = pos
    scratch = np.empty(0, dtype=np.int64)
    present = np.zeros((len(outs), 4), dtype=np.bool_)
    for k in range(data_starts.size):
        a, b = data_starts[k], data_ends[k]
        n = _message_samples(buf, a, b, time_field)
        if n < 0:
            return n
        if scratch.size < n:
            scratch = np.empty(n, dtype=np.int64)
        err = _decode_message(buf, a, b, n, time_field, fmap, t_out, outs, pos, seen, present, scratch)
        if err < 0:
            return err
        pos += n
        bounds[k + 1] = pos
    return pos
