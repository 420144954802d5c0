"""Numeric options and times outside what gyrofree can represent are refused with the range (issue 14,
class 3, CLI and simulate side).

``inf``, ``nan``, ``1e300``, negative counts, dates past 2262: every command refuses them before any work,
naming the option and the accepted range, instead of looping forever (``simulate --duration inf``),
overflowing int64 nanoseconds or failing deep inside with a traceback.
"""

from __future__ import annotations

import datetime as dt
import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit import limits
from toolkit.cli.main import app
from toolkit.conventions import EARLIEST_NS, LATEST_NS, parse_time
from toolkit.errors import UserError
from toolkit.simulate import SimConfig, Simulator, check_config, parse_duration

# (command, flag, parameter name in limits.BY_PARAMETER, a float option?)
OPTIONS = [
    ("convert", "--rate", "rate", True), ("simulate", "--rate", "rate", True),
    ("simulate", "--sensors", "sensors", False), ("simulate", "--seed", "seed", False),
    ("simulate", "--dip", "dip", True), ("simulate", "--workers", "workers", False),
    ("process", "--workers", "workers", False), ("view", "--window", "window", True),
    ("view", "--overview-interval", "overview_interval", True), ("view", "--web-port", "web_port", False),
    ("view", "--grpc-port", "grpc_port", False), ("evaluate", "--max-lag", "max_lag_s", True),
]
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([math.inf, -math.inf, math.nan, 1e300, -1e300, 1e309, 0.0, -0.0, 5e-324]))
INTS = st.one_of(st.integers(-(2**70), 2**70), st.sampled_from([0, -1, 2**63, 2**64]))


def _args(command: str, flag: str, value: str, tmp: str) -> list[str]:
    missing = f"{tmp}/missing.mcap"
    return {"convert": ["convert", f"{tmp}/missing.txt", "-o", f"{tmp}/o.mcap", flag, value],
            "simulate": ["simulate", "-o", f"{tmp}/no-folder/o.mcap", "--duration", "1s", flag, value],
            "process": ["process", missing, "-o", f"{tmp}/o.mcap", flag, value],
            "view": ["view", missing, "--rrd", f"{tmp}/o.rrd", flag, value],
            "evaluate": ["evaluate", missing, flag, value]}[command]


@settings(max_examples=150, deadline=None)
@given(option=st.sampled_from(OPTIONS), f=FLOATS, i=INTS)
def test_numeric_options_outside_their_range_are_refused_with_it(tmp_path_factory, option, f, i):
    command, flag, name, is_float = option
    value = f if is_float else i
    text = repr(value) if is_float else str(value)
    tmp = str(tmp_path_factory.getbasetemp())
    r = CliRunner().invoke(app, _args(command, flag, text, tmp))
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    accepted = limits.BY_PARAMETER[name]
    if "Invalid value for" in r.output:  # typer's own check (min=) came first: it names the option too
        assert f"'{flag}'" in r.output, r.output
    elif not accepted.holds(float(value) if is_float else value):
        assert f"{flag} " in r.output and "outside the accepted range" in r.output, r.output
        assert accepted.text() in r.output
    else:
        assert "accepted range" not in r.output, r.output  # refused later: the input does not exist


@settings(max_examples=100, deadline=None)
@given(sensors=INTS, rate=FLOATS, duration=FLOATS, dip=FLOATS)
def test_simulation_configs_are_checked_before_anything_runs(sensors, rate, duration, dip):
    cfg = SimConfig(sensors=sensors, rate_hz=rate, duration_s=duration, dip_deg=dip)
    ok = (limits.SENSORS.holds(sensors) and limits.RATE_HZ.holds(rate) and limits.DURATION_S.holds(duration)
          and limits.DIP_DEG.holds(dip) and rate * duration >= 1
          and cfg.start_ns + math.ceil(duration) * 10**9 <= LATEST_NS)
    if ok:
        check_config(cfg)
    else:
        with pytest.raises(UserError, match="accepted range|holds no sample|int64"):
            Simulator(cfg)


def test_an_infinite_simulation_is_refused_not_run():
    r = CliRunner().invoke(app, ["simulate", "-o", "never.mcap", "--duration", "inf"])
    assert r.exit_code == 2 and "400 days" in r.output, r.output
    assert parse_duration("1e400") == math.inf  # parsed, then refused by the range above


@settings(max_examples=200, deadline=None)
@given(when=st.datetimes(min_value=dt.datetime(1, 1, 2), max_value=dt.datetime(9999, 12, 30),
                         timezones=st.sampled_from([dt.UTC, dt.timezone(dt.timedelta(hours=14)),
                                                    dt.timezone(dt.timedelta(hours=-12))])))
def test_times_outside_int64_ns_are_refused_with_the_range(when):
    text = when.isoformat()
    ns = (when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)) // dt.timedelta(microseconds=1) * 1000
    if EARLIEST_NS <= ns <= LATEST_NS:
        assert parse_time(text) == ns
    else:
        with pytest.raises(UserError, match="2262-04-11"):
            parse_time(text)


@settings(max_examples=100, deadline=None)
@given(value=st.one_of(st.integers(-(10**30), 10**30).map(str), FLOATS.map(repr),
                       st.sampled_from(["inf", "-inf", "nan", "1e300", "1e309", "9" * 40, "-" + "9" * 40])))
@example(value=str(LATEST_NS - 10**9 + 1))  # a start in range whose 1-s run would end past 2262
def test_start_times_as_numbers_never_wrap(tmp_path_factory, value):
    tmp = str(tmp_path_factory.getbasetemp())
    r = CliRunner().invoke(app, ["simulate", "-o", f"{tmp}/no-folder/o.mcap", "--duration", "1s", "--start", value])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    if value.lstrip("-").isdigit() and EARLIEST_NS <= int(value) <= LATEST_NS - 10**9:
        assert "does not exist" in r.output, r.output  # accepted; refused for the missing folder
    else:
        assert "--start" in r.output, r.output
