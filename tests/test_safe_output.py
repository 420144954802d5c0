"""Nothing on disk is lost: inputs, crash leftovers, symbolic links, folders (issue 14, class 1).

Every command's outputs go through :mod:`toolkit.safe_output`.  The properties are checked on generated
file names and on every kind of thing that may already sit at the output path or at its temporary name,
then through the real commands (``convert``, ``process``, ``doctor --recover``, ``export``, ``evaluate``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from toolkit.archive.writer import ArchiveWriter, incomplete_path
from toolkit.cli.main import app
from toolkit.errors import UserError
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo
from toolkit.safe_output import Outputs, check_output, leftovers

DATA = Path(__file__).parent / "data"
XSENS = DATA / "bad" / "clean_00B421AF.txt"
START = ["--start", "2024-01-31T08:00:00Z"]

# File names a user may give: spaces, brackets (rich markup), unicode, dots, leading dashes are all legal.
NAMES = st.text(st.characters(blacklist_categories=("Cs", "Cc"), blacklist_characters="/\x00"),
                min_size=1, max_size=24).filter(lambda s: s not in (".", "..") and len(s.encode()) < 200)
KINDS = ["nothing", "file", "symlink-to-file", "dangling-symlink", "folder", "fifo"]


def _make(path: Path, kind: str, target: Path) -> bytes | None:
    """Put a ``kind`` at ``path``; returns the bytes that must survive (of ``target`` for a symlink)."""
    if kind == "file":
        path.write_bytes(b"precious " + kind.encode())
        return path.read_bytes()
    if kind == "symlink-to-file":
        target.write_bytes(b"the link's target")
        path.symlink_to(target)
        return target.read_bytes()
    if kind == "dangling-symlink":
        path.symlink_to(target.with_name("nowhere"))
    elif kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    return None


def _state(folder: Path) -> dict[str, tuple]:
    out = {}
    for p in sorted(folder.rglob("*")):
        st_ = os.lstat(p)
        data = p.read_bytes() if p.is_file() and not p.is_symlink() else None
        link = os.readlink(p) if p.is_symlink() else None
        out[str(p.relative_to(folder))] = (st_.st_mode, data, link)
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=NAMES, at_final=st.sampled_from(KINDS), at_tmp=st.sampled_from(KINDS), force=st.booleans(),
       fail=st.booleans())
def test_outputs_never_destroy_what_is_there(name, at_final, at_tmp, force, fail):
    """Whatever sits at the output or at its temporary name: either it is a regular file that --force may
    replace (only by a complete new file), or it stays exactly as it was and the refusal says why."""
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        final = root / name
        _make(final, at_final, root / "target-a")
        _make(incomplete_path(final), at_tmp, root / "target-b")
        before = _state(root)
        outputs = Outputs(force=force)
        try:
            with outputs:
                fh = outputs.open(final)
                fh.write(b"new contents")
                fh.close()
                if fail:
                    raise RuntimeError("the command failed after writing")
        except UserError as e:
            msg = str(e)
            assert "nothing was written" in msg
            assert _state(root) == before
            reasons = []
            if at_tmp != "nothing":
                reasons.append("did not finish")
            if at_final not in ("nothing", "file"):
                reasons.append("replaces only regular files")
            if at_final == "file" and not force:
                reasons.append("pass force=True")
            assert reasons and any(r in msg for r in reasons), (reasons, msg)
            return
        except RuntimeError:
            assert _state(root) == before  # a failure leaves nothing new and changes nothing
            return
        assert at_tmp == "nothing" and (at_final == "nothing" or (at_final == "file" and force))
        assert final.read_bytes() == b"new contents" and not final.is_symlink()
        after = _state(root)
        assert set(after) == set(before) | {name}


def test_several_outputs_appear_together_or_not_at_all(tmp_path):
    outputs = Outputs()
    with pytest.raises(OSError), outputs:
        for i in range(3):
            with outputs.open(tmp_path / f"part{i}") as fh:
                fh.write(b"x")
        raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []
    with Outputs() as outputs:
        for i in range(3):
            outputs.open(tmp_path / f"part{i}").close()
        assert list(tmp_path.iterdir()) and not any(tmp_path.glob("part?"))  # nothing final before commit
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part0", "part1", "part2"]


def test_an_output_that_is_an_input_is_refused_also_through_links(tmp_path):
    src = tmp_path / "in.txt"
    src.write_bytes(b"raw data")
    (tmp_path / "hard.txt").hardlink_to(src)
    (tmp_path / "soft.txt").symlink_to(src)
    for out in (src, tmp_path / "hard.txt", tmp_path / "soft.txt", tmp_path / "." / "in.txt"):
        for force in (False, True):
            with pytest.raises(UserError, match="is an input"):
                check_output(out, force, inputs=[src])
    check_output(src, True, inputs=[src], replace_inputs=True)  # process --force may replace its input
    assert src.read_bytes() == b"raw data"


def test_numbered_leftovers_are_found(tmp_path):
    out = tmp_path / "a[1].mcap"  # glob characters in the name
    (tmp_path / "a[1].mcap.3.incomplete").write_bytes(b"x")
    (tmp_path / "a[1].mcap.x.incomplete").write_bytes(b"not ours")
    assert leftovers(out) == [tmp_path / "a[1].mcap.3.incomplete"]
    with pytest.raises(UserError, match="did not finish"):
        check_output(out, True)


# -- through the commands -----------------------------------------------------------------------------------


def _leftover(path: Path) -> bytes:
    """A crash leftover at ``path.incomplete``: an archive cut where a killed writer stopped (no summary)."""
    import numpy as np

    info = RecordingInfo(subject="crash", start_ns=1_700_000_000 * 10**9, converter="test")
    whole = path.with_name("whole-" + path.name)
    with ArchiveWriter(whole, info, [SensorInfo("S0", channels=("acc", "mag"), nominal_rate_hz=100)],
                       chunk_size=4096) as w:
        rng = np.random.default_rng(1)
        for k in range(20):
            t = info.start_ns + (np.arange(100, dtype=np.int64) + 100 * k) * 10_000_000
            w.write(ImuBlock("S0", t, rng.normal(size=(100, 3)), None, rng.normal(size=(100, 3))))
    data = whole.read_bytes()
    whole.unlink()
    data = data[: len(data) * 2 // 3]
    incomplete_path(path).write_bytes(data)
    return data


def test_doctor_recovers_a_leftover_into_its_own_final_name(tmp_path):
    """The 33-minutes case: ``doctor RUN.mcap.incomplete --recover RUN.mcap`` must keep the leftover."""
    run = tmp_path / "RUN.mcap"
    data = _leftover(run)
    left = incomplete_path(run)
    assert left.exists() and len(data) > 0
    r = CliRunner().invoke(app, ["doctor", str(left), "--recover", str(run)])
    assert r.exit_code == 0, r.output
    assert left.read_bytes() == data  # the only copy is untouched
    assert run.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["RUN.mcap", "RUN.mcap.incomplete"]
    r = CliRunner().invoke(app, ["doctor", str(run)])
    assert r.exit_code == 0, r.output


def test_convert_does_not_overwrite_a_crash_leftover(tmp_path):
    out = tmp_path / "X.mcap"
    data = _leftover(out)
    for extra in ([], ["--force"]):
        r = CliRunner().invoke(app, ["convert", str(XSENS), "-o", str(out), *START, *extra])
        assert r.exit_code == 2, r.output
        assert "did not finish" in r.output and "doctor" in r.output and "--recover" in r.output
        assert incomplete_path(out).read_bytes() == data and not out.exists()


def test_convert_refuses_to_write_over_its_input(tmp_path):
    src = tmp_path / "MT_012005D6_031-000_00B421AF.txt"
    src.write_bytes(XSENS.read_bytes())
    for out in (src, tmp_path / "link.txt"):
        if out != src:
            out.symlink_to(src)
        r = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), *START, "--force"])
        assert r.exit_code == 2, r.output
        assert src.read_bytes() == XSENS.read_bytes()
    assert not list(tmp_path.glob("*.incomplete"))


def test_no_command_replaces_a_symlink_or_a_folder(tmp_path):
    target = tmp_path / "elsewhere.mcap"
    target.write_bytes(b"someone's file")
    link = tmp_path / "out.mcap"
    link.symlink_to(target)
    folder = tmp_path / "folder.mcap"
    folder.mkdir()
    for out in (link, folder):
        r = CliRunner().invoke(app, ["convert", str(XSENS), "-o", str(out), *START, "--force"])
        assert r.exit_code == 2 and "replaces only regular files" in r.output, r.output
    assert target.read_bytes() == b"someone's file" and link.is_symlink() and folder.is_dir()
    ok = tmp_path / "ok.mcap"
    assert CliRunner().invoke(app, ["convert", str(XSENS), "-o", str(ok), *START]).exit_code == 0
    for args in (["process", str(ok), "-o", str(link), "--force"],
                 ["doctor", str(ok), "--recover", str(link), "--force"],
                 ["export", str(ok), "-o", str(link.with_name("x.parquet")), "--force", "--topic",
                  "/subject/00B421AF/imu"],
                 ["export", str(ok), "-o", str(link.with_name("x.sto")), "--format", "sto", "--force", "--source",
                  "reference"]):
        if args[0] == "export":
            link.with_name(Path(args[3]).name).symlink_to(target)
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 2 and "replaces only regular files" in r.output, (args, r.output)
    assert target.read_bytes() == b"someone's file"
    (tmp_path / "y.sto.incomplete").write_bytes(b"a leftover")
    r = CliRunner().invoke(app, ["export", str(ok), "-o", str(tmp_path / "y.sto"), "--format", "sto"])
    assert r.exit_code == 2 and "did not finish" in r.output, r.output
    assert (tmp_path / "y.sto.incomplete").read_bytes() == b"a leftover"
