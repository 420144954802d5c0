"""Progress of ``view`` and ``export`` without a terminal: periodic log lines with counts and ETA, a last line
when done; nothing with ``--quiet``.  (The interval is set to 0 s so that a short test run prints lines.)"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers.view_archives import write_trial
from typer.testing import CliRunner

import toolkit.cli.progress as cli_progress
from toolkit.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_trial(tmp_path_factory.mktemp("progress") / "trial.mcap", seconds=20)


@pytest.fixture
def every_step(monkeypatch: pytest.MonkeyPatch) -> None:
    def init(self: cli_progress.LogProgress, interval_s: float = 0.0) -> None:
        self.interval_s = 0.0

    monkeypatch.setattr(cli_progress.LogProgress, "__init__", init)


def _lines(output: str, what: str) -> list[str]:
    return [ln for ln in output.splitlines() if ln.startswith(f"{what}:") or ln.startswith(what)]


def test_view_logs_progress_and_quiet_prints_nothing(trial: Path, tmp_path: Path, every_step: None) -> None:
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(tmp_path / "a.rrd")])
    assert res.exit_code == 0, res.output
    # 3 sensors x 2000 samples, each read once for the overview and once per estimate for its errors
    over = _lines(res.output, "overview")
    assert over and over[-1].startswith("overview: 12,000 / 12,000 samples (100 %)") and "done" in over[-1]
    assert any(re.search(r"about \d+:\d\d:\d\d left", ln) for ln in over[:-1])
    window = [ln for ln in res.output.splitlines() if ln.startswith("window 2023-11-14T22:13:20")]
    assert window and "done" in window[-1]
    res = runner.invoke(app, ["view", str(trial), "--rrd", str(tmp_path / "b.rrd"), "--quiet"])
    assert res.exit_code == 0 and res.output.strip() == "", res.output


def test_export_logs_progress_and_quiet_prints_nothing(trial: Path, tmp_path: Path, every_step: None) -> None:
    res = runner.invoke(app, ["export", str(trial), "-o", str(tmp_path / "pq")])
    assert res.exit_code == 0, res.output
    lines = _lines(res.output, "exporting")
    # 3 imu topics and 6 orientation topics (reference and seed) of 2000 samples each (the 20 s end before S1's
    # gap)
    assert lines and lines[-1].startswith("exporting: 18,000 / 18,000 rows (100 %)") and "done" in lines[-1]
    assert len(lines) > 2
    res = runner.invoke(app, ["export", str(trial), "-o", str(tmp_path / "pq2"), "--quiet"])
    assert res.exit_code == 0 and res.output.strip() == "", res.output
