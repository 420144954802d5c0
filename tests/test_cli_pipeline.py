"""The command line end to end on the bundled sample: convert, info, export, demo."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.cli.demo import sample_paths
from toolkit.cli.main import app

runner = CliRunner()
START = "2024-01-01T09:00:00Z"
START_NS = 1_704_099_600_000_000_000


def _run(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    return result


def _first_rows(path: Path, n: int) -> list[list[str]]:
    """The first n data rows of an MT Manager export, split by hand (independent of the converter)."""
    lines = path.read_text().splitlines()
    header_at = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter"))
    cols = lines[header_at].split("\t")
    rows = [ln.split("\t") for ln in lines[header_at + 1: header_at + 1 + n]]
    return [cols] + rows


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "trial.mcap"
    r = _run("convert", *sample_paths(), "-o", out, "--subject", "P01", "--start", START)
    assert r.exit_code == 0, r.output
    return out


def test_convert_sample_values_and_time(converted: Path) -> None:
    f = sample_paths()[0]
    table = _first_rows(f, 3)
    cols = table[0]
    with Archive(converted) as a:
        assert a.info.subject == "P01"
        assert a.info.start_ns == START_NS
        assert sorted(a.sensor_names) == ["00B421AF", "00B42263", "00B4227B"]
        imu = a.read_imu("00B421AF")
        for k, row in enumerate(table[1:]):
            for j, axis in enumerate("XYZ"):
                assert imu.acc[k, j] == float(row[cols.index(f"Acc_{axis}")])
                assert imu.mag[k, j] == float(row[cols.index(f"Mag_{axis}")])
        # PacketCounter steps of one at the header's 100 Hz: 10 ms apart, exactly.
        counters = [int(r[0]) for r in table[1:]]
        assert np.all(np.diff(imu.t_ns[:3]) == np.diff(counters) * 10_000_000)
        # 3 files of one trial: one shared time axis (counter 03583 of AF and 03584 of 2263 are 10 ms apart).
        other = a.read_imu("00B42263")
        first_counter_other = int(_first_rows(sample_paths()[1], 1)[1][0])
        assert int(other.t_ns[0] - imu.t_ns[0]) == (first_counter_other - counters[0]) * 10_000_000


def test_info_json_reports_the_recording(converted: Path) -> None:
    r = _run("info", converted, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["subject"] == "P01" and s["start"].startswith("2024-01-01T09:00:00")
    assert {x["name"] for x in s["sensors"]} == {"00B421AF", "00B42263", "00B4227B"}
    n_rows = len(sample_paths()[0].read_text().splitlines()) - 6  # 5 header lines + the column line
    af = next(x for x in s["sensors"] if x["name"] == "00B421AF")
    assert af["samples"] == n_rows
    assert af["nominal_rate_hz"] == 100.0
    topics = {c["topic"] for c in s["channels"]}
    assert "/P01/00B421AF/imu" in topics and "/P01/00B421AF/orientation/reference" in topics
    r = _run("info", converted)
    assert r.exit_code == 0 and "00B421AF" in r.stdout


def test_export_parquet_folder_and_file(converted: Path, tmp_path: Path) -> None:
    r = _run("export", converted, "-o", tmp_path / "pq")
    assert r.exit_code == 0, r.output
    imu = pq.read_table(tmp_path / "pq" / "P01.00B421AF.imu.parquet")
    assert imu.column_names == ["timestamp_ns", "timestamp", "sensor", "source", "acc_x", "acc_y", "acc_z",
                                "gyr_x", "gyr_y", "gyr_z", "mag_x", "mag_y", "mag_z"]
    q = pq.read_table(tmp_path / "pq" / "P01.00B421AF.orientation.reference.parquet")
    assert q.column_names == ["timestamp_ns", "timestamp", "sensor", "source", "qw", "qx", "qy", "qz"]
    with Archive(converted) as a:
        ref = a.read_imu("00B421AF")
        np.testing.assert_array_equal(imu.column("timestamp_ns").to_numpy(), ref.t_ns)
        np.testing.assert_array_equal(imu.column("acc_y").to_numpy(), ref.acc[:, 1])
    one = tmp_path / "one.parquet"
    r = _run("export", converted, "-o", one, "--topic", "/P01/00B42263/imu")
    assert r.exit_code == 0 and pq.read_table(one).num_rows > 3000
    # A single file for several topics is refused, and nothing is written.
    r = _run("export", converted, "-o", tmp_path / "all.parquet")
    assert r.exit_code == 2 and "--topic" in r.output and not (tmp_path / "all.parquet").exists()
    # Existing outputs are kept without --force.
    r = _run("export", converted, "-o", one, "--topic", "/P01/00B42263/imu")
    assert r.exit_code == 2 and "--force" in r.output


def test_convert_refuses_to_overwrite_and_keeps_the_file(converted: Path) -> None:
    before = converted.read_bytes()
    r = _run("convert", *sample_paths(), "-o", converted, "--start", START)
    assert r.exit_code == 2 and "--force" in r.output
    assert converted.read_bytes() == before


def test_convert_unknown_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello\nworld\n")
    r = _run("convert", bad, "-o", tmp_path / "x.mcap")
    assert r.exit_code == 2
    assert "notes.txt" in r.output and "Expected one of" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "x.mcap").exists()


def test_demo_runs_the_whole_pipeline(tmp_path: Path) -> None:
    r = _run("demo", "-o", tmp_path / "demo")
    assert r.exit_code == 0, r.output
    for name in ("demo.mcap", "demo.processed.mcap", "demo.rrd", "accuracy.json", "accuracy.png"):
        assert (tmp_path / "demo" / name).stat().st_size > 0, name
    report = json.loads((tmp_path / "demo" / "accuracy.json").read_text())
    assert report  # scored something
    with Archive(tmp_path / "demo" / "demo.processed.mcap") as a:
        assert {"reference", "seed", "gyrofree"} <= set(a.orientation_sources("00B421AF"))


def test_convert_a_folder_skips_side_files_but_not_named_ones(tmp_path: Path) -> None:
    folder = tmp_path / "trial"
    folder.mkdir()
    for p in sample_paths():
        (folder / p.name).write_bytes(p.read_bytes())
    (folder / "notes.txt").write_text("subject wore the pelvis sensor upside down\n")
    (folder / "make_plots.py").write_text("print('hi')\n")
    r = _run("convert", folder, "-o", tmp_path / "f.mcap", "--start", START, "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert [Path(p).name for p in summary["skipped"]] == ["notes.txt"]
    assert len(summary["sensors"]) == 3
    # The same side file named on the command line is an error: the user asked for it.
    r = _run("convert", *sample_paths(), folder / "notes.txt", "-o", tmp_path / "g.mcap", "--start", START)
    assert r.exit_code == 2 and "notes.txt" in r.output and not (tmp_path / "g.mcap").exists()
