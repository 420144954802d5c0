"""Streaming delimited text (CSV/TSV) in fixed-size row blocks with pyarrow, for the CSV-like converters.

:func:`stream_columns` reads the data rows of a text file whose header the converter has already parsed, a
block of rows at a time (memory does not grow with the file), converting only the requested columns, and
turns pyarrow's terse errors into an :class:`~toolkit.errors.InputFormatError` naming the file, the line,
the column and what was expected.  :class:`RobustMagnitude` is the block-by-block robust field magnitude.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
from numpy.typing import NDArray

from toolkit.conventions import frame_to_enu, quat_conj, quat_normalize
from toolkit.errors import InputFormatError
from toolkit.model import Block, ImuBlock, OrientationBlock

FLOAT = "float64"
INT = "int64"
_PA_TYPES = {FLOAT: pa.float64(), INT: pa.int64()}
_NULLS = ["", "NaN", "nan", "NAN", "-nan", "NA", "N/A", "null", "NULL"]
READ_BLOCK_BYTES = 1 << 20
"""Bytes of text pyarrow parses at a time (memory per open file is a small multiple of it)."""
DECIMAL_COMMA_RE = re.compile(r"^\s*[-+]?\d+,\d+\s*$")
"""A cell such as ``-0,981``: a number written with a decimal comma."""


@dataclass
class CsvLayout:
    """Where the data rows of a delimited text file are and how they are written.

    ``data_line`` is the 1-based line number of the first data row; every earlier line is header and is
    skipped.  ``columns`` names every column of a data row, in order (the converter decides the names).
    """

    path: Path
    data_line: int
    columns: list[str]
    delimiter: str = ","
    decimal: str = "."
    what: str = "a number"
    """How the converter describes a valid cell in error messages."""


def data_offset(path: Path, data_line: int) -> int:
    """Byte offset of the start of 1-based line ``data_line`` (lines end with ``\\n``): the header lines, which
    the converter has parsed (so they are few), are read past."""
    with open(path, "rb") as f:
        for _ in range(data_line - 1):
            f.readline()
        return f.tell()


def _line_of_row(layout: CsvLayout, row: int) -> int:
    """1-based file line of the ``row``-th (1-based) data row as pyarrow counts them: blank lines not counted.
    Only a message about a bad row pays for this read up to it."""
    line = layout.data_line
    with open(layout.path, "rb") as f:
        f.seek(data_offset(layout.path, layout.data_line))
        for line, text in enumerate(f, start=layout.data_line):
            row -= text not in (b"\n", b"\r\n")
            if row <= 0:
                return line
    return line  # the last line


@dataclass(frozen=True)
class RowLines:
    """The file lines of one block of data rows: ``lines(i)`` is the 1-based line of the block's row ``i``.
    pyarrow skips blank lines without counting them, so a call counts them again from the file (only a
    message about a row pays for it)."""

    layout: CsvLayout
    first_row: int
    """0-based data row of the block's row 0."""

    def __call__(self, i: int) -> int:
        return _line_of_row(self.layout, self.first_row + int(i) + 1)


ARROW_ROW = re.compile(r"Row #(\d+)")
ARROW_WIDTH = re.compile(r"Expected \d+ columns, got (\d+)")
ARROW_CELL = re.compile(r"In CSV column #(\d+): .*invalid value '(.*)'$", re.DOTALL)


def _raise_located(layout: CsvLayout, types: dict[str, str], err: pa.ArrowInvalid) -> None:
    """The error of ``err`` with its file line (from pyarrow's row number), saying what the cell or the row should
    have been."""
    msg = str(err)
    row = ARROW_ROW.search(msg)
    line = layout.data_line if row is None else _line_of_row(layout, int(row.group(1)))
    if found := ARROW_WIDTH.search(msg):
        raise InputFormatError(layout.path, f"expected {len(layout.columns)} cells separated by "
                               f"{layout.delimiter!r}, found {found.group(1)}", line=line) from None
    if (found := ARROW_CELL.search(msg)) and row is not None:
        col, cell = layout.columns[int(found.group(1))], found.group(2)
        kind = "an integer" if types[col] == INT else layout.what
        hint = (" (this looks like a decimal comma; say decimal = \",\" in the mapping)"
                if types[col] == FLOAT and layout.decimal == "." and DECIMAL_COMMA_RE.match(cell) else "")
        raise InputFormatError(layout.path, f"expected {kind}, found {cell!r}{hint}", line=line, column=col) from None
    raise InputFormatError(layout.path, f"cannot read the data rows: {msg}", line=layout.data_line) from None


def stream_columns(layout: CsvLayout, types: dict[str, str], rows_per_block: int
                   ) -> Iterator[tuple[RowLines, dict[str, NDArray]]]:
    """Yield ``(lines, {column: array})`` blocks of ``rows_per_block`` data rows (the last may be shorter).

    ``types`` maps the wanted column names to ``"float64"`` (empty/NaN cells become NaN) or ``"int64"``
    (every cell must hold an integer).  ``lines(i)`` is the 1-based file line of the block's row ``i``
    (:class:`RowLines`: exact also after blank lines).
    """
    if unknown := [c for c in types if c not in layout.columns]:
        raise ValueError(f"columns {unknown} are not among {layout.columns}")
    per = max(1, int(rows_per_block))

    def arrays(table: pa.Table, row: int) -> dict[str, NDArray]:
        out = {}
        for c, t in types.items():
            col = table.column(c)
            if t == INT and col.null_count:
                i = int(np.flatnonzero(col.is_null().to_numpy())[0])
                raise InputFormatError(layout.path, "expected an integer, found an empty cell",
                                       line=_line_of_row(layout, row + i + 1), column=c)
            out[c] = col.to_numpy().astype(np.int64 if t == INT else np.float64, copy=False)
        return out

    pending, done = None, 0  # rows read but not yet yielded; rows yielded
    try:
        data = pa.OSFile(str(layout.path), "r")  # opened at the first data row: header lines of any length skipped
        data.seek(data_offset(layout.path, layout.data_line))
        # No invalid_row_handler: pyarrow decodes the row as strict UTF-8 before calling one, which fails (an
        # unraisable UnicodeDecodeError) on non-UTF-8 input; a row of the wrong width is an ArrowInvalid instead.
        # One thread: the streaming reader is no faster on more (measured), and its errors then carry the row number.
        for batch in pacsv.open_csv(
                data, pacsv.ReadOptions(column_names=layout.columns, block_size=READ_BLOCK_BYTES, use_threads=False),
                pacsv.ParseOptions(delimiter=layout.delimiter),
                pacsv.ConvertOptions(column_types={c: _PA_TYPES[t] for c, t in types.items()},
                                     include_columns=list(types), null_values=_NULLS, decimal_point=layout.decimal)):
            table = pa.Table.from_batches([batch])
            pending = table if pending is None else pa.concat_tables([pending, table])
            while pending.num_rows >= per:
                yield RowLines(layout, done), arrays(pending.slice(0, per), done)
                pending, done = pending.slice(per), done + per
    except pa.ArrowInvalid as e:
        _raise_located(layout, types, e)
    if pending is not None and pending.num_rows:
        yield RowLines(layout, done), arrays(pending, done)


def is_number(cell: str | bytes) -> bool:
    """True for a cell that :class:`float` reads (``nan`` and ``inf`` included)."""
    try:
        float(cell)
    except ValueError:
        return False
    return True


def read_head_lines(path: Path, max_lines: int, max_bytes: int = 1 << 20) -> list[str]:
    """The first ``max_lines`` lines of a text file (decoded as UTF-8, BOM and line ends removed)."""
    with open(path, "rb") as f:
        text = f.read(max_bytes).decode("utf-8-sig", errors="replace")
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    if lines and lines[-1] == "":
        lines.pop()
    return lines[:max_lines]


class RobustMagnitude:
    """Median of ‖v‖ over a stream of (n, 3) blocks in bounded memory.

    Up to ``exact_limit`` norms are kept, and the median is exact (equal to
    :func:`toolkit.conventions.robust_field_scale` on the whole recording).  Beyond that the norms are binned on
    a log scale with a relative bin width of 1e-4 between 1e-6 and 1e6, so the median stays within 1e-4
    (relative) whatever the recording's length, in constant memory.
    """

    LO, HI, STEP = np.log(1e-6), np.log(1e6), 1e-4

    def __init__(self, exact_limit: int = 2_000_000) -> None:
        self.exact_limit = exact_limit
        self.kept: list[NDArray[np.float64]] = []
        self.n_kept = 0
        self.counts: NDArray[np.int64] | None = None

    def _bin(self, n: NDArray[np.float64]) -> None:
        nbins = int(np.ceil((self.HI - self.LO) / self.STEP))
        if self.counts is None:
            self.counts = np.zeros(nbins, dtype=np.int64)
        idx = np.clip(((np.log(n) - self.LO) / self.STEP).astype(np.int64), 0, nbins - 1)
        self.counts += np.bincount(idx, minlength=nbins)

    def add(self, v: NDArray[np.float64]) -> None:
        with np.errstate(over="ignore", invalid="ignore"):  # overflowing norms are dropped below
            n = np.linalg.norm(np.asarray(v, dtype=np.float64), axis=-1)
        n = n[np.isfinite(n) & (n > 0)]
        if n.size == 0:
            return
        if self.counts is None and self.n_kept + n.size <= self.exact_limit:
            self.kept.append(n)
            self.n_kept += n.size
            return
        for k in self.kept:
            self._bin(k)
        self.kept, self.n_kept = [], 0
        self._bin(n)

    @property
    def exact(self) -> bool:
        return self.counts is None

    def value(self) -> float:
        """The median magnitude (``ValueError`` when no finite, non-zero vector was added)."""
        if self.counts is None:
            if not self.kept:
                raise ValueError("no finite, non-zero magnetometer sample to normalise by")
            return float(np.median(np.concatenate(self.kept)))
        total = int(self.counts.sum())
        k = int(np.searchsorted(np.cumsum(self.counts), (total + 1) / 2.0))
        return float(np.exp(self.LO + (k + 0.5) * self.STEP))


def rate_from_steps(steps: NDArray[np.float64], unit_per_s: float) -> float | None:
    """Sample rate (Hz) from time steps in a unit with ``unit_per_s`` units per second.

    The mean of the regular steps (within 0.5–1.5 × the median: gaps and jitter spikes excluded), so clocks
    that round the period (7812/7813 µs for 128 Hz) give the true rate.  None without a positive step.
    """
    d = np.asarray(steps, dtype=np.float64)
    d = d[np.isfinite(d) & (d > 0)]
    if d.size == 0:
        return None
    med = float(np.median(d))
    regular = d[(d >= 0.5 * med) & (d <= 1.5 * med)]
    return float(unit_per_s / (np.mean(regular) if regular.size else med))


STEP_SAMPLES = 100_000
"""Time steps (from the start of a file) the sample rate is estimated from."""


@dataclass
class FirstPass:
    """What one streaming pass over a file's time and magnetometer columns found."""

    first_time: float | int | None = None
    """The first time value as written (None: no data row, or no time column)."""
    steps: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Time steps between the first rows (at least :data:`STEP_SAMPLES` of them when the file has them)."""
    magnitudes: dict[str, RobustMagnitude] = field(default_factory=dict)
    """Robust ‖m‖ per sensor, from its three magnetometer columns."""


def first_pass(layout: CsvLayout, time: tuple[str, str] | None, mag_columns: dict[str, list[str]],
               rows_per_block: int) -> FirstPass:
    """Stream the time column (``(name, FLOAT|INT)``) and each sensor's magnetometer columns once."""
    types = dict([time] if time else []) | {c: FLOAT for cols in mag_columns.values() for c in cols}
    out = FirstPass(magnitudes={s: RobustMagnitude() for s in mag_columns})
    steps: list[NDArray[np.float64]] = []
    for _, cols in (stream_columns(layout, types, rows_per_block) if types else []):
        if time:
            v = cols[time[0]]
            if out.first_time is None:
                out.first_time = v[0]
            if sum(d.size for d in steps) < STEP_SAMPLES:
                steps.append(np.diff(v.astype(np.float64)))
        for s, mc in mag_columns.items():
            out.magnitudes[s].add(np.stack([cols[c] for c in mc], axis=1))
    out.steps = np.concatenate(steps) if steps else np.zeros(0)
    return out


PROCESS_ROWS = 65536
"""Rows converted at once (numpy work per call amortised), then cut into archive blocks."""


def process_rows(rows_per_block: int) -> int:
    """A multiple of ``rows_per_block`` near :data:`PROCESS_ROWS`: the chunk size converters compute on."""
    per = max(1, int(rows_per_block))
    return per * max(1, PROCESS_ROWS // per)


def cut_blocks(t_ns: NDArray[np.int64], rows_per_block: int,
               sensors: list[tuple[str, NDArray | None, NDArray | None, NDArray | None, NDArray | None]],
               source: str = "reference") -> Iterator[Block]:
    """Archive blocks of ``rows_per_block`` samples from converted chunks sharing the time axis ``t_ns``.

    ``sensors`` holds ``(name, acc, gyr, mag, q)`` per sensor (None where absent); blocks come in time order,
    each sensor's IMU block then its orientation block (``source``).
    """
    per = max(1, int(rows_per_block))
    for sl in (slice(i, i + per) for i in range(0, t_ns.shape[0], per)):
        t = t_ns[sl]
        for name, acc, gyr, mag, q in sensors:
            if acc is not None or gyr is not None or mag is not None:
                yield ImuBlock(name, t, *(None if a is None else a[sl] for a in (acc, gyr, mag)))
            if q is not None:
                yield OrientationBlock(sensor=name, source=source, t_ns=t, q=q[sl])


def even_blocks(chunks: Iterable[tuple[NDArray[np.int64], tuple[str, NDArray | None, NDArray | None, NDArray | None,
                                                                 NDArray | None]]],
                rows_per_block: int) -> Iterator[Block]:
    """:func:`cut_blocks` of one sensor's chunks ``(t_ns, (name, acc, gyr, mag, q))`` of any lengths (a chunk that
    dropped rows is shorter): every block but the last holds ``rows_per_block`` samples, wherever chunks end."""
    per = max(1, int(rows_per_block))
    held: tuple[NDArray[np.int64], list[NDArray | None]] | None = None  # the rows not yet in a block
    name = ""
    for t, (name, *cols) in chunks:
        if held is not None:
            t = np.concatenate([held[0], t])
            cols = [None if c is None else np.concatenate([h, c]) for h, c in zip(held[1], cols, strict=True)]
        n = t.shape[0] // per * per
        yield from cut_blocks(t[:n], per, [(name, *(None if c is None else c[:n] for c in cols))])  # type: ignore[list-item]
        held = (t[n:], [None if c is None else c[n:] for c in cols]) if n < t.shape[0] else None
    if held is not None:
        yield from cut_blocks(held[0], per, [(name, *held[1])])  # type: ignore[list-item]


@dataclass
class SensorColumns:
    """Where one sensor's quantities are among a delimited file's columns, and how they become gyrofree's units."""

    name: str
    columns: dict[str, list[str]]
    """``acc``/``gyr``/``mag`` -> 3 column names (x, y, z); ``quat`` -> 4, scalar first (w, x, y, z)."""
    factors: dict[str, float] = field(default_factory=dict)
    """Per quantity, what a file value is multiplied by: to m/s², rad/s, the normalised field (absent: kept)."""
    quat_frame: str = "ENU"
    """The global frame the file's quaternions refer to (they are mapped to ENU)."""
    quat_inverse: bool = False
    """True when the file's quaternions map global -> sensor (they are conjugated)."""

    def vectors(self, cols: dict[str, NDArray]) -> tuple[str, NDArray | None, NDArray | None, NDArray | None,
                                                         NDArray | None]:
        """``(name, acc, gyr, mag, q)`` of a chunk of columns, in gyrofree's units (None where absent)."""
        v = {k: np.stack([cols[c] for c in cs], axis=1) for k, cs in self.columns.items()}
        v = {k: a * self.factors[k] if k in self.factors else a for k, a in v.items()}
        q = v.get("quat")
        if q is not None:
            q = quat_normalize(q)
            q = frame_to_enu(quat_conj(q) if self.quat_inverse else q, self.quat_frame)
        return self.name, v.get("acc"), v.get("gyr"), v.get("mag"), q


def column_blocks(layout: CsvLayout, time_types: dict[str, str],
                  time_ns: Callable[[dict[str, NDArray], RowLines, int], NDArray[np.int64]],
                  sensors: list[SensorColumns], rows_per_block: int) -> Iterator[Block]:
    """The archive blocks of every sensor of a delimited file, streamed in one pass.

    ``time_types`` are the columns the time axis is read from; ``time_ns(columns, lines, first_row)`` turns
    each chunk (its rows' file lines, :class:`RowLines`, and its 0-based first row) into int64 ns since the epoch.
    """
    types = time_types | {c: FLOAT for s in sensors for cs in s.columns.values() for c in cs if c not in time_types}
    row = 0
    for lines, cols in stream_columns(layout, types, process_rows(rows_per_block)):
        t = time_ns(cols, lines, row)
        row += t.shape[0]
        yield from cut_blocks(t, rows_per_block, [s.vectors(cols) for s in sensors])
