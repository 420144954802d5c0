"""One command's outputs appear together or not at all, also when the disk fills up (issue 14, class 4).

Each command runs with its outputs on a really full disk: a small tmpfs mounted in a private mount
namespace (``unshare --user --map-root-user --mount``; nothing outside the test sees it).  Where user
namespaces are not available the same runs use a file-size limit (``RLIMIT_FSIZE``), which fails the
writes the same way (EFBIG instead of ENOSPC).  The disk is sized from a clean run so that it fills up
while the *last* output is written: earlier outputs are then complete, and must still not appear.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolkit.cli.main import app

DATA = Path(__file__).parent / "data"
XSENS = DATA / "bad" / "clean_00B421AF.txt"
PAGE = 4096
ROOT = Path(__file__).resolve().parents[1]

# Runs inside the private mount namespace: mount the tmpfs, put the old files there, run the command,
# report its exit status, its stderr and every file left (name -> size, first bytes).
RUN_ON_FULL_DISK = r"""
import json, os, resource, signal, subprocess, sys
spec = json.loads(sys.argv[1])
folder = spec["folder"]
os.makedirs(folder, exist_ok=True)
if spec["mode"] == "tmpfs":
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={spec['size']}", "tmpfs", folder], check=True)
for name, text in spec["before"].items():
    with open(os.path.join(folder, name), "w") as f:
        f.write(text)
def limit():
    if spec["mode"] == "fsize":
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (spec["size"], spec["size"]))
code = "import sys; from toolkit.cli.main import main; sys.argv = ['gyrofree', *sys.argv[1:]]; main()"
p = subprocess.run([sys.executable, "-c", code, *spec["args"]], capture_output=True, text=True,
                   preexec_fn=limit, timeout=300)
files = {}
for d, _, names in os.walk(folder):
    for n in names:
        path = os.path.join(d, n)
        with open(path, "rb") as f:
            files[os.path.relpath(path, folder)] = [os.path.getsize(path), f.read(40).decode("latin-1")]
    if d != folder:
        files.setdefault(os.path.relpath(d, folder) + "/", [0, ""])
print(json.dumps({"rc": p.returncode, "stderr": p.stderr, "files": files}))
"""


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None:
        return False
    try:
        p = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs $d && umount $d && rmdir $d"],
                           capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return p.returncode == 0


MODES = [os.environ.get("GYROFREE_FULL_DISK") or ("tmpfs" if _namespaces_work() else "fsize")]
"""How the disk is filled: GYROFREE_FULL_DISK=fsize forces the file-size limit."""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_full(mode: str, folder: Path, size: int, args: list[str], before: dict[str, str] | None = None) -> dict:
    spec = {"mode": mode, "folder": str(folder), "size": size, "args": args, "before": before or {}}
    cmd = [sys.executable, "-c", RUN_ON_FULL_DISK, json.dumps(spec)]
    if mode == "tmpfs":
        cmd = ["unshare", "--user", "--map-root-user", "--mount", *cmd]
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


def disk_for(sizes: list[int], mode: str) -> int:
    """A disk one page too small for files of ``sizes`` (tmpfs), or a per-file limit just under the largest."""
    if mode == "tmpfs":
        return (sum(-(-s // PAGE) for s in sizes) - 1) * PAGE
    return max(sizes) - 1


def assert_nothing_new(res: dict, before: dict[str, str]) -> None:
    assert res["rc"] == 2, res["stderr"]
    assert "Traceback" not in res["stderr"], res["stderr"]
    # (Rerun's own log lines about the failed write may come first.)
    assert any(line.startswith("error:") for line in res["stderr"].splitlines()), res["stderr"]
    left = {k: v for k, v in res["files"].items()}
    assert set(left) == set(before), f"left behind: {sorted(set(left) - set(before))}"
    for name, text in before.items():
        assert left[name][1] == text[:40]


@pytest.fixture(scope="module")
def processed(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("inputs")
    runner = CliRunner()
    r = runner.invoke(app, ["convert", str(XSENS), "-o", str(d / "raw.mcap"), "--start", "2024-01-31T08:00:00Z"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["process", str(d / "raw.mcap"), "-o", str(d / "p.mcap"), "-e", "seed"])
    assert r.exit_code == 0, r.output
    return d / "p.mcap"


def _sizes(folder: Path) -> list[int]:
    return [p.stat().st_size for p in sorted(folder.rglob("*")) if p.is_file()]


@pytest.mark.parametrize("mode", MODES)
def test_simulate_split_hour_onto_a_full_disk_leaves_no_hour_file(tmp_path, mode):
    args = ["simulate", "--sensors", "1", "--rate", "20", "--duration", "150m", "--split", "hour", "-q"]
    clean = tmp_path / "clean"
    clean.mkdir()
    r = CliRunner().invoke(app, [*args, "-o", str(clean / "sim.mcap")])
    assert r.exit_code == 0, r.output
    sizes = _sizes(clean)
    assert len(sizes) == 3
    full = tmp_path / "full"
    before = {"sim.20240101T00.mcap": "yesterday's hour 0"}
    res = run_full(mode, full, disk_for(sizes, mode) + (PAGE if mode == "tmpfs" else 0),
                   [*args, "--force", "-o", str(full / "sim.mcap")], before)
    assert_nothing_new(res, before)
    assert "sim." in res["stderr"] and "nothing was written" in res["stderr"]


@pytest.mark.parametrize("mode", MODES)
def test_evaluate_json_and_plot_appear_together_or_not_at_all(tmp_path, processed, mode):
    clean = tmp_path / "clean"
    clean.mkdir()
    r = CliRunner().invoke(app, ["evaluate", str(processed), "--json", str(clean / "e.json"), "--plot",
                                 str(clean / "e.png")])
    assert r.exit_code == 0, r.output
    sizes = _sizes(clean)
    full = tmp_path / "full"
    res = run_full(mode, full, disk_for(sizes, mode),
                   ["evaluate", str(processed), "--json", str(full / "e.json"), "--plot", str(full / "e.png")])
    assert_nothing_new(res, {})


@pytest.mark.parametrize("mode", MODES)
def test_a_failed_export_leaves_no_folder_and_no_file(tmp_path, processed, mode):
    clean = tmp_path / "clean"
    r = CliRunner().invoke(app, ["export", str(processed), "-o", str(clean / "a" / "b")])
    assert r.exit_code == 0, r.output
    sizes = _sizes(clean)
    assert len(sizes) >= 2
    full = tmp_path / "full"
    res = run_full(mode, full, disk_for(sizes, mode), ["export", str(processed), "-o", str(full / "a" / "b")])
    assert_nothing_new(res, {})


@pytest.fixture(scope="module")
def four_minutes(tmp_path_factory) -> Path:
    """An archive whose .rrd (about 2.5 MB) is larger than the room a view needs to start."""
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    r = CliRunner().invoke(app, ["simulate", "-o", str(path), "--sensors", "1", "--duration", "4m", "-q"])
    assert r.exit_code == 0, r.output
    return path


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("fraction", [0.02, 0.5, 0.97])
def test_view_rrd_onto_a_full_disk_fails_cleanly(tmp_path, four_minutes, mode, fraction):
    """Rerun's file sink logs a failed write and returns normally (a cut .rrd), raises 'File-writer thread
    shut down prematurely', or hangs when its first write fails: each must end in exit 2 and no file."""
    clean = tmp_path / "clean"
    clean.mkdir()
    r = CliRunner().invoke(app, ["view", str(four_minutes), "--rrd", str(clean / "v.rrd")])
    assert r.exit_code == 0, r.output
    size = _sizes(clean)[0]
    assert size > 1024 * 1024  # (about 2 MB: archive v2 stores simulate's values at its quantum)
    full = tmp_path / "full"
    before = {"v.rrd": "an older recording"}
    res = run_full(mode, full, int(size * fraction) // PAGE * PAGE,
                   ["view", str(four_minutes), "--rrd", str(full / "v.rrd"), "--force"], before)
    assert_nothing_new(res, before)
    assert "v.rrd" in res["stderr"], res["stderr"]
