"""Streaming parser of the data rows of an MT Manager text export.

The file is read once, in chunks of whole lines (``chunk_bytes`` at a time into one buffer, so memory does
not grow with the file), hashed on the way (:attr:`MtTableReader.sha256`), and each chunk is parsed into
float64 columns (only the ``include`` columns are converted; empty cells and ``NaN`` are NaN) by the compiled
tokenizer :func:`toolkit.decimal_rows.parse_rows` (the very double ``float()`` gives), or by pyarrow's CSV
reader where a chunk holds anything but plain decimals (exponents, other null words, a bad row: its errors
name the line).  The next chunk is read and parsed on a worker thread while the caller works on the current
one (and hashed on another).

Space-delimited exports collapse empty cells into runs of spaces, so a row has fewer values than the column
line has names.  Export columns come in groups that are present or empty as a whole (``SampleTimeFine``; the
date ``Year Month Day Second``; the eight ``UTC_*``; ``Acc_*``, ...); :func:`recover_columns` finds the one
set of whole groups whose absence explains the count, preferring the time/date groups that MT Manager
leaves empty.  When no set or more than one set explains it, the row is refused with its line number
rather than misaligned.
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import NoReturn

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
from numpy.typing import NDArray

from converters.csv_stream import ARROW_CELL, ARROW_ROW, ARROW_WIDTH
from converters.xsens_mt_header import DELIMITERS, KNOWN_GROUPS, MtHeader
from toolkit.decimal_rows import parse_rows
from toolkit.errors import InputFormatError

DEFAULT_CHUNK_BYTES = 8 << 20
MAX_LINE_BYTES = 4 << 20
"""A data row longer than this is refused (binary data with no line breaks would otherwise be held whole)."""
_OPTIONAL_GROUPS = ("sample_time_fine", "date", "utc")
"""Groups MT Manager writes as empty cells when the device did not supply them."""

_RUNS = re.compile(rb"[ \t]{2,}|\t")
_TRAILING = "\x00trailing"
"""Name of the empty cell after a trailing delimiter (never converted)."""

@dataclass
class TableChunk:
    """Rows of one chunk: ``columns[name]`` float64 (n,), ``first_line`` the 1-based file line of row 0."""

    first_line: int
    n: int
    columns: dict[str, NDArray[np.float64]]
    line_of_row: NDArray[np.int64] | None = None
    """File line of every row when blank lines were skipped inside the chunk (else rows are consecutive)."""
    table: NDArray[np.float64] | None = None
    """The tokenizer's (columns, rows) array ``columns`` are rows of, in their order (None: another parse)."""

    def stacked(self, names: tuple[str, ...] | list[str]) -> NDArray[np.float64]:
        """The columns ``names`` side by side, (n, len(names)): a view of :attr:`table` when they are its
        consecutive rows (no copy, strided), else stacked."""
        if self.table is not None:
            order = list(self.columns)
            i = order.index(names[0])
            if order[i : i + len(names)] == list(names):
                return self.table[i : i + len(names), : self.n].T
        return np.stack([self.columns[c] for c in names], axis=1)

    def line(self, row: int) -> int:
        if self.line_of_row is not None:
            return int(self.line_of_row[min(row, self.line_of_row.size - 1)])
        return self.first_line + int(row)


@lru_cache(maxsize=64)
def recover_columns(columns: tuple[str, ...], n_values: int) -> tuple[str, ...] | None:
    """Names of the columns a collapsed space-delimited row of ``n_values`` values holds, in file order.

    Returns None when it cannot be told unambiguously (no set, or several sets, of whole column groups
    whose absence leaves exactly ``n_values`` columns).
    """
    n = len(columns)
    if n_values == n:
        return columns
    missing = n - n_values  # none of the sets below when negative
    where = {c: i for i, c in enumerate(columns)}
    groups = [(g, tuple(where[c] for c in names if c in where)) for g, names in KNOWN_GROUPS.items()]
    groups = [g for g in groups if g[1]]  # known groups collect their columns wherever they are
    used = {i for _, ix in groups for i in ix}
    groups += [(columns[i], (i,)) for i in range(n) if i not in used]  # an unknown column is a group of its own

    # the time/date groups MT Manager leaves empty first, else a data group empty as a whole (never the counter)
    for pool in ([g for g in groups if g[0] in _OPTIONAL_GROUPS], [g for g in groups if g[0] != "counter"]):
        sols = [c for r in range(1, len(pool) + 1) for c in itertools.combinations(pool, r)
                if sum(len(ix) for _, ix in c) == missing]
        if sols:
            break
    if len(sols) != 1:
        return None
    gone = {i for _, ix in sols[0] for i in ix}
    return tuple(c for i, c in enumerate(columns) if i not in gone)


class MtTableReader:
    """Iterate the data rows of an export as :class:`TableChunk` objects of float64 columns.

    ``include`` limits the columns converted (the others are still checked for count); names not in the
    file are left out of ``TableChunk.columns``.  Once iterated to the end, ``sha256`` and ``size`` describe
    the whole file (header included).
    """

    def __init__(self, header: MtHeader, include: list[str] | None = None,
                 chunk_bytes: int = DEFAULT_CHUNK_BYTES):
        self.header = header
        self.columns = tuple(header.columns)
        self.include = self.columns if include is None else tuple(c for c in include if c in self.columns)
        self.chunk_bytes = max(int(chunk_bytes), 1024)
        self.sha256, self.size = "", 0
        self._row_bytes = float(len(self.columns))
        """Bytes per row the next chunk is expected to have at least (a row has a byte per cell at least)."""

    # -- chunking ------------------------------------------------------------------------------------------
    def _raw_chunks(self) -> Iterator[memoryview | None]:
        """Pieces of whole lines of the data section, read into one buffer: a piece is valid until the next one
        is asked for; None for a line too long."""
        size, held = self.chunk_bytes, 0
        buf = bytearray(2 * size)
        with open(self.header.path, "rb") as f, ThreadPoolExecutor(1) as hasher:  # hashed while it is parsed
            digest = hashlib.sha256(f.read(self.header.data_offset))
            while True:
                if held + size > len(buf):  # a line longer than a chunk
                    buf = buf[:held] + bytearray(size)
                view = memoryview(buf)
                if not (got := f.readinto(view[held:held + size])):
                    break
                hashed, end = hasher.submit(digest.update, view[held:held + got]), held + got
                cut = buf.rfind(b"\n", 0, end) + 1
                if not cut and end > MAX_LINE_BYTES:
                    yield None  # (refused where the line is known)
                if cut:
                    yield view[:cut]
                hashed.result()  # (before the buffer moves)
                buf[:end - cut], held = buf[cut:end], end - cut
            self.sha256, self.size = digest.hexdigest(), f.tell()
            if (rest := bytes(view[:held])).strip():
                yield memoryview(rest + b"\n")

    def __iter__(self) -> Iterator[TableChunk]:
        raw, line = self._raw_chunks(), self.header.data_line

        def parse_next() -> TableChunk | None:
            nonlocal line
            for piece in raw:
                if piece is None:
                    self._refuse(f"a line longer than {MAX_LINE_BYTES >> 20} MiB: not an MT Manager text export", line)
                chunk, n_lines = self._parse(line, piece)
                line += n_lines
                if chunk is not None and chunk.n:
                    return chunk
            return None

        with ThreadPoolExecutor(1) as worker:  # the parse releases the GIL: the caller's work overlaps
            ahead = worker.submit(parse_next)
            while (chunk := ahead.result()) is not None:
                ahead = worker.submit(parse_next)
                yield chunk

    # -- parsing -------------------------------------------------------------------------------------------
    def _table(self, data: memoryview | bytes, names: tuple[str, ...], delimiter: str,
               lines: Callable[[], NDArray[np.int64]], n_rows: int = 0
               ) -> tuple[int, dict[str, NDArray[np.float64]], NDArray[np.float64] | None]:
        """Rows and ``include`` columns of ``data`` (lines of ``names`` cells; ``n_rows`` of them, 0: not counted),
        and the tokenizer's array the columns are rows of when every line was a row: the compiled tokenizer for
        plain decimal cells, else pyarrow (exponents, other null words, blank lines: None; a bad row is refused
        with its file line, ``lines()`` giving the file line of every non-blank line)."""
        slot = {c: i for i, c in enumerate(c for c in self.include if c in names)}
        buf, cells = np.frombuffer(data, dtype=np.uint8), np.array([slot.get(c, -1) for c in names])
        cap = n_rows or int(len(data) / self._row_bytes) + 64  # (rows as long as the last chunk's, with room)
        n = parse_rows(buf, ord(delimiter), len(names), cells, out := np.empty((len(slot), cap)))
        if n < 0 and not n_rows and (n_lines := int(np.count_nonzero(buf == 10))) > cap:  # no room: again
            n = parse_rows(buf, ord(delimiter), len(names), cells, out := np.empty((len(slot), n_lines)))
        if n >= 0:
            self._row_bytes = 0.9 * len(data) / max(n, 1)
            return n, {c: out[i, :n] for c, i in slot.items()}, out
        try:  # on one thread, where pyarrow's errors carry the row number
            table = pacsv.read_csv(
                pa.py_buffer(bytes(data)), read_options=pacsv.ReadOptions(column_names=list(names), use_threads=False,
                                                                          block_size=MAX_LINE_BYTES),
                parse_options=pacsv.ParseOptions(delimiter=delimiter, quote_char=False, double_quote=False,
                                                 escape_char=False, newlines_in_values=False, ignore_empty_lines=True),
                convert_options=pacsv.ConvertOptions(column_types={c: pa.float64() for c in names if c != _TRAILING},
                                                     include_columns=list(slot), strings_can_be_null=True))
            return table.num_rows, {c: np.asarray(table.column(c).to_numpy(), dtype=np.float64) for c in slot}, None
        except pa.ArrowInvalid as e:
            error = str(e)
        row = ARROW_ROW.search(error)
        known = lines()  # (pyarrow also breaks rows at a bare CR: past the known lines, the last one)
        line = int(known[min(int(row.group(1)) - 1, known.size - 1) if row else 0])
        if found := ARROW_WIDTH.search(error):
            self._refuse(f"expected {len(self.columns)} {DELIMITERS[delimiter]}-separated values as in the column "
                         f"line, found {int(found.group(1)) - self.header.trailing_delimiter}", line)
        if found := ARROW_CELL.search(error):
            self._refuse(f"expected a number, found {found.group(2)[:40]!r}", line, names[int(found.group(1))])
        self._refuse(f"cannot parse the data rows ({error})", line)

    def _refuse(self, message: str, line: int, column: str | None = None) -> NoReturn:
        raise InputFormatError(self.header.path, message, line=line, column=column)

    def _parse(self, first_line: int, piece: memoryview) -> tuple[TableChunk | None, int]:
        """The rows of ``piece`` and its number of lines."""
        if self.header.delimiter == " ":
            raw = bytes(piece)
            return self._parse_space(first_line, raw), raw.count(b"\n")
        names = self.columns + (_TRAILING,) if self.header.trailing_delimiter else self.columns

        def lines() -> NDArray[np.int64]:
            starts, ends = _line_bounds(piece)
            return first_line + (np.flatnonzero(ends > starts) if np.any(ends > starts) else np.zeros(1, np.int64))

        n, cols, table = self._table(piece, names, self.header.delimiter, lines)
        n_lines = n if table is not None else int(np.count_nonzero(np.frombuffer(piece, dtype=np.uint8) == 10))
        return (TableChunk(first_line, n, cols, lines() if n != n_lines else None, table),  # blank lines: their lines
                n_lines)

    def _parse_space(self, first_line: int, raw: bytes) -> TableChunk | None:
        lines = [ln.strip(b" ") for ln in _RUNS.sub(b" ", raw.replace(b"\r\n", b"\n")).split(b"\n")[:-1]]
        rows = [i for i, ln in enumerate(lines) if ln.rstrip(b"\r")]
        if not rows:
            return None
        lines_no = first_line + np.array(rows, dtype=np.int64)
        counts = np.array([lines[i].count(b" ") + 1 for i in rows])
        out = {c: np.full(len(rows), np.nan) for c in self.include}
        for k in np.unique(counts):
            sel = np.flatnonzero(counts == k)
            names = recover_columns(self.columns, int(k))
            if names is None:
                self._refuse(f"space-delimited row has {int(k)} values for {len(self.columns)} columns and it cannot "
                             "be told which cells are empty (space exports collapse empty cells); re-export with a "
                             "tab, comma or semicolon delimiter, or with empty cells written as NaN",
                             int(lines_no[sel[0]]))
            data = b"\n".join([lines[rows[i]] for i in sel]) + b"\n"
            _, cols, _ = self._table(data, names, " ", lambda: lines_no[sel], sel.size)  # noqa: B023
            for name, v in cols.items():
                out[name][sel] = v
            c = cols.get("PacketCounter", np.zeros(0))
            bad = np.flatnonzero(~np.isfinite(c) | (c != np.round(c)))
            if names != self.columns and bad.size:  # a recovered layout must make sense
                self._refuse("space-delimited row: after recovering the collapsed empty cells, PacketCounter is not a "
                             "whole number; the columns cannot be told apart", int(lines_no[sel][bad[0]]))
        return TableChunk(int(lines_no[0]), len(rows), out, lines_no)


def _line_bounds(data: bytes | memoryview) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Start and end (exclusive, without ``\\r``) byte offsets of every ``\\n``-terminated line of ``data``."""
    buf = np.frombuffer(data, dtype=np.uint8)
    nl = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], nl[:-1] + 1]).astype(np.int64) if nl.size else np.zeros(0, np.int64)
    ends = nl.astype(np.int64)
    cr = (ends > starts) & (buf[np.maximum(ends - 1, 0)] == 13)
    ends = ends - cr
    return starts, ends
