"""OpenSim .sto export: OpenSense's walking example converted with its myIMUMappings.xml, exported, and read
back with the layout of OpenSense's own files; the y-up ground rotation against sensor_to_opensim_rotations."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.cli.main import app
from toolkit.conventions import quat_rotate
from toolkit.errors import UserError
from toolkit.export.opensim import ENU_TO_OPENSIM, ENU_TO_OPENSIM_EULER_XYZ, export_sto, read_sto

DATA = Path(__file__).parent / "data"
OPENSENSE = DATA / "xsens-mtmanager" / "opensense-example"
STO = DATA / "opensense-sto"
runner = CliRunner()


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    arch = tmp_path_factory.mktemp("sto") / "walk.mcap"
    res = runner.invoke(app, ["convert", *map(str, sorted(OPENSENSE.glob("MT_*.txt"))), "--placement",
                              str(OPENSENSE / "myIMUMappings.xml"), "-o", str(arch), "--start",
                              "2024-05-01T10:00:00Z"])
    assert res.exit_code == 0, res.output
    return arch


def _mapping() -> dict[str, str]:
    """``{name_in_model: device id}`` straight from OpenSense's XML."""
    root = ET.parse(OPENSENSE / "myIMUMappings.xml").getroot()
    return {e.findtext("name_in_model"): e.get("name").lstrip("_") for e in root.iter("ExperimentalSensor")}


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_sto_of_the_opensense_example_has_opensenses_layout(walk: Path, tmp_path: Path) -> None:
    out = tmp_path / "walk.sto"
    res = runner.invoke(app, ["export", str(walk), "--format", "sto", "-o", str(out)])
    assert res.exit_code == 0, res.output
    ours, theirs = _lines(out), _lines(STO / "myComplexTasksTrial_orientations.sto")
    # the same header keys in the same order, the same value for DataType/version/OpenSimVersion, 100 Hz
    keys = [ln.partition("=")[0] for ln in theirs[: theirs.index("endheader") + 1]]
    assert [ln.partition("=")[0] for ln in ours[: ours.index("endheader") + 1]] == keys
    assert ours[:5] == ["DataRate=100.000000", "DataType=Quaternion", "version=3", "OpenSimVersion=4.1", "endheader"]
    assert ours[1:3] == theirs[1:3]  # DataType, version (OpenSense files say OpenSimVersion 4.1 or 4.2)
    h_ours, labels, t, q = read_sto(out)
    h_theirs, labels_theirs, t_theirs, q_theirs = read_sto(STO / "myComplexTasksTrial_orientations.sto")
    assert set(h_ours) == set(h_theirs)
    # columns: the XML's name_in_model for every one of the eight sensors; cells w,x,y,z like OpenSense's
    assert sorted(labels) == sorted(_mapping()) and all(x.endswith("_imu") for x in labels)
    assert q.shape == (300, 8, 4) and q_theirs.shape[2] == 4
    first = ours[6].split("\t")
    assert first[0] == "0.0" and all(len(c.split(",")) == 4 for c in first[1:])
    np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9)  # 100 Hz from 0 s, as OpenSense writes time
    np.testing.assert_allclose(np.diff(t_theirs), 0.01, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q, axis=2), 1.0, atol=1e-9)
    # the values are the archive's (ENU, sensor -> global), each column its own sensor, unrotated
    with Archive(walk) as a:
        for j, label in enumerate(labels):
            ref = a.read_orientation(_mapping()[label], "reference")
            np.testing.assert_array_equal(q[:, j], ref.q)
            np.testing.assert_allclose(t, (ref.t_ns - ref.t_ns[0]) / 1e9, atol=1e-12)


def _space_fixed_xyz(angles: tuple[float, float, float]) -> np.ndarray:
    """OpenSim's space-fixed (extrinsic) X, then Y, then Z rotation: R = Rz(c) Ry(b) Rx(a)."""
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_ground_rotation_is_opensenses_sensor_to_opensim_rotations(walk: Path, tmp_path: Path) -> None:
    setup = ET.parse(STO / "setup_IMUInverseKinematics_HJC_trial.xml").getroot()
    angles = tuple(float(x) for x in setup.find(".//sensor_to_opensim_rotations").text.split())
    assert angles == pytest.approx(ENU_TO_OPENSIM_EULER_XYZ, abs=1e-7)
    placer = ET.parse(STO / "imuPlacer.xml").getroot()
    assert tuple(float(x) for x in placer.find(".//sensor_to_opensim_rotations").text.split()) == angles
    r = _space_fixed_xyz(angles)
    # ENU up (z) becomes OpenSim's up (y), north (y) becomes -z, east stays x
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, -1], atol=1e-7)
    for v in np.eye(3):
        np.testing.assert_allclose(quat_rotate(ENU_TO_OPENSIM, v), r @ v, atol=1e-7)
    enu, ysup = tmp_path / "enu.sto", tmp_path / "opensim.sto"
    export_sto([walk], enu, ["reference"])
    res = runner.invoke(app, ["export", str(walk), "--format", "sto", "--opensim-ground", "-o", str(ysup)])
    assert res.exit_code == 0, res.output
    _, labels, _, q_enu = read_sto(enu)
    _, labels2, _, q_os = read_sto(ysup)
    assert labels == labels2
    # every sensor axis in OpenSim's ground is OpenSense's rotation of the same axis in ENU
    for v in np.eye(3):
        np.testing.assert_allclose(quat_rotate(q_os, v), (r @ quat_rotate(q_enu, v)[..., None])[..., 0], atol=1e-7)
    # at rest the accelerometer reads +g along up: in the y-up export it points along +y
    with Archive(walk) as a:
        dev = _mapping()["pelvis_imu"]
        acc = a.read_imu(dev).acc[:10]
    j = labels.index("pelvis_imu")
    up = quat_rotate(q_os[:10, j], acc)
    assert np.all(up[:, 1] > 9.0) and np.all(np.abs(up[:, [0, 2]]) < 2.5)


def test_sensors_without_placement_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    files = []
    for f in sorted(OPENSENSE.glob("MT_*.txt"))[:2]:  # away from the myIMUMappings.xml the converter would find
        files.append(tmp_path / f.name)
        files[-1].write_bytes(f.read_bytes())
    arch = tmp_path / "noplace.mcap"
    res = runner.invoke(app, ["convert", *map(str, files), "-o", str(arch), "--start", "2024-05-01T10:00:00Z"])
    assert res.exit_code == 0, res.output
    with pytest.raises(UserError, match="no body placement"):
        export_sto([arch], tmp_path / "out")
    assert not (tmp_path / "out").exists()
    res = runner.invoke(app, ["export", str(arch), "--format", "sto", "-o", str(tmp_path / "x.sto")])
    assert res.exit_code == 2 and "placement" in res.output and not (tmp_path / "x.sto").exists()
    res = runner.invoke(app, ["export", str(arch), "--format", "csv", "-o", str(tmp_path / "x.csv")])
    assert res.exit_code == 2 and "parquet, sto" in res.output


def test_a_source_named_twice_is_exported_once(walk: Path, tmp_path: Path) -> None:
    # the second copy found the first one's temporary and refused it as "left by an earlier run"
    res = runner.invoke(app, ["export", str(walk), "--format", "sto", "--source", "reference", "--source",
                              "reference", "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["subject.reference.sto"]
