"""APDM Opal CSV exports (several sensors in one file) -> one recording (``--format apdm``).

Two dialects: the *test export* (``Test Name:``, ``Sample Rate:``, ``Time,<Sensor>/<Quantity>/<Axis>,...``
and a unit row; time in s from the start, no absolute time) and *Format=7* (three header lines as OpenSim's
APDMDataReader documents them; time in µs since the epoch).  Columns are found by name, never by position.
The rate comes from the time column; the orientation (scalar first, sensor -> NWU, *checked*) is mapped to
ENU after detecting the heading convention; the field is divided by its robust magnitude (a first
streaming pass).  Shared policy: :mod:`converters.boundary`; details: docs/formats.md.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from converters import units
from converters.boundary import (
    apply_placement,
    check_rate,
    choose_frame,
    finish,
    frame_override,
    recording_info,
    seconds_per_block,
    sensor_name,
    start_time,
    time_to_ns,
)
from converters.csv_stream import (
    FLOAT,
    CsvLayout,
    RobustMagnitude,
    cut_blocks,
    first_pass,
    process_rows,
    rate_from_steps,
    read_head_lines,
    stream_columns,
)
from converters.registry import ConvertOptions, register
from toolkit.conventions import (
    EARLIEST_NS,
    detect_heading_frame,
    frame_to_enu,
    quat_normalize,
)
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, Recording, SensorInfo

NAME = "apdm"
DOCUMENTED_FRAME = "NWU"
_QUANTITY = {
    "acceleration": "acc", "accelerometer": "acc",
    "angular velocity": "gyr", "gyroscope": "gyr",
    "magnetic field": "mag", "magnetometer": "mag",
    "orientation": "quat",
    "temperature": "temperature", "pressure": "pressure", "barometer": "pressure",
}
_AXES = {"acc": ("X", "Y", "Z"), "gyr": ("X", "Y", "Z"), "mag": ("X", "Y", "Z"), "quat": ("S", "X", "Y", "Z")}
_DEFAULT_UNITS = {"acc": "m/s^2", "gyr": "rad/s", "mag": "uT"}


@dataclass
class ApdmSensor:
    label: str
    device_id: str = ""
    columns: dict[str, list[int]] = field(default_factory=dict)
    """``acc``/``gyr``/``mag`` -> 3 column indices (x, y, z); ``quat`` -> 4 (w, x, y, z)."""
    units: dict[str, str] = field(default_factory=dict)
    other: list[str] = field(default_factory=list)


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


def _split(line: str) -> list[str]:
    return [c.strip() for c in line.split(",")]


def _axis_name(a: str) -> str:
    a = a.strip().upper()
    return {"SCALAR": "S", "W": "S"}.get(a, a)


def _add(sensors: dict[str, ApdmSensor], path: Path, line: int, label: str, qty: str, axis: str, col: int) -> None:
    kind = _QUANTITY.get(qty.strip().lower())
    s = sensors.setdefault(label, ApdmSensor(label=label))
    if kind in _AXES:
        ax = _axis_name(axis)
        axes = _AXES[kind]
        if ax not in axes:
            raise InputFormatError(path, f"expected axis {'/'.join(axes)} for {label}/{qty}, found {axis!r}",
                                   line=line, column=col + 1)
        cols = s.columns.setdefault(kind, [-1] * len(axes))
        cols[axes.index(ax)] = col
    else:
        s.other.append(f"{qty}/{axis}".strip("/"))


def _finish(path: Path, line: int, sensors: dict[str, ApdmSensor]) -> list[ApdmSensor]:
    out = []
    for s in sensors.values():
        for kind, cols in s.columns.items():
            if -1 in cols:
                miss = [a for a, c in zip(_AXES[kind], cols, strict=True) if c == -1]
                raise InputFormatError(path, f"sensor {s.label}: expected {kind} axes {'/'.join(_AXES[kind])}; "
                                       f"missing {'/'.join(miss)}", line=line)
        if s.columns:
            out.append(s)
    if not out:
        raise InputFormatError(path, "expected <Sensor>/Acceleration|Angular Velocity|Magnetic Field|Orientation "
                               "columns, found none", line=line)
    return out


def parse_header(path: Path) -> ApdmFile:
    """Recognise the dialect and find every sensor's columns."""
    lines = read_head_lines(path, 4)
    if not lines:
        raise InputFormatError(path, "file is empty; expected an APDM CSV export", line=1)
    first = _split(lines[0])
    if first[0] == "Format=7":
        if len(lines) < 3:
            raise InputFormatError(path, "expected three header lines after Format=7", line=len(lines))
        ids, qty, axes = first, _split(lines[1]), _split(lines[2])
        if qty[0] != "Time":
            raise InputFormatError(path, f"expected 'Time' as the first cell, found {qty[0]!r}", line=2, column=1)
        n = len(qty)
        starts = [i for i, q in enumerate(qty) if q.lower() == "accelerometer"] + [n]
        if len(starts) == 1:
            raise InputFormatError(path, "expected an 'Accelerometer' column group per sensor", line=2)
        sensors: dict[str, ApdmSensor] = {}
        for a, b in zip(starts, starts[1:], strict=False):
            toks = [ids[i] for i in range(a, min(b, len(ids))) if ids[i]]
            if not toks:
                raise InputFormatError(path, "expected a sensor label above each Accelerometer group", line=1,
                                       column=a + 1)
            label = toks[-1]
            current = ""
            for i in range(a, b):
                current = qty[i] or current
                _add(sensors, path, 3, label, current, axes[i] if i < len(axes) else "", i)
            sensors[label].device_id = toks[0] if len(toks) > 1 else ""
        return ApdmFile(path=path, dialect="format-7", data_line=4, ncols=n, sensors=_finish(path, 2, sensors))
    if first[0] == "Test Name:":
        if len(lines) < 4:
            raise InputFormatError(path, "expected Test Name:, Sample Rate:, column and unit lines", line=len(lines))
        rate_cells = _split(lines[1])
        if rate_cells[0] != "Sample Rate:":
            raise InputFormatError(path, f"expected 'Sample Rate:', found {rate_cells[0]!r}", line=2, column=1)
        try:
            rate = float(rate_cells[1])
        except (IndexError, ValueError):
            raise InputFormatError(path, "expected a number of Hz after 'Sample Rate:'", line=2, column=2) from None
        check_rate(rate, path, "Sample Rate:", line=2)
        names, unit_row = _split(lines[2]), _split(lines[3])
        if names[0] != "Time":
            raise InputFormatError(path, f"expected 'Time' as the first column, found {names[0]!r}", line=3, column=1)
        sensors = {}
        for i, nm in enumerate(names[1:], start=1):
            parts = nm.split("/")
            if len(parts) != 3:
                if nm:
                    raise InputFormatError(path, f"expected <Sensor>/<Quantity>/<Axis>, found {nm!r}", line=3,
                                           column=i + 1)
                continue
            _add(sensors, path, 3, parts[0], parts[1], parts[2], i)
            kind = _QUANTITY.get(parts[1].strip().lower())
            if kind in ("acc", "gyr", "mag") and i < len(unit_row) and unit_row[i]:
                sensors[parts[0]].units.setdefault(kind, unit_row[i])
        f = ApdmFile(path=path, dialect="test-export", data_line=5, ncols=len(names),
                     sensors=_finish(path, 3, sensors), header_rate_hz=rate, test_name=first[1] if len(first) > 1
                     else "")
        if unit_row and unit_row[0] not in ("s", ""):
            raise InputFormatError(path, f"expected the Time unit 's', found {unit_row[0]!r}", line=4, column=1)
        return f
    raise InputFormatError(path, "expected an APDM export: first line 'Test Name:,...' or 'Format=7,...'", line=1)


def _is_apdm_head(text: str) -> bool:
    lines = text.splitlines()[:4]
    if not lines:
        return False
    if lines[0].startswith("Format=7,") and len(lines) > 2:
        return lines[1].startswith("Time,") and "Accelerometer" in lines[1]
    return (len(lines) >= 3 and lines[0].startswith("Test Name:,") and lines[1].startswith("Sample Rate:,")
            and lines[2].startswith("Time,") and bool(re.search(r"/(Acceleration|Orientation)/", lines[2])))


def _layout(f: ApdmFile) -> CsvLayout:
    return CsvLayout(path=f.path, data_line=f.data_line, columns=[f"c{i}" for i in range(f.ncols)])


def _vec(cols: dict[str, NDArray], idx: list[int]) -> NDArray[np.float64]:
    return np.stack([cols[f"c{i}"] for i in idx], axis=1)


def _factors(f: ApdmFile, s: ApdmSensor) -> dict[str, float]:
    out = {}
    for kind, fn in (("acc", units.acc_factor), ("gyr", units.gyr_factor), ("mag", units.mag_factor)):
        if kind not in s.columns:
            continue
        unit = s.units.get(kind, _DEFAULT_UNITS[kind])
        try:
            k = fn(unit)
        except KeyError:
            raise InputFormatError(f.path, f"sensor {s.label}: unknown {kind} unit {unit!r}", line=4) from None
        out[kind] = 1.0 if k is None else k
    return out


def _time_ns(f: ApdmFile, t: NDArray[np.float64], line: int, offset_ns: int | None = None) -> NDArray[np.int64]:
    """The time column in int64 ns: µs (Format=7; rounded to whole µs first, exact below 2^53 µs) or s."""
    if f.dialect == "format-7":
        return time_to_ns(np.rint(t), 1000.0, f.path, line, 1, offset_ns)
    return time_to_ns(t, 1e9, f.path, line, 1, offset_ns)


def _sensor_info(f: ApdmFile, s: ApdmSensor, magnitude: RobustMagnitude | None, fac: dict[str, float],
                 scales: dict[str, float], det: tuple[str, float] | None, observed: float | None) -> SensorInfo:
    """One sensor of the file (its field scale into ``scales``)."""
    extra: dict = {"dropped_non_increasing_time_rows": 0, "columns_found": sorted(s.columns),
                   "ignored_quantities": s.other,
                   "units_in_file": {k: s.units.get(k, _DEFAULT_UNITS[k] + " (documented default)")
                                     for k in ("acc", "gyr", "mag") if k in s.columns}}
    if magnitude is not None:
        try:
            raw = magnitude.value() * fac["mag"]
        except ValueError:
            raise InputFormatError(f.path, f"sensor {s.label}: magnetometer has no finite, non-zero sample",
                                   line=f.data_line) from None
        if units.mag_factor(s.units.get("mag", "uT")) is None:
            scales[s.label] = 1.0
            extra["mag_normalisation"] = {"unit": s.units.get("mag"), "scale": 1.0}
        else:
            scales[s.label] = raw
            extra["mag_normalisation"] = {"unit": "uT", "robust_magnitude_uT": round(raw, 6),
                                          "method": "median |m| over the file" + ("" if magnitude.exact else
                                          " (log-binned, 1e-4 relative)") + "; mag = m_uT / magnitude"}
    if det is not None:
        extra["heading_detected"] = {"frame": det[0], "deviation_deg": round(det[1], 3)}
    return SensorInfo(
        name=sensor_name(s.label),
        device_id=s.device_id, product="APDM Opal", nominal_rate_hz=round(observed, 6) if observed else None,
        placement=s.label, channels=tuple(k for k in ("acc", "gyr", "mag") if k in s.columns),
        orientation_sources=("reference",) if "quat" in s.columns else (), extra=extra)


class ApdmConverter:
    name = NAME
    description = "APDM Opal CSV export ('Test Name:'/'Sample Rate:' header, or 'Format=7' with µs epoch time)"

    def sniff(self, path: Path, head: bytes) -> bool:
        return _is_apdm_head(head.decode("utf-8-sig", errors="replace"))

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"apdm: one file per recording (it holds every sensor); got {len(paths)} files")
        f = parse_header(Path(paths[0]))
        time_col = {"c0": FLOAT}
        value_cols = {f"c{i}": FLOAT for s in f.sensors for cols in s.columns.values() for i in cols}
        warnings: list[str] = []

        # Pass 1: robust field magnitude per sensor and the sample period from the time column.
        scan = first_pass(_layout(f), ("c0", FLOAT), {s.label: [f"c{i}" for i in s.columns["mag"]]
                                                      for s in f.sensors if "mag" in s.columns}, 4096)
        mags = scan.magnitudes
        if scan.first_time is None:
            raise InputFormatError(f.path, "expected data rows after the header, found none", line=f.data_line)
        first_t = float(scan.first_time)
        head_cols = next(iter(stream_columns(_layout(f), {**time_col, **value_cols}, 1024)))[1]
        observed = rate_from_steps(scan.steps, 1e6 if f.dialect == "format-7" else 1.0)
        if f.header_rate_hz and observed and abs(observed - f.header_rate_hz) > 0.01 * f.header_rate_hz:
            warnings.append(f"header says {f.header_rate_hz} Hz but the time column steps at {observed:.3f} Hz; "
                            "the time column is used")

        first_raw = int(_time_ns(f, np.array([first_t]), f.data_line)[0])
        epoch = f.dialect == "format-7"
        start_ns, clock = start_time(
            options, (first_raw, "Time column (µs since the Unix epoch)") if epoch else None, EARLIEST_NS,
            "assumed 2000-01-01T00:00:00Z + Time column (s): the file has no absolute time; pass --start to set it",
            warnings, "no absolute time in the file: the first sample is placed at 2000-01-01T00:00:00Z; pass "
            "--start ISO8601 for the real time", f"{f.path.name}: start time")
        if clock == "--start":
            clock = "--start (the file's µs epoch time shifted to it)" if epoch else "--start + Time column (s)"
        offset_ns = start_ns - first_raw

        # Heading convention from the first rows of every sensor with both orientation and field.
        detected: dict[str, tuple[str, float]] = {}
        for s in f.sensors:
            if "quat" in s.columns and "mag" in s.columns:
                try:
                    detected[s.label] = detect_heading_frame(_vec(head_cols, s.columns["quat"]),
                                                             _vec(head_cols, s.columns["mag"]))
                except ValueError:
                    pass
        det = {d[0] for d in detected.values()}
        frame, _ = choose_frame(options, det.pop() if len(det) == 1 else None, DOCUMENTED_FRAME, "documented")
        if len(det) > 1 and not options.global_frame:
            warnings.append(f"sensors disagree on the heading convention ({sorted(det)}); using the documented "
                            f"{DOCUMENTED_FRAME}")
        sensors: list[SensorInfo] = []
        scales: dict[str, float] = {}
        facs: dict[str, dict[str, float]] = {}
        for s in f.sensors:
            facs[s.label] = _factors(f, s)
            sensors.append(_sensor_info(f, s, mags.get(s.label), facs[s.label], scales, detected.get(s.label),
                                        observed))
        if len({s.name for s in sensors}) != len(sensors):
            raise InputFormatError(f.path, "two sensors have the same label after sanitising; rename them", line=1)
        apply_placement(sensors, [f.path], options, warnings)
        info = recording_info(
            NAME, [f.path], options, warnings, session=f.test_name, start_ns=int(start_ns), clock_source=clock,
            source_frame={"header": None, "documented": "x = magnetic north, z up (NWU)",
                          "detected": {k: v[0] for k, v in detected.items()} or None,
                          "assumed": None if detected or options.global_frame else DOCUMENTED_FRAME,
                          "override": frame_override(options), "used": frame},
            extra={"dialect": f.dialect, "header_rate_hz": f.header_rate_hz,
                   "rate_from_time_column_hz": round(observed, 6) if observed else None})
        per = seconds_per_block(observed, options.block_s, 128.0)
        return finish(info, sensors, self._blocks(f, sensors, facs, scales, frame, offset_ns, per),
                      {s.name: f.path for s in sensors})

    @staticmethod
    def _blocks(f: ApdmFile, sensors: list[SensorInfo], facs: dict, scales: dict, frame: str, offset_ns: int,
                per: int) -> Iterator[Block]:
        types = {"c0": FLOAT, **{f"c{i}": FLOAT for s in f.sensors for cols in s.columns.values() for i in cols}}
        for line, cols in stream_columns(_layout(f), types, process_rows(per)):
            t = _time_ns(f, cols["c0"], line, offset_ns)
            chunk = []
            for s, si in zip(f.sensors, sensors, strict=True):
                k = facs[s.label]
                acc = _vec(cols, s.columns["acc"]) * k["acc"] if "acc" in s.columns else None
                gyr = _vec(cols, s.columns["gyr"]) * k["gyr"] if "gyr" in s.columns else None
                mag = _vec(cols, s.columns["mag"]) * (k["mag"] / scales[s.label]) if "mag" in s.columns else None
                q = None
                if "quat" in s.columns:
                    q = frame_to_enu(quat_normalize(_vec(cols, s.columns["quat"])), frame)
                chunk.append((si.name, acc, gyr, mag, q))
            yield from cut_blocks(t, per, chunk)


register(ApdmConverter())
