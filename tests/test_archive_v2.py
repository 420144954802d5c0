"""Archive v2: channels at a declared quantum, exact at a text source's printed precision; v1 still read and
upgraded exactly; metadata checksummed and checked on every open; the same bytes whatever the worker count;
every message decoded by the official mcap protobuf decoder and by an independent reading of the schema."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.archive_v2_oracle import column_values, imu_message, orientation_message, uvarint
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from toolkit.archive import metadata as md
from toolkit.archive.codec import blocks_v2, wire
from toolkit.archive.codec.blocks import IMU_SCHEMA, DecodeError, decode_messages
from toolkit.archive.codec.blocks_v1 import IMU_FIELDS
from toolkit.archive.codec.schemas import message_class
from toolkit.archive.quantum import CONVERTED, Quantum, angle_error_rad
from toolkit.archive.reader import Archive
from toolkit.archive.upgrade import upgrade
from toolkit.archive.writer import ArchiveWriter
from toolkit.errors import ParameterError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

ImuMessage = message_class(IMU_SCHEMA)
DATA = Path(__file__).parent / "data"
MT = DATA / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
V1 = DATA / "archive-v1" / "mt031-v1.mcap"
T0 = 1_704_067_200 * 10**9


def _gyrofree(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "toolkit.cli.main", *args], capture_output=True, text=True)


def _printed_columns(path: Path, names: list[str]) -> dict[str, list[str]]:
    """The text of some columns of an MT Manager export, as printed (the oracle for exactness)."""
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("//")]
    head = lines[0].split("\t")
    idx = {n: head.index(n) for n in names}
    return {n: [ln.split("\t")[i] for ln in lines[1:]] for n, i in idx.items()}


def _encode_decode(values: np.ndarray, limit: int) -> tuple[np.ndarray, bytes]:
    t = T0 + np.arange(values.size, dtype=np.int64) * 10_000_000
    payloads, offsets, _ = blocks_v2.encode_payloads(wire.encode_string(1, "S"), t, [(3, values)], [limit], 2,
                                                     np.array([0, values.size]))
    buf = payloads[: offsets[-1]]
    got_t, arrays, _ = decode_messages(IMU_SCHEMA, buf, offsets[:-1], offsets[1:])
    assert np.array_equal(got_t, t)
    return arrays[0][:, 0], buf.tobytes()


# -- values -------------------------------------------------------------------------------------------------


def test_text_export_reads_back_exactly_as_printed(tmp_path: Path) -> None:
    out = tmp_path / "mt.mcap"
    p = _gyrofree("convert", str(MT), "-o", str(out))
    assert p.returncode == 0, p.stderr
    printed = _printed_columns(MT, ["Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z", "Mag_X", "Mag_Y", "Mag_Z"])
    with Archive(out) as a:
        imu = a.read_imu("00B421AF")
        assert a.sensor_stats["00B421AF"]["storage"]["acc"] == {"6": 3 * len(imu)}
    for ch in ("acc", "gyr", "mag"):
        for j, axis in enumerate("XYZ"):
            text = printed[f"{ch.capitalize()}_{axis}"]
            want = np.array([float(s) for s in text])
            got = getattr(imu, ch)[:, j]
            assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist(), (ch, axis)
            assert [f"{v:.6f}" for v in got[:50]] == text[:50]
    assert repr(float(imu.acc[0, 0])) == printed["Acc_X"][0]


@settings(max_examples=80, deadline=None)
@given(d=st.integers(0, 9), ints=st.lists(st.integers(-(10**10), 10**10), min_size=1, max_size=300))
def test_values_with_d_decimals_round_trip_exactly_at_the_fewest_decimals(d: int, ints: list[int]) -> None:
    values = np.array([float(f"{k / 10**d:.{d}f}") for k in ints])  # what parsing printed text gives
    got, data = _encode_decode(values, blocks_v2.EXACT)
    assert got.view(np.uint64).tolist() == values.view(np.uint64).tolist()
    col = ImuMessage.FromString(data).acc_x
    assert not col.shuffled and col.decimals <= d
    assert blocks_v2.decimals_of(values, 9) == col.decimals


@pytest.mark.parametrize("values", [[1e8, 1e-9], [3e7, 5e-9, 2.0], [123456789.0, 1e-9, -4.5], [2.0**52, 0.5]])
def test_a_large_value_before_one_needing_more_decimals_reads_back_exactly(values: list[float]) -> None:
    """The decimals a column needs are found value by value; a value before the one that needs the most may not
    fit an exact integer at those (1e8 at 9 decimals is above 2^53): the column is then stored as float64. (It
    used to be written with the integers left over from the column before: the sample times.)"""
    v = np.array(values)
    got, data = _encode_decode(v, blocks_v2.EXACT)
    assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist()
    assert ImuMessage.FromString(data).acc_x.shuffled
    assert blocks_v2.decimals_of(v, 9) == -1


@pytest.mark.parametrize("values", [[8994485.33245, 0.675767442], [4289610.588, 0.911993266],
                                    [34452660.7, 0.13981026, 1.0]])
def test_a_value_exact_at_fewer_decimals_but_not_at_the_final_ones_reads_back_exactly(values: list[float]) -> None:
    """A value that is exact at the decimals of the values before it is scaled again at the decimals a later value
    needs; at those it may no longer be exact (8994485.33245 at 9 decimals is 8994485332450002, just below 2^53:
    it reads back as 8994485.332450002).  Such a column has no exact decimals: it is stored as float64.  (It used
    to be stored at the later value's decimals, the earlier value silently changed by one unit.)"""
    v = np.array(values)
    got, data = _encode_decode(v, blocks_v2.EXACT)
    assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist()
    assert ImuMessage.FromString(data).acc_x.shuffled
    assert blocks_v2.decimals_of(v, 9) == -1


def _fewest_exact_decimals(values: list[float], limit: int) -> int:
    """The oracle of :func:`blocks_v2.decimals_of`, by its definition: the fewest ``d ≤ limit`` at which every value
    is ``round(v·10^d) / 10^d`` bit for bit (a scaled integer below 2^53), or -1."""
    if any(not math.isfinite(x) or math.copysign(1.0, x) < 0 and x == 0 for x in values):
        return -1
    for d in range(limit + 1):
        s = 10.0**d
        if all(abs(r := math.floor(x * s + 0.5)) < 2**53 and r / s == x for x in values):
            return d
    return -1


def _printed(rng: np.random.Generator, n: int, most: int) -> list[float]:
    """``n`` values as parsed from text printed with fewer than ``most`` decimals, then one printed with ``most``:
    small ones, ones of any size below 2^53 units at ``most`` decimals, and ones in the narrow band where scaling
    to more decimals may stop being exact (2^51 to 2^53 units at ``most`` decimals; about 1 in 20 is not exact
    there)."""
    out = []
    for _ in range(n):
        d = int(rng.integers(0, most))
        up = 10 ** (most - d)
        kind = int(rng.integers(0, 3))
        if kind == 0:
            k = int(rng.integers(-(10**7), 10**7))
        elif kind == 1:
            k = int(rng.integers(-(2**53) // up, 2**53 // up))
        else:
            k = int(rng.integers(2**51 // up, 2**53 // up)) * int(rng.choice([1, -1]))
        out.append(float(f"{k / 10**d:.{d}f}"))
    return [*out, float(f"{int(rng.integers(1, 10**most)) / 10**most:.{most}f}")]


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 40), most=st.integers(1, 12),
       limit=st.sampled_from([blocks_v2.EXACT, 3, 7, 9, 12]), order=st.sampled_from(["as drawn", "reversed"]))
def test_the_decimals_found_are_the_fewest_at_which_every_value_is_exact(seed: int, n: int, most: int, limit: int,
                                                                          order: str) -> None:
    """Values with 0 to 12 printed decimals and any magnitude below 2^53 units, in any order: the column's decimals
    are those of the definition (an independent search, value by value at every ``d``), and the values read back
    bit for bit when exact decimals exist, else as float64 (exact) or within half the declared quantum."""
    values = _printed(np.random.default_rng(seed), n, most)
    if order == "reversed":  # the value with the most decimals first: the others are scaled once, at its decimals
        values = values[::-1]
    lim = blocks_v2.MAX_EXACT_DECIMALS if limit == blocks_v2.EXACT else limit
    want = _fewest_exact_decimals(values, lim)
    v = np.array(values)
    assert blocks_v2.decimals_of(v, lim) == want
    got, data = _encode_decode(v, limit)
    col = ImuMessage.FromString(data).acc_x
    if want >= 0:
        assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist()
        assert not col.shuffled and col.decimals == want
    elif limit == blocks_v2.EXACT:
        assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist() and col.shuffled
    else:
        assert np.all(np.abs(got - v) <= 0.5 * 10.0**-limit * (1 + 1e-9) + 1e-12 * np.abs(v))


@settings(max_examples=80, deadline=None)
@given(d=st.integers(0, 12), values=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=200))
def test_a_declared_quantum_bounds_the_error_by_half_a_quantum(d: int, values: list[float]) -> None:
    v = np.array(values)
    got, _ = _encode_decode(v, d)
    assert np.all(np.abs(got - v) <= 0.5 * 10.0**-d * (1 + 1e-9) + 1e-12 * np.abs(v))


@settings(max_examples=40, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=100))
def test_values_no_quantum_fits_are_stored_as_lossless_float(values: list[float]) -> None:
    v = np.array(values)
    got, data = _encode_decode(v, blocks_v2.EXACT)
    assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist()  # NaN payloads, -0.0, inf included
    col = ImuMessage.FromString(data).acc_x
    if not col.shuffled:
        assert blocks_v2.decimals_of(v, 9) >= 0


@settings(max_examples=150, deadline=None)
@given(limits=st.lists(st.sampled_from([blocks_v2.EXACT, 0, 3, 7, 9, 12, 15]), min_size=1, max_size=9),
       scale=st.sampled_from([1e-9, 1.0, 1e3, 1e7, 1e12, 1e300]), steps=st.integers(1, 10**12),
       cuts=st.lists(st.integers(1, 199), max_size=6), seed=st.integers(0, 2**32 - 1),
       odd=st.sampled_from([None, np.nan, np.inf, -0.0, 2.0**60]))
def test_message_bounds_bound_every_message(limits: list[int], scale: float, steps: int, cuts: list[int], seed: int,
                                            odd: float | None) -> None:
    """The writer defers a message to its encoder thread by :func:`blocks_v2.message_bounds`: it is never less
    than the message's bytes (whatever the values, quanta, time steps and message cuts)."""
    rng = np.random.default_rng(seed)
    n = 200
    t = 1_700_000_000 * 10**9 + np.cumsum(rng.integers(1, steps + 1, n))
    with np.errstate(over="ignore"):  # (1e300 rounded to decimals: inf, a value like any other here)
        cols = [(2 + c, np.round(rng.normal(size=n) * scale, int(rng.integers(0, 10)))) for c in range(len(limits))]
    if odd is not None:
        cols[0][1][int(rng.integers(0, n))] = odd
    starts = np.array(sorted({0, n, *cuts}), dtype=np.int64)
    head = wire.encode_string(1, "s")
    payloads, offsets, _ = blocks_v2.encode_payloads(head, t, cols, limits, 1, starts)
    bounds = blocks_v2.message_bounds(len(head), t, cols, limits, starts)
    assert np.all(np.diff(offsets) <= bounds)


def test_negative_zero_and_nan_keep_their_bits() -> None:
    v = np.array([1.5, -0.0, 2.25])  # exact: -0.0 has no scaled integer of its own
    got, data = _encode_decode(v, blocks_v2.EXACT)
    assert got.view(np.uint64).tolist() == v.view(np.uint64).tolist()
    assert ImuMessage.FromString(data).acc_x.shuffled


def test_orientation_quantum_and_its_stated_angle_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = T0 + np.arange(500) * 10_000_000
    p = tmp_path / "o.mcap"
    with ArchiveWriter(p, RecordingInfo(subject="P", start_ns=T0), [SensorInfo("S", channels=())],
                       quantum=CONVERTED) as w:
        w.write(OrientationBlock("S", "est", t, q))
    with Archive(p) as a:
        got = a.read_orientation("S", "est").q
        meta = next(c.metadata for c in a.channels() if c.topic == "/P/S/orientation/est")
    # the angle between written and read rotations, by an independent formula
    dot = np.abs(np.sum(got * q, axis=1)) / np.linalg.norm(got, axis=1)
    angle = 2 * np.arccos(np.clip(dot, -1, 1))
    assert angle.max() <= angle_error_rad(7) == pytest.approx(2e-7)
    assert meta["quantum"] == "1e-07" and float(meta["angle_error_max_rad"]) == pytest.approx(2e-7)
    assert math.degrees(angle_error_rad(7)) < 1e-4
    p2 = tmp_path / "exact.mcap"  # the writer's default: exact (lossless float64 for such values)
    with ArchiveWriter(p2, RecordingInfo(subject="P", start_ns=T0), [SensorInfo("S", channels=())]) as w:
        w.write(OrientationBlock("S", "est", t, q))
    with Archive(p2) as a:
        assert a.read_orientation("S", "est").q.tobytes() == q.tobytes()


def test_quantum_option_parsing() -> None:
    q = Quantum.parse("acc=1e-6, mag=0.001,orientation=exact")
    assert (q.acc, q.gyr, q.mag, q.orientation) == (6, blocks_v2.EXACT, 3, blocks_v2.EXACT)
    for bad in ("acc=2e-6", "acc", "speed=1e-3", "acc=1e-30", "acc=-1"):
        with pytest.raises(ParameterError, match="quantum"):
            Quantum.parse(bad)


# -- the official decoder and the schema ----------------------------------------------------------------------


def test_the_official_decoder_decodes_every_message_and_agrees_with_the_reader(tmp_path: Path) -> None:
    out = tmp_path / "mt.mcap"
    assert _gyrofree("convert", str(MT), "-o", str(out)).returncode == 0
    decoded = 0
    imu_parts, q_parts = [], []
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        total = reader.get_summary().statistics.message_count
        for schema, _, message, obj in reader.iter_decoded_messages():
            decoded += 1
            if schema.name == "gyrofree.v2.ImuBlock":
                assert obj.timestamp_ns.decimals == 0 and obj.acc_x.decimals == 6
                imu_parts.append(imu_message(message.data))
            elif schema.name == "gyrofree.v2.OrientationBlock":
                q_parts.append(orientation_message(message.data))
    assert decoded == total > 0
    with Archive(out) as a:
        imu = a.read_imu("00B421AF")
        q = a.read_orientation("00B421AF", "reference")
    for k in ("t_ns", "acc", "gyr", "mag"):
        want = np.concatenate([p[k] for p in imu_parts])
        assert getattr(imu, k).tobytes() == want.tobytes(), k
    assert q.q.tobytes() == np.concatenate([p["q"] for p in q_parts]).tobytes()


def test_unpacked_residuals_and_fields_out_of_order_are_read() -> None:
    """Legal protobuf another writer might produce: unpacked sint64, decimals after the residuals."""
    m = ImuMessage(sensor="S")
    m.timestamp_ns.order = 1
    m.timestamp_ns.residual.extend([T0, 10, 10])
    body = m.SerializeToString()
    col = b"".join(bytes([0x18]) + _zigzag_varint(r) for r in (1234, 1, -2))
    col += bytes([0x10, 1, 0x08, 12])  # order 1, decimals 6 (zigzag 12)
    data = body + bytes([0x1A, len(col)]) + col  # acc_x, hand-written
    buf = np.frombuffer(data, dtype=np.uint8)
    t, arrays, _ = decode_messages(IMU_SCHEMA, buf, np.array([0]), np.array([buf.size]))
    assert t.tolist() == [T0, T0 + 10, T0 + 20]
    assert arrays[0][:, 0].tolist() == [1234e-6, 1235e-6, 1233e-6] == column_values(
        ImuMessage.FromString(data).acc_x).tolist()
    assert np.isnan(arrays[0][:, 1]).all() and arrays[1] is None


def _zigzag_varint(v: int) -> bytes:
    u = (v << 1) ^ (v >> 63)
    out = bytearray()
    while u >= 0x80:
        out.append((u & 0x7F) | 0x80)
        u >>= 7
    out.append(u)
    return bytes(out)


# -- v1 ---------------------------------------------------------------------------------------------------------


def test_v1_archives_still_read_exactly() -> None:
    printed = _printed_columns(MT, ["Acc_X", "Gyr_Y", "Mag_Z"])
    with Archive(V1) as a:
        imu = a.read_imu("00B421AF")
        assert len(imu) == 300 and a.channels()[0].schema == "gyrofree.v1.ImuBlock"
        assert [float(s) for s in printed["Acc_X"][:300]] == imu.acc[:, 0].tolist()
        assert [float(s) for s in printed["Gyr_Y"][:300]] == imu.gyr[:, 1].tolist()
        assert [float(s) for s in printed["Mag_Z"][:300]] == imu.mag[:, 2].tolist()
        assert [e.label for e in a.iter_events()] == [["moving"]]
        assert a.channel_records[0]["estimator"] == "xsens"
        assert len(a.read_orientation("00B42263", "reference")) == 299


def test_upgrade_keeps_every_sample_exactly(tmp_path: Path) -> None:
    out = tmp_path / "up.mcap"
    p = _gyrofree("upgrade", str(V1), "-o", str(out))
    assert p.returncode == 0, p.stderr
    with Archive(V1) as old, Archive(out) as new:
        assert {c.schema for c in new.channels()} >= {"gyrofree.v2.ImuBlock", "gyrofree.v2.OrientationBlock"}
        assert new.sensor_names == old.sensor_names and new.info.start_ns == old.info.start_ns
        for s in old.sensor_names:
            a, b = old.read_imu(s), new.read_imu(s)
            for k in ("t_ns", "acc", "gyr", "mag"):
                assert getattr(a, k).tobytes() == getattr(b, k).tobytes()
            assert old.read_orientation(s, "reference").q.tobytes() == new.read_orientation(s, "reference").q.tobytes()
        assert [e.label for e in new.iter_events()] == [["moving"]]
        assert new.channel_records == old.channel_records
    assert upgrade(out, tmp_path / "again.mcap").exists()  # v2 -> v2 is allowed too


def test_upgrade_keeps_the_messages_of_channels_that_hold_no_blocks(tmp_path: Path) -> None:
    """A typed record written with ``write_message`` (a sensor's magnetometer calibration, or any other message
    class) is copied by ``upgrade`` with its log time, sensor and channel metadata: v2 -> v2 (a split recording
    made one file) used to drop it, silently."""
    from google.protobuf.timestamp_pb2 import Timestamp

    from toolkit.archive.topics import calibration_topic

    p = tmp_path / "c.mcap"
    topic = calibration_topic("P", "S1", "mag")
    with ArchiveWriter(p, RecordingInfo(subject="P", start_ns=T0), [SensorInfo("S1")]) as w:
        w.write(ImuBlock("S1", T0 + np.arange(10), np.zeros((10, 3))))
        w.write_message(topic, Timestamp(seconds=5, nanos=7), T0 + 3, sensor="S1", metadata={"fitted_on": "all"})
        w.write(EventBlock("gaps", np.array([T0]), np.array([T0 + 1]), ["x"], "S1"))
    upgrade(p, tmp_path / "u.mcap")
    with Archive(tmp_path / "u.mcap") as a:
        assert a.read_messages(topic) == [(T0 + 3, Timestamp(seconds=5, nanos=7).SerializeToString())]
        ch = next(c for c in a.channels() if c.topic == topic)
        assert ch.schema == "google.protobuf.Timestamp" and ch.sensor == "S1" and ch.metadata["fitted_on"] == "all"
        assert ch.metadata["kind"] == "calibration" and ch.metadata["sensor"] == "S1"
        assert [c.topic for c in a.channels()] == ["/P/S1/calibration/mag", "/P/S1/events/gaps", "/P/S1/imu"]


# -- metadata checksums -------------------------------------------------------------------------------------------


def _small(path: Path) -> Path:
    t = T0 + np.arange(200) * 10_000_000
    with ArchiveWriter(path, RecordingInfo(subject="P", start_ns=T0), [SensorInfo("S1", nominal_rate_hz=100.0),
                                                                       SensorInfo("S2", nominal_rate_hz=100.0)]) as w:
        for s in ("S1", "S2"):
            w.write(ImuBlock(s, t, np.round(np.random.default_rng(1).normal(size=(200, 3)), 4)))
        w.write(EventBlock("gaps", t[:1], t[1:2], ["x"], "S1"))
        w.add_channel_metadata({"topic": "/P/S1/orientation/seed", "estimator": "seed", "parameters": {"a": 1}})
    return path


def test_metadata_records_are_named_uniquely_and_signed(tmp_path: Path) -> None:
    p = _small(tmp_path / "a.mcap")
    with open(p, "rb") as f:
        recs = [(m.name, m.metadata) for m in make_reader(f).iter_metadata()]
    names = [n for n, _ in recs]
    assert names == ["gyrofree.recording", "gyrofree.sensor/S1", "gyrofree.sensor/S2",
                     "gyrofree.channel//P/S1/orientation/seed"]
    for name, rec in recs:
        assert rec["checksum"] == md.checksum(name, rec)


@pytest.mark.parametrize(("needle", "record"), [(b"100.0", "gyrofree.sensor/S2"),
                                                (b"2024-01-01T00:00:00", "gyrofree.recording")])
def test_a_flipped_bit_in_metadata_is_an_error_naming_the_record(tmp_path: Path, needle: bytes, record: str) -> None:
    p = _small(tmp_path / "a.mcap")
    data = bytearray(p.read_bytes())
    data[data.rfind(needle)] ^= 0x08  # the last occurrence: S2's rate ('1' -> '9'), the recording's start year
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(md.MetadataDamaged, match=record.replace(".", r"\.")):
        Archive(bad)
    r = _gyrofree("info", str(bad))
    assert r.returncode == 2 and record in r.stderr and "Traceback" not in r.stderr
    r = _gyrofree("info", "--verify", str(bad))
    assert r.returncode != 0 and record in r.stdout + r.stderr


def test_process_does_not_launder_damaged_metadata(tmp_path: Path) -> None:
    p = _small(tmp_path / "a.mcap")
    data = bytearray(p.read_bytes())
    data[data.rfind(b"100.0")] ^= 0x08
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = _gyrofree("process", str(bad), "-o", str(tmp_path / "p.mcap"), "-e", "triad")
    assert r.returncode == 2 and "gyrofree.sensor/S" in r.stderr and not (tmp_path / "p.mcap").exists()


# -- reproducible bytes and typed extra channels ------------------------------------------------------------------


def test_process_writes_the_same_bytes_whatever_the_worker_count(tmp_path: Path) -> None:
    raw = tmp_path / "sim.mcap"
    assert _gyrofree("simulate", "--sensors", "3", "--duration", "3m", "-o", str(raw), "-q").returncode == 0
    outs = []
    for j in ("1", "2"):
        out = tmp_path / f"p{j}.mcap"
        r = _gyrofree("process", str(raw), "-o", str(out), "-e", "seed", "-e", "triad", "-j", j)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


def test_a_typed_extra_channel_is_written_and_read_back(tmp_path: Path) -> None:
    from google.protobuf.timestamp_pb2 import Timestamp

    from toolkit.archive.topics import calibration_topic, parse_topic

    p = tmp_path / "c.mcap"
    topic = calibration_topic("P", "S1", "mag")
    with ArchiveWriter(p, RecordingInfo(subject="P", start_ns=T0), [SensorInfo("S1")]) as w:
        w.write(ImuBlock("S1", T0 + np.arange(10), np.zeros((10, 3))))
        w.write_message(topic, Timestamp(seconds=5, nanos=7), T0, sensor="S1", metadata={"fitted_on": "all"})
    with Archive(p) as a:
        (log_time, data), = a.read_messages(topic)
        ch = next(c for c in a.channels() if c.topic == topic)
    assert log_time == T0 and Timestamp.FromString(data) == Timestamp(seconds=5, nanos=7)
    assert ch.schema == "google.protobuf.Timestamp" and ch.kind == "calibration" and ch.metadata["fitted_on"] == "all"
    assert parse_topic(topic).source == "mag"
    with open(p, "rb") as f:  # self-describing: the official decoder builds the class from the embedded schema
        got = [obj for s, _, _, obj in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
               if s.name == "google.protobuf.Timestamp"]
    assert got[0].seconds == 5 and got[0].nanos == 7


def test_recover_drops_damaged_metadata_instead_of_re_signing_it(tmp_path: Path) -> None:
    from toolkit.archive.recover import recover
    from toolkit.archive.verify import verify_archive

    p = _small(tmp_path / "a.mcap")
    data = bytearray(p.read_bytes())
    data[data.rfind(b"100.0")] ^= 0x08  # S2's rate
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    res = recover(bad, tmp_path / "r.mcap")
    assert "gyrofree.sensor/S2" in res.warnings[0] and verify_archive(tmp_path / "r.mcap").ok
    with Archive(tmp_path / "r.mcap") as a:  # S2 rebuilt from its samples, without the damaged rate
        assert a.sensor("S2").nominal_rate_hz is None and a.sensor("S1").nominal_rate_hz == 100.0
        assert a.sensor_stats["S2"]["samples"] == 200


def test_many_messages_decoded_on_threads_match_the_oracle_row_for_row() -> None:
    """Enough messages that the decoder splits them over threads: every row, NaN fill, bound and error is
    the one the plain-protobuf oracle (and a one-thread decode) gives."""
    rng = np.random.default_rng(7)
    pieces, datas = [], []
    t_next = T0
    for m in range(400):
        n = int(rng.integers(1, 40))
        t = t_next + np.cumsum(rng.integers(1, 3_000_000, n)).astype(np.int64)
        t_next = int(t[-1])
        cols = [(3, np.round(rng.normal(0, 9.81, n), 3)), (4, np.round(rng.normal(0, 9.81, n), 3)),
                (5, rng.normal(0, 1e6, n).round(2))]  # residuals of 1, 2 and 3+ varint bytes
        if m % 3:
            cols += [(f, rng.normal(0, 1, n)) for f in (6, 7, 8)]  # not exact decimals: shuffled float64
        payloads, offsets, _ = blocks_v2.encode_payloads(wire.encode_string(1, "S"), t, cols, [-1] * len(cols), 2,
                                                         np.array([0, n]))
        datas.append(payloads[: offsets[-1]].tobytes())
        pieces.append(n)
    buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
    ends = np.cumsum([len(d) for d in datas])
    starts = ends - np.array([len(d) for d in datas])
    t, arrays, bounds = decode_messages(IMU_SCHEMA, buf, starts, ends)
    assert bounds.tolist() == [0, *np.cumsum(pieces).tolist()]
    for k, data in enumerate(datas):
        want = imu_message(data)
        rows = slice(bounds[k], bounds[k + 1])
        assert np.array_equal(t[rows], want["t_ns"])
        assert arrays[0][rows].tobytes() == want["acc"].tobytes()
        if "gyr" in want:
            assert arrays[1][rows].tobytes() == want["gyr"].tobytes()
        else:
            assert np.isnan(arrays[1][rows]).all()
    assert arrays[2] is None
    n = int(bounds[-1])
    one_t, one = np.empty(n, np.int64), tuple(np.empty((n, 3)) for _ in range(3))
    seen, one_bounds = np.zeros(3, np.bool_), np.zeros(len(datas) + 1, np.int64)
    assert blocks_v2.decode_into(buf, starts, ends, 2, IMU_FIELDS, one_t, one, 0, seen, one_bounds) == n
    assert np.array_equal(one_t, t) and one[0].tobytes() == arrays[0].tobytes()
    assert one[1].tobytes() == arrays[1].tobytes() and seen.tolist() == [True, True, False]
    cut = buf.copy()
    cut[starts[350] + 5 : ends[350]] = 0xFF  # a message late in the last part, malformed
    with pytest.raises(DecodeError):
        decode_messages(IMU_SCHEMA, cut, starts, ends)
    if hasattr(os, "fork"):  # a forked child (multiprocessing's default) decodes too, without hanging
        pid = os.fork()
        if pid == 0:
            os._exit(0 if np.array_equal(decode_messages(IMU_SCHEMA, buf, starts, ends)[0], t) else 3)
        for _ in range(600):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            time.sleep(0.05)
        else:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
        assert done and os.waitstatus_to_exitcode(status) == 0



@pytest.mark.parametrize("column", [False, True], ids=["message field", "column field"])
def test_a_length_of_2_to_the_63_or_more_is_malformed_not_a_step_back(column: bool) -> None:
    """A length-delimited field whose length reads as a negative int64 (here -11: back to its own key) is
    refused as malformed; it used to send the walk back to the field's key, forever."""
    back = 2**64 - 11
    if column:  # inside the time Column: a residual field (3) pointing back
        inner = bytes([0x1A]) + uvarint(back) + bytes(8)
        data = wire.encode_string(1, "S") + bytes([0x12]) + uvarint(len(inner)) + inner
    else:  # an unknown field (4) of the message
        data = wire.encode_string(1, "S") + bytes([0x22]) + uvarint(back) + bytes(8)
    buf = np.frombuffer(bytearray(data), dtype=np.uint8)
    with pytest.raises(DecodeError, match="malformed"):
        decode_messages(IMU_SCHEMA, buf, np.array([0]), np.array([buf.size]))
