"""Shared fixtures.  Helpers that build test data live in the package ``tests/helpers`` (importable as
``helpers`` because pytest puts this folder on ``sys.path`` for its conftest):

* ``helpers.small_archive`` — a 15 s two-sensor archive from the real Xsens trial (``build``);
* ``helpers.estimators_data`` — the Xsens trial and the VQF recording as arrays;
* ``helpers.view_archives`` / ``helpers.view_rrd`` — archives whose views are known in closed form, and a
  reader of the ``.rrd`` Rerun writes;
* ``helpers.counter_oracles`` — loop-per-sample oracles for counter unwrapping;
* ``helpers.calibration_data``, ``helpers.study_data`` — magnetometer and study inputs;
* ``helpers.archive_v2_oracle`` — an independent reading of v2 block messages (the decoder's oracle);
* ``helpers.peak_rss`` — gyrofree as a child process that reports its own peak RSS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers.small_archive import build


@pytest.fixture()
def small_archive(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    """``(path, arrays)`` of :func:`helpers.small_archive.build` written to a fresh ``in.mcap``."""
    p = tmp_path / "in.mcap"
    return p, build(p)


@pytest.fixture(scope="session")
def sample_files() -> list[Path]:
    """The bundled sample (a 3-sensor Xsens MTw Awinda trial, three MT Manager text exports)."""
    from toolkit.cli.demo import sample_paths

    return sample_paths()
