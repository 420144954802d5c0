"""OPPORTUNITY .dat converter: units, conventions, lost samples, labels, streaming, bad input, archive/CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.converted import load_script, triad_enu, write_archive
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import converters.opportunity as opp
from converters.opportunity import OpportunityConverter, builtin_legend, read_legend
from converters.registry import ConvertOptions
from converters.runs import RunTracker
from toolkit.errors import InputFormatError, UserError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock

DATA = Path(__file__).parent / "data" / "opportunity"
FIXTURE = DATA / "S0-synthetic.dat"
START = 1_288_000_000_000_000_000  # 2010-10-25T09:46:40Z
CONV = OpportunityConverter()


GEN = load_script(DATA / "make_synthetic.py")


def _collect(rec):
    imu: dict[str, list[ImuBlock]] = {}
    ori: dict[str, list[OrientationBlock]] = {}
    events: list[EventBlock] = []
    for b in rec.blocks:
        if isinstance(b, ImuBlock):
            imu.setdefault(b.sensor, []).append(b)
        elif isinstance(b, OrientationBlock):
            ori.setdefault(b.sensor, []).append(b)
        else:
            events.append(b)
    cat = {s: {"t": np.concatenate([b.t_ns for b in v]), "acc": np.concatenate([b.acc for b in v]),
               "gyr": np.concatenate([b.gyr for b in v]), "mag": np.concatenate([b.mag for b in v])}
           for s, v in imu.items()}
    for s, v in ori.items():
        cat[s]["q"] = np.concatenate([b.q for b in v])
        cat[s]["tq"] = np.concatenate([b.t_ns for b in v])
    return cat, events


def _intervals(events, track, sensor=""):
    out = []
    for e in events:
        if e.track == track and e.sensor == sensor:
            out += [(int(s), int(t), lab) for s, t, lab in zip(e.start_ns, e.end_ns, e.label, strict=True)]
    return sorted(out)


def at(row: int) -> int:
    """The time of row ``row`` of the fixture converted with ``start_ns=START``."""
    return START + int(GEN.times_ms()[row]) * 1_000_000


def _row(values: dict[int, float], ms: int) -> str:
    cells = ["0"] * 250
    cells[0] = str(ms)
    for col, v in values.items():
        cells[col] = "NaN" if v != v else str(v)
    return " ".join(cells) + "\n"


# -- sniffing -------------------------------------------------------------------------------------------------

def test_sniff_accepts_the_layout_and_refuses_others(tmp_path):
    assert CONV.sniff(FIXTURE, FIXTURE.read_bytes()[:65536])
    line = FIXTURE.read_text().splitlines()[0]
    short = tmp_path / "short.dat"
    short.write_text(" ".join(line.split()[:249]) + "\n")
    assert not CONV.sniff(short, short.read_bytes())
    words = tmp_path / "words.dat"
    words.write_text(line.replace("NaN", "n/a", 1) + "\n")
    assert not CONV.sniff(words, words.read_bytes())
    assert not CONV.sniff(DATA / "column_names.txt", (DATA / "column_names.txt").read_bytes())
    assert not CONV.sniff(tmp_path / "e", b"")


# -- units and conventions, hand-computed ----------------------------------------------------------------------

def test_units_and_frame_hand_computed(tmp_path):
    """Two rows, values chosen by hand: 1000 milli-g = 9.8 m/s², gyro/mag ÷1000, quaternion 90° yaw in NWU."""
    c = opp.IMUS["RUA"]
    vals = {c: 1000, c + 1: -500, c + 2: 0, c + 3: 1234, c + 4: -1, c + 5: 0, c + 6: 450, c + 7: 0, c + 8: -893,
            c + 9: 707, c + 10: 0, c + 11: 0, c + 12: 707}
    p = tmp_path / "two.dat"
    p.write_text(_row(vals, 0) + _row(vals, 33))
    rec = CONV.convert([p], ConvertOptions(start_ns=START))
    cat, _ = _collect(rec)
    r = cat["RUA"]
    assert r["t"].tolist() == [START, START + 33_000_000]
    np.testing.assert_allclose(r["acc"][0], [9.8, -4.9, 0.0], rtol=1e-12)
    np.testing.assert_allclose(r["gyr"][0], [1.234, -0.001, 0.0], rtol=1e-12)
    np.testing.assert_allclose(r["mag"][0], [0.45, 0.0, -0.893], rtol=1e-12)
    # 90° about z in NWU (sensor x points west) is 180° about z in ENU (west = -x_enu): q = (0, 0, 0, ±1).
    np.testing.assert_allclose(np.abs(r["q"][0]), [0.0, 0.0, 0.0, 1.0], atol=1e-12)
    assert rec.info.source_frame["used"] == "NWU" and rec.info.source_frame["assumed"]  # too few rows to detect
    assert rec.info.clock_source == "--start" and rec.info.start_ns == START
    # all-zero IMU columns of the other sensors: quaternion (0,0,0,0) is no orientation -> NaN, not garbage
    assert np.all(np.isnan(cat["BACK"]["q"]))


def test_without_start_uses_the_documented_fallback(tmp_path):
    p = tmp_path / "one.dat"
    p.write_text(_row({}, 0))
    rec = CONV.convert([p], ConvertOptions())
    assert rec.info.start_ns == opp.FALLBACK_START_NS == 1_338_508_800_000_000_000  # 2012-06-01T00:00:00Z
    assert rec.info.clock_source == "fallback:opportunity-publication"
    assert any("start_ns" in w for w in rec.info.warnings)


# -- the synthetic run against the physical motion it was made from --------------------------------------------

def test_fixture_is_regenerated_identically():
    assert GEN.render(GEN.table()) == FIXTURE.read_text()


def test_fixture_matches_the_motion_it_was_built_from():
    rec = CONV.convert([FIXTURE], ConvertOptions(start_ns=START))
    cat, _ = _collect(rec)
    t_s = np.arange(GEN.N_ROWS) / GEN.RATE_HZ
    expect_t = START + GEN.times_ms().astype(np.int64) * 1_000_000
    nwu_to_enu = Rotation.from_euler("z", 90, degrees=True)  # NWU x (north) -> ENU y
    for i, imu in enumerate(opp.IMUS):
        r = cat[imu]
        # one shared timeline: every sensor has every row at the recorded time, lost or not
        assert r["t"].tolist() == expect_t.tolist() == r["tq"].tolist()
        truth = GEN.truth(i, t_s)
        lost = np.zeros(GEN.N_ROWS, bool)
        if imu in GEN.LOST:
            lost[GEN.LOST[imu]] = True
        assert np.array_equal(np.isnan(r["acc"]).any(axis=1), lost)
        ok = ~lost
        # rounding to the stored units bounds the error: 9.8/1000/2 m/s², 0.0005 rad/s and a.u.
        assert np.max(np.abs(r["acc"][ok] - truth["acc"][ok])) <= 9.8e-3 / 2 + 1e-9
        assert np.max(np.abs(r["gyr"][ok] - truth["gyr"][ok])) <= 5e-4 + 1e-6
        assert np.max(np.abs(r["mag"][ok] - truth["mag"][ok])) <= 5e-4 + 1e-9
        qok = ok.copy()
        if imu == "BACK":
            qok[GEN.BACK_QUAT_LOST_ROW] = False
            assert np.all(np.isnan(r["q"][GEN.BACK_QUAT_LOST_ROW]))
            assert np.all(np.isfinite(r["acc"][GEN.BACK_QUAT_LOST_ROW]))  # the rest of the row is kept
        w = truth["quat"]
        ref = nwu_to_enu * Rotation.from_quat(np.concatenate([w[:, 1:], w[:, :1]], axis=1)[qok])
        got = Rotation.from_quat(np.concatenate([r["q"][qok, 1:], r["q"][qok, :1]], axis=1))
        err_deg = np.degrees((got * ref.inv()).magnitude())
        assert err_deg.max() < 0.25  # quaternions are stored to 1e-3
        assert np.all(np.isnan(r["q"][lost]))
    assert rec.info.source_frame["detected"] == ["NWU"] and rec.info.source_frame["how"] == "detected"
    for s in rec.sensors:
        assert s.extra["quaternion_direction"] == "sensor -> global"
        assert s.extra["heading_error_deg"] < 1.0
        assert s.placement and s.product == "Xsens MTx"


def test_lost_samples_are_kept_and_reported():
    rec = CONV.convert([FIXTURE], ConvertOptions(start_ns=START))
    _, events = _collect(rec)
    period = int(round(1e9 / 30))
    assert _intervals(events, "missing", "LLA") == [(at(0), at(30), "missing")]  # started late
    assert _intervals(events, "missing", "RUA") == [(at(100), at(110), "missing")]  # dropped packets
    assert _intervals(events, "missing", "RLA") == [(at(195), at(239) + period, "missing")]  # stopped early
    assert _intervals(events, "missing", "BACK") == [(at(150), at(151), "missing")]
    assert _intervals(events, "missing", "LUA") == []
    by = {s.name: s.extra for s in rec.sensors}
    assert by["LLA"]["missing_samples"] == 30 and by["LLA"]["first_complete_ns"] == at(30)
    assert by["RLA"]["last_complete_ns"] == at(194)
    assert by["RUA"]["missing_samples"] == 10 and by["LUA"]["missing_samples"] == 0


def test_labels_become_named_intervals():
    rec = CONV.convert([FIXTURE], ConvertOptions(start_ns=START))
    _, events = _collect(rec)
    end = at(239) + int(round(1e9 / 30))
    # hand-written from the script in make_synthetic.label_columns and label_legend.txt
    assert _intervals(events, "labels.Locomotion") == [(at(0), at(60), "Stand"), (at(60), at(180), "Walk"),
                                                       (at(180), end, "Sit")]
    assert at(60) - START == 2_000_000_000 and at(180) - START == 6_000_000_000
    assert _intervals(events, "labels.HL_Activity") == [(at(30), end, "Coffee time")]
    assert _intervals(events, "labels.LL_Left_Arm") == [(at(90), at(100), "reach"), (at(120), at(135), "open")]
    assert _intervals(events, "labels.LL_Left_Arm_Object") == [(at(90), at(135), "Fridge")]
    assert _intervals(events, "labels.ML_Both_Arms") == [(at(90), at(135), "Open Fridge")]
    assert _intervals(events, "labels.LL_Right_Arm") == []


def test_builtin_legend_equals_the_dataset_legend():
    assert read_legend(DATA / "label_legend.txt") == builtin_legend()


def test_small_chunks_give_the_same_recording(monkeypatch):
    """Streaming: state carried across chunks (labels, missing runs) must not depend on the chunk size."""
    ref_cat, ref_ev = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    monkeypatch.setattr(opp, "CHUNK_ROWS", 7)
    cat, ev = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    for s in ref_cat:
        for k in ref_cat[s]:
            np.testing.assert_array_equal(cat[s][k], ref_cat[s][k])
    for track in {e.track for e in ref_ev}:
        for sensor in {e.sensor for e in ref_ev}:
            assert _intervals(ev, track, sensor) == _intervals(ref_ev, track, sensor)


def test_global_frame_override_and_conjugated_quaternions(tmp_path):
    rec = CONV.convert([FIXTURE], ConvertOptions(start_ns=START, global_frame="ENU"))
    cat, _ = _collect(rec)
    ref, _ = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    assert rec.info.source_frame["how"] == "global_frame"
    # ENU taken as is: the NWU-mapped result is the same rotation preceded by +90° about z
    q90 = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    from toolkit.conventions import quat_mul

    ok = np.all(np.isfinite(cat["LUA"]["q"]), axis=1)
    np.testing.assert_allclose(quat_mul(q90, cat["LUA"]["q"][ok]), ref["LUA"]["q"][ok], atol=1e-12)
    # a file whose quaternions are global -> sensor is detected and conjugated
    rows = GEN.table()
    c0 = opp.IMUS["LUA"] + 9
    rows[:, c0 + 1:c0 + 4] *= -1
    p = tmp_path / "conj.dat"
    p.write_text(GEN.render(rows))
    rec2 = CONV.convert([p], ConvertOptions(start_ns=START))
    cat2, _ = _collect(rec2)
    assert rec2.sensor("LUA").extra["conjugate"] and not rec2.sensor("BACK").extra["conjugate"]
    assert any("LUA" in w and "conjugated" in w for w in rec2.info.warnings)
    np.testing.assert_allclose(cat2["LUA"]["q"][ok], ref["LUA"]["q"][ok], atol=1e-12)


def test_scalar_last_quaternions_and_gyro_in_degrees_are_noticed(tmp_path):
    rows = GEN.table()
    c0 = opp.IMUS["RLA"]
    rows[:, c0 + 9:c0 + 13] = np.roll(rows[:, c0 + 9:c0 + 13], -1, axis=1)  # stored as x, y, z, w
    c1 = opp.IMUS["BACK"]
    rows[:, c1 + 3:c1 + 6] = np.rint(rows[:, c1 + 3:c1 + 6] * 180 / np.pi)  # gyro written in deg/s
    p = tmp_path / "odd.dat"
    p.write_text(GEN.render(rows))
    rec = CONV.convert([p], ConvertOptions(start_ns=START))
    ref, _ = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    got, _ = _collect(rec)
    assert rec.sensor("RLA").extra["scalar_last"] and not rec.sensor("RLA").extra["conjugate"]
    ok = np.all(np.isfinite(ref["RLA"]["q"]), axis=1)
    np.testing.assert_allclose(got["RLA"]["q"][ok], ref["RLA"]["q"][ok], atol=1e-12)
    assert any(w.startswith("RLA: quaternions fit Quaternion1..4 = x, y, z, w") for w in rec.info.warnings)
    # the gyro check compares |gyro| with the rate of turn of consecutive quaternions: 1 for rad/s, 57 for deg/s
    assert 0.95 < rec.sensor("LUA").extra["gyr_rate_ratio"] < 1.05
    assert 54 < rec.sensor("BACK").extra["gyr_rate_ratio"] < 60
    assert any(w.startswith("BACK: |gyro| is") and "deg/s" in w for w in rec.info.warnings)


def test_reference_agrees_with_acc_and_mag():
    """The converted reference (mapped to ENU) and the converted acc/mag (sensor frame) tell the same
    orientation: TRIAD from acc + mag agrees within the tilt the small linear acceleration causes."""
    cat, _ = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    for imu in opp.IMUS:
        r = cat[imu]
        ok = np.all(np.isfinite(r["q"]), axis=1) & np.all(np.isfinite(r["acc"]), axis=1)
        ref = Rotation.from_quat(np.concatenate([r["q"][ok, 1:], r["q"][ok, :1]], axis=1))
        err = np.degrees((triad_enu(r["acc"][ok], r["mag"][ok]) * ref.inv()).magnitude())
        # |a_lin| <= 0.3·√2 m/s² tilts "up" by <= atan(0.42 / (9.81 - 0.42)) = 2.6°, which TRIAD turns into
        # <= 2.6° / cos(64° dip) = 5.9° in total; a wrong frame or quaternion convention would be off by >= 90°
        assert err.max() < 5.9


# -- properties -----------------------------------------------------------------------------------------------

stored = st.one_of(st.integers(-40000, 40000), st.just(float("nan")))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.lists(st.lists(stored, min_size=13, max_size=13), min_size=1, max_size=12),
       gaps=st.lists(st.integers(1, 100), min_size=12, max_size=12))
def test_property_units_restored_exactly(tmp_path, data, gaps):
    """Any stored integers (or NaN) come back as stored·9.8/1000 (acc) and stored/1000 (gyro, mag)."""
    c0 = opp.IMUS["RLA"]
    ms = np.cumsum([0] + gaps[: len(data) - 1])
    p = tmp_path / "prop.dat"
    p.write_text("".join(_row({c0 + k: v for k, v in enumerate(vals)}, int(m)) for vals, m in zip(data, ms,
                                                                                                    strict=True)))
    rec = CONV.convert([p], ConvertOptions(start_ns=START))
    scale = rec.sensor("RLA").extra["mag_scale"] / 1000.0
    cat, _ = _collect(rec)
    raw = np.array([[float(x) for x in ln.split()] for ln in p.read_text().splitlines()])
    r = cat["RLA"]
    assert r["t"].tolist() == [START + int(m) * 1_000_000 for m in ms]
    np.testing.assert_allclose(r["acc"], raw[:, c0:c0 + 3] * 9.8 / 1000, rtol=1e-14, equal_nan=True)
    np.testing.assert_allclose(r["gyr"], raw[:, c0 + 3:c0 + 6] / 1000, rtol=1e-14, equal_nan=True)
    np.testing.assert_allclose(r["mag"] * scale, raw[:, c0 + 6:c0 + 9] / 1000, rtol=1e-12, equal_nan=True)


@settings(max_examples=200, deadline=None)
@given(v=st.lists(st.integers(0, 3), min_size=1, max_size=60), cuts=st.lists(st.integers(1, 59), max_size=6))
def test_property_run_tracker_is_chunking_invariant(v, cuts):
    """Intervals from any split into chunks equal those of a plain scan of the whole sequence."""
    t = np.arange(len(v), dtype=np.int64) * 10
    expect = []
    i = 0
    while i < len(v):
        j = i
        while j < len(v) and v[j] == v[i]:
            j += 1
        if v[i] != 0:
            expect.append((int(t[i]), int(t[j]) if j < len(v) else int(t[-1]) + 10, v[i]))
        i = j
    tr = RunTracker(0, 10)
    got = []
    bounds = [0] + sorted({c for c in cuts if c < len(v)}) + [len(v)]
    arr = np.array(v, dtype=np.int64)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        s, e, val = tr.feed(arr[a:b], t[a:b])
        got += list(zip(s.tolist(), e.tolist(), val.tolist(), strict=True))
    s, e, val = tr.finish()
    got += list(zip(s.tolist(), e.tolist(), val.tolist(), strict=True))
    assert got == expect


# -- bad input ------------------------------------------------------------------------------------------------

def _blocks_of(p: Path):
    return list(CONV.convert([p], ConvertOptions(start_ns=START)).blocks)


def test_wrong_column_count_names_the_line(tmp_path):
    p = tmp_path / "bad.dat"
    p.write_text(_row({}, 0) + _row({}, 33) + " ".join(["1"] * 249) + "\n")
    with pytest.raises(InputFormatError, match=r"bad\.dat, line 3: 249 columns; expected 250"):
        _blocks_of(p)


def test_non_number_names_line_and_column(tmp_path):
    p = tmp_path / "bad.dat"
    p.write_text(_row({}, 0) + _row({50: "x1"}, 33))  # type: ignore[dict-item]  # RUA accX
    with pytest.raises(InputFormatError, match=r"line 2, column 51: 'x1' is not a number"):
        _blocks_of(p)


def test_columns_not_converted_are_not_validated(tmp_path):
    """Only the time, IMU and label columns are parsed (documented); junk in another column is ignored."""
    p = tmp_path / "junk.dat"
    p.write_text(_row({}, 0) + _row({5: "x1"}, 33))  # type: ignore[dict-item]  # a Bluetooth accelerometer column
    assert len(_collect(CONV.convert([p], ConvertOptions(start_ns=START)))[0]["RUA"]["t"]) == 2


def test_other_whitespace_gives_the_same_recording(tmp_path):
    """Tabs, runs of spaces and CRLF line ends take the full-parse path and give the same values."""
    p = tmp_path / "ws.dat"
    p.write_bytes(FIXTURE.read_text().replace(" ", " \t  ").replace("\n", "\r\n").encode())
    ref, ref_ev = _collect(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)))
    got, ev = _collect(CONV.convert([p], ConvertOptions(start_ns=START)))
    for s in ref:
        for k in ref[s]:
            np.testing.assert_array_equal(got[s][k], ref[s][k])
    assert _intervals(ev, "labels.Locomotion") == _intervals(ref_ev, "labels.Locomotion")


def test_registry_detects_the_format():
    from converters import registry

    assert registry.detect(FIXTURE).name == "opportunity"


def test_time_going_back_names_the_line(tmp_path):
    p = tmp_path / "bad.dat"
    p.write_text(_row({}, 0) + _row({}, 33) + _row({}, 33))
    with pytest.raises(InputFormatError, match=r"line 3, column 1: time 33 ms does not increase"):
        _blocks_of(p)


def test_column_names_of_another_layout_are_refused(tmp_path):
    p = tmp_path / "run.dat"
    p.write_text(_row({}, 0))
    (tmp_path / "column_names.txt").write_text("Column: 1 MILLISEC\nColumn: 38 InertialMeasurementUnit RUA accX\n")
    with pytest.raises(InputFormatError, match=r"column_names\.txt, line 2: column 38 is"):
        CONV.convert([p], ConvertOptions(start_ns=START))


def test_one_run_per_archive_and_empty_file(tmp_path):
    with pytest.raises(UserError, match="one .dat file"):
        CONV.convert([FIXTURE, FIXTURE], ConvertOptions())
    p = tmp_path / "empty.dat"
    p.write_text("\n")
    with pytest.raises(InputFormatError, match="no data rows"):
        CONV.convert([p], ConvertOptions())


# -- through the archive and the CLI --------------------------------------------------------------------------

def test_archive_round_trip(tmp_path):
    from toolkit.archive.reader import Archive

    out = write_archive(CONV.convert([FIXTURE], ConvertOptions(start_ns=START)), tmp_path / "opp.mcap")
    with Archive(out) as a:
        assert [s.name for s in a.sensors] == list(opp.IMUS)
        lla = a.read_imu("LLA")
        assert lla.t_ns.size == GEN.N_ROWS and np.isnan(lla.acc[:30]).all() and np.isfinite(lla.acc[30:]).all()
        assert a.sensor("LLA").extra["first_complete_ns"] == START + 1_000_000_000
        tracks = {c.source for c in a.channels() if c.kind == "events"}
        assert {"missing", "labels.Locomotion", "labels.ML_Both_Arms"} <= tracks
        walk = [lab for e in a.iter_events("labels.Locomotion") for lab in e.label]
        assert walk == ["Stand", "Walk", "Sit"]


def test_cli_convert_and_broken_input(tmp_path):
    from typer.testing import CliRunner

    from toolkit.archive.reader import Archive
    from toolkit.cli.main import app

    out = tmp_path / "o.mcap"
    r = CliRunner().invoke(app, ["convert", str(FIXTURE), "-o", str(out), "--start", "2010-10-25T09:46:40Z",
                                 "--quiet"])
    assert r.exit_code == 0, r.output
    # one shared timeline; the late, early and dropping sensors exactly as recorded
    expect_t = START + GEN.times_ms().astype(np.int64) * 1_000_000
    with Archive(out) as a:
        for imu in opp.IMUS:
            b = a.read_imu(imu)
            assert b.t_ns.tolist() == expect_t.tolist()
            lost = np.zeros(GEN.N_ROWS, bool)
            if imu in GEN.LOST:
                lost[GEN.LOST[imu]] = True
            assert np.array_equal(np.isnan(b.acc).any(axis=1), lost)
    bad = tmp_path / "bad.dat"
    bad.write_text(_row({}, 0) + " ".join(["1"] * 250).replace("1", "z", 1) + "\n")
    r = CliRunner().invoke(app, ["convert", str(bad), "-o", str(tmp_path / "b.mcap"), "--format", "opportunity"])
    assert r.exit_code == 2
    assert "line 2" in r.output and "not a number" in r.output
