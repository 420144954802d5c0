"""For converter tests: a fixture's generator script as a module, a converted recording's samples as arrays, the
recording written to an archive, and an acc + mag orientation oracle."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.archive.writer import ArchiveWriter
from toolkit.model import ImuBlock, OrientationBlock, Recording


def load_script(path: Path) -> ModuleType:
    """The Python file ``path`` (a ``make_synthetic.py`` beside its fixtures) imported as a module."""
    spec = importlib.util.spec_from_file_location(f"{path.parent.name}_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def write_archive(rec: Recording, path: Path) -> Path:
    """``rec`` written to the archive ``path`` (its blocks consumed); returns ``path``."""
    with ArchiveWriter(path, rec.info, rec.sensors) as w:
        w.write_all(rec.blocks)
    return path


def mapping_toml(time: dict, sensor: dict, file: dict | None = None) -> str:
    """A generic-CSV column mapping (docs/formats.md) of the given ``[file]``, ``[time]`` and one ``[[sensor]]``
    table; values are written as TOML (strings, numbers, lists)."""
    tables = ([("[file]", file)] if file else []) + [("[time]", time), ("[[sensor]]", sensor)]
    return "\n".join(f"{head}\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in t.items()) for head, t in tables)


def collect(rec: Recording) -> dict[str, dict[str, np.ndarray | None]]:
    """Every sensor's blocks joined: ``t``, ``acc``, ``gyr``, ``mag`` (IMU) and ``q``, ``tq`` (the reference
    orientation and its times); None for what the sensor does not carry."""
    out: dict[str, dict[str, list]] = {}
    for b in rec.blocks:
        d = out.setdefault(b.sensor, {"t": [], "acc": [], "gyr": [], "mag": [], "q": [], "tq": []})
        if isinstance(b, ImuBlock):
            d["t"].append(b.t_ns)
            for k in ("acc", "gyr", "mag"):
                if getattr(b, k) is not None:
                    d[k].append(getattr(b, k))
        elif isinstance(b, OrientationBlock):
            d["q"].append(b.q)
            d["tq"].append(b.t_ns)
    return {s: {k: np.concatenate(v) if v else None for k, v in d.items()} for s, d in out.items()}


def triad_enu(acc: np.ndarray, mag: np.ndarray) -> Rotation:
    """Orientation sensor -> ENU from acc and mag alone (rows of R_GS: east = m × a, up = a, north = up × east):
    the oracle a converted reference is checked against."""
    up = acc / np.linalg.norm(acc, axis=1, keepdims=True)
    east = np.cross(mag, acc)
    east /= np.linalg.norm(east, axis=1, keepdims=True)
    north = np.cross(up, east)
    return Rotation.from_matrix(np.stack([east, north, up], axis=1))


def apply_row_ops(rows: list, ops: list[str]) -> list:
    """``rows`` as a device or an export may garble them: row ``i`` kept (``"keep"``), dropped (``"drop"``, never
    the first row written), written twice (``"twice"``) or swapped with the row after it (``"swap"``)."""
    out: list = []
    swap = None
    for r, op in zip(rows, ops, strict=False):
        if op == "swap" and swap is None:
            swap = r
            continue
        out += [r, r] if op == "twice" else [] if op == "drop" and out else [r]
        if swap is not None:
            out, swap = [*out, swap], None
    return out + ([swap] if swap is not None else [])
