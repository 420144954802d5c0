"""``gyrofree simulate``: physical consistency of the simulated recording, determinism, gaps, disturbances, CLI.

Expected values are independent of the simulator's own formulas: gravity and the field are checked by
rotating the sensor readings back with the reference orientation (conventions.quat_rotate, not the kernel's
rotation), the angular rate by integrating it (trapezoidal quaternion integration) and by finite
differences of the reference quaternions.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.archive.quantum import SIMULATED
from toolkit.archive.reader import Archive
from toolkit.cli.main import app
from toolkit.conventions import GRAVITY, quat_angle, quat_conj, quat_mul, quat_rotate
from toolkit.errors import UserError
from toolkit.model import EventBlock, ImuBlock, OrientationBlock
from toolkit.simulate import DEFAULT_START_NS, SimConfig, Simulator, parse_duration, placement_names

QUIET = SimConfig(sensors=3, duration_s=1800.0, rate_hz=50.0, seed=3, acc_noise=0.0, gyr_noise=0.0, mag_noise=0.0)


def _collect(sim: Simulator) -> dict[str, dict[str, np.ndarray]]:
    """All blocks of a simulation concatenated per sensor."""
    parts: dict[str, dict[str, list]] = {}
    for b in sim.blocks():
        if isinstance(b, ImuBlock):
            d = parts.setdefault(b.sensor, {"t": [], "acc": [], "gyr": [], "mag": [], "q": [], "tq": []})
            d["t"].append(b.t_ns)
            d["acc"].append(b.acc)
            d["gyr"].append(b.gyr)
            d["mag"].append(b.mag)
        elif isinstance(b, OrientationBlock):
            parts[b.sensor]["q"].append(b.q)
            parts[b.sensor]["tq"].append(b.t_ns)
    return {s: {k: np.concatenate(v) for k, v in d.items()} for s, d in parts.items()}


def _first_bout(sim: Simulator) -> tuple[float, float]:
    e = sim.schedule.edges
    return float(e[1]), float(e[2])


@pytest.fixture(scope="module")
def quiet() -> tuple[Simulator, dict]:
    sim = Simulator(QUIET)
    return sim, _collect(sim)


def test_placements_and_sensor_description() -> None:
    assert placement_names(5) == ["pelvis", "torso", "femur_r", "tibia_r", "foot_r"]
    names = placement_names(20)
    assert len(set(names)) == 20
    sim = Simulator(replace(QUIET, sensors=4))
    infos = sim.sensor_infos()
    assert [s.placement for s in infos] == ["pelvis", "torso", "femur_r", "tibia_r"]
    assert all(s.channels == ("acc", "gyr", "mag") and s.orientation_sources == ("reference",) for s in infos)
    assert sim.info().start_ns == DEFAULT_START_NS == 1_704_067_200_000_000_000  # 2024-01-01T00:00:00Z


def test_recording_has_rests_and_bouts(quiet) -> None:
    sim, data = quiet
    t = np.arange(QUIET.n_samples) / QUIET.rate_hz
    _, _, env = sim.schedule.locate(t)
    assert 0.05 < np.mean(env > 0) < 0.95  # both rests and activity in half an hour
    acc = data["femur_r"]["acc"]
    dev = np.abs(np.linalg.norm(acc, axis=1) - GRAVITY)
    assert dev[env > 0.5].max() > 1.0  # linear acceleration during activity
    assert np.linalg.norm(data["femur_r"]["gyr"][env > 0.5], axis=1).max() > 1.0  # rad/s


def test_gravity_at_rest(quiet) -> None:
    sim, data = quiet
    t = np.arange(QUIET.n_samples) / QUIET.rate_hz
    _, _, env = sim.schedule.locate(t)
    rest = env == 0
    assert rest.sum() > 10_000
    for d in data.values():
        acc, q = d["acc"][rest], d["q"][rest]
        np.testing.assert_allclose(np.linalg.norm(acc, axis=1), GRAVITY, atol=1e-9)
        np.testing.assert_allclose(quat_rotate(q, acc), np.tile([0.0, 0.0, GRAVITY], (acc.shape[0], 1)), atol=1e-9)
        np.testing.assert_allclose(d["gyr"][rest], 0.0, atol=1e-6)


def test_gravity_at_rest_with_noise() -> None:
    cfg = replace(QUIET, sensors=1, acc_noise=0.02)
    sim = Simulator(cfg)
    d = _collect(sim)["pelvis"]
    _, _, env = sim.schedule.locate(np.arange(cfg.n_samples) / cfg.rate_hz)
    resid = quat_rotate(d["q"][env == 0], d["acc"][env == 0]) - [0.0, 0.0, GRAVITY]
    n = resid.shape[0]
    np.testing.assert_allclose(resid.std(axis=0), 0.02, rtol=0.05)  # the configured white noise
    np.testing.assert_allclose(resid.mean(axis=0), 0.0, atol=5 * 0.02 / math.sqrt(n))


def test_magnetic_field_and_dip(quiet) -> None:
    _, data = quiet
    dip = math.radians(65.0)
    for d in data.values():
        m = quat_rotate(d["q"], d["mag"])
        np.testing.assert_allclose(m, np.tile([0.0, math.cos(dip), -math.sin(dip)], (m.shape[0], 1)), atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(d["mag"], axis=1), 1.0, atol=1e-9)
        measured_dip = np.degrees(np.arctan2(-m[:, 2], np.hypot(m[:, 0], m[:, 1])))
        np.testing.assert_allclose(measured_dip, 65.0, atol=1e-6)


def test_gyro_integrates_to_reference() -> None:
    cfg = replace(QUIET, sensors=4, rate_hz=400.0)
    sim = Simulator(cfg)
    b0, b1 = _first_bout(sim)
    i0, i1 = int(b0 * cfg.rate_hz) - 100, int(min(b1, b0 + 60.0) * cfg.rate_hz)
    m = sim.models[3]  # tibia: the largest swing
    c = sim.compute(m, i0, i1 - i0)
    q_ref, w = c["q"], c["gyr"]
    dt = 1.0 / cfg.rate_hz
    # Trapezoidal rule on the body rate, one rotation per step: q_{k+1} = q_k ⊗ exp(½(ω_k + ω_{k+1}) dt).
    wm = 0.5 * (w[:-1] + w[1:]) * dt
    ang = np.linalg.norm(wm, axis=1)
    step = np.concatenate([np.cos(ang / 2)[:, None], wm * (np.sinc(ang / (2 * np.pi)) / 2)[:, None]], axis=1)
    q = q_ref[0].copy()
    est = np.empty_like(q_ref)
    est[0] = q
    for k in range(step.shape[0]):  # a test oracle, deliberately the plainest possible integration
        q = quat_mul(q, step[k])
        est[k + 1] = q
    err = np.degrees(quat_angle(quat_mul(quat_conj(q_ref), est)))
    travelled = np.degrees(np.sum(ang))
    assert travelled > 300.0  # the sensor really moved
    assert err.max() < 0.5
    # Second method: the body rate from finite differences of the reference, 2·log(q_{k-1}* q_{k+1}) / 2dt.
    rel = quat_mul(quat_conj(q_ref[:-2]), q_ref[2:])
    rel = np.where(rel[:, :1] < 0, -rel, rel)
    half = np.arccos(np.clip(rel[:, 0], -1, 1))
    axis = rel[:, 1:] / np.where(np.sin(half) > 1e-15, np.sin(half), 1.0)[:, None]
    w_fd = axis * (2 * half / (2 * dt))[:, None]
    np.testing.assert_allclose(w_fd, w[1:-1], atol=2e-3 * max(1.0, np.abs(w).max()))


def test_deterministic_and_independent_of_block_and_window_size() -> None:
    cfg = SimConfig(sensors=2, duration_s=200.0, rate_hz=50.0, seed=11, gaps=True, disturbance=True,
                    drop_probability=0.05, outage_every_s=60.0, disturbance_every_s=60.0)
    a = _collect(Simulator(cfg))
    b = _collect(Simulator(replace(cfg, block_s=2.7, window_samples=333, workers=2)))
    c = _collect(Simulator(cfg))
    d = _collect(Simulator(replace(cfg, seed=12)))
    for s in a:
        for k in a[s]:
            np.testing.assert_array_equal(a[s][k], b[s][k])
            np.testing.assert_array_equal(a[s][k], c[s][k])
    assert not np.array_equal(a["pelvis"]["acc"][:100], d["pelvis"]["acc"][:100])


def test_gaps_are_absent_time() -> None:
    cfg = SimConfig(sensors=2, duration_s=1200.0, seed=5, gaps=True, drop_probability=0.01, outage_every_s=300.0)
    sim = Simulator(cfg)
    data = _collect(sim)
    grid = cfg.start_ns + np.rint(np.arange(cfg.n_samples) * (1e9 / cfg.rate_hz)).astype(np.int64)
    for name, d in data.items():
        t = d["t"]
        assert np.all(np.diff(t) > 0)
        assert np.all(np.isin(t, grid))
        np.testing.assert_array_equal(t, d["tq"])
        m = next(mm for mm in sim.models if mm.name == name)
        ts = (t - cfg.start_ns) / 1e9
        for s0, s1 in zip(m.out_start, m.out_end, strict=True):
            assert not np.any((ts >= s0) & (ts < s1 - 1e-9))
        outage = sum(min(e, cfg.duration_s) - s for s, e in zip(m.out_start, m.out_end, strict=True))
        expected_missing = outage * cfg.rate_hz + 0.01 * (cfg.n_samples - outage * cfg.rate_hz)
        assert abs((cfg.n_samples - t.size) - expected_missing) < 5 * math.sqrt(0.01 * cfg.n_samples) + 2
    no_gaps = _collect(Simulator(replace(cfg, gaps=False)))
    assert all(d["t"].size == cfg.n_samples for d in no_gaps.values())


def test_disturbances_perturb_the_field_only_inside_events() -> None:
    cfg = replace(QUIET, sensors=1, duration_s=3600.0, disturbance=True, disturbance_every_s=600.0)
    sim = Simulator(cfg)
    events = [b for b in sim.blocks() if isinstance(b, EventBlock)]
    d = _collect(sim)["pelvis"]
    assert events and all(e.track == "disturbance" and e.sensor == "pelvis" for e in events)
    start = np.concatenate([e.start_ns for e in events])
    end = np.concatenate([e.end_ns for e in events])
    assert start.size == sim.models[0].dist_start.size >= 2
    inside = np.zeros(d["t"].size, bool)
    for s, e in zip(start, end, strict=True):
        inside |= (d["t"] >= s) & (d["t"] < e)
    m = quat_rotate(d["q"], d["mag"])
    dev = np.linalg.norm(m - sim.field, axis=1)
    assert dev[~inside].max() < 1e-9
    assert dev[inside].max() > 0.1


def test_no_motion_leaks_into_rest_at_block_seams() -> None:
    # The orientation is continuous across rest/bout boundaries: no step larger than the motion allows.
    sim = Simulator(QUIET)
    q = _collect(sim)["femur_r"]["q"]
    steps = np.degrees(quat_angle(quat_mul(quat_conj(q[:-1]), q[1:])))
    assert steps.max() < 20.0  # deg per 20 ms: ≤ 1000 deg/s


@given(st.integers(0, 9), st.integers(0, 23), st.integers(0, 59), st.integers(0, 59))
def test_parse_duration(d: int, h: int, m: int, s: int) -> None:
    text = "".join(f"{v}{u}" for v, u in ((d, "d"), (h, "h"), (m, "m"), (s, "s")) if v) or "0s"
    assert parse_duration(text) == d * 86400 + h * 3600 + m * 60 + s


def test_parse_duration_rejects_junk() -> None:
    assert parse_duration("1.5h") == 5400.0
    assert parse_duration("90") == 90.0
    for bad in ("", "abc", "3 parsecs", "1h2x"):
        with pytest.raises(UserError):
            parse_duration(bad)


def test_cli_writes_archive(tmp_path) -> None:
    out = tmp_path / "sim.mcap"
    r = CliRunner().invoke(app, ["simulate", "-o", str(out), "--sensors", "2", "--duration", "2m", "--seed", "4",
                                 "--disturbance", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["outputs"] == [str(out)] and summary["samples"] == 2 * 120 * 50
    with Archive(out) as a:
        assert a.sensor_names == ["pelvis", "torso"]
        assert a.info.start_ns == DEFAULT_START_NS
        imu = a.read_imu("torso")
        assert len(imu) == 6000 and imu.t_ns[0] == DEFAULT_START_NS
        assert imu.t_ns[-1] == DEFAULT_START_NS + 5999 * 20_000_000
        ref = a.read_orientation("torso", "reference")
        np.testing.assert_array_equal(ref.t_ns, imu.t_ns)
        direct = _collect(Simulator(SimConfig(sensors=2, duration_s=120.0, seed=4, disturbance=True)))["torso"]
        # simulate stores at its quantum (toolkit.archive.quantum.SIMULATED): within half a quantum
        for k in ("acc", "gyr", "mag"):
            half = 0.5 * 10.0 ** -SIMULATED.limit(k)
            assert np.max(np.abs(getattr(imu, k) - direct[k])) <= half * (1 + 1e-9)
        assert np.max(np.abs(ref.q - direct["q"])) <= 0.5e-7 * (1 + 1e-9)
    again = CliRunner().invoke(app, ["simulate", "-o", str(out), "--duration", "10s", "--quiet"])
    assert again.exit_code == 2 and "exists" in again.output
    bad = CliRunner().invoke(app, ["simulate", "-o", str(tmp_path / "x.mcap"), "--duration", "soon"])
    assert bad.exit_code == 2 and "duration" in bad.output
