"""``gyrofree view`` from the command line, on synthetic archives and on a real Xsens trial (OpenSense's
walking example, cropped, 8 MTw sensors with OpenSense's placement mapping)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from helpers.view_archives import PERIOD_NS, START_NS, write_trial
from helpers.view_rrd import Rrd
from typer.testing import CliRunner

from toolkit.cli.main import app
from toolkit.view.body import ROOT, pose_strips
from toolkit.view.serve import web_command, web_url

OPENSENSE = Path(__file__).parent / "data" / "xsens-mtmanager" / "opensense-example"
runner = CliRunner()


@pytest.fixture(autouse=True)
def _strict() -> None:
    rr.set_strict_mode(True)


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_trial(tmp_path_factory.mktemp("cli") / "trial.mcap", seconds=20)


def test_view_writes_rrd(trial: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.rrd"
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(out), "--sensors", "S0,S2",
                              "--start", "2023-11-14T22:13:25Z", "--end", "2023-11-14T22:13:30Z"])
    assert res.exit_code == 0, res.output
    r = Rrd(out)
    assert {"/signals/S0/acc", "/signals/S2/mag"} <= r.entities and "/signals/S1/acc" not in r.entities
    t, _ = r.scalars("/signals/S0/acc")
    assert t.size == 500 and t[0] == START_NS + 5 * 10**9 and t[-1] == START_NS + 10 * 10**9 - PERIOD_NS
    assert "wrote" in res.output and "rerun" in res.output


def test_view_default_output_name(trial: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["view", str(trial), "--estimate", "seed", "--no-overview"])
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "trial.rrd")
    assert "/errors/S1/seed/total" in r.entities and not any(e.startswith("/overview") for e in r.entities)


@pytest.mark.parametrize("form", ["glob", "folder"])
def test_view_default_output_name_of_a_glob_or_folder(trial: Path, tmp_path: Path, form: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The default .rrd is named after the first archive the input names, never after the pattern itself."""
    monkeypatch.chdir(tmp_path)
    given = str(trial.parent / "tri*.mcap") if form == "glob" else str(trial.parent)
    res = runner.invoke(app, ["view", given, "--estimate", "seed", "--no-overview", "--force"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial.rrd"]


@pytest.mark.parametrize(("args", "message"), [
    (["--sensors", "XX"], "no sensor XX"),
    (["--estimate", "nope"], "no orientation source nope"),
    (["--start", "yesterday"], "expected ISO 8601"),
    (["--start", "2020-01-01T00:00:00Z"], "holds no data"),
    (["--start", "2023-11-14T22:13:30Z", "--end", "2023-11-14T22:13:25Z"], "--end: must be after the start"),
    (["--split-rrd", "week"], "--split-rrd 'week': expected none or day"),
    # 1e400 reads as inf: parse_size raised OverflowError (a traceback); the message named --max-rrd-bytes
    (["--max-rrd-size", "1e400GB"], "--max-rrd-size '1e400GB': expected a size such as 500MB"),
    (["--max-rrd-size", "infGB"], "--max-rrd-size 'infGB': expected a size"),
    (["--max-rrd-size", "nan"], "--max-rrd-size 'nan': expected a size"),
    # were taken: a negative or NaN full-rate limit, a reference that is not there (no error timelines, silently)
    (["--full-rate-max", "-1"], "--full-rate-max -1 s is outside the accepted range"),
    (["--full-rate-max", "nan"], "--full-rate-max nan s is outside the accepted range"),
    (["--reference", "nope"], "no orientation source nope to compare the estimates with"),
])
def test_bad_input_exits_2(trial: Path, tmp_path: Path, args: list[str], message: str) -> None:
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(tmp_path / "x.rrd"), *args])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split())
    assert not (tmp_path / "x.rrd").exists()


def test_an_rrd_name_that_is_not_utf8_is_refused(trial: Path, tmp_path: Path) -> None:
    # Rerun takes the path as UTF-8 text: a Latin-1 name (b"\xfc" = ü) raised UnicodeEncodeError (exit 1)
    rrd = tmp_path / os.fsdecode(b"M\xfcller.rrd")
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(rrd), "--estimate", "seed", "--no-overview"])
    assert res.exit_code == 2 and "not valid UTF-8" in res.output, res.output
    assert list(tmp_path.iterdir()) == []


def test_missing_input_and_existing_output(trial: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["view", str(tmp_path / "nope.mcap")])
    assert res.exit_code == 2 and "no such file" in res.output
    out = tmp_path / "o.rrd"
    out.write_text("x")
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(out)])
    assert res.exit_code == 2 and "--force" in res.output
    assert runner.invoke(app, ["view", str(trial), "--rrd", str(out), "--force"]).exit_code == 0


def test_web_command_binds_loopback(tmp_path: Path) -> None:
    cmd = web_command(tmp_path / "a.rrd", web_port=1234, grpc_port=5678)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--web-viewer-port") + 1] == "1234" and cmd[cmd.index("--port") + 1] == "5678"
    assert web_url(web_port=1234, grpc_port=5678) == \
        "http://127.0.0.1:1234/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A5678%2Fproxy"


def _opensense_mapping() -> dict[str, str]:
    """``{device id: segment}`` straight from OpenSense's myIMUMappings.xml."""
    root = ET.parse(OPENSENSE / "myIMUMappings.xml").getroot()
    return {e.get("name").lstrip("_"): e.findtext("name_in_model").removesuffix("_imu")
            for e in root.iter("ExperimentalSensor")}


def _first_acc_row(path: Path) -> list[float]:
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("//")]
    head, first = lines[0].split("\t"), lines[1].split("\t")
    return [float(first[head.index(f"Acc_{a}")]) for a in "XYZ"]


def test_real_xsens_trial_with_body(tmp_path: Path) -> None:
    files = sorted(OPENSENSE.glob("MT_*.txt"))
    arch = tmp_path / "walk.mcap"
    res = runner.invoke(app, ["convert", *map(str, files), "--placement", str(OPENSENSE / "myIMUMappings.xml"),
                              "-o", str(arch), "--start", "2024-05-01T10:00:00Z"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["view", str(arch), "--rrd", str(tmp_path / "walk.rrd")])
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "walk.rrd")
    mapping = _opensense_mapping()
    assert len(mapping) == 8
    for dev, seg in mapping.items():
        assert r.static_value(f"/__properties/sensor.{dev}", "body_segment") == [seg]
        # Raw accelerometer values arrive unchanged (sensor frame, m/s²): compare with the text file itself.
        _, acc = r.scalars(f"/signals/{dev}/acc")
        np.testing.assert_allclose(acc[0], _first_acc_row(OPENSENSE / f"MT_012005D6_009-001_{dev}.txt"), atol=1e-9)
        assert f"/world/reference/{dev}" in r.entities
    # Calibration: at the first instant the figure stands in the nominal pose; then it sways with the sensors
    # (the cropped clip is the quiet stance before the walk: millimetres), every bone keeping its length.
    t, strips = r.column("/body/reference", "LineStrips3D:strips")
    assert t.size > 40
    nominal = pose_strips({}, 1, ROOT)[0]
    np.testing.assert_allclose(np.array(strips[0]), nominal, atol=1e-6)
    bones = np.array(strips)
    assert np.abs(bones[-1] - bones[0]).max() > 1e-3
    lengths = np.linalg.norm(bones[:, :, 1] - bones[:, :, 0], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(nominal[:, 1] - nominal[:, 0], axis=-1),
                                                        lengths.shape), atol=1e-5)
    assert "/body" in set(r.blueprint_values("ViewBlueprint:space_origin"))
