"""``gyrofree study run`` on real Dask: a scheduler and two workers started here as separate processes on
127.0.0.1 (``dask scheduler``, ``dask worker``), and a LocalCluster.  Every output is byte-identical to a
serial run; killing a worker mid-run loses nothing.  Every process started is stopped."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers.study_data import ONE_DAY, make_study, outputs

from toolkit.study.config import load_study
from toolkit.study.run import run_study
from toolkit.study.simulate import copy_study_inputs

BIN = Path(sys.executable).parent


def _stop(p: subprocess.Popen) -> None:
    """Stop a process group we started (SIGTERM, then SIGKILL)."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=15)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=15)


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                cwd=log.parent)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny study, run serially in this process: what every Dask run must reproduce byte for byte."""
    root = make_study(tmp_path_factory.mktemp("reference") / "s")
    summary = run_study(load_study(root), serial=True)
    assert summary.ok and len(summary.results) == 6
    return root


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """``dask scheduler`` on a free loopback port and two single-threaded ``dask worker`` processes."""
    d = tmp_path_factory.mktemp("cluster")
    sched_file = d / "scheduler.json"
    procs = [_spawn([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], d / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert procs[0].poll() is None, (d / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(_spawn([str(BIN / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                 "--no-dashboard", "--name", f"w{i}", "--local-directory", str(d / f"w{i}")],
                                d / f"worker{i}.log"))
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=90)
        yield address, procs
    finally:
        for p in reversed(procs):
            _stop(p)


def _study_run(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "gyrofree"), "study", "run", str(root), *args], capture_output=True,
                          text=True, timeout=600)


def _final(root: Path) -> dict[str, bytes]:
    """Outputs without the temporary files a killed task may leave (``.name.tmp``, ``*.incomplete``)."""
    return {k: v for k, v in outputs(root).items()
            if not Path(k).name.startswith(".") and not k.endswith(".incomplete")}


def test_scheduler_and_workers_give_the_serial_bytes(reference: Path, cluster: tuple[str, list],
                                                     tmp_path: Path) -> None:
    address, _ = cluster
    root = copy_study_inputs(reference, tmp_path / "s")
    r = _study_run(root, "--scheduler", address)
    assert r.returncode == 0, r.stderr
    assert f"on {address}" in r.stderr
    assert "6 tasks" in r.stderr and "6 computed, 0 up to date, 0 failed" in r.stderr
    got, want = outputs(root), outputs(reference)
    assert sorted(got) == sorted(want) and len(want) == 18  # 4 archives, 4 processed, 4 results, 6 manifests
    assert [k for k in want if got[k] != want[k]] == []
    # both workers took part (the two conversions start at once, one on each idle worker)
    assert len(set(re.findall(r"\(\d+\.\d+ s, \d+\.\d+ s CPU, peak RSS \d+ MB on (\S+)\)", r.stderr))) == 2, r.stderr


def test_killing_a_worker_mid_run_loses_nothing(reference: Path, cluster: tuple[str, list],
                                                tmp_path: Path) -> None:
    address, procs = cluster
    root = copy_study_inputs(reference, tmp_path / "s")
    log = tmp_path / "run.log"
    run = _spawn([str(BIN / "gyrofree"), "study", "run", str(root), "--scheduler", address], log)
    try:
        deadline = time.monotonic() + 300
        while not list((root / "state").glob("*/*.json")) if (root / "state").exists() else True:
            assert run.poll() is None, log.read_text()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        done_at_kill = len(list((root / "state").glob("*/*.json")))
        os.killpg(procs[2].pid, signal.SIGKILL)  # the second worker, nanny and all
        procs[2].wait(timeout=30)
        rc = run.wait(timeout=600)
    finally:
        _stop(run)
    text = log.read_text()
    if done_at_kill == 6:
        pytest.skip("the run had finished before the worker was killed")
    if rc != 0:  # the run may report tasks lost with the worker; a rerun computes only those
        r = _study_run(root, "--scheduler", address)
        assert r.returncode == 0, r.stderr
        m = re.search(r"(\d+) computed, (\d+) up to date, 0 failed", r.stderr)
        assert m and int(m[2]) >= done_at_kill, r.stderr
    else:  # a task that finished on the killed worker but whose result was lost runs again: up to date
        m = re.search(r"6 tasks in .* (\d+) computed, (\d+) up to date, 0 failed", text)
        assert m and int(m[1]) + int(m[2]) == 6, text
    got, want = _final(root), outputs(reference)
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []


def test_local_cluster_gives_the_serial_bytes_and_a_dashboard(reference: Path, tmp_path: Path) -> None:
    root = copy_study_inputs(reference, tmp_path / "s")
    r = _study_run(root, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "LocalCluster(2 workers)" in r.stderr
    assert re.search(r"Dask dashboard: http://127\.0\.0\.1:\d+/status", r.stderr), r.stderr
    got, want = outputs(root), outputs(reference)
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []
    r = _study_run(root, "--workers", "1", "--no-dashboard")
    assert r.returncode == 0 and "0 computed, 6 up to date, 0 failed" in r.stderr, r.stderr
    assert "dashboard" not in r.stderr


def test_a_one_day_recording_is_one_dask_task_with_the_serial_bytes(cluster: tuple[str, list],
                                                                    tmp_path: Path) -> None:
    """Its convert and day steps run back to back on one worker (no round trip through the client)."""
    address, _ = cluster
    reference = make_study(tmp_path / "ref", ONE_DAY)
    serial = run_study(load_study(reference), serial=True)
    assert serial.ok and [(r.stage, r.name) for r in serial.results] == [("convert", "sim"), ("day", "sim")] * 2
    root = copy_study_inputs(reference, tmp_path / "s")
    summary = run_study(load_study(root), scheduler=address)
    assert summary.ok and len(summary.results) == 4
    for rec in ("S01/sim", "S02/sim"):
        convert, day = [r for r in summary.results if r.recording == rec]
        assert (convert.stage, day.stage) == ("convert", "day")
        assert day.worker == convert.worker and day.started >= convert.started + convert.seconds
    got, want = outputs(root), outputs(reference)
    assert sorted(got) == sorted(want) and len(want) == 10  # 2 archives, 2 processed, 2 results, 4 manifests
    assert [k for k in want if got[k] != want[k]] == []
