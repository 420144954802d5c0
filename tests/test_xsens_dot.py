"""Xsens DOT CSV converter: real app exports (5 synced sensors) and a synthetic Euler/Acc/Gyr export.

Expected values are read from the files by hand here (plain ``csv``), times from ``datetime`` and the
orientations of the Euler variant from scipy's rotation code, independently of the converter.
"""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from converters import csv_stream
from converters.registry import ConvertOptions, detect
from converters.xsens_dot import XsensDotConverter, parse_start_time
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.conventions import CounterUnwrapper, quat_canonical
from toolkit.errors import InputFormatError
from toolkit.model import ImuBlock, OrientationBlock

DATA = Path(__file__).parent / "data" / "xsens-dot"
REAL = sorted(DATA.glob("*.csv"))
SYNTH = DATA / "synthetic" / "Wrist_20240131_080000_250.csv"
CONV = XsensDotConverter()


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, encoding="utf-8") as f:
        lines = list(csv.reader(f))
    k = next(i for i, r in enumerate(lines) if r and r[0] == "PacketCounter")
    return lines[k], [r for r in lines[k + 1:] if r]


def _collect(rec):
    imu: dict[str, list[ImuBlock]] = {}
    ori: dict[str, list[OrientationBlock]] = {}
    for b in rec.blocks:
        (imu if isinstance(b, ImuBlock) else ori).setdefault(b.sensor, []).append(b)
    cat = {}
    for s, bl in imu.items():
        cat[s] = {"t": np.concatenate([b.t_ns for b in bl]), "acc": np.concatenate([b.acc for b in bl]),
                  "gyr": None if bl[0].gyr is None else np.concatenate([b.gyr for b in bl]),
                  "q": np.concatenate([b.q for b in ori[s]]), "tq": np.concatenate([b.t_ns for b in ori[s]])}
    return cat


def _utc_ns(*args, offset_h: float = 0.0) -> int:
    t = dt.datetime(*args, tzinfo=dt.timezone(dt.timedelta(hours=offset_h)))
    d = t - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (d.days * 86400 + d.seconds) * 10**9 + d.microseconds * 1000


def test_sniff_accepts_dot_exports_by_content_only():
    for p in REAL + [SYNTH]:
        assert CONV.sniff(p, p.read_bytes()[:65536])
        assert detect(p).name == "xsens-dot"
    apdm = Path(__file__).parent / "data" / "apdm" / "imuData01.csv"
    if apdm.exists():
        assert not CONV.sniff(apdm, apdm.read_bytes()[:65536])
    assert not CONV.sniff(Path("x.csv"), b"PacketCounter,SampleTimeFine,Acc_X\n1,2,3\n")


def test_single_real_file_times_counts_and_gaps():
    path = DATA / "LFemur_20210820_202113_831.csv"
    names, rows = _rows(path)
    pc = [int(r[0]) for r in rows]
    stf = [int(r[1]) for r in rows]
    missing = sum(b - a - 1 for a, b in zip(pc, pc[1:], strict=False) if b - a > 1)
    gaps = sum(1 for a, b in zip(pc, pc[1:], strict=False) if b - a > 1)
    assert (len(rows), gaps) == (195, 138)  # the data README's fact, counted by hand
    rec = CONV.convert([path], ConvertOptions())
    got = _collect(rec)["LFemur"]
    # StartTime 2021-08-20_20:21:13_829 GMT+8 is the first sample (one file: its own offset).
    t0 = _utc_ns(2021, 8, 20, 20, 21, 13, 829000, offset_h=8)
    assert t0 == 1629462073829000000
    expected_t = t0 + (np.array(stf, dtype=np.int64) - stf[0]) * 1000
    np.testing.assert_array_equal(got["t"], expected_t)
    np.testing.assert_array_equal(got["tq"], expected_t)
    s = rec.sensors[0]
    assert (s.name, s.placement, s.device_id, s.nominal_rate_hz) == ("LFemur", "LFemur", "zdt", 60.0)
    assert s.extra["packet_gaps"] == gaps and s.extra["missing_packets"] == missing == 157
    assert rec.info.start_ns == t0


def test_real_quaternions_and_rebuilt_specific_force():
    path = DATA / "Pelvis_20210820_202113_836.csv"
    names, rows = _rows(path)
    vals = np.array([[float(x) for x in r] for r in rows])
    q_file = vals[:, names.index("Quat_W"):names.index("Quat_Z") + 1]
    free = vals[:, names.index("FreeAcc_X"):names.index("FreeAcc_Z") + 1]
    got = _collect(CONV.convert([path], ConvertOptions()))["Pelvis"]
    q_unit = q_file / np.linalg.norm(q_file, axis=1)[:, None]
    np.testing.assert_allclose(quat_canonical(got["q"]), quat_canonical(q_unit), atol=1e-12)
    # Second method: scipy rotates the sensor-frame specific force back into ENU; minus gravity = FreeAcc.
    r = Rotation.from_quat(q_file[:, [1, 2, 3, 0]])
    np.testing.assert_allclose(r.apply(got["acc"]) - [0.0, 0.0, 9.81], free, atol=1e-9)
    assert abs(np.median(np.linalg.norm(got["acc"], axis=1)) - 9.81) < 0.3


def test_five_synced_files_share_one_clock():
    rec = CONV.convert(REAL, ConvertOptions())
    got = _collect(rec)
    assert sorted(got) == ["LFemur", "LTibia", "Pelvis", "RFemur", "RTibia"]
    firsts = {}
    starts = []
    for p in REAL:
        names, rows = _rows(p)
        firsts[p.name.split("_")[0]] = int(rows[0][1])
        with open(p, encoding="utf-8") as f:
            st_line = next(ln for ln in f if ln.startswith("StartTime"))
        starts.append(parse_start_time(st_line) - int(rows[0][1]) * 1000)
    session = int(np.median(starts))
    for name, stf0 in firsts.items():
        assert got[name]["t"][0] == session + stf0 * 1000
    # Same SampleTimeFine -> same log time across sensors (they are synced).
    assert got["LTibia"]["t"][0] == got["Pelvis"]["t"][0]
    assert rec.info.extra["synced"] is True
    assert rec.info.source_frame["used"] == "ENU" and rec.info.source_frame["assumed"]


def test_synthetic_euler_variant_wrap_zero_row_and_deg_per_s():
    names, rows = _rows(SYNTH)
    assert all(float(x) == 0 for x in rows[0])
    data = rows[1:]
    rec = CONV.convert([SYNTH], ConvertOptions())
    got = _collect(rec)["Wrist"]
    assert got["t"].size == 10
    # 08:00:00.250 at GMT-5 = 13:00:00.250 UTC; SampleTimeFine wraps after 4294967196 -> 16567 (+2^32).
    t0 = _utc_ns(2024, 1, 31, 8, 0, 0, 250000, offset_h=-5)
    assert t0 == 1706706000250000000
    stf = np.array([int(r[1]) for r in data], dtype=np.int64)
    stf[4:] += 2**32
    np.testing.assert_array_equal(got["t"], t0 + (stf - stf[0]) * 1000)
    assert np.all(np.diff(got["t"]) > 0)
    assert got["t"][6] - got["t"][5] == 2 * 16_667_000  # packet 7 dropped: the gap stays
    gyr = np.array([[float(x) for x in r[8:11]] for r in data])
    np.testing.assert_allclose(got["gyr"], np.radians(gyr), rtol=0, atol=1e-15)
    np.testing.assert_allclose(got["gyr"][0], [np.pi / 10, -np.pi / 2, np.pi], atol=1e-15)
    acc = np.array([[float(x) for x in r[5:8]] for r in data])
    np.testing.assert_array_equal(got["acc"], acc)
    eul = np.array([[float(x) for x in r[2:5]] for r in data])
    ref = Rotation.from_euler("ZYX", eul[:, ::-1], degrees=True).as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(quat_canonical(got["q"]), quat_canonical(ref), atol=1e-12)
    s = rec.sensors[0]
    assert s.extra["dropped_first_row"]["line"] == 13
    assert s.extra["packet_gaps"] == 1 and s.extra["missing_packets"] == 1
    assert s.extra["sample_time_fine_wraps"] == 1
    assert s.extra["gyr_unit_in_file"] == "deg/s"
    assert any("all zeros" in w for w in rec.info.warnings)


def test_start_override_and_archive_round_trip(tmp_path):
    start = 1_700_000_000_000_000_000
    rec = CONV.convert([SYNTH], ConvertOptions(start_ns=start, global_frame="NWU"))
    out = tmp_path / "dot.mcap"
    with ArchiveWriter(out, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    a = Archive([out])
    imu = a.read_imu("Wrist")
    assert imu.t_ns[0] == start and imu.t_ns.size == 10
    ori = a.read_orientation("Wrist", "reference")
    # NWU -> ENU: a sensor whose x axis points north in NWU (yaw 0) points to +y in ENU.
    names, rows = _rows(SYNTH)
    e = [float(x) for x in rows[1][2:5]]
    r_nwu = Rotation.from_euler("ZYX", e[::-1], degrees=True).as_matrix()
    m = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    ref = Rotation.from_matrix(m @ r_nwu).as_quat()[[3, 0, 1, 2]]
    np.testing.assert_allclose(quat_canonical(ori.q[0]), quat_canonical(ref), atol=1e-12)
    assert a.info.source_frame["used"] == "NWU"


def test_bad_cell_names_line_and_column(tmp_path):
    lines = SYNTH.read_text(encoding="utf-8").splitlines()
    lines[16] = lines[16].replace("0.400000", "0.4x", 1)
    bad = tmp_path / "Wrist_20240131_080000_250.csv"
    bad.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError) as e:  # found while peeking at the first rows or while streaming
        list(CONV.convert([bad], ConvertOptions()).blocks)
    assert e.value.line == 17 and e.value.column == "Acc_X"
    assert "0.4x" in str(e.value)


def test_bad_sample_time_after_a_blank_line_names_its_own_line(tmp_path):
    lines = SYNTH.read_text(encoding="utf-8").splitlines()
    row = lines[16].split(",")
    row[1] = "-5"  # not a 32-bit µs count
    lines[16] = ",".join(row)
    lines.insert(14, "")  # a blank line among the data rows: the bad row is on file line 18
    bad = tmp_path / "Wrist_20240131_080000_250.csv"
    bad.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="SampleTimeFine -5") as e:
        list(CONV.convert([bad], ConvertOptions()).blocks)
    assert e.value.line == 18 and e.value.column == "SampleTimeFine"


def test_missing_columns_and_short_rows(tmp_path):
    text = SYNTH.read_text(encoding="utf-8").replace("Acc_Y,", "", 1)
    p = tmp_path / "a.csv"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(InputFormatError, match="Acc_Y") as e:
        CONV.convert([p], ConvertOptions())
    assert e.value.line == 12
    lines = SYNTH.read_text(encoding="utf-8").splitlines()
    lines[18] = lines[18].rsplit(",", 3)[0]
    p2 = tmp_path / "b.csv"
    p2.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="expected 12 cells") as e:
        list(CONV.convert([p2], ConvertOptions()).blocks)
    assert e.value.line == 19


def test_without_start_time_asks_for_start(tmp_path):
    text = "\n".join(ln for ln in SYNTH.read_text(encoding="utf-8").splitlines() if not ln.startswith("StartTime"))
    p = tmp_path / "c.csv"
    p.write_text(text + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match="start_ns"):
        CONV.convert([p], ConvertOptions())
    rec = CONV.convert([p], ConvertOptions(start_ns=1_800_000_000_000_000_000))
    assert rec.info.clock_source.startswith("--start")


@settings(max_examples=200, deadline=None)
@given(st.datetimes(min_value=dt.datetime(2001, 1, 1), max_value=dt.datetime(2090, 1, 1)),
       st.integers(-11, 14), st.sampled_from([0, 30, 45]))
def test_start_time_property(t, off_h, off_m):
    t = t.replace(microsecond=(t.microsecond // 1000) * 1000)
    sign = "-" if off_h < 0 else "+"
    text = f"{t:%Y-%m-%d_%H:%M:%S}_{t.microsecond // 1000:03d} GMT{sign}{abs(off_h)}"
    text += f":{off_m:02d}" if off_m else ""
    tz = dt.timezone((-1 if off_h < 0 else 1) * dt.timedelta(hours=abs(off_h), minutes=off_m))
    expected = round((t.replace(tzinfo=tz) - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)) / dt.timedelta(microseconds=1))
    assert parse_start_time(text) == expected * 1000


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(1, 2**30), min_size=1, max_size=60),
       st.lists(st.integers(1, 7), min_size=1, max_size=10))
def test_counter_unwrapper_blockwise_property(start, steps, cuts):
    true = start + np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
    raw = true % 2**32
    u = CounterUnwrapper(32, late_window=0)
    out, i, k = [], 0, 0
    while i < raw.size:
        n = cuts[k % len(cuts)]
        out.append(u(raw[i:i + n])[0])
        i, k = i + n, k + 1
    np.testing.assert_array_equal(np.concatenate(out), true)


def test_cli_converts_the_session_and_refuses_a_broken_export(tmp_path):
    from typer.testing import CliRunner

    from toolkit.cli.main import app

    out = tmp_path / "dot.mcap"
    r = CliRunner().invoke(app, ["convert", *map(str, REAL), "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    a = Archive([out])
    assert sorted(s.name for s in a.sensors) == ["LFemur", "LTibia", "Pelvis", "RFemur", "RTibia"]
    assert a.read_imu("LFemur").t_ns.size == 195
    broken = tmp_path / "Broken_20240131_080000_250.csv"
    broken.write_text(SYNTH.read_text(encoding="utf-8").replace("9.810000", "9.81.0", 1), encoding="utf-8")
    r = CliRunner().invoke(app, ["convert", str(broken), "-o", str(tmp_path / "b.mcap")])
    assert r.exit_code == 2
    assert "line 14" in r.output and "Acc_Z" in r.output
    assert not (tmp_path / "b.mcap").exists()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(2, 300), seed=st.integers(0, 2**31), read_bytes=st.sampled_from([300, 1000, 4096, 1 << 20]),
       process=st.sampled_from([1, 7, 64, 65536]), block_s=st.sampled_from([0.05, 1.0, 3.0]),
       zero_row=st.booleans())
def test_streamed_times_and_gaps_property(tmp_path, monkeypatch, n, seed, read_bytes, process, block_s, zero_row):
    """Whatever the read and compute chunk sizes, times are the unwrapped SampleTimeFine and gaps are counted
    (pyarrow needs a read block longer than the longest row: 300 bytes here, 1 MiB in use)."""
    monkeypatch.setattr(csv_stream, "READ_BLOCK_BYTES", read_bytes)
    monkeypatch.setattr(csv_stream, "PROCESS_ROWS", process)
    rng = np.random.default_rng(seed)
    step = rng.integers(1, 4, size=n)  # 1 = consecutive packets, 2-3 = dropped ones
    pc = 1 + np.concatenate([[0], np.cumsum(step[1:])])
    stf0 = int(rng.integers(0, 2**32))
    stf_true = stf0 + (pc - 1) * 16667
    gyr = rng.normal(size=(n, 3)) * 100
    lines = ["sep=,", "DeviceTag:,p", "SyncStatus:,Unsynced", "OutputRate:,60Hz",
             "StartTime: ,2025-03-01_12:00:00_000 GMT+0", "", "PacketCounter,SampleTimeFine,Gyr_X,Gyr_Y,Gyr_Z"]
    if zero_row:
        lines.append("0,0,0,0,0")
    lines += [f"{pc[i]},{stf_true[i] % 2**32}," + ",".join(repr(float(x)) for x in gyr[i]) for i in range(n)]
    p = tmp_path / f"P_20250301_120000_{seed % 1000:03d}.csv"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rec = CONV.convert([p], ConvertOptions(block_s=block_s))
    blocks = [b for b in rec.blocks if isinstance(b, ImuBlock)]
    t = np.concatenate([b.t_ns for b in blocks])
    t0 = _utc_ns(2025, 3, 1, 12, 0, 0, 0)
    np.testing.assert_array_equal(t, t0 + (stf_true - stf_true[0]) * 1000)
    np.testing.assert_allclose(np.concatenate([b.gyr for b in blocks]), np.radians(gyr), rtol=1e-15)
    assert rec.sensors[0].extra["packet_gaps"] == int(np.count_nonzero(step[1:] > 1))
    assert rec.sensors[0].extra["missing_packets"] == int(np.sum(step[1:] - 1))
    assert rec.sensors[0].extra["sample_time_fine_wraps"] == int(stf_true[-1] // 2**32 - stf_true[0] // 2**32)
    per = max(1, round(60 * block_s))
    assert max(len(b) for b in blocks) <= per
    assert ("dropped_first_row" in rec.sensors[0].extra) == zero_row


@pytest.mark.parametrize("process", [1, 3, 65536])
def test_wrap_reboot_swapped_and_repeated_rows_whatever_the_chunks(tmp_path, monkeypatch, process):
    """SampleTimeFine: a 32-bit wrap (kept), a restart after a reboot (axis goes on one period later), a
    swapped pair (the late row dropped) and a repeated row (dropped); counts and warnings name the lines."""
    monkeypatch.setattr(csv_stream, "PROCESS_ROWS", process)
    m = 2**32
    # (PacketCounter, SampleTimeFine) per data row; data row k is file line 8 + k
    rows = [(1, m - 20_000), (2, m - 3_333), (3, 13_334),  # wrap: 2^32 - 3333 -> 13334 is 16667 µs forward
            (4, 30_001), (4, 30_001),                     # repeated row (line 12)
            (5, 46_668), (7, 80_002), (6, 63_335),        # swapped pair: the late row at line 15 is dropped
            (8, 96_669), (129, 2_113_376),                # 120 packets dropped (a gap of 121 periods)
            (1, 500), (2, 17_167)]                        # reboot at line 18: 2113376 -> 500
    lines = ["sep=,", "DeviceTag:,r", "SyncStatus:,Unsynced", "OutputRate:,60Hz",
             "StartTime: ,2025-03-01_12:00:00_000 GMT+0", "", "PacketCounter,SampleTimeFine,Gyr_X,Gyr_Y,Gyr_Z"]
    lines += [f"{pc},{stf},{i}.0,0,0" for i, (pc, stf) in enumerate(rows)]
    p = tmp_path / "R_20250301_120000_000.csv"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rec = CONV.convert([p], ConvertOptions())
    blocks = [b for b in rec.blocks if isinstance(b, ImuBlock)]
    t = np.concatenate([b.t_ns for b in blocks])
    gyr_x = np.degrees(np.concatenate([b.gyr for b in blocks])[:, 0])
    # by hand, in µs after the first row: wrap +16667 steps; rows 4 and 7 dropped; 116669 + 121 * 16667; after
    # the reboot the row at 500 comes one period (round(1e6 / 60) = 16667 µs) later and 17167 another 16667 on
    u = np.array([0, 16_667, 33_334, 50_001, 66_668, 100_002, 116_669, 2_133_376, 2_150_043, 2_166_710])
    np.testing.assert_array_equal(t, _utc_ns(2025, 3, 1, 12, 0, 0, 0) + u * 1000)
    np.testing.assert_allclose(gyr_x, [0, 1, 2, 3, 5, 6, 8, 9, 10, 11], atol=1e-12)
    ex = rec.sensors[0].extra
    assert (ex["sample_time_fine_wraps"], ex["sample_time_fine_reboots"], ex["late_rows"], ex["repeated_rows"],
            ex["dropped_non_increasing_time_rows"]) == (1, 1, 1, 1, 2)
    assert ex["packet_gaps"] == 2 and ex["missing_packets"] == 121  # packet 6's sample is not in the archive
    w = " | ".join(rec.info.warnings)
    assert "reboot" in w and "line 18: 2113376 -> 500" in w
    assert "late or swapped" in w and "line 15: 80002 -> 63335" in w
    assert "1 duplicated row(s)" in w and "first at line 12" in w


def test_a_reversed_export_is_refused_not_cut_to_its_first_row(tmp_path):
    """Every row of a reversed export steps back by one period (a late row): more rows dropped than kept is an
    unsorted file, refused as the boundary refuses one (docs/formats.md, time order), not one sample and a warning."""
    src = DATA / "Pelvis_20210820_202113_836.csv"
    lines = src.read_text(encoding="utf-8").splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter")) + 1
    n = len(lines) - head
    p = tmp_path / "Pelvis_20210820_202113_836.csv"
    p.write_text("\n".join(lines[:head] + lines[head:][::-1]) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError, match=rf"{n - 1} of {n} rows of sensor Pelvis do not come later"):
        list(CONV.convert([p], ConvertOptions()).blocks)
    swapped = lines[:head] + lines[head:head + 2][::-1] + lines[head + 2:]  # one late row: dropped, warned about
    p.write_text("\n".join(swapped) + "\n", encoding="utf-8")
    rec = CONV.convert([p], ConvertOptions())
    assert sum(len(b) for b in rec.blocks if isinstance(b, ImuBlock)) == n - 1
    assert rec.sensors[0].extra["late_rows"] == 1


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=st.lists(st.sampled_from(["keep"] * 12 + ["drop", "twice", "swap"]), min_size=20, max_size=380),
       shift=st.integers(0, 2**32 - 1), reboot=st.one_of(st.none(), st.integers(5, 300)),
       process=st.sampled_from([1, 7, 64, 65536]), block_s=st.sampled_from([0.05, 1.0, 10.0]))
def test_a_derived_real_export_is_timed_by_the_documented_rule_row_by_row(tmp_path, monkeypatch, ops, shift, reboot,
                                                                          process, block_s):
    """Rows of the real Pelvis export dropped, doubled or swapped, SampleTimeFine moved to wrap its 32 bits and
    restarting after a reboot (PacketCounter too), converted in chunks of any size: the times, kept rows and
    counts are those of the rule (wrap within 60 s, late within 1 s, reboot one period on) applied one row at
    a time."""
    from helpers.converted import apply_row_ops
    from helpers.counter_oracles import unwrap_by_loop

    monkeypatch.setattr(csv_stream, "PROCESS_ROWS", process)
    src = DATA / "Pelvis_20210820_202113_836.csv"
    lines = src.read_text(encoding="utf-8").splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter")) + 1
    rows = [ln.split(",") for ln in lines[head:head + len(ops)]]
    for i, r in enumerate(rows):
        r[0], r[1] = (str(int(r[0])), str((int(r[1]) + shift) % 2**32)) if reboot is None or i < reboot else (
            str(1 + i - reboot), str(500 + 16_667 * (i - reboot)))
    out = apply_row_ops(rows, ops)
    p = tmp_path / "Pelvis_20210820_202113_836.csv"
    p.write_text("\n".join(lines[:head] + [",".join(r) for r in out]) + "\n", encoding="utf-8")
    rec = CONV.convert([p], ConvertOptions(block_s=block_s))
    t = np.concatenate([b.t_ns for b in rec.blocks if isinstance(b, ImuBlock)])
    stf = unwrap_by_loop([int(r[1]) for r in out], 32, 1_000_000, 16_667, 60_000_000)
    kept = np.flatnonzero(stf.keep)
    u = np.array(stf.unwrapped)[kept]
    np.testing.assert_array_equal(t, _utc_ns(2021, 8, 20, 20, 21, 13, 835000, offset_h=8) + (u - u[0]) * 1000)
    pc = np.array(unwrap_by_loop([int(r[0]) for r in out], 32, 64).unwrapped)[kept]
    steps = np.diff(pc)
    ex = rec.sensors[0].extra
    assert (ex["sample_time_fine_reboots"], ex["late_rows"], ex["repeated_rows"]) == (
        len(stf.reboots), len(stf.late), stf.repeats)
    assert ex["dropped_non_increasing_time_rows"] == len(out) - kept.size
    assert (ex["packet_gaps"], ex["missing_packets"]) == (int(np.sum(steps > 1)), int(np.sum(steps[steps > 1] - 1)))
    assert ex["sample_time_fine_wraps"] == stf.top >> 32


@pytest.mark.parametrize("process", [1, 7, 100])
def test_blocks_do_not_depend_on_the_compute_chunk_when_rows_are_dropped(tmp_path, monkeypatch, process):
    """Duplicated rows are dropped inside a compute chunk: the blocks still hold one second each, wherever the
    chunks end, so the archive is the same whatever PROCESS_ROWS is (a short block ended every chunk)."""
    import hashlib

    from helpers.converted import write_archive

    src = Path(__file__).parent / "data" / "bad" / "dot-duplicated-rows_20210820_202113_836.csv"
    digests = []
    for rows in (65536, process):
        monkeypatch.setattr(csv_stream, "PROCESS_ROWS", rows)
        out = write_archive(CONV.convert([src], ConvertOptions(block_s=1.0)), tmp_path / f"{rows}.mcap")
        digests.append(hashlib.sha256(out.read_bytes()).hexdigest())
        blocks = [b for b in CONV.convert([src], ConvertOptions(block_s=1.0)).blocks if isinstance(b, ImuBlock)]
        assert [len(b) for b in blocks[:-1]] == [60] * (len(blocks) - 1)
    assert digests[0] == digests[1]
