"""Flat Parquet export: one row per sample, one file per topic (docs/design.md §5).

Columns: ``timestamp_ns`` (int64, ns since the Unix epoch, UTC), ``timestamp`` (the same instant typed
``timestamp[ns, tz=UTC]``), ``sensor`` and ``source`` (the topic's sensor and orientation source; ``source``
is null for IMU topics), and, as present, ``acc_x acc_y acc_z`` (m/s², sensor frame, with gravity),
``gyr_x gyr_y gyr_z`` (rad/s), ``mag_x mag_y mag_z`` (normalised, ≈ 1), or ``qw qx qy qz`` (unit quaternion,
sensor -> ENU with y = magnetic north).  With the ``sensor``/``source`` columns a folder of exports reads as
one table (``duckdb: read_parquet('out/*.parquet', union_by_name=true)``, ``polars.read_parquet('out/*.parquet',
allow_missing_columns=True)``).

The schema carries key-value metadata (:data:`METADATA_KEYS`): units, frame, quaternion convention, sensor,
source, topic, subject, the estimator and its parameters (orientation topics of estimates) and the sha256 of
every archive file read.  Blocks stream into a ``pyarrow.parquet.ParquetWriter``: memory does not grow with
the recording.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from toolkit import __version__
from toolkit.archive.reader import Archive, ChannelInfo
from toolkit.errors import ParameterError, UserError
from toolkit.model import ImuBlock, OrientationBlock
from toolkit.progress import SILENT, Progress, Task
from toolkit.safe_output import Outputs

EXPORTABLE = ("imu", "orientation")
ROWS_PER_GROUP = 100_000
"""Rows gathered before a row group is written (~8 MB of IMU columns: peak memory stays flat with length)."""


def topic_file_name(topic: str) -> str:
    """``/s1/00B421AF/imu`` -> ``s1.00B421AF.imu.parquet``."""
    return topic.lstrip("/").replace("/", ".") + ".parquet"


TIMESTAMP_TYPE = pa.timestamp("ns", tz="UTC")
METADATA_KEYS = ("gyrofree.units", "gyrofree.frame", "gyrofree.quaternion", "gyrofree.sensor", "gyrofree.source",
                 "gyrofree.topic", "gyrofree.subject", "gyrofree.estimator", "gyrofree.archive_sha256",
                 "gyrofree.version")
"""Schema metadata keys; values are UTF-8 strings, JSON where structured (units, estimator, archive_sha256)."""
UNITS = {"timestamp_ns": "ns since 1970-01-01T00:00:00Z (UTC)", "timestamp": "UTC", "acc": "m/s^2 (with gravity)",
         "gyr": "rad/s", "mag": "normalised (|m| ~ 1)", "q": "unit quaternion (dimensionless)"}
FRAME = ("vectors (acc, gyr, mag) in the sensor frame; orientations map the sensor frame to the global frame ENU: "
         "x east, y magnetic north, z up")
QUATERNION = "scalar first (qw, qx, qy, qz), Hamilton, sensor -> global: v_global = q * v_sensor * conj(q)"
HASH_BLOCK = 1 << 20


def _head_fields() -> list[pa.Field]:
    return [pa.field("timestamp_ns", pa.int64()), pa.field("timestamp", TIMESTAMP_TYPE),
            pa.field("sensor", pa.string()), pa.field("source", pa.string())]


def _imu_schema(chans: list[str]) -> pa.Schema:
    cols = _head_fields()
    for ch in chans:
        cols += [pa.field(f"{ch}_{a}", pa.float64()) for a in "xyz"]
    return pa.schema(cols)


Q_COLUMNS = ("qw", "qx", "qy", "qz")
_Q_SCHEMA = pa.schema(_head_fields() + [pa.field(c, pa.float64()) for c in Q_COLUMNS])


def _head_columns(t_ns: np.ndarray, sensor: str, source: str | None) -> dict[str, pa.Array]:
    t = np.asarray(t_ns, dtype=np.int64)
    n = t.size
    return {"timestamp_ns": pa.array(t, pa.int64()), "timestamp": pa.array(t, pa.int64()).cast(TIMESTAMP_TYPE),
            "sensor": pa.repeat(pa.scalar(sensor, pa.string()), n),
            "source": pa.repeat(pa.scalar(source, pa.string()), n)}


def _imu_table(b: ImuBlock, chans: list[str], schema: pa.Schema | None = None) -> pa.Table:
    cols: dict[str, Any] = _head_columns(b.t_ns, b.sensor, None)
    for ch in chans:
        arr = getattr(b, ch)
        if arr is None:
            arr = np.full((len(b), 3), np.nan)
        for k, a in enumerate("xyz"):
            cols[f"{ch}_{a}"] = np.ascontiguousarray(arr[:, k])
    return pa.table(cols, schema=schema or _imu_schema(chans))


def _q_table(b: OrientationBlock, schema: pa.Schema | None = None) -> pa.Table:
    cols: dict[str, Any] = _head_columns(b.t_ns, b.sensor, b.source)
    for k, c in enumerate(Q_COLUMNS):
        cols[c] = np.ascontiguousarray(b.q[:, k])
    return pa.table(cols, schema=schema or _Q_SCHEMA)


def archive_sha256(paths: list[Path]) -> dict[str, str]:
    """``{file name: sha256 hex}`` of every archive file (read in 1-MiB blocks)."""
    out = {}
    for p in paths:
        h = hashlib.sha256()
        with open(p, "rb") as f:
            while block := f.read(HASH_BLOCK):
                h.update(block)
        out[p.name] = h.hexdigest()
    return out


def topic_metadata(archive: Archive, channel: ChannelInfo, sha256: dict[str, str]) -> dict[str, str]:
    """The schema key-value metadata of one exported topic (keys :data:`METADATA_KEYS`)."""
    if channel.kind == "imu":
        s = archive.sensor(channel.sensor)
        units = {"timestamp_ns": UNITS["timestamp_ns"], "timestamp": UNITS["timestamp"]}
        units.update({f"{ch}_{a}": UNITS[ch] for ch in ("acc", "gyr", "mag") if ch in s.channels for a in "xyz"})
    else:
        units = {"timestamp_ns": UNITS["timestamp_ns"], "timestamp": UNITS["timestamp"]}
        units.update({c: UNITS["q"] for c in Q_COLUMNS})
    estimator: dict[str, Any] = {}
    for rec in archive.channel_records:
        if rec.get("topic") == channel.topic:
            estimator = {k: rec[k] for k in ("estimator", "parameters", "inputs", "kind") if k in rec}
    return {
        "gyrofree.units": json.dumps(units, ensure_ascii=False),
        "gyrofree.frame": FRAME if channel.kind == "orientation" else FRAME.split(";")[0],
        "gyrofree.quaternion": QUATERNION if channel.kind == "orientation" else "",
        "gyrofree.sensor": channel.sensor,
        "gyrofree.source": channel.source if channel.kind == "orientation" else "",
        "gyrofree.topic": channel.topic,
        "gyrofree.subject": archive.info.subject,
        "gyrofree.estimator": json.dumps(estimator, sort_keys=True),
        "gyrofree.archive_sha256": json.dumps(sha256, sort_keys=True),
        "gyrofree.version": __version__,
    }


def _cannot_write(path: Path, err: OSError) -> UserError:
    reason = " ".join((err.strerror or str(err) or type(err).__name__).split())
    return UserError(f"{path}: cannot write the Parquet file ({reason}); nothing was exported")


def _write_topic(archive: Archive, channel: ChannelInfo, tmp: Path, path: Path,
                 start_ns: int | None, end_ns: int | None, sha256: dict[str, str] | None = None,
                 task: Task | None = None) -> int:
    """Write one topic to ``tmp``; returns the number of rows.  An OSError while writing (a full disk, a quota)
    becomes a :class:`UserError` naming ``path``; ``tmp`` is removed on any failure."""
    rows = 0
    try:
        if channel.kind == "imu":
            s = archive.sensor(channel.sensor)
            chans = [c for c in ("acc", "gyr", "mag") if c in s.channels] or ["acc", "gyr", "mag"]
            meta = topic_metadata(archive, channel, archive_sha256(archive.paths) if sha256 is None else sha256)
            schema = _imu_schema(chans).with_metadata(meta)
            tables = (_imu_table(b, chans, schema) for b in archive.iter_imu(channel.sensor, start_ns, end_ns))
        else:
            meta = topic_metadata(archive, channel, archive_sha256(archive.paths) if sha256 is None else sha256)
            schema = _Q_SCHEMA.with_metadata(meta)
            tables = (_q_table(b, schema) for b in archive.iter_orientation(channel.sensor, channel.source,
                                                                            start_ns, end_ns))
        try:
            writer = pq.ParquetWriter(tmp, schema, compression="zstd")
        except OSError as e:
            raise _cannot_write(path, e) from e
        try:
            pending: list[pa.Table] = []
            n_pending = 0
            for t in tables:  # reading errors of the archive pass through as they are
                if task is not None:
                    task.advance(t.num_rows)
                pending.append(t)
                n_pending += t.num_rows
                if n_pending >= ROWS_PER_GROUP:
                    try:
                        writer.write_table(pa.concat_tables(pending))
                    except OSError as e:
                        raise _cannot_write(path, e) from e
                    rows += n_pending
                    pending, n_pending = [], 0
            try:
                if pending:
                    writer.write_table(pa.concat_tables(pending))
                    rows += n_pending
                writer.close()
            except OSError as e:
                raise _cannot_write(path, e) from e
        finally:
            if writer.is_open:
                try:
                    writer.close()
                except OSError:
                    pass  # already failing; the file is removed below
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return rows


def export_topic(archive: Archive, channel: ChannelInfo, path: Path,
                 start_ns: int | None = None, end_ns: int | None = None, *, force: bool = False) -> int:
    """Write one topic to ``path`` (via a temporary name); returns the number of rows."""
    with Outputs(force=force, inputs=archive.paths, text_names=True) as outputs:
        return _write_topic(archive, channel, outputs.reserve(path), path, start_ns, end_ns)


def _missing_folders(folder: Path) -> list[Path]:
    """``folder`` and those of its parents that do not exist yet, innermost first."""
    out = []
    p = folder.absolute()
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def export(inputs: list[Path], output: Path, topics: list[str] | None = None, *, force: bool = False,
           start_ns: int | None = None, end_ns: int | None = None, progress: Progress = SILENT) -> dict[str, int]:
    """Export topics of an archive; ``output`` is a ``.parquet`` file (one topic) or a folder (one file per
    topic).  Returns ``{path: rows}``.

    All or nothing: every topic is written under a temporary name first and only renamed when all are
    complete, so a failure (a full disk: :class:`UserError` naming the file) leaves no partial file, existing
    files untouched and no folder that the export created itself."""
    with Archive(inputs) as a:
        avail = {c.topic: c for c in a.channels() if c.kind in EXPORTABLE}
        if topics:
            missing = [t for t in topics if t not in avail]
            if missing:
                raise UserError(f"{a.paths[0]}: no exportable topic {', '.join(missing)}; it has "
                                f"{', '.join(sorted(avail))}")
            chosen = [avail[t] for t in dict.fromkeys(topics)]  # a topic named twice is exported once
        else:
            chosen = [avail[t] for t in sorted(avail)]
        if not chosen:
            raise UserError(f"{a.paths[0]}: holds no imu or orientation topic to export")
        created: list[Path] = []
        if output.suffix == ".parquet":
            if len(chosen) > 1:
                raise ParameterError("topics", f"{output} is one .parquet file, which holds one topic: name one, or "
                                     f"give a folder for all {len(chosen)} topics")
            targets = [(chosen[0], output)]
        else:
            if output.exists() and not output.is_dir():
                raise UserError(f"{output}: exists and is not a folder")
            created = _missing_folders(output)
            try:
                output.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UserError(f"{output}: cannot create the folder ({e.strerror or e})") from e
            targets = [(c, output / topic_file_name(c.topic)) for c in chosen]
        written: dict[str, int] = {}
        outputs = Outputs(force=force, inputs=a.paths, text_names=True)
        try:
            for _, p in targets:
                outputs.check(p)
            sha256 = archive_sha256(a.paths)
            total = sum(int(a.sensor_stats.get(c.sensor, {}).get("samples") or 0) for c, _ in targets)
            with progress.task("exporting", total=total or None, unit="rows") as task:
                for c, p in targets:
                    written[str(p)] = _write_topic(a, c, outputs.reserve(p), p, start_ns, end_ns, sha256, task)
            try:
                outputs.commit()
            except OSError as e:
                raise _cannot_write(Path(e.filename or output), e) from e
        except BaseException:
            outputs.discard()
            for d in created:  # innermost first; a folder something else wrote into stays
                try:
                    d.rmdir()
                except OSError:
                    break
            raise
        return written
