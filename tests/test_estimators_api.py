"""The notebook API: toolkit.estimate and toolkit.read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.estimators_data import xsens_trial
from helpers.small_archive import N, build
from helpers.stored_estimates import assert_stored_at

import toolkit
from toolkit.estimators.seed import Seed
from toolkit.estimators.triad import acc_mag_quaternion
from toolkit.processing import process


def test_estimate_matches_estimators() -> None:
    d = xsens_trial()
    q = toolkit.estimate("seed", d["acc"], d["mag"], 100.0, window_s=0.2)
    assert q.shape == (len(d["acc"]), 4)
    np.testing.assert_array_equal(q, Seed(100.0, window_s=0.2).update(np.arange(len(q)), d["acc"], d["mag"], None))
    np.testing.assert_array_equal(toolkit.estimate("triad", d["acc"], d["mag"], 100.0),
                                  acc_mag_quaternion(d["acc"], d["mag"]))
    q9 = toolkit.estimate("vqf", d["acc"], d["mag"], 100.0, gyr=d["gyr"])
    q6 = toolkit.estimate("vqf", d["acc"], None, 100.0, gyr=d["gyr"])
    assert np.isfinite(q9).all() and np.isfinite(q6).all() and not np.allclose(q9, q6)


def test_estimate_times_only_where_read() -> None:
    """``seed`` does not read the times (``reads_time`` False: its window counts samples), so the API makes
    no time axis for it and given times change nothing; given times are still checked."""
    d = xsens_trial()
    assert not Seed.reads_time and toolkit.estimators.registry.get("vqf").reads_time
    q = toolkit.estimate("seed", d["acc"], d["mag"], 100.0)
    t = np.cumsum(np.full(len(q), 7_000_000, dtype=np.int64))
    np.testing.assert_array_equal(toolkit.estimate("seed", d["acc"], d["mag"], 100.0, t_ns=t), q)
    with pytest.raises(ValueError, match="t_ns must have"):
        toolkit.estimate("seed", d["acc"], d["mag"], 100.0, t_ns=t[:-1])


def test_estimate_refuses_clearly() -> None:
    d = xsens_trial()
    with pytest.raises(ValueError, match="needs gyr, acc; gyr is missing"):
        toolkit.estimate("vqf", d["acc"], d["mag"], 100.0)
    with pytest.raises(ValueError, match="mag is missing"):
        toolkit.estimate("seed", d["acc"], None, 100.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        toolkit.estimate("seed", d["acc"][:, :2], d["mag"], 100.0)
    with pytest.raises(ValueError, match="rows"):
        toolkit.estimate("seed", d["acc"], d["mag"][:10], 100.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        toolkit.estimate("seed", d["acc"], d["mag"], 100.0, window=3)


def test_read_gives_arrays_per_sensor(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    d = build(src)
    out = tmp_path / "out.mcap"
    process(src, out, [("seed", {})], sensors=["A"])
    rec = toolkit.read(out)
    assert sorted(rec) == ["A", "B"]
    a, b = rec["A"], rec["B"]
    assert a.fs == 100.0 and a.t_ns.shape == (N,)
    np.testing.assert_array_equal(a.t_ns, d["t"])
    np.testing.assert_array_equal(a.acc, d["acc"])
    np.testing.assert_array_equal(a.mag, d["mag"])
    assert b.mag is None and b.gyr is not None
    assert sorted(a.orientation) == ["reference", "seed"]
    assert_stored_at(a.orientation["seed"].q, toolkit.estimate("seed", a.acc, a.mag, a.fs))  # at process's 1e-7
    assert a.t_s[0] == 0.0 and a.t_s[-1] == pytest.approx((N - 1) * 0.01 + 0.05)
    window = toolkit.read(out, sensors=["A"], start=int(d["t"][100]), end=int(d["t"][200]))
    assert list(window) == ["A"] and window["A"].t_ns.size == 100
