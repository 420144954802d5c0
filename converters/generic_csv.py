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
from dataclasses import dataclass, field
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
_KNOWN = {
    "file": {"delimiter", "decimal", "skip_rows", "header"},
    "time": {"column", "unit", "origin", "start", "rate_hz"},
    "sensor": {"name", "placement", "device_id", "product", "acc", "acc_unit", "gyr", "gyr_unit", "mag", "mag_unit",
               "quat", "quat_order", "quat_direction", "quat_frame"},
}


@dataclass
class SensorMap:
    name: str
    placement: str = ""
    device_id: str = ""
    product: str = ""
    cols: dict[str, list[str | int]] = field(default_factory=dict)
    """``acc``/``gyr``/``mag`` -> 3 column refs; ``quat`` -> 4 in file order."""
    acc_factor: float = 1.0
    gyr_factor: float = 1.0
    mag_factor: float | None = None
    """µT per file unit, or None for arbitrary units (kept as they are)."""
    mag_unit: str = ""
    quat_order: str = "wxyz"
    quat_direction: str = "sensor->global"
    quat_frame: str = "ENU"


@dataclass
class Mapping:
    path: Path
    delimiter: str = ","
    decimal: str = "."
    decimal_stated: bool = False
    skip_rows: int = 0
    header: bool = True
    time_column: str | int | None = None
    time_unit: str = "s"
    origin: str | None = None
    start_ns: int | None = None
    rate_hz: float | None = None
    sensors: list[SensorMap] = field(default_factory=list)


def _err(path: Path, msg: str) -> InputFormatError:
    return InputFormatError(path, msg)


def _check_keys(path: Path, where: str, table: dict, known: set[str]) -> None:
    for k in table:
        if k not in known:
            raise _err(path, f"{where} has unknown key {k!r}; expected one of {', '.join(sorted(known))}")


def _ref(path: Path, where: str, v: Any) -> str | int:
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        raise _err(path, f"{where}: expected a column name (string) or a 0-based column index, found {v!r}")
    if isinstance(v, int) and v < 0:
        raise _err(path, f"{where}: a column index counts from 0, found {v}")
    return v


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
    for top in doc:
        if top not in _KNOWN:
            raise _err(path, f"unknown table [{top}]; expected [file], [time] and [[sensor]] tables")
    fl, tm, sens = doc.get("file", {}), doc.get("time", {}), doc.get("sensor", [])
    for tname, table in (("file", fl), ("time", tm)):
        if not isinstance(table, dict):
            raise _err(path, f"[{tname}] must be a table")
        _check_keys(path, f"[{tname}]", table, _KNOWN[tname])
    m = Mapping(path=path)
    m.delimiter = fl.get("delimiter", ",")
    if not isinstance(m.delimiter, str) or len(m.delimiter) != 1 or m.delimiter in "\r\n\"":
        raise _err(path, f"[file] delimiter: expected one character such as ',', ';' or '\\t', found {m.delimiter!r}")
    m.decimal_stated = "decimal" in fl
    m.decimal = fl.get("decimal", ".")
    if m.decimal not in (".", ","):
        raise _err(path, f"[file] decimal: expected \".\" or \",\", found {m.decimal!r}")
    if m.decimal == m.delimiter:
        raise _err(path, f"[file] decimal {m.decimal!r} cannot also be the delimiter; a file with decimal commas "
                   "separates its cells with ';' or tabs")
    m.skip_rows = fl.get("skip_rows", 0)
    if not isinstance(m.skip_rows, int) or isinstance(m.skip_rows, bool) or m.skip_rows < 0:
        raise _err(path, f"[file] skip_rows: expected a whole number >= 0, found {m.skip_rows!r}")
    m.header = fl.get("header", True)
    if not isinstance(m.header, bool):
        raise _err(path, f"[file] header: expected true or false, found {m.header!r}")

    if "column" in tm and "rate_hz" in tm:
        raise _err(path, "[time]: give either column (with unit) or rate_hz, not both")
    if "column" in tm:
        m.time_column = _ref(path, "[time] column", tm["column"])
        if "unit" not in tm:
            raise _err(path, "[time] unit: missing; expected s, ms, us or ns")
        m.time_unit = str(tm["unit"])
        try:
            units.factor("time", m.time_unit)
        except KeyError:
            raise _err(path, f"[time] unit: expected s, ms, us or ns, found {m.time_unit!r}") from None
        m.origin = tm.get("origin")
        if m.origin not in (None, "relative", "epoch"):
            raise _err(path, f"[time] origin: expected \"relative\" or \"epoch\", found {m.origin!r}")
    elif "rate_hz" in tm:
        m.rate_hz = tm["rate_hz"]
        if not isinstance(m.rate_hz, (int, float)) or isinstance(m.rate_hz, bool) or not m.rate_hz > 0:
            raise _err(path, f"[time] rate_hz: expected a positive number, found {m.rate_hz!r}")
        m.rate_hz = boundary.check_rate(float(m.rate_hz), path, "[time] rate_hz")
    if "start" in tm:
        try:
            m.start_ns = parse_time(str(tm["start"]), "[time] start")
        except UserError as e:
            raise _err(path, str(e)) from None

    if not isinstance(sens, list) or not sens:
        raise _err(path, "expected at least one [[sensor]] table")
    for i, s in enumerate(sens, start=1):
        where = f"[[sensor]] #{i}"
        if not isinstance(s, dict):
            raise _err(path, f"{where}: expected a table")
        _check_keys(path, where, s, _KNOWN["sensor"])
        name = s.get("name", "{file}" if len(sens) == 1 else f"sensor{i}")
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.{}-]+", name):
            raise _err(path, f"{where} name: expected letters, digits, '_', '.', '-' (and {{file}}), found {name!r}")
        sm = SensorMap(name=name, placement=str(s.get("placement", "")), device_id=str(s.get("device_id", "")),
                       product=str(s.get("product", "")))
        for kind, n in (("acc", 3), ("gyr", 3), ("mag", 3), ("quat", 4)):
            if kind not in s:
                continue
            refs = s[kind]
            if not isinstance(refs, list) or len(refs) != n:
                raise _err(path, f"{where} {kind}: expected a list of {n} columns, found {refs!r}")
            sm.cols[kind] = [_ref(path, f"{where} {kind}", r) for r in refs]
        if not sm.cols:
            raise _err(path, f"{where}: expected at least one of acc, gyr, mag, quat")
        for kind, choices in (("acc", "m/s^2, g or mg"), ("gyr", "rad/s or deg/s"),
                              ("mag", "uT, mT, nT, gauss or a.u.")):
            if kind not in sm.cols:
                continue
            key = f"{kind}_unit"
            if key not in s:
                raise _err(path, f"{where} {key}: missing; expected {choices}")
            try:
                setattr(sm, f"{kind}_factor", units.factor(kind, str(s[key])))
            except KeyError:
                raise _err(path, f"{where} {key}: unknown unit {s[key]!r}") from None
            if kind == "mag":
                sm.mag_unit = str(s[key])
        if "quat" in sm.cols:
            for key, allowed in (("quat_order", ("wxyz", "xyzw")),
                                 ("quat_direction", ("sensor->global", "global->sensor")),
                                 ("quat_frame", GLOBAL_FRAMES)):
                if key not in s:
                    raise _err(path, f"{where} {key}: missing; expected {' or '.join(allowed)} (it is never guessed)")
                v = str(s[key])
                v = v.upper() if key == "quat_frame" else v.lower().replace(" ", "")
                if v not in allowed:
                    raise _err(path, f"{where} {key}: expected {' or '.join(allowed)}, found {s[key]!r}")
                setattr(sm, key, v)
        m.sensors.append(sm)
    _check_columns_used_once(m)
    return m


def _check_columns_used_once(m: Mapping) -> None:
    """Each column feeds one quantity: the same column twice (time as data, gyr on the acc columns) is refused."""
    seen: dict[str | int, str] = {} if m.time_column is None else {m.time_column: "[time] column"}
    for i, sm in enumerate(m.sensors, start=1):
        for kind, refs in sm.cols.items():
            for ref in refs:
                where = f"[[sensor]] #{i} {kind}"
                if ref in seen:
                    raise _err(m.path, f"{where}: column {ref!r} is already mapped as {seen[ref]}; expected each "
                               "column to be mapped once")
                seen[ref] = where


def find_mapping(path: Path) -> Path | None:
    """A mapping that travels with a data file: ``<file>.toml`` beside it, or ``gyrofree-mapping.toml``."""
    for cand in (path.with_name(path.name + SIDECAR_SUFFIX), path.with_name(FOLDER_MAPPING)):
        if cand.is_file():
            return cand
    return None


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
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputFormatError(path, f"column names must be unique; repeated: {', '.join(dup)}", line=first)
    else:  # lines[first] exists (checked above)
        names = [f"column {i}" for i in range(len(_split_cells(lines[first], m.delimiter)))]
    data = [ln for ln in lines[first:] if ln.strip()]
    if not data:
        raise InputFormatError(path, "expected data rows after the column names, found none", line=first + 1)
    # Refuse to guess the decimal separator: mapped cells that look like decimal commas need decimal = ",".
    if m.decimal == ".":
        refs = [r for sm in m.sensors for rs in sm.cols.values() for r in rs]
        refs += [m.time_column] if m.time_column is not None else []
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
    if f.time_col:
        if scan.first_time is None:
            raise InputFormatError(f.path, "expected data rows, found none", line=f.layout.data_line)
        factor = units.factor("time", m.time_unit)
        first_ns = int(boundary.time_to_ns(np.array([scan.first_time]), factor, f.path, f.layout.data_line,
                                           f.time_col)[0])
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


def _time_axis(m: Mapping, f: _File) -> tuple[dict[str, str], Callable[[dict[str, NDArray], int, int], NDArray]]:
    """The columns one file's time is read from, and the function giving a chunk's int64 ns."""
    factor, step = units.factor("time", m.time_unit), 1e9 / (m.rate_hz or 1.0)

    def from_column(cols: dict[str, NDArray], line: int, _: int) -> NDArray[np.int64]:
        return boundary.time_to_ns(cols[f.time_col], factor, f.path, line, f.time_col, f.offset_ns)

    def from_rate(cols: dict[str, NDArray], _: int, row: int) -> NDArray[np.int64]:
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
        mpath = options.mapping or find_mapping(paths[0])
        if mpath is None:
            raise ParameterError("mapping", f"needed: generic-csv reads {paths[0]} by a column mapping (a TOML file; "
                                 f"or put {paths[0].name}{SIDECAR_SUFFIX} beside the file); see docs/formats.md")
        m = read_mapping(mpath)
        if m.time_column is None and m.rate_hz is None:
            if options.rate_hz:
                m.rate_hz = boundary.check_rate(float(options.rate_hz), m.path, "rate")
            else:
                raise InputFormatError(m.path, "[time]: expected column (and unit) or rate_hz (or the rate_hz "
                                       "parameter)")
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
