"""Fuzzing: mutated real fixtures through ``gyrofree convert`` and mutated archives through the readers.

Each mutation (flipped or inserted bytes, deleted or repeated lines, a field replaced by a hostile token,
a cut) must end in one of two ways: exit 0 with a readable archive whose sample times increase, or exit
2 with one ``error:`` paragraph and nothing left behind.  Anything else (a traceback, exit 1, a partial
file) is a defect.  The number of examples is bounded and derandomised, so a run is repeatable.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.archive.verify import scan, verify_archive
from toolkit.archive.writer import incomplete_path
from toolkit.cli.main import app

DATA = Path(__file__).parent / "data"
# An exception Python can only print (e.g. raised inside a pyarrow callback) is a defect too.
pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
# No shrinking (each example runs the whole CLI): a failure prints the mutation as generated.
NO_SHRINK = [Phase.explicit, Phase.generate]
FUZZ = settings(max_examples=30, deadline=None, derandomize=True, database=None, phases=NO_SHRINK,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

TOKENS = ["", "NaN", "nan", "inf", "-inf", "1e309", "-1e309", "abc", "0x1F", "١٢٣", "\x00", "9" * 40, "-0", ",",
          "\t", ";", " ", "1,5", "+", "e", "--", "\u00a0", "\ufeff", "65535", "-1", "4294967296"]


def _head(path: Path, lines: int) -> bytes:
    data = path.read_bytes()
    parts = data.split(b"\n")
    return b"\n".join(parts[:lines]) + (b"\n" if len(parts) > lines else b"")


# name -> (file name to write, seed bytes, extra CLI arguments, side files)
SEEDS = {
    "xsens-mt": ("MT_012005D6_031-000_00B421AF.txt", lambda: (DATA / "bad" / "clean_00B421AF.txt").read_bytes(), []),
    "xsens-mt-2022": ("MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt",
                      lambda: (DATA / "xsens-mtmanager" / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt").read_bytes(),
                      []),
    "xsens-dot": ("Pelvis_20210820_202113_836.csv",
                  lambda: _head(DATA / "xsens-dot" / "Pelvis_20210820_202113_836.csv", 60), []),
    "apdm": ("imuData01.csv", lambda: _head(DATA / "apdm" / "imuData01.csv", 40), []),
    "opportunity": ("S0-synthetic.dat", lambda: _head(DATA / "opportunity" / "S0-synthetic.dat", 40), []),
    "mvnx": ("walk_v4.mvnx", lambda: (DATA / "mvnx" / "walk_v4.mvnx").read_bytes(), []),
    "generic-csv": ("vqf.csv", lambda: _head(DATA / "generic" / "vqf_semicolon_decimal_comma.csv", 60),
                    ["--format", "generic-csv", "--mapping",
                     str(DATA / "generic" / "vqf_semicolon_decimal_comma.csv.toml")]),
}


@st.composite
def mutations(draw) -> list[tuple]:
    ops = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["flip", "insert", "delete-line", "repeat-line", "field", "cut", "swap-lines"]))
        ops.append((kind, draw(st.floats(0, 1)), draw(st.floats(0, 1)), draw(st.binary(min_size=1, max_size=8)),
                    draw(st.sampled_from(TOKENS))))
    return ops


def mutate(data: bytes, ops: list[tuple]) -> bytes:
    for kind, u, v, blob, token in ops:
        if not data:
            return blob if kind == "insert" else data
        pos = min(int(u * len(data)), len(data) - 1)
        lines = data.split(b"\n")
        li = min(int(u * len(lines)), len(lines) - 1)
        if kind == "flip":
            data = data[:pos] + bytes([data[pos] ^ (blob[0] or 1)]) + data[pos + 1 :]
        elif kind == "insert":
            data = data[:pos] + blob + data[pos:]
        elif kind == "cut":
            data = data[:pos]
        elif kind == "delete-line":
            data = b"\n".join(lines[:li] + lines[li + 1 :])
        elif kind == "repeat-line":
            data = b"\n".join(lines[: li + 1] + [lines[li]] + lines[li + 1 :])
        elif kind == "swap-lines":
            lj = min(int(v * len(lines)), len(lines) - 1)
            lines[li], lines[lj] = lines[lj], lines[li]
            data = b"\n".join(lines)
        elif kind == "field":
            line = lines[li]
            sep = next((s for s in (b"\t", b";", b",", b" ") if s in line), b"\t")
            fields = line.split(sep)
            fi = min(int(v * len(fields)), len(fields) - 1)
            fields[fi] = token.encode("utf-8")
            lines[li] = sep.join(fields)
            data = b"\n".join(lines)
    return data


def check_outcome(r, out: Path) -> None:
    assert r.exception is None or isinstance(r.exception, SystemExit), (
        f"unhandled {type(r.exception).__name__}: {r.exception}\n{r.output}")
    assert r.exit_code in (0, 2), r.output
    assert "Traceback" not in r.output
    assert not incomplete_path(out).exists()
    if r.exit_code == 2:
        assert not out.exists()
        assert any(ln.startswith("error:") for ln in r.output.splitlines()), r.output
        return
    assert out.exists()
    with Archive(out) as a:
        for s in a.sensor_names:
            imu = a.read_imu(s)
            assert np.all(np.diff(imu.t_ns) > 0)


def _fuzz_convert(fmt: str, ops: list[tuple]) -> None:
    name, seed, extra = SEEDS[fmt]
    data = mutate(seed(), ops)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / name
        src.write_bytes(data)
        out = Path(d) / "out.mcap"
        r = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), "--start", "2024-01-31T08:00:00Z", *extra])
        check_outcome(r, out)


@pytest.mark.parametrize("fmt", sorted(SEEDS))
def test_seed_fixtures_convert(fmt):
    """The unmutated seeds convert (so the fuzzing starts from valid input)."""
    _fuzz_convert(fmt, [])


@pytest.mark.slow
@pytest.mark.parametrize("fmt", sorted(SEEDS))
@FUZZ
@given(ops=mutations())
def test_mutated_recordings_never_crash_the_converter(fmt, ops):
    _fuzz_convert(fmt, ops)


@pytest.mark.slow
@settings(max_examples=15, deadline=None, derandomize=True, database=None, phases=NO_SHRINK,
          suppress_health_check=[HealthCheck.too_slow])
@given(pos=st.floats(0.0, 1.0), blob=st.binary(min_size=1, max_size=16), cut=st.booleans())
def test_mutated_hdf5_never_crashes_the_broad_converter(pos, blob, cut):
    data = (DATA / "broad" / "02_undisturbed_slow_rotation_B.hdf5").read_bytes()
    p = int(pos * (len(data) - 1))
    data = data[:p] if cut else data[:p] + blob + data[p + len(blob) :]
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "02_undisturbed_slow_rotation_B.hdf5"
        src.write_bytes(data)
        out = Path(d) / "out.mcap"
        r = CliRunner().invoke(app, ["convert", str(src), "-o", str(out)])
        check_outcome(r, out)


@pytest.fixture(scope="module")
def small_archive(tmp_path_factory) -> bytes:
    d = tmp_path_factory.mktemp("arch")
    r = CliRunner().invoke(app, ["convert", str(DATA / "bad" / "clean_00B421AF.txt"), "-o", str(d / "a.mcap"),
                                 "--start", "2024-01-31T08:00:00Z", "--attach-source"])
    assert r.exit_code == 0, r.output
    return (d / "a.mcap").read_bytes()


@pytest.mark.slow
@settings(max_examples=60, deadline=None, derandomize=True, database=None, phases=NO_SHRINK,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(ops=st.lists(st.tuples(st.floats(0, 1), st.binary(min_size=1, max_size=4)), min_size=1, max_size=3),
       cut=st.one_of(st.none(), st.floats(0, 1)))
def test_mutated_archives_never_crash_the_readers(small_archive, ops, cut):
    data = bytearray(small_archive)
    for u, blob in ops:
        p = int(u * (len(data) - len(blob)))
        data[p : p + len(blob)] = blob
    if cut is not None:
        data = data[: int(cut * len(data))]
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "m.mcap"
        f.write_bytes(bytes(data))
        scan(f)  # never raises on damage
        # every byte is under a CRC (data section, summary) or structural: any change is found
        assert verify_archive(f).ok == (bytes(data) == small_archive)
        for args in (["info", str(f)], ["doctor", str(f)], ["export", str(f), "-o", str(Path(d) / "x")],
                     ["doctor", str(f), "--recover", str(Path(d) / "r.mcap")]):
            r = CliRunner().invoke(app, args)
            assert r.exception is None or isinstance(r.exception, SystemExit), (
                f"{args[0]}: unhandled {type(r.exception).__name__}: {r.exception}")
            assert r.exit_code in (0, 1, 2) and "Traceback" not in r.output
        if (Path(d) / "r.mcap").exists():
            assert verify_archive(Path(d) / "r.mcap").ok
