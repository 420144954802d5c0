"""OpenSim/OpenSense ``.sto`` export: the orientations of every placed sensor as one quaternion table.

The layout is the one OpenSense's ``XsensDataReader`` writes and ``IMUPlacer`` / ``IMUInverseKinematicsTool``
read (``DataType=Quaternion``)::

    DataRate=100.000000
    DataType=Quaternion
    version=3
    OpenSimVersion=4.1
    endheader
    time<TAB>pelvis_imu<TAB>femur_r_imu ...
    0<TAB>w,x,y,z<TAB>w,x,y,z ...

``time`` is in seconds from the first row; each ``<body>_imu`` cell is one quaternion ``w,x,y,z`` (scalar
first, sensor -> ground, as OpenSense writes it).  Columns are named by the placement stored at conversion:
OpenSense's own ``name_in_model`` from ``myIMUMappings.xml`` when there was one (``torso_imu``), else
``<placement>_imu``.  A row is written where every sensor has a sample within half a period of the first
sensor's sample time (sensors of one Xsens recording share their sample times exactly).

**Ground frame.**  With ``ground="enu"`` (default) the quaternions stay in gyrofree's global frame, ENU with
z up (Xsens' own frame, what ``XsensDataReader`` passes on): OpenSense turns them into its y-up ground with
``<sensor_to_opensim_rotations>-1.5707963 0 0</sensor_to_opensim_rotations>`` (space-fixed XYZ Euler angles,
a rotation of -90° about x: up z -> y, north y -> -z, east x stays x), as in OpenSense's example setup
files.  With ``ground="opensim"`` that rotation is applied here, ``q_opensim = R_x(-90°) ⊗ q_enu``, and the
setup needs ``<sensor_to_opensim_rotations>0 0 0</sensor_to_opensim_rotations>``.

Streamed in time windows: memory does not grow with the recording.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from toolkit.archive.reader import Archive
from toolkit.conventions import quat_mul
from toolkit.errors import ParameterError, UserError
from toolkit.progress import SILENT, Progress, Task
from toolkit.safe_output import Outputs
from toolkit.streams import nearest

GROUNDS = ("enu", "opensim")
ENU_TO_OPENSIM_EULER_XYZ = (-np.pi / 2, 0.0, 0.0)
"""``sensor_to_opensim_rotations`` that turns gyrofree's ENU (z up) into OpenSim's ground (y up)."""
ENU_TO_OPENSIM = np.array([np.cos(np.pi / 4), -np.sin(np.pi / 4), 0.0, 0.0])
"""The same rotation as a quaternion ``(w, x, y, z)``: -90° about x."""
WINDOW_S = 60.0
OPENSIM_VERSION = "4.1"
"""The ``OpenSimVersion`` header value of OpenSense's example files (the layout written here)."""


@dataclass
class StoColumn:
    sensor: str
    label: str
    """Column label: ``<body>_imu``."""
    period_ns: int


def column_label(name_in_model: str, placement: str) -> str:
    """``torso_imu`` as OpenSense's mapping named it, else ``<placement>_imu``."""
    if name_in_model:
        return name_in_model
    return placement if placement.lower().endswith("_imu") else f"{placement}_imu"


def sto_columns(archive: Archive, source: str, sensors: list[str] | None = None) -> list[StoColumn]:
    """The table's columns: every (chosen) sensor with an orientation of ``source``, in archive order.

    Raises :class:`UserError` when a sensor has no body placement (OpenSense needs the model frame's name).
    """
    names = [s for s in archive.sensor_names if sensors is None or s in sensors]
    with_source = [s for s in names if source in archive.orientation_sources(s)]
    if not with_source:
        raise UserError(f"{archive.paths[0]}: no sensor has an orientation from source {source!r}; it has "
                        f"{', '.join(archive.orientation_sources()) or 'none'}")
    cols = []
    unplaced = []
    for s in with_source:
        info = archive.sensor(s)
        if not info.placement:
            unplaced.append(s)
            continue
        rate = info.nominal_rate_hz or archive.sensor_stats.get(s, {}).get("observed_rate_hz")
        if not rate:
            raise UserError(f"{archive.paths[0]}: sensor {s} has no sample rate; the .sto needs one")
        cols.append(StoColumn(s, column_label(str(info.extra.get("opensense_name_in_model", "")), info.placement),
                              int(round(1e9 / float(rate)))))
    if unplaced:
        raise UserError(f"{archive.paths[0]}: sensor(s) {', '.join(unplaced)} have no body placement, which the "
                        "OpenSim .sto needs as column name; convert with a placement mapping (myIMUMappings.xml) "
                        "or choose placed sensors (sensors parameter)")
    labels = [c.label for c in cols]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise UserError(f"{archive.paths[0]}: several sensors are placed on {', '.join(twice)}; one .sto column "
                        "per body")
    return cols


def sto_rows(archive: Archive, source: str, columns: list[StoColumn], start_ns: int | None = None,
             end_ns: int | None = None, window_s: float = WINDOW_S) -> Iterator[tuple[NDArray[np.int64],
                                                                                    NDArray[np.float64]]]:
    """``(t_ns (n,), q (n, k, 4))`` in time windows: the first column's sample times at which every column has
    a sample within half its period."""
    first = columns[0]
    lo = start_ns if start_ns is not None else min(int(archive.sensor_stats.get(c.sensor, {}).get("first_ns")
                                                       or archive.start_ns) for c in columns)
    hi = end_ns if end_ns is not None else max(int(archive.sensor_stats.get(c.sensor, {}).get("last_ns")
                                                   or archive.end_ns) for c in columns) + 1
    step = max(int(window_s * 1e9), 1)
    for w0 in range(int(lo), int(hi), step):
        w1 = min(w0 + step, int(hi))
        grid = archive.read_orientation(first.sensor, source, w0, w1)
        if len(grid) == 0:
            continue
        keep = np.all(np.isfinite(grid.q), axis=1)
        t = grid.t_ns[keep]
        q = np.empty((t.size, len(columns), 4))
        q[:, 0] = grid.q[keep]
        ok = np.ones(t.size, bool)
        for j, c in enumerate(columns[1:], start=1):
            tol = c.period_ns // 2
            b = archive.read_orientation(c.sensor, source, max(w0 - tol, int(lo)), min(w1 + tol + 1, int(hi)))
            good = np.all(np.isfinite(b.q), axis=1)
            pick, near = nearest(b.t_ns[good], t, tol)
            ok &= near
            q[:, j] = b.q[good][pick] if good.any() else np.nan
        if ok.any():
            yield t[ok], q[ok]


def _cell(q: NDArray[np.float64]) -> list[str]:
    return [f"{w!r},{x!r},{y!r},{z!r}" for w, x, y, z in q.tolist()]


def write_sto(archive: Archive, source: str, path: Path, *, ground: str = "enu", sensors: list[str] | None = None,
              start_ns: int | None = None, end_ns: int | None = None, force: bool = False) -> int:
    """Write the ``.sto`` of one orientation source to ``path`` (via a temporary name); returns rows.

    ``ground``: ``enu`` (z up; OpenSense's ``sensor_to_opensim_rotations = -1.5707963 0 0``) or ``opensim``
    (rotated into OpenSim's y-up ground here; ``sensor_to_opensim_rotations = 0 0 0``).
    """
    with Outputs(force=force, inputs=archive.paths) as outputs:
        return _write_sto(archive, source, outputs.reserve(path), ground=ground, sensors=sensors,
                          start_ns=start_ns, end_ns=end_ns)


def _write_sto(archive: Archive, source: str, tmp: Path, *, ground: str, sensors: list[str] | None,
               start_ns: int | None, end_ns: int | None, task: Task | None = None) -> int:
    """Write the table to ``tmp``; removes it on any failure."""
    if ground not in GROUNDS:
        raise ParameterError("ground", f"expected one of {', '.join(GROUNDS)}", ground)
    columns = sto_columns(archive, source, sensors)
    rate = 1e9 / columns[0].period_ns
    rows = 0
    t_first: int | None = None
    try:
        with open(tmp, "w", encoding="ascii", newline="\n") as f:
            f.write(f"DataRate={rate:.6f}\nDataType=Quaternion\nversion=3\nOpenSimVersion={OPENSIM_VERSION}\n"
                    "endheader\n")
            f.write("\t".join(["time"] + [c.label for c in columns]) + "\n")
            for t, q in sto_rows(archive, source, columns, start_ns, end_ns):
                if ground == "opensim":
                    q = quat_mul(ENU_TO_OPENSIM, q)
                if t_first is None:
                    t_first = int(t[0])
                secs = ((t - t_first) / 1e9).tolist()
                cells = [_cell(q[:, j]) for j in range(len(columns))]
                f.write("".join("\t".join([repr(s), *(c[i] for c in cells)]) + "\n" for i, s in enumerate(secs)))
                rows += t.size
                if task is not None:
                    task.advance(t.size)
        if rows == 0:
            raise UserError(f"{archive.paths[0]}: no instant at which every sensor of source {source!r} has an "
                            "orientation; nothing was written")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return rows


def read_sto(path: Path) -> tuple[dict[str, str], list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Read a quaternion ``.sto``: ``(header, labels, time_s (n,), q (n, k, 4))`` (labels without ``time``)."""
    header: dict[str, str] = {}
    with open(path, encoding="ascii") as f:
        for line in f:
            line = line.rstrip("\r\n")
            if line == "endheader":
                break
            key, _, value = line.partition("=")
            header[key] = value
        labels = f.readline().rstrip("\r\n").split("\t")
        times: list[float] = []
        quats: list[list[list[float]]] = []
        for line in f:
            cells = line.rstrip("\r\n").split("\t")
            if not cells or cells == [""]:
                continue
            times.append(float(cells[0]))
            quats.append([[float(x) for x in c.split(",")] for c in cells[1:]])
    if not labels or labels[0] != "time":
        raise UserError(f"{path}: the first column of a .sto must be 'time', not {labels[:1]}")
    return header, labels[1:], np.array(times), np.array(quats).reshape(len(times), len(labels) - 1, 4)


def sto_file_name(subject: str, source: str) -> str:
    """``P01`` + ``seed`` -> ``P01.seed.sto``."""
    return f"{subject}.{source}.sto"


def export_sto(inputs: list[Path], output: Path, sources: list[str] | None = None, *, ground: str = "enu",
               sensors: list[str] | None = None, force: bool = False, start_ns: int | None = None,
               end_ns: int | None = None, progress: Progress = SILENT) -> dict[str, int]:
    """Write one ``.sto`` per orientation source: ``output`` is a ``.sto`` file (one source) or a folder
    (``<subject>.<source>.sto`` each, default every source).  Returns ``{path: rows}``; all or nothing."""
    with Archive(inputs) as a:
        avail = a.orientation_sources()
        if not avail:
            raise UserError(f"{a.paths[0]}: holds no orientation to export")
        chosen = list(dict.fromkeys(sources)) if sources else avail  # a source named twice: one file
        unknown = [s for s in chosen if s not in avail]
        if unknown:
            raise UserError(f"{a.paths[0]}: no orientation source {', '.join(unknown)}; it has {', '.join(avail)}")
        if output.suffix == ".sto":
            if len(chosen) > 1:
                raise UserError(f"{output}: one .sto file holds one orientation source; choose one of "
                                f"{', '.join(chosen)} (sources parameter), or give a folder")
            targets = [(chosen[0], output)]
        else:
            if output.exists() and not output.is_dir():
                raise UserError(f"{output}: exists and is not a folder")
            targets = [(s, output / sto_file_name(a.subject, s)) for s in chosen]
        outputs = Outputs(force=force, inputs=a.paths)
        for _, p in targets:
            if p.parent.is_dir():  # (a folder made below is checked when each file is created)
                outputs.check(p)
        for s, _ in targets:
            sto_columns(a, s, sensors)  # refuse before writing anything
        created = not output.exists() and output.suffix != ".sto"
        if created:
            output.mkdir(parents=True)
        written: dict[str, int] = {}
        try:
            first = {s: sto_columns(a, s, sensors)[0].sensor for s, _ in targets}
            total = sum(int(a.sensor_stats.get(first[s], {}).get("samples") or 0) for s, _ in targets)
            with outputs, progress.task("exporting", total=total or None, unit="rows") as task:
                for s, p in targets:
                    written[str(p)] = _write_sto(a, s, outputs.reserve(p), ground=ground, sensors=sensors,
                                                 start_ns=start_ns, end_ns=end_ns, task=task)
        except BaseException:
            if created:
                try:
                    output.rmdir()  # the folder made here, now empty again
                except OSError:
                    pass
            raise
        return written
