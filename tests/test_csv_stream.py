"""converters/csv_stream.py: bad rows in any bytes (not UTF-8 too) end in one located InputFormatError."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from converters import csv_stream
from converters.csv_stream import FLOAT, INT, CsvLayout, RowLines, stream_columns
from toolkit.errors import InputFormatError

COLUMNS = ["n", "a", "b", "c"]
TYPES = {"n": INT, "a": FLOAT, "b": FLOAT, "c": FLOAT}
HEADER = b"# a preamble line\nn,a,b,c\n"  # data rows start at line 3

junk = st.binary(min_size=1, max_size=6).filter(lambda b: not any(x in b for x in b',\n\r"'))


def _rows(n: int) -> list[bytes]:
    return [f"{i},{i * 0.5},{-i * 0.25},{i * 1e-3}".encode() for i in range(n)]


def _read(path: Path) -> list[tuple[RowLines, dict]]:
    return list(stream_columns(CsvLayout(path=path, data_line=3, columns=COLUMNS), TYPES, rows_per_block=7))


@pytest.fixture
def unraisable(monkeypatch):
    """Exceptions raised where Python can only print them (e.g. inside pyarrow's row callback)."""
    seen: list = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    return seen


def test_clean_rows_stream_exactly(tmp_path):
    p = tmp_path / "x.csv"
    p.write_bytes(HEADER + b"\n".join(_rows(20)) + b"\n")
    blocks = _read(p)
    assert [lines(0) for lines, _ in blocks] == [3, 10, 17]
    assert [lines(6) for lines, _ in blocks[:2]] == [9, 16]


def test_block_lines_count_the_blank_lines_pyarrow_skips(tmp_path):
    p = tmp_path / "x.csv"
    rows = _rows(20)
    p.write_bytes(HEADER + b"\n".join(rows[:2] + [b""] + rows[2:9] + [b"", b""] + rows[9:]) + b"\n")
    blocks = _read(p)
    # data rows 0-1 on lines 3-4, a blank line, rows 2-8 on lines 6-12, two blank lines, rows 9-19 on 15-25
    assert [lines(0) for lines, _ in blocks] == [3, 11, 20]
    assert [blocks[0][0](i) for i in range(7)] == [3, 4, 6, 7, 8, 9, 10]
    np.testing.assert_array_equal(np.concatenate([b["n"] for _, b in blocks]), np.arange(20))
    np.testing.assert_array_equal(np.concatenate([b["n"] for _, b in blocks]), np.arange(20))
    np.testing.assert_array_equal(np.concatenate([b["b"] for _, b in blocks]), -np.arange(20) * 0.25)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 60), where=st.floats(0, 1), kind=st.sampled_from(["cell", "fewer", "more"]),
       col=st.integers(0, 3), blob=junk, prefix=st.sampled_from([b"\xff", b"\xc3(", b"\xfe\xff", b"\x80"]),
       read_bytes=st.sampled_from([64, 300, 1 << 20]), crlf=st.booleans())
def test_a_bad_row_in_any_bytes_is_located(tmp_path, monkeypatch, unraisable, n, where, kind, col, blob, prefix,
                                           read_bytes, crlf):
    monkeypatch.setattr(csv_stream, "READ_BLOCK_BYTES", read_bytes)
    rows = _rows(n)
    r = min(int(where * n), n - 1)
    cells = rows[r].split(b",")
    bad = prefix + blob  # never UTF-8, never a number
    if kind == "cell":
        cells[col] = bad
    elif kind == "fewer":
        cells = cells[:col] + [bad + cells[col + 1]] + cells[col + 2:] if col < 3 else cells[:2] + [bad]
    else:
        cells.insert(col, bad)
    rows[r] = b",".join(cells)
    end = b"\r\n" if crlf else b"\n"
    p = tmp_path / "x.csv"
    p.write_bytes(HEADER.replace(b"\n", end) + end.join(rows) + end)
    with pytest.raises(InputFormatError) as e:
        _read(p)
    assert not unraisable, unraisable
    err = e.value
    assert err.path == p and err.line == 3 + r, str(err)
    if kind == "cell":
        assert err.column == COLUMNS[col] and "\ufffd" in str(err)
    else:
        assert f"expected 4 cells separated by ',', found {3 if kind == 'fewer' else 5}" in str(err)
