"""APDM Opal CSV converter: the shared 'Test Name:' export (4 sensors) and a synthetic Format=7 file.

Expected values come from reading the files by hand here (``csv``), from numpy's exact median and from
physics (gravity must end up on +z and the horizontal field on +y once the reference is in ENU).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from helpers.converted import collect, write_archive
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from converters.apdm import ApdmConverter, parse_header
from converters.registry import ConvertOptions, detect
from toolkit.archive.reader import Archive
from toolkit.conventions import EARLIEST_NS
from toolkit.errors import InputFormatError

DATA = Path(__file__).parent / "data" / "apdm"
REAL = DATA / "imuData01.csv"
F7 = DATA / "synthetic" / "format7.csv"
CONV = ApdmConverter()


def _table(path: Path, skip: int) -> tuple[list[list[str]], np.ndarray]:
    with open(path, encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[:skip], np.array([[float(x) if x else np.nan for x in r] for r in rows[skip:] if r])


def test_sniff_both_dialects():
    for p in (REAL, F7):
        assert CONV.sniff(p, p.read_bytes()[:65536])
        assert detect(p).name == "apdm"
    dot = Path(__file__).parent / "data" / "xsens-dot" / "LFemur_20210820_202113_831.csv"
    assert not CONV.sniff(dot, dot.read_bytes()[:65536])
    assert not CONV.sniff(Path("x.csv"), b"Time,a,b\n0,1,2\n")


def test_real_export_values_time_and_normalised_field():
    header, vals = _table(REAL, 4)
    names = header[2]
    rec = CONV.convert([REAL], ConvertOptions())
    got = collect(rec)
    assert [s.name for s in rec.sensors] == ["Static", "Upper", "Middle", "Lower"]
    # 1024 rows; Time steps 0.0078125 s = 1/128 s exactly (read by hand), starting at 0.007457625 s.
    assert vals.shape == (1024, 61)
    assert np.all(np.diff(vals[:, 0]).round(9) == 0.0078125)
    assert all(s.nominal_rate_hz == 128.0 for s in rec.sensors)
    # No absolute time in this dialect: the documented fallback puts the first sample at 2000-01-01T00:00Z.
    t = got["Upper"]["t"]
    np.testing.assert_array_equal(t, EARLIEST_NS + np.rint(vals[:, 0] * 1e9).astype(np.int64)
                                  - int(np.rint(vals[0, 0] * 1e9)))
    assert t[0] == 946_684_800_000_000_000 and rec.info.clock_source.startswith("assumed")
    assert rec.info.warnings
    for s in ("Static", "Upper", "Middle", "Lower"):
        c = names.index(f"{s}/Acceleration/X")
        np.testing.assert_array_equal(got[s]["acc"], vals[:, c:c + 3])
        np.testing.assert_array_equal(got[s]["gyr"], vals[:, c + 3:c + 6])
        m_ut = vals[:, c + 6:c + 9]
        scale = float(np.median(np.linalg.norm(m_ut, axis=1)))
        np.testing.assert_allclose(got[s]["mag"], m_ut / scale, rtol=1e-12)
        assert rec.sensor(s).extra["mag_normalisation"]["robust_magnitude_uT"] == pytest.approx(scale, rel=1e-6)
    assert 70 < rec.sensor("Static").extra["mag_normalisation"]["robust_magnitude_uT"] < 73


def test_real_reference_is_mapped_to_enu_with_north_on_y():
    header, vals = _table(REAL, 4)
    names = header[2]
    rec = CONV.convert([REAL], ConvertOptions())
    got = collect(rec)
    assert rec.info.source_frame["used"] == "NWU"
    assert set(rec.info.source_frame["detected"].values()) == {"NWU"}
    for s in ("Static", "Upper", "Middle", "Lower"):
        c = names.index(f"{s}/Orientation/Scalar")
        q_file = vals[:, c:c + 4]
        r = Rotation.from_quat(got[s]["q"][:, [1, 2, 3, 0]])
        m_enu = r.apply(got[s]["mag"])
        heading = np.degrees(np.arctan2(np.mean(m_enu[:, 0]), np.mean(m_enu[:, 1])))
        assert abs(heading) < 5.0  # horizontal field along +y (north)
        a_enu = r.apply(got[s]["acc"])
        assert np.median(a_enu[:, 2]) > 9.0  # gravity reaction on +z (up)
        # Second method: NWU -> ENU is a +90° turn about up applied on the global side.
        r_ref = Rotation.from_euler("z", 90, degrees=True) * Rotation.from_quat(q_file[:, [1, 2, 3, 0]])
        assert np.max((r_ref.inv() * r).magnitude()) < 1e-9


def test_format7_times_gap_labels_and_frames():
    header, vals = _table(F7, 3)
    rec = CONV.convert([F7], ConvertOptions())
    got = collect(rec)
    assert [(s.name, s.device_id) for s in rec.sensors] == [("Lumbar", "XI-000101"), ("Sternum", "XI-000202")]
    us = vals[:, 0].astype(np.int64)
    np.testing.assert_array_equal(got["Lumbar"]["t"], us * 1000)
    assert got["Lumbar"]["t"][0] == 1_683_194_400_000_000_000  # 2023-05-04T10:00:00Z
    assert rec.info.start_ns == 1_683_194_400_000_000_000
    d = np.diff(got["Lumbar"]["t"])
    # Sample 10 is missing: 85938 µs - 70312 µs (whole-µs stamps of samples 11 and 9) stays one gap.
    assert d.max() == 15_626_000 and np.count_nonzero(d > 8_000_000) == 1
    assert rec.sensors[0].nominal_rate_hz == pytest.approx(128.0, rel=1e-3)
    np.testing.assert_allclose(np.linalg.norm(got["Sternum"]["mag"], axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(got["Sternum"]["gyr"][0], [0.0, 0.5, 0.0])
    # Lumbar: identity in NWU -> ENU quaternion of a +90° turn about z; its x axis points north (+y).
    np.testing.assert_allclose(Rotation.from_quat(got["Lumbar"]["q"][0, [1, 2, 3, 0]]).apply([1, 0, 0]),
                               [0, 1, 0], atol=1e-12)
    # Sternum: x axis points west in NWU (+y) -> west in ENU (-x).
    np.testing.assert_allclose(Rotation.from_quat(got["Sternum"]["q"][0, [1, 2, 3, 0]]).apply([1, 0, 0]),
                               [-1, 0, 0], atol=1e-6)
    assert rec.info.extra["dialect"] == "format-7"


def test_format7_archive_round_trip_with_start_override(tmp_path):
    start = 1_750_000_000_000_000_000
    out = write_archive(CONV.convert([F7], ConvertOptions(start_ns=start, global_frame="ENU")), tmp_path / "apdm.mcap")
    a = Archive([out])
    imu = a.read_imu("Sternum")
    assert imu.t_ns[0] == start and imu.t_ns.size == 23
    q = a.read_orientation("Lumbar", "reference").q
    np.testing.assert_allclose(q[0], [1, 0, 0, 0], atol=1e-12)  # --global-frame ENU: no remapping
    assert a.info.source_frame["override"] == "ENU"


def test_errors_name_line_and_column(tmp_path):
    lines = REAL.read_text(encoding="utf-8").splitlines()
    bad = list(lines)
    bad[9] = bad[9].replace(",", ",oops,", 1).replace(",", "", 1)  # a non-number in the first value column
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(bad) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError) as e:
        list(CONV.convert([p], ConvertOptions()).blocks)
    assert e.value.line == 10 and "oops" in str(e.value)
    hdr = list(lines)
    hdr[2] = hdr[2].replace("Static/Acceleration/Y", "Static/Acceleration/Q")
    p2 = tmp_path / "hdr.csv"
    p2.write_text("\n".join(hdr) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="axis") as e:
        CONV.convert([p2], ConvertOptions())
    assert e.value.line == 3
    unit = list(lines)
    unit[3] = unit[3].replace("uT", "furlong", 1)
    p3 = tmp_path / "unit.csv"
    p3.write_text("\n".join(unit) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="furlong"):
        CONV.convert([p3], ConvertOptions())
    p4 = tmp_path / "other.csv"
    p4.write_text("hello,world\n1,2\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="Format=7"):
        CONV.convert([p4], ConvertOptions())


_GROUPS = [("Accelerometer", ["X", "Y", "Z"]), ("Gyroscope", ["X", "Y", "Z"]), ("Magnetometer", ["X", "Y", "Z"]),
           ("Barometer", [""]), ("Orientation", ["S", "X", "Y", "Z"])]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.text("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8),
                min_size=1, max_size=5, unique=True),
       st.permutations(range(1, 5)))
def test_format7_header_property(tmp_path_factory, labels, order):
    """Columns are found by group name and axis wherever the groups sit (Accelerometer first in each block)."""
    groups = [_GROUPS[0]] + [_GROUPS[i] for i in order]
    l1, l2, l3 = ["Format=7"], ["Time"], [""]
    expect = {}
    for k, lab in enumerate(labels):
        start = len(l2)
        block1 = [f"ID{k}", "", "", lab]
        cols: dict[str, list[int]] = {}
        for name, axes in groups:
            for j, ax in enumerate(axes):
                l2.append(name if j == 0 else "")
                l3.append(ax)
                if name != "Barometer":
                    cols.setdefault(name, []).append(len(l2) - 1)
        width = len(l2) - start
        l1 += block1 + [""] * (width - len(block1))
        expect[lab] = cols
    p = tmp_path_factory.mktemp("f7") / "h.csv"
    p.write_text("\n".join(",".join(x) for x in (l1, l2, l3)) + "\n" + ",".join(["1"] * len(l2)) + "\n")
    f = parse_header(p)
    assert [s.label for s in f.sensors] == labels
    for s in f.sensors:
        e = expect[s.label]
        assert s.columns["acc"] == e["Accelerometer"] and s.columns["gyr"] == e["Gyroscope"]
        assert s.columns["mag"] == e["Magnetometer"] and s.columns["quat"] == e["Orientation"]
        assert s.device_id == f"ID{labels.index(s.label)}"
