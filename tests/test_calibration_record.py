"""The magnetometer calibration as an archive record and in ``process --mag-calibration``: the record
round-trips, the official mcap reader decodes it from its embedded schema, and process fits, stores,
reuses and applies it (seed only when asked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.calibration_data import B_HARD, D_SOFT, FS, recording
from helpers.stored_estimates import assert_stored_at
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from typer.testing import CliRunner

import toolkit
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration.mag import fit_mag_calibration
from toolkit.calibration.record import read_records, write_record
from toolkit.cli.main import app
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo
from toolkit.processing import process

T0 = 1_700_000_000 * 10**9
N = 20_000


def _write(path: Path, acc: np.ndarray, mag: np.ndarray) -> Path:
    t = T0 + np.arange(acc.shape[0], dtype=np.int64) * int(1e9 / FS)
    sensor = SensorInfo("S1", nominal_rate_hz=FS, channels=("acc", "mag"))
    with ArchiveWriter(path, RecordingInfo(subject="P1", start_ns=T0), [sensor]) as w:
        for i in range(0, acc.shape[0], 1000):
            w.write(ImuBlock("S1", t[i:i + 1000], acc[i:i + 1000], None, mag[i:i + 1000]))
    return path


@pytest.fixture(scope="module")
def distorted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, np.ndarray]:
    acc, raw, _ = recording(N, D_SOFT, B_HARD, 0.003)
    return _write(tmp_path_factory.mktemp("cal") / "raw.mcap", acc, raw), acc, raw


def test_record_round_trips_and_the_official_reader_decodes_it(tmp_path: Path) -> None:
    acc, raw, _ = recording(N, D_SOFT, B_HARD, 0.003)
    t = T0 + np.arange(N, dtype=np.int64) * 10_000_000
    cal = fit_mag_calibration(acc, raw, FS, t_ns=t)
    assert cal is not None
    path = tmp_path / "rec.mcap"
    with ArchiveWriter(path, RecordingInfo(subject="P1", start_ns=T0), [SensorInfo("S1", nominal_rate_hz=FS)]) as w:
        w.write(ImuBlock("S1", t[:10], acc[:10], None, raw[:10]))
        topic = write_record(w, "P1", "S1", cal)
    assert topic == "/P1/S1/calibration/mag"
    stored = read_records([path])["S1"]
    assert len(stored.segments) == 1 and stored.change_points == ()
    back = stored.segments[0].calibration
    assert back is not None
    np.testing.assert_array_equal(back.offset, cal.offset)
    np.testing.assert_array_equal(back.soft_iron, cal.soft_iron)
    assert back.as_dict() == cal.as_dict()
    # the official reader, decoding with the schema embedded in the file (not our generated class)
    with open(path, "rb") as fh:
        msgs = list(make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic]))
    assert len(msgs) == 1
    schema, channel, message, decoded = msgs[0]
    assert schema.name == "gyrofree.v2.MagCalibration" and channel.metadata["sensor"] == "S1"
    assert message.log_time == T0
    assert list(decoded.offset) == list(cal.offset)
    assert list(decoded.soft_iron) == list(cal.soft_iron.ravel())
    assert decoded.model == cal.model and decoded.samples == N and decoded.fitted_on == "/P1/S1/imu"
    assert decoded.norm_spread_after == cal.norm_spread_after
    with Archive(path) as a:  # the record is a channel of its own kind; the archive still reads as before
        kinds = {c.topic: c.kind for c in a.channels()}
        assert kinds[topic] == "calibration"
        assert a.read_imu("S1").t_ns.size == 10


def test_process_auto_fits_stores_and_applies(distorted: tuple[Path, np.ndarray, np.ndarray],
                                              tmp_path: Path) -> None:
    src, acc, raw = distorted
    out = tmp_path / "auto.mcap"
    rep = process(src, out, [("triad", {}), ("seed", {})], mag_calibration="auto")
    assert len(rep.calibration) == 1 and "S1: mag calibration fitted (hard+soft-iron" in rep.calibration[0]
    cal = read_records([out])["S1"].segments[0].calibration
    assert cal is not None
    np.testing.assert_allclose(cal.offset, B_HARD, atol=0.003)
    np.testing.assert_allclose(cal.soft_iron, np.linalg.inv(D_SOFT), atol=0.003)
    by = {c.estimator: c for c in rep.channels}
    assert by["triad"].mag_calibration == "/P1/S1/calibration/mag" and by["seed"].mag_calibration == ""
    with Archive(out) as a:
        q_triad = a.read_orientation("S1", "triad").q
        q_seed = a.read_orientation("S1", "seed").q
        meta = {r["topic"]: r for r in a.channel_records}
    assert meta["/P1/S1/orientation/triad"]["mag_calibration"] == "/P1/S1/calibration/mag"
    assert "mag_calibration" not in meta["/P1/S1/orientation/seed"]
    # triad got the corrected field, seed (as published) the stored one
    assert_stored_at(q_triad, toolkit.estimate("triad", acc, cal.apply(raw), FS), atol=1e-12)
    assert_stored_at(q_seed, toolkit.estimate("seed", acc, raw, FS), atol=1e-12)


def test_process_reuses_a_stored_calibration_and_none_copies_it(distorted: tuple[Path, np.ndarray, np.ndarray],
                                                                 tmp_path: Path) -> None:
    src, acc, raw = distorted
    first = tmp_path / "first.mcap"
    process(src, first, [("triad", {})], mag_calibration="auto")
    stored = read_records([first])["S1"]
    again = tmp_path / "again.mcap"
    rep = process(first, again, [("seed", {"mag_calibration": "on"})], mag_calibration="auto")
    assert rep.calibration == [rep.calibration[0]] and "stored mag calibration reused" in rep.calibration[0]
    assert repr(read_records([again])["S1"].as_dict()) == repr(stored.as_dict())  # repr: NaN == NaN
    with Archive(again) as a:
        q_seed = a.read_orientation("S1", "seed").q
    assert_stored_at(q_seed, toolkit.estimate("seed", acc, stored.apply(None, raw), FS), atol=1e-12)
    plain = tmp_path / "plain.mcap"
    rep = process(first, plain, [("triad", {})], mag_calibration="none")
    assert rep.calibration == [] and rep.channels[0].mag_calibration == ""
    assert repr(read_records([plain])["S1"].as_dict()) == repr(stored.as_dict())  # copied, not applied
    with Archive(plain) as a:
        assert_stored_at(a.read_orientation("S1", "triad").q, toolkit.estimate("triad", acc, raw, FS), atol=1e-12)


def test_process_auto_fits_nothing_when_no_estimator_reads_the_calibration(
        distorted: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path) -> None:
    src, acc, raw = distorted
    out = tmp_path / "seed.mcap"
    rep = process(src, out, [("seed", {})], mag_calibration="auto")
    assert rep.calibration == [] and read_records([out]) == {}
    assert [c.mag_calibration for c in rep.channels] == [""]
    with Archive(out) as a:
        assert_stored_at(a.read_orientation("S1", "seed").q, toolkit.estimate("seed", acc, raw, FS), atol=1e-12)
    # the same estimator asking for it gets it fitted and stored
    rep = process(src, tmp_path / "seed_on.mcap", [("seed", {"mag_calibration": "on"})], mag_calibration="auto")
    assert rep.channels[0].mag_calibration == "/P1/S1/calibration/mag"
    assert list(read_records([tmp_path / "seed_on.mcap"])) == ["S1"]


def test_process_auto_on_a_still_sensor_reports_why_and_stores_nothing(tmp_path: Path) -> None:
    n = 3000
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    mag = np.tile([0.0, 0.4, -0.9], (n, 1)) + 0.002 * np.random.default_rng(0).standard_normal((n, 3))
    src = _write(tmp_path / "still.mcap", acc, mag)
    out = tmp_path / "still.est.mcap"
    rep = process(src, out, [("triad", {})], mag_calibration="auto")
    assert rep.calibration == [rep.calibration[0]] and "S1: mag left uncalibrated: " in rep.calibration[0]
    assert "too still" in rep.calibration[0]
    assert read_records([out]) == {}


def test_cli_mag_calibration(distorted: tuple[Path, np.ndarray, np.ndarray], tmp_path: Path) -> None:
    src, _, _ = distorted
    res = CliRunner().invoke(app, ["process", str(src), "-o", str(tmp_path / "c.mcap"), "-e", "triad",
                                   "--mag-calibration", "auto"])
    assert res.exit_code == 0, res.output
    assert "S1: mag calibration fitted (hard+soft-iron, offset (+0.300, -0.200, +0.450)" in res.output
    bad = CliRunner().invoke(app, ["process", str(src), "-o", str(tmp_path / "d.mcap"), "-e", "triad",
                                   "--mag-calibration", "sometimes"])
    assert bad.exit_code == 2 and "--mag-calibration 'sometimes': expected one of none, auto" in bad.output
    assert not (tmp_path / "d.mcap").exists()
    bad = CliRunner().invoke(app, ["process", str(src), "-o", str(tmp_path / "e.mcap"), "-e",
                                   "seed:mag_calibration=maybe"])
    assert bad.exit_code == 2 and "mag_calibration must be on or off" in bad.output
