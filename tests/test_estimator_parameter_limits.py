"""Estimator parameters that used to crash ``gyrofree process`` with a traceback (exit 1) or abort the process
(VQF's C++ assertion, exit 134) are refused up front with the parameter's name, exit status 2 and no output.

Each spec below was found by an adversarial sweep of every numeric parameter over 1e308, 1e9, 1e-300, 0 and
text; the comment says what happened before the check existed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.estimators_data import xsens_trial
from typer.testing import CliRunner

from toolkit.cli.main import app
from toolkit.estimators.base import MAX_SPAN_SAMPLES, span_samples
from toolkit.estimators.gyrofree import GyroFree, estimate_array

REFUSED = [
    ("seed:window_s=1e308", "window_s"),  # OverflowError: cannot convert float infinity to integer
    ("seed:window_s=1e9", "window_s"),  # MemoryError: 2.18 TiB for the sliding-average ring
    ("seed:window_s=true", "must be a number"),  # read as 1 sample
    ("gyrofree:window_s=1e9", "window_s + lag_s"),  # MemoryError: 1.46 TiB
    ("gyrofree:lag_s=1e308", "window_s + lag_s"),  # OverflowError
    ("gyrofree:init_s=1e308", "init_s"),  # OverflowError
    ("gyrofree:lever_window_s=1e308", "lever_window_s"),  # OverflowError
    ("gyrofree:node_rate_hz=1e-300", "node_rate_hz"),  # numba: Int value is too large
    ("gyrofree:acc_gate=1e-300", "acc_gate"),  # ZeroDivisionError in the compiled forward filter
    ("gyrofree:mag_gate=1e-300", "mag_gate"),  # ZeroDivisionError
    ("gyrofree:g=0", "g must be > 0"),  # ZeroDivisionError
    ("gyrofree:g=abc", "must be a number"),  # ValueError: could not convert string to float
    ("zerophase:g=abc", "must be a number"),  # ValueError
    ("zerophase:sigma_acc_s=1e9", "sigma_acc_s"),  # MemoryError
    ("zerophase:dip_init_s=1e308", "dip_init_s"),  # OverflowError
    ("vqf:tau_acc=0", "tau_acc"),  # vqf.cpp: Assertion `tau > 0' failed (SIGABRT, exit 134)
    ("vqf:tau_acc=-1", "tau_acc"),
    ("gyrofree:dip_deg=1e308", "dip_deg must be from -90 to 90"),  # accepted: the field model made of it
    ("gyrofree:field=-1", "field must be a magnitude > 0"),
    ("zerophase:dip_deg=-91", "dip_deg must be from -90 to 90"),
    ("vqf:use_mag=abc", "use_mag must be true or false"),  # taken as truthy text: mag used, silently
    ("vqf:use_mag=0", "use_mag must be true or false"),
]


@pytest.mark.parametrize(("spec", "message"), REFUSED)
def test_absurd_estimator_parameters_are_refused_by_name(small_archive: tuple[Path, dict], tmp_path: Path,
                                                         spec: str, message: str) -> None:
    src, _ = small_archive
    out = tmp_path / "bad.mcap"
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "--sensor", "A", "-e", spec, "-j", "1"])
    assert r.exit_code == 2, r.output
    assert message in r.output and spec.split(":")[0] in r.output
    assert "Traceback" not in r.output
    assert not list(tmp_path.glob("bad.mcap*"))


def test_span_samples_counts_and_refuses_beyond_the_limit() -> None:
    assert span_samples("x", "window_s", 0.25, 100.0) == 25
    assert span_samples("x", "window_s", MAX_SPAN_SAMPLES / 50.0, 50.0) == MAX_SPAN_SAMPLES
    for bad in (MAX_SPAN_SAMPLES / 50.0 + 1.0, float("inf"), float("nan"), -1.0):
        with pytest.raises(ValueError, match="window_s"):
            span_samples("x", "window_s", bad, 50.0)


def test_a_huge_noise_sigma_is_no_overflow_but_an_ignored_measurement() -> None:
    # sigma_acc = 1e308 squares to inf (it raised OverflowError): the accelerometer then weighs nothing,
    # exactly as sigma_acc = inf does
    d = xsens_trial()
    acc, mag = d["acc"][:600], d["mag"][:600]
    huge = estimate_array(acc, mag, 100.0, sigma_acc=1e308)
    np.testing.assert_array_equal(huge, estimate_array(acc, mag, 100.0, sigma_acc=float("inf")))
    GyroFree(100.0, sigma_mag=1e308)  # constructs


def test_the_defaults_and_the_largest_accepted_spans_still_construct() -> None:
    GyroFree(100.0)
    GyroFree(100.0, window_s=MAX_SPAN_SAMPLES / 100.0 - 10.0, lag_s=10.0, init_s=MAX_SPAN_SAMPLES / 100.0,
             acc_gate=0.0, mag_gate=1e-6, tau_w_s=1e9)
