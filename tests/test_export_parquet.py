"""Parquet export: exact round trip in row groups, and all-or-nothing on a write error (a full disk)."""

from __future__ import annotations

import errno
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
    calls = {"files": set()}

    def write_table(self, table, *args, **kw):
        calls["files"].add(id(self))
        if len(calls["files"]) > k:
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
