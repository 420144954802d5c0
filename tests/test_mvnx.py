"""MVNX converter: element-name parsing (v3, v4), time, frames, free-acceleration rebuild, privacy, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.converted import load_script, triad_enu, write_archive
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import converters.mvnx as mvnx
from converters.mvnx import MvnxConverter
from converters.registry import ConvertOptions
from toolkit.errors import InputFormatError, UserError
from toolkit.model import ImuBlock, OrientationBlock

DATA = Path(__file__).parent / "data" / "mvnx"
V4 = DATA / "walk_v4.mvnx"
V3 = DATA / "walk_v3.mvnx"
CONV = MvnxConverter()


GEN = load_script(DATA / "make_synthetic.py")
NWU_TO_ENU = Rotation.from_euler("z", 90, degrees=True)


def _collect(rec):
    imu: dict[str, list[ImuBlock]] = {}
    ori: dict[str, list[OrientationBlock]] = {}
    for b in rec.blocks:
        (imu if isinstance(b, ImuBlock) else ori).setdefault(b.sensor, []).append(b)
    out: dict[str, dict[str, np.ndarray]] = {}
    for s, v in imu.items():
        out[s] = {"t": np.concatenate([b.t_ns for b in v])}
        for k in ("acc", "gyr", "mag"):
            if v[0].__dict__[k] is not None:
                out[s][k] = np.concatenate([b.__dict__[k] for b in v])
    for s, v in ori.items():
        out.setdefault(s, {})["q"] = np.concatenate([b.q for b in v])
        out[s]["tq"] = np.concatenate([b.t_ns for b in v])
    return out


def _angle_deg(q_wxyz: np.ndarray, ref: Rotation) -> np.ndarray:
    got = Rotation.from_quat(np.concatenate([q_wxyz[:, 1:], q_wxyz[:, :1]], axis=1))
    return np.degrees((got * ref.inv()).magnitude())


def _rot(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.concatenate([q_wxyz[:, 1:], q_wxyz[:, :1]], axis=1))


# -- sniffing ---------------------------------------------------------------------------------------------------

def test_sniff(tmp_path):
    for p in (V3, V4):
        assert CONV.sniff(p, p.read_bytes()[:65536])
    only_comment = tmp_path / "c.xml"
    only_comment.write_text('<?xml version="1.0"?>\n<!-- <mvnx version="4"> -->\n<other/>\n')
    assert not CONV.sniff(only_comment, only_comment.read_bytes())
    assert not CONV.sniff(tmp_path / "x", b"0 1 2 3\n")
    assert not CONV.sniff(tmp_path / "x", b'<?xml version="1.0"?><mvnxish/>')


# -- v4: free acceleration, frame ms, dropped frames ------------------------------------------------------------

def test_v4_against_the_motion_it_was_built_from():
    rec = CONV.convert([V4], ConvertOptions())
    got = _collect(rec)
    idx = GEN.frame_indices(4)
    truth = GEN.truth(idx / GEN.RATE_HZ)
    # time: frame ms of time 0 is EPOCH_MS; index / 60 Hz gives exact ns; dropped frames 50-54 stay a gap
    expect_t = GEN.EPOCH_MS * 1_000_000 + np.rint(idx * 1e9 / 60).astype(np.int64)
    assert rec.info.clock_source == "mvnx:frame-ms" and rec.info.start_ns == GEN.EPOCH_MS * 1_000_000
    assert 50 not in idx and idx.size == 115
    for k, lab in enumerate(GEN.SENSORS):
        s = got[lab]
        assert s["t"].tolist() == expect_t.tolist() == s["tq"].tolist()
        assert np.diff(s["t"])[49] == round(6 * 1e9 / 60)  # one step over the five missing frames
        # specific force rebuilt from free acceleration: equals Rᵀ(a_lin + g ẑ) of the motion (6-decimal text)
        np.testing.assert_allclose(s["acc"], truth["acc"][:, k], atol=2e-5)
        np.testing.assert_allclose(s["mag"], truth["mag"][:, k], atol=1e-6)
        assert "gyr" not in s  # v4 files of MVN 2019 carry no sensor angular velocity
        assert _angle_deg(s["q"], NWU_TO_ENU * _rot(truth["q_sensor"][:, k])).max() < 1e-3
    for j, seg in enumerate(GEN.SEGMENTS):
        s = got["segment." + seg]
        assert s["tq"].tolist() == expect_t.tolist()
        assert _angle_deg(s["q"], NWU_TO_ENU * _rot(truth["q_segment"][:, j])).max() < 1e-3
    by = {s.name: s for s in rec.sensors}
    assert by["T8"].extra["acc_rebuilt"] and "sensorFreeAcceleration" in by["T8"].extra["acc_source"]
    assert by["segment.Head"].channels == () and by["segment.Head"].orientation_sources == ("reference",)
    assert by["segment.Head"].extra["kind"] == "body-segment" and by["RightUpperLeg"].placement == "RightUpperLeg"
    assert rec.info.source_frame["detected"] == "NWU" and rec.info.source_frame["heading_error_deg"] < 0.1
    m = rec.info.extra["mvnx"]
    assert m["calibration_frames_skipped"] == {"identity": 1, "tpose": 1, "tpose-isb": 1}
    assert m["mvnx_version"] == "4" and m["gravity_rebuild_m_s2"] == 9.81
    assert set(m["elements_not_converted"]) == {"position", "jointAngle"}


def test_v4_rebuild_hand_computed(tmp_path):
    """One sensor turned 90° about x (q = (cos45°, sin45°, 0, 0)), free acc (1, 2, 3) m/s² in the global frame:
    a_S = Rᵀ (1, 2, 3 + 9.81) = (1, 12.81, -2) since Rᵀ maps global (x, y, z) to sensor (x, z, -y)."""
    c = np.sqrt(0.5)
    p = tmp_path / "one.mvnx"
    p.write_text(f"""<?xml version="1.0"?><mvnx version="4"><subject frameRate="100" segmentCount="1">
<segments><segment label="Pelvis" id="1"/></segments><sensors><sensor label="Pelvis"/></sensors>
<frames><frame time="0" index="0" ms="1700000000000" type="normal"><orientation>1 0 0 0</orientation>
<sensorFreeAcceleration>1 2 3</sensorFreeAcceleration><sensorOrientation>{c} {c} 0 0</sensorOrientation>
</frame></frames></subject></mvnx>""")
    got = _collect(CONV.convert([p], ConvertOptions()))
    np.testing.assert_allclose(got["Pelvis"]["acc"][0], [1.0, 12.81, -2.0], atol=1e-12)
    assert got["Pelvis"]["t"].tolist() == [1_700_000_000_000_000_000]
    # without magnetometer NWU is assumed: 90° about x in NWU, then +90° about z into ENU
    expect = NWU_TO_ENU * Rotation.from_rotvec([np.pi / 2, 0, 0])
    assert _angle_deg(got["Pelvis"]["q"], expect).max() < 1e-9


# -- v3: sensor-frame acceleration, recDate, npose ---------------------------------------------------------------

def test_v3_sensor_acceleration_and_rec_date():
    rec = CONV.convert([V3], ConvertOptions())
    got = _collect(rec)
    idx = GEN.frame_indices(3)
    truth = GEN.truth(idx / GEN.RATE_HZ)
    # recDate "Thu Jun 09 12:02:17.583 2016" read as UTC: 1465473737583 ms, hand-converted
    t0 = 1_465_473_737_583_000_000
    assert rec.info.start_ns == t0 and rec.info.clock_source.startswith("mvnx:recDate")
    assert any("recDate" in w for w in rec.info.warnings)
    for k, lab in enumerate(GEN.SENSORS):
        s = got[lab]
        assert s["t"].tolist() == (t0 + np.rint(idx * 1e9 / 60).astype(np.int64)).tolist()
        np.testing.assert_allclose(s["acc"], truth["acc"][:, k], atol=1e-6)
        np.testing.assert_allclose(s["gyr"], truth["gyr"][:, k], atol=1e-5)
        assert not rec.sensor(lab).extra["acc_rebuilt"]
    assert rec.info.extra["mvnx"]["calibration_frames_skipped"]["npose"] == 1


def test_v3_start_option_and_global_frame_override():
    start = 1_500_000_000_000_000_000
    rec = CONV.convert([V3], ConvertOptions(start_ns=start, global_frame="ENU"))
    got = _collect(rec)
    assert rec.info.clock_source == "--start" and got["T8"]["t"][0] == start
    truth = GEN.truth(GEN.frame_indices(3) / GEN.RATE_HZ)
    assert _angle_deg(got["T8"]["q"], _rot(truth["q_sensor"][:, 1])).max() < 1e-3  # taken as ENU, unchanged
    # with frame ms present, --start is not used (and the user is told)
    rec4 = CONV.convert([V4], ConvertOptions(start_ns=start))
    assert rec4.info.start_ns == GEN.EPOCH_MS * 1_000_000 and any("start_ns ignored" in w for w in rec4.info.warnings)


def test_values_are_read_exactly_as_written():
    """A second, independent reader (regex over the text) agrees with the converter to the last bit."""
    import re

    text = V3.read_text()
    frames = re.findall(r'<frame [^>]*type="normal">(.*?)</frame>', text, re.S)
    mag = np.array([[float(x) for x in re.search(r"<sensorMagneticField>(.*?)</", f).group(1).split()]
                    for f in frames]).reshape(len(frames), 3, 3)
    got = _collect(CONV.convert([V3], ConvertOptions()))
    for k, lab in enumerate(GEN.SENSORS):
        assert np.array_equal(got[lab]["mag"], mag[:, k])


def test_frames_without_index_use_the_time_attribute(tmp_path):
    """Some exports leave ``index`` empty: times then come from ``time`` (ms) alone."""
    frames = "".join(f'<frame time="{t}" index="" type="normal"><sensorMagneticField>1 0 0</sensorMagneticField>'
                     "</frame>" for t in (0, 17, 33, 67))  # 50 ms missing: a dropped frame
    p = tmp_path / "noindex.mvnx"
    p.write_text('<mvnx version="3"><subject frameRate="60" recDate="Thu Jun 09 12:02:17.583 2016"><sensors>'
                 f'<sensor label="A"/></sensors><frames>{frames}</frames></subject></mvnx>')
    got = _collect(CONV.convert([p], ConvertOptions()))
    t0 = 1_465_473_737_583_000_000
    assert got["A"]["t"].tolist() == [t0, t0 + 17_000_000, t0 + 33_000_000, t0 + 67_000_000]


def test_frame_ms_before_2000_is_not_taken_as_absolute(tmp_path):
    p = tmp_path / "rel.mvnx"
    p.write_text('<mvnx version="4"><subject frameRate="100" recDateMSecsSinceEpoch="1700000000000"><sensors>'
                 '<sensor label="A"/></sensors><frames><frame type="normal" index="0" time="0" ms="5">'
                 "<sensorMagneticField>1 0 0</sensorMagneticField></frame></frames></subject></mvnx>")
    rec = CONV.convert([p], ConvertOptions())
    assert rec.info.clock_source == "mvnx:recDateMSecsSinceEpoch" and rec.info.start_ns == 1_700_000_000_000_000_000
    assert any("mvnx:frame-ms gives a start before 2000" in w for w in rec.info.warnings)


# -- privacy ----------------------------------------------------------------------------------------------------

def _archive_bytes(tmp_path: Path, rec) -> bytes:
    return write_archive(rec, tmp_path / "a.mcap").read_bytes()


def test_personal_metadata_stays_out_unless_asked(tmp_path):
    import zstandard

    def text_of(raw: bytes) -> bytes:
        # metadata records are not compressed; chunks are: decompress every zstd frame to search them too
        parts = [raw]
        d = zstandard.ZstdDecompressor()
        for i in range(len(raw) - 4):
            if raw[i:i + 4] == b"\x28\xb5\x2f\xfd":
                try:
                    parts.append(d.decompressobj().decompress(raw[i:]))
                except zstandard.ZstdError:
                    pass
        return b"".join(parts)

    plain = text_of(_archive_bytes(tmp_path, CONV.convert([V4], ConvertOptions())))
    for secret in (b"Jane", b"jdoe", b"C:\\Users", b"knee"):
        assert secret not in plain
    assert b"withheld" in plain
    (tmp_path / "a.mcap").unlink()
    rec = CONV.convert([V4], ConvertOptions(keep_personal_metadata=True))
    assert rec.info.subject == "Jane_Doe"
    kept = text_of(_archive_bytes(tmp_path, rec))
    assert b"jdoe" in kept and b"knee" in kept


# -- streaming --------------------------------------------------------------------------------------------------

def test_block_size_does_not_change_the_result():
    ref = _collect(CONV.convert([V4], ConvertOptions()))
    small = _collect(CONV.convert([V4], ConvertOptions(block_s=0.05)))
    for s in ref:
        for k in ref[s]:
            np.testing.assert_array_equal(small[s][k], ref[s][k])


def test_processed_frames_are_dropped_from_the_tree(monkeypatch):
    """iterparse must not keep the frames it has read (memory would grow with the recording)."""
    seen = []
    real = mvnx.ET.iterparse

    def spy(*a, **kw):
        for ev, el in real(*a, **kw):
            if ev == "end" and el.tag.rsplit("}", 1)[-1] == "frame":
                seen.append(el)
            yield ev, el

    monkeypatch.setattr(mvnx.ET, "iterparse", spy)
    list(CONV.convert([V4], ConvertOptions()).blocks)
    assert len(seen) > 100
    assert all(len(el) == 0 for el in seen)  # every frame element was emptied


def test_reference_agrees_with_acc_and_mag():
    """Sensor-frame acc/mag and the ENU reference of the same sensor describe the same orientation."""
    for path in (V3, V4):
        got = _collect(CONV.convert([path], ConvertOptions()))
        for lab in GEN.SENSORS:
            r = got[lab]
            ref = Rotation.from_quat(np.concatenate([r["q"][:, 1:], r["q"][:, :1]], axis=1))
            err = np.degrees((triad_enu(r["acc"], r["mag"]) * ref.inv()).magnitude())
            # |a_lin| <= 0.5·√2.04 = 0.71 m/s²: tilt <= atan(0.71 / 9.10) = 4.5°, total <= 4.5° / cos(64°) = 10.2°;
            # a wrong frame or quaternion convention would be off by >= 90°
            assert err.max() < 10.2


# -- properties -------------------------------------------------------------------------------------------------

floats = st.floats(-1e4, 1e4, allow_nan=False, width=32)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 6), sensors=st.integers(1, 3), version=st.sampled_from([3, 4]),
       sep=st.sampled_from([" ", "  ", "\n", " \t "]), data=st.data())
def test_property_any_values_any_whitespace(tmp_path, n, sensors, version, sep, data):
    labels = [f"S{i}" for i in range(sensors)]
    mag = np.array(data.draw(st.lists(floats, min_size=n * sensors * 3, max_size=n * sensors * 3)))
    gyr = np.array(data.draw(st.lists(floats, min_size=n * sensors * 3, max_size=n * sensors * 3)))
    ns = ' xmlns="http://www.xsens.com/mvn/mvnx"' if version == 4 else ""
    frames = "".join(
        f'<frame type="normal" index="{i}" time="{i * 10}">'
        f"<sensorAngularVelocity>{sep.join(repr(float(x)) for x in gyr.reshape(n, -1)[i])}</sensorAngularVelocity>"
        f"<sensorMagneticField>{sep}{sep.join(repr(float(x)) for x in mag.reshape(n, -1)[i])}{sep}"
        "</sensorMagneticField></frame>" for i in range(n))
    p = tmp_path / "p.mvnx"
    p.write_text(f'<mvnx version="{version}"{ns}><subject frameRate="100" segmentCount="0"><sensors>'
                 + "".join(f'<sensor label="{lab}"/>' for lab in labels) + '</sensors><frames>'
                 '<frame type="tpose"><orientation>1 0 0 0</orientation></frame>' + frames
                 + "</frames></subject></mvnx>")
    got = _collect(CONV.convert([p], ConvertOptions(start_ns=1_700_000_000_000_000_000)))
    for k, lab in enumerate(labels):
        assert np.array_equal(got[lab]["mag"], mag.reshape(n, sensors, 3)[:, k])
        assert np.array_equal(got[lab]["gyr"], gyr.reshape(n, sensors, 3)[:, k])
        assert got[lab]["t"].tolist() == [1_700_000_000_000_000_000 + i * 10_000_000 for i in range(n)]


# -- bad input --------------------------------------------------------------------------------------------------

def _convert_all(p: Path, **kw):
    rec = CONV.convert([p], ConvertOptions(**kw))
    return list(rec.blocks)


def test_malformed_xml_names_the_line(tmp_path):
    p = tmp_path / "bad.mvnx"
    p.write_text(V4.read_text().replace("</sensorOrientation>", "</sensorOrientatio>", 7))
    with pytest.raises(InputFormatError, match=r"bad\.mvnx, line \d+: not well-formed XML"):
        _convert_all(p)


def test_wrong_value_count_names_the_frame_line(tmp_path):
    lines = V3.read_text().splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if 'index="70"' in ln)
    a = next(i for i in range(k, len(lines)) if "<sensorAcceleration>" in lines[i])
    lines[a] = lines[a].replace("<sensorAcceleration>", "<sensorAcceleration>1.0 ")
    p = tmp_path / "bad.mvnx"
    p.write_text("".join(lines))
    with pytest.raises(InputFormatError, match=rf"line {k + 1}: frame index=70 .*holds 10 numbers; expected 9 "
                                               r"\(3 per sensor × 3 sensors\)"):
        _convert_all(p)


def test_not_a_number_and_missing_element(tmp_path):
    p = tmp_path / "bad.mvnx"
    p.write_text(V3.read_text().replace("<sensorMagneticField>", "<sensorMagneticField>abc ", 1))
    with pytest.raises(InputFormatError, match=r"frame index=0 .*'abc'; expected space-separated numbers"):
        _convert_all(p)
    text = V3.read_text()
    i = text.index('index="30"')
    j = text.index("<sensorAngularVelocity>", i)
    e = text.index("</sensorAngularVelocity>", j) + len("</sensorAngularVelocity>")
    p.write_text(text[:j] + text[e:])
    with pytest.raises(InputFormatError, match=r"frame index=30 .*has no <sensorAngularVelocity>"):
        _convert_all(p)


def test_structure_errors(tmp_path):
    p = tmp_path / "x.mvnx"
    p.write_text('<?xml version="1.0"?><other/>')
    with pytest.raises(InputFormatError, match="root element is <other>; expected <mvnx>"):
        _convert_all(p)
    p.write_text('<mvnx version="4"><subject frameRate="60"/></mvnx>')
    with pytest.raises(InputFormatError, match="no <frames> element"):
        _convert_all(p)
    p.write_text('<mvnx version="4"><subject frameRate="60"><frames><frame type="tpose"/></frames></subject></mvnx>')
    with pytest.raises(InputFormatError, match='no frame of type "normal"'):
        _convert_all(p)
    p.write_text('<mvnx version="3"><subject frameRate="60"><sensors><sensor label="A"/></sensors><frames>'
                 '<frame type="normal" index="0" time="0"><sensorMagneticField>1 0 0</sensorMagneticField></frame>'
                 "</frames></subject></mvnx>")
    with pytest.raises(UserError, match="^start_ns: needed: .*no absolute time"):
        _convert_all(p)
    with pytest.raises(UserError, match="one .mvnx file"):
        CONV.convert([V3, V4], ConvertOptions())


def test_registry_detects_the_format_and_one_file_per_archive(tmp_path):
    from typer.testing import CliRunner

    from converters import registry
    from toolkit.cli.main import app

    assert registry.detect(V3).name == registry.detect(V4).name == "mvnx"
    r = CliRunner().invoke(app, ["convert", str(DATA / "walk_v*.mvnx"), "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 2 and "one .mvnx file" in r.output


def test_time_going_back(tmp_path):
    p = tmp_path / "bad.mvnx"
    p.write_text(V4.read_text().replace('time="1000" index="60"', 'time="900" index="54"'))
    with pytest.raises(InputFormatError, match="time does not increase"):
        _convert_all(p)


# -- archive and CLI --------------------------------------------------------------------------------------------

def test_archive_and_cli(tmp_path):
    from typer.testing import CliRunner

    from toolkit.archive.reader import Archive
    from toolkit.cli.main import app

    out = tmp_path / "walk.mcap"
    r = CliRunner().invoke(app, ["convert", str(V4), "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    with Archive(out) as a:
        assert a.subject == "mvn"
        assert "/mvn/segment.Head/orientation/reference" in {c.topic for c in a.channels()}
        st_ = a.sensor_stats["Pelvis"]
        assert st_["samples"] == 115 and st_["gaps"] == 1
        assert abs(st_["gap_total_s"] - 5 / 60) < 1e-6
    bad = tmp_path / "bad.mvnx"
    bad.write_text(V4.read_text()[:5000])
    r = CliRunner().invoke(app, ["convert", str(bad), "-o", str(tmp_path / "b.mcap")])
    assert r.exit_code == 2 and "not well-formed XML" in r.output
