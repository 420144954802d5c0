"""Text from a user is printed literally, never read as rich markup (issue 14, class 2).

File names, option values, data cells, topics and subjects reach messages, tables and progress bars.  A
``[/x]`` once raised rich's ``MarkupError`` with a traceback and ``[]`` vanished from messages; now every
string passes through the CLI's one printing home (``toolkit.cli.common``: consoles with markup off,
styles given as parts), which these tests check on generated text.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.cli import common
from toolkit.cli import progress as progress_mod
from toolkit.cli.main import app

DATA = Path(__file__).parent / "data"
XSENS = DATA / "bad" / "clean_00B421AF.txt"

PIECES = ["[/x]", "[/]", "[bold]", "[red on blue]", "[link=http://127.0.0.1]", ":smile:", "[]", "[[", "]]", "\\[",
          "[b]x[/b]", "[/bold red]", "{task.description}", "%s", "{}", "[#ff0000]", "[@click=x]"]
MARKUP = st.lists(st.one_of(st.sampled_from(PIECES), st.text("abc xyz-_.", min_size=1, max_size=5)),
                  min_size=1, max_size=5).map("".join)
# Printable text of any script (no control characters: a terminal would interpret those, not rich).
ANY_TEXT = st.text(st.characters(blacklist_categories=("Cs", "Cc")), min_size=1, max_size=60)
SAFE_NAME = MARKUP.map(lambda s: s.replace("/", "_").replace("\\", "_")).filter(lambda s: s.strip(" .") != "")


@settings(max_examples=200, deadline=None)
@given(message=st.one_of(MARKUP, ANY_TEXT))
def test_the_printing_home_prints_every_string_literally(message):
    for fn, prefix in ((common.say, ""), (common.warn, "warning: ")):
        with common.console.capture() as cap:
            fn(message)
        assert cap.get() == f"{prefix}{message}\n"
    with common.out.capture() as cap:
        common.out.print(common.styled(("bold part", "bold"), " ", message))
    assert cap.get() == f"bold part {message}\n"


@pytest.fixture
def monkeypatch_progress(monkeypatch):
    """Draw bars as on a terminal (progress is off when stderr is not one)."""
    monkeypatch.setattr(progress_mod, "progress_enabled", lambda quiet: True)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(description=st.one_of(MARKUP, ANY_TEXT), unit=MARKUP)
def test_progress_descriptions_are_literal(monkeypatch_progress, description, unit):
    with common.console.capture() as cap, progress_mod.progress(description, total=3, unit=unit) as bar:
        assert bar.enabled
        bar.advance(1)
        bar.update(description=description + "!")
        bar.log(description)
    assert description in cap.get()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=SAFE_NAME)
def test_file_names_in_messages_are_literal(tmp_path, name):
    """A missing input, an output in a missing folder, a file that is no known format: the message shows
    the name exactly as given."""
    runner = CliRunner()
    r = runner.invoke(app, ["info", str(tmp_path / name)])
    assert r.exit_code == 2 and r.exception is None or isinstance(r.exception, SystemExit), r.output
    assert str(tmp_path / name) in r.output
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / (name + ".txt")
        src.write_text("not a recording [/x]\n")
        r = runner.invoke(app, ["convert", str(src), "-o", str(Path(d) / "missing[/]" / "o.mcap")])
        assert r.exit_code == 2 and "Traceback" not in r.output, r.output
        assert str(src) in r.output or "missing[" in r.output
        ok = Path(d) / "ok.mcap"
        r = runner.invoke(app, ["convert", str(XSENS), "-o", str(ok), "--start", "2024-01-31T08:00:00Z",
                                "--subject", name])
        assert r.exit_code in (0, 2) and "Traceback" not in r.output, r.output
        if r.exit_code == 0:
            for args in (["info", str(ok)], ["doctor", str(ok)], ["process", str(ok), "-o", str(Path(d) / "p.mcap"),
                                                                   "-e", "seed"]):
                r2 = runner.invoke(app, args)
                assert r2.exit_code == 0, (args, r2.output)


@settings(max_examples=25, deadline=None)
@given(value=MARKUP.filter(lambda s: "'" not in s and "\\" not in s))
def test_option_values_in_messages_are_literal(value):
    runner = CliRunner()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "o.mcap"
        for args, shown in ((["convert", str(XSENS), "-o", str(out), "--format", value], value),
                            (["convert", str(XSENS), "-o", str(out), "--start", value], value),
                            (["convert", str(XSENS), "-o", str(out), "--global-frame", value], None),
                            (["simulate", "-o", str(out), "--duration", value], value),
                            (["simulate", "-o", str(out), "--split", value], value)):
            r = runner.invoke(app, args)
            assert r.exception is None or isinstance(r.exception, SystemExit), (args, r.exception)
            assert r.exit_code == 2 and "Traceback" not in r.output, (args, r.output)
            if shown is not None:
                assert shown in r.output, (args, r.output)


@settings(max_examples=25, deadline=None)
@given(cell=MARKUP, row=st.integers(6, 40), col=st.integers(0, 12))
def test_data_cells_in_messages_are_literal(cell, row, col):
    lines = XSENS.read_text().split("\n")
    row = min(row, len(lines) - 2)
    fields = lines[row].split("\t")
    fields[min(col, len(fields) - 1)] = cell
    lines[row] = "\t".join(fields)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / XSENS.name.replace("clean", "MT_012005D6_031-000")
        src.write_text("\n".join(lines))
        out = Path(d) / "o.mcap"
        r = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), "--start", "2024-01-31T08:00:00Z"])
        assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
        assert r.exit_code in (0, 2) and "Traceback" not in r.output, r.output
        if r.exit_code == 2 and "line" in r.output and cell.strip() and "[" in cell:
            assert cell.strip() in r.output or "text in" in r.output or "expected" in r.output, r.output


def test_bracketed_text_does_not_vanish():
    with common.console.capture() as cap:
        common.say("expected [imu], and [] tables")
    assert cap.get() == "expected [imu], and [] tables\n"
