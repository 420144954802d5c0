"""``info`` and ``doctor`` with ``--quiet``: no report, only errors, and the exit status as the answer."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from toolkit.archive.verify import scan

runner = CliRunner()


def _app():  # noqa: ANN202
    from toolkit.cli.main import app

    return app


def _damaged_copy(src: Path, dst: Path) -> Path:
    """``src`` with one byte flipped in the middle of its first chunk's records (a CRC mismatch)."""
    data = bytearray(src.read_bytes())
    rep = scan(src)
    assert rep.complete and not rep.bad_chunks
    start, end = rep.chunks[0].offset, rep.chunks[0].offset + rep.chunks[0].length
    data[(start + end) // 2] ^= 0x40
    dst.write_bytes(bytes(data))
    return dst


def test_info_quiet_prints_nothing_and_verify_answers_by_exit_status(small_archive, tmp_path: Path) -> None:
    path, _ = small_archive
    loud = runner.invoke(_app(), ["info", str(path), "--verify"])
    assert loud.exit_code == 0 and "verify: OK" in loud.output
    quiet = runner.invoke(_app(), ["info", str(path), "--verify", "--quiet"])
    assert quiet.exit_code == 0 and quiet.output == ""
    bad = _damaged_copy(path, tmp_path / "bad.mcap")
    loud = runner.invoke(_app(), ["info", str(bad), "--verify"])
    assert loud.exit_code == 1 and "verify: FAILED" in loud.output
    quiet = runner.invoke(_app(), ["info", str(bad), "--verify", "-q"])
    assert quiet.exit_code == 1 and quiet.output == ""


def test_doctor_quiet_prints_nothing_and_still_recovers(small_archive, tmp_path: Path) -> None:
    path, _ = small_archive
    assert runner.invoke(_app(), ["doctor", str(path), "--quiet"]).output == ""
    bad = _damaged_copy(path, tmp_path / "bad.mcap")
    r = runner.invoke(_app(), ["doctor", str(bad), "--quiet"])
    assert r.exit_code == 1 and r.output == ""
    out = tmp_path / "rescued.mcap"
    r = runner.invoke(_app(), ["doctor", str(bad), "--recover", str(out), "--quiet"])
    assert r.exit_code == 0 and r.output == ""
    rescued = scan(out)
    assert rescued.complete and not rescued.bad_chunks and 0 < rescued.messages < scan(path).messages
