"""Crashes and damage: SIGKILL a writer at random points, flip bytes, cut files; doctor, --recover, verify.

A killed writer must leave nothing at the final path (an existing file there stays byte for byte as it
was) and a ``.incomplete`` file that is readable up to its last complete chunk; ``gyrofree doctor
--recover`` turns that into a valid archive whose samples are exactly the ones written, in order.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from toolkit.archive.reader import Archive
from toolkit.archive.recover import recover
from toolkit.archive.verify import scan, verify_archive
from toolkit.archive.writer import ArchiveWriter, incomplete_path
from toolkit.cli.main import app
from toolkit.errors import UserError
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo

T0 = 1_700_000_000 * 10**9
RATE = 100
BLOCK = 100
CHUNK = 48 * 1024

# The child writes block k of sensor s from a generator seeded by (s, k): the test regenerates any block.
WRITER = rf"""
import sys
import numpy as np
from toolkit.archive.writer import ArchiveWriter
from toolkit.model import ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

out, n_blocks, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
T0, RATE, BLOCK = {T0}, {RATE}, {BLOCK}
info = RecordingInfo(subject="crash", start_ns=T0, converter="crash-test")
sensors = [SensorInfo("S0", channels=("acc", "gyr", "mag"), nominal_rate_hz=RATE, orientation_sources=("reference",)),
           SensorInfo("S1", channels=("acc", "mag"), nominal_rate_hz=RATE)]
with ArchiveWriter(out, info, sensors, force=True, chunk_size=chunk) as w:
    for k in range(n_blocks):
        t = T0 + (np.arange(BLOCK, dtype=np.int64) + k * BLOCK) * (10**9 // RATE)
        for s in (0, 1):
            rng = np.random.default_rng([s, k])
            acc, gyr, mag = rng.normal(size=(3, BLOCK, 3))
            w.write(ImuBlock(f"S{{s}}", t, acc, gyr if s == 0 else None, mag))
        q = np.random.default_rng([9, k]).normal(size=(BLOCK, 4))
        w.write(OrientationBlock("S0", "reference", t, q / np.linalg.norm(q, axis=1, keepdims=True)))
        if k == 0:
            print("started", flush=True)
"""


def expected_block(sensor: int, k: int) -> ImuBlock:
    t = T0 + (np.arange(BLOCK, dtype=np.int64) + k * BLOCK) * (10**9 // RATE)
    rng = np.random.default_rng([sensor, k])
    acc, gyr, mag = rng.normal(size=(3, BLOCK, 3))
    return ImuBlock(f"S{sensor}", t, acc, gyr if sensor == 0 else None, mag)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _wait_until_written(proc: subprocess.Popen, path: Path, min_bytes: int, limit_s: float = 120.0) -> None:
    """Return once ``path`` holds at least ``min_bytes``, ``proc`` has ended or ``limit_s`` have passed
    (polling; no timing is asserted)."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and path.stat().st_size >= min_bytes:
            return
        time.sleep(0.005)


def _kill_when(proc: subprocess.Popen, path: Path, min_bytes: int, limit_s: float = 120.0) -> None:
    """SIGKILL ``proc`` once ``path`` holds at least ``min_bytes``."""
    _wait_until_written(proc, path, min_bytes, limit_s)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def _start_simulation(out: Path, *options: str, text: bool = False) -> subprocess.Popen:
    """The real command as users run it (its console script): ``gyrofree simulate`` of 6 h, 2 sensors, into
    ``out``."""
    exe = Path(sys.executable).with_name("gyrofree")
    if not exe.exists():
        pytest.skip("console script not installed")
    return subprocess.Popen([str(exe), "simulate", "--duration", "6h", "--sensors", "2", "-q", *options, "-o",
                             str(out)], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=text)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_sigkill_at_a_random_point_leaves_a_recoverable_prefix(tmp_path, seed):
    out = tmp_path / "run.mcap"
    out.write_bytes(b"an older archive the user still has")  # --force must not touch it before completion
    before = out.read_bytes()
    kill_at = random.Random(seed).randint(CHUNK // 2, 12 * CHUNK)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out), "3000", str(CHUNK)], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _kill_when(proc, incomplete_path(out), kill_at)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert out.read_bytes() == before, "the final path changed although the writer never finished"

    partial = incomplete_path(out)
    rep = scan(partial)
    assert rep.mcap and not rep.complete
    assert not rep.bad_chunks, rep.problems
    assert all("truncated" in p or "without a footer" in p or "record header" in p for p in rep.problems)
    # Readable up to the last complete chunk: what follows is at most one partial chunk (+ its index).
    assert rep.size - rep.readable_until <= CHUNK + 16 * 1024
    assert rep.chunks, "the kill point is past the first chunk, so at least one chunk is complete"

    fixed = tmp_path / "fixed.mcap"
    res = recover(partial, fixed)
    assert res.rebuilt_metadata
    assert verify_archive(fixed).ok, verify_archive(fixed).text()
    with Archive(fixed) as a:
        assert a.info.subject == "crash"
        assert any("recovered by gyrofree doctor" in w for w in a.info.warnings)
        for s in (0, 1):
            got = a.read_imu(f"S{s}")
            n = len(got)  # a prefix of what was written, however the writer grouped samples into messages
            assert n >= 1
            assert a.sensor_stats[f"S{s}"]["samples"] == n
            want = [expected_block(s, k) for k in range(-(-n // BLOCK))]
            np.testing.assert_array_equal(got.t_ns, np.concatenate([b.t_ns for b in want])[:n])
            np.testing.assert_array_equal(got.acc, np.concatenate([b.acc for b in want])[:n])
            np.testing.assert_array_equal(got.mag, np.concatenate([b.mag for b in want])[:n])
            if s == 0:
                np.testing.assert_array_equal(got.gyr, np.concatenate([b.gyr for b in want])[:n])
            else:
                assert got.gyr is None
        q = a.read_orientation("S0", "reference")
        assert len(q) >= 1 and np.all(np.diff(q.t_ns) > 0)
    # every message in a complete chunk was recovered, none invented
    assert res.messages == rep.messages


def test_a_writer_killed_before_its_first_chunk_leaves_nothing_to_recover(tmp_path):
    out = tmp_path / "early.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out), "3000", str(64 * 1024 * 1024)], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"started"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    partial = incomplete_path(out)
    rep = scan(partial)
    assert not rep.chunks
    with pytest.raises(UserError, match="nothing to recover"):
        recover(partial, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists() and not incomplete_path(tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_sigkill_of_gyrofree_simulate(tmp_path):
    """The real command: a long simulation killed mid-way; doctor reports it, --recover rescues it."""
    out = tmp_path / "sim.mcap"
    proc = _start_simulation(out, "--rate", "50")
    _kill_when(proc, incomplete_path(out), random.Random(7).randint(5, 9) * 1024 * 1024, limit_s=300)
    if proc.returncode == 0:
        pytest.skip("the simulation finished before the kill point")
    assert not out.exists()
    partial = incomplete_path(out)
    runner = CliRunner()
    r = runner.invoke(app, ["doctor", str(partial), "--json"])
    assert r.exit_code == 1, r.output
    report = json.loads(r.stdout)
    assert report["mcap"] and not report["complete"] and report["chunks"]["damaged"] == 0
    assert report["chunks"]["usable"] >= 1
    fixed = tmp_path / "fixed.mcap"
    r = runner.invoke(app, ["doctor", str(partial), "--recover", str(fixed)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["doctor", str(fixed)])
    assert r.exit_code == 0, r.output
    with Archive(fixed) as a:
        assert a.info.subject == "sim"
        for s in a.sensor_names:
            imu = a.read_imu(s)
            assert len(imu) > 0 and np.all(np.diff(imu.t_ns) > 0)
            np.testing.assert_allclose(np.median(np.linalg.norm(imu.acc, axis=1)), 9.81, rtol=0.2)


# -- damage other than a crash ------------------------------------------------------------------------------


def _archive(path: Path, blocks: int = 40, attach: bytes | None = None, sources: list | None = None) -> Path:
    from toolkit.model import SourceFile

    info = RecordingInfo(subject="dmg", start_ns=T0, converter="test",
                         sources=[SourceFile(**s) for s in (sources or [])])
    sensors = [SensorInfo("S0", channels=("acc", "gyr", "mag"), nominal_rate_hz=RATE)]
    with ArchiveWriter(path, info, sensors, chunk_size=CHUNK) as w:
        if attach is not None:
            w.attach("source.txt", attach, "text/plain")
        for k in range(blocks):
            w.write(expected_block(0, k))
    return path


def test_a_flipped_byte_in_the_summary_is_refused_by_readers_and_recovered(tmp_path):
    """The summary (channel topics, schemas, chunk index) is what the reader trusts; it carries a CRC in the
    footer that only ``info --verify`` checked: a flipped topic letter ('/imu' -> '/iMu') was read as is and
    ``process`` wrote its output from it with exit status 0."""
    good = _archive(tmp_path / "good.mcap", blocks=8)
    data = bytearray(good.read_bytes())
    summary_start = int.from_bytes(data[-8 - 20:-8 - 12], "little")  # the footer's summary_start
    at = data.index(b"/dmg/S0/imu", summary_start) + len("/dmg/S0/i")
    data[at] ^= 0x20
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(UserError, match="summary section .* is damaged"):
        Archive([bad])
    for cmd in (["info", str(bad)], ["process", str(bad), "-o", str(tmp_path / "p.mcap"), "-e", "triad"],
                ["export", str(bad), "-o", str(tmp_path / "x")]):
        res = CliRunner().invoke(app, cmd)
        assert res.exit_code == 2 and "summary section" in res.output and "--recover" in res.output, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "good.mcap"]
    assert not verify_archive(bad).ok
    recover(bad, tmp_path / "rescued.mcap")
    with Archive([tmp_path / "rescued.mcap"]) as a, Archive([good]) as b:
        np.testing.assert_array_equal(a.read_imu("S0").acc, b.read_imu("S0").acc)


def test_a_flipped_byte_inside_a_chunk_is_found_and_the_rest_recovered(tmp_path):
    from toolkit.archive.codec import blocks as codec

    good = _archive(tmp_path / "good.mcap")
    # which samples each chunk holds (however the writer batches blocks into messages and chunks)
    channels: dict[int, str] = {}
    chunk_times: list[np.ndarray] = []

    def collect(_chunk, records) -> None:
        times = []
        for rec in records:
            if hasattr(rec, "topic"):
                channels[rec.id] = rec.topic
            elif hasattr(rec, "channel_id") and channels.get(rec.channel_id, "").endswith("/imu"):
                times.append(codec.decode_message(codec.IMU_SCHEMA, rec.data, "S").t_ns)
        chunk_times.append(np.concatenate(times) if times else np.empty(0, np.int64))

    rep = scan(good, on_chunk=collect)
    assert len(rep.chunks) >= 4 and all(c.crc == "ok" for c in rep.chunks)
    data = bytearray(good.read_bytes())
    victim = rep.chunks[2]
    assert chunk_times[2].size > 0
    data[victim.offset + victim.length - 100] ^= 0x40
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))

    v = verify_archive(bad)
    assert not v.ok
    assert any("chunk 3" in p and "damaged" in p for p in v.problems)
    # reading it fails loudly instead of returning altered samples
    with Archive(bad) as a, pytest.raises(UserError, match="damaged archive.*gyrofree doctor"):
        a.read_imu("S0")

    r = CliRunner().invoke(app, ["doctor", str(bad)])
    assert r.exit_code == 1 and "1 damaged" in r.output
    r = CliRunner().invoke(app, ["info", str(bad), "--verify", "--json"])
    assert r.exit_code == 1, r.output
    assert json.loads(r.stdout)["verify"]["ok"] is False and "chunk 3" in r.stdout
    r = CliRunner().invoke(app, ["info", str(good), "--verify", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["verify"]["ok"] is True
    fixed = tmp_path / "fixed.mcap"
    res = recover(bad, fixed)
    assert not res.rebuilt_metadata  # the metadata survived; only the sensor statistics are recomputed
    every = [expected_block(0, k) for k in range(40)]
    t_all = np.concatenate([b.t_ns for b in every])
    keep = ~np.isin(t_all, chunk_times[2])
    with Archive(fixed) as a:
        got = a.read_imu("S0")
        assert a.sensor_stats["S0"]["samples"] == len(got) == int(keep.sum())
        np.testing.assert_array_equal(got.t_ns, t_all[keep])
        np.testing.assert_array_equal(got.acc, np.concatenate([b.acc for b in every])[keep])
        assert a.sensor_stats["S0"]["gaps"] == 1  # the lost chunk is a gap, not compressed time
    assert verify_archive(fixed).ok


def test_a_recovered_archive_reads_whole_windows_when_orientation_messages_are_the_longest(tmp_path):
    """Time-window reads widen their start by the sensor's longest stored message (``stats.max_block_ns``); the
    statistics a recovery writes (those of an unfinished file are lost with it) count every block channel's
    messages, not only the imu ones: here imu messages span 0.49 s and orientation messages 1.49 s.  (The recovered
    file said 0.49 s, and windows starting in the first second of an orientation message just after a chunk
    boundary lost its samples.)"""
    from toolkit.model import OrientationBlock

    n = 3000
    t = T0 + np.arange(n, dtype=np.int64) * (10**9 // RATE)
    rng = np.random.default_rng(3)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    with ArchiveWriter(tmp_path / "a.mcap", RecordingInfo(subject="P", start_ns=T0),
                       [SensorInfo("S", channels=("acc",), nominal_rate_hz=RATE)], chunk_size=4096) as w:
        for i in range(0, n, 50):
            w.write(ImuBlock("S", t[i:i + 50], np.round(rng.normal(size=(50, 3)), 4)))
        for i in range(0, n, 150):
            w.write(OrientationBlock("S", "reference", t[i:i + 150], q[i:i + 150]))
    data = (tmp_path / "a.mcap").read_bytes()
    incomplete = tmp_path / "run.mcap.incomplete"  # a killed writer's file: every chunk, no metadata
    incomplete.write_bytes(data[: int(len(data) * 0.9)])
    recover(incomplete, tmp_path / "r.mcap", chunk_size=4096)
    with Archive(tmp_path / "r.mcap") as a:
        assert a.max_block_ns == 149 * (10**9 // RATE)
        whole = a.read_orientation("S", "reference")
        assert len(whole) > 2000
        for k in range(0, 2000, 7):
            lo, hi = int(t[k]), int(t[k + 300])
            sel = (whole.t_ns >= lo) & (whole.t_ns < hi)
            np.testing.assert_array_equal(a.read_orientation("S", "reference", lo, hi).t_ns, whole.t_ns[sel])


@pytest.mark.parametrize("cut", [0, 5, 8, 20, 0.5, -30, -1])
def test_truncated_archives_are_reported_not_crashed_on(tmp_path, cut):
    good = _archive(tmp_path / "good.mcap")
    data = good.read_bytes()
    n = int(len(data) * cut) if isinstance(cut, float) else (cut if cut >= 0 else len(data) + cut)
    f = tmp_path / "cut.mcap"
    f.write_bytes(data[:n])
    rep = scan(f)
    assert rep.problems
    assert not rep.complete
    r = CliRunner().invoke(app, ["doctor", str(f)])
    assert r.exit_code in (1, 2), r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    r = CliRunner().invoke(app, ["info", str(f)])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_verify_checks_attached_source_sha256(tmp_path):
    import hashlib

    src = b"PacketCounter\tAcc_X\n00001\t9.81\n"
    rec = {"name": "source.txt", "sha256": hashlib.sha256(src).hexdigest(), "size": len(src)}
    ok = _archive(tmp_path / "ok.mcap", 5, attach=src, sources=[rec])
    v = verify_archive(ok)
    assert v.ok, v.text()
    assert any("source source.txt: attached copy matches" in c for c in v.checks)

    wrong = _archive(tmp_path / "wrong.mcap", 5, attach=src + b"tampered", sources=[rec])
    v = verify_archive(wrong)
    assert not v.ok and any("source source.txt" in p and "sha256" in p for p in v.problems)

    absent = _archive(tmp_path / "absent.mcap", 5, sources=[rec])
    v = verify_archive(absent)
    assert v.ok and any("not attached" in n for n in v.notes)


def test_verify_and_doctor_on_files_that_are_not_gyrofree_archives(tmp_path):
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with open(other, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for i in range(10):
            w.add_message(cid, log_time=T0 + i, data=b"\x00\x01\x00\x00hi", publish_time=T0 + i)
        w.finish()
    v = verify_archive(other)
    assert not v.ok and any("not a gyrofree archive" in p and "someone else" in p for p in v.problems)
    r = CliRunner().invoke(app, ["doctor", str(other)])
    assert r.exit_code == 0 and "not a gyrofree archive" in r.output  # sound, just not ours

    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    r = CliRunner().invoke(app, ["doctor", str(empty)])
    assert r.exit_code == 2 and "empty file" in r.output
    text = tmp_path / "text.mcap"
    text.write_text("PacketCounter\tAcc_X\n")
    r = CliRunner().invoke(app, ["doctor", str(text), "--recover", str(tmp_path / "r.mcap")])
    assert r.exit_code == 2 and "not an MCAP file" in r.output
    assert not (tmp_path / "r.mcap").exists()
    r = CliRunner().invoke(app, ["doctor", str(tmp_path / "missing.mcap")])
    assert r.exit_code == 2 and "no such file" in r.output


def test_recover_refuses_to_overwrite(tmp_path):
    good = _archive(tmp_path / "good.mcap", 3)
    with pytest.raises(UserError, match="must not overwrite"):
        recover(good, good)
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"keep me")
    r = CliRunner().invoke(app, ["doctor", str(good), "--recover", str(existing)])
    assert r.exit_code == 2 and "exists" in r.output
    assert existing.read_bytes() == b"keep me"


FULL_DISK = r"""
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # writes past the limit fail with EFBIG, like a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
sys.argv = ["gyrofree", *sys.argv[2:]]
from toolkit.cli.main import main
main()
"""


@pytest.mark.parametrize("limit", [2_000, 40_000, 90_000])
def test_a_full_disk_fails_cleanly_and_keeps_the_old_file(tmp_path, limit):
    """Writes that fail mid-way (EFBIG here, ENOSPC on a full disk): exit 2 naming the output, no partial file,
    and the file that --force would have replaced is still there, byte for byte."""
    src = Path(__file__).parent / "data" / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
    out = tmp_path / "out.mcap"
    out.write_bytes(b"yesterday's archive")
    p = subprocess.run([sys.executable, "-c", FULL_DISK, str(limit), "convert", str(src), "-o", str(out), "--force"],
                       env=_env(), capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.startswith("error:") and str(out) in p.stderr and "File too large" in p.stderr
    assert out.read_bytes() == b"yesterday's archive"
    assert not incomplete_path(out).exists()


@pytest.mark.slow
@pytest.mark.parametrize(("signum", "status", "said"), [(signal.SIGINT, 130, "interrupted"),
                                                         (signal.SIGTERM, 143, "signal 15"),
                                                         (signal.SIGHUP, 129, "signal 1")])
def test_ctrl_c_removes_the_partial_file(tmp_path, signum, status, said):
    """SIGINT (Ctrl-C) is not a crash: the writer aborts, nothing is left, exit status 130 with one message.

    Nor is SIGTERM (``kill``, ``timeout``, a batch scheduler) or SIGHUP (the terminal closed): they killed the
    process on the spot, leaving ``sim.mcap.incomplete``, which then made every rerun refuse the output."""
    out = tmp_path / "sim.mcap"
    out.write_bytes(b"keep")
    proc = _start_simulation(out, "--force", text=True)
    _wait_until_written(proc, incomplete_path(out), 2 * 1024 * 1024 + 1, limit_s=300)
    if proc.poll() is not None:
        pytest.skip("the simulation finished before the interrupt")
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0 and out.read_bytes()[:8] == b"\x89MCAP0\r\n":
        # Seen once in a full-suite run on a loaded machine and never in 36 targeted runs: the simulation had
        # completed (a valid archive at the final path) when the signal was delivered.
        pytest.skip("the simulation completed before the interrupt was delivered")
    assert proc.returncode == status, err
    assert "Traceback" not in err and said in err
    assert out.read_bytes() == b"keep"
    assert not incomplete_path(out).exists()
