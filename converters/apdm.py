"""APDM Opal CSV exports (several sensors in one file) -> one recording (format ``apdm``).

Two dialects: the *test export* (``Test Name:``, ``Sample Rate:``, ``Time,<Sensor>/<Quantity>/<Axis>,...``
and a unit row; time in s from the start, no absolute time) and *Format=7* (three header lines as OpenSim's
APDMDataReader documents them; time in µs since the epoch).  Columns are found by name, never by position.
The rate comes from the time column; the orientation (scalar first, sensor -> NWU, *checked*) is mapped to
ENU after detecting the heading convention; the field is divided by its robust magnitude (a first
streaming pass).  Shared policy: :mod:`converters.boundary`; details: docs/formats.md.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from converters import boundary, csv_stream, units
from converters.registry import ConvertOptions, register
from toolkit.conventions import EARLIEST_NS
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Recording, SensorInfo

NAME = "apdm"
DOCUMENTED_FRAME = "NWU"
QUANTITIES = {
    "acceleration": "acc", "accelerometer": "acc",
    "angular velocity": "gyr", "gyroscope": "gyr",
    "magnetic field": "mag", "magnetometer": "mag",
    "orientation": "quat",
    "temperature": "temperature", "pressure": "pressure", "barometer": "pressure",
}
"""Quantity names of both dialects -> what gyrofree calls them (only acc, gyr, mag and quat are converted)."""
AXES = {"acc": ("X", "Y", "Z"), "gyr": ("X", "Y", "Z"), "mag": ("X", "Y", "Z"), "quat": ("S", "X", "Y", "Z")}
UNITS = {"acc": "m/s^2", "gyr": "rad/s", "mag": "uT"}
"""Channel -> the documented unit when the file names none."""
EPOCH_DIALECT = "format-7"
"""The dialect whose Time column is µs since the Unix epoch (the other's is s since the start)."""


@dataclass
class ApdmSensor:
    label: str
    device_id: str = ""
    columns: dict[str, list[int]] = field(default_factory=dict)
    """``acc``/``gyr``/``mag`` -> 3 column indices (x, y, z); ``quat`` -> 4 (w, x, y, z)."""
    units: dict[str, str] = field(default_factory=dict)
    other: list[str] = field(default_factory=list)

    def unit(self, kind: str) -> str:
        return self.units.get(kind, UNITS[kind])


@dataclass
class ApdmFile:
    path: Path
    dialect: str
    """``test-export`` or ``format-7``."""
    data_line: int
    ncols: int
    sensors: list[ApdmSensor]
    header_rate_hz: float | None = None
    test_name: str = ""

    def layout(self) -> csv_stream.CsvLayout:
        return csv_stream.CsvLayout(self.path, self.data_line, [f"c{i}" for i in range(self.ncols)])


def _split(line: str) -> list[str]:
    return [c.strip() for c in line.split(",")]


def _add(sensors: dict[str, ApdmSensor], path: Path, label: str, qty: str, axis: str, col: int, unit: str = "") -> None:
    """Column ``col`` (0-based; header line 3 of both dialects names its axis) holds ``qty``/``axis`` of ``label``."""
    kind = QUANTITIES.get(qty.strip().lower())
    s = sensors.setdefault(label, ApdmSensor(label=label))
    if kind not in AXES:
        s.other.append(f"{qty}/{axis}".strip("/"))
        return
    ax = {"SCALAR": "S", "W": "S"}.get(axis.strip().upper(), axis.strip().upper())
    if ax not in AXES[kind]:
        raise InputFormatError(path, f"expected axis {'/'.join(AXES[kind])} for {label}/{qty}, found {axis!r}",
                               line=3, column=col + 1)
    s.columns.setdefault(kind, [-1] * len(AXES[kind]))[AXES[kind].index(ax)] = col
    if unit and kind in UNITS:
        s.units.setdefault(kind, unit)


def _complete(path: Path, line: int, sensors: dict[str, ApdmSensor]) -> list[ApdmSensor]:
    """The sensors with columns to convert, each with every axis of its quantities."""
    for s in sensors.values():
        for kind, cols in s.columns.items():
            if -1 in cols:
                miss = [a for a, c in zip(AXES[kind], cols, strict=True) if c == -1]
                raise InputFormatError(path, f"sensor {s.label}: expected {kind} axes {'/'.join(AXES[kind])}; "
                                       f"missing {'/'.join(miss)}", line=line)
    out = [s for s in sensors.values() if s.columns]
    if not out:
        raise InputFormatError(path, "expected <Sensor>/Acceleration|Angular Velocity|Magnetic Field|Orientation "
                               "columns, found none", line=line)
    return out


def _format7(path: Path, lines: list[str]) -> ApdmFile:
    """Line 1 the sensor ids and labels above each group, line 2 the groups (Accelerometer first), line 3 axes."""
    if len(lines) < 3:
        raise InputFormatError(path, "expected three header lines after Format=7", line=len(lines))
    ids, qty, axes = (_split(ln) for ln in lines[:3])
    if qty[0] != "Time":
        raise InputFormatError(path, f"expected 'Time' as the first cell, found {qty[0]!r}", line=2, column=1)
    starts = [i for i, q in enumerate(qty) if q.lower() == "accelerometer"] + [len(qty)]
    if len(starts) == 1:
        raise InputFormatError(path, "expected an 'Accelerometer' column group per sensor", line=2)
    sensors: dict[str, ApdmSensor] = {}
    for a, b in zip(starts, starts[1:], strict=False):
        toks = [ids[i] for i in range(a, min(b, len(ids))) if ids[i]]
        if not toks:
            raise InputFormatError(path, "expected a sensor label above each Accelerometer group", line=1, column=a + 1)
        current = ""
        for i in range(a, b):
            current = qty[i] or current
            _add(sensors, path, toks[-1], current, axes[i] if i < len(axes) else "", i)
        sensors[toks[-1]].device_id = toks[0] if len(toks) > 1 else ""
    return ApdmFile(path, EPOCH_DIALECT, 4, len(qty), _complete(path, 2, sensors))


def _test_export(path: Path, lines: list[str]) -> ApdmFile:
    """``Test Name:``, ``Sample Rate:``, the ``<Sensor>/<Quantity>/<Axis>`` names and their units."""
    if len(lines) < 4:
        raise InputFormatError(path, "expected Test Name:, Sample Rate:, column and unit lines", line=len(lines))
    first, rate_cells, names, unit_row = (_split(ln) for ln in lines[:4])
    if rate_cells[0] != "Sample Rate:":
        raise InputFormatError(path, f"expected 'Sample Rate:', found {rate_cells[0]!r}", line=2, column=1)
    try:
        rate = float(rate_cells[1])
    except (IndexError, ValueError):
        raise InputFormatError(path, "expected a number of Hz after 'Sample Rate:'", line=2, column=2) from None
    boundary.check_rate(rate, path, "Sample Rate:", line=2)
    if names[0] != "Time":
        raise InputFormatError(path, f"expected 'Time' as the first column, found {names[0]!r}", line=3, column=1)
    sensors: dict[str, ApdmSensor] = {}
    for i, nm in enumerate(names[1:], start=1):
        parts = nm.split("/")
        if len(parts) != 3 and nm:
            raise InputFormatError(path, f"expected <Sensor>/<Quantity>/<Axis>, found {nm!r}", line=3, column=i + 1)
        if len(parts) == 3:
            _add(sensors, path, *parts, i, unit_row[i] if i < len(unit_row) else "")
    f = ApdmFile(path, "test-export", 5, len(names), _complete(path, 3, sensors), rate, first[1] if len(first) > 1
                 else "")
    if unit_row and unit_row[0] not in ("s", ""):
        raise InputFormatError(path, f"expected the Time unit 's', found {unit_row[0]!r}", line=4, column=1)
    return f


DIALECTS = {"Format=7": _format7, "Test Name:": _test_export}
"""First cell of the file -> the reader of that dialect's header."""


def parse_header(path: Path) -> ApdmFile:
    """Recognise the dialect and find every sensor's columns."""
    lines = csv_stream.read_head_lines(path, 4)
    if not lines:
        raise InputFormatError(path, "file is empty; expected an APDM CSV export", line=1)
    if (read := DIALECTS.get(_split(lines[0])[0])) is None:
        raise InputFormatError(path, "expected an APDM export: first line 'Test Name:,...' or 'Format=7,...'", line=1)
    return read(path, lines)


def _time_ns(f: ApdmFile, t: NDArray[np.float64], line_of: Callable[[int], int],
             offset_ns: int | None = None) -> NDArray[np.int64]:
    """The time column in int64 ns: µs (Format=7; rounded to whole µs first, exact below 2^53 µs) or s."""
    epoch = f.dialect == EPOCH_DIALECT
    return boundary.time_to_ns(np.rint(t) if epoch else t, 1000.0 if epoch else 1e9, f.path, line_of, 1, offset_ns)


def _factors(f: ApdmFile, s: ApdmSensor, magnitude: csv_stream.RobustMagnitude | None, extra: dict
             ) -> dict[str, float]:
    """Channel -> multiplier to gyrofree's units (the field's divided by its robust magnitude, recorded in
    ``extra``); an unknown unit is an input error naming the unit row."""
    out = {}
    for kind in (k for k in UNITS if k in s.columns):
        try:
            k = units.factor(kind, s.unit(kind))
        except KeyError:
            raise InputFormatError(f.path, f"sensor {s.label}: unknown {kind} unit {s.unit(kind)!r}", line=4) from None
        out[kind] = 1.0 if k is None else k
    if magnitude is None:
        return out
    try:
        raw = magnitude.value() * out["mag"]
    except ValueError:
        raise InputFormatError(f.path, f"sensor {s.label}: magnetometer has no finite, non-zero sample",
                               line=f.data_line) from None
    if units.factor("mag", s.unit("mag")) is None:
        extra["mag_normalisation"] = {"unit": s.units.get("mag"), "scale": 1.0}
        return out
    extra["mag_normalisation"] = {"unit": "uT", "robust_magnitude_uT": round(raw, 6), "method": "median |m| over "
                                  "the file" + ("" if magnitude.exact else " (log-binned, 1e-4 relative)")
                                  + "; mag = m_uT / magnitude"}
    return out | {"mag": out["mag"] / raw}


class ApdmConverter:
    name = NAME
    description = "APDM Opal CSV export ('Test Name:'/'Sample Rate:' header, or 'Format=7' with µs epoch time)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """The first lines of either dialect: ``Format=7,`` then ``Time,Accelerometer...``, or ``Test Name:,``,
        ``Sample Rate:,`` and ``Time,<Sensor>/Acceleration|Orientation/...``."""
        lines = head.decode("utf-8-sig", errors="replace").splitlines()[:4]
        if lines and lines[0].startswith("Format=7,") and len(lines) > 2:
            return lines[1].startswith("Time,") and "Accelerometer" in lines[1]
        return (len(lines) >= 3 and lines[0].startswith("Test Name:,") and lines[1].startswith("Sample Rate:,")
                and lines[2].startswith("Time,") and bool(re.search(r"/(Acceleration|Orientation)/", lines[2])))

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"apdm: one file per recording (it holds every sensor); got {len(paths)} files")
        f = parse_header(Path(paths[0]))
        epoch = f.dialect == EPOCH_DIALECT
        warnings: list[str] = []
        scan = csv_stream.first_pass(f.layout(), ("c0", csv_stream.FLOAT), {
            s.label: [f"c{i}" for i in s.columns["mag"]] for s in f.sensors if "mag" in s.columns}, 4096)
        if scan.first_time is None:
            raise InputFormatError(f.path, "expected data rows after the header, found none", line=f.data_line)
        value_columns = [f"c{i}" for s in f.sensors for idx in s.columns.values() for i in idx]
        types = dict.fromkeys(["c0", *value_columns], csv_stream.FLOAT)
        head = next(iter(csv_stream.stream_columns(f.layout(), types, 1024)))[1]
        observed = csv_stream.rate_from_steps(scan.steps, 1e6 if epoch else 1.0)
        if f.header_rate_hz and observed and abs(observed - f.header_rate_hz) > 0.01 * f.header_rate_hz:
            warnings.append(f"header says {f.header_rate_hz} Hz but the time column steps at {observed:.3f} Hz; "
                            "the time column is used")
        first_raw = int(_time_ns(f, np.array([float(scan.first_time)]), csv_stream.RowLines(f.layout(), 0))[0])
        start_ns, clock = boundary.start_time(
            options, (first_raw, "Time column (µs since the Unix epoch)") if epoch else None, EARLIEST_NS,
            "assumed 2000-01-01T00:00:00Z + Time column (s): the file has no absolute time; set start_ns to set it",
            warnings, "no absolute time in the file: the first sample is placed at 2000-01-01T00:00:00Z; set "
            "start_ns for the real time", f"{f.path.name}: start time")
        if clock == "--start":
            clock = "--start (the file's µs epoch time shifted to it)" if epoch else "--start + Time column (s)"

        found = {s.label: boundary.detect_heading(*(np.stack([head[f"c{i}"] for i in s.columns[k]], axis=1)
                                                   for k in ("quat", "mag")))
                 for s in f.sensors if "quat" in s.columns and "mag" in s.columns}
        detected = {label: d for label, d in found.items() if d is not None}
        det = {d[0] for d in detected.values()}
        frame, _ = boundary.choose_frame(options, det.pop() if len(det) == 1 else None, DOCUMENTED_FRAME,
                                         "documented")
        if len(det) > 1 and not options.global_frame:
            warnings.append(f"sensors disagree on the heading convention ({sorted(det)}); using the documented "
                            f"{DOCUMENTED_FRAME}")
        sensors: list[SensorInfo] = []
        columns: list[csv_stream.SensorColumns] = []
        for s in f.sensors:
            extra: dict = {"dropped_non_increasing_time_rows": 0, "columns_found": sorted(s.columns),
                           "ignored_quantities": s.other,
                           "units_in_file": {k: s.units.get(k, UNITS[k] + " (documented default)")
                                             for k in UNITS if k in s.columns}}
            factors = _factors(f, s, scan.magnitudes.get(s.label), extra)
            if (d := detected.get(s.label)) is not None:
                extra["heading_detected"] = {"frame": d[0], "deviation_deg": round(d[1], 3)}
            sensors.append(SensorInfo(
                name=boundary.sensor_name(s.label), device_id=s.device_id, product="APDM Opal",
                nominal_rate_hz=round(observed, 6) if observed else None, placement=s.label,
                channels=tuple(k for k in UNITS if k in s.columns),
                orientation_sources=("reference",) if "quat" in s.columns else (), extra=extra))
            columns.append(csv_stream.SensorColumns(sensors[-1].name, {k: [f"c{i}" for i in idx] for k, idx in
                                                                       s.columns.items()}, factors, quat_frame=frame))
        if len({s.name for s in sensors}) != len(sensors):
            raise InputFormatError(f.path, "two sensors have the same label after sanitising; rename them", line=1)
        per = boundary.seconds_per_block(observed, options.block_s, 128.0)
        blocks = csv_stream.column_blocks(f.layout(), {"c0": csv_stream.FLOAT}, lambda cols, lines, _: _time_ns(
            f, cols["c0"], lines, start_ns - first_raw), columns, per)
        return boundary.build(boundary.Facts(
            NAME, [f.path], sensors, blocks, {s.name: f.path for s in sensors}, int(start_ns), clock,
            {"header": None, "documented": "x = magnetic north, z up (NWU)",
             "detected": {k: v[0] for k, v in detected.items()} or None,
             "assumed": None if detected or options.global_frame else DOCUMENTED_FRAME,
             "override": boundary.frame_override(options), "used": frame}, warnings, session=f.test_name,
            extra={"dialect": f.dialect, "header_rate_hz": f.header_rate_hz,
                   "rate_from_time_column_hz": round(observed, 6) if observed else None}), options)


register(ApdmConverter())
