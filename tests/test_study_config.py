"""``study.toml``: every bad key is a StudyConfigError naming the file and the key; the CLI exits 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli.main import app
from toolkit.study.config import StudyConfigError, load_study

GOOD = """\
[study]
name = "ward"

[defaults]
format = "generic-csv"
mapping = "raw/mapping.toml"
estimators = ["seed:window_s=0.2"]

[[recording]]
subject = "S01"
session = "week1"
inputs = ["raw/S01/*.csv"]
start = "2024-03-04T08:00:00Z"
"""


@pytest.fixture
def study(tmp_path: Path) -> Path:
    (tmp_path / "raw" / "S01").mkdir(parents=True)
    (tmp_path / "raw" / "S01" / "a.csv").write_text("t,ax\n0,1\n")
    (tmp_path / "raw" / "mapping.toml").write_text("[time]\n")
    (tmp_path / "study.toml").write_text(GOOD)
    return tmp_path


def test_good_study_is_read(study: Path) -> None:
    s = load_study(study)
    assert s.name == "ward"
    (r,) = s.recordings
    assert (r.subject, r.session, r.format) == ("S01", "week1", "generic-csv")
    assert r.inputs == ((study / "raw" / "S01" / "a.csv").resolve(),)
    assert r.mapping == (study / "raw" / "mapping.toml").resolve()
    assert r.start_ns == 1_709_539_200 * 10**9  # 2024-03-04T08:00:00Z, by hand: 19786 days * 86400 + 8 h
    assert r.estimator_specs() == [("seed", {"window_s": 0.2})]
    assert r.split == "day"


def test_format_names_are_the_converters_own() -> None:
    """``CONVERTER_MODULES`` names each module by the format the module itself registers."""
    from converters import registry

    found = {name: type(conv).__module__ for name, conv in registry.converters().items()}
    assert found == {name: f"converters.{module}" for name, module in registry.CONVERTER_MODULES.items()}


def test_reading_a_study_imports_no_converter(study: Path) -> None:
    """The format is checked by name: the converters (and what they import) load in the tasks, not here."""
    import subprocess
    import sys

    code = ("import sys; from toolkit.study.config import load_study; load_study(sys.argv[1]); "
            "print(sorted(m for m in sys.modules if m.startswith('converters.')))")
    out = subprocess.run([sys.executable, "-c", code, str(study)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['converters.registry']"


@pytest.mark.parametrize(("old", "new", "key", "says"), [
    ('session = "week1"', 'session = "week1"\ncolour = "red"', "recording[0].colour", "unknown key"),
    ('[defaults]', '[defaults]\nspeed = 3', "defaults.speed", "unknown key"),
    ('raw/S01/*.csv', 'raw/S02/*.csv', "recording[0].inputs", "no file matches"),
    ('2024-03-04T08:00:00Z', '4 March 2024', "recording[0].start", "ISO 8601"),
    ('2024-03-04T08:00:00Z', '1970-01-02T00:00:00Z', "recording[0].start", "2000"),
    ('"seed:window_s=0.2"', '"seed:size=3"', "defaults.estimators", "unknown parameter"),
    ('"seed:window_s=0.2"', '"kalman9"', "defaults.estimators", "kalman9"),
    ('"seed:window_s=0.2"', '"seed:window_s=1e9"', "defaults.estimators", "window_s"),
    ('"seed:window_s=0.2"', '"vqf:tau_acc=-1"', "defaults.estimators", "tau_acc"),
    ('format = "generic-csv"', 'format = "generic_csv"', "defaults.format", "expected auto or one of apdm, broad"),
    ('format = "generic-csv"', 'format = "xls"', "defaults.format", "xls"),
    ('mapping = "raw/mapping.toml"', 'mapping = "raw/nothing.toml"', "defaults.mapping", "no such file"),
    ('subject = "S01"', 'subject = "S 01"', "recording[0].subject", "expected a name"),
    ('name = "ward"', 'title = "ward"', "study.title", "unknown key"),
    ('inputs = ["raw/S01/*.csv"]', 'inputs = ["../*.csv"]', "recording[0].inputs", "inside the study folder"),
    ('[study]', '[study\n', "syntax", "line"),
])
def test_bad_key_names_file_and_key(study: Path, old: str, new: str, key: str, says: str) -> None:
    text = GOOD.replace(old, new, 1)
    assert text != GOOD
    (study / "study.toml").write_text(text)
    with pytest.raises(StudyConfigError) as e:
        load_study(study)
    assert e.value.key == key
    assert str(e.value).startswith(f"{study / 'study.toml'}: {key}: ")
    assert says in str(e.value)


def test_duplicate_recording_is_refused(study: Path) -> None:
    (study / "study.toml").write_text(GOOD + GOOD[GOOD.index("[[recording]]"):])
    with pytest.raises(StudyConfigError, match=r"recording\[1\]\.session: S01/week1 appears twice"):
        load_study(study)


@pytest.mark.parametrize("command", ["run", "catalog", "report"])
def test_cli_exit_2_without_traceback(study: Path, command: str) -> None:
    (study / "study.toml").write_text(GOOD.replace("raw/S01/*.csv", "raw/none/*.csv"))
    r = CliRunner().invoke(app, ["study", command, str(study)])
    assert r.exit_code == 2, r.output
    assert "recording[0].inputs" in r.output and "no file matches" in r.output
    assert "Traceback" not in r.output


def test_cli_missing_study_toml(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["study", "run", str(tmp_path)])
    assert r.exit_code == 2
    assert "study.toml" in r.output


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALUES = st.one_of(st.text(max_size=12), st.integers(-5, 10**6), st.floats(allow_nan=True), st.booleans(),
                    st.lists(st.text(max_size=6), max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["subject", "session", "inputs", "format", "mapping", "placement", "start", "rate",
                            "global_frame", "estimators", "reference", "split", "colour"]), value=_VALUES)
def test_any_value_is_read_or_refused_by_key(study: Path, key: str, value: object) -> None:
    """Whatever a [[recording]] key holds, the study is read or refused with a StudyConfigError naming that
    key (never another exception)."""
    import json

    toml_value = json.dumps(value) if not isinstance(value, float) or value == value else "nan"
    if isinstance(value, float) and value in (float("inf"), float("-inf")):
        toml_value = "inf" if value > 0 else "-inf"
    if isinstance(value, bool):
        toml_value = "true" if value else "false"
    head, rec = GOOD.split("[[recording]]\n")
    rec = "".join(line for line in rec.splitlines(keepends=True) if not line.startswith(f"{key} = "))
    (study / "study.toml").write_text(f"{head}[[recording]]\n{key} = {toml_value}\n{rec}")
    try:
        load_study(study)
    except StudyConfigError as e:
        assert e.key in (f"recording[0].{key}", "syntax"), e
