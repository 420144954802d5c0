"""``gyrofree simulate-study``: a study folder of simulated recordings, for tests and benchmarks.

Each subject is one :class:`toolkit.simulate.Simulator` recording (``--gaps``: lost packets and outages) of
``days`` days, with the sensors taken off for a while every day: during a *non-wear* period every sensor
lies still on a table (flat, face up or down, any heading), so it measures gravity and the Earth's field
in that fixed orientation plus the simulator's own noise; its reference orientation is that orientation.

The raw files are what a lab would export: one CSV per sensor (``raw/<subject>/<sensor>.csv``: time in s
from the subject's start, acc m/s², gyr rad/s, mag a.u., the reference quaternion w, x, y, z sensor -> ENU;
lost samples are absent rows), one column mapping ``raw/mapping.toml`` for the generic CSV converter, and
``raw/<subject>/nonwear.json`` with the true non-wear periods.  ``study.toml`` lists one recording per
subject, session ``sim``, with its start time.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from toolkit.conventions import GRAVITY, NS_PER_S, quat_conj, quat_mul, quat_rotate
from toolkit.errors import ParameterError, UserError
from toolkit.model import ImuBlock, OrientationBlock
from toolkit.simulate import DEFAULT_START_NS, SimConfig, Simulator

COLUMNS = {"acc": ["ax", "ay", "az"], "gyr": ["gx", "gy", "gz"], "mag": ["mx", "my", "mz"],
           "quat": ["qw", "qx", "qy", "qz"]}
"""The raw files' columns after the time column ``t``, per quantity."""
HEADER = ",".join(["t", *(c for cols in COLUMNS.values() for c in cols)]) + "\n"


def toml_text(comment: str, tables: Iterable[tuple[str, dict[str, str | list[str]]]]) -> str:
    """A TOML document: the ``comment`` line, then each table ``(header, keys)`` (header ``[name]``, or
    ``[[name]]`` for an entry of an array of tables) with its string and string-list values, a blank line
    after each."""
    lines = [f"# {comment}"]
    for header, keys in tables:
        lines.append(header)
        lines += [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
        lines.append("")
    return "\n".join(lines)


def _toml_value(v: str | list[str]) -> str:
    return json.dumps(v) if isinstance(v, str) else "[" + ", ".join(json.dumps(x) for x in v) + "]"


MAPPING = toml_text("Column mapping of the simulated raw files (gyrofree simulate-study): docs/formats.md, generic "
                    "CSV.", [
    ("[file]", {"delimiter": ","}),
    ("[time]", {"column": "t", "unit": "s", "origin": "relative"}),
    ("[[sensor]]", {"name": "{file}", "acc": COLUMNS["acc"], "acc_unit": "m/s^2", "gyr": COLUMNS["gyr"],
                    "gyr_unit": "rad/s", "mag": COLUMNS["mag"], "mag_unit": "a.u.", "quat": COLUMNS["quat"],
                    "quat_order": "wxyz", "quat_direction": "sensor->global", "quat_frame": "ENU"}),
])
_FMT = ["%.6f"] + ["%.6f"] * 9 + ["%.8f"] * 4


@dataclass(frozen=True)
class StudySimConfig:
    """What ``simulate-study`` builds.  Durations in days, rate in Hz."""

    subjects: int = 6
    days: float = 2.0
    sensors: int = 5
    rate_hz: float = 10.0
    seed: int = 0
    start_ns: int = DEFAULT_START_NS
    gaps: bool = True
    nonwear: bool = True
    estimators: tuple[str, ...] = ("seed", "gyrofree")
    name: str = "simulated"


def nonwear_periods(cfg: StudySimConfig, subject_index: int) -> list[tuple[float, float]]:
    """True non-wear periods (start, end) in s from the subject's start: one per (started) day, 1.5-3 h
    long (at most 40 % of a shorter recording), at a random time of that day."""
    if not cfg.nonwear:
        return []
    rng = np.random.default_rng([cfg.seed, 7, subject_index])
    total = cfg.days * 86400.0
    out = []
    for d in range(math.ceil(cfg.days - 1e-9)):
        lo, hi = d * 86400.0, min((d + 1) * 86400.0, total)
        length = min(rng.uniform(1.5, 3.0) * 3600.0, 0.4 * (hi - lo))
        start = lo + rng.uniform(0.0, hi - lo - length)
        out.append((round(start, 3), round(start + length, 3)))
    return out


def _table_orientations(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    """``n`` orientations of a sensor lying flat (face up or down) at a random heading, sensor -> ENU."""
    yaw = rng.uniform(-np.pi, np.pi, n)
    flip = rng.random(n) < 0.5
    q_yaw = np.stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], axis=1)
    q_flip = np.where(flip[:, None], np.array([0.0, 1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    return quat_mul(q_yaw, q_flip)


class _NonWear:
    """Replaces the samples of the non-wear periods of one simulated subject."""

    def __init__(self, sim: Simulator, periods: list[tuple[float, float]], seed: int):
        self.sim = sim
        self.start = np.array([p[0] for p in periods])
        self.end = np.array([p[1] for p in periods])
        rng = np.random.default_rng([seed, 8])
        self.q = {m.name: _table_orientations(rng, len(periods)) for m in sim.models}
        self.model = {m.name: m for m in sim.models}

    def which(self, t_ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """Index of the non-wear period each sample falls in, -1 for none."""
        if not self.start.size:
            return np.full(t_ns.size, -1)
        t = (t_ns - self.sim.cfg.start_ns) / NS_PER_S
        j = np.searchsorted(self.start, t, side="right") - 1
        inside = (j >= 0) & (t < self.end[np.maximum(j, 0)])
        return np.where(inside, j, -1)

    def apply(self, imu: ImuBlock, ori: OrientationBlock) -> tuple[ImuBlock, OrientationBlock]:
        j = self.which(imu.t_ns)
        sel = j >= 0
        if not sel.any():
            return imu, ori
        cfg = self.sim.cfg
        idx = np.rint((imu.t_ns - cfg.start_ns) * (cfg.rate_hz / NS_PER_S)).astype(np.int64)
        i0 = int(idx[0])
        z, _ = self.sim.noise(self.model[imu.sensor], i0, int(idx[-1]) - i0 + 1)
        z = z[idx - i0][sel]
        q = self.q[imu.sensor][j[sel]]
        qc = quat_conj(q)
        acc, gyr, mag, qq = (imu.acc.copy(), imu.gyr.copy(), imu.mag.copy(), ori.q.copy())
        acc[sel] = quat_rotate(qc, np.array([0.0, 0.0, GRAVITY])) + cfg.acc_noise * z[:, 0:3]
        gyr[sel] = cfg.gyr_noise * z[:, 3:6]
        mag[sel] = quat_rotate(qc, self.sim.field) + cfg.mag_noise * z[:, 6:9]
        qq[sel] = q
        return (ImuBlock(imu.sensor, imu.t_ns, acc, gyr, mag), OrientationBlock(ori.sensor, ori.source, ori.t_ns, qq))


def _write_rows(f: IO[str], start_ns: int, imu: ImuBlock, ori: OrientationBlock) -> None:
    t = (imu.t_ns - start_ns) / NS_PER_S
    rows = np.column_stack([t, imu.acc, imu.gyr, imu.mag, ori.q])
    np.savetxt(f, rows, fmt=_FMT, delimiter=",")


def simulate_subject(folder: Path, cfg: StudySimConfig, index: int, subject: str) -> dict:
    """Write one subject's raw files; returns its ``study.toml`` entry fields and its non-wear truth."""
    sim_cfg = SimConfig(sensors=cfg.sensors, duration_s=cfg.days * 86400.0, rate_hz=cfg.rate_hz,
                        seed=cfg.seed * 1000 + index, gaps=cfg.gaps, subject=subject, start_ns=cfg.start_ns)
    sim = Simulator(sim_cfg)
    periods = nonwear_periods(cfg, index)
    nw = _NonWear(sim, periods, sim_cfg.seed)
    out_dir = folder / "raw" / subject
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, IO[str]] = {}
    try:
        for m in sim.models:
            files[m.name] = open(out_dir / f"{m.name}.csv", "w", encoding="ascii")  # noqa: SIM115
            files[m.name].write(HEADER)
        pending: dict[str, ImuBlock] = {}
        for block in sim.blocks():
            if isinstance(block, ImuBlock):
                pending[block.sensor] = block
            elif isinstance(block, OrientationBlock):
                imu, ori = nw.apply(pending.pop(block.sensor), block)
                _write_rows(files[imu.sensor], cfg.start_ns, imu, ori)
    finally:
        for f in files.values():
            f.close()
    truth = {"subject": subject, "start_ns": cfg.start_ns,
             "nonwear_s": [list(p) for p in periods], "sensors": [m.name for m in sim.models]}
    (out_dir / "nonwear.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    return truth


def study_toml(cfg: StudySimConfig, subjects: list[str]) -> str:
    from toolkit.archive.metadata import iso_from_ns

    what = (f"{len(subjects)} subjects x {cfg.days:g} days x {cfg.sensors} sensors at {cfg.rate_hz:g} Hz, "
            f"seed {cfg.seed}")
    return toml_text("A simulated study (gyrofree simulate-study); see docs/study.md.", [
        ("[study]", {"name": cfg.name, "description": what}),
        ("[defaults]", {"format": "generic-csv", "mapping": "raw/mapping.toml", "estimators": list(cfg.estimators)}),
        *(("[[recording]]", {"subject": s, "session": "sim", "inputs": [f"raw/{s}/*.csv"],
                             "start": iso_from_ns(cfg.start_ns)}) for s in subjects),
    ])


def copy_study_inputs(study: str | Path, folder: str | Path) -> Path:
    """Copy what :func:`simulate_study` wrote into ``study`` (``study.toml`` and ``raw/``, nothing computed)
    into the new folder ``folder``: the same study, not run yet.  Returns ``folder``."""
    src, dst = Path(study), Path(folder)
    dst.mkdir(parents=True)
    shutil.copy2(src / "study.toml", dst / "study.toml")
    shutil.copytree(src / "raw", dst / "raw")
    return dst


def simulate_study(folder: str | Path, cfg: StudySimConfig, *, force: bool = False,
                   on_subject: Callable[[str], None] | None = None) -> list[dict]:
    """Build the study folder (see the module doc).  Refuses a folder that already holds a study unless
    ``force`` (then only ``study.toml`` and ``raw/`` are rewritten)."""
    from toolkit.estimators import registry

    root = Path(folder)
    if cfg.subjects < 1:
        raise ParameterError("subjects", "expected at least 1", cfg.subjects)
    if not cfg.days > 0:
        raise ParameterError("days", "expected a positive number of days", cfg.days)
    for e in cfg.estimators:
        registry.parse_spec(e)
    if (root / "study.toml").exists() and not force:
        raise UserError(f"{root}: holds a study already; pass --force to rewrite its study.toml and raw/")
    if root.exists() and not root.is_dir():
        raise UserError(f"{root}: is not a folder")
    (root / "raw").mkdir(parents=True, exist_ok=True)
    (root / "raw" / "mapping.toml").write_text(MAPPING, encoding="utf-8")
    subjects = [f"S{i + 1:02d}" for i in range(cfg.subjects)]
    truths = []
    for i, s in enumerate(subjects):
        truths.append(simulate_subject(root, cfg, i, s))
        if on_subject:
            on_subject(s)
    tmp = root / ".study.toml.tmp"
    tmp.write_text(study_toml(cfg, subjects), encoding="utf-8")
    tmp.replace(root / "study.toml")
    return truths
