"""Generic CSV/TSV recordings described by a TOML column mapping (format ``generic-csv`` with a ``mapping``).

The mapping says where everything is and in which unit; nothing is guessed.  Its tables are ``[file]``
(delimiter, decimal, skip_rows, header), ``[time]`` (a ``column`` with ``unit`` and ``origin``, or a fixed
``rate_hz``; ``start``) and one ``[[sensor]]`` per sensor (``acc``/``gyr``/``mag``/``quat`` columns by name or
0-based index, each with its unit, quaternion order, direction and frame); docs/formats.md lists every key
with two worked examples.  Cells that look like decimal commas while the mapping does not say so, relative
times that look like epoch times, missing units and a column mapped twice are refused.  Magnetic fields in
physical units are divided per sensor by their robust magnitude (a first streaming pass).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from converters import boundary, csv_stream, units
from converters.csv_stream import DECIMAL_COMMA_RE, FLOAT, INT, CsvLayout, SensorColumns
from converters.registry import ConvertOptions, register
from toolkit.conventions import EARLIEST_NS, GLOBAL_FRAMES, check_log_time, parse_time
from toolkit.errors import InputFormatError, ParameterError, UserError
from toolkit.model import Recording, SensorInfo

NAME = "generic-csv"
SIDECAR_SUFFIX = ".toml"
FOLDER_MAPPING = "gyrofree-mapping.toml"
QUANTITIES = {"acc": 3, "gyr": 3, "mag": 3, "quat": 4}
"""What a sensor may map, and how many columns each takes."""
REF = "a column name (string) or a 0-based column index"
UNIT = "unknown unit {value!r}; expected {expected}"
DIRECTIONS = ("sensor->global", "global->sensor")


def _key(table: str, expected: str, read: Callable[[Any], Any], default: Any = None, key: str = "", when: str = "",
         needed: bool = False, bad: str = "expected {expected}, found {value!r}") -> Any:
    """A mapping key as a dataclass field: its ``table``, what a valid value is, how it is read (ValueError,
    KeyError or TypeError refuse it), its default, its name in the file (default: the field's), the key without
    which it is not read (``when``), and whether it is ``needed`` then (it is never guessed)."""
    return field(default=default, metadata={"table": table, "expected": expected, "read": read, "key": key,
                                            "when": when, "needed": needed, "bad": bad})


def _ok(valid: bool, value: Any) -> Any:
    """``value`` when ``valid``, else a ValueError (a key reader's refusal)."""
    if not valid:
        raise ValueError(value)
    return value


def _ref(v: Any) -> str | int:
    return _ok(isinstance(v, str) or (type(v) is int and v >= 0), v)


def _refs(n: int) -> Callable[[Any], list[str | int]]:
    return lambda v: [_ref(r) for r in _ok(isinstance(v, list) and len(v) == n, v)]


def _unit(kind: str) -> Callable[[Any], str]:
    """A reader of a unit's name that :func:`converters.units.factor` knows for ``kind`` (KeyError otherwise)."""
    def read(v: Any) -> str:
        units.factor(kind, str(v))
        return str(v)
    return read


def _spelt(choices: tuple[str, ...], spell: Callable[[str], str] = lambda v: v.lower().replace(" ", "")
           ) -> Callable[[Any], str]:
    """A reader of one of ``choices`` as ``spell`` spells it (default: lower case without spaces)."""
    return lambda v: _ok(spell(str(v)) in choices, spell(str(v)))


SENSOR_NAME_RE = re.compile(r"(?:[A-Za-z0-9_.-]|\{file\})+")
"""A ``[[sensor]] name``: a topic segment, with ``{file}`` (the file's stem) as its only placeholder."""


@dataclass
class SensorMap:
    """One ``[[sensor]]`` table: its keys (defaults filled in) and the unit factors to gyrofree's units."""

    name: str = _key("sensor", "letters, digits, '_', '.', '-' (and {file})",
                     lambda v: _ok(isinstance(v, str) and SENSOR_NAME_RE.fullmatch(v) is not None, v))
    placement: str = _key("sensor", "text", str, "")
    device_id: str = _key("sensor", "text", str, "")
    product: str = _key("sensor", "text", str, "")
    acc: list[str | int] | None = _key("sensor", f"a list of 3 columns, each {REF}", _refs(3))
    gyr: list[str | int] | None = _key("sensor", f"a list of 3 columns, each {REF}", _refs(3))
    mag: list[str | int] | None = _key("sensor", f"a list of 3 columns, each {REF}", _refs(3))
    quat: list[str | int] | None = _key("sensor", f"a list of 4 columns in file order, each {REF}", _refs(4))
    acc_factor: float = _key("sensor", "m/s^2, g or mg", lambda v: units.factor("acc", str(v)), 1.0, "acc_unit",
                             "acc", True, UNIT)
    """m/s² per file unit."""
    gyr_factor: float = _key("sensor", "rad/s or deg/s", lambda v: units.factor("gyr", str(v)), 1.0, "gyr_unit",
                             "gyr", True, UNIT)
    """rad/s per file unit."""
    mag_unit: str = _key("sensor", "uT, mT, nT, gauss or a.u.", _unit("mag"), "", when="mag", needed=True, bad=UNIT)
    quat_order: str = _key("sensor", "wxyz or xyzw", _spelt(("wxyz", "xyzw")), "wxyz", when="quat", needed=True)
    quat_direction: str = _key("sensor", " or ".join(DIRECTIONS), _spelt(DIRECTIONS), DIRECTIONS[0], when="quat",
                               needed=True)
    quat_frame: str = _key("sensor", " or ".join(GLOBAL_FRAMES), _spelt(GLOBAL_FRAMES, str.upper), "ENU", when="quat",
                           needed=True)

    @property
    def cols(self) -> dict[str, list[str | int]]:
        """``acc``/``gyr``/``mag`` -> 3 column refs; ``quat`` -> 4 in file order (the quantities mapped)."""
        return {kind: refs for kind in QUANTITIES if (refs := getattr(self, kind)) is not None}

    @property
    def mag_factor(self) -> float | None:
        """µT per file unit, or None for arbitrary units (kept as they are)."""
        return units.factor("mag", self.mag_unit) if self.mag is not None else None


@dataclass
class Mapping:
    """A column mapping: its ``[file]`` and ``[time]`` keys (defaults filled in) and its sensors."""

    path: Path
    delimiter: str = _key("file", "one character such as ',', ';' or '\\t'",
                          lambda v: _ok(isinstance(v, str) and len(v) == 1 and v not in "\r\n\"", v), ",")
    decimal: str = _key("file", "\".\" or \",\"", lambda v: _ok(v in (".", ","), v), ".")
    skip_rows: int = _key("file", "a whole number >= 0", lambda v: _ok(type(v) is int and v >= 0, v), 0)
    header: bool = _key("file", "true or false", lambda v: _ok(type(v) is bool, v), True)
    time_column: str | int | None = _key("time", REF, _ref, key="column")
    time_unit: str = _key("time", "s, ms, us or ns", _unit("time"), "s", "unit", "column", True)
    origin: str | None = _key("time", "\"relative\" or \"epoch\"", lambda v: _ok(v in ("relative", "epoch"), v),
                              when="column")
    start_ns: int | None = _key("time", "an ISO 8601 time", lambda v: parse_time(str(v), "[time] start"), key="start")
    rate_hz: float | None = _key("time", "a positive number", lambda v: float(_ok(type(v) in (int, float) and v > 0,
                                                                                   v)))
    decimal_stated: bool = False
    sensors: list[SensorMap] = field(default_factory=list)


def _err(path: Path, msg: str) -> InputFormatError:
    return InputFormatError(path, msg)


def _read_table(path: Path, where: str, table: Any, cls: type, name: str) -> dict[str, Any]:
    """The fields of ``cls`` that table ``name`` of a mapping gives, each key read as its field says."""
    if not isinstance(table, dict):
        raise _err(path, f"{where}: expected a table")
    keys = {f.metadata["key"] or f.name: f for f in fields(cls) if f.metadata.get("table") == name}
    if unknown := [k for k in table if k not in keys]:
        raise _err(path, f"{where} has unknown key {unknown[0]!r}; expected one of {', '.join(sorted(keys))}")
    out = {}
    for key, f in keys.items():
        how = f.metadata
        if how["when"] and how["when"] not in table:
            continue
        if key not in table:
            if how["needed"]:
                raise _err(path, f"{where} {key}: missing; expected {how['expected']} (it is never guessed)")
            continue
        try:
            out[f.name] = how["read"](table[key])
        except (ValueError, KeyError, TypeError):
            raise _err(path, f"{where} {key}: {how['bad'].format(expected=how['expected'], value=table[key])}"
                       ) from None
        except UserError as e:
            raise _err(path, str(e)) from None
    return out


def read_mapping(path: str | Path) -> Mapping:
    """Parse and check a TOML mapping; every problem is an InputFormatError naming the mapping file and key."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise UserError(f"{path}: no such mapping file") from None
    except tomllib.TOMLDecodeError as e:
        raise _err(path, f"not valid TOML ({e})") from None
    if unknown := [top for top in doc if top not in ("file", "time", "sensor")]:
        raise _err(path, f"unknown table [{unknown[0]}]; expected [file], [time] and [[sensor]] tables")
    fl, tm, sens = doc.get("file", {}), doc.get("time", {}), doc.get("sensor", [])
    m = Mapping(path, **_read_table(path, "[file]", fl, Mapping, "file"),
                **_read_table(path, "[time]", tm, Mapping, "time"), decimal_stated="decimal" in fl)
    if m.decimal == m.delimiter:
        raise _err(path, f"[file] decimal {m.decimal!r} cannot also be the delimiter; a file with decimal commas "
                   "separates its cells with ';' or tabs")
    if "column" in tm and "rate_hz" in tm:
        raise _err(path, "[time]: give either column (with unit) or rate_hz, not both")
    m.rate_hz = boundary.check_rate(m.rate_hz, path, "[time] rate_hz")
    if not isinstance(sens, list) or not sens:
        raise _err(path, "expected at least one [[sensor]] table")
    # Each column feeds one quantity: the same column twice (time as data, gyr on the acc columns) is refused.
    seen: dict[str | int, str] = {} if m.time_column is None else {m.time_column: "[time] column"}
    for i, s in enumerate(sens, start=1):
        sm = SensorMap(**_read_table(path, f"[[sensor]] #{i}", s, SensorMap, "sensor"))
        if not sm.cols:
            raise _err(path, f"[[sensor]] #{i}: expected at least one of acc, gyr, mag, quat")
        for where, ref in ((f"[[sensor]] #{i} {kind}", ref) for kind, refs in sm.cols.items() for ref in refs):
            if ref in seen:
                raise _err(path, f"{where}: column {ref!r} is already mapped as {seen[ref]}; expected each column "
                           "to be mapped once")
            seen[ref] = where
        sm.name = sm.name or ("{file}" if len(sens) == 1 else f"sensor{i}")
        m.sensors.append(sm)
    return m


def find_mapping(path: Path) -> Path | None:
    """A mapping that travels with a data file: ``<file>.toml`` beside it, or ``gyrofree-mapping.toml``."""
    return next((c for c in (path.with_name(path.name + SIDECAR_SUFFIX), path.with_name(FOLDER_MAPPING))
                 if c.is_file()), None)


@dataclass
class _File:
    """One data file: where its columns are, its sensors (as mapped, as described, as read) and its clock."""

    path: Path
    layout: CsvLayout
    time_col: str | None
    sensors: list[tuple[SensorMap, SensorInfo, SensorColumns]]
    offset_ns: int = 0
    """ns added to the time column (or to i / rate)."""


def _split_cells(line: str, delim: str) -> list[str]:
    return [c.strip().strip('"').strip() for c in line.split(delim)]


def _plan(m: Mapping, path: Path) -> tuple[CsvLayout, list[str]]:
    lines = csv_stream.read_head_lines(path, m.skip_rows + 60)
    if len(lines) <= m.skip_rows:
        raise InputFormatError(path, f"expected data after the {m.skip_rows} skipped line(s), found none",
                               line=len(lines) + 1)
    first = m.skip_rows + (1 if m.header else 0)  # 0-based index of the first data line
    if m.header:
        names = _split_cells(lines[m.skip_rows], m.delimiter)
        if dup := sorted({n for n in names if names.count(n) > 1}):
            raise InputFormatError(path, f"column names must be unique; repeated: {', '.join(dup)}", line=first)
    else:  # lines[first] exists (checked above)
        names = [f"column {i}" for i in range(len(_split_cells(lines[first], m.delimiter)))]
    data = [ln for ln in lines[first:] if ln.strip()]
    if not data:
        raise InputFormatError(path, "expected data rows after the column names, found none", line=first + 1)
    # Refuse to guess the decimal separator: mapped cells that look like decimal commas need decimal = ",".
    if m.decimal == ".":
        refs = [m.time_column, *(r for sm in m.sensors for rs in sm.cols.values() for r in rs)]  # None: not a column
        mapped = sorted({r if isinstance(r, int) else names.index(r) for r in refs if isinstance(r, int) or r in names})
        for k, ln in enumerate(lines[first:first + 50]):
            cells = _split_cells(ln, m.delimiter)
            hit = next((cells[i] for i in mapped if i < len(cells) and DECIMAL_COMMA_RE.match(cells[i])), None)
            if hit is not None:
                said = "says decimal = \".\"" if m.decimal_stated else "does not say decimal = \",\""
                raise InputFormatError(
                    path, f"cell {hit!r} looks like a number with a decimal comma, but the mapping {m.path.name} "
                    f"{said}; add decimal = \",\" under [file] if it is one (nothing is guessed)", line=first + k + 1)
        if m.delimiter == ",":
            counts = {len(_split_cells(ln, ",")) for ln in data[:50]}
            if counts != {len(names)}:
                raise InputFormatError(
                    path, f"expected {len(names)} cells per row as in the column line, found {sorted(counts)}; "
                    "decimal commas in a comma-separated file cannot be read (export with ';' or tabs)",
                    line=first + 1)
    return CsvLayout(path=path, data_line=first + 1, columns=names, delimiter=m.delimiter, decimal=m.decimal,
                     what="a number" + (" with a decimal comma" if m.decimal == "," else "")), names


def _resolve(m: Mapping, path: Path, names: list[str], ref: str | int, what: str) -> str:
    if isinstance(ref, int):
        if ref >= len(names):
            raise InputFormatError(m.path, f"{what}: column index {ref} but {path.name} has {len(names)} columns "
                                   "(indices count from 0)")
        return names[ref]
    if ref not in names:
        near = [n for n in names if n.lower() == ref.lower()]
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise InputFormatError(m.path, f"{what}: no column {ref!r} in {path.name}{hint}; its columns are "
                               f"{', '.join(names[:40])}")
    return ref


def _time_type(m: Mapping) -> str:
    return INT if units.norm_unit(m.time_unit) == "ns" else FLOAT


def _file(m: Mapping, p: Path, used: set[str], frame: str | None) -> _File:
    """Where the mapped columns of one file are, and its sensors (names unique across the files)."""
    layout, names = _plan(m, p)
    time_col = _resolve(m, p, names, m.time_column, "[time] column") if m.time_column is not None else None
    sensors = []
    for sm in m.sensors:
        name = sm.name.replace("{file}", boundary.sensor_name(p.stem, "")).strip("_") or "sensor"
        if name in used:
            raise InputFormatError(m.path, f"sensor name {name!r} is used twice; with several files put "
                                   "{file} in the name")
        used.add(name)
        resolved = {k: [_resolve(m, p, names, r, f"sensor {name} {k}") for r in refs]
                    for k, refs in sm.cols.items()}
        si = SensorInfo(name=name, device_id=sm.device_id, product=sm.product, placement=sm.placement,
                        nominal_rate_hz=m.rate_hz,
                        channels=tuple(k for k in ("acc", "gyr", "mag") if k in sm.cols),
                        orientation_sources=("reference",) if "quat" in sm.cols else (),
                        extra={"file": p.name, "columns": resolved, "dropped_non_increasing_time_rows": 0})
        columns = resolved | ({"quat": [resolved["quat"][i] for i in (3, 0, 1, 2)]}
                              if "quat" in resolved and sm.quat_order == "xyzw" else {})
        sensors.append((sm, si, SensorColumns(name, columns, {"acc": sm.acc_factor, "gyr": sm.gyr_factor},
                                              frame or sm.quat_frame, sm.quat_direction == "global->sensor")))
    return _File(path=p, layout=layout, sensors=sensors, time_col=time_col)


def _first_pass(m: Mapping, f: _File, options: ConvertOptions, warnings: list[str]) -> tuple[int, str]:
    """Pass 1 over one file: magnetometer scales and rate into its sensors, its time offset into ``f``;
    returns the file's start (ns) and clock source."""
    scan = csv_stream.first_pass(f.layout, (f.time_col, _time_type(m)) if f.time_col else None,
                      {si.name: sc.columns["mag"] for sm, si, sc in f.sensors if "mag" in sc.columns and sm.mag_factor},
                      8192)
    for sm, si, sc in f.sensors:
        if si.name in scan.magnitudes:
            try:
                scale = scan.magnitudes[si.name].value() * sm.mag_factor
            except ValueError:
                raise InputFormatError(f.path, f"sensor {si.name}: magnetometer has no finite, non-zero "
                                       "sample to normalise by", line=f.layout.data_line) from None
            si.extra["mag_normalisation"] = {"unit": sm.mag_unit, "robust_magnitude_uT": round(scale, 6),
                                             "method": "median |m| over the file; mag = m_uT / magnitude"}
            sc.factors["mag"] = sm.mag_factor / scale
        elif "mag" in sm.cols:
            si.extra["mag_normalisation"] = {"unit": sm.mag_unit, "scale": 1.0,
                                             "method": "arbitrary units kept as they are"}
    first_ns = 0
    if f.time_col:  # the file has a data row (_plan): its time was read
        factor = units.factor("time", m.time_unit)
        first_ns = int(boundary.time_to_ns(np.array([scan.first_time]), factor, f.path,
                                           csv_stream.RowLines(f.layout, 0), f.time_col)[0])
        rate = csv_stream.rate_from_steps(scan.steps, 1e9 / factor)
        for _, si, _ in f.sensors if rate else []:
            si.nominal_rate_hz = round(rate, 6)
        if m.origin is None and first_ns >= EARLIEST_NS:
            raise InputFormatError(
                m.path, f"[time] origin: the first time value of {f.path.name} ({scan.first_time} {m.time_unit}) "
                "looks like a time since 1970; say origin = \"epoch\" (or \"relative\" with a start) under [time]")
    if m.origin == "epoch":
        f.offset_ns = 0 if options.start_ns is None else options.start_ns - first_ns
        clock = "time column (since the Unix epoch)" + (" shifted by --start" if f.offset_ns else "")
    else:  # time 0 of a relative time column (or of a fixed rate): start_ns, the mapping's start, else 2000-01-01
        what = ("relative time", "time 0") if f.time_col else ("fixed rate", "the first sample")
        f.offset_ns, source = boundary.start_time(
            options, None if m.start_ns is None else (m.start_ns, "mapping [time] start"), EARLIEST_NS,
            "assumed 2000-01-01T00:00:00Z", warnings, f"{f.path.name}: {what[0]} and no start ([time] start or "
            f"start_ns); {what[1]} is placed at 2000-01-01T00:00:00Z", "[time] start")
        clock = f"{source} + " + ("relative time column" if f.time_col else f"fixed rate {m.rate_hz} Hz")
    return check_log_time(first_ns + f.offset_ns, f"{f.path.name}: start time"), clock


def _time_axis(m: Mapping, f: _File) -> tuple[dict[str, str], Callable[[dict[str, NDArray], csv_stream.RowLines, int],
                                                                          NDArray]]:
    """The columns one file's time is read from, and the function giving a chunk's int64 ns."""
    factor, step = units.factor("time", m.time_unit), 1e9 / (m.rate_hz or 1.0)

    def from_column(cols: dict[str, NDArray], lines: csv_stream.RowLines, _: int) -> NDArray[np.int64]:
        return boundary.time_to_ns(cols[f.time_col], factor, f.path, lines, f.time_col, f.offset_ns)

    def from_rate(cols: dict[str, NDArray], _: csv_stream.RowLines, row: int) -> NDArray[np.int64]:
        i = np.arange(row, row + len(next(iter(cols.values()))), dtype=np.int64)
        return np.int64(f.offset_ns) + np.rint(i * step).astype(np.int64)

    return ({f.time_col: _time_type(m)}, from_column) if f.time_col else ({}, from_rate)


class GenericCsvConverter:
    name = NAME
    description = "any CSV/TSV described by a TOML column mapping (--mapping M.toml, or <file>.toml beside it)"

    def sniff(self, path: Path, head: bytes) -> bool:
        return b"\x00" not in head[:4096] and find_mapping(path) is not None

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        paths = [Path(p) for p in paths]
        if not paths:
            raise UserError("generic-csv: no input files")
        if (mpath := options.mapping or find_mapping(paths[0])) is None:
            raise ParameterError("mapping", f"needed: generic-csv reads {paths[0]} by a column mapping (a TOML file; "
                                 f"or put {paths[0].name}{SIDECAR_SUFFIX} beside the file); see docs/formats.md")
        m = read_mapping(mpath)
        if m.time_column is None and m.rate_hz is None:
            if not options.rate_hz:
                raise InputFormatError(m.path, "[time]: expected column (and unit) or rate_hz (or the rate_hz "
                                       "parameter)")
            m.rate_hz = boundary.check_rate(float(options.rate_hz), m.path, "rate")
        override = boundary.frame_override(options)
        used: set[str] = set()
        files = [_file(m, p, used, override) for p in paths]
        warnings: list[str] = []
        clocks = [_first_pass(m, f, options, warnings) for f in files]  # first time, median period, field scales
        infos = [si for f in files for _, si, _ in f.sensors]
        frames = sorted({sm.quat_frame for sm in m.sensors if "quat" in sm.cols})
        per = boundary.seconds_per_block(max([si.nominal_rate_hz or 0 for si in infos] + [1.0]), options.block_s, 1.0)
        blocks = (b for f in files for b in csv_stream.column_blocks(f.layout, *_time_axis(m, f),
                                                                     [sc for *_, sc in f.sensors], per))
        return boundary.build(boundary.Facts(
            NAME, inputs=paths, sensors=infos, blocks=blocks, warnings=warnings, other_sources=[m.path],
            files={si.name: f.path for f in files for _, si, _ in f.sensors}, session=paths[0].stem,
            start_ns=min(c[0] for c in clocks), clock_source=clocks[-1][1],
            source_frame={"header": None, "mapping": frames or None, "override": override,
                          "used": override or (frames[0] if len(frames) == 1 else frames or None)},
            extra={"mapping": m.path.name, "delimiter": m.delimiter, "decimal": m.decimal, "skip_rows": m.skip_rows,
                   "time": {"column": m.time_column, "unit": m.time_unit if m.time_column is not None else None,
                            "origin": m.origin, "rate_hz": m.rate_hz}}), options)


register(GenericCsvConverter())
