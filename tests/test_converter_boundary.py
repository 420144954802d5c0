"""The converters' shared boundary (converters/boundary.py) and the input classes of issue 14 it fixes at the root.

Generated cases (hypothesis) over file content and option values: rates and times outside what gyrofree can
hold are refused with the accepted range and the file's line; rows whose time does not increase are dropped
with counts by every converter, and most of a file dropped is refused; mappings that reuse a column are
refused; text in UTF-16/UTF-32 is named by its encoding; an MT Manager binary log gets the export hint; a
damaged HDF5 file is called damaged.  Expected values are written out here by hand or computed a second way.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers.converted import mapping_toml
from helpers.counter_oracles import increasing_by_loop
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from converters import boundary, registry
from converters.generic_csv import GenericCsvConverter, read_mapping
from converters.registry import ConvertOptions
from converters.xsens_mt_header import read_header
from toolkit.conventions import EARLIEST_NS
from toolkit.errors import InputError, InputFormatError, UserError
from toolkit.model import ImuBlock, OrientationBlock, SensorInfo

DATA = Path(__file__).parent / "data"
MT = DATA / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
APDM = DATA / "apdm" / "imuData01.csv"
BROAD = DATA / "broad" / "02_undisturbed_slow_rotation_B.hdf5"
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _drain(rec):
    return [b for b in rec.blocks]


# -- rates -------------------------------------------------------------------------------------------------

RATE_TEXT = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                      st.sampled_from(["1e309", "-100", "1e-9", "0", "100000.5", ".5", "100.", "-0", "1e5"]))


@SETTINGS
@given(RATE_TEXT)
def test_update_rate_is_read_exactly_or_refused_with_the_range(tmp_path, text):
    p = tmp_path / "R_00B421AF.txt"
    p.write_text(f"// Start Time: Unknown\n// Update Rate: {text}Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n"
                 "1\t0\t0\t9.8\n")
    h = read_header(p)
    value = float(text)
    if 1e-3 <= value <= 1e5:
        assert h.update_rate_hz == value
    else:
        with pytest.raises(InputFormatError, match=r"line 2.*from 0\.001 up to 100,000 Hz"):
            h.update_rate_hz  # noqa: B018


@SETTINGS
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_check_rate_accepts_exactly_the_documented_range(rate):
    if np.isfinite(rate) and 1e-3 <= rate <= 1e5:
        assert boundary.check_rate(rate, "f") == rate
    else:
        with pytest.raises(InputFormatError, match="from 0.001 up to 100,000 Hz"):
            boundary.check_rate(rate, "f")


# -- time values -------------------------------------------------------------------------------------------


BAD_TIMES = [np.inf, -np.inf, np.nan, 1e300, 1e19, -1e19]


@SETTINGS
@given(st.lists(st.one_of(st.floats(0, 1e6), st.sampled_from(BAD_TIMES)), min_size=1, max_size=20),
       st.sampled_from([1.0, 1e3, 1e6, 1e9]), st.integers(EARLIEST_NS, EARLIEST_NS + 10**18))
def test_time_values_become_exact_ns_or_are_refused_with_their_line(values, factor, offset):
    v = np.array(values)
    bad = [i for i, x in enumerate(values) if not (np.isfinite(x) and abs(x) <= 1e6)]
    if not bad:
        got = boundary.time_to_ns(v, factor, "f.csv", lambda i: 5 + i, "t", offset)
        # by hand: whole and fractional parts apart, so no float rounding of the large offset
        want = [int(np.floor(x)) * int(factor) + int(np.rint((x - np.floor(x)) * factor)) + offset for x in values]
        assert got.tolist() == want
        return
    with pytest.raises(InputFormatError) as e:
        boundary.time_to_ns(v, factor, "f.csv", lambda i: 5 + i, "t", offset)
    assert f"f.csv, line {5 + bad[0]}, column t" in str(e.value)
    assert "2000-01-01T00:00:00Z to 2262-04-11" in str(e.value)


GENERIC_MAP = mapping_toml({"column": "t", "unit": "s", "origin": "relative", "start": "2024-01-01T00:00:00Z"},
                           {"name": "wrist", "acc": ["ax", "ay", "az"], "acc_unit": "m/s^2"})


def _generic(tmp_path: Path, times: list[str], mapping: str = GENERIC_MAP) -> tuple[Path, Path]:
    data = tmp_path / "rec.csv"
    data.write_text("t,ax,ay,az\n" + "".join(f"{t},0,0,9.81\n" for t in times))
    m = tmp_path / "m.toml"
    m.write_text(mapping)
    return data, m


@pytest.mark.parametrize("bad", ["1e15", "1e300", "inf", "-inf", "1e309", "-1e15"])
def test_generic_time_column_outside_int64_ns_is_refused_with_file_and_line(tmp_path, bad):
    data, m = _generic(tmp_path, ["0", "0.01", bad, "0.03"])
    with pytest.raises(InputFormatError) as e:
        _drain(GenericCsvConverter().convert([data], ConvertOptions(mapping=m)))
    assert f"{data}, line 4" in str(e.value) and "2262-04-11" in str(e.value)


def test_generic_bad_time_after_blank_lines_names_its_own_line(tmp_path):
    # pyarrow skips blank lines without counting them: the line is counted again from the file
    data, m = _generic(tmp_path, [])
    data.write_text("t,ax,ay,az\n0,0,0,9.81\n\n0.01,0,0,9.81\n\n\n1e300,0,0,9.81\n0.03,0,0,9.81\n")
    with pytest.raises(InputFormatError) as e:
        _drain(GenericCsvConverter().convert([data], ConvertOptions(mapping=m)))
    assert e.value.line == 7 and e.value.column == "t", str(e.value)


# -- rows whose time does not increase ----------------------------------------------------------------------


@SETTINGS
@given(st.permutations(list(range(40))))
def test_generic_csv_drops_non_increasing_rows_with_counts_or_refuses(tmp_path, order):
    times = [f"{i / 100:.2f}" for i in order]
    data, m = _generic(tmp_path, times)
    keep = increasing_by_loop(np.array(order))
    n_drop = int(np.count_nonzero(~keep))
    rec = GenericCsvConverter().convert([data], ConvertOptions(mapping=m))
    if n_drop > 40 - n_drop:
        with pytest.raises(InputFormatError, match=rf"{n_drop} of 40 rows of sensor wrist do not come later"):
            _drain(rec)
        return
    blocks = _drain(rec)
    t = np.concatenate([b.t_ns for b in blocks if isinstance(b, ImuBlock)])
    want = np.array(order)[keep] * 10_000_000 + 1_704_067_200_000_000_000
    np.testing.assert_array_equal(t, want)
    assert rec.sensors[0].extra["dropped_non_increasing_time_rows"] == n_drop
    if n_drop:
        assert any(f"{n_drop} of 40 rows of sensor wrist dropped" in w for w in rec.info.warnings)


def test_a_reversed_apdm_file_is_refused_not_kept_as_one_row(tmp_path):
    lines = APDM.read_text().splitlines(keepends=True)
    p = tmp_path / "reversed.csv"
    p.write_text("".join(lines[:4] + lines[4:][::-1]))
    rec = registry.get("apdm").convert([p], ConvertOptions())
    with pytest.raises(InputFormatError, match=rf"{p}: \d+ of {len(lines) - 4} rows of sensor .* do not come later"):
        _drain(rec)


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(["imu", "q"]), st.lists(st.integers(0, 30), min_size=0, max_size=8)),
                max_size=8))
def test_guard_equals_a_plain_loop_per_stream(chunks):
    blocks = []
    for kind, ts in chunks:
        t = np.array(ts, dtype=np.int64)
        blocks.append(ImuBlock("s", t, acc=np.zeros((t.size, 3))) if kind == "imu" else
                      OrientationBlock("s", "reference", t, np.tile([1.0, 0, 0, 0], (t.size, 1))))
    sensors = [SensorInfo("s")]
    warnings: list[str] = []
    try:
        out = list(boundary.guarded(blocks, sensors, warnings, {"s": "f.txt"}))
    except InputFormatError as e:
        assert "f.txt" in str(e) and "do not come later" in str(e)
        return
    for kind in ("imu", "q"):
        raw = np.array([t for k, ts in chunks if k == kind for t in ts], dtype=np.int64)
        got = [b.t_ns for b in out if isinstance(b, ImuBlock if kind == "imu" else OrientationBlock)]
        got = np.concatenate(got) if got else np.zeros(0, np.int64)
        np.testing.assert_array_equal(got, raw[increasing_by_loop(raw)])


# -- mappings ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sensor, reused", [
    ('acc = ["ax", "ax", "ax"]\nacc_unit = "g"', "'ax' is already mapped as [[sensor]] #1 acc"),
    ('acc = ["ax", "ay", "az"]\nacc_unit = "g"\ngyr = ["ax", "ay", "az"]\ngyr_unit = "rad/s"', "[[sensor]] #1 gyr"),
    ('acc = ["t", "ay", "az"]\nacc_unit = "g"', "'t' is already mapped as [time] column"),
    ('acc = [1, 2, 3]\nacc_unit = "g"\nmag = [3, 4, 5]\nmag_unit = "uT"', "column 3 is already mapped"),
])
def test_mapping_that_feeds_one_column_into_two_quantities_is_refused(tmp_path, sensor, reused):
    m = tmp_path / "m.toml"
    m.write_text(f'[time]\ncolumn = "t"\nunit = "s"\n\n[[sensor]]\n{sensor}\n')
    with pytest.raises(InputFormatError, match="expected each column to be mapped once") as e:
        read_mapping(m)
    assert reused in str(e.value) and str(m) in str(e.value)


# -- encodings, binary logs, HDF5 ----------------------------------------------------------------------------


@SETTINGS
@given(st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), min_size=2, max_size=200),
       st.sampled_from([("utf-16-le", "UTF-16 LE"), ("utf-16-be", "UTF-16 BE"), ("utf-32-le", "UTF-32 LE"),
                        ("utf-32-be", "UTF-32 BE")]), st.booleans())
def test_wide_text_is_named_by_its_encoding_with_or_without_a_bom(tmp_path, text, enc, bom):
    codec, name = enc
    p = tmp_path / "x_00B421AF.txt"
    raw = text.encode(codec)
    if bom:
        raw = "\ufeff".encode(codec) + raw
    p.write_bytes(raw)
    with pytest.raises(UserError, match=f"is {name} text") as e:
        registry.read_head(p)
    assert f"iconv -f {name.split()[0]}" in str(e.value)


def test_a_missing_file_or_a_folder_is_an_input_error_naming_it(tmp_path):
    with pytest.raises(InputError, match=f"^{tmp_path / 'gone.txt'}: no such file$"):
        registry.read_head(tmp_path / "gone.txt")
    with pytest.raises(InputError, match=f"^{tmp_path}: is a folder; give the files"):
        registry.read_head(tmp_path)


def test_plain_utf8_is_not_taken_for_wide_text(tmp_path):
    p = tmp_path / "a.txt"
    p.write_bytes(MT.read_bytes()[:4096])
    assert registry.read_head(p)


@pytest.mark.parametrize("name, content", [("log.mtb", b"\xfa\xff\x0d\x00" + bytes(range(200))),
                                           ("log.bin", b"\xfa\xff\x36\x10" + bytes(300))])
def test_an_mt_manager_binary_log_gets_the_text_export_hint(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(UserError, match=r"MT Manager binary log \(\.mtb\).*File > Export"):
        registry.detect(p)


def test_a_truncated_hdf5_is_called_damaged_not_unknown(tmp_path):
    p = tmp_path / "cut.hdf5"
    p.write_bytes(BROAD.read_bytes()[: BROAD.stat().st_size // 3])
    with pytest.raises(InputFormatError, match=f"{p}: an HDF5 file that cannot be opened: truncated or damaged"):
        registry.detect(p)


def test_a_corrupt_compressed_chunk_is_called_damaged_with_the_dataset(tmp_path):
    import h5py

    p = tmp_path / "gz.hdf5"
    shutil.copy(BROAD, p)
    with h5py.File(BROAD, "r") as f, h5py.File(p, "w") as g:
        for k in f:
            g.create_dataset(k, data=f[k][()], compression="gzip", chunks=True)
        g.attrs.update(dict(f.attrs))
    with h5py.File(p, "r") as g:
        off = g["imu_acc"].id.get_chunk_info(0).byte_offset
    raw = bytearray(p.read_bytes())
    raw[off + 8: off + 200] = bytes(192)  # zero the middle of the first compressed chunk of imu_acc
    p.write_bytes(bytes(raw))
    rec = registry.get("broad").convert([p], ConvertOptions())
    with pytest.raises(InputFormatError, match=f"{p}: dataset imu_acc rows 0-.* cannot be read: the file is damaged"):
        _drain(rec)


def test_an_hdf5_declaring_more_rows_than_it_stores_is_refused_in_bounded_memory(tmp_path):
    import h5py

    p = tmp_path / "huge.hdf5"
    with h5py.File(BROAD, "r") as f, h5py.File(p, "w") as g:
        g.attrs.update(dict(f.attrs))
        n = f["imu_acc"].shape[0]
        for k in f:
            shape = (300_000_000, *f[k].shape[1:])  # 300 M rows declared, only the real ones written
            d = g.create_dataset(k, shape=shape, dtype=f[k].dtype, chunks=(65_536, *f[k].shape[1:]))
            d[:n] = f[k][()]
    assert p.stat().st_size < 20e6
    with pytest.raises(InputFormatError, match=r"declares 300,000,000 rows but the file stores 1 of its 4,578 chunks"):
        registry.get("broad").convert([p], ConvertOptions())


# -- placement and frame policy, the same for every format ------------------------------------------------------


@pytest.mark.parametrize("fmt, path", [("apdm", APDM), ("broad", BROAD),
                                       ("xsens-mt", MT)])
def test_global_frame_is_checked_once_for_every_converter(fmt, path):
    with pytest.raises(UserError, match="^global_frame 'XYZ': expected one of ENU, NWU, NED"):
        _drain(registry.get(fmt).convert([path], ConvertOptions(global_frame="XYZ", start_ns=EARLIEST_NS)))


@pytest.mark.parametrize("fmt, path, sensor", [("apdm", APDM, None), ("broad", BROAD, "imu"), ("xsens-mt", MT, None)])
def test_a_placement_file_places_sensors_of_every_format(tmp_path, fmt, path, sensor):
    conv = registry.get(fmt)
    name = sensor or conv.convert([path], ConvertOptions(start_ns=EARLIEST_NS)).sensors[0].name
    toml = tmp_path / "p.toml"
    toml.write_text(f'[placement]\n{name} = "tibia_r"\n')
    rec = conv.convert([path], ConvertOptions(start_ns=EARLIEST_NS, placement=toml))
    s = next(s for s in rec.sensors if s.name == name)
    assert s.placement == "tibia_r" and s.extra["placement_source"] == "p.toml"


# -- a number in a header replaced by something else: a result, or an error naming the file ------------------

HEADER_SEEDS = [MT, DATA / "xsens-mtmanager" / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt",
                DATA / "xsens-dot" / "Pelvis_20210820_202113_836.csv", APDM,
                DATA / "apdm" / "synthetic" / "format7.csv",
                DATA / "mvnx" / "walk_v4.mvnx", DATA / "mvnx" / "walk_v3.mvnx",
                DATA / "opportunity" / "S0-synthetic.dat"]
NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("seed", HEADER_SEEDS, ids=lambda p: p.name)
@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), token=st.sampled_from(["fast", "1e309", "-100", "inf", "nan", "1e300", "9" * 20, "-1", "0"]))
def test_a_header_number_replaced_converts_or_names_the_file(tmp_path, seed, data, token):
    lines = seed.read_bytes().split(b"\n")[:400]
    head = 40 if seed.suffix == ".mvnx" else 8
    spots = [(i, m.start(), m.end()) for i in range(min(head, len(lines))) for m in NUMBER.finditer(lines[i])]
    i, a, b = data.draw(st.sampled_from(spots))
    lines[i] = lines[i][:a] + token.encode() + lines[i][b:]
    p = tmp_path / seed.name
    p.write_bytes(b"\n".join(lines) + b"\n")
    try:
        rec = registry.detect(p).convert([p], ConvertOptions())
        _drain(rec)
    except UserError as e:
        assert str(p) in str(e) or p.name in str(e)


@SETTINGS
@given(st.sampled_from(["PacketCounter", "SampleTimeFine", "UTC_Year"]),
       st.one_of(st.integers(0, 2**70), st.sampled_from(["1e15", "1e300", "inf", "-5", "2300", "2262", "1e309"])))
def test_xsens_time_columns_outside_what_they_can_hold_are_refused_with_the_line(tmp_path, column, value):
    cols = ["PacketCounter", "SampleTimeFine", "UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour",
            "UTC_Minute", "UTC_Second", "UTC_Valid", "Acc_X", "Acc_Y", "Acc_Z"]
    rows = [[str(i), str(1000 + 100 * i), "0", "2024", "1", "2", "3", "4", str(5 + i // 100), "7", "0", "0", "9.8"]
            for i in range(20)]
    rows[7][cols.index(column)] = str(value)
    p = tmp_path / "T_00B421AF.txt"
    p.write_text("// Update Rate: 100.0Hz\n" + "\t".join(cols) + "\n" + "".join("\t".join(r) + "\n" for r in rows))
    try:
        rec = registry.get("xsens-mt").convert([p], ConvertOptions())
        t = np.concatenate([b.t_ns for b in _drain(rec) if isinstance(b, ImuBlock)])
    except UserError as e:
        assert str(p) in str(e) or p.name in str(e)
        return
    assert EARLIEST_NS <= t.min() and t.max() < 2**63 - 1 and np.all(np.diff(t) > 0)
    assert rec.info.start_ns == t[0] and t[0] < 2**63 // 2  # a start in 2024 (UTC) or the fallback, never wrapped
