"""Tiny simulated studies for the study tests: 2 subjects x 2 sensors x 4 h at 1 Hz across UTC midnight
(so every recording has two day tasks), each with a non-wear period."""

from __future__ import annotations

from pathlib import Path

from toolkit.study.simulate import StudySimConfig, simulate_study

START_NS = 1_704_148_200 * 10**9
"""2024-01-01T22:30:00Z."""
CONFIG = StudySimConfig(subjects=2, days=1 / 6, sensors=2, rate_hz=1.0, seed=5, start_ns=START_NS,
                        estimators=("seed",))

ONE_DAY = StudySimConfig(subjects=2, days=1 / 12, sensors=2, rate_hz=1.0, seed=6, start_ns=START_NS - 12 * 3600 * 10**9,
                         estimators=("seed",))
"""2 subjects x 2 h from 10:30 UTC: recordings within one UTC day (one convert and one day task each)."""

OUTPUT_DIRS = ("archive", "processed", "results", "state")


def make_study(folder: Path, cfg: StudySimConfig = CONFIG) -> Path:
    """A fresh study folder (study.toml + raw/)."""
    simulate_study(folder, cfg)
    return folder


def outputs(root: Path) -> dict[str, bytes]:
    """Every file study run wrote, by path relative to the study folder, with its bytes."""
    out = {}
    for d in OUTPUT_DIRS:
        for p in sorted((root / d).rglob("*")):
            if p.is_file():
                out[p.relative_to(root).as_posix()] = p.read_bytes()
    return out
