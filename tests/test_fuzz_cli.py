"""Fuzzing every command: random option values, random file content, random paths (issue 14, class 6).

The commands and their options are read from the CLI itself (an option added later is fuzzed too).  Each
example picks option values from pools that mix cheap valid values with hostile ones (``inf``, ``nan``,
``1e300``, dates past 2262, rich markup, empty strings, huge counts), input files that are the good
archive, a damaged or cut copy, random bytes or a mutated real export, and output paths that are an input,
a symbolic link, a folder, a crash leftover's final name, or in a missing folder.

Every run must end without a traceback and without hanging: exit status 0 or 2 (1 for ``doctor``/``info
--verify`` reporting damage), no Python exception escaping, no numpy ``RuntimeWarning`` (issue 14, class
5), and nothing lost on disk: the crash leftover and the symbolic link's target stay byte for byte, inputs
too (except ``process --force`` onto its own input).

Bounded in CI by examples and by time: at most :data:`EXAMPLES` examples per command and
:data:`BUDGET_S` seconds in all (``GYROFREE_FUZZ_SECONDS`` and ``GYROFREE_FUZZ_EXAMPLES`` change them);
each run has a timeout (:data:`RUN_TIMEOUT_S`), and a run stuck in native code ends the test process with
every thread's traceback instead of hanging CI.  ``GYROFREE_FUZZ_TRACE=1`` (with ``pytest -s``) prints every
command line and its last words.
"""

from __future__ import annotations

import faulthandler
import hashlib
import os
import shutil
import signal
import tempfile
import time
import warnings
from pathlib import Path

import pytest
import typer
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.cli.main import app

DATA = Path(__file__).parent / "data"
BUDGET_S = float(os.environ.get("GYROFREE_FUZZ_SECONDS", "100"))
EXAMPLES = int(os.environ.get("GYROFREE_FUZZ_EXAMPLES", "40"))
RUN_TIMEOUT_S = 60
_SPENT: dict[str, float] = {}

# Options that open a viewer or a server (not fuzzed: they wait for a user by design).
NOT_FUZZED = {"spawn", "serve_web", "bind"}
# Commands that are long by design at any valid setting, or orchestrate other processes.
COMMANDS = sorted(c for c in typer.main.get_command(app).commands if c not in {"demo", "study"})

NUMBERS = ["0", "-1", "1", "2", "1e300", "-1e300", "inf", "-inf", "nan", "1e-300", "9" * 30, "0x10", "abc", "",
           "[/x]", "١٢"]
TIMES = ["2024-01-31T08:00:00Z", "2024-01-31T08:00:00.3Z", "1970-01-01", "3000-01-01", "9999-12-31T23:59:59-14:00",
         "0001-01-01", "1706688000000000000", "-1", "inf", "1e300", "nan", "", "[/x]", "2024-02-30", "2262-04-12"]
TEXT = ["x", "", " ", "[/x]", "[bold]", "a/b", "..", "-", "reference", "seed", "ENU", "day", "\u00e9", "x" * 300,
        "*", "?", "\x00", "00B421AF", "/subject/00B421AF/imu"]
POOLS: dict[str, list[str]] = {
    "fmt": ["auto", "xsens-mt", "xsens-dot", "generic-csv", "apdm", "mvnx", "broad", "opportunity", "parquet",
            "sto", *TEXT],
    "estimator": ["seed", "triad", "vqf", "gyrofree", "zerophase", "seed:beta=1e300", "seed:x=1", *TEXT],
    "estimate": ["seed", "reference", *TEXT],
    "duration": ["1s", "10s", "1m", "0", "-1s", "inf", "nan", "1e300", "abc", "1e400", "[/x]"],
    "sensors": ["1", "1", "1", "2", "0", "-1", "1e9", "300", "abc", "00B421AF"],
    "rate": ["10", "50", "100", *NUMBERS],
    "workers": ["0", "1", "2", "-1", "100000", "abc"],
    "seed": ["0", "7", "-1", str(2**64), "9" * 30, "x"],
    "dip": ["65", "-90", "91", "nan", "inf", "x"],
    "window": ["1", "0.2", "60", *NUMBERS],
    "overview_interval": ["1", "0.05", "60", *NUMBERS],
    "max_lag_s": ["0", "0.5", "60", "61", *NUMBERS],
    "align": ["none", "heading", *TEXT],
    "split": ["none", "day", "hour", *TEXT],
    "split_rrd": ["none", "day", *TEXT],
    "global_frame": ["ENU", "NWU", "NED", *TEXT],
    "mag_calibration": ["none", "auto", *TEXT],
    "subjects": ["1", "1", "1", "0", "-1", "100000", "abc", "inf"],
    "days": ["0.0005", "0.0005", "0.0005", "0", "-1", "inf", "nan", "abc", "1e300", "401"],
    "start": TIMES, "end": TIMES,
}
# Values that should work, for the examples that try a plausible command line (half of them): a hostile
# example mixes these pools with the generic ones above, a plausible one uses only these and the good files.
VALID: dict[str, list[str]] = {
    "start": ["2024-01-31T08:00:00Z"], "end": ["2024-01-31T08:00:00.4Z", "2024-01-31T08:00:01Z"],
    "rate": ["10", "50", "100"], "duration": ["1s", "10s", "1m"], "sensors": ["1", "2"], "seed": ["0", "7"],
    "dip": ["65", "-90"], "window": ["1", "0.2", "60"], "overview_interval": ["1", "0.05", "60"],
    "max_lag_s": ["0", "0.5", "60"], "align": ["none", "heading"], "split": ["none", "day", "hour"],
    "split_rrd": ["none", "day"], "global_frame": ["ENU", "NWU", "NED"], "mag_calibration": ["none", "auto"],
    "subjects": ["1"], "days": ["0.0005"], "workers": ["1", "2"], "estimator": ["seed", "triad", "vqf"],
    "estimate": ["seed"], "reference": ["reference"], "topic": ["/subject/00B421AF/imu"],
    "source": ["seed", "reference"], "sensor": ["00B421AF"], "subject": ["x", "[/x]"],
    "convert.fmt": ["auto", "xsens-mt"], "export.fmt": ["parquet", "sto"], "view.sensors": ["00B421AF"],
}

# Options always given (from their pools), so that the defaults' long valid runs are not what is fuzzed.
ALWAYS = {"convert": {"start"}, "simulate": {"duration"}, "simulate-study": {"days", "subjects", "sensors"}}
OUTPUT_NAMES = {"output", "rrd", "json_out", "plot", "recover_to", "out_dir", "folder"}
PATH_OPTIONS = {"placement", "mapping"}


def _params(command: str) -> list:
    return [p for p in typer.main.get_command(app).commands[command].params if p.name not in NOT_FUZZED]


class Corpus(dict):
    def __repr__(self) -> str:  # a failing example prints its command line, not these bytes
        return f"Corpus({', '.join(self)})"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> dict[str, bytes]:
    """The files examples start from: an archive with estimates, and real exports to mutate."""
    d = tmp_path_factory.mktemp("fuzz-corpus")
    runner = CliRunner()
    raw, processed = d / "raw.mcap", d / "p.mcap"
    r = runner.invoke(app, ["convert", str(DATA / "bad" / "clean_00B421AF.txt"), "-o", str(raw), "--start",
                            "2024-01-31T08:00:00Z"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["process", str(raw), "-o", str(processed), "-e", "seed"])
    assert r.exit_code == 0, r.output
    odd = {}
    for kind in ODD_DATA:
        src = d / f"MT_012005D6_031-000_00B421AF-{kind}.txt"
        src.write_bytes(odd_export((DATA / "bad" / "clean_00B421AF.txt").read_bytes(), kind))
        a, b = d / f"{kind}.mcap", d / f"{kind}.p.mcap"
        r = runner.invoke(app, ["convert", str(src), "-o", str(a), "--start", "2024-01-31T08:00:00Z"])
        assert r.exit_code in (0, 2), r.output
        if r.exit_code == 0:
            r = runner.invoke(app, ["process", str(a), "-o", str(b), "-e", "seed", "-e", "triad"])
            assert r.exit_code in (0, 2), r.output
            odd[f"archive-{kind}"] = (b if r.exit_code == 0 else a).read_bytes()
    return Corpus({
        **odd,
        "archive": processed.read_bytes(),
        "xsens": (DATA / "bad" / "clean_00B421AF.txt").read_bytes(),
        "dot": b"\n".join((DATA / "xsens-dot" / "Pelvis_20210820_202113_836.csv").read_bytes().split(b"\n")[:40]),
        "mapping": (DATA / "generic" / "vqf_semicolon_decimal_comma.csv.toml").read_bytes(),
        "generic": b"\n".join((DATA / "generic" / "vqf_semicolon_decimal_comma.csv").read_bytes().split(b"\n")[:40]),
    })


ODD_DATA = ["zero-mag", "nan-acc", "huge", "constant", "zero-acc"]
"""Archives whose samples are valid but extreme: a zero field, NaN runs, 1e300, no variation at all."""


def odd_export(text: bytes, kind: str) -> bytes:
    """The Xsens export with its sample values made extreme (``kind`` of :data:`ODD_DATA`)."""
    lines = text.decode().split("\n")
    header = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter"))
    cols = lines[header].split("\t")
    acc = [cols.index(c) for c in ("Acc_X", "Acc_Y", "Acc_Z")]
    mag = [cols.index(c) for c in ("Mag_X", "Mag_Y", "Mag_Z")]
    first = lines[header + 1].split("\t")
    for i in range(header + 1, len(lines)):
        f = lines[i].split("\t")
        if len(f) != len(cols):
            continue
        if kind == "zero-mag":
            for j in mag:
                f[j] = "0"
        elif kind == "zero-acc":
            for j in acc:
                f[j] = "0"
        elif kind == "nan-acc" and i % 3:
            for j in acc:
                f[j] = "nan"
        elif kind == "huge" and i % 4 == 0:
            f[acc[0]] = "1e300"
            f[mag[1]] = "-1e300"
        elif kind == "constant":
            f = [f[0], *first[1:]]
        lines[i] = "\t".join(f)
    return "\n".join(lines).encode()


INPUT_KINDS = ["archive"] * 6 + [f"archive-{k}" for k in ODD_DATA] + [
    "archive-flipped", "archive-cut", "random", "empty", "missing", "folder", "glob", "leftover", "xsens"]
SOURCE_KINDS = ["xsens"] * 4 + ["xsens-mutated"] * 3 + ["dot", "dot", "generic", "generic", "random", "empty",
                                                        "missing", "folder", "glob", "archive"]
OUTPUT_KINDS = ["new"] * 8 + ["new-parquet", "new-folder", "exists", "input", "symlink", "dir", "missing-dir",
                              "leftover-final", "markup", "incomplete-name", "dash"]


class FuzzTimeout(Exception):
    """A run took longer than :data:`RUN_TIMEOUT_S` (a hang)."""


def _alarm(signum, frame):
    raise FuzzTimeout(f"a run took longer than {RUN_TIMEOUT_S} s")


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


class Example:
    """One temporary folder with the files an example's command line names."""

    def __init__(self, root: Path, corpus: dict[str, bytes], draw):
        self.root, self.corpus, self.draw = root, corpus, draw
        self.plausible = draw(st.booleans())
        self.protected: dict[Path, str] = {}  # path -> sha256 that must survive any run
        self.inputs: list[Path] = []
        # A crash leftover of an earlier run and a file outside that a symbolic link points to.
        self.leftover = root / "run.mcap.incomplete"
        self.leftover.write_bytes(corpus["archive"][: len(corpus["archive"]) // 2])
        self.protect(self.leftover)
        self.elsewhere = root / "elsewhere.bin"
        self.elsewhere.write_bytes(b"someone else's file")
        self.protect(self.elsewhere)

    def protect(self, p: Path) -> None:
        self.protected[p] = _sha(p)

    def content(self, kind: str) -> bytes:
        c, d = self.corpus, self.draw
        if kind.startswith("archive-") and kind[len("archive-"):] in ODD_DATA:
            return c.get(kind, c["archive"])  # an extreme export the converter refused: the good archive
        if kind == "archive":
            return c["archive"]
        if kind == "archive-flipped":
            data = bytearray(c["archive"])
            for _ in range(d(st.integers(1, 4))):
                data[d(st.integers(0, len(data) - 1))] ^= d(st.integers(1, 255))
            return bytes(data)
        if kind == "archive-cut":
            return c["archive"][: d(st.integers(0, len(c["archive"])))]
        if kind == "xsens-mutated":
            data = c["xsens"]
            p = d(st.integers(0, len(data)))
            return data[:p] + d(st.binary(max_size=8)) + data[p + d(st.integers(0, 40)) :]
        if kind == "random":
            return d(st.binary(max_size=2000))
        if kind == "empty":
            return b""
        return c[kind]

    def input_path(self, kind: str) -> str:
        names = {"archive": "in.mcap", "archive-flipped": "in.mcap", "archive-cut": "in.mcap",
                 **{f"archive-{k}": "in.mcap" for k in ODD_DATA}, "xsens":
                 "MT_012005D6_031-000_00B421AF.txt", "xsens-mutated": "MT_012005D6_031-000_00B421AF.txt",
                 "dot": "Pelvis_20210820_202113_836.csv", "generic": "vqf.csv", "random": "random.bin",
                 "empty": "empty.mcap"}
        if kind == "missing":
            return str(self.root / "missing.mcap")
        if kind == "leftover":
            self.inputs.append(self.leftover)
            return str(self.leftover)
        if kind in ("folder", "glob"):
            folder = self.root / "in-folder"
            folder.mkdir(exist_ok=True)
            p = folder / "a.mcap"
            p.write_bytes(self.content(self.draw(st.sampled_from(["archive", "archive-cut", "random"]))))
            self.inputs.append(p)
            return str(folder) if kind == "folder" else str(folder / "*.mcap")
        p = self.root / names[kind]
        if not p.exists():
            p.write_bytes(self.content(kind))
            if kind == "generic" and self.draw(st.booleans()):
                (self.root / "vqf.csv.toml").write_bytes(self.corpus["mapping"])
        self.inputs.append(p)
        return str(p)

    def output_path(self, kind: str, name: str) -> str:
        suffix = {"rrd": ".rrd", "json_out": ".json", "plot": ".png", "out_dir": "", "folder": ""}.get(name, ".mcap")
        r = self.root
        if kind == "new":
            return str(r / f"out-{name}{suffix}")
        if kind == "new-parquet":
            return str(r / f"out-{name}.parquet")
        if kind == "new-folder":
            return str(r / "made" / "here")
        if kind == "exists":
            p = r / f"old-{name}{suffix}"
            p.write_bytes(b"an older output")
            return str(p)
        if kind == "input":
            return str(self.inputs[0]) if self.inputs else str(r / "in.mcap")
        if kind == "symlink":
            p = r / f"link-{name}{suffix}"
            if not p.is_symlink():
                p.symlink_to(self.elsewhere)
            return str(p)
        if kind == "dir":
            return str(r)
        if kind == "missing-dir":
            return str(r / "no" / "such" / f"x{suffix}")
        if kind == "leftover-final":
            return str(r / "run.mcap")
        if kind == "markup":
            return str(r / f"[/x][bold]{name}{suffix}")
        if kind == "incomplete-name":
            return str(r / f"x{suffix}.incomplete")
        return "-"

    def value(self, param, command: str) -> list[str]:
        d = self.draw
        name = param.name
        if getattr(param, "is_flag", False):
            return [param.opts[0]] if d(st.booleans()) else []
        if param.param_type_name == "argument":
            if name in OUTPUT_NAMES:
                return [self.output_path("new" if self.plausible else d(st.sampled_from(OUTPUT_KINDS)), name)]
            n = 1 if param.nargs == 1 or self.plausible else d(st.integers(1, 2))
            kinds = SOURCE_KINDS if command == "convert" else INPUT_KINDS
            if self.plausible:
                kinds = ["xsens"] if command == "convert" else \
                    ["archive"] * 3 + [k for k in self.corpus if k.startswith("archive-")]
            return [self.input_path(d(st.sampled_from(kinds))) for _ in range(n)]
        if self.plausible and param.required and name in OUTPUT_NAMES:
            return [param.opts[0], self.output_path("new", name)]
        if self.plausible:
            valid = VALID.get(f"{command}.{name}", VALID.get(name))
            if valid is None or not (name in ALWAYS.get(command, ()) or d(st.sampled_from([False, True]))):
                return []
            return [param.opts[0], d(st.sampled_from(valid))]
        # Each option is given in about a third of the examples (hypothesis starts from the first choice).
        if not d(st.sampled_from([False, False, True])) and not param.required and name not in ALWAYS.get(command,
                                                                                                            ()):
            return []
        if name in OUTPUT_NAMES:
            v = self.output_path(d(st.sampled_from(OUTPUT_KINDS)), name)
        elif name in PATH_OPTIONS:
            kind = d(st.sampled_from(["mapping", "random", "missing", "dir"]))
            if kind == "missing":
                v = str(self.root / "missing.toml")
            elif kind == "dir":
                v = str(self.root)
            else:
                p = self.root / f"{name}.toml"
                p.write_bytes(self.corpus["mapping"] if kind == "mapping" else d(st.binary(max_size=300)))
                v = str(p)
        elif name in POOLS and d(st.sampled_from([True, True, False])):
            v = d(st.sampled_from(POOLS[name]))  # mostly values meant for this option, valid or not
        else:
            v = d(st.sampled_from(NUMBERS + TEXT))
        return [param.opts[0], v]


def check_run(command: str, args: list[str], r, caught: list, ex: Example) -> None:
    where = f"gyrofree {' '.join(args)}"
    if isinstance(r.exception, FuzzTimeout):
        pytest.fail(f"{where}: no result within {RUN_TIMEOUT_S} s (a hang)")
    assert r.exception is None or isinstance(r.exception, SystemExit), (
        f"{where}: unhandled {type(r.exception).__name__}: {r.exception}\n{r.output[-3000:]}")
    allowed = (0, 1, 2) if command in ("doctor", "info") else (0, 2)
    assert r.exit_code in allowed, f"{where}: exit {r.exit_code}\n{r.output[-3000:]}"
    assert "Traceback" not in r.output, f"{where}:\n{r.output[-3000:]}"
    leaked = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not leaked, f"{where}: {leaked[0].category.__name__}: {leaked[0].message} ({leaked[0].filename}:" \
                       f"{leaked[0].lineno})"
    if r.exit_code == 2:
        assert any(line.startswith("error:") or "Error" in line for line in r.output.splitlines()), \
            f"{where}: exit 2 without a message\n{r.output[-2000:]}"
    for p, sha in ex.protected.items():
        assert p.exists() and _sha(p) == sha, f"{where}: {p.name} was changed or removed"
    assert not ex.elsewhere.is_symlink() and ex.elsewhere.is_file()


@pytest.mark.parametrize("command", COMMANDS)
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(data=st.data())
def test_every_command_survives_random_options_and_files(corpus, command, data):
    per_command = BUDGET_S / len(COMMANDS)
    spent = _SPENT.get(command, 0.0) > per_command or sum(_SPENT.values()) > BUDGET_S
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        ex = Example(root, corpus, data.draw)
        args = [command]
        for p in _params(command):
            args += ex.value(p, command)
        for p in ex.inputs:
            if p.exists() and p not in ex.protected and not (command == "process" and "--force" in args):
                ex.protect(p)
        if spent:
            # This command's share of the budget is spent: the example is still drawn in full (Hypothesis
            # replays choice prefixes, and an example that stopped drawing early would look like a flaky
            # strategy), but the command is not run.
            return
        cwd = os.getcwd()
        os.chdir(root)  # default outputs (view's NAME.rrd, relative names) land in the example's folder
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(RUN_TIMEOUT_S)
        faulthandler.dump_traceback_later(RUN_TIMEOUT_S * 3, exit=True)  # stuck in native code: end, loudly
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                r = CliRunner().invoke(app, args)
        finally:
            os.chdir(cwd)
            signal.alarm(0)
            signal.signal(signal.SIGALRM, old)
            faulthandler.cancel_dump_traceback_later()
        check_run(command, args, r, caught, ex)
        if os.environ.get("GYROFREE_FUZZ_TRACE"):
            print("TRACE", command, r.exit_code, " ".join(args)[:300], "=>", " ".join(r.output.split())[-300:])
        shutil.rmtree(root / "in-folder", ignore_errors=True)
    _SPENT[command] = _SPENT.get(command, 0.0) + time.monotonic() - t0
