"""Core counts for deciding how many threads to use (toolkit.thread_pool)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from toolkit import thread_pool
from toolkit.thread_pool import available_cores, spare_cores


def test_available_cores_within_the_machine() -> None:
    assert 1 <= available_cores() <= (os.cpu_count() or 1)


@pytest.mark.parametrize("runnable", [1, 2, 10_000])
def test_spare_cores_from_the_runnable_count(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, runnable: int) -> None:
    """``/proc/loadavg``'s 4th field is ``runnable/total`` and counts the caller: 1 runnable task on an
    n-core machine leaves n − 1 cores spare, more tasks than cores leave none."""
    n = os.cpu_count() or 1
    loadavg = tmp_path / "loadavg"
    loadavg.write_text(f"0.52 0.58 0.59 {runnable}/190 41234\n")
    monkeypatch.setattr(thread_pool, "LOADAVG", str(loadavg))
    assert spare_cores() == {1: n - 1, 2: max(0, n - 2), 10_000: 0}[runnable]


def test_spare_cores_zero_when_unknown(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(thread_pool, "LOADAVG", str(tmp_path / "missing"))
    assert spare_cores() == 0
    (tmp_path / "garbled").write_text("not a load average\n")
    monkeypatch.setattr(thread_pool, "LOADAVG", str(tmp_path / "garbled"))
    assert spare_cores() == 0


def test_spare_cores_now_within_the_machine() -> None:
    assert 0 <= spare_cores() < (os.cpu_count() or 1)
