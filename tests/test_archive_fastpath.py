"""The compiled archive paths agree with the reference ones, byte for byte and sample for sample.

* ``blocks_v1.encode_payloads`` writes the same message bytes as the protobuf-generated classes'
  deterministic serialisation, and ``frame_messages`` wraps them in well-formed MCAP Message records;
* the FrameTransform previews equal protobuf's deterministic serialisation and the documented greedy
  selection, however the orientation is cut into blocks;
* files from :class:`McapWriter` pass the ``mcap`` package's CRC-validating stream reader record by record;
* the reader's compiled decoder equals the generated-class decoder, fills NaN for a column a message lacks,
  and reads the other legal encoding of these fields (unpacked repeated fields) too.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from helpers.archive_v2_oracle import imu_message, uvarint
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from toolkit.archive import metadata as md
from toolkit.archive.codec import blocks as codec
from toolkit.archive.codec import blocks_v1, wire
from toolkit.archive.codec.schemas import file_descriptor_set, message_class
from toolkit.archive.codec.transforms import channel_prefix, encode_previews
from toolkit.archive.container.records import frame_messages
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.model import ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

T0 = 1_704_067_200 * 10**9


def _records(blob: bytes) -> list[tuple[int, int, int, int, bytes]]:
    """Parse MCAP Message records: (channel, sequence, log time, publish time, data)."""
    out, p = [], 0
    while p < len(blob):
        op, length = struct.unpack_from("<BQ", blob, p)
        assert op == 5
        cid, seq, log, pub = struct.unpack_from("<HIQQ", blob, p + 9)
        out.append((cid, seq, log, pub, blob[p + 9 + 22 : p + 9 + length]))
        p += 9 + length
    assert p == len(blob)
    return out


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 400), per=st.integers(1, 120), present=st.tuples(st.booleans(), st.booleans(),
                                                                          st.booleans()), seed=st.integers(0, 99))
def test_encoded_messages_equal_the_reference_encoder(n: int, per: int, present: tuple[bool, bool, bool],
                                                      seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = T0 + np.cumsum(rng.integers(1, 10**8, n))
    arrs = [rng.normal(size=(n, 3)) if p else None for p in present]
    cols = [(num, a[:, k]) for a, nums in zip(arrs, codec.IMU_FIELDS.values(), strict=True) if a is not None
            for k, num in enumerate(nums)]
    starts = np.append(np.arange(0, n, per), n)
    payloads, offsets = blocks_v1.encode_payloads(wire.encode_string(1, "S1"), t, cols, 2, starts)
    blob, offs = frame_messages(payloads, offsets, 7, 40, t[starts[:-1]])
    recs = _records(blob)
    assert len(recs) == len(starts) - 1 == len(offs)
    for k, (cid, seq, log, pub, data) in enumerate(recs):
        a, b = starts[k], starts[k + 1]
        ref = message_class(codec.IMU_SCHEMA_V1)(sensor="S1", timestamp_ns=t[a:b].tolist())
        for x, ch in zip(arrs, ("acc", "gyr", "mag"), strict=True):
            if x is not None:
                for j, axis in enumerate("xyz"):
                    getattr(ref, f"{ch}_{axis}").extend(x[a:b, j].tolist())
        assert data == ref.SerializeToString(deterministic=True)
        assert (cid, seq, log, pub) == (7, 40 + k, int(t[a]), int(t[a]))
    q = rng.normal(size=(n, 4))
    payloads, offsets = blocks_v1.encode_payloads(wire.encode_string(1, "S1") + wire.encode_string(2, "ref"), t,
                                                  [(4 + k, q[:, k]) for k in range(4)], 3, starts)
    blob, _ = frame_messages(payloads, offsets, 2, 0, t[starts[:-1]])
    for k, (_, _, _, _, data) in enumerate(_records(blob)):
        a, b = starts[k], starts[k + 1]
        ref = message_class(codec.ORIENTATION_SCHEMA_V1)(sensor="S1", source="ref", timestamp_ns=t[a:b].tolist(),
                                               w=q[a:b, 0].tolist(), x=q[a:b, 1].tolist(), y=q[a:b, 2].tolist(),
                                               z=q[a:b, 3].tolist())
        assert data == ref.SerializeToString(deterministic=True)


def _reference_previews(t: np.ndarray, q: np.ndarray, period: int) -> list[int]:
    """The documented rule, plainly: first finite sample at or after `next`; next = its time + period."""
    chosen, nxt = [], int(t[0])
    for i in range(t.size):
        if t[i] >= nxt and np.all(np.isfinite(q[i])):
            chosen.append(i)
            nxt = int(t[i]) + period
    return chosen


def test_previews_equal_protobuf_and_the_greedy_rule() -> None:
    rng = np.random.default_rng(3)
    n = 3000
    t = T0 + np.concatenate([[0], np.cumsum(rng.integers(5_000_000, 25_000_000, n - 1))])  # t[0]: nanos = 0
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[200:260] = np.nan
    prefix = channel_prefix("world", "P/S1/reference", (0.5, 1.0, 0.0))
    period = 100_000_000
    want = _reference_previews(t, q, period)
    q[want[1]] = [1.0, 0.0, -0.0, 0.0]  # protobuf omits +0.0 and writes -0.0
    q[want[2]] = [0.0, 0.0, 0.0, 1.0]
    got_t: list[int] = []
    nxt = int(t[0])
    seq = 0
    for a in range(0, n, 137):  # any cut into blocks gives the same previews
        payloads, offs, times, nxt = encode_previews(t[a : a + 137], q[a : a + 137], nxt, period, prefix)
        recs = _records(frame_messages(payloads, offs, 3, seq, times)[0]) if times.size else []
        for (cid, s, log, pub, data), tt in zip(recs, times, strict=True):
            i = int(np.searchsorted(t, tt))
            m = FrameTransform()
            m.timestamp.FromNanoseconds(int(t[i]))
            m.parent_frame_id, m.child_frame_id = "world", "P/S1/reference"
            m.translation.x, m.translation.y, m.translation.z = 0.5, 1.0, 0.0
            m.rotation.w, m.rotation.x, m.rotation.y, m.rotation.z = (float(v) for v in q[i])
            assert data == m.SerializeToString(deterministic=True)
            assert (cid, s, log, pub) == (3, seq, int(t[i]), int(t[i]))
            seq += 1
            got_t.append(int(tt))
    assert got_t == [int(t[i]) for i in want]
    assert want[0] == 0 and t[0] % 10**9 == 0 and not any(200 <= i < 260 for i in want)


def _archive(path: Path, n_blocks: int = 40, chunk: int = 64 * 1024) -> tuple[RecordingInfo, dict]:
    rng = np.random.default_rng(1)
    info = RecordingInfo(subject="P", start_ns=T0)
    sensors = [SensorInfo("S1", nominal_rate_hz=100, channels=("acc", "gyr", "mag")),
               SensorInfo("S2", nominal_rate_hz=100, channels=("acc", "mag"))]
    data: dict[str, list] = {"S1": [], "S2": [], "q": []}
    with ArchiveWriter(path, info, sensors, chunk_size=chunk) as w:
        for k in range(n_blocks):
            t = T0 + (np.arange(100) + 100 * k) * 10_000_000
            b1 = ImuBlock("S1", t, rng.normal(size=(100, 3)), None if k % 7 == 3 else rng.normal(size=(100, 3)),
                          rng.normal(size=(100, 3)))
            b2 = ImuBlock("S2", t + 3, rng.normal(size=(100, 3)), None, rng.normal(size=(100, 3)))
            q = rng.normal(size=(100, 4))
            o = OrientationBlock("S1", "reference", t, q / np.linalg.norm(q, axis=1, keepdims=True))
            for b in (b1, b2, o):
                w.write(b)
            data["S1"].append(b1)
            data["S2"].append(b2)
            data["q"].append(o)
    return info, data


def test_writer_output_passes_mcaps_crc_validating_reader(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    _archive(p)
    with open(p, "rb") as f:
        kinds = [type(r).__name__ for r in StreamReader(f, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and "DataEnd" in kinds
    assert kinds.count("MessageIndex") >= 4 and "ChunkIndex" in kinds and "Statistics" in kinds
    with open(p, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        s = r.get_summary()
        msgs = list(r.iter_messages(log_time_order=True))
        times = [m.log_time for _, _, m in msgs]
        assert times == sorted(times) and len(msgs) == s.statistics.message_count
        assert sum(s.statistics.channel_message_counts.values()) == len(msgs)
        # chunks hold one sensor each
        by_cid = {cid: ch.metadata.get("sensor") for cid, ch in s.channels.items()}
        for ci in s.chunk_indexes:
            assert len({by_cid[c] for c in ci.message_index_offsets}) == 1


def test_compiled_reader_equals_the_message_path_and_fills_nan(tmp_path: Path) -> None:
    p = tmp_path / "a.mcap"
    _, data = _archive(p)
    with Archive(p) as a:
        got = a.read_imu("S1")
        with open(p, "rb") as fh:
            parts = [imu_message(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/P/S1/imu"])]
        np.testing.assert_array_equal(np.concatenate([x["t_ns"] for x in parts]), got.t_ns)
        np.testing.assert_array_equal(np.concatenate([x["acc"] for x in parts]), got.acc)
        parts = [x["t_ns"] for x in parts]
        np.testing.assert_array_equal(got.t_ns, np.concatenate([b.t_ns for b in data["S1"]]))
        np.testing.assert_array_equal(got.acc, np.concatenate([b.acc for b in data["S1"]]))
        gyr = np.concatenate([np.full((100, 3), np.nan) if b.gyr is None else b.gyr for b in data["S1"]])
        np.testing.assert_array_equal(got.gyr, gyr)  # NaN where a block had no gyroscope
        assert sum(len(x) for x in parts) == len(got)
        s2 = a.read_imu("S2")
        assert s2.gyr is None and np.array_equal(s2.mag, np.concatenate([b.mag for b in data["S2"]]))
        streamed = list(a.iter_imu("S2"))
        assert all(len(b) == 100 for b in streamed)  # one block per stored message
        q = a.read_orientation("S1", "reference")  # exact by default (at most 5e-8 off at 1e-7)
        np.testing.assert_allclose(q.q, np.concatenate([o.q for o in data["q"]]), rtol=0, atol=5e-8)


def _unpacked_imu(sensor: str, t: np.ndarray, acc: np.ndarray) -> bytes:
    """An ImuBlock with *unpacked* repeated fields (legal protobuf another tool might write)."""
    out = wire.encode_string(1, sensor)
    for v in t:
        out += bytes([(2 << 3) | 1]) + struct.pack("<q", int(v))
    for k, num in enumerate((3, 4, 5)):
        for v in acc[:, k]:
            out += bytes([(num << 3) | 1]) + struct.pack("<d", float(v))
    return out


def test_unpacked_fields_are_read_too(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    info = RecordingInfo(subject="P", start_ns=T0)
    sensor = SensorInfo("S1", nominal_rate_hz=100, channels=("acc",))
    p = tmp_path / "other-tool.mcap"
    t = T0 + np.arange(300) * 10_000_000
    acc = rng.normal(size=(300, 3))
    with open(p, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        w.start()
        sid = w.register_schema(codec.IMU_SCHEMA_V1, "protobuf", file_descriptor_set(codec.IMU_SCHEMA_V1))
        cid = w.register_channel("/P/S1/imu", "protobuf", sid)
        for a in range(0, 300, 100):
            w.add_message(cid, log_time=int(t[a]), data=_unpacked_imu("S1", t[a : a + 100], acc[a : a + 100]),
                          publish_time=int(t[a]))
        for name, rec in md.archive_records(info, [(sensor, {"samples": 300, "max_block_ns": 990_000_000})], []):
            w.add_metadata(name, rec)
        w.finish()
    with Archive(p) as a:
        got = a.read_imu("S1")
        np.testing.assert_array_equal(got.t_ns, t)
        np.testing.assert_array_equal(got.acc, acc)
        assert got.gyr is None
        lo, hi = int(t[50]), int(t[250])
        np.testing.assert_array_equal(np.concatenate([b.t_ns for b in a.iter_imu("S1", lo, hi)]), t[50:250])


@pytest.mark.parametrize("length", [8 * 5, 2**64 - 11], ids=["past the message", "negative"])
def test_a_v1_column_running_past_its_message_is_malformed(length: int) -> None:
    """A packed column longer than what is left of its message (or negative as an int64) is refused; the
    decoder used to read on past the message (into the next one, or beyond the buffer)."""
    n = length
    key_len = bytearray([(2 << 3) | 2])
    while n >= 0x80:
        key_len.append((n & 0x7F) | 0x80)
        n >>= 7
    key_len.append(n)
    data = wire.encode_string(1, "S1") + bytes(key_len) + struct.pack("<2q", T0, T0 + 1)
    buf = np.frombuffer(bytearray(data + bytes(64)), dtype=np.uint8)  # the next message's bytes follow
    with pytest.raises(codec.DecodeError, match="malformed"):
        codec.decode_messages(codec.IMU_SCHEMA_V1, buf, np.array([0]), np.array([len(data)]))





@settings(max_examples=200, deadline=None)
@given(n=st.integers(0, 2**63 - 1), cut=st.integers(0, 9), junk=st.binary(min_size=10, max_size=10))
def test_get_varint_reads_within_its_end(n: int, cut: int, junk: bytes) -> None:
    """A whole varint reads back (position just after it); one cut short by ``end`` says so with position
    ``end + 1`` whatever the bytes after it (v1's reader used to read up to nine bytes past a message)."""
    enc = uvarint(n)
    buf = np.frombuffer(enc + junk, dtype=np.uint8)
    assert wire.get_varint(buf, 0, len(enc)) == (n, len(enc))
    end = min(cut, len(enc) - 1)
    assert wire.get_varint(buf, 0, end)[1] == end + 1


@pytest.mark.parametrize("tail", [bytes([0x92]), bytes([(2 << 3) | 2, 0xC0]), bytes([0x08, 0xFF, 0xFF])],
                         ids=["key", "length", "varint value"])
def test_a_v1_varint_cut_by_the_message_end_is_malformed(tail: bytes) -> None:
    """A varint whose continuation bit is still set at the message's end is refused, the message's end
    bounding the read (the bytes after the message would complete the varint)."""
    data = wire.encode_string(1, "S1") + tail
    after = bytes([0x01]) + bytes(63)
    buf = np.frombuffer(bytearray(data + after), dtype=np.uint8)
    with pytest.raises(codec.DecodeError, match="malformed"):
        codec.decode_messages(codec.IMU_SCHEMA_V1, buf, np.array([0]), np.array([len(data)]))
