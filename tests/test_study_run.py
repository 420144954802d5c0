"""``gyrofree study run --serial``, ``study catalog`` and ``study report`` on a tiny simulated study: outputs,
idempotence by content hash, one failing recording, the catalog in DuckDB and polars, the report's figures."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import duckdb
import numpy as np
import polars as pl
import pytest
from helpers.study_data import make_study
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.cli.main import app
from toolkit.study.config import load_study
from toolkit.study.run import run_study
from toolkit.study.simulate import copy_study_inputs
from toolkit.study.wear import BLOCK_NS, WINDOW_S

NAMES = ["sim.20240101", "sim.20240102"]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_study(tmp_path_factory.mktemp("study") / "s")
    summary = run_study(load_study(root), serial=True)
    assert summary.ok, [r.error for r in summary.failed]
    assert [r.status for r in summary.results] == ["done"] * 6
    return root


def test_outputs_per_recording_and_day(study: Path) -> None:
    for s in ("S01", "S02"):
        for name in NAMES:
            for folder in ("archive", "processed"):
                with Archive(study / folder / s / f"{name}.mcap") as a:
                    assert a.subject == s and sorted(a.sensor_names) == ["pelvis", "torso"]
                    day = int(name[-2:])
                    assert a.start_ns >= (19_722 + day) * 86_400 * 10**9  # 2024-01-01 is day 19723
                    assert a.end_ns < (19_723 + day) * 86_400 * 10**9
                    if folder == "processed":
                        assert a.orientation_sources("pelvis") == ["reference", "seed"] or \
                            sorted(a.orientation_sources("pelvis")) == ["reference", "seed"]
            doc = json.loads((study / "results" / s / f"{name}.json").read_text())
            assert doc["evaluation"]["estimates"] == ["seed"]
            assert set(doc["sensors"]) == {"pelvis", "torso"}


def test_detected_nonwear_matches_the_simulated_truth(study: Path) -> None:
    """Every block whose centred hour lies inside a true non-wear period is flagged; no flagged block's hour
    misses the true periods entirely."""
    hour = WINDOW_S * 10**9
    for s in ("S01", "S02"):
        truth = json.loads((study / "raw" / s / "nonwear.json").read_text())
        periods = [(truth["start_ns"] + int(a * 1e9), truth["start_ns"] + int(b * 1e9)) for a, b in truth["nonwear_s"]]
        assert periods
        found_inside = 0
        for name in NAMES:
            doc = json.loads((study / "results" / s / f"{name}.json").read_text())
            for sensor, info in doc["sensors"].items():
                b = info["blocks"]
                first, last = info["first_ns"], info["last_ns"]
                for i, flag in enumerate(b["nonwear"]):
                    start = b["origin_ns"] + i * BLOCK_NS
                    if not b["samples"][i]:
                        continue
                    centre = start + BLOCK_NS // 2
                    inside = any(a <= centre - hour // 2 and centre + hour // 2 <= e for a, e in periods)
                    touches = any(a < centre + hour // 2 and centre - hour // 2 < e for a, e in periods)
                    if inside:
                        assert flag, (s, sensor, name, i)
                        found_inside += 1
                    if flag:
                        assert touches or start < first + hour or start > last - hour, (s, sensor, name, i)
        assert found_inside >= 2  # both sensors, at least one block each


def test_rerun_is_up_to_date_and_touches_nothing(study: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in study.rglob("*") if p.is_file()}
    summary = run_study(load_study(study), serial=True)
    assert [r.status for r in summary.results] == ["up-to-date"] * 6
    assert {p: p.stat().st_mtime_ns for p in study.rglob("*") if p.is_file()} == before


def test_changed_input_recomputes_only_its_recording(study: Path, tmp_path: Path) -> None:
    root = copy_study_inputs(study, tmp_path / "s")
    for d in ("archive", "processed", "results", "state"):
        import shutil

        shutil.copytree(study / d, root / d)
    csv = root / "raw" / "S02" / "torso.csv"
    lines = csv.read_text().splitlines(keepends=True)
    lines[100] = lines[100].replace(",", ",1", 1)  # one acc value changes
    csv.write_text("".join(lines))
    summary = run_study(load_study(root), serial=True)
    got = {(r.stage, r.recording, r.name): r.status for r in summary.results}
    assert got == {("convert", "S01/sim", "sim"): "up-to-date", ("day", "S01/sim", NAMES[0]): "up-to-date",
                   ("day", "S01/sim", NAMES[1]): "up-to-date", ("convert", "S02/sim", "sim"): "done",
                   ("day", "S02/sim", NAMES[0]): "done", ("day", "S02/sim", NAMES[1]): "done"}
    # Both days of S02 are new: every archive of a recording records its source files' sha256.
    changed = f"archive/S02/{NAMES[0]}.mcap"
    assert (root / changed).read_bytes() != (study / changed).read_bytes()


def test_one_failing_recording_does_not_stop_the_others(study: Path, tmp_path: Path) -> None:
    root = copy_study_inputs(study, tmp_path / "s")
    bad = root / "raw" / "S01" / "pelvis.csv"
    lines = bad.read_text().splitlines(keepends=True)
    lines[50] = "0.5,not-a-number,1,2,3,4,5,6,7,8,9,10,11,12\n"
    bad.write_text("".join(lines))
    r = CliRunner().invoke(app, ["study", "run", str(root), "--serial"])
    assert r.exit_code == 1, r.output
    flat = "".join(r.output.split())  # the console wraps long lines
    assert re.search(r"FAILEDconvertS01/sim:\S*/raw/S01/pelvis\.csv,line51,columnax:expectedanumber", flat)
    assert "3 computed, 0 up to date, 1 failed" in r.output
    assert sorted(p.name for p in (root / "results" / "S02").iterdir()) == [f"{n}.json" for n in NAMES]
    assert not (root / "results" / "S01").exists()
    # the catalog and the report cover what is complete and say what is not
    r = CliRunner().invoke(app, ["study", "catalog", str(root)])
    assert r.exit_code == 0 and "left out (run incomplete): S01/sim" in r.output


@pytest.mark.parametrize("damage", [b"", b"{{{", b'{"recording": "S01/sim", "subj', b"[1, 2]"])
def test_a_damaged_results_file_is_named_and_a_rerun_repairs_it(study: Path, tmp_path: Path, damage: bytes) -> None:
    # catalog and report crashed with JSONDecodeError / TypeError (exit 1) on an emptied or cut results file
    root = copy_study_inputs(study, tmp_path / "s")
    import shutil

    for d in ("archive", "processed", "results", "state"):
        shutil.copytree(study / d, root / d)
    res = root / "results" / "S02" / f"{NAMES[1]}.json"
    res.write_bytes(damage)
    for cmd in ("catalog", "report"):
        r = CliRunner().invoke(app, ["study", cmd, str(root)])
        assert r.exit_code == 2 and "Traceback" not in r.output, r.output
        flat = "".join(r.output.split())
        assert f"S02/{NAMES[1]}.json" in flat and "studyrun" in flat, r.output
    assert not (root / "catalog.parquet").exists() and not (root / "report").exists()
    summary = run_study(load_study(root), serial=True)
    assert summary.ok and json.loads(res.read_text())["recording"] == "S02/sim"
    assert CliRunner().invoke(app, ["study", "catalog", str(root)]).exit_code == 0


def test_catalog_in_duckdb_and_polars(study: Path) -> None:
    r = CliRunner().invoke(app, ["study", "catalog", str(study)])
    assert r.exit_code == 0, r.output
    path = study / "catalog.parquet"
    con = duckdb.connect()
    rows = con.execute(f"SELECT subject, session, sensor, start, \"end\", samples, archives, archive_sha256 "
                       f"FROM '{path}' ORDER BY subject, sensor").fetchall()
    assert [(s, se, x) for s, se, x, *_ in rows] == [("S01", "sim", "pelvis"), ("S01", "sim", "torso"),
                                                     ("S02", "sim", "pelvis"), ("S02", "sim", "torso")]
    types = {c[0]: c[1] for c in con.execute(f"DESCRIBE SELECT * FROM '{path}'").fetchall()}
    assert types["start"] == types["end"] == "TIMESTAMPTZ_NS"
    assert types["samples"] == "BIGINT" and types["wear_per_day"].startswith("STRUCT(\"day\" DATE")
    for _, _, sensor, start, end, samples, archives, shas in rows:
        with Archive([study / a for a in archives]) as a:
            imu = a.read_imu(sensor)
        assert samples == imu.t_ns.size
        assert start.timestamp() == pytest.approx(imu.t_ns[0] / 1e9) and start.utcoffset().total_seconds() == 0
        assert end.timestamp() == pytest.approx(imu.t_ns[-1] / 1e9)
        assert shas == [hashlib.sha256((study / a).read_bytes()).hexdigest() for a in archives]
    wear = con.execute(f"SELECT subject, sensor, w.day, w.worn_s, w.nonwear_s, w.observed_s FROM "
                       f"(SELECT subject, sensor, unnest(wear_per_day) AS w FROM '{path}') ORDER BY 1, 2, 3").fetchall()
    assert len(wear) == 8 and all(abs(worn + nw - obs) < 1e-6 for *_, worn, nw, obs in wear)
    acc = con.execute(f"SELECT a.estimator, a.scored, a.total_rmse_deg FROM "
                      f"(SELECT unnest(accuracy) AS a FROM '{path}')").fetchall()
    assert {e for e, *_ in acc} == {"seed"} and all(n > 10_000 and 0 < rmse < 20 for _, n, rmse in acc)
    df = pl.read_parquet(path)
    assert df.schema["start"] == pl.Datetime("ns", "UTC")
    assert df["samples"].sum() == sum(r[5] for r in rows)
    # accuracy pooled over the days equals the per-day results pooled by hand (RMSE weighted by scored)
    docs = [json.loads((study / "results" / "S01" / f"{n}.json").read_text()) for n in NAMES]
    per = [d["evaluation"]["sensors"]["pelvis"]["seed"] for d in docs]
    want = np.sqrt(sum(p["total_rmse_deg"] ** 2 * p["scored"] for p in per) / sum(p["scored"] for p in per))
    got = df.filter((pl.col("subject") == "S01") & (pl.col("sensor") == "pelvis"))["accuracy"][0][0]
    assert got["total_rmse_deg"] == pytest.approx(want, rel=1e-12)


def test_report_figures_exist_and_are_referenced(study: Path) -> None:
    r = CliRunner().invoke(app, ["study", "report", str(study)])
    assert r.exit_code == 0, r.output
    index = study / "report" / "index.html"
    page = index.read_text()
    srcs = re.findall(r"<img src='([^']+)'", page)
    pngs = sorted(p.name for p in (study / "report").glob("*.png"))
    assert sorted(srcs) == pngs
    assert {"accuracy.png", "wear-per-day.png", "wear-S01-sim.png", "wear-S02-sim.png"} <= set(pngs)
    for name in pngs:
        data = (study / "report" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert "13 mg" in page and "50 mg" in page and "<table>" in page and "seed RMSE" in page


def test_the_command_line_loads_only_the_command_it_runs() -> None:
    """``gyrofree study ...`` does not import the pipeline, the estimators or numba (a fixed cost of every
    study run's client); ``gyrofree --help`` still lists every command."""
    import subprocess
    import sys

    code = ("import sys; sys.argv = ['gyrofree', *sys.argv[1:]]\nfrom toolkit.cli.main import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numba', 'toolkit.pipeline', 'toolkit.estimators', 'converters') "
            "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code, "study", "run", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "--scheduler" in r.stdout and r.stdout.splitlines()[-1] == "[]", r
    r = subprocess.run([sys.executable, "-c", code, "--help"], capture_output=True, text=True, timeout=120)
    assert all(c in r.stdout for c in ("convert", "process", "view", "study", "simulate-study")), r.stdout
