"""Parquet export: exact round trip in row groups, and all-or-nothing on a write error (a full disk)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from toolkit.archive.writer import ArchiveWriter
from toolkit.errors import UserError
from toolkit.export import parquet
from toolkit.model import ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

T0 = 1_706_688_000 * 10**9


@pytest.fixture
def archive(tmp_path: Path) -> Path:
    f = tmp_path / "in.mcap"
    rng = np.random.default_rng(3)
    n = 250
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    with ArchiveWriter(f, RecordingInfo(subject="s", start_ns=T0),
                       [SensorInfo("S", channels=("acc", "mag"), orientation_sources=("reference",))]) as w:
        for a in range(0, n, 40):
            sl = slice(a, a + 40)
            w.write(ImuBlock("S", t[sl], acc=rng.normal(size=(len(t[sl]), 3)), mag=rng.normal(size=(len(t[sl]), 3))))
            w.write(OrientationBlock("S", "reference", t[sl], q[sl]))
    return f


def test_round_trip_in_row_groups(tmp_path, archive, monkeypatch):
    from toolkit.archive.reader import Archive

    monkeypatch.setattr(parquet, "ROWS_PER_GROUP", 100)
    written = parquet.export([archive], tmp_path / "out")
    assert sorted(Path(p).name for p in written) == ["s.S.imu.parquet", "s.S.orientation.reference.parquet"]
    with Archive(archive) as a:
        imu = a.read_imu("S")
        sizes = [len(b) for b in a.iter_imu("S")]
    groups, pending = [], 0  # by hand: a group is written once >= 100 rows are gathered, the rest at the end
    for n in sizes:
        pending += n
        if pending >= 100:
            groups.append(pending)
            pending = 0
    groups += [pending] if pending else []
    p = tmp_path / "out" / "s.S.imu.parquet"
    tab = pq.read_table(p)
    assert written[str(p)] == 250 and tab.num_rows == 250
    md = pq.ParquetFile(p).metadata
    assert [md.row_group(i).num_rows for i in range(md.num_row_groups)] == groups
    np.testing.assert_array_equal(tab["timestamp_ns"].to_numpy(), imu.t_ns)
    np.testing.assert_array_equal(np.stack([tab[f"acc_{a}"].to_numpy() for a in "xyz"], axis=1), imu.acc)
    assert "gyr_x" not in tab.column_names


def _full_disk_on_topic(monkeypatch, k: int) -> None:
    """Writing the ``k``-th topic (0-based) fails with ENOSPC."""
    real = pq.ParquetWriter.write_table
    writers: list[pq.ParquetWriter] = []  # held, so that no id is reused by a later writer

    def write_table(self, table, *args, **kw):
        if not any(w is self for w in writers):
            writers.append(self)
        if len(writers) > k:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, table, *args, **kw)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", write_table)


def test_a_full_disk_leaves_nothing_behind_and_existing_files_untouched(tmp_path, archive, monkeypatch):
    folder = tmp_path / "kept"
    folder.mkdir()
    old = {folder / "s.S.imu.parquet": b"old imu", folder / "s.S.orientation.reference.parquet": b"old q"}
    for p, data in old.items():
        p.write_bytes(data)
    _full_disk_on_topic(monkeypatch, 1)  # the first topic is complete when the second fails
    with pytest.raises(UserError) as e:
        parquet.export([archive], folder, force=True)
    msg = str(e.value)
    assert "s.S.orientation.reference.parquet" in msg and "No space left on device" in msg
    assert sorted(folder.iterdir()) == sorted(old)  # no .incomplete, the old files as they were
    assert all(p.read_bytes() == data for p, data in old.items())


def test_a_folder_created_by_the_export_is_removed_again(tmp_path, archive, monkeypatch):
    _full_disk_on_topic(monkeypatch, 0)
    with pytest.raises(UserError, match="s.S.imu.parquet"):
        parquet.export([archive], tmp_path / "new" / "deeper")
    assert sorted(tmp_path.iterdir()) == [archive]
    with pytest.raises(UserError, match="No space left"):
        parquet.export([archive], tmp_path / "one.parquet", ["/s/S/imu"])
    assert sorted(tmp_path.iterdir()) == [archive]


@pytest.fixture
def two_sensor_archive(tmp_path: Path) -> Path:
    """Two sensors, a reference and a seed estimate with its parameters recorded, 3 s at 50 Hz."""
    f = tmp_path / "two.mcap"
    rng = np.random.default_rng(5)
    n = 150
    t = T0 + np.arange(n, dtype=np.int64) * 20_000_000
    sensors = [SensorInfo(s, channels=("acc", "gyr", "mag"), orientation_sources=("reference",)) for s in ("A", "B")]
    with ArchiveWriter(f, RecordingInfo(subject="subj", start_ns=T0), sensors) as w:
        for s in ("A", "B"):
            q = rng.normal(size=(n, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            w.write(ImuBlock(s, t, acc=rng.normal(size=(n, 3)), gyr=rng.normal(size=(n, 3)),
                             mag=rng.normal(size=(n, 3))))
            w.write(OrientationBlock(s, "reference", t, q))
            w.write(OrientationBlock(s, "seed", t, q[::-1].copy()))
            w.add_channel_metadata({"topic": f"/subj/{s}/orientation/seed", "sensor": s, "source": "seed",
                                    "estimator": "seed", "parameters": {"window_s": 0.1, "q": 0.2},
                                    "inputs": ["acc", "mag"], "kind": "estimate"})
    return f


def test_timestamp_sensor_source_columns_and_schema_metadata(tmp_path, two_sensor_archive):
    import datetime as dt
    import hashlib
    import json

    import pyarrow as pa

    parquet.export([two_sensor_archive], tmp_path / "out")
    tab = pq.read_table(tmp_path / "out" / "subj.A.orientation.seed.parquet")
    assert tab.schema.field("timestamp_ns").type == pa.int64()
    assert tab.schema.field("timestamp").type == pa.timestamp("ns", tz="UTC")
    # the typed column is the same instant: 2024-01-31T08:00:00Z + 20 ms per sample
    t0 = tab["timestamp"][0].as_py()
    assert t0 == dt.datetime(2024, 1, 31, 8, 0, tzinfo=dt.UTC)
    assert tab["timestamp"].cast(pa.int64()).to_pylist() == tab["timestamp_ns"].to_pylist()
    assert set(tab["sensor"].to_pylist()) == {"A"} and set(tab["source"].to_pylist()) == {"seed"}
    meta = {k.decode(): v.decode() for k, v in tab.schema.metadata.items()}
    assert set(parquet.METADATA_KEYS) <= set(meta)
    assert meta["gyrofree.sensor"] == "A" and meta["gyrofree.source"] == "seed"
    assert meta["gyrofree.topic"] == "/subj/A/orientation/seed" and meta["gyrofree.subject"] == "subj"
    assert "scalar first" in meta["gyrofree.quaternion"] and "ENU" in meta["gyrofree.frame"]
    est = json.loads(meta["gyrofree.estimator"])
    assert est["estimator"] == "seed" and est["parameters"] == {"window_s": 0.1, "q": 0.2}
    digest = hashlib.sha256(two_sensor_archive.read_bytes()).hexdigest()  # a second, whole-file hash
    assert json.loads(meta["gyrofree.archive_sha256"]) == {"two.mcap": digest}
    assert json.loads(meta["gyrofree.units"])["qw"].startswith("unit quaternion")
    imu = pq.read_table(tmp_path / "out" / "subj.B.imu.parquet")
    imu_meta = {k.decode(): v.decode() for k, v in imu.schema.metadata.items()}
    assert json.loads(imu_meta["gyrofree.units"])["acc_x"].startswith("m/s^2")
    assert json.loads(imu_meta["gyrofree.units"])["gyr_z"] == "rad/s"
    assert imu["source"].null_count == imu.num_rows and set(imu["sensor"].to_pylist()) == {"B"}


def test_duckdb_and_polars_read_a_whole_export_as_one_table(tmp_path, two_sensor_archive):
    import duckdb
    import polars as pl

    from toolkit.archive.reader import Archive

    parquet.export([two_sensor_archive], tmp_path / "out")
    glob = str(tmp_path / "out" / "*.parquet")
    con = duckdb.connect()
    rows = con.execute(f"SELECT sensor, source, count(*) FROM read_parquet('{glob}', union_by_name=true) "
                       "GROUP BY ALL ORDER BY sensor, source NULLS FIRST").fetchall()
    assert rows == [("A", None, 150), ("A", "reference", 150), ("A", "seed", 150),
                    ("B", None, 150), ("B", "reference", 150), ("B", "seed", 150)]
    kind = con.execute(f"SELECT typeof(timestamp) FROM read_parquet('{glob}', union_by_name=true) LIMIT 1").fetchone()
    assert kind[0] in ("TIMESTAMPTZ_NS", "TIMESTAMP WITH TIME ZONE")  # DuckDB >= 1.5 keeps the ns
    same = con.execute(f"SELECT bool_and(epoch_ns(timestamp) = timestamp_ns) FROM read_parquet('{glob}', "
                       "union_by_name=true)").fetchone()
    assert same == (True,)
    with Archive(two_sensor_archive) as a:
        q_seed_b = a.read_orientation("B", "seed").q
    got = con.execute(f"SELECT qw, qx, qy, qz FROM read_parquet('{glob}', union_by_name=true) "
                      "WHERE sensor = 'B' AND source = 'seed' ORDER BY timestamp").fetchnumpy()
    np.testing.assert_array_equal(np.stack([got[c] for c in ("qw", "qx", "qy", "qz")], axis=1), q_seed_b)
    df = pl.read_parquet(str(tmp_path / "out" / "*.orientation.*.parquet"))
    assert df.height == 600 and df.schema["timestamp"] == pl.Datetime("ns", "UTC")
    assert sorted(df.group_by("sensor", "source").len().rows()) == [("A", "reference", 150), ("A", "seed", 150),
                                                                     ("B", "reference", 150), ("B", "seed", 150)]


def test_a_topic_named_twice_is_exported_once(tmp_path, archive):
    # the second copy found the first one's temporary and refused it as "left by an earlier run"
    out = tmp_path / "twice"
    rows = parquet.export([archive], out, ["/s/S/imu", "/s/S/orientation/reference", "/s/S/imu"])
    assert sorted(p.name for p in out.iterdir()) == ["s.S.imu.parquet", "s.S.orientation.reference.parquet"]
    assert list(rows.values()) == [250, 250]
    assert parquet.export([archive], tmp_path / "one.parquet", ["/s/S/imu", "/s/S/imu"]) == {
        str(tmp_path / "one.parquet"): 250}


def test_an_output_name_that_is_not_utf8_is_refused_not_a_traceback(tmp_path, archive):
    # a Latin-1 name (b"\xfc" = ü) reaches Python as a surrogate; pyarrow raised UnicodeEncodeError
    folder = tmp_path / os.fsdecode(b"M\xfcller")
    with pytest.raises(UserError, match="not valid UTF-8"):
        parquet.export([archive], folder)
    with pytest.raises(UserError, match="not valid UTF-8"):
        parquet.export([archive], tmp_path / os.fsdecode(b"M\xfcller.parquet"), ["/s/S/imu"])
    assert sorted(tmp_path.iterdir()) == [archive]


@pytest.mark.parametrize("fmt", ["parquet", "sto"])
def test_a_window_ending_before_it_starts_is_refused(tmp_path, archive, fmt):
    # it exported nothing with exit 0, where view and toolkit.api.read refuse it
    from toolkit.errors import ParameterError
    from toolkit.pipeline import ExportOptions, export

    with pytest.raises(ParameterError, match="must be after the start") as e:
        export([archive], tmp_path / f"out.{fmt}", ExportOptions(format=fmt, start_ns=T0 + 10**9, end_ns=T0))
    assert e.value.parameter == "end_ns"
    assert sorted(tmp_path.iterdir()) == [archive]
