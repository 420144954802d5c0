"""Bad input through the command line: the corpus in tests/data/bad (see its corpus.json and make_corpus.py).

For input that cannot be converted: exit status 2, one paragraph naming the file (and the line/column
where one applies), no traceback unless --debug, no output file (nor ``.incomplete``) left behind, existing
files untouched.  For usable-but-doubtful data: converted, a warning printed and stored in the archive's
metadata, and the time axis not corrupted.  The shared checks of converters/quality.py are tested here too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.counter_oracles import increasing_by_loop, unwrap_counter, unwrap_with_reboots
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from typer.testing import CliRunner

from converters import boundary, quality
from toolkit.archive.reader import Archive
from toolkit.archive.writer import incomplete_path
from toolkit.cli.main import app
from toolkit.conventions import CounterUnwrapper, increasing_mask
from toolkit.model import ImuBlock, SensorInfo

BAD = Path(__file__).parent / "data" / "bad"
CORPUS: dict[str, dict] = json.loads((BAD / "corpus.json").read_text())
START = "2024-01-31T08:00:00Z"

# Converter defects found by this corpus, xfail until fixed by the converter's owner: {file name: reason}.
# (The five xsens-mt defects it found first were fixed in 25aad41, the four xsens-dot ones (reboot, duplicated
# rows, swapped rows, absurd FreeAcc) by toolkit.conventions' CounterUnwrapper and converters/quality.py's
# QualityMonitor.)
KNOWN: dict[str, str] = {}


def _params(kinds: set[str]) -> list:
    out = []
    for name, facts in sorted(CORPUS.items()):
        if facts["expect"] not in kinds or name.endswith(".mcap"):
            continue
        marks = [pytest.mark.xfail(reason=KNOWN[name], strict=False)] if name in KNOWN else []
        out.append(pytest.param(name, facts, marks=marks, id=name.split("_")[0]))
    return out


def convert(tmp_path: Path, name: str, *extra: str) -> tuple[object, Path]:
    out = tmp_path / "out.mcap"
    r = CliRunner().invoke(app, ["convert", str(BAD / name), "-o", str(out), "--start", START, *extra])
    return r, out


def flat(text: str) -> str:
    return " ".join(text.split())


def assert_refused(r, out: Path | None, name: str, facts: dict) -> str:
    """Exit 2, one 'error:' paragraph naming the file and line/column, no traceback, nothing written."""
    assert r.exit_code == 2, f"exit {r.exit_code}: {r.output}"
    assert isinstance(r.exception, SystemExit), repr(r.exception)
    text = r.output
    assert "Traceback" not in text
    errors = [ln for ln in text.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, text
    msg = errors[0]
    assert "\n\n" not in text.strip()
    assert name in msg
    if "line" in facts:
        assert f"line {facts['line']}" in msg, msg
    if "column" in facts:
        assert facts["column"] in msg, msg
    if out is not None:
        assert not out.exists()
        assert not incomplete_path(out).exists()
    return msg


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The clean crop converted: the reference every 'same' file must reproduce."""
    d = tmp_path_factory.mktemp("clean")
    r, out = convert(d, "clean_00B421AF.txt")
    assert r.exit_code == 0, r.output
    with Archive(out) as a:
        (s,) = a.sensor_names
        imu = a.read_imu(s)
        q = a.read_orientation(s, "reference")
    assert len(imu) == 60
    return imu, q


def same_as_clean(out: Path, clean) -> None:
    imu0, q0 = clean
    with Archive(out) as a:
        (s,) = a.sensor_names
        imu = a.read_imu(s)
        q = a.read_orientation(s, "reference")
    np.testing.assert_array_equal(imu.t_ns, imu0.t_ns)
    for ch in ("acc", "gyr", "mag"):
        np.testing.assert_array_equal(getattr(imu, ch), getattr(imu0, ch))
    np.testing.assert_array_equal(q.q, q0.q)


@pytest.mark.parametrize(("name", "facts"), _params({"refuse"}))
def test_refused_inputs(tmp_path, name, facts):
    r, out = convert(tmp_path, name)
    assert_refused(r, out, name, facts)


@pytest.mark.parametrize(("name", "facts"), _params({"same"}))
def test_inputs_that_convert_to_the_same_samples(tmp_path, name, facts, clean):
    r, out = convert(tmp_path, name)
    assert r.exit_code == 0, r.output
    same_as_clean(out, clean)


@pytest.mark.parametrize(("name", "facts"), _params({"same-or-refuse"}))
def test_inputs_read_exactly_or_refused_clearly(tmp_path, name, facts, clean):
    r, out = convert(tmp_path, name)
    if r.exit_code == 0:
        same_as_clean(out, clean)
    else:
        msg = assert_refused(r, out, name, {k: v for k, v in facts.items() if k != "line" or "UTF" not in
                                            facts.get("warning", "")})
        if "warning" in facts:
            assert facts["warning"] in msg


@pytest.mark.parametrize(("name", "facts"), _params({"warn", "warn-or-refuse"}))
def test_doubtful_data_is_converted_with_a_warning(tmp_path, name, facts):
    r, out = convert(tmp_path, name)
    if r.exit_code == 2 and facts["expect"] == "warn-or-refuse":
        assert_refused(r, out, name, facts)
        return
    assert r.exit_code == 0, r.output
    keys = facts["warning"].lower().split("|")  # any of these words
    assert any(k in flat(r.output).lower() for k in keys), r.output
    with Archive(out) as a:
        assert any(k in w.lower() for w in a.info.warnings for k in keys), a.info.warnings
        (s,) = a.sensor_names
        t = a.read_imu(s).t_ns
    assert np.all(np.diff(t) > 0)
    # 60-62 rows at 100 Hz: no invented minutes of time
    assert (t[-1] - t[0]) / 1e9 < 1.0


def test_existing_output_is_untouched(tmp_path):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"precious")
    # no --force: refused before anything is read
    r = CliRunner().invoke(app, ["convert", str(BAD / "clean_00B421AF.txt"), "-o", str(out), "--start", START])
    assert r.exit_code == 2 and "exists" in r.output and "--force" in r.output
    # --force with bad input: the error comes before the old file is replaced
    for bad in ("text-in-numeric_00B421AF.txt", "truncated-last-line_00B421AF.txt", "empty_00B421AF.txt"):
        r = CliRunner().invoke(app, ["convert", str(BAD / bad), "-o", str(out), "--start", START, "--force"])
        assert r.exit_code == 2, r.output
        assert out.read_bytes() == b"precious"
        assert not incomplete_path(out).exists()
    # the input files themselves are never modified
    assert (BAD / "clean_00B421AF.txt").read_bytes().count(b"\n") == 66


def test_missing_input_and_unwritable_output(tmp_path):
    r = CliRunner().invoke(app, ["convert", str(tmp_path / "nope.txt"), "-o", str(tmp_path / "o.mcap")])
    assert_refused(r, tmp_path / "o.mcap", "nope.txt", {})
    assert "no such file" in r.output
    r = CliRunner().invoke(app, ["convert", str(BAD / "clean_00B421AF.txt"), "-o",
                                 str(tmp_path / "no-folder" / "o.mcap"), "--start", START])
    assert_refused(r, None, "o.mcap", {})
    assert "does not exist" in r.output
    if os.geteuid() == 0:
        target = Path("/proc/gyrofree-test.mcap")  # root may write anywhere else
    else:
        ro = tmp_path / "read-only"
        ro.mkdir()
        ro.chmod(0o500)
        target = ro / "o.mcap"
    r = CliRunner().invoke(app, ["convert", str(BAD / "clean_00B421AF.txt"), "-o", str(target), "--start", START])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and str(target.parent) in r.output
    assert not target.exists()


@pytest.mark.parametrize("name", ["empty.mcap", "truncated.mcap", "foreign.mcap"])
@pytest.mark.parametrize("command", ["info", "export", "process", "evaluate"])
def test_bad_archives_are_refused_by_every_reading_command(tmp_path, name, command):
    args = {"info": [], "export": ["-o", str(tmp_path / "o.parquet")], "process": ["-o", str(tmp_path / "o.mcap")],
            "evaluate": []}[command]
    r = CliRunner().invoke(app, [command, str(BAD / name), *args])
    if r.exit_code == 2 and "No such command" in r.output:
        pytest.skip(f"gyrofree {command} is not there yet")
    msg = assert_refused(r, None, name, {})
    assert {"empty.mcap": "empty", "truncated.mcap": "doctor", "foreign.mcap": "not a gyrofree archive"}[name] in msg
    assert not (tmp_path / "o.mcap").exists() and not (tmp_path / "o.parquet").exists()
    assert not incomplete_path(tmp_path / "o.mcap").exists()


def test_an_archive_given_to_convert_is_refused(tmp_path):
    r, out = convert(tmp_path, "foreign.mcap")
    assert_refused(r, out, "foreign.mcap", {})


def test_debug_shows_the_traceback_and_the_real_command_exits_2(tmp_path):
    r = CliRunner().invoke(app, ["--debug", "convert", str(BAD / "text-in-numeric_00B421AF.txt"), "-o",
                                 str(tmp_path / "o.mcap"), "--start", START])
    assert r.exit_code != 0 and type(r.exception).__name__ == "InputFormatError"
    exe = Path(sys.executable).with_name("gyrofree")
    if not exe.exists():
        pytest.skip("console script not installed")
    p = subprocess.run([str(exe), "convert", str(BAD / "text-in-numeric_00B421AF.txt"), "-o", str(tmp_path / "o.mcap"),
                        "--start", START], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert p.stderr.startswith("error:") and "line 23" in p.stderr and "Acc_Y" in p.stderr
    p = subprocess.run([str(exe), "--debug", "convert", str(BAD / "text-in-numeric_00B421AF.txt"), "-o",
                        str(tmp_path / "o.mcap"), "--start", START], capture_output=True, text=True)
    assert p.returncode != 0 and "Traceback" in p.stderr
    assert not (tmp_path / "o.mcap").exists()


# -- converters/quality.py ---------------------------------------------------------------------------------


def test_unwrap_with_reboots_tells_a_wrap_from_a_reboot():
    c = [65533, 65534, 65535, 0, 1, 2, 20000, 20001, 5, 6, 6, 7]
    r = unwrap_with_reboots(c, 16)
    # by hand: wrap after 65535 -> 65536..; 2 -> 20000 is a forward jump (a gap) kept; 20001 -> 5 would be a
    # wrap only across 45540 counts (> half the range), so it is a reboot and the count goes on by one
    want = [65533, 65534, 65535, 65536, 65537, 65538, 85536, 85537, 85538, 85539, 85539, 85540]
    np.testing.assert_array_equal(r.unwrapped, want)
    assert r.wraps == 1
    np.testing.assert_array_equal(r.reboots, [8])
    np.testing.assert_array_equal(r.repeats, [10])
    # the converters' streaming unwrapper takes the same decisions, however the counter is cut into chunks
    un = CounterUnwrapper(16, late_window=0)
    u = np.concatenate([un(np.array(c[:5]))[0], un(np.array(c[5:]))[0]])
    np.testing.assert_array_equal(u, want)
    assert un.wraps == 1 and un.reboots == 1 and un.repeats == 1


@given(st.integers(4, 24), st.lists(st.integers(1, 7), max_size=100), st.integers(0, 2**20))
def test_unwrap_with_reboots_equals_unwrap_counter_when_nothing_rebooted(bits, steps, start):
    seq = np.cumsum([start] + steps) % (1 << bits)
    r = unwrap_with_reboots(seq, bits)
    np.testing.assert_array_equal(r.unwrapped, unwrap_counter(seq, bits))
    assert r.reboots.size == 0
    u, keep, _ = CounterUnwrapper(bits, late_window=0)(seq)
    np.testing.assert_array_equal(u, r.unwrapped)
    assert keep.all()


def test_increasing_mask_across_blocks():
    t = np.array([0, 10, 10, 5, 20, 30, 25, 40])
    np.testing.assert_array_equal(increasing_mask(t), [1, 1, 0, 0, 1, 1, 0, 1])
    np.testing.assert_array_equal(increasing_mask([35, 45, 40], 40), [0, 1, 0])


@given(hnp.arrays(np.int64, st.integers(0, 60), elements=st.integers(-50, 50)), st.integers(0, 60),
       st.one_of(st.none(), st.integers(-60, 60)))
def test_increasing_mask_equals_a_plain_loop_however_cut(t, cut, last):
    whole = increasing_mask(t, last)
    np.testing.assert_array_equal(whole, increasing_by_loop(t, last))
    a = increasing_mask(t[:cut], last)
    kept = t[:cut][a]
    b = increasing_mask(t[cut:], int(kept.max()) if kept.size else last)
    np.testing.assert_array_equal(np.concatenate([a, b]), whole)


def check_samples(sensor, t, acc=None, gyr=None, mag=None):
    m = quality.QualityMonitor(sensor)
    m.update(t, acc, gyr, mag)
    return m.warnings()


def guarded_warnings(sensor, t, acc=None, mag=None):
    """The warnings of the boundary's guard, which runs the monitor on the rows it keeps."""
    warnings: list[str] = []
    kept = list(boundary.guarded([ImuBlock(sensor, t, acc, None, mag)], [SensorInfo(sensor)], warnings, {}))
    return warnings, np.concatenate([b.t_ns for b in kept])


def test_check_samples_finds_each_kind_of_doubt():
    n = 50
    t = np.arange(n, dtype=np.int64) * 10_000_000
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    mag = np.tile([0.0, 0.5, -0.8], (n, 1))
    assert check_samples("S", t, acc=acc, mag=mag) == []
    acc[7] = [1e6, 0, 0]
    acc[20:26] = np.nan
    acc[40, 2] = np.inf
    w = " | ".join(check_samples("S", t, acc=acc, mag=mag))
    assert "7 acc sample(s) are NaN or infinite (longest run 6 samples from sample 20)" in w
    assert "exceed |acc|" in w and "max 1e+06" in w and "first at sample 7" in w
    # a duplicated row, and time going back: the boundary's guard drops the row and says so (never reordered)
    t2 = t.copy()
    t2[30] = t2[29]
    mag[30] = mag[29]
    acc[30] = acc[29]
    w2, kept = guarded_warnings("S", t2, acc=acc, mag=mag)
    assert any("1 of 50 rows of sensor S dropped" in x and "repeated or going back" in x for x in w2)
    assert kept.tolist() == np.delete(t2, 30).tolist()
    assert "7 acc sample(s) are NaN or infinite" in " | ".join(w2)
    t3 = t.copy()
    t3[10], t3[11] = t3[11], t3[10]
    w3, kept = guarded_warnings("S", t3, acc=acc)
    assert any("1 of 50 rows of sensor S dropped" in x for x in w3) and kept.tolist() == np.delete(t3, 11).tolist()


@given(hnp.arrays(np.float64, (40, 3), elements=st.sampled_from([0.0, 1.0, 9.81, np.nan, np.inf, 1e6])),
       st.lists(st.integers(1, 39), max_size=5, unique=True),
       hnp.arrays(np.int64, 40, elements=st.integers(0, 3)))
@settings(max_examples=80)
def test_monitor_gives_the_same_warnings_whatever_the_blocks(acc, cuts, dt):
    """Streaming block by block equals the one-shot check (run lengths and first indices included)."""
    t = np.cumsum(dt) * 1_000_000
    once = check_samples("S", t, acc=acc, mag=acc / 10)
    m = quality.QualityMonitor("S")
    edges = [0, *sorted(cuts), 40]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m.update(t[a:b], acc[a:b], None, acc[a:b] / 10)
    assert m.warnings() == once


_FULL_DISK = r"""
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # writes past the limit fail with EFBIG, like a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
sys.argv = ["gyrofree", *sys.argv[2:]]
from toolkit.cli.main import main
main()
"""


@pytest.mark.parametrize("command", ["process", "export"])
def test_a_full_disk_while_writing_derived_outputs(tmp_path, command):
    r = CliRunner().invoke(app, ["convert", str(BAD / "clean_00B421AF.txt"), "-o", str(tmp_path / "in.mcap"),
                                 "--start", START])
    assert r.exit_code == 0, r.output
    out = tmp_path / ("out.mcap" if command == "process" else "out")
    # The file-size limit applies to every file the process writes, numba's on-disk JIT cache included: on a
    # fresh clone the first compile would fail on the cache, not on our output.  Warm the cache unlimited.
    warm = tmp_path / ("warm.mcap" if command == "process" else "warm")
    w = subprocess.run([sys.executable, "-c", _FULL_DISK, str(1 << 40), command, str(tmp_path / "in.mcap"), "-o",
                        str(warm)], capture_output=True, text=True, cwd=tmp_path)
    assert w.returncode == 0, w.stderr
    p = subprocess.run([sys.executable, "-c", _FULL_DISK, "3000", command, str(tmp_path / "in.mcap"), "-o", str(out)],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("error:") and "Traceback" not in p.stderr
    assert out.name in p.stderr
    assert not out.exists() and not incomplete_path(out).exists()


@pytest.mark.parametrize("version", ["3", "x1", ""])
def test_an_archive_of_a_newer_or_unknown_format_is_refused_not_misread(tmp_path, monkeypatch, version):
    from toolkit.archive import metadata as md
    from toolkit.archive.verify import verify_archive
    from toolkit.archive.writer import ArchiveWriter
    from toolkit.model import RecordingInfo

    f = tmp_path / "future.mcap"
    real = md.recording_record

    def record(info):
        rec = real(info)
        rec["archive_version"] = version
        if not version:
            del rec["archive_version"]
        return rec

    monkeypatch.setattr(md, "recording_record", record)
    with ArchiveWriter(f, RecordingInfo(subject="s", start_ns=1_706_688_000 * 10**9), [SensorInfo("S")]) as w:
        w.write(ImuBlock("S", 1_706_688_000 * 10**9 + np.arange(5), np.zeros((5, 3))))
    monkeypatch.setattr(md, "recording_record", real)
    r = CliRunner().invoke(app, ["info", str(f)])
    msg = assert_refused(r, None, "future.mcap", {})
    assert {"3": "newer gyrofree", "x1": "not a version", "": "no archive_version"}[version] in msg
    assert not verify_archive(f).ok
