"""Generic CSV/TSV converter with a TOML mapping.

Fixtures are re-exports of real recordings (VQF's test recording, OpenSim's APDM export; see
tests/data/NOTICE), so expected values come from the original arrays and from the APDM converter; unit
factors are typed here by hand (1 g = 9.80665 m/s², 1 gauss = 100 µT, 1° = π/180 rad), orientations are
checked with scipy, and a hypothesis test writes random files in random dialects and units.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from helpers.converted import collect
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from converters.apdm import ApdmConverter
from converters.generic_csv import GenericCsvConverter, read_mapping
from converters.registry import ConvertOptions, detect
from toolkit.archive.reader import Archive
from toolkit.cli.main import app
from toolkit.conventions import EARLIEST_NS, quat_canonical
from toolkit.errors import InputFormatError, UserError

DATA = Path(__file__).parent / "data"
VQF_CSV = DATA / "generic" / "vqf_semicolon_decimal_comma.csv"
TSV = DATA / "generic" / "apdm_two_sensors.tsv"
TSV_MAP = DATA / "generic" / "apdm_two_sensors.toml"
CONV = GenericCsvConverter()
G = 9.80665


def _write_map(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_worked_example_1_semicolons_decimal_commas_against_the_original_arrays():
    assert detect(VQF_CSV).name == "generic-csv"  # by the mapping that sits beside it
    rec = CONV.convert([VQF_CSV], ConvertOptions())
    got = collect(rec)["wrist"]
    d = np.load(DATA / "vqf" / "imu_data.npz")
    n = 571
    np.testing.assert_allclose(got["acc"], d["acc"][:n], atol=1e-5)  # printed in g with 6 decimals
    np.testing.assert_allclose(got["gyr"], d["gyr"][:n], atol=1e-6)  # printed in °/s with 4 decimals
    m = d["mag"][:n].astype(np.float64)
    np.testing.assert_allclose(got["mag"], m / np.median(np.linalg.norm(m, axis=1)), atol=1e-4)
    start = dt.datetime(2024, 1, 31, 7, 0, tzinfo=dt.UTC).timestamp()
    assert got["t"][0] == int(start) * 10**9 and got["t"][1] - got["t"][0] == 3_500_000  # "3,500" ms
    assert rec.sensors[0].nominal_rate_hz == pytest.approx(float(d["sampling_rate"]), rel=1e-4)
    assert rec.sensors[0].placement == "forearm_l"
    assert rec.info.clock_source.startswith("mapping")


def test_worked_example_2_two_sensors_tsv_matches_the_apdm_converter():
    rec = CONV.convert([TSV], ConvertOptions(mapping=TSV_MAP))
    got = collect(rec)
    ref = collect(ApdmConverter().convert([DATA / "apdm" / "imuData01.csv"], ConvertOptions()))
    n = 256
    us = np.loadtxt(TSV, skiprows=1, usecols=0, dtype=np.int64)
    for s in ("Upper", "Lower"):
        np.testing.assert_array_equal(got[s]["t"], us * 1000)  # epoch µs, exact
        np.testing.assert_allclose(got[s]["acc"], ref[s]["acc"][:n], rtol=1e-8, atol=1e-7)
        np.testing.assert_allclose(got[s]["gyr"], ref[s]["gyr"][:n], rtol=1e-8, atol=1e-9)
        # Both references are NWU -> ENU; the Upper one was written x,y,z,w and global -> sensor.
        np.testing.assert_allclose(quat_canonical(got[s]["q"]), quat_canonical(ref[s]["q"][:n]), atol=1e-8)
    raw_ut = np.loadtxt(TSV, skiprows=1, usecols=(7, 8, 9)) * 100.0  # gauss -> µT by hand
    np.testing.assert_allclose(got["Upper"]["mag"], raw_ut / np.median(np.linalg.norm(raw_ut, axis=1)), rtol=1e-9)
    np.testing.assert_array_equal(got["Lower"]["mag"], np.loadtxt(TSV, skiprows=1, usecols=(20, 21, 22)))  # a.u.
    assert rec.sensor("Upper").nominal_rate_hz == pytest.approx(128.0, rel=1e-6)
    assert rec.info.start_ns == 1706688000007458000


def test_decimal_commas_are_never_guessed(tmp_path):
    text = VQF_CSV.with_name(VQF_CSV.name + ".toml").read_text(encoding="utf-8").replace('decimal = ","\n', "")
    mp = _write_map(tmp_path, text)
    with pytest.raises(InputFormatError, match="decimal comma") as e:
        CONV.convert([VQF_CSV], ConvertOptions(mapping=mp))
    assert e.value.line == 4 and "does not say" in str(e.value)
    mp2 = _write_map(tmp_path, text.replace('delimiter = ";"', 'delimiter = ";"\ndecimal = "."'), "m2.toml")
    with pytest.raises(InputFormatError, match="says decimal"):
        CONV.convert([VQF_CSV], ConvertOptions(mapping=mp2))
    mp3 = _write_map(tmp_path, text.replace('delimiter = ";"', 'delimiter = ","\ndecimal = ","'), "m3.toml")
    with pytest.raises(InputFormatError, match="cannot also be the delimiter"):
        CONV.convert([VQF_CSV], ConvertOptions(mapping=mp3))
    comma = tmp_path / "c.csv"
    comma.write_text("t,ax,ay,az\n0,1,5,2,0,9,8\n", encoding="utf-8")
    mp4 = _write_map(tmp_path, '[time]\nrate_hz = 10\n[[sensor]]\nacc = ["ax","ay","az"]\nacc_unit = "g"\n',
                     "m4.toml")
    with pytest.raises(InputFormatError, match="decimal commas in a comma-separated file"):
        CONV.convert([comma], ConvertOptions(mapping=mp4))


def test_mapping_errors_name_the_key(tmp_path):
    base = TSV_MAP.read_text(encoding="utf-8")
    cases = [
        (base.replace('quat_direction = "global->sensor"\n', ""), "quat_direction: missing"),
        (base.replace('acc_unit = "mg"', 'acc_unit = "furlong/s^2"'), "unknown unit"),
        (base.replace('unit = "us"', 'unit = "fortnight"'), "expected s, ms, us or ns"),
        (base.replace('"up_ax"', '"UP_AX"'), "did you mean 'up_ax'"),
        (base.replace("acc = [14, 15, 16]", "acc = [14, 15, 99]"), "column index 99"),
        (base.replace('origin = "epoch"\n', ""), "looks like a time since 1970"),
        (base + "\n[extra]\nx = 1\n", "unknown table"),
        ("[time\n", "not valid TOML"),
        # braces are there for {file}; any other placeholder passed the check and crashed in the writer
        (base.replace('name = "Lower"', 'name = "{nope}"'), r"name: expected .*\{file\}.*found '\{nope\}'"),
        (base.replace('name = "Lower"', 'name = "a{file"'), "found 'a{file'"),
    ]
    for i, (text, msg) in enumerate(cases):
        mp = _write_map(tmp_path, text, f"bad{i}.toml")
        with pytest.raises(InputFormatError, match=msg) as e:
            list(CONV.convert([TSV], ConvertOptions(mapping=mp)).blocks)
        assert str(mp) in str(e.value)
    with pytest.raises(UserError, match="mapping: needed"):
        CONV.convert([tmp_path / "none.csv"], ConvertOptions())


def test_bad_cell_names_line_and_column(tmp_path):
    lines = TSV.read_text(encoding="utf-8").splitlines()
    cells = lines[100].split("\t")
    cells[5] = "n/a?"
    lines[100] = "\t".join(cells)
    p = tmp_path / "bad.tsv"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError) as e:
        list(CONV.convert([p], ConvertOptions(mapping=TSV_MAP)).blocks)
    assert e.value.line == 101 and e.value.column == "up_gy" and "n/a?" in str(e.value)


def test_fixed_rate_no_header_indices_and_several_files(tmp_path):
    files = []
    for k in range(2):
        p = tmp_path / f"run{k}.csv"
        p.write_text("# logger v1\n" + "".join(f"{i * 0.001 + k},{-i},{9.81}\n" for i in range(7)), encoding="utf-8")
        files.append(p)
    mp = _write_map(tmp_path, '[file]\nskip_rows = 1\nheader = false\n[time]\nrate_hz = 4\n'
                    'start = "2024-02-01T00:00:00Z"\n[[sensor]]\nname = "imu_{file}"\nacc = [1, 0, 2]\n'
                    'acc_unit = "m/s^2"\n')
    rec = CONV.convert(files, ConvertOptions(mapping=mp))
    got = collect(rec)
    assert sorted(got) == ["imu_run0", "imu_run1"]
    t0 = int(dt.datetime(2024, 2, 1, tzinfo=dt.UTC).timestamp()) * 10**9
    np.testing.assert_array_equal(got["imu_run1"]["t"], t0 + np.arange(7) * 250_000_000)  # 4 Hz
    np.testing.assert_allclose(got["imu_run1"]["acc"][3], [-3.0, 1.003, 9.81])
    rec2 = CONV.convert(files[:1], ConvertOptions(mapping=mp, start_ns=None))
    assert rec2.info.start_ns == t0
    dup = _write_map(tmp_path, mp.read_text().replace("imu_{file}", "imu"), "dup.toml")
    with pytest.raises(InputFormatError, match="used twice"):
        CONV.convert(files, ConvertOptions(mapping=dup))


def test_relative_time_without_start_falls_back_and_warns(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("t;gx;gy;gz\n0,5;1;2;3\n1,0;1;2;3\n", encoding="utf-8")
    mp = _write_map(tmp_path, '[file]\ndelimiter = ";"\ndecimal = ","\n[time]\ncolumn = "t"\nunit = "s"\n'
                    '[[sensor]]\ngyr = ["gx", "gy", "gz"]\ngyr_unit = "deg/s"\n')
    rec = CONV.convert([p], ConvertOptions(mapping=mp))
    got = collect(rec)["r"]
    np.testing.assert_array_equal(got["t"], [EARLIEST_NS + 500_000_000, EARLIEST_NS + 1_000_000_000])
    np.testing.assert_allclose(got["gyr"][0], np.array([1, 2, 3]) * np.pi / 180)
    assert rec.info.warnings and rec.info.clock_source.startswith("assumed")


def test_cli_convert_and_unknown_file(tmp_path):
    out = tmp_path / "g.mcap"
    r = CliRunner().invoke(app, ["convert", str(TSV), "--format", "generic-csv", "--mapping", str(TSV_MAP),
                                 "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    a = Archive([out])
    assert {s.name for s in a.sensors} == {"Upper", "Lower"}
    assert a.read_imu("Lower").t_ns.size == 256
    bad = _write_map(tmp_path, TSV_MAP.read_text(encoding="utf-8").replace('name = "Lower"', 'name = "{stem}"'))
    r = CliRunner().invoke(app, ["convert", str(TSV), "--format", "generic-csv", "--mapping", str(bad),
                                 "-o", str(tmp_path / "b.mcap")])
    assert r.exit_code == 2 and "Traceback" not in r.output and "{stem}" in r.output, r.output
    assert not list(tmp_path.glob("b.mcap*"))
    junk = tmp_path / "junk.csv"
    junk.write_text("a,b\n1,2\n", encoding="utf-8")
    r = CliRunner().invoke(app, ["convert", str(junk), "-o", str(tmp_path / "j.mcap")])
    assert r.exit_code == 2


_ACC = {"m/s^2": 1.0, "g": G, "mg": G / 1000}
_GYR = {"rad/s": 1.0, "deg/s": np.pi / 180}
_MAG = {"uT": 1.0, "mT": 1000.0, "gauss": 100.0, "a.u.": None}
_FRAMES = {"ENU": np.eye(3), "NWU": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),
           "NED": np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])}


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 40), seed=st.integers(0, 2**31), delim=st.sampled_from([",", ";", "\t", "|"]),
       comma=st.booleans(), acc_u=st.sampled_from(sorted(_ACC)), gyr_u=st.sampled_from(sorted(_GYR)),
       mag_u=st.sampled_from(sorted(_MAG)), order=st.sampled_from(["wxyz", "xyzw"]),
       direction=st.sampled_from(["sensor->global", "global->sensor"]), frame=st.sampled_from(sorted(_FRAMES)),
       skip=st.integers(0, 3), t_unit=st.sampled_from(["s", "ms", "us", "ns"]))
def test_random_dialects_and_units_property(tmp_path, n, seed, delim, comma, acc_u, gyr_u, mag_u, order, direction,
                                            frame, skip, t_unit):
    decimal = "," if comma and delim != "," else "."
    rng = np.random.default_rng(seed)
    acc, gyr, mag = rng.normal(size=(n, 3)) * 5, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 40 + 1
    rot = Rotation.random(n, random_state=seed)
    q_sg = rot.as_quat()[:, [3, 0, 1, 2]]  # sensor -> source frame, w first
    q_file = q_sg * [1, -1, -1, -1] if direction == "global->sensor" else q_sg
    q_file = q_file[:, [1, 2, 3, 0]] if order == "xyzw" else q_file
    steps = rng.integers(1, 1000, size=n)
    t_val = np.cumsum(steps)  # in the time unit, integers keep the expected values exact
    cols = ["t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "q0", "q1", "q2", "q3"]
    table = np.column_stack([acc / _ACC[acc_u], gyr / _GYR[gyr_u], mag / (_MAG[mag_u] or 1.0), q_file])

    def fmt(v: float) -> str:
        s = repr(float(v))
        return s.replace(".", ",") if decimal == "," else s

    lines = [f"preamble {i}" for i in range(skip)] + [delim.join(cols)]
    lines += [delim.join([str(int(t_val[i]))] + [fmt(x) for x in table[i]]) for i in range(n)]
    p = tmp_path / f"p{seed % 1000}.txt"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    delim_toml = "\\t" if delim == "\t" else delim
    mp = _write_map(tmp_path, f'[file]\ndelimiter = "{delim_toml}"\ndecimal = "{decimal}"\nskip_rows = {skip}\n'
                    f'[time]\ncolumn = "t"\nunit = "{t_unit}"\norigin = "relative"\nstart = "2030-01-01T00:00:00Z"\n'
                    '[[sensor]]\nname = "s"\nacc = ["ax","ay","az"]\n'
                    f'acc_unit = "{acc_u}"\ngyr = ["gx","gy","gz"]\ngyr_unit = "{gyr_u}"\nmag = ["mx","my","mz"]\n'
                    f'mag_unit = "{mag_u}"\nquat = ["q0","q1","q2","q3"]\nquat_order = "{order}"\n'
                    f'quat_direction = "{direction}"\nquat_frame = "{frame}"\n', f"p{seed % 1000}.toml")
    got = collect(CONV.convert([p], ConvertOptions(mapping=mp)))["s"]
    per_unit = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}[t_unit]
    t2030 = int(dt.datetime(2030, 1, 1, tzinfo=dt.UTC).timestamp()) * 10**9
    np.testing.assert_array_equal(got["t"], t2030 + t_val.astype(np.int64) * per_unit)
    np.testing.assert_allclose(got["acc"], acc, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["gyr"], gyr, rtol=1e-12, atol=1e-12)
    if _MAG[mag_u] is None:
        np.testing.assert_allclose(got["mag"], mag, rtol=1e-12)
    else:
        np.testing.assert_allclose(got["mag"], mag / np.median(np.linalg.norm(mag, axis=1)), rtol=1e-12)
    r_enu = Rotation.from_matrix(_FRAMES[frame]) * rot
    np.testing.assert_allclose(quat_canonical(got["q"]), quat_canonical(r_enu.as_quat()[:, [3, 0, 1, 2]]),
                               atol=1e-9)


def test_read_mapping_defaults():
    m = read_mapping(TSV_MAP)
    assert (m.delimiter, m.decimal, m.skip_rows, m.header, m.time_unit, m.origin) == ("\t", ".", 0, True, "us", "epoch")
    assert [s.name for s in m.sensors] == ["Upper", "Lower"]
    assert m.sensors[1].acc_factor == pytest.approx(G / 1000)


def test_only_mapped_columns_are_checked_for_decimal_commas(tmp_path):
    p = tmp_path / "n.csv"
    p.write_text("t;note;ax;ay;az\n0;3,5;0.1;0.2;9.8\n1;4,5;0.1;0.2;9.8\n", encoding="utf-8")
    mp = _write_map(tmp_path, '[file]\ndelimiter = ";"\n[time]\ncolumn = "t"\nunit = "s"\n'
                    'start = "2024-01-01T00:00:00Z"\n[[sensor]]\nacc = ["ax","ay","az"]\nacc_unit = "m/s^2"\n')
    got = collect(CONV.convert([p], ConvertOptions(mapping=mp)))["n"]
    np.testing.assert_array_equal(got["acc"][1], [0.1, 0.2, 9.8])
    mp2 = _write_map(tmp_path, mp.read_text().replace('acc = ["ax","ay","az"]', 'acc = ["note","ay","az"]'), "m2.toml")
    with pytest.raises(InputFormatError, match="'3,5' looks like a number with a decimal comma") as e:
        CONV.convert([p], ConvertOptions(mapping=mp2))
    assert e.value.line == 2


def test_small_read_blocks_long_preamble_and_error_lines(tmp_path, monkeypatch):
    from converters import csv_stream

    monkeypatch.setattr(csv_stream, "READ_BLOCK_BYTES", 4096)
    lines = TSV.read_text(encoding="utf-8").splitlines()
    preamble = [f"# comment line {i} " + "x" * 200 for i in range(40)]  # 8 kB of header, longer than a block
    p = tmp_path / "long.tsv"
    p.write_text("\n".join(preamble + lines) + "\n", encoding="utf-8")
    mp = _write_map(tmp_path, TSV_MAP.read_text(encoding="utf-8").replace('delimiter = "\\t"',
                                                                          'delimiter = "\\t"\nskip_rows = 40'))
    got = collect(CONV.convert([p], ConvertOptions(mapping=mp)))
    ref = collect(CONV.convert([TSV], ConvertOptions(mapping=TSV_MAP)))
    for s in ("Upper", "Lower"):
        np.testing.assert_array_equal(got[s]["t"], ref[s]["t"])
        np.testing.assert_array_equal(got[s]["acc"], ref[s]["acc"])
    cells = lines[200].split("\t")
    cells[16] = "1.2.3"
    lines[200] = "\t".join(cells)
    p.write_text("\n".join(preamble + lines) + "\n", encoding="utf-8")
    with pytest.raises(InputFormatError) as e:
        list(CONV.convert([p], ConvertOptions(mapping=mp)).blocks)
    assert e.value.line == 40 + 201 and e.value.column == "lo_az"


def test_rate_from_steps_by_hand():
    from converters.csv_stream import rate_from_steps

    assert rate_from_steps(np.array([7812.0, 7813.0, 7813.0, 7812.0, 15625.0]), 1e6) == pytest.approx(128.0)
    assert rate_from_steps(np.array([1.0, 1000.0]), 1000.0) == pytest.approx(1000.0 / 500.5)  # no regular step
    assert rate_from_steps(np.array([0.0, -1.0, np.nan]), 1.0) is None
