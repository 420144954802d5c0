"""``write_rrd`` on a synthetic trial whose every logged value is known in closed form; the .rrd is read back."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from helpers.view_archives import ERR_DEG, GAP, OMEGA, PERIOD_NS, START_NS, write_trial
from helpers.view_rrd import Rrd

from toolkit.view import ViewOptions, write_rrd, write_rrds
from toolkit.view.blueprint import PAUSED
from toolkit.view.body import SEGMENTS
from toolkit.view.serve import rerun_executable

S = 10**9


@pytest.fixture(autouse=True)
def _strict() -> None:
    rr.set_strict_mode(True)


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_trial(tmp_path_factory.mktemp("view") / "trial.mcap")


@pytest.fixture(scope="module")
def rrd(trial: Path) -> Rrd:
    rr.set_strict_mode(True)
    out = write_rrd([trial], trial.with_suffix(".rrd"))
    return Rrd(out)


def test_entities(rrd: Rrd) -> None:
    expected = {f"/signals/S{i}/{ch}" for i in range(3) for ch in ("acc", "gyr", "mag")}
    expected |= {f"/world/{src}/S{i}" for i in range(3) for src in ("reference", "seed")}
    expected |= {f"/world/{src}/S{i}/box" for i in range(3) for src in ("reference", "seed")}
    expected |= {f"/errors/S{i}/seed/{p}" for i in range(3) for p in ("total", "heading", "inclination")}
    expected |= {"/world/legend/sensors", "/world/legend/sources", "/body/legend", "/overview/events/all/labels"}
    expected |= {"/body/reference", "/body/seed", "/events/gaps", "/events/labels", "/overview/gaps"}
    expected |= {f"/overview/coverage/S{i}" for i in range(3)}
    expected |= {f"/overview/signals/S{i}/{ch}_norm" for i in range(3) for ch in ("acc", "gyr", "mag")}
    expected |= {f"/overview/errors/S{i}/seed/{p}" for i in range(3) for p in ("total", "heading", "inclination")}
    assert expected <= rrd.entities
    assert all("error" in e for e in rrd.entities if e.startswith("/errors") or "/errors/" in e)


def test_row_counts(rrd: Rrd) -> None:
    # 6000 samples; S1 misses 300 of them and gets one NaN row to break its lines.
    assert rrd.rows("/signals/S0/acc") == 6000
    assert rrd.rows("/signals/S1/gyr") == 6000 - 300 + 1
    assert rrd.rows("/errors/S1/seed/total") == 6000 - 300 + 1
    # 3-D boxes at 25 Hz: the first sample of every 40-ms bin; S1's gap [20 s, 23 s) empties 75 bins.
    assert rrd.rows("/world/reference/S0") == 1500
    assert rrd.rows("/world/seed/S1") == 1500 - 75
    # Body at 20 Hz (1200 instants); instants 20.05 ... 22.95 s have no S1 (femur_r) sample within 15 ms.
    assert rrd.rows("/body/reference") == 1200 - 59


def test_signal_values(rrd: Rrd) -> None:
    t, mag = rrd.scalars("/signals/S2/mag")
    k = 1234
    assert t[k] == START_NS + k * PERIOD_NS
    th = OMEGA[2] * k / 100.0
    # A yaw by th turns the global field (0, 0.5, -sqrt(.75)) into the sensor frame by Rz(th)^T.
    np.testing.assert_allclose(mag[k], [0.5 * np.sin(th), 0.5 * np.cos(th), -np.sqrt(0.75)], atol=1e-12)
    t, gyr = rrd.scalars("/signals/S0/gyr")
    np.testing.assert_array_equal(gyr[:, 2], np.full(6000, OMEGA[0]))
    names = rrd.static_value("/signals/S0/acc", "SeriesLines:names")
    assert names == ["acc x [m/s²]", "acc y [m/s²]", "acc z [m/s²]"]
    assert len(set(rrd.static_value("/signals/S0/acc", "SeriesLines:colors"))) == 3


def test_gap_breaks_lines_and_is_an_event(rrd: Rrd) -> None:
    t, acc = rrd.scalars("/signals/S1/acc")
    last_before = START_NS + (GAP[0] - 1) * PERIOD_NS
    nan_rows = np.flatnonzero(np.isnan(acc).all(axis=1))
    assert nan_rows.size == 1
    assert t[nan_rows[0]] == last_before + PERIOD_NS
    assert t[nan_rows[0] + 1] == START_NS + GAP[1] * PERIOD_NS
    te, text = rrd.column("/events/gaps", "TextLog:text")
    assert te.tolist() == [last_before]
    assert text == [["S1: gap of 3.010 s (300 samples missing)"]]
    _, et = rrd.column("/errors/S1/seed/heading", "Scalars:scalars")
    assert sum(1 for row in et if all(x is None or x != x for x in row)) == 1


def test_error_values(rrd: Rrd) -> None:
    # The estimate is the reference turned 5 deg about the global x axis: all inclination, no heading.
    for i in range(3):
        for part, want in (("total", ERR_DEG), ("heading", 0.0), ("inclination", ERR_DEG)):
            _, e = rrd.scalars(f"/errors/S{i}/seed/{part}")
            assert e.shape[1] == 1
            np.testing.assert_allclose(e[np.isfinite(e)], want, atol=1e-6)
    assert rrd.static_value("/errors/S0/seed/total", "SeriesLines:names") == ["seed total [deg]"]
    assert rrd.static_value("/errors/S0/seed/inclination", "SeriesLines:names") == ["seed inclination [deg]"]


def test_orientation_transforms(rrd: Rrd) -> None:
    t, q = rrd.column("/world/reference/S2", "Transform3D:quaternion")
    k = int(np.searchsorted(t, START_NS + 10 * S))
    assert t[k] == START_NS + 10 * S
    half = OMEGA[2] * 10 / 2
    np.testing.assert_allclose(q[k][0], [0.0, 0.0, np.sin(half), np.cos(half)], atol=1e-7)  # Rerun: x, y, z, w
    _, tr = rrd.column("/world/seed/S2", "Transform3D:translation")
    np.testing.assert_allclose(tr[0][0], [0.8, 0.4, 0.0], atol=1e-7)  # sensor 2 along x, source 1 along y
    # Boxes carry no labels; the columns are named once, in front of the grid, with the placement first.
    assert "Boxes3D:labels" not in {n for b in rrd.static["/world/reference/S1/box"] for n in b.schema.names}
    assert rrd.static_value("/world/legend/sensors", "Points3D:labels") == ["pelvis (S0)", "femur_r (S1)",
                                                                           "torso (S2)"]
    assert rrd.static_value("/world/legend/sources", "Points3D:labels") == ["reference", "seed"]
    # No two boxes can touch whatever their orientation: the pitch is more than twice the half diagonal.
    from toolkit.view.orientation import BOX_HALF_SIZES, SPACING_M
    assert SPACING_M > 2 * np.linalg.norm(BOX_HALF_SIZES)


def test_body_follows_the_torso_sensor(rrd: Rrd) -> None:
    t, strips = rrd.column("/body/reference", "LineStrips3D:strips")
    k = int(np.searchsorted(t, START_NS + 2 * S))
    bones = np.array(strips[k])  # (bones, 2, 3)
    # Bone 5 is the torso's neck -> right shoulder; the torso sensor (S2) has turned 0.5 rad/s * 2 s about z.
    th = OMEGA[2] * 2.0
    np.testing.assert_allclose(bones[5, 0], [0.0, 0.0, 1.55], atol=1e-6)
    np.testing.assert_allclose(bones[5, 1], [0.18 * np.cos(th), 0.18 * np.sin(th), 1.52], atol=1e-6)
    # The hip turns with the pelvis (S0, 0.2 rad/s); the femur (S1) turns about its own long axis, so the
    # knee stays straight under the hip.
    femur = [seg.name for seg in SEGMENTS for _ in seg.bones].index("femur_r")
    hip = [0.09 * np.cos(OMEGA[0] * 2.0), 0.09 * np.sin(OMEGA[0] * 2.0)]
    np.testing.assert_allclose(bones[femur], [[*hip, 0.95], [*hip, 0.95 - 0.43]], atol=1e-6)


def test_overview(rrd: Rrd) -> None:
    t, cov = rrd.scalars("/overview/coverage/S1")
    assert t.size == 60 and t[0] == START_NS and np.all(np.diff(t) == S)  # 1-s bins for a 1-minute trial
    np.testing.assert_allclose(cov[[19, 20, 21, 22, 23], 0], [1, 0, 0, 0, 1])
    t, m = rrd.scalars("/overview/signals/S1/mag_norm")
    assert np.isnan(m[20:23]).all()
    np.testing.assert_allclose(m[np.isfinite(m).all(axis=1)], 1.0, atol=1e-12)
    _, e = rrd.scalars("/overview/errors/S0/seed/total")
    np.testing.assert_allclose(e, ERR_DEG, atol=1e-6)


def test_one_colour_per_estimator_everywhere(rrd: Rrd) -> None:
    from toolkit.view.colors import REFERENCE_COLOR, shades

    def rgb(packed: int) -> list[int]:  # Rerun stores colours as 0xRRGGBBAA
        return [(packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255]

    legend = dict(zip(rrd.static_value("/world/legend/sources", "Points3D:labels"),
                      [rgb(c) for c in rrd.static_value("/world/legend/sources", "Points3D:colors")], strict=True))
    assert legend["reference"] == REFERENCE_COLOR and legend["seed"] != legend["reference"]
    for src, color in legend.items():
        for i in range(3):
            assert rgb(rrd.static_value(f"/world/{src}/S{i}/box", "Boxes3D:colors")[0]) == color
        assert color in [rgb(c) for c in rrd.static_value("/body/legend", "Points3D:colors")]
        assert color in [rgb(c) for c in rrd.static_value(f"/body/{src}", "LineStrips3D:colors")]
    for i in range(3):
        for part in ("total", "heading", "inclination"):
            assert [rgb(c) for c in rrd.static_value(f"/errors/S{i}/seed/{part}", "SeriesLines:colors")] == \
                [legend["seed"]]
        env = [rgb(c) for c in rrd.static_value(f"/overview/errors/S{i}/seed/total", "SeriesLines:colors")]
        assert env == shades(legend["seed"]) and env[1] == legend["seed"]  # the mean in the colour itself


def test_overview_marks_events(rrd: Rrd) -> None:
    # labels: walk [5 s, 10 s) and sit [30 s, 40 s): 1-s bins 5-9 and 30-39 touched, each run drawn to the start
    # of the next bin; a bar just above the coverage line
    t, v = rrd.scalars("/overview/events/all/labels")
    drawn = np.flatnonzero(np.isfinite(v[:, 0]))
    assert drawn.tolist() == [*range(5, 11), *range(30, 41)]
    np.testing.assert_allclose(v[drawn, 0], 1.05)
    assert rrd.static_value("/overview/events/all/labels", "SeriesLines:names") == ["labels (event)"]


def test_first_tab(trial: Path, tmp_path: Path) -> None:
    r = Rrd(write_rrd([trial], tmp_path / "errors-first.rrd", first_tab="Errors", overview=False))
    containers = {b.schema.metadata[b"rerun:entity_path"].decode().lstrip("/"):
                  b.column("ContainerBlueprint:display_name").to_pylist()[0][0]
                  for b in r.blueprint if "ContainerBlueprint:display_name" in b.schema.names}
    assert [containers[p] for p in r.blueprint_values("ContainerBlueprint:active_tab")] == ["Errors"]


def test_events(rrd: Rrd) -> None:
    t, text = rrd.column("/events/labels", "TextLog:text")
    assert t.tolist() == [START_NS + 5 * S, START_NS + 30 * S]
    assert text == [["labels: walk (5.000 s)"], ["labels: sit (10.000 s)"]]


def test_properties_and_start_time(rrd: Rrd) -> None:
    assert rrd.static_value("/__properties", "RecordingInfo:start_time") == [START_NS]
    assert rrd.static_value("/__properties", "RecordingInfo:name") == ["synth trial1"]
    assert rrd.static_value("/__properties/recording", "subject") == ["synth"]
    assert rrd.static_value("/__properties/recording", "session") == ["trial1"]
    assert rrd.static_value("/__properties/sensor.S1", "placement") == ["femur_r"]
    assert rrd.static_value("/__properties/sensor.S1", "gaps") == [1]
    assert rrd.static_value("/__properties/sensor.S0", "device_id") == ["00B40000"]


def test_blueprint(rrd: Rrd) -> None:
    assert rrd.blueprints, "no blueprint store in the .rrd"
    origins = set(rrd.blueprint_values("ViewBlueprint:space_origin"))
    assert {"/world", "/body", "/events", "/overview", "/signals/S0/acc", "/errors/S2",
            "/overview/errors/S1"} <= origins
    queries = set(rrd.blueprint_values("ViewContents:query"))
    assert {"/overview/signals/S2/mag_norm", "/overview/errors/S1/seed/total", "/errors/S1/seed/total",
            "/errors/S1/seed/heading", "/errors/S1/seed/inclination", "/overview/events/all/labels"} <= queries
    assert not any("*" in q.replace("/**", "") for q in queries)  # Rerun supports no other wildcard
    # The Trial plots show the full-rate window (here the whole minute) and the time panel selects it.
    end = START_NS + 5999 * PERIOD_NS + 1
    assert rrd.blueprint_values("TimePanelBlueprint:time_selection") == [{"min": START_NS, "max": end}]
    assert rrd.blueprint_values("TimePanelBlueprint:timeline") == ["time"]
    # paused where the blueprint can say so (rerun-sdk 0.46 moved the play state out of the blueprint)
    assert len(rrd.blueprint_values("TimePanelBlueprint:play_state")) == (1 if PAUSED else 0)
    ranges = rrd.blueprint_values("VisibleTimeRanges:ranges")
    # (window and span coincide for this one-minute trial; the overview plots get the whole span)
    assert ranges and all(r == {"timeline": "time", "range": {"start": START_NS, "end": end}} for r in ranges)
    names = set(rrd.blueprint_values("ContainerBlueprint:display_name"))
    assert {"Trial", "Overview", "Errors", "Error split", "All sensors", "pelvis (S0)", "femur_r (S1)",
            "torso (S2)"} <= names
    views = set(rrd.blueprint_values("ViewBlueprint:display_name"))
    assert {"femur_r (S1) total error [deg]", "femur_r (S1) heading error [deg]",
            "femur_r (S1): total error min / mean / max [deg]"} <= views
    # Both 3-D views have a camera set (look target and position), framing the grid and the figures.
    targets = rrd.blueprint_values("EyeControls3D:look_target")
    positions = rrd.blueprint_values("EyeControls3D:position")
    assert len(targets) == 2 and len(positions) == 2


def test_rerun_verify(rrd: Rrd, trial: Path) -> None:
    out = subprocess.run([rerun_executable(), "rrd", "verify", str(trial.with_suffix(".rrd"))],
                         capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr


def test_window_and_sensors(trial: Path, tmp_path: Path) -> None:
    out = write_rrd(trial, tmp_path / "w.rrd", sensors=["S1"], start_ns=START_NS + 10 * S, end_ns=START_NS + 25 * S)
    r = Rrd(out)
    assert not any(e.startswith("/signals/S0") or e.startswith("/signals/S2") for e in r.entities)
    assert r.rows("/signals/S1/acc") == 1500 - 300 + 1
    t, _ = r.scalars("/signals/S1/acc")
    assert t[0] == START_NS + 10 * S and t[-1] == START_NS + 25 * S - PERIOD_NS
    t, _ = r.scalars("/overview/coverage/S1")
    assert t[0] == START_NS and t.size == 60  # the overview still covers the whole span
    ranges = [v["range"] for v in r.blueprint_values("VisibleTimeRanges:ranges")]
    assert {"start": START_NS + 10 * S, "end": START_NS + 25 * S} in ranges  # Trial plots: the window
    assert {"start": START_NS, "end": START_NS + 5999 * PERIOD_NS + 1} in ranges  # Overview plots: the span


def test_no_estimate_no_error_views(tmp_path: Path) -> None:
    arch = write_trial(tmp_path / "ref.mcap", seconds=5, with_estimate=False)
    r = Rrd(write_rrd(arch, tmp_path / "ref.rrd"))
    assert not any("error" in e for e in r.entities)
    assert "/errors/S0/seed" not in set(r.blueprint_values("ViewBlueprint:space_origin"))


def test_existing_output_needs_force(trial: Path, tmp_path: Path) -> None:
    from toolkit.errors import UserError

    out = tmp_path / "x.rrd"
    out.write_bytes(b"keep")
    with pytest.raises(UserError, match="exists"):
        write_rrd(trial, out)
    assert out.read_bytes() == b"keep"
    write_rrd(trial, out, ViewOptions(force=True, overview=False))
    assert "/overview/gaps" not in Rrd(out).entities


def test_split_by_day(tmp_path: Path) -> None:
    # 30 h at 0.1 Hz from 2023-11-14T22:13:20Z: three UTC days.
    arch = write_trial(tmp_path / "long.mcap", seconds=30 * 3600, rate_hz=0.1, sensors=2, block_s=600)
    paths = write_rrds(arch, tmp_path / "long.rrd", split="day")
    assert [p.name for p in paths] == ["long.20231114.rrd", "long.20231115.rrd", "long.20231116.rrd"]
    day15 = 1_700_006_400 * S  # 2023-11-15T00:00:00Z
    r = Rrd(paths[1])
    # A day is longer than full_rate_max_s: 1-s envelopes (min, mean, max per axis); at 0.1 Hz every bin
    # holds one sample, so there is one row per sample with min = mean = max.
    t, acc = r.scalars("/signals/S0/acc")
    assert t.size == 8640 and t[0] == day15 and t[-1] == day15 + 86_400 * S - 10 * S
    assert acc.shape == (8640, 9)
    np.testing.assert_array_equal(acc[:, 0::3], acc[:, 1::3])
    np.testing.assert_array_equal(acc[:, 2::3], acc[:, 1::3])
    assert r.static_value("/signals/S0/acc", "SeriesLines:names")[:3] == ["acc x [m/s²] min", "acc x [m/s²] mean",
                                                                          "acc x [m/s²] max"]
    # S1's gap (samples 2000..2299, 20 000 s after the start) falls on the 15th.
    assert r.rows("/signals/S1/acc") == 8640 - 300 + 1
    for p in paths:
        t, _ = Rrd(p).scalars("/overview/coverage/S0")
        assert t[0] == START_NS and t.size == 30 * 60  # every file: the whole span in 1-minute bins


def test_failure_leaves_no_partial_file(trial: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from toolkit.view import session

    def boom(*a: object, **k: object) -> None:
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(session.ViewSession, "_log_window", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_rrd(trial, tmp_path / "broken.rrd")
    assert list(tmp_path.iterdir()) == []


def test_size_budget_refuses_with_the_arithmetic(trial: Path, tmp_path: Path) -> None:
    from toolkit.errors import UserError

    out = tmp_path / "small.rrd"
    with pytest.raises(UserError) as e:
        write_rrd([trial], out, max_rrd_bytes=1_000_000)
    msg = str(e.value)
    # By hand: 3 sensors x 3 channels x 60 s x 100 Hz = 54 000 rows of 3 values (52 B each); the seed's 3 error
    # angles likewise; 2 sources x 3 boxes x 60 s x 25 Hz = 9 000 transforms; 2 figures x 60 s x 20 Hz = 2 400
    # strips; overview 3 x (1 + 3 + 3) = 21 series x 60 bins.
    arrow = 54_000 * 52 + 54_000 * 36 + 9_000 * 60 + 2_400 * 560 + 21 * 60 * 52
    assert "signals: 3 sensors' 9 channels × 60 s × 100 Hz = 54 000 rows × 52 B = 2.8 MB" in msg
    assert "errors: 3 estimate series × 3 angles × 60 s × 100 Hz = 54 000 rows × 36 B" in msg
    assert "3-D boxes: 6 boxes × 60 s × their display rate = 9 000 rows × 60 B" in msg  # 60 s - 1 period
    assert "body: 2 figures × 60 s × 20 Hz = 2 400 rows × 560 B" in msg
    assert "overview: 21 series × 60 bins = 1 260 rows" in msg
    assert f"≈ {arrow * 0.65 / 1e6:.1f} MB" in msg and "max_rrd_bytes" in msg and "budget of 1.0 MB" in msg
    assert not out.exists() and not list(tmp_path.glob("*.incomplete"))
    # The estimate is close to what Rerun then writes (the file is compressed; random test data compress less
    # than real signals).
    written = write_rrd([trial], out)
    assert 0.6 < written.stat().st_size / (arrow * 0.65) < 1.6


def test_a_long_window_is_shown_in_envelopes(trial: Path, tmp_path: Path) -> None:
    # The 60-s trial with full_rate_max_s = 30 s: 1-s envelopes of signals and errors, boxes and body at 1 Hz.
    r = Rrd(write_rrd([trial], tmp_path / "env.rrd", full_rate_max_s=30.0, overview=False))
    t, acc = r.scalars("/signals/S0/acc")
    assert t.size == 60 and np.all(np.diff(t) == S) and acc.shape == (60, 9)
    _, full = Rrd(write_rrd([trial], tmp_path / "full.rrd", overview=False)).scalars("/signals/S0/acc")
    per_s = full.reshape(60, 100, 3)
    np.testing.assert_allclose(acc[:, 0::3], per_s.min(axis=1))
    np.testing.assert_allclose(acc[:, 1::3], per_s.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(acc[:, 2::3], per_s.max(axis=1))
    # S1's 3-s gap: bins 20..22 empty, one NaN row after bin 19 breaks the lines
    t1, acc1 = r.scalars("/signals/S1/acc")
    assert t1.size == 60 - 3 + 1 and np.isnan(acc1[20]).all() and t1[20] == START_NS + 20 * S
    _, err = r.scalars("/errors/S0/seed/total")
    np.testing.assert_allclose(err[np.isfinite(err).all(axis=1)], ERR_DEG, atol=1e-6)
    # body at 1 Hz: instants 21 s and 22 s have no S1 sample within 15 ms (20 s has 19.99 s)
    assert r.rows("/world/reference/S0") == 60 and r.rows("/body/reference") == 58
    names = set(r.blueprint_values("ViewBlueprint:display_name"))
    assert "pelvis (S0) acc (1-s min / mean / max)" in names
