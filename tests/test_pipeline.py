"""The pipeline stages (paths + options in, a result out), their typed errors, and the CLI on top of them."""

from __future__ import annotations

import calendar
import datetime as dt
import inspect
import os
from pathlib import Path

import numpy as np
import pytest
from helpers.stored_estimates import assert_stored_at
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import toolkit
from toolkit import pipeline
from toolkit.archive.reader import Archive
from toolkit.cli.main import app
from toolkit.conventions import EARLIEST_NS, parse_time
from toolkit.errors import GyrofreeError, InputError, OutputExistsError, ParameterError
from toolkit.estimators.registry import EstimatorSpec, parse_spec
from toolkit.estimators.seed import Seed
from toolkit.inputs import archive_paths, expand_inputs

runner = CliRunner()


# -- estimator specs ----------------------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,12}", fullmatch=True)
window = st.floats(0.02, 5.0, allow_nan=False).map(lambda x: round(x, 4))


@given(window=st.none() | window, name=st.none() | names)
def test_spec_text_round_trips(window, name):
    params = {} if window is None else {"window_s": window}
    spec = EstimatorSpec("seed", params, name or "")
    back = parse_spec(str(spec))
    assert back == spec
    assert back.name == (name or "seed")


@given(st.text(max_size=30))
@settings(max_examples=300)
def test_any_spec_text_parses_or_names_the_parameter(text):
    try:
        spec = parse_spec(text)
    except ParameterError as e:
        assert e.parameter == "estimators" and e.value == text
    else:
        assert spec.estimator in toolkit.estimators.registry.names()


def test_spec_errors_say_what_was_wrong():
    with pytest.raises(ParameterError, match="name 'a b'"):
        parse_spec("seed:name=a b")
    with pytest.raises(ParameterError, match="window_s is given twice"):
        parse_spec("seed:window_s=1,window_s=2")
    with pytest.raises(ParameterError, match="unknown estimator 'nope'"):
        parse_spec("nope")


def test_named_variants_share_one_archive(small_archive, tmp_path):
    src, d = small_archive
    out = tmp_path / "sweep.mcap"
    r = runner.invoke(app, ["process", str(src), "-o", str(out), "--sensor", "A", "-q",
                            "--estimator", "seed", "--estimator", "seed:window_s=0.2,name=seed_w02"])
    assert r.exit_code == 0, r.output
    with Archive(out) as a:
        assert {"seed", "seed_w02"} <= set(a.orientation_sources("A"))
        assert_stored_at(a.read_orientation("A", "seed_w02").q,
                         Seed(100.0, window_s=0.2).update(d["t"], d["acc"], d["mag"], None))
        assert_stored_at(a.read_orientation("A", "seed").q, Seed(100.0).update(d["t"], d["acc"], d["mag"], None))
        rec = {r["topic"]: r for r in a.channel_records}["/s1/A/orientation/seed_w02"]
        assert rec["estimator"] == "seed" and rec["source"] == "seed_w02" and rec["parameters"]["window_s"] == 0.2
    ev = toolkit.evaluate(out)
    assert set(ev.evaluation.estimates) == {"seed", "seed_w02"}
    # the same channel twice is still refused, naming the flag and saying how to name a variant
    r = runner.invoke(app, ["process", str(src), "-o", str(tmp_path / "x.mcap"), "-e", "seed",
                            "-e", "seed:window_s=0.2"])
    assert r.exit_code == 2 and "--estimator 'seed:window_s=0.2': channel 'seed' is given twice" in r.output
    assert "name=" in r.output and not (tmp_path / "x.mcap").exists()
    # a variant may not take the name of a channel that is no estimate (it would replace the reference)
    r = runner.invoke(app, ["process", str(src), "-o", str(tmp_path / "y.mcap"), "--sensor", "A",
                            "-e", "seed:name=reference"])
    assert r.exit_code == 2 and "already has orientation/reference" in r.output


# -- stages: paths in, a result out --------------------------------------------------------------------------

def test_stages_take_paths_and_options(small_archive, tmp_path):
    src, _ = small_archive
    out = tmp_path / "out.mcap"
    rep = pipeline.process(src, out, pipeline.ProcessOptions(estimators=["seed"], sensors=["A"]))
    assert [(c.sensor, c.source) for c in rep.channels] == [("A", "seed")]
    res = pipeline.evaluate([out], pipeline.EvaluateOptions(estimates=["seed"]))
    assert res.evaluation.estimates == ["seed"] and res.subject == "s1"
    with Archive(out) as a:
        from toolkit.metrics.evaluate import evaluate_archive

        assert evaluate_archive(a, estimates=["seed"]).as_dict() == res.as_dict()
    exported = pipeline.export(out, tmp_path / "pq", pipeline.ExportOptions(topics=["/s1/A/orientation/seed"]))
    assert list(exported.outputs.values()) == [1500]
    with pytest.raises(OutputExistsError) as e:
        pipeline.process(src, out, pipeline.ProcessOptions(estimators=["seed"], sensors=["A"]))
    assert "pass force=True" in str(e.value)
    with pytest.raises(ParameterError) as pe:
        pipeline.evaluate(out, pipeline.EvaluateOptions(max_lag_s=-1))
    assert pe.value.parameter == "max_lag_s" and "--" not in str(pe.value)


def test_library_errors_name_parameters_and_the_cli_names_flags(small_archive, tmp_path):
    src, _ = small_archive
    with pytest.raises(ParameterError) as e:
        pipeline.convert([src], tmp_path / "o.mcap", pipeline.ConvertOptions(rate_hz=-1.0))
    assert str(e.value) == "rate_hz -1.0: expected a sample rate from 0.001 up to 100,000 Hz"
    r = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "o.mcap"), "--rate", "-1"])
    assert r.exit_code == 2 and r.output.startswith("error: --rate -1 ") and "rate_hz" not in r.output
    r = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "o.mcap"), "--global-frame", "xyz"])
    assert r.exit_code == 2 and "--global-frame 'xyz': expected ENU, NWU, NED" in r.output
    with pytest.raises(ParameterError, match="^reference 'nope': "):
        toolkit.evaluate(src, reference="nope")
    r = runner.invoke(app, ["evaluate", str(src), "--reference", "nope"])
    assert r.exit_code == 2 and r.output.startswith("error: --reference 'nope': ")
    r = runner.invoke(app, ["convert", str(src), "-o", str(tmp_path / "o.mcap"), "--start", "yesterday"])
    assert r.exit_code == 2 and "--start 'yesterday': expected ISO 8601" in r.output


def test_an_unexpected_exception_is_a_bug_not_bad_input(small_archive, monkeypatch):
    src, _ = small_archive

    def broken(*a, **k):
        raise ValueError("a programming error")

    monkeypatch.setattr("toolkit.cli.evaluate.evaluate", broken)
    r = runner.invoke(app, ["evaluate", str(src)])
    assert r.exit_code == 1 and isinstance(r.exception, ValueError)


def test_every_error_is_one_hierarchy():
    for cls in (InputError, ParameterError, OutputExistsError):
        assert issubclass(cls, GyrofreeError) and cls.exit_code == 2
    assert issubclass(toolkit.errors.InputFormatError, InputError)


# -- inputs: one expansion, and no recording mixed with its processed copy ----------------------------------

def test_inputs_expand_one_way(tmp_path):
    (tmp_path / "a.mcap").write_bytes(b"")
    (tmp_path / "b.mcap").write_bytes(b"")
    (tmp_path / "notes.md").write_text("x")
    (tmp_path / ".hidden.mcap").write_bytes(b"")
    assert archive_paths([tmp_path]) == [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    assert archive_paths([tmp_path / "a.mcap", str(tmp_path / "*.mcap")]) == [tmp_path / "a.mcap",
                                                                               tmp_path / "b.mcap"]
    files = expand_inputs([tmp_path])
    assert [(f.path.name, f.named) for f in files] == [("a.mcap", False), ("b.mcap", False)]
    with pytest.raises(InputError, match="no file matches"):
        archive_paths(str(tmp_path / "z*.mcap"))
    with pytest.raises(InputError, match="no such file or folder"):
        archive_paths(tmp_path / "missing.mcap")


def test_a_pipe_named_as_input_is_refused_not_read_twice_or_waited_on(tmp_path):
    # a named FIFO blocked convert and info forever; `convert <(zcat x.txt.gz)` (a pipe, /dev/fd/N) was read
    # once to detect the format and then converted from the middle: "line 1: expected the column header line"
    fifo = tmp_path / "live.txt"
    os.mkfifo(fifo)
    for expand in (expand_inputs, archive_paths):
        with pytest.raises(InputError, match="is a pipe"):
            expand([fifo])
    r = runner.invoke(app, ["convert", str(fifo), "-o", str(tmp_path / "o.mcap")])
    assert r.exit_code == 2 and "save it to a file first" in r.output, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.txt"]


def test_a_recording_and_its_processed_copy_are_not_read_together(tmp_path):
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "week.mcap"), "--duration", "3h", "--sensors", "1",
                            "--rate", "5", "--split", "hour", "--start", "2024-03-09T22:30:00Z", "-q"])
    assert r.exit_code == 0, r.output
    days = sorted(tmp_path.glob("week.*.mcap"))
    assert len(days) == 4
    r = runner.invoke(app, ["process", str(tmp_path / "week.*.mcap"), "-o", str(tmp_path / "week.est.mcap"),
                            "-e", "triad", "-q"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["evaluate", str(tmp_path / "week.*.mcap")])
    assert r.exit_code == 2
    assert "week.est.mcap" in r.output and "overlaps" in r.output and "processed copy" in r.output
    r = runner.invoke(app, ["evaluate", str(tmp_path / "week.est.mcap"), "-q"])
    assert r.exit_code == 0, r.output
    with Archive(days) as a:  # the parts of the split recording still read as one
        assert a.paths == days


# -- times ---------------------------------------------------------------------------------------------------

@given(st.datetimes(min_value=dt.datetime(2000, 1, 2), max_value=dt.datetime(2200, 1, 1)),
       st.integers(0, 999), st.sampled_from(["Z", "+00:00", "", "+02:00", "-05:30"]))
def test_iso_times_to_ns_exactly(d, extra_ns, zone):
    text = d.strftime("%Y-%m-%dT%H:%M:%S") + f".{d.microsecond:06d}{extra_ns:03d}" + zone
    offset_s = 0 if zone in ("Z", "+00:00", "") else (1 if zone[0] == "+" else -1) * (
        int(zone[1:3]) * 3600 + int(zone[4:6]) * 60)
    expect = (calendar.timegm(d.timetuple()) - offset_s) * 10**9 + d.microsecond * 1000 + extra_ns
    if expect < EARLIEST_NS:
        with pytest.raises(ParameterError, match="before 2000"):
            parse_time(text)
    else:
        assert parse_time(text) == expect
        assert parse_time(str(expect)) == expect == parse_time(expect)


def test_read_has_a_real_signature_iso_times_and_dataframes(small_archive, tmp_path):
    src, d = small_archive
    sig = inspect.signature(toolkit.read)
    assert list(sig.parameters) == ["path", "sensors", "start", "end"]
    t100 = int(d["t"][100])
    iso = dt.datetime.fromtimestamp(t100 / 1e9, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%f") + "Z"
    assert parse_time(iso) == t100  # the 10 ms grid is whole microseconds
    rec = toolkit.read(src, sensors=["A"], start=iso, end=int(d["t"][200]))
    assert rec["A"].t_ns.size == 100 and rec["A"].t_ns[0] == t100
    with pytest.raises(ParameterError, match="^start 'noon': expected ISO 8601"):
        toolkit.read(src, start="noon")
    table = rec.to_arrow()
    assert table.column_names[:3] == ["sensor", "time", "timestamp_ns"]
    assert str(table.schema.field("time").type) == "timestamp[ns, tz=UTC]"
    np.testing.assert_array_equal(table["acc_x"].to_numpy(), d["acc"][100:200, 0])
    np.testing.assert_array_equal(table["reference_qw"].to_numpy(), d["q_ref"][100:200, 0])
    pd = pytest.importorskip("pandas")
    df = rec["A"].to_pandas()
    assert isinstance(df, pd.DataFrame) and df.index.name == "time" and len(df) == 100
    assert df.index[0] == pd.Timestamp(t100, unit="ns", tz="UTC")
    pl = pytest.importorskip("polars")
    assert rec.to_polars().height == 100 and isinstance(rec.to_polars(), pl.DataFrame)


def test_evaluate_function_and_its_table(small_archive, tmp_path):
    src, _ = small_archive
    out = tmp_path / "out.mcap"
    pipeline.process(src, out, pipeline.ProcessOptions(estimators=["seed"], sensors=["A"]))
    res = toolkit.evaluate(out)
    rows = res.rows()
    assert [(r["sensor"], r["estimate"]) for r in rows] == [("A", "seed"), ("all", "seed")]
    assert rows[0]["total_rmse_deg"] == res.evaluation.sensors["A"]["seed"]["total_rmse_deg"]
    assert res.to_arrow().num_rows == 2


def test_the_package_ships_py_typed():
    from importlib import resources

    assert (resources.files("toolkit") / "py.typed").is_file()


# -- human output off a terminal -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample_processed(tmp_path_factory, sample_files) -> Path:
    from toolkit.cli.demo import DEMO_START

    d = tmp_path_factory.mktemp("sample")
    raw, est = d / "sample.mcap", d / "sample.est.mcap"
    pipeline.convert(sample_files, raw, pipeline.ConvertOptions(subject="s", start_ns=parse_time(DEMO_START)))
    pipeline.process(raw, est, pipeline.ProcessOptions(estimators=["seed", "seed:window_s=0.3,name=a_long_name_w03"]))
    return est


def test_tables_off_a_terminal_are_not_cut(sample_processed):
    r = runner.invoke(app, ["evaluate", str(sample_processed)])
    assert r.exit_code == 0, r.output
    for sensor in ("00B421AF", "00B42263", "00B4227B"):
        assert sensor in r.output
    assert "a_long_name_w03" in r.output and "…" not in r.output
    rows = [ln for ln in r.output.splitlines() if "00B421AF" in ln]
    assert len(rows) == 2 and all("±" in ln for ln in rows)  # one line per row: nothing wrapped
    r = runner.invoke(app, ["evaluate", str(sample_processed), "-q"])
    assert r.exit_code == 0 and r.output == ""


def test_info_prints_records_not_json(sample_processed):
    r = runner.invoke(app, ["info", str(sample_processed), "--verify"])
    assert r.exit_code == 0, r.output
    assert '{"' not in r.output and "{'" not in r.output
    assert "source frame: " in r.output and "verify: OK" in r.output
    assert "derived /s/00B421AF/orientation/a_long_name_w03: seed (" in r.output and "window_s=0.3" in r.output


def test_progress_lines_without_a_terminal(sample_processed, capsys):
    from toolkit.cli.progress import LogProgress

    pipeline.evaluate(sample_processed, pipeline.EvaluateOptions(progress=LogProgress(interval_s=0.0)))
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("evaluating: ") and " samples (" in lines[0]
    assert lines[-1].endswith(", done") and "(100 %)" in lines[-1]
    done = [int(ln.split(": ")[1].split(" /")[0].replace(",", "")) for ln in lines]
    assert done == sorted(done) and done[-1] > 0
