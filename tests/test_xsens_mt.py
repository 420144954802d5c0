"""Tests of the Xsens MT Manager text converter (converters/xsens_mt*.py).

Expectations are derived independently of the converter: rows are split with plain Python string methods,
counters are unwrapped and gaps counted with a plain loop over the counter column, orientations are built
from the printed matrix / quaternion / Euler angles with textbook formulas written out here.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from helpers.counter_oracles import unwrap_counter, unwrap_with_reboots

from converters import registry
from converters.registry import ConvertOptions
from converters.xsens_mt import CONVERTER, FALLBACK_CLOCK, to_quaternion
from converters.xsens_mt_header import read_header, sniff
from converters.xsens_mt_table import recover_columns
from toolkit import conventions as cv
from toolkit.errors import InputFormatError, ParameterError, UserError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock

DATA = Path(__file__).parent / "data" / "xsens-mtmanager"
SYN = DATA / "synthetic"
OPENSENSE = DATA / "opensense-example"
TRIAL = sorted(DATA.glob("MT_012005D6_031-000_*.txt"))
NO_RATE = {"MT2022_ACC_00B42D4B.txt", "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt",
           "MT2022_ACC_GYRO_ROT_EULER_TAB_00B42D4F.txt", "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt",
           "MT2022_ACC_GYRO_ROT_MAT_SEMICOLON_00B42D4B.txt", "MT_01200312-002-000_00B474BA.txt",
           "NOHEADER_01-000_00B42D4E.txt"}
ALL_FILES = [p for p in sorted(DATA.glob("*.txt")) + sorted(OPENSENSE.glob("*.txt")) + sorted(SYN.glob("*.txt"))
             if p.name != "LICENSE.txt"]
EPOCH_2000 = 946_684_800_000_000_000


# -------------------------------------------------------------------------------------------------------
# plain-Python reference parsing
# -------------------------------------------------------------------------------------------------------


def plain_table(path: Path) -> tuple[list[str], list[list[str]]]:
    """Column names and the cells of every data row, by str.split (not for space-delimited files)."""
    text = path.read_bytes().decode("utf-8")
    text = text.removeprefix("\ufeff")
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    lines = [ln for ln in lines if ln and not ln.startswith("//")]
    delim = "\t" if "\t" in lines[0] else (";" if ";" in lines[0] else ",")
    return lines[0].split(delim), [ln.split(delim) for ln in lines[1:]]


def plain_column(path: Path, name: str) -> list[float]:
    cols, rows = plain_table(path)
    k = cols.index(name)
    return [float(r[k]) if r[k] not in ("", "NaN") else math.nan for r in rows]


def plain_unwrap(counter: list[int]) -> list[int]:
    out, wraps = [], 0
    for i, c in enumerate(counter):
        if i and c < counter[i - 1]:
            wraps += 1
        out.append(c + 65536 * wraps)
    return out


def collect(rec) -> dict:
    """All blocks of a recording gathered per (kind, sensor)."""
    out: dict = {}
    for b in rec.blocks:
        if isinstance(b, ImuBlock):
            d = out.setdefault(("imu", b.sensor), {"t": [], "acc": [], "gyr": [], "mag": []})
            d["t"].append(b.t_ns)
            for ch in ("acc", "gyr", "mag"):
                if getattr(b, ch) is not None:
                    d[ch].append(getattr(b, ch))
        elif isinstance(b, OrientationBlock):
            d = out.setdefault(("ori", b.sensor), {"t": [], "q": []})
            d["t"].append(b.t_ns)
            d["q"].append(b.q)
        elif isinstance(b, EventBlock):
            d = out.setdefault(("events", b.sensor), {"start": [], "end": [], "label": []})
            d["start"].append(b.start_ns)
            d["end"].append(b.end_ns)
            d["label"].extend(b.label)
    for d in out.values():
        for k, v in list(d.items()):
            if k != "label" and v and isinstance(v[0], np.ndarray):
                d[k] = np.concatenate(v)
    return out


def convert(paths, **kw):
    paths = [paths] if isinstance(paths, Path) else list(paths)
    return CONVERTER.convert(paths, ConvertOptions(**kw))


def options_for(path: Path) -> dict:
    return {"rate_hz": 100.0} if path.name in NO_RATE else {}


def rot_angle(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Angle (rad) of R1ᵀ R2 for stacks of rotation matrices."""
    r = np.einsum("nji,njk->nik", r1, r2)
    c = np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return np.arccos(c)


def quat_matrix_textbook(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.stack([
        np.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z], -1),
    ], 1)


# -------------------------------------------------------------------------------------------------------
# every file converts; values, spans and gaps against plain parsing
# -------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", ALL_FILES, ids=lambda p: p.name)
def test_every_fixture_sniffs_and_converts(path: Path) -> None:
    assert CONVERTER.sniff(path, path.read_bytes()[:65536])
    rec = convert(path, **options_for(path))
    got = collect(rec)
    s = rec.sensors[0]
    imu = got[("imu", s.name)]
    t = imu["t"]
    assert np.all(np.diff(t) > 0)
    assert t[0] >= EPOCH_2000
    if path.name.startswith("SPACE_"):
        return  # values checked against the tab original below
    cols, rows = plain_table(path)
    counter = plain_unwrap([int(r[cols.index("PacketCounter")]) for r in rows])
    assert len(t) == len(rows)
    # time = counter steps at the update rate; span from the plain counter
    np.testing.assert_array_equal(t - t[0], (np.array(counter) - counter[0]) * 10_000_000)
    dropped = sum(b - a - 1 for a, b in zip(counter, counter[1:], strict=False) if b - a > 1)
    gaps = sum(1 for a, b in zip(counter, counter[1:], strict=False) if b - a > 1)
    assert s.extra["gaps"] == gaps
    assert s.extra["dropped_packets"] == dropped
    for ch, names in (("acc", "Acc"), ("gyr", "Gyr"), ("mag", "Mag")):
        if f"{names}_X" in cols:
            expect = np.array([plain_column(path, f"{names}_{a}") for a in "XYZ"]).T
            np.testing.assert_array_equal(imu[ch], expect)
        else:
            assert ch not in s.channels
    has_orientation = any(c in cols for c in ("Quat_q0", "Mat[1][1]", "Roll"))
    assert (("ori", s.name) in got) == has_orientation
    if has_orientation:
        q = got[("ori", s.name)]["q"]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    src = rec.info.sources[0]
    assert src.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert src.size == path.stat().st_size
    assert rec.info.converter == "xsens-mt"


def test_values_of_first_rows_by_hand() -> None:
    # MT46_01-000_00B42D4D.txt, first data row, as printed:
    # 04097 ... 9.645108 0.128211 -1.834658 0.024471 0.002012 0.007768 0.414280 -0.578860 -0.508282 -0.484709
    got = collect(convert(DATA / "MT46_01-000_00B42D4D.txt"))
    imu = got[("imu", "00B42D4D")]
    assert imu["acc"][0].tolist() == [9.645108, 0.128211, -1.834658]
    assert imu["gyr"][0].tolist() == [0.024471, 0.002012, 0.007768]
    assert imu["acc"][4].tolist() == [9.630374, 0.249007, -1.810955]
    assert len(imu["t"]) == 5 and imu["t"][4] - imu["t"][0] == 40_000_000
    # quaternion: NWU -> ENU is a +90° turn about z: q_enu = (cos45°, 0, 0, sin45°) ⊗ q_nwu
    q_nwu = np.array([0.414280, -0.578860, -0.508282, -0.484709])
    q_nwu /= np.linalg.norm(q_nwu)
    c = math.sqrt(0.5)
    w, x, y, z = q_nwu
    expect = np.array([c * w - c * z, c * x - c * y, c * y + c * x, c * z + c * w])
    q = got[("ori", "00B42D4D")]["q"][0]
    assert np.allclose(q, expect, atol=1e-12) or np.allclose(q, -expect, atol=1e-12)


def test_nan_cells_are_nan() -> None:
    got = collect(convert(DATA / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt", rate_hz=100.0))
    acc = got[("imu", "00B42D4B")]["acc"]
    assert math.isnan(acc[0, 0]) and acc[0, 1] == -0.040975 and acc[1, 0] == 0.057993


# -------------------------------------------------------------------------------------------------------
# orientation representations, frames and heading detection
# -------------------------------------------------------------------------------------------------------


def test_three_representations_agree() -> None:
    path = DATA / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt"
    cols = {n: np.array(plain_column(path, n)) for n in plain_table(path)[0]}
    q_quat = to_quaternion(cols, "quat")
    q_mat = to_quaternion(cols, "mat")
    q_eul = to_quaternion(cols, "euler")
    # matrix by hand from the printed cells: Mat[i][j] = row i, column j
    r_file = np.stack([np.stack([cols[f"Mat[{i}][{j}]"] for j in (1, 2, 3)], -1) for i in (1, 2, 3)], 1)
    # Euler by hand: R = Rz(yaw) Ry(pitch) Rx(roll)
    ro, pi, ya = (np.radians(cols[n]) for n in ("Roll", "Pitch", "Yaw"))
    rz = np.array([[[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]] for a in ya])
    ry = np.array([[[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]] for a in pi])
    rx = np.array([[[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]] for a in ro])
    r_eul = rz @ ry @ rx
    r_quat = quat_matrix_textbook(np.array([cols[f"Quat_q{k}"] for k in range(4)]).T)
    assert np.max(np.abs(r_file - r_quat)) < 1e-4
    assert np.max(np.abs(r_file - r_eul)) < 1e-4
    # and the converter's three quaternions describe the same rotations
    for a, b in ((q_quat, q_mat), (q_quat, q_eul), (q_mat, q_eul)):
        assert np.max(rot_angle(quat_matrix_textbook(a), quat_matrix_textbook(b))) < 1e-4
    assert np.max(np.abs(quat_matrix_textbook(q_mat) - r_file)) < 1e-5


def test_quaternion_preferred_over_matrix_and_euler() -> None:
    rec = convert(DATA / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt", rate_hz=100.0)
    assert rec.sensors[0].extra["orientation_columns"] == "quat"
    assert convert(DATA / "MT2022_ACC_GYRO_ROT_EULER_TAB_00B42D4F.txt",
                   rate_hz=100.0).sensors[0].extra["orientation_columns"] == "euler"
    assert convert(DATA / "test1_00B421E6.txt").sensors[0].extra["orientation_columns"] == "mat"


def test_heading_detected_nwu_for_mtw_files_and_orientation_in_enu() -> None:
    rec = convert(TRIAL)
    assert rec.info.source_frame["detected"] == "NWU"
    assert rec.info.source_frame["used"] == "NWU"
    assert rec.info.source_frame["assumed"] is False
    got = collect(rec)
    for s in rec.sensors:
        assert s.extra["frame"]["detected"] == "NWU"
        assert s.extra["frame"]["heading_deviation_deg"] < 5.0
        imu, q = got[("imu", s.name)], got[("ori", s.name)]["q"]
        # converted orientation = NWU->ENU turn applied to the printed matrix (by hand)
        path = next(p for p in TRIAL if s.name in p.name)
        cols = {n: np.array(plain_column(path, n)) for n in plain_table(path)[0] if n.startswith("Mat")}
        r_nwu = np.stack([np.stack([cols[f"Mat[{i}][{j}]"] for j in (1, 2, 3)], -1) for i in (1, 2, 3)], 1)
        m = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # rows: E, N, U in NWU axes
        assert np.max(np.abs(quat_matrix_textbook(q) - m @ r_nwu)) < 2e-5
        # physics: in ENU the horizontal field points to +y (north) and gravity reaction to +z
        r = quat_matrix_textbook(q)
        mg = np.einsum("nij,nj->ni", r, imu["mag"])
        az = np.degrees(np.arctan2(mg[:, 0].mean(), mg[:, 1].mean()))
        assert abs(az) < 5.0
        ag = np.einsum("nij,nj->ni", r, imu["acc"]).mean(axis=0)
        assert ag[2] > 9.0 and abs(ag[0]) < 1.0 and abs(ag[1]) < 1.0


def test_without_magnetometer_nwu_is_assumed_and_override_wins() -> None:
    path = DATA / "MT_01200312-002-000_00B474BA.txt"  # header says "Coordinate system: ENU"
    rec = convert(path, rate_hz=100.0)
    f = rec.sensors[0].extra["frame"]
    assert f["header"] == "ENU" and f["detected"] == "" and f["used"] == "NWU" and f["assumed"] is True
    assert rec.info.source_frame["assumed"] is True and rec.info.source_frame["header"] == "ENU"
    q_assumed = collect(rec)[("ori", "00B474BA")]["q"]
    rec = convert(path, rate_hz=100.0, global_frame="ENU")
    assert rec.sensors[0].extra["frame"]["how"] == "global_frame"
    q_enu = collect(rec)[("ori", "00B474BA")]["q"]
    # the two differ by exactly the 90° turn about up
    turn = cv.quat_mul(q_assumed, cv.quat_conj(q_enu))
    np.testing.assert_allclose(np.abs(turn[:, [0, 3]]), math.sqrt(0.5), atol=1e-9)
    np.testing.assert_allclose(turn[:, 1:3], 0.0, atol=1e-9)


# -------------------------------------------------------------------------------------------------------
# time: counters, wraps, gaps, rates, absolute time, alignment of several files
# -------------------------------------------------------------------------------------------------------


def test_counter_wrap_and_gaps_by_hand() -> None:
    path = SYN / "WRAP_031-000_00B421AF.txt"
    cols, rows = plain_table(path)
    raw = [int(r[0]) for r in rows]
    assert raw[0] == 65436 and 0 in raw and rows[0][0] == "65436"
    unwrapped = plain_unwrap(raw)
    steps = [b - a for a, b in zip(unwrapped, unwrapped[1:], strict=False)]
    rec = convert(path)
    s = rec.sensors[0]
    assert s.extra["gaps"] == sum(1 for d in steps if d > 1) == 2
    assert s.extra["dropped_packets"] == sum(d - 1 for d in steps if d > 1) == 4
    assert s.extra["packet_counter_wraps"] == 1
    got = collect(rec)
    t = got[("imu", s.name)]["t"]
    np.testing.assert_array_equal(t - t[0], (np.array(unwrapped) - unwrapped[0]) * 10_000_000)
    ev = got[("events", s.name)]
    assert ev["label"] == ["3 packets dropped", "1 packets dropped"]
    np.testing.assert_array_equal(ev["end"] - ev["start"], [40_000_000, 20_000_000])


def test_streaming_in_small_chunks_gives_the_same_blocks() -> None:
    from converters.xsens_mt import XsensMtConverter

    path = SYN / "WRAP_031-000_00B421AF.txt"
    big = collect(XsensMtConverter().convert([path], ConvertOptions()))
    small_conv = XsensMtConverter(chunk_bytes=2048)
    rec = small_conv.convert([path], ConvertOptions(block_s=0.25))
    assert not isinstance(rec.blocks, list)  # a generator: the file is streamed
    small = collect(rec)
    for key in big:
        for k in big[key]:
            if k == "label":
                assert big[key][k] == small[key][k]
            else:
                np.testing.assert_array_equal(big[key][k], small[key][k])
    # block_s: every IMU block spans less than 0.25 s and starts on the 0.25 s grid
    blocks = [b for b in small_conv.convert([path], ConvertOptions(block_s=0.25)).blocks if isinstance(b, ImuBlock)]
    start = rec.info.start_ns
    assert len(blocks) > 10
    for b in blocks:
        assert (b.t_ns[-1] - start) // 250_000_000 == (b.t_ns[0] - start) // 250_000_000


def test_three_sensor_trial_aligned_on_packet_counter() -> None:
    rec = convert(TRIAL)
    assert [s.name for s in rec.sensors] == ["00B421AF", "00B42263", "00B4227B"]
    assert rec.info.session == "MT_012005D6_031-000"
    got = collect(rec)
    firsts = {p: int(plain_table(p)[1][0][0]) for p in TRIAL}
    lasts = {p: int(plain_table(p)[1][-1][0]) for p in TRIAL}
    c0 = min(firsts.values())
    for p in TRIAL:
        name = p.stem.split("_")[-1]
        t = got[("imu", name)]["t"]
        assert t[0] - rec.info.start_ns == (firsts[p] - c0) * 10_000_000
        assert t[-1] - rec.info.start_ns == (lasts[p] - c0) * 10_000_000
    # 00B42263 starts one packet (10 ms) late and keeps that offset
    assert rec.sensor("00B42263").extra["start_offset_s"] == 0.01
    assert rec.info.start_ns == EPOCH_2000 and rec.info.clock_source == FALLBACK_CLOCK
    assert any("fallback" in w for w in rec.info.warnings)


def test_blocks_of_several_sensors_interleave_in_time() -> None:
    rec = convert(TRIAL)
    last_window = -1
    for b in rec.blocks:
        if isinstance(b, ImuBlock):
            w = (int(b.t_ns[0]) - rec.info.start_ns) // 1_000_000_000
            assert w >= last_window
            last_window = w


def test_missing_rate_is_a_clear_error() -> None:
    with pytest.raises(ParameterError, match="rate_hz: needed"):
        convert(DATA / "MT2022_ACC_00B42D4B.txt")


def test_header_rate_wins_over_rate_option_with_warning() -> None:
    rec = convert(DATA / "MT46_01-000_00B42D4D.txt", rate_hz=50.0)
    assert rec.sensors[0].nominal_rate_hz == 100.0
    assert any("rate_hz 50 ignored" in w for w in rec.info.warnings)


def _with_columns(src: Path, dst: Path, fill: dict[str, list[str]], drop_header: tuple[str, ...] = ()) -> Path:
    """Write ``src`` with the cells of some columns replaced (plain string surgery)."""
    text = src.read_text()
    head = [ln for ln in text.splitlines() if ln.startswith("//") and not any(k in ln for k in drop_header)]
    cols, rows = plain_table(src)
    for name, values in fill.items():
        k = cols.index(name)
        for r, v in zip(rows, values, strict=True):
            r[k] = v
    dst.write_text("\n".join(head + ["\t".join(cols)] + ["\t".join(r) for r in rows]) + "\n")
    return dst


def test_rate_and_time_from_sample_time_fine(tmp_path: Path) -> None:
    src = DATA / "MT46_01-000_00B42D4D.txt"
    # SampleTimeFine 10 kHz ticks at 50 Hz (200 ticks a packet), wrapping its 32 bits after the 2nd row
    stf = [(2**32 - 400 + 200 * i) % 2**32 for i in range(5)]
    stf[4] += 3  # 0.3 ms of jitter: time follows SampleTimeFine, not the counter
    p = _with_columns(src, tmp_path / "STF_00B42D4D.txt", {"SampleTimeFine": [str(v) for v in stf]},
                      drop_header=("Update Rate",))
    rec = convert(p)
    s = rec.sensors[0]
    assert s.nominal_rate_hz == 50.0 and s.extra["rate_from"] == "SampleTimeFine"
    assert s.extra["time_base"] == "SampleTimeFine"
    t = collect(rec)[("imu", s.name)]["t"]
    np.testing.assert_array_equal(t - t[0], [0, 20_000_000, 40_000_000, 60_000_000, 80_300_000])


def test_sensors_of_different_rates_on_sample_time_fine_keep_their_own_rate(tmp_path: Path) -> None:
    # SampleTimeFine times every sample, so a 100 Hz and a 50 Hz sensor share one axis; each keeps its rate
    paths = []
    for name, ticks in (("00B42D4D", 100), ("00B42D4E", 200)):
        src = DATA / f"MT46_01-000_{name}.txt"
        p = tmp_path / f"RATES_{name}.txt"
        _with_columns(src, p, {"SampleTimeFine": [str(5000 + ticks * i) for i in range(5)]})
        p.write_text(p.read_text().replace("Update Rate: 100.0Hz", f"Update Rate: {1e4 / ticks:.1f}Hz"))
        paths.append(p)
    rec = convert(paths)
    assert [s.nominal_rate_hz for s in rec.sensors] == [100.0, 50.0]
    assert [s.extra["sample_time_fine_ticks_per_packet"] for s in rec.sensors] == [100.0, 200.0]
    t = collect(rec)[("imu", "00B42D4E")]["t"]
    np.testing.assert_array_equal(np.diff(t), [20_000_000] * 4)


@pytest.mark.parametrize("counters", [True, False])
def test_absolute_time_from_utc_columns(tmp_path: Path, counters: bool) -> None:
    src = DATA / "MT_012005D6_031-000_00B4227B.txt"
    n = len(plain_table(src)[1])
    # valid UTC from row 2 on: 2021-03-04 05:06:07.5 + 10 ms per row; rows 0-1 invalid (flag 0)
    fill = {"UTC_Year": ["2021"] * n, "UTC_Month": ["3"] * n, "UTC_Day": ["4"] * n, "UTC_Hour": ["5"] * n,
            "UTC_Minute": ["6"] * n, "UTC_Second": ["7"] * n,
            "UTC_Nano": [str(500_000_000 + 10_000_000 * (i - 2)) for i in range(n)],
            "UTC_Valid": ["0", "0"] + ["7"] * (n - 2)}
    fill["UTC_Nano"][:2] = ["0", "0"]
    p = _with_columns(src, tmp_path / "UTC_00B4227B.txt", fill)
    if not counters:  # no PacketCounter, no SampleTimeFine: time is the row number, row 2 still has its UTC time
        lines = p.read_text().splitlines()
        p.write_text("\n".join(ln if ln.startswith("//") else ln.split("\t", 2)[2] for ln in lines) + "\n")
    rec = convert(p)
    assert rec.info.clock_source == "utc-columns"
    assert rec.sensors[0].extra["time_base"] == ("PacketCounter" if counters else "row")
    import datetime as dt

    row2 = dt.datetime(2021, 3, 4, 5, 6, 7, tzinfo=dt.UTC) - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    expect_ns = (row2.days * 86400 + row2.seconds) * 10**9 + 500_000_000 - 20_000_000  # row 0 is 20 ms earlier
    assert rec.info.start_ns == expect_ns
    assert collect(rec)[("imu", "00B4227B")]["t"][2] == expect_ns + 20_000_000
    # --start wins over the UTC columns
    assert convert(p, start_ns=EPOCH_2000 + 7).info.start_ns == EPOCH_2000 + 7


@pytest.mark.parametrize("start", ["1999-12-31T23:59:59Z", "2262-04-12T00:00:00Z", "2300-05-06 07:08:09"])
def test_a_start_time_header_outside_int64_ns_from_2000_is_refused_with_its_line(tmp_path: Path, start: str) -> None:
    src = DATA / "MT46_01-000_00B42D4D.txt"
    p = tmp_path / "START_00B42D4D.txt"
    p.write_text(src.read_text().replace("// Start Time: Unknown", f"// Start Time: {start}"))
    with pytest.raises(InputFormatError, match=rf"line 1: Start Time '{start}': expected a time within 2000-01-01"):
        convert(p)
    assert convert(p, start_ns=EPOCH_2000).info.clock_source == "--start"  # not read when not used
    for text, clock in (("2021-05-06T07:08:09Z", "header"), ("Unknown", FALLBACK_CLOCK), ("Tuesday", FALLBACK_CLOCK)):
        p.write_text(src.read_text().replace("// Start Time: Unknown", f"// Start Time: {text}"))
        assert convert(p).info.clock_source == clock


def test_a_reversed_export_is_refused_not_cut_to_its_first_row(tmp_path: Path) -> None:
    # every packet of a reversed export is one back (a late packet): more rows dropped than kept is refused as the
    # boundary refuses an unsorted file (docs/formats.md, time order), however the file is chunked
    from converters.xsens_mt import XsensMtConverter

    src = DATA / "MT_012005D6_031-000_00B421AF.txt"
    lines = src.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter")) + 1
    n = len(lines) - head
    p = tmp_path / "REV_00B421AF.txt"
    p.write_text("\n".join(lines[:head] + lines[head:][::-1]) + "\n")
    for conv in (CONVERTER, XsensMtConverter(chunk_bytes=4096)):
        with pytest.raises(InputFormatError, match=rf"{n - 1} of {n} rows of sensor 00B421AF do not come later"):
            collect(conv.convert([p], ConvertOptions()))


def test_start_option_sets_the_clock() -> None:
    rec = convert(DATA / "MT46_01-000_00B42D4D.txt", start_ns=1_600_000_000_000_000_000)
    assert rec.info.clock_source == "--start" and rec.info.start_ns == 1_600_000_000_000_000_000
    assert collect(rec)[("imu", "00B42D4D")]["t"][0] == 1_600_000_000_000_000_000
    assert not rec.info.warnings


def test_repeated_packets_are_dropped_and_counted(tmp_path: Path) -> None:
    src = DATA / "MT46_01-000_00B42D4D.txt"
    lines = src.read_text().splitlines()
    lines.insert(7, lines[6])  # row 04098 twice
    p = tmp_path / "REP_00B42D4D.txt"
    p.write_text("\n".join(lines) + "\n")
    rec = convert(p)
    assert rec.sensors[0].extra["repeated_packets"] == 1
    assert len(collect(rec)[("imu", "00B42D4D")]["t"]) == 5
    assert rec.sensors[0].extra["dropped_non_increasing_time_rows"] == 1
    # 04097 04100 04101 04098 04099: one step back (a late packet), and the row after it is not later either:
    # both dropped and counted, though the counter went back once
    lines = src.read_text().splitlines()
    lines[5:] = [lines[5], lines[8], lines[9], lines[6], lines[7]]
    p.write_text("\n".join(lines) + "\n")
    rec = convert(p)
    assert len(collect(rec)[("imu", "00B42D4D")]["t"]) == 3
    assert (rec.sensors[0].extra["late_packets"], rec.sensors[0].extra["dropped_non_increasing_time_rows"]) == (1, 2)
    assert "dropped_non_increasing_time_rows" not in convert(src).sensors[0].extra  # none dropped


def _in_chunks(c: np.ndarray, cuts: list[int], late: int = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    un = cv.CounterUnwrapper(16, late)
    parts = [un(c[a:b]) for a, b in zip([0, *cuts], [*cuts, len(c)], strict=True)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3)) + (un,)


def test_counter_unwrapper_matches_unwrap_counter_across_chunks() -> None:
    c = np.array([65533, 65534, 65535, 0, 1, 2, 65535, 3, 4])  # two wraps (the 2nd: 2 -> 65535 -> 3)
    whole = unwrap_counter(np.array([65533, 65534, 65535, 0, 1, 2, 3, 4]), 16)
    for cuts in ([], [2], [2, 4], [1, 5, 6, 8]):
        u, keep, step, un = _in_chunks(c, cuts)
        # 2 -> 65535 is a late packet from before the wrap (3 steps back across it): dropped, not a wrap
        np.testing.assert_array_equal(u[keep], whole)
        assert keep.tolist() == [True] * 6 + [False, True, True]
        assert un.wraps == 1 and un.late == 1 and un.reboots == 0


def test_counter_unwrapper_reboot_late_and_repeat() -> None:
    # reboot 3612 -> 10 (forward across the maximum would be 61934 > 32768)
    c = np.array([3610, 3611, 3612, 10, 11, 12])
    u, keep, step, un = _in_chunks(c, [3])
    np.testing.assert_array_equal(u, unwrap_with_reboots(c, 16).unwrapped)
    assert u.tolist() == [3610, 3611, 3612, 3613, 3614, 3615] and un.reboots == 1 and keep.all()
    # swapped rows 3604, 3603: the late one is dropped, one packet counts as missing
    c = np.array([3602, 3604, 3603, 3605, 3605, 3606])
    u, keep, step, un = _in_chunks(c, [2])
    assert keep.tolist() == [True, True, False, True, False, True]
    assert step[keep].tolist() == [1, 2, 1, 1]
    assert (un.late, un.repeats, un.wraps, un.reboots) == (1, 1, 0, 0)


# -------------------------------------------------------------------------------------------------------
# dialects: header styles, delimiters, space collapse, CRLF, BOM, headerless
# -------------------------------------------------------------------------------------------------------


def test_header_metadata_long_style() -> None:
    rec = convert(DATA / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt", rate_hz=100.0)
    s = rec.sensors[0]
    assert (s.name, s.device_id, s.product, s.firmware) == ("00B42D4B", "00B42D4B", "MTW2-3A7G6", "4.4.0")
    e = s.extra
    assert e["header_style"] == "long" and e["delimiter"] == "comma"
    assert e["hardware_version"] == "1.1.0" and e["filter_profile"] == "human(46.1)"
    assert e["mt_manager_version"] == "2022.2.0"
    assert e["xda_version"] == "2022.2.0 build 7381 rev 124627 built on 2023-07-19"
    assert e["coordinate_system"] == "ENU"
    assert e["option_flags"] == {"Orientation Smoother": False, "Position/Velocity Smoother": False,
                                 "Continuous Zero Rotation Update": False, "AHS": False, "ICC": False}
    assert e["rate_from"] == "--rate"


def test_header_metadata_short_style_and_device_id_from_file_name() -> None:
    rec = convert(DATA / "MT_012005D6_031-000_00B421AF.txt")
    s = rec.sensors[0]
    assert s.name == "00B421AF" and s.device_id == "00B421AF" and s.firmware == "4.0.2"
    assert s.nominal_rate_hz == 100.0 and s.extra["rate_from"] == "header"
    assert s.extra["header_style"] == "short" and s.extra["filter_profile"] == "human (46.1)"
    assert s.extra["option_flags"] == {"AHS": False, "ICC": False}
    assert s.extra["start_time"] == "Unknown"
    assert s.extra["mag_unit"] == "a.u." and s.extra["mag_scale"] == 1.0
    assert set(s.channels) == {"acc", "gyr", "mag"} and s.orientation_sources == ("reference",)


def test_semicolon_and_comma_exports_equal_each_other() -> None:
    a = collect(convert(DATA / "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt", rate_hz=100.0))
    b = collect(convert(DATA / "MT2022_ACC_GYRO_ROT_MAT_SEMICOLON_00B42D4B.txt", rate_hz=100.0))
    for key in a:
        for k in a[key]:
            np.testing.assert_array_equal(a[key][k], b[key][k])


def test_space_export_recovers_collapsed_empty_cells() -> None:
    space = collect(convert(SYN / "SPACE_031-000_00B4227B.txt"))
    tab = collect(convert(DATA / "MT_012005D6_031-000_00B4227B.txt"))
    n = len(space[("imu", "00B4227B")]["t"])
    assert n == 200
    for key in (("imu", "00B4227B"), ("ori", "00B4227B")):
        for k, v in space[key].items():
            np.testing.assert_array_equal(v, tab[key][k][:n])


def test_space_export_that_cannot_be_recovered_is_refused(tmp_path: Path) -> None:
    lines = (SYN / "SPACE_031-000_00B4227B.txt").read_text().splitlines()
    row = lines[9].split(" ")
    k = next(i for i, c in enumerate(row) if c.startswith(("0.", "-0.", "1", "2", "3")) and i > 0)
    row[k] = ""  # an empty Acc cell collapses too: which column is missing cannot be told
    lines[9] = " ".join(row)
    p = tmp_path / "BAD_SPACE_00B4227B.txt"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=r"line 10: space-delimited row has 18 values for 32 columns"):
        collect(convert(p))


def test_recover_columns_by_whole_groups() -> None:
    cols = tuple(read_header(DATA / "MT_012005D6_031-000_00B421AF.txt").columns)
    assert len(cols) == 32
    got = recover_columns(cols, 19)  # SampleTimeFine, date and UTC all empty
    assert got[0] == "PacketCounter" and got[1] == "Acc_X" and len(got) == 19
    assert recover_columns(cols, 32) == cols
    assert recover_columns(cols, 23)[1:3] == ("Year", "Month")  # SampleTimeFine and UTC empty
    assert recover_columns(cols, 24)[1:3] == ("SampleTimeFine", "Year")  # UTC empty
    assert recover_columns(cols, 27)[1:3] == ("UTC_Nano", "UTC_Year")  # SampleTimeFine and date empty
    assert recover_columns(cols, 31) == ("PacketCounter",) + cols[2:]  # only SampleTimeFine empty
    assert recover_columns(cols, 30) is None  # no set of whole groups leaves 30 values
    assert recover_columns(cols, 33) is None
    # ambiguous among data groups: Gyr or Mag (3 each) missing -> refused
    data_only = ("PacketCounter", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z", "Mag_X", "Mag_Y", "Mag_Z")
    assert recover_columns(data_only, 7) is None


def test_crlf_and_bom_export_equals_the_original() -> None:
    a = collect(convert(SYN / "CRLF_BOM_01-000_00B42D4D.txt"))
    b = collect(convert(DATA / "MT46_01-000_00B42D4D.txt"))
    raw = (SYN / "CRLF_BOM_01-000_00B42D4D.txt").read_bytes()
    assert raw.startswith(b"\xef\xbb\xbf") and raw.count(b"\r\n") == raw.count(b"\n")  # the fixture is what it says
    assert read_header(SYN / "CRLF_BOM_01-000_00B42D4D.txt").update_rate_hz == 100.0
    for key in b:
        for k in b[key]:
            np.testing.assert_array_equal(a[key][k], b[key][k])


def test_headerless_export_uses_file_name_device_id() -> None:
    rec = convert(SYN / "NOHEADER_01-000_00B42D4E.txt", rate_hz=100.0)
    s = rec.sensors[0]
    assert s.name == "00B42D4E" and s.extra["header_style"] == "none" and s.firmware == ""
    assert collect(rec)[("imu", "00B42D4E")]["acc"][0].tolist() == [4.707445, 4.697718, 7.265665]


def test_sniff_accepts_mt_exports_only(tmp_path: Path) -> None:
    for p in ALL_FILES:
        assert sniff(p.read_bytes()[:65536]), p.name
    dot = Path(__file__).parent / "data" / "xsens-dot"
    for p in sorted(dot.glob("*.csv")):
        assert not sniff(p.read_bytes()[:65536]), p.name
    assert not sniff(b"time,acc_x,acc_y\n0,1,2\n")
    assert not sniff(b"\x89HDF\r\n\x1a\n\x00\x00")
    assert not sniff(b"<?xml version='1.0'?><mvnx></mvnx>")
    assert sniff(b"PacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n1\t2\t3\t4\n")
    # a generic CSV that happens to name a column Acc_X is not an MT export
    assert not sniff(b"time,Acc_X,Acc_Y,Acc_Z\n0,1,2,3\n")
    assert not sniff(b"PacketCounter,Acc_X,temp_a,temp_b,temp_c,temp_d\n0,1,2,3,4,5\n")
    assert sniff(b"// Update Rate: 100.0Hz\ntime,Acc_X,Acc_Y,Acc_Z\n0,1,2,3\n")


def test_registry_detects_xsens_mt() -> None:
    assert registry.detect(DATA / "MT46_01-000_00B42D4D.txt").name == "xsens-mt"
    assert registry.get("xsens-mt") is CONVERTER


# -------------------------------------------------------------------------------------------------------
# bad input
# -------------------------------------------------------------------------------------------------------


def _bad(tmp_path: Path, body: str, name: str = "bad_00B42D4D.txt") -> Path:
    p = tmp_path / name
    p.write_text(body)
    return p


HEAD = "// Update Rate: 100.0Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n"


@pytest.mark.parametrize(("body", "says"), [
    pytest.param(HEAD + "00001\t1.0\t2.0\t3.0\n00002\t1.0\t2.0\n", r"line 4: expected 4 tab-separated values",
                 id="wrong column count names the line"),
    pytest.param(HEAD + "00001\t1.0\t2.0\t3.0\n2.5\t1.0\t2.0\t3.0\n", r"line 4, column PacketCounter",
                 id="counter not a whole number"),
    pytest.param(HEAD, "no data rows", id="no data rows"),
    pytest.param("// Update Rate: 100.0Hz\nPacketCounter|Acc_X|Acc_Y|Acc_Z\n1|2|3|4\n", "cannot tell the delimiter",
                 id="unknown delimiter"),
    pytest.param("// Update Rate: 100.0Hz\n1\t2\t3\t4\n", "line 2: expected the column header line",
                 id="no column line"),
    pytest.param("// Update Rate: fast\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n1\t2\t3\t4\n", "update rate 'fast'",
                 id="bad update rate"),
])
def test_a_bad_file_is_refused_before_any_block(tmp_path: Path, body: str, says: str) -> None:
    with pytest.raises(InputFormatError, match=says):
        convert(_bad(tmp_path, body))


def test_text_in_a_numeric_field_names_line_and_column(tmp_path: Path) -> None:
    p = _bad(tmp_path, HEAD + "00001\t1.0\t2.0\t3.0\n00002\t1.0\tabc\t3.0\n")
    with pytest.raises(InputFormatError, match=r"line 4, column Acc_Y: expected a number, found 'abc'"):
        collect(convert(p))


def test_two_files_of_the_same_sensor(tmp_path: Path) -> None:
    a = DATA / "MT46_01-000_00B42D4D.txt"
    b = tmp_path / "copy_00B42D4D.txt"
    b.write_bytes(a.read_bytes())
    with pytest.raises(UserError, match="same sensor"):
        convert([a, b])


def test_files_with_different_rates(tmp_path: Path) -> None:
    a = DATA / "MT46_01-000_00B42D4D.txt"
    b = tmp_path / "MT46_01-000_00B42D4E.txt"
    b.write_text((DATA / "MT46_01-000_00B42D4E.txt").read_text().replace("100.0Hz", "60.0Hz"))
    with pytest.raises(UserError, match="different update rates"):
        convert([a, b])


# -------------------------------------------------------------------------------------------------------
# round trip through the archive
# -------------------------------------------------------------------------------------------------------


def test_round_trip_through_archive_keeps_printed_values(tmp_path: Path) -> None:
    from toolkit.archive.reader import Archive
    from toolkit.archive.writer import ArchiveWriter

    rec = convert(DATA / "MT46_01-000_00B42D4D.txt", start_ns=1_700_000_000_000_000_000)
    out = tmp_path / "mt46.mcap"
    with ArchiveWriter(out, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    with Archive(out) as a:
        imu = a.read_imu("00B42D4D")
        assert repr(float(imu.acc[0, 0])) == "9.645108"
        assert imu.acc[0].tolist() == [9.645108, 0.128211, -1.834658]
        assert imu.t_ns.tolist() == [1_700_000_000_000_000_000 + 10_000_000 * i for i in range(5)]
        q = a.read_orientation("00B42D4D", "reference").q
        assert q.shape == (5, 4)
        s = a.sensor("00B42D4D")
        assert s.extra["frame"]["used"] == "NWU" and s.nominal_rate_hz == 100.0
        assert a.info.converter == "xsens-mt" and a.info.clock_source == "--start"
        assert a.info.source_frame["assumed"] is True


def test_round_trip_of_the_three_sensor_trial(tmp_path: Path) -> None:
    from toolkit.archive.reader import Archive
    from toolkit.archive.writer import ArchiveWriter

    rec = convert(TRIAL, subject="S01")
    out = tmp_path / "trial.mcap"
    with ArchiveWriter(out, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    with Archive(out) as a:
        assert a.sensor_names == ["00B421AF", "00B42263", "00B4227B"]
        for p in TRIAL:
            name = p.stem.split("_")[-1]
            imu = a.read_imu(name)
            assert imu.mag[:, 2].tolist() == plain_column(p, "Mag_Z")
            assert a.sensor_stats[name]["samples"] == len(plain_table(p)[1])
            assert a.sensor_stats[name]["gaps"] == 0


# -------------------------------------------------------------------------------------------------------
# placement
# -------------------------------------------------------------------------------------------------------


def test_opensense_mapping_is_auto_detected_next_to_the_inputs() -> None:
    rec = convert(sorted(OPENSENSE.glob("MT_*.txt")))
    got = {s.name: s.placement for s in rec.sensors}
    assert got == {"00B421E6": "calcn_l", "00B421ED": "tibia_l", "00B421EE": "femur_l", "00B421EF": "calcn_r",
                   "00B42268": "torso", "00B42279": "pelvis", "00B4227C": "femur_r", "00B4227D": "tibia_r"}
    s = rec.sensor("00B42268")
    assert s.extra["placement_source"] == "myIMUMappings.xml"
    assert s.extra["opensense_name_in_model"] == "torso_imu"


def test_toml_placement_option(tmp_path: Path) -> None:
    from converters.placement import read_placement

    toml = tmp_path / "placement.toml"
    toml.write_text('[placement]\n00B421AF = "pelvis"\n00b42263 = "femur_r"\n')
    rec = convert(TRIAL, placement=toml)
    assert [s.placement for s in rec.sensors] == ["pelvis", "femur_r", ""]
    m = read_placement(toml)
    assert m.segment_for("nothing", "00B421AF") == "pelvis"
    bad = tmp_path / "bad.toml"
    bad.write_text("placement = 3\n")
    with pytest.raises(InputFormatError, match=r"\[placement\] table"):
        read_placement(bad)
    broken = tmp_path / "broken.xml"
    broken.write_text("<OpenSimDocument><ExperimentalSensor name='_1'>")
    with pytest.raises(InputFormatError, match="XML"):
        read_placement(broken)


def test_mapping_for_another_trial_is_not_applied(tmp_path: Path) -> None:
    (tmp_path / "myIMUMappings.xml").write_bytes((OPENSENSE / "myIMUMappings.xml").read_bytes())
    f = tmp_path / "MT_012005D6_031-000_00B421AF.txt"
    f.write_bytes((DATA / f.name).read_bytes())
    rec = convert(f)
    assert rec.sensors[0].placement == ""
    assert any("not applied" in w for w in rec.info.warnings)


# -------------------------------------------------------------------------------------------------------
# streaming: memory does not grow with the file
# -------------------------------------------------------------------------------------------------------


def _long_export(path: Path, n_rows: int) -> None:
    """The 3-sensor trial's 00B4227B rows repeated to ``n_rows``, counter continuing (and wrapping)."""
    src = DATA / "MT_012005D6_031-000_00B4227B.txt"
    lines = src.read_bytes().split(b"\n")
    head = [ln for ln in lines if ln.startswith(b"//")] + [lines[5]]
    rows = [ln.split(b"\t", 1)[1] for ln in lines[6:] if ln]
    with open(path, "wb") as f:
        f.write(b"\n".join(head) + b"\n")
        for i0 in range(0, n_rows, len(rows)):
            part = rows[: min(len(rows), n_rows - i0)]
            f.write(b"".join(b"%05d\t%s\n" % ((i0 + k) % 65536, r) for k, r in enumerate(part)))


def _peak_bytes(path: Path) -> tuple[int, int]:
    import tracemalloc

    from converters.xsens_mt import XsensMtConverter

    tracemalloc.start()
    try:
        rec = XsensMtConverter(chunk_bytes=64 * 1024).convert([path], ConvertOptions())
        n = sum(len(b) for b in rec.blocks if isinstance(b, ImuBlock))
        return tracemalloc.get_traced_memory()[1], n
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_memory_does_not_grow_with_file_length(tmp_path: Path) -> None:
    short, long_ = tmp_path / "short_00B4227B.txt", tmp_path / "long_00B4227B.txt"
    _long_export(short, 35_000)  # beyond the 30,000 rows read ahead (the heading is detected from them)
    _long_export(long_, 175_000)  # 5x the rows, counter wraps twice
    peak_short, n_short = _peak_bytes(short)
    peak_long, n_long = _peak_bytes(long_)
    assert (n_short, n_long) == (35_000, 175_000)
    # a whole-file parse would need ~5x; streaming needs the rows read ahead and a few chunks either way
    assert peak_long < 1.2 * peak_short + 256 * 1024
    assert peak_long < long_.stat().st_size / 2


def test_trailing_delimiter_on_every_line(tmp_path: Path) -> None:
    src = DATA / "MT46_01-000_00B42D4D.txt"
    lines = src.read_text().splitlines()
    p = tmp_path / "TRAIL_00B42D4D.txt"
    p.write_text("\n".join(ln if ln.startswith("//") else ln + "\t" for ln in lines) + "\n")
    a, b = collect(convert(p)), collect(convert(src))
    for key in b:
        for k in b[key]:
            np.testing.assert_array_equal(a[key][k], b[key][k])
    bad = tmp_path / "TRAIL_BAD_00B42D4D.txt"
    lines = p.read_text().splitlines()
    lines[7] = lines[7].rstrip("\t").rsplit("\t", 1)[0] + "\t"  # one value short
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=r"line 8: expected 16 tab-separated values .* found 15"):
        collect(convert(bad))


def _renumbered(tmp_path: Path, counters: list[int], name: str = "RENUM_00B4227B.txt") -> Path:
    """The first rows of the real 00B4227B export with their PacketCounter replaced."""
    src = DATA / "MT_012005D6_031-000_00B4227B.txt"
    lines = src.read_text().splitlines()
    head, rows = lines[:6], lines[6:6 + len(counters)]
    out = [f"{c:05d}\t" + r.split("\t", 1)[1] for c, r in zip(counters, rows, strict=True)]
    p = tmp_path / name
    p.write_text("\n".join(head + out) + "\n")
    return p


def test_counter_reboot_is_not_taken_for_a_wrap(tmp_path: Path) -> None:
    counters = list(range(3600, 3630)) + list(range(10, 40))  # reboot after 30 rows
    rec = convert(_renumbered(tmp_path, counters))
    t = collect(rec)[("imu", "00B4227B")]["t"]
    assert len(t) == 60 and np.all(np.diff(t) == 10_000_000)  # 0.59 s, not 620 s
    s = rec.sensors[0]
    assert s.extra["counter_reboots"] == 1 and s.extra["packet_counter_wraps"] == 0 and s.extra["gaps"] == 0
    (w,) = [w for w in rec.info.warnings if "reboot" in w]
    assert "line 37: 3629 -> 10" in w and "continue one packet later" in w


def test_a_packet_counter_reboot_on_sample_time_fine_keeps_the_times(tmp_path: Path) -> None:
    # the axis is SampleTimeFine: a PacketCounter restart shifts nothing, and the warning says so
    src = DATA / "MT46_01-000_00B42D4D.txt"
    p = _with_columns(src, tmp_path / "STF_00B42D4D.txt", {"SampleTimeFine": [str(5000 + 200 * i) for i in range(5)],
                                                            "PacketCounter": ["3600", "3601", "3602", "10", "11"]})
    rec = convert(p)
    t = collect(rec)[("imu", rec.sensors[0].name)]["t"]
    np.testing.assert_array_equal(np.diff(t), [20_000_000] * 4)
    (w,) = [w for w in rec.info.warnings if "reboot" in w]
    assert "keep their SampleTimeFine times" in w and "one packet later" not in w


def test_swapped_rows_are_dropped_not_taken_for_wraps(tmp_path: Path) -> None:
    counters = list(range(3583, 3643))
    counters[20], counters[21] = counters[21], counters[20]  # 3604, 3603
    rec = convert(_renumbered(tmp_path, counters))
    t = collect(rec)[("imu", "00B4227B")]["t"]
    assert len(t) == 59 and t[-1] - t[0] == 590_000_000  # the late 3603 dropped, span unchanged
    s = rec.sensors[0]
    assert s.extra["late_packets"] == 1 and s.extra["gaps"] == 1 and s.extra["dropped_packets"] == 1
    assert any("backwards 1 time(s)" in w and "line 28: 3604 -> 3603" in w for w in rec.info.warnings)


def test_nan_and_out_of_range_samples_are_warned_about() -> None:
    rec = convert(DATA / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt", rate_hz=100.0)
    assert not any("NaN" in w for w in rec.info.warnings)  # warnings arrive while the blocks stream
    collect(rec)
    assert any("1 acc sample(s) are NaN" in w for w in rec.info.warnings)


def _as_ned(src: Path, dst: Path) -> Path:
    """``src`` with its printed matrices re-expressed NWU -> NED ((x, y, z) -> (x, -y, -z): rows 2, 3 negated)."""
    cols, rows = plain_table(src)
    for r in rows:
        for i in (2, 3):
            for j in (1, 2, 3):
                k = cols.index(f"Mat[{i}][{j}]")
                r[k] = f"{-float(r[k]):.6f}"
    head = [ln for ln in src.read_text().splitlines() if ln.startswith("//")]
    dst.write_text("\n".join(head + ["\t".join(cols)] + ["\t".join(r) for r in rows]) + "\n")
    return dst


def test_ned_export_is_detected_from_gravity_and_field(tmp_path: Path) -> None:
    src = DATA / "MT_012005D6_031-000_00B4227B.txt"
    rec = convert(_as_ned(src, tmp_path / "NED_00B4227B.txt"))
    f = rec.sensors[0].extra["frame"]
    assert (f["detected"], f["up"], f["used"], f["assumed"]) == ("NED", "-z", "NED", False)
    q_ned = collect(rec)[("ori", "00B4227B")]["q"]
    q_nwu = collect(convert(src))[("ori", "00B4227B")]["q"]
    assert np.max(rot_angle(quat_matrix_textbook(q_ned), quat_matrix_textbook(q_nwu))) < 1e-5


def test_ned_without_magnetometer_is_assumed_from_gravity(tmp_path: Path) -> None:
    rec = convert(_as_ned(DATA / "MT_01200312-002-000_00B474BA.txt", tmp_path / "NED_00B474BA.txt"), rate_hz=100.0)
    f = rec.sensors[0].extra["frame"]
    assert (f["detected"], f["up"], f["used"], f["assumed"]) == ("", "-z", "NED", True)
    assert convert(DATA / "MT_01200312-002-000_00B474BA.txt", rate_hz=100.0).sensors[0].extra["frame"]["up"] == "+z"


def test_a_line_without_end_is_refused_without_reading_it_whole(tmp_path: Path) -> None:
    p = tmp_path / "LONG_00B42D4D.txt"
    p.write_bytes(HEAD.encode() + b"1\t2\t3\t" + b"4" * (5 << 20))
    with pytest.raises(InputFormatError, match="line 3: a line longer than 4 MiB"):
        convert(p)


def test_one_row_with_sample_time_fine_does_not_invent_a_rate(tmp_path: Path) -> None:
    p = _bad(tmp_path, "//  DeviceId: 00B42D4B\nPacketCounter\tSampleTimeFine\tAcc_X\tAcc_Y\tAcc_Z\n7\t123\t1\t2\t3\n")
    with pytest.raises(ParameterError, match="rate_hz: needed"):
        convert(p)
    rec = convert(p, rate_hz=60.0)
    assert rec.sensors[0].nominal_rate_hz == 60.0 and rec.sensors[0].extra["rate_from"] == "--rate"


def _late(tmp_path: Path, name: str, fill) -> Path:
    """The 3,369 rows of the real 00B4227B export with some columns filled per row index (``fill(i)``)."""
    src = DATA / "MT_012005D6_031-000_00B4227B.txt"
    n = len(plain_table(src)[1])
    cols = {k: [fill(i).get(k, "") for i in range(n)] for k in fill(0)}
    return _with_columns(src, tmp_path / name, cols)


def test_a_late_row_contradicting_the_rows_read_ahead_is_refused_with_its_line(tmp_path: Path, monkeypatch) -> None:
    from converters import xsens_mt
    from converters.xsens_mt import XsensMtConverter

    # SampleTimeFine in the first 2,000 rows only (row i is on line 7 + i)
    stf = _late(tmp_path, "STF_00B4227B.txt", lambda i: {"SampleTimeFine": str(100 * i) if i < 2000 else ""})
    # valid UTC from row 2,000 on
    utc = _late(tmp_path, "UTC_00B4227B.txt", lambda i: dict(
        zip(("UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Nano", "UTC_Valid"),
            ("2021", "3", "4", "5", "6", "7", "0", "7" if i >= 2000 else "0"), strict=True)))
    # read whole before the first block (3,369 rows < WINDOW_ROWS): decided on every row
    assert convert(stf).sensors[0].extra["time_base"] == "PacketCounter"
    assert convert(utc).info.clock_source == "utc-columns"
    for name in ("WINDOW_ROWS", "HEADING_SAMPLES", "RATIO_SAMPLES"):
        monkeypatch.setattr(xsens_mt, name, 100)
    small = XsensMtConverter(chunk_bytes=4096)
    rec = small.convert([stf], ConvertOptions())
    assert rec.sensors[0].extra["time_base"] == "SampleTimeFine"  # from the first rows
    with pytest.raises(InputFormatError, match=r"line 2007, column SampleTimeFine: SampleTimeFine is empty"):
        collect(rec)
    rec = small.convert([utc], ConvertOptions())
    assert rec.info.clock_source == FALLBACK_CLOCK
    with pytest.raises(InputFormatError, match=r"line 2007, column UTC_Valid: the first valid UTC time comes after"):
        collect(rec)
    assert small.convert([utc], ConvertOptions(start_ns=EPOCH_2000)).info.clock_source == "--start"
    collect(small.convert([utc], ConvertOptions(start_ns=EPOCH_2000)))  # --start: the UTC columns are not needed
