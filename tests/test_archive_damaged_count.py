"""A v2 message whose sample count is damaged is a clear error naming the channel, never a write or read past
a buffer: the decoder checks every message's rows against the output arrays, and the columns against the
count (the count is the time column's; a merged or split varint changes it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.archive.codec import blocks_v2, wire
from toolkit.archive.codec.blocks import IMU_SCHEMA, Counted, DecodeError, count, decode_counted, decode_messages
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.errors import UserError
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo

T0 = 1_700_000_000_000_000_000
SENTINEL = -7.25


def _messages(sizes: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """v2 ImuBlock messages of ``sizes`` samples each (acc printed to 6 decimals, gyr lossless floats)."""
    rng = np.random.default_rng(len(sizes))
    datas = []
    for k, n in enumerate(sizes):
        t = T0 + 10**9 * k + np.arange(n, dtype=np.int64) * 20_000_000
        cols = [(3 + j, np.round(rng.normal(size=n), 6)) for j in range(3)]
        cols += [(6 + j, rng.normal(size=n)) for j in range(3)]
        payloads, offsets, _ = blocks_v2.encode_payloads(wire.encode_string(1, "S"), t, cols, [-1] * 6, 2,
                                                         np.array([0, n]))
        datas.append(payloads[: offsets[-1]].tobytes())
    ends = np.cumsum([len(d) for d in datas]).astype(np.int64)
    starts = ends - np.array([len(d) for d in datas], dtype=np.int64)
    return np.frombuffer(b"".join(datas), dtype=np.uint8).copy(), starts, ends


def _guarded(n: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Output arrays of ``n`` rows that are views of larger ones filled with a sentinel: a write past row ``n``
    would show in the guard rows."""
    tb = np.full(n + 64, -1, dtype=np.int64)
    base = [np.full((n + 64, 3), SENTINEL) for _ in range(3)]
    return tb[:n], [b[:n] for b in base], tb, base


def _guards_intact(n: int, tb: np.ndarray, base: list[np.ndarray]) -> bool:
    return bool((tb[n:] == -1).all() and all((b[n:] == SENTINEL).all() for b in base))


@settings(max_examples=300, deadline=None)
@given(sizes=st.lists(st.integers(1, 80), min_size=1, max_size=200),
       which=st.integers(0, 10**6), delta=st.integers(-5, 5).filter(lambda d: d != 0))
def test_a_wrong_count_is_an_error_not_a_write_past_the_arrays(sizes: list[int], which: int, delta: int) -> None:
    """Counts that disagree with the messages (one message's count off by ``delta``) are refused, whether the
    arrays would be too short (a capacity error) or the columns do not hold that many values; on one thread or
    split over several (200 messages are split in parts)."""
    buf, starts, ends = _messages(sizes)
    good = count(IMU_SCHEMA, buf, starts, ends)
    assert good.total == sum(sizes) and good.counts is not None
    counts = good.counts.copy()
    k = which % len(sizes)
    counts[k] = max(0, counts[k] + delta)
    n = sum(sizes)  # arrays sized by the true total: a larger claimed count does not fit
    t, arrays, tb, base = _guarded(n)
    damaged = Counted(IMU_SCHEMA, buf, starts, ends, counts, int(counts.sum()))
    with pytest.raises(DecodeError, match="unequal lengths|more samples than counted"):
        decode_counted(damaged, t, arrays, 0, np.zeros(3, np.bool_), np.zeros(len(sizes) + 1, np.int64))
    assert _guards_intact(n, tb, base)


@settings(max_examples=300, deadline=None)
@given(sizes=st.lists(st.integers(1, 60), min_size=1, max_size=150),
       edits=st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255), st.sampled_from(["set", "del", "ins"])),
                      min_size=1, max_size=4))
def test_damaged_messages_decode_consistently_or_fail_cleanly(sizes: list[int],
                                                              edits: list[tuple[int, int, str]]) -> None:
    """Bytes overwritten, dropped or inserted anywhere in the messages (message bounds kept): the decoder
    returns arrays whose lengths agree with its message bounds, or raises DecodeError; nothing else."""
    buf, starts, ends = _messages(sizes)
    b = bytearray(buf.tobytes())
    bounds = list(ends)
    for pos, value, op in edits:
        p = pos % len(b)
        if op == "set":
            b[p] = value
        elif op == "del" and len(b) > 1:
            del b[p]
            bounds = [e - (e > p) for e in bounds]
        else:
            b.insert(p, value)
            bounds = [e + (e > p) for e in bounds]
    e = np.array(bounds, dtype=np.int64)
    s = np.concatenate([[0], e[:-1]]).astype(np.int64)
    data = np.frombuffer(bytes(b), dtype=np.uint8)
    try:
        t, arrays, bnd = decode_messages(IMU_SCHEMA, data, s, e)
    except DecodeError:
        return
    assert bnd[-1] == t.size and all(a is None or len(a) == t.size for a in arrays)


def _merge_first_time_varint(payloads: np.ndarray, offsets: np.ndarray, head_len: int) -> None:
    """Damage the first message: set the continuation bit of the time column's first varint's last byte, so
    that it swallows the next one and the message's sample count drops by one."""
    p = int(offsets[0]) + head_len
    assert payloads[p] == 0x12  # field 2 (timestamp_ns), length-delimited
    p = _skip_varint(payloads, p + 1)  # the column's length
    assert payloads[p] == 0x10  # order
    p += 2
    assert payloads[p] == 0x1A  # packed residuals
    p = _skip_varint(payloads, p + 1)
    while payloads[p] >= 0x80:
        p += 1
    payloads[p] |= 0x80


def _skip_varint(buf: np.ndarray, p: int) -> int:
    while buf[p] >= 0x80:
        p += 1
    return p + 1


@pytest.fixture
def damaged_archive(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An archive whose chunk CRCs are right but whose first IMU message has a damaged sample count (the
    encoder is patched to damage it before the writer frames, compresses and checksums the chunk)."""
    real = blocks_v2.encode_payloads
    done = []

    def damaging(head, t_ns, columns, limits, time_field, starts):  # noqa: ANN001, ANN202
        payloads, offsets, used = real(head, t_ns, columns, limits, time_field, starts)
        if time_field == 2 and not done:
            _merge_first_time_varint(payloads, offsets, len(head))
            done.append(True)
        return payloads, offsets, used

    monkeypatch.setattr(blocks_v2, "encode_payloads", damaging)
    n = 500
    t = T0 + np.arange(n, dtype=np.int64) * 20_000_000
    rng = np.random.default_rng(5)
    path = tmp_path / "damaged.mcap"
    info = RecordingInfo(subject="s01", start_ns=T0)
    with ArchiveWriter(path, info, [SensorInfo(name="P1", nominal_rate_hz=50.0)], force=True) as w:
        w.write(ImuBlock("P1", t, rng.normal(size=(n, 3)), None, rng.normal(size=(n, 3))))
    assert done
    return path


def test_a_damaged_count_in_an_archive_names_the_channel(damaged_archive: Path, tmp_path: Path) -> None:
    with Archive(damaged_archive) as a, pytest.raises(UserError, match=r"damaged archive \(channel /s01/P1/imu: "
                                                                       r"a message's columns have unequal lengths"):
        a.read_imu("P1")
    out = tmp_path / "out.mcap"
    r = subprocess.run([sys.executable, "-m", "toolkit.cli.main", "process", str(damaged_archive), "-o", str(out),
                        "-e", "seed"], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert "/s01/P1/imu" in r.stderr and "unequal lengths" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
