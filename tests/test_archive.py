"""Archive v1: schemas, lossless round trip, windows, metadata, temporary names and --force."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from toolkit.archive import metadata as md
from toolkit.archive.codec.schemas import DESCRIPTOR_SET, compiled_schemas, message_class
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter, SplitArchiveWriter, incomplete_path
from toolkit.errors import UserError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo, SourceFile

T0 = 1_600_000_000_123_456_789  # 2020-09-13, odd ns on purpose


def _recording(tmp_path: Path, n: int = 1000, rate: float = 100.0, drop: slice | None = slice(300, 305)):
    t = T0 + np.arange(n, dtype=np.int64) * int(1e9 / rate)
    if drop is not None:
        t = np.delete(t, np.arange(n)[drop])
    rng = np.random.default_rng(1)
    acc = np.round(rng.normal(0, 5, (t.size, 3)), 6)
    mag = np.round(rng.normal(0, 0.5, (t.size, 3)), 6)
    q = rng.normal(size=(t.size, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[10:20] = np.nan
    info = RecordingInfo(subject="P01", session="walk", start_ns=int(t[0]), clock_source="test",
                         converter="test", converter_version="0",
                         sources=[SourceFile("a.txt", "ab" * 32, 12)], warnings=["w1"],
                         source_frame={"header": "ENU", "detected": "NWU"})
    sensors = [SensorInfo(name="S1", device_id="00B421AF", nominal_rate_hz=rate, placement="pelvis",
                          channels=("acc", "mag"), orientation_sources=("reference",),
                          extra={"filter_profile": "human (46.1)"})]
    return info, sensors, t, acc, mag, q


def _write(path: Path, info, sensors, t, acc, mag, q, per: int = 100) -> Path:
    with ArchiveWriter(path, info, sensors) as w:
        for i in range(0, t.size, per):
            w.write(ImuBlock("S1", t[i:i + per], acc[i:i + per], None, mag[i:i + per]))
            w.write(OrientationBlock("S1", "reference", t[i:i + per], q[i:i + per]))
        w.write(EventBlock("gaps", t[:1] + 1, t[:1] + 2, ["dropped 5"], "S1"))
        w.add_channel_metadata({"topic": "/P01/S1/orientation/reference", "parameters": {"a": 1}})
    return path


def test_round_trip_is_exact(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path)
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    with Archive(p) as a:
        imu = a.read_imu("S1")
        assert imu.t_ns.dtype == np.int64
        np.testing.assert_array_equal(imu.t_ns, t)
        np.testing.assert_array_equal(imu.acc, acc)
        np.testing.assert_array_equal(imu.mag, mag)
        assert imu.gyr is None
        o = a.read_orientation("S1", "reference")
        # orientations are stored at the quantum 1e-7 (within 5e-8 per component); NaN rows survive
        np.testing.assert_allclose(o.q, q, rtol=0, atol=5e-8)
        assert np.array_equal(np.isnan(o.q), np.isnan(q))
        assert a.info.subject == "P01" and a.info.session == "walk" and a.info.start_ns == int(t[0])
        assert a.info.sources[0].sha256 == "ab" * 32
        assert a.info.source_frame == {"header": "ENU", "detected": "NWU"}
        s = a.sensor("S1")
        assert s.placement == "pelvis" and s.channels == ("acc", "mag") and s.extra["filter_profile"] == "human (46.1)"
        stats = a.sensor_stats["S1"]
        assert stats["samples"] == t.size and stats["gaps"] == 1
        assert stats["gap_total_s"] == pytest.approx(0.05)
        assert stats["observed_rate_hz"] == pytest.approx(100.0)
        ev = list(a.iter_events("gaps"))
        assert ev[0].label == ["dropped 5"] and ev[0].sensor == "S1"
        assert a.channel_records[0]["parameters"] == {"a": 1}


def test_printed_precision_survives(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=10, drop=None)
    acc[0] = [9.645108, 0.128211, -1.834658]
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    with Archive(p) as a:
        assert f"{a.read_imu('S1').acc[0, 0]:.6f}" == "9.645108"
        assert repr(float(a.read_imu("S1").acc[0, 0])) == "9.645108"


def test_embedded_schemas_decode_with_mcaps_own_protobuf_decoder(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=250)
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    seen = {}
    with open(p, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen.setdefault(schema.name, (channel.topic, message, decoded))
    assert set(seen) == {"gyrofree.v2.ImuBlock", "gyrofree.v2.OrientationBlock", "gyrofree.v2.EventBlock",
                         "foxglove.FrameTransform"}
    _, msg, imu = seen["gyrofree.v2.ImuBlock"]
    assert imu.sensor == "S1"
    assert imu.timestamp_ns.decimals == 0 and imu.timestamp_ns.order in (1, 2)
    assert len(imu.acc_x.residual) == 100 or len(imu.acc_x.shuffled) == 800
    assert not imu.HasField("gyr_x")
    assert msg.log_time == int(t[0])
    _, _, tf = seen["foxglove.FrameTransform"]
    assert tf.parent_frame_id == "world" and tf.child_frame_id == "P01/S1/reference"
    assert abs(tf.rotation.w ** 2 + tf.rotation.x ** 2 + tf.rotation.y ** 2 + tf.rotation.z ** 2 - 1) < 1e-12


def test_summary_statistics_and_chunk_options(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path)
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    with open(p, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        assert s.statistics.message_count > 0
        assert s.chunk_indexes and all(c.compression == "zstd" for c in s.chunk_indexes)
        assert all(c.message_index_length > 0 for c in s.chunk_indexes)
        names = [m.name for m in r.iter_metadata()]
    assert names.count(md.RECORDING) == 1 and names.count(md.record_name(md.SENSOR, "S1")) == 1


def test_time_window_reads_trim_exactly(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path)
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    lo, hi = int(t[150]) + 1, int(t[612])
    with Archive(p) as a:
        w = a.read_imu("S1", lo, hi)
        sel = (t >= lo) & (t < hi)
        np.testing.assert_array_equal(w.t_ns, t[sel])
        np.testing.assert_array_equal(w.acc, acc[sel])
        o = a.read_orientation("S1", "reference", lo, hi)
        np.testing.assert_array_equal(o.t_ns, t[sel])


def test_an_empty_window_has_the_columns_of_the_sensor(tmp_path: Path) -> None:
    """A window without samples (before the first, after the last, between two) reads as the sensor's channels
    with no rows, wherever it lies: a window that selected no chunk used to give None for every channel (which
    says the sensor does not carry it), one inside a chunk empty arrays."""
    info, sensors, t, acc, mag, q = _recording(tmp_path)
    p = _write(tmp_path / "a.mcap", info, sensors, t, acc, mag, q)
    with Archive(p) as a:
        for lo, hi in [(int(t[0]) - 10**10, int(t[0]) - 10**9), (int(t[-1]) + 1, int(t[-1]) + 10**9),
                       (int(t[500]) + 1, int(t[501])), (int(t[7]), int(t[7]))]:
            w = a.read_imu("S1", lo, hi)
            assert len(w) == 0 and w.gyr is None, (lo, hi)
            assert w.acc.shape == w.mag.shape == (0, 3), (lo, hi)


def test_existing_output_is_kept_without_force(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=50)
    target = tmp_path / "a.mcap"
    target.write_bytes(b"precious")
    with pytest.raises(UserError, match="exists; pass force=True"):
        ArchiveWriter(target, info, sensors)
    assert target.read_bytes() == b"precious"
    _write_forced = ArchiveWriter(target, info, sensors, force=True)
    _write_forced.write(ImuBlock("S1", t, acc, None, mag))
    assert target.read_bytes() == b"precious"  # replaced only when complete
    _write_forced.close()
    with Archive(target) as a:
        assert len(a.read_imu("S1")) == t.size


def test_failure_leaves_no_partial_file(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=50)
    target = tmp_path / "a.mcap"
    with pytest.raises(RuntimeError), ArchiveWriter(target, info, sensors) as w:
        w.write(ImuBlock("S1", t, acc, None, mag))
        assert incomplete_path(target).exists()
        raise RuntimeError("converter failed")
    assert not target.exists() and not incomplete_path(target).exists()


def test_unknown_sensor_and_unsorted_times_are_refused(tmp_path: Path) -> None:
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=50)
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        with pytest.raises(ValueError, match="does not describe"):
            w.write(ImuBlock("S2", t, acc, None, mag))
        with pytest.raises(ValueError, match="increase"):
            w.write(ImuBlock("S1", t[::-1].copy(), acc, None, mag))


@pytest.mark.parametrize("kind", ["imu", "orientation"])
@pytest.mark.parametrize("back", [0, 1, 10**9])
def test_a_block_not_after_its_channels_last_sample_is_refused(tmp_path: Path, kind: str, back: int) -> None:
    """Sample times increase strictly along a channel, from block to block too: time-window reads rely on it.  A
    block starting at (back 0) or before its channel's last sample is refused, naming the topic, and the writer
    goes on (it used to be written, and a window then held 50 of its 100 samples).  Another channel's times are
    its own."""
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=200, drop=None)

    def block(sl: slice, times: np.ndarray | None = None) -> ImuBlock | OrientationBlock:
        times = t[sl] if times is None else times
        if kind == "imu":
            return ImuBlock("S1", times, acc[sl], None, mag[sl])
        return OrientationBlock("S1", "reference", times, q[sl])

    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        w.write(block(slice(100, 200)))
        w.write(ImuBlock("S1", t[:100], acc[:100], None, mag[:100]) if kind == "orientation"
                else OrientationBlock("S1", "reference", t[:100], q[:100]))
        with pytest.raises(ValueError, match=f"/P01/S1/{'imu' if kind == 'imu' else 'orientation/reference'}.*"
                                             "increase strictly"):
            w.write(block(slice(150, 200), t[150:200] - t[150] + t[199] - back))  # starts `back` ns before the last
        if kind == "orientation":
            with pytest.raises(ValueError, match="increase strictly"):
                w.write(OrientationBlock("S1", "reference", t[::-1][:50] + 10**10, q[:50]))
    with Archive(tmp_path / "a.mcap") as a:
        got = a.read_imu("S1") if kind == "imu" else a.read_orientation("S1", "reference")
        np.testing.assert_array_equal(got.t_ns, t[100:])


@pytest.mark.parametrize(("field", "shape"), [("acc", (1, 3)), ("acc", (5,)), ("mag", (5, 1)), ("mag", (4, 3)),
                                              ("q", (1, 4)), ("q", (5, 3)), ("t_ns", (5, 1))])
def test_a_block_whose_arrays_do_not_have_one_row_per_sample_is_refused(tmp_path: Path, field: str,
                                                                        shape: tuple[int, ...]) -> None:
    """A channel is ``(n, 3)`` (orientation ``(n, 4)``) for ``n`` sample times; one row, a flat ``(n,)`` array or
    a column used to be broadcast over every sample and axis, silently.  Now it is refused, naming the array."""
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=5, drop=None)
    arrays = {"t_ns": t, "acc": acc, "mag": mag, "q": q}
    arrays[field] = np.ones(shape, dtype=np.int64 if field == "t_ns" else np.float64)
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        with pytest.raises(ValueError, match=f"{field} .*{shape}.*5"):
            if field == "q":
                w.write(OrientationBlock("S1", "reference", arrays["t_ns"], arrays["q"]))
            else:
                w.write(ImuBlock("S1", arrays["t_ns"], arrays["acc"], None, arrays["mag"]))
        w.write(ImuBlock("S1", t, acc, None, mag))
    with Archive(tmp_path / "a.mcap") as a:
        np.testing.assert_array_equal(a.read_imu("S1").acc, acc)


@pytest.mark.parametrize("kind", ["imu", "orientation"])
def test_a_block_with_float_sample_times_is_refused(tmp_path: Path, kind: str) -> None:
    """Sample times are integer ns: a float64 holds an epoch time only to 256 ns, so a cast moved the samples
    silently (T0 + 1 ns read back as T0).  A float ``t_ns`` is refused, and the writer goes on."""
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=5, drop=None)
    tf = (t + 1).astype(np.float64)
    assert int(tf[0]) != t[0] + 1  # the cast moves the time
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        with pytest.raises(ValueError, match="t_ns must be integer nanoseconds"):
            w.write(ImuBlock("S1", tf, acc, None, mag) if kind == "imu" else OrientationBlock("S1", "reference", tf, q))
        w.write(ImuBlock("S1", t, acc, None, mag))
    with Archive(tmp_path / "a.mcap") as a:
        np.testing.assert_array_equal(a.read_imu("S1").t_ns, t)


@pytest.mark.parametrize("lengths", [(3, 2, 3), (3, 3, 2), (2, 3, 3)])
def test_an_event_block_of_unequal_lengths_is_refused(tmp_path: Path, lengths: tuple[int, int, int]) -> None:
    """An EventBlock's ``start_ns``, ``end_ns`` and ``label`` hold one element per event; unequal ones used to
    be stored as they were (and read back unequal)."""
    info, sensors, *_ = _recording(tmp_path, n=5)
    a, b, c = lengths
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        with pytest.raises(ValueError, match=f"event track labels.*{a} start.*{b} end.*{c} label"):
            w.write(EventBlock("labels", T0 + np.arange(a), T0 + 1 + np.arange(b), ["x"] * c, "S1"))
        w.write(EventBlock("labels", T0 + np.arange(2), T0 + 1 + np.arange(2), ["x", "y"], "S1"))
    with Archive(tmp_path / "a.mcap") as r:
        assert [e.label for e in r.iter_events("labels")] == [["x", "y"]]


def test_day_split_has_no_gap_or_duplicate_at_the_seam(tmp_path: Path) -> None:
    info, sensors, _, _, _, _ = _recording(tmp_path, n=10)
    day = 86_400 * 10**9
    start = (T0 // day + 1) * day - 3 * 10**9  # 3 s before midnight UTC
    t = start + np.arange(1000, dtype=np.int64) * 10_000_000
    acc = np.arange(3000, dtype=np.float64).reshape(-1, 3)
    with SplitArchiveWriter(tmp_path / "s.mcap", info, sensors, split="day") as w:
        for i in range(0, t.size, 128):  # blocks that straddle midnight
            w.write(ImuBlock("S1", t[i:i + 128], acc[i:i + 128], None, None))
    assert len(w.paths) == 2
    with Archive(tmp_path) as a:
        imu = a.read_imu("S1")
        np.testing.assert_array_equal(imu.t_ns, t)
        np.testing.assert_array_equal(imu.acc, acc)
        assert a.sensor_stats["S1"]["samples"] == t.size
    with Archive(w.paths[1]) as b:
        assert int(b.read_imu("S1").t_ns[0]) == (T0 // day + 1) * day


def test_not_an_archive_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"")
    with pytest.raises(UserError, match="x.mcap"):
        Archive(p)
    p.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 40)
    with pytest.raises(UserError, match="x.mcap"):
        Archive(p)
    with pytest.raises(UserError, match="no such file"):
        Archive(tmp_path / "missing.mcap")


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 400),
    per=st.integers(1, 150),
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
)
def test_round_trip_property(tmp_path_factory, n: int, per: int, values: list[float]) -> None:
    tmp = tmp_path_factory.mktemp("rt")
    t = T0 + np.cumsum(np.random.default_rng(n).integers(1, 10**8, n)).astype(np.int64)
    with np.errstate(over="ignore", invalid="ignore"):
        acc = np.tile(values, (n, 1)) * np.arange(n)[:, None]
    info = RecordingInfo(subject="s", start_ns=int(t[0]))
    sensors = [SensorInfo(name="S1", channels=("acc",))]
    with ArchiveWriter(tmp / "p.mcap", info, sensors) as w:
        for i in range(0, n, per):
            w.write(ImuBlock("S1", t[i:i + per], acc[i:i + per]))
    with Archive(tmp / "p.mcap") as a:
        b = a.read_imu("S1")
    np.testing.assert_array_equal(b.t_ns, t)
    np.testing.assert_array_equal(b.acc, acc)


def test_shipped_descriptor_set_matches_the_proto_files(tmp_path: Path) -> None:
    """The .proto files are the source of truth: compiling them again must give the shipped FileDescriptorSet
    the message classes are built from, and the JSON names left implicit must be protoc's defaults."""
    pytest.importorskip("grpc_tools")
    root = Path(__file__).resolve().parents[1]
    protos = sorted(str(p.relative_to(root / "schemas")) for p in (root / "schemas").rglob("*.proto"))
    out = tmp_path / "fresh.binpb"
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", f"-I{root / 'schemas'}", "--include_imports",
                    f"--descriptor_set_out={out}", *protos], check=True, cwd=root / "schemas")
    fresh = FileDescriptorSet.FromString(out.read_bytes())
    assert fresh == compiled_schemas(), f"toolkit/archive/codec/{DESCRIPTOR_SET} is stale: run make proto"
    for f in fresh.file:
        for m in f.message_type:
            fields = message_class(f"{f.package}.{m.name}").DESCRIPTOR.fields_by_name
            assert {x.name: x.json_name for x in m.field} == {k: v.json_name for k, v in fields.items()}


def test_metadata_is_standard_json(tmp_path: Path) -> None:
    """NaN parameters (an estimator default) are stored as null, never as a bare NaN token."""
    import json

    info, sensors, t, acc, mag, q = _recording(tmp_path, n=20, drop=None)
    sensors[0].extra["field_dip_deg"] = float("nan")
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        w.write(ImuBlock("S1", t, acc, None, mag))
        w.add_channel_metadata({"topic": "/P01/S1/orientation/x", "parameters": {"dip": float("nan"), "k": 2.0}})
    with open(tmp_path / "a.mcap", "rb") as f:
        def refuse(token: str) -> None:
            pytest.fail(f"non-standard JSON token {token}")

        for m in make_reader(f).iter_metadata():
            for v in m.metadata.values():
                if v.startswith(("[", "{")):
                    json.loads(v, parse_constant=refuse)
    with Archive(tmp_path / "a.mcap") as a:
        assert a.channel_records[0]["parameters"] == {"dip": None, "k": 2.0}
        assert a.sensor("S1").extra["field_dip_deg"] is None


def test_a_sensor_with_orientations_only_has_statistics(tmp_path: Path) -> None:
    """MVN body segments carry only orientation/reference: their samples, span and gaps are still measured."""
    t = T0 + np.delete(np.arange(200, dtype=np.int64), [50, 51]) * 10_000_000
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    info = RecordingInfo(subject="s", start_ns=int(t[0]))
    sensors = [SensorInfo(name="segment.Pelvis", nominal_rate_hz=100.0, orientation_sources=("reference",))]
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors) as w:
        w.write(OrientationBlock("segment.Pelvis", "reference", t, q))
        w.write(OrientationBlock("segment.Pelvis", "seed", t, q))  # a second source is not counted twice
    with Archive(tmp_path / "a.mcap") as a:
        st = a.sensor_stats["segment.Pelvis"]
    assert st["samples"] == 198 and st["gaps"] == 1 and st["first_ns"] == int(t[0]) and st["last_ns"] == int(t[-1])
    assert st["gap_total_s"] == pytest.approx(0.02)


def test_events_are_read_without_parsing_the_other_channels(tmp_path: Path) -> None:
    """iter_events walks only the chunks holding event channels and finds exactly what was written."""
    info, sensors, t, acc, mag, q = _recording(tmp_path, n=3000, drop=None)
    with ArchiveWriter(tmp_path / "a.mcap", info, sensors, chunk_size=64 * 1024) as w:
        for i in range(0, t.size, 100):
            w.write(ImuBlock("S1", t[i:i + 100], acc[i:i + 100], None, mag[i:i + 100]))
            if i % 1000 == 0:
                w.write(EventBlock("gaps", t[i:i + 1], t[i:i + 1] + 5, [f"g{i}"], "S1"))
                w.write(EventBlock("labels", t[i:i + 1], t[i:i + 1] + 7, [f"walk{i}"]))
    with Archive(tmp_path / "a.mcap") as a:
        gaps = list(a.iter_events("gaps"))
        everything = list(a.iter_events())
        in_blocks = [b for b in a.iter_blocks() if isinstance(b, EventBlock)]
    assert [b.label[0] for b in gaps] == ["g0", "g1000", "g2000"]
    assert [int(b.start_ns[0]) for b in gaps] == [int(t[0]), int(t[1000]), int(t[2000])]
    assert sorted(b.label[0] for b in everything) == sorted(["g0", "g1000", "g2000", "walk0", "walk1000", "walk2000"])
    assert sorted(b.label[0] for b in in_blocks) == sorted(b.label[0] for b in everything)
    assert {b.sensor for b in everything if b.track == "labels"} == {""}
