"""Property tests (hypothesis) for the text parsers (xsens-mt, xsens-dot, generic-csv, apdm): generated valid exports
convert to exactly what they say.

Each example writes a random but valid export (random values, counters that start anywhere, wrap and drop
packets, any supported delimiter and line ending), converts it through ``gyrofree convert`` and compares the
archive with the numbers that were written: ``float(text)`` for every value, the unwrapped counter (by a
plain-Python unwrapping, not the converter's) for every time stamp.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from helpers.converted import mapping_toml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.cli.main import app

START_NS = 1_706_688_000 * 10**9  # 2024-01-31T08:00:00Z
# No shrinking: each example runs the whole CLI, and the failing example is printed as generated.
PROPS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                 phases=[Phase.explicit, Phase.generate], suppress_health_check=[HealthCheck.too_slow])

VALUE = st.floats(-50, 50, allow_nan=False).map(lambda v: round(v, 6))


def _unwrap_by_hand(counters: list[int], modulus: int) -> list[int]:
    out, offset = [counters[0]], 0
    for prev, cur in zip(counters, counters[1:], strict=False):
        if cur < prev:
            offset += modulus
        out.append(cur + offset)
    return out


@st.composite
def mt_exports(draw):
    n = draw(st.integers(2, 120))
    start = draw(st.integers(0, 65535))
    steps = draw(st.lists(st.sampled_from([1, 1, 1, 1, 2, 3]), min_size=n - 1, max_size=n - 1))
    counters = [start]
    for s in steps:
        counters.append((counters[-1] + s) % 65536)
    acc = draw(st.lists(st.tuples(VALUE, VALUE, VALUE), min_size=n, max_size=n))
    gyr = draw(st.lists(st.tuples(VALUE, VALUE, VALUE), min_size=n, max_size=n))
    mag = draw(st.lists(st.tuples(*[st.floats(0.2, 1.5).map(lambda v: round(v, 6))] * 3), min_size=n, max_size=n))
    sep = draw(st.sampled_from(["\t", ",", ";"]))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    rate = draw(st.sampled_from([40.0, 60.0, 100.0, 120.0]))
    return counters, np.array(acc), np.array(gyr), np.array(mag), sep, eol, rate


def _mt_text(counters, acc, gyr, mag, sep, eol, rate) -> str:
    header = ["// Start Time: Unknown", f"// Update Rate: {rate:.1f}Hz", "// Filter Profile: human (46.1)",
              "// Option Flags: AHS Disabled ICC Disabled ", "// Firmware Version: 4.0.2"]
    cols = ["PacketCounter"] + [f"{q}_{a}" for q in ("Acc", "Gyr", "Mag") for a in "XYZ"]
    rows = [sep.join([f"{c:05d}"] + [f"{v:.6f}" for v in (*acc[i], *gyr[i], *mag[i])])
            for i, c in enumerate(counters)]
    return eol.join(header + [sep.join(cols)] + rows) + eol


def _convert(path: Path, *extra: str) -> Path:
    out = path.with_suffix(".mcap")
    r = CliRunner().invoke(app, ["convert", str(path), "-o", str(out), *extra])
    assert r.exit_code == 0, r.output
    return out


@PROPS
@given(mt_exports())
def test_generated_mt_manager_exports_round_trip(export):
    counters, acc, gyr, mag, sep, eol, rate = export
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "MT_gen_00B4ABCD.txt"
        src.write_bytes(_mt_text(counters, acc, gyr, mag, sep, eol, rate).encode("ascii"))
        out = _convert(src, "--start", "2024-01-31T08:00:00Z")
        with Archive(out) as a:
            assert a.sensor_names == ["00B4ABCD"]
            imu = a.read_imu("00B4ABCD")
            stats = a.sensor_stats["00B4ABCD"]
    ticks = np.array(_unwrap_by_hand(counters, 65536))
    period = 1e9 / rate
    want_t = START_NS + np.rint((ticks - ticks[0]) * period).astype(np.int64)
    np.testing.assert_allclose(imu.t_ns - START_NS, want_t - START_NS, atol=1)
    np.testing.assert_array_equal(imu.acc, acc)
    np.testing.assert_array_equal(imu.gyr, gyr)
    # the magnetometer may be rescaled (normalised to |m| ~ 1), but by one positive factor for every sample
    ratio = imu.mag / mag
    assert ratio[0, 0] > 0
    np.testing.assert_allclose(ratio, ratio[0, 0], rtol=1e-12)
    assert stats["samples"] == len(counters)
    assert stats["gaps"] == int(np.count_nonzero(np.diff(ticks) > 1))


@st.composite
def dot_exports(draw):
    n = draw(st.integers(2, 100))
    stf0 = draw(st.integers(0, 2**32 - 1))
    rate = draw(st.sampled_from([30, 60, 120]))
    step_us = round(1e6 / rate)
    drops = draw(st.lists(st.sampled_from([1, 1, 1, 1, 2]), min_size=n - 1, max_size=n - 1))
    pc = [draw(st.integers(1, 60000))]
    for s in drops:
        pc.append(pc[-1] + s)
    stf = [(stf0 + (p - pc[0]) * step_us) % 2**32 for p in pc]
    euler = draw(st.lists(st.tuples(st.floats(-179, 179), st.floats(-80, 80), st.floats(-179, 179)),
                          min_size=n, max_size=n))
    # acc_z away from 0: an all-zero first row is the DOT app's placeholder and is dropped by design
    acc = draw(st.lists(st.tuples(VALUE, VALUE, st.floats(5, 15).map(lambda v: round(v, 6))), min_size=n,
                        max_size=n))
    gyr = draw(st.lists(st.tuples(VALUE, VALUE, VALUE), min_size=n, max_size=n))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    return pc, stf, np.round(np.array(euler), 6), np.array(acc), np.array(gyr), rate, eol


@PROPS
@given(dot_exports())
def test_generated_xsens_dot_exports_round_trip(export):
    pc, stf, euler, acc, gyr, rate, eol = export
    lines = ["sep=,", "DeviceTag:,wrist", "FirmwareVersion:,2.3.0", "AppVersion:,2022.0", "SyncStatus:,Unsynced",
             f"OutputRate:,{rate}Hz", "FilterProfile:,General", "Measurement Mode:,Custom Mode 1 (Euler/Acc/Gyr)",
             "StartTime: ,2024-01-31_08:00:00_250 GMT-5", "© Xsens Technologies B. V. 2005-2022", "",
             "PacketCounter,SampleTimeFine,Euler_X,Euler_Y,Euler_Z,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z,Status"]
    for i in range(len(pc)):
        lines.append(",".join([str(pc[i]), str(stf[i])] + [f"{v:.6f}" for v in (*euler[i], *acc[i], *gyr[i])]
                              + ["0"]))
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "Wrist_20240131_080000_250.csv"
        src.write_bytes((eol.join(lines) + eol).encode("utf-8"))
        out = _convert(src)
        with Archive(out) as a:
            (s,) = a.sensor_names
            imu = a.read_imu(s)
            q = a.read_orientation(s, "reference")
    # StartTime 08:00:00.250 at GMT-5 is 13:00:00.250 UTC; time from SampleTimeFine (µs), unwrapped by hand
    t0 = (1_706_688_000 + 5 * 3600) * 10**9 + 250_000_000
    us = np.array(_unwrap_by_hand(stf, 2**32))
    np.testing.assert_array_equal(imu.t_ns - imu.t_ns[0], (us - us[0]) * 1000)
    assert abs(int(imu.t_ns[0]) - t0) < 10**9
    np.testing.assert_array_equal(imu.acc, acc)
    np.testing.assert_allclose(imu.gyr, np.radians(gyr), rtol=1e-12, atol=1e-15)  # deg/s -> rad/s
    assert len(q) == len(pc)
    np.testing.assert_allclose(np.linalg.norm(q.q, axis=1), 1.0, atol=1e-9)


@st.composite
def generic_exports(draw):
    n = draw(st.integers(2, 80))
    delim, decimal = draw(st.sampled_from([(",", "."), (";", "."), (";", ","), ("\t", "."), ("\t", ",")]))
    steps = draw(st.lists(st.integers(1, 50_000), min_size=n - 1, max_size=n - 1))  # µs
    t_us = np.cumsum([draw(st.integers(0, 10**6))] + steps)
    acc = draw(st.lists(st.tuples(*[st.integers(-16000, 16000).map(lambda i: i / 1000)] * 3), min_size=n, max_size=n))
    gyr = draw(st.lists(st.tuples(*[st.integers(-2_000_000, 2_000_000).map(lambda i: i / 1000)] * 3), min_size=n,
                        max_size=n))
    mag = draw(st.lists(st.tuples(*[st.integers(5_000, 60_000).map(lambda i: i / 1000)] * 3), min_size=n,
                        max_size=n))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    return t_us, np.array(acc), np.array(gyr), np.array(mag), delim, decimal, eol


@PROPS
@given(generic_exports())
def test_generated_generic_csv_round_trips_with_units(export):
    t_us, acc, gyr, mag, delim, decimal, eol = export
    head = delim.join(["t_ms", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"])

    def cell(v: float, fmt: str) -> str:
        return (fmt % v).replace(".", decimal)

    rows = [delim.join([cell(t / 1000, "%.3f")] + [cell(v, "%.3f") for v in (*acc[i], *gyr[i], *mag[i])])
            for i, t in enumerate(t_us)]
    mapping = mapping_toml({"column": "t_ms", "unit": "ms", "origin": "relative", "start": "2024-01-31T08:00:00Z"},
                           {"name": "wrist", "acc": ["ax", "ay", "az"], "acc_unit": "g", "gyr": ["gx", "gy", "gz"],
                            "gyr_unit": "deg/s", "mag": ["mx", "my", "mz"], "mag_unit": "uT"},
                           {"delimiter": delim, "decimal": decimal})
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "rec.csv"
        src.write_bytes((eol.join([head] + rows) + eol).encode("utf-8"))
        (Path(d) / "map.toml").write_text(mapping)
        out = _convert(src, "--format", "generic-csv", "--mapping", str(Path(d) / "map.toml"))
        with Archive(out) as a:
            imu = a.read_imu("wrist")
    np.testing.assert_array_equal(imu.t_ns, START_NS + t_us * 1000)
    np.testing.assert_allclose(imu.acc, acc * 9.80665, rtol=1e-12, atol=1e-12)  # standard gravity per g
    np.testing.assert_allclose(imu.gyr, np.radians(gyr), rtol=1e-12, atol=1e-12)
    scale = np.median(np.linalg.norm(mag, axis=1))  # µT normalised by the robust field magnitude
    np.testing.assert_allclose(imu.mag, mag / scale, rtol=1e-9)


@st.composite
def apdm_exports(draw):
    names = draw(st.lists(st.sampled_from(["Static", "Upper", "Lower", "Wrist", "Chest"]), min_size=1, max_size=3,
                          unique=True))
    n = draw(st.integers(2, 60))
    rate = draw(st.sampled_from([64, 128, 200]))
    per = {}
    for s in names:
        acc = np.array(draw(st.lists(st.tuples(VALUE, VALUE, VALUE), min_size=n, max_size=n)))
        gyr = np.array(draw(st.lists(st.tuples(VALUE, VALUE, VALUE), min_size=n, max_size=n)))
        mag = np.array(draw(st.lists(st.tuples(*[st.integers(5_000, 60_000).map(lambda i: i / 1000)] * 3),
                                     min_size=n, max_size=n)))
        q = np.array(draw(st.lists(st.tuples(*[st.floats(-1, 1)] * 4).filter(
            lambda t: sum(v * v for v in t) > 0.01), min_size=n, max_size=n)))
        q = np.round(q / np.linalg.norm(q, axis=1, keepdims=True), 6)
        per[s] = (acc, gyr, mag, q)
    return names, n, rate, per


@PROPS
@given(apdm_exports())
def test_generated_apdm_exports_round_trip(export):
    names, n, rate, per = export
    quantities = [("Acceleration", "XYZ", "m/s^2"), ("Angular Velocity", "XYZ", "rad/s"),
                  ("Magnetic Field", "XYZ", "uT"), ("Orientation", ["Scalar", "X", "Y", "Z"], "")]
    cols, unit_row = ["Time"], ["s"]
    for s in names:
        for q, axes, unit in quantities:
            for ax in axes:
                cols.append(f"{s}/{q}/{ax}")
                unit_row.append(unit)
    width = len(cols)
    lines = ["Test Name:,Property Test" + "," * (width - 2), f"Sample Rate:,{rate},Hz" + "," * (width - 3),
             ",".join(cols), ",".join(unit_row)]
    for i in range(n):
        cells = [f"{i / rate:.6f}"]
        for s in names:
            acc, gyr, mag, q = per[s]
            cells += [f"{v:.6f}" for v in (*acc[i], *gyr[i], *mag[i], *q[i])]
        lines.append(",".join(cells))
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "imuData.csv"
        src.write_text("\n".join(lines) + "\n")
        out = _convert(src, "--start", "2024-01-31T08:00:00Z")
        with Archive(out) as a:
            assert sorted(a.sensor_names) == sorted(names)
            got = {s: (a.read_imu(s), a.read_orientation(s, "reference")) for s in names}
    want_t = START_NS + np.rint(np.round(np.arange(n) / rate, 6) * 1e9).astype(np.int64)
    for s in names:
        imu, q = got[s]
        acc, gyr, mag, _ = per[s]
        np.testing.assert_allclose(imu.t_ns - START_NS, want_t - START_NS, atol=1000)  # µs-rounded column
        np.testing.assert_array_equal(imu.acc, acc)
        np.testing.assert_array_equal(imu.gyr, gyr)
        np.testing.assert_allclose(imu.mag, mag / np.median(np.linalg.norm(mag, axis=1)), rtol=1e-9)
        assert len(q) == n
        np.testing.assert_allclose(np.linalg.norm(q.q, axis=1), 1.0, atol=1e-6)
