"""Xsens DOT app CSV exports (one file per sensor) -> one recording (format ``xsens-dot``).

A ``sep=,`` line and ``Key:,Value`` header lines (DeviceTag, SyncStatus, OutputRate, StartTime ``2021-08-20_
20:21:13_835 GMT+8``, ...), then ``PacketCounter, SampleTimeFine`` and the columns of the measurement mode
(``Quat_*``, ``Euler_*``, ``FreeAcc_*``, ``Acc_*``, ``Gyr_*`` in deg/s, ``Mag_*``).  The orientation is
sensor -> ENU with y = magnetic north (Xsens DOT user manual, XD0502P).  Time is ``StartTime +
SampleTimeFine`` (µs, 32-bit, unwrapped with wraps, reboots and late rows told apart); synced sensors share
one session offset.  Without raw acceleration the specific force is rebuilt as ``acc = R_GSᵀ (free_acc +
g·up)``.  Shared policy: :mod:`converters.boundary`; details: docs/formats.md.
"""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import chain, count
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from converters import boundary, csv_stream, units
from converters.csv_stream import FLOAT, INT, CsvLayout, SensorColumns, even_blocks, process_rows, stream_columns
from converters.registry import ConvertOptions, register
from toolkit import conventions as cv
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, Recording, SensorInfo

NAME = "xsens-dot"
TIME_BITS = 32
COUNTER_BITS = 32
MAX_HEADER_LINES = 40
LATE_US = 1_000_000
"""A SampleTimeFine step back by at most this (µs) is a late or swapped row, not a wrap or a reboot."""
LATE_PACKETS = 64
"""The same for PacketCounter, in packets."""
MAX_WRAP_GAP_US = 60_000_000
"""SampleTimeFine going back is a 32-bit wrap only when the way forward across 2³² µs is at most this (60 s): a
DOT records to its own flash, so longer gaps are not dropped packets, and a counter that restarted after a
reboot lands far beyond it (half the range, the generic rule, would take a reboot up to 35.8 min in for a wrap)."""
_START_RE = re.compile(
    r"(\d{4})-(\d{2})-(\d{2})[_ T](\d{2}):(\d{2}):(\d{2})(?:[_.](\d{1,6}))?"
    r"\s*(?:(?:GMT|UTC)\s*([+-]\d{1,2})(?::?(\d{2}))?)?")
_FILE_RE = re.compile(r"^(?P<prefix>.+?)_(?P<date>\d{8})_(?P<time>\d{6})(?:_(?P<ms>\d+))?$")
_GROUPS = {group: tuple(f"{prefix}_{axis}" for axis in axes) for group, prefix, axes in (
    ("quat", "Quat", "WXYZ"), ("euler", "Euler", "XYZ"), ("free_acc", "FreeAcc", "XYZ"), ("acc", "Acc", "XYZ"),
    ("gyr", "Gyr", "XYZ"), ("mag", "Mag", "XYZ"))}
"""Column groups of the measurement modes: Quat_W..Quat_Z (scalar first), Euler_X..Z (deg), FreeAcc_X..Z, ..."""
HEADER_FIELDS = {"device_tag": "DeviceTag", "app_version": "AppVersion", "sync_status": "SyncStatus",
                 "filter_profile": "FilterProfile", "measurement_mode": "Measurement Mode",
                 "start_time_header": "StartTime"}
"""Sensor metadata key -> the header line it is copied from."""
_UNIT_RE = re.compile(r"^\s*(?P<name>[^\s(\[]+)\s*(?:[(\[](?P<unit>[^)\]]*)[)\]])?\s*$")


def parse_start_time(text: str) -> int:
    """``2021-08-20_20:21:13_835 GMT+8`` -> ns since the epoch (UTC); ValueError if it does not match."""
    m = _START_RE.search(text)
    if not m:
        raise ValueError(f"expected a time like 2021-08-20_20:21:13_835 GMT+8, found {text!r}")
    y, mo, d, h, mi, s = (int(m.group(i)) for i in range(1, 7))
    us = int((m.group(7) or "0").ljust(6, "0"))
    sign = -1 if (m.group(8) or "+").startswith("-") else 1
    off = sign * dt.timedelta(hours=abs(int(m.group(8) or 0)), minutes=int(m.group(9) or 0))
    return cv.datetime_ns(dt.datetime(y, mo, d, h, mi, s, us, tzinfo=dt.timezone(off)))


@dataclass
class DotFile:
    """What the header of one DOT export says."""

    path: Path
    header: dict[str, str]
    names: list[str]
    """Column names without unit suffixes."""
    gyr_unit: str
    """``deg/s`` (the DOT manual's), or ``rad/s`` when the column line says so (``Gyr_X (rad/s)``)."""
    data_line: int
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    start_ns: int | None = None
    first_stf: int = 0
    first_row_zero: bool = False
    rate_hz: float | None = None


def parse_header(path: Path) -> DotFile:
    """Read the ``Key:,Value`` header and the column names of a DOT export."""
    lines = csv_stream.read_head_lines(path, MAX_HEADER_LINES)
    delimiter = ","
    header: dict[str, str] = {}
    start_ns: int | None = None
    for i, raw in enumerate(lines):
        ln = raw.strip()
        if ln.lower().startswith("sep="):
            delimiter = ln[4:5] or ","
            continue
        if ln.startswith("PacketCounter") or ("SampleTimeFine" in ln and delimiter in ln):
            cells = [(c.strip(), _UNIT_RE.match(c.strip())) for c in ln.split(delimiter)]
            names = [m.group("name") if m else c for c, m in cells]
            gyr = next((m.group("unit") for _, m in cells if m and m.group("name") == "Gyr_X" and m.group("unit")), "")
            gyr = "rad/s" if units.norm_unit(gyr) in ("rad/s", "rads") else "deg/s"
            if "SampleTimeFine" not in names:
                raise InputFormatError(path, "expected a SampleTimeFine column (µs timestamps)", line=i + 1)
            if delimiter != ",":
                raise InputFormatError(path, f"expected comma-separated rows (sep={delimiter} is not supported)",
                                       line=1)
            groups = {}
            for g, cols in _GROUPS.items():
                missing = [c for c in cols if c not in names]
                if 0 < len(missing) < len(cols):
                    raise InputFormatError(path, f"expected columns {', '.join(cols)}; missing {', '.join(missing)}",
                                           line=i + 1)
                if not missing:
                    groups[g] = cols
            rate = re.match(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*Hz", header.get("OutputRate", ""), re.I)
            return DotFile(path=path, header=header, names=names, gyr_unit=gyr, data_line=i + 2, groups=groups,
                           start_ns=start_ns, rate_hz=rate and boundary.check_rate(float(rate[1]), path, "OutputRate"))
        if ":" in ln and delimiter in ln:
            key, _, value = ln.partition(delimiter)
            key = key.strip().rstrip(":").strip()
            header[key] = value.strip()
            if key == "StartTime":
                try:
                    start_ns = parse_start_time(header[key])
                except ValueError as e:
                    raise InputFormatError(path, str(e), line=i + 1) from None
    raise InputFormatError(path, "expected an Xsens DOT export: a 'PacketCounter,SampleTimeFine,...' column line "
                           f"within the first {MAX_HEADER_LINES} lines", line=1)


def _layout(f: DotFile) -> CsvLayout:
    """The data rows (an all-zero first row skipped)."""
    return CsvLayout(path=f.path, data_line=f.data_line + f.first_row_zero, columns=f.names)


def _read_head(f: DotFile) -> tuple[str, float] | None:
    """One read of the first rows: the first SampleTimeFine, whether the first row is all zeros, and the
    heading convention the orientation and the field there show (None without both)."""
    types = {"SampleTimeFine": INT, **{c: FLOAT for cols in f.groups.values() for c in cols}}
    for _, cols in stream_columns(_layout(f), types, rows_per_block=600):
        f.first_row_zero = bool(len(cols["SampleTimeFine"]) > 1 and all(cols[c][0] == 0 for c in types))
        f.first_stf = int(cols["SampleTimeFine"][1 if f.first_row_zero else 0])
        if "mag" not in f.groups or not ("quat" in f.groups or "euler" in f.groups):
            return None
        return boundary.detect_heading(_orientation(f, cols), np.stack([cols[c] for c in f.groups["mag"]], axis=1))
    raise InputFormatError(f.path, "expected data rows after the column line, found none", line=f.data_line)


def _orientation(f: DotFile, cols: dict[str, NDArray]) -> NDArray[np.float64] | None:
    if "quat" in f.groups:
        q = np.stack([cols[c] for c in f.groups["quat"]], axis=1)
        return cv.quat_normalize(np.where(np.all(q == 0.0, axis=1)[:, None], np.nan, q))  # all-zero rows: none
    if "euler" in f.groups:  # roll, pitch, yaw (deg)
        return cv.matrix_to_quat(cv.euler_zyx_to_matrix(*np.radians([cols[c] for c in f.groups["euler"]])))
    return None


def _blocks(f: DotFile, sensor: SensorInfo, offset_ns: int, frame: str, per_block: int, warnings: list[str]
            ) -> Iterator[Block]:
    """One export's blocks of ``per_block`` samples (the last may be shorter, wherever rows were dropped)."""
    return even_blocks(_chunks(f, sensor, offset_ns, frame, per_block, warnings), per_block)


def _chunks(f: DotFile, sensor: SensorInfo, offset_ns: int, frame: str, per_block: int, warnings: list[str]
            ) -> Iterator[tuple[NDArray[np.int64], tuple]]:
    """One export's chunks ``(t_ns, (name, acc, gyr, mag, q))`` of the rows kept, ``offset_ns`` being the ns of
    SampleTimeFine 0 on its unwrapped axis.  Wraps, reboots,
    late and repeated rows are told apart; late and repeated rows are dropped (counted, warned about), never
    reordered.  When the export ends, its counts go into ``sensor.extra`` and its doubts into ``warnings``, each
    with its first row (line, value before -> there)."""
    up_src = cv.frame_matrix_to_enu(frame).T @ np.array([0.0, 0.0, 1.0])  # up, expressed in the export's frame
    period_us = max(1, int(round(1e6 / (f.rate_hz or 60.0))))
    time = cv.CounterUnwrapper(TIME_BITS, LATE_US, reboot_step=period_us, max_forward=MAX_WRAP_GAP_US)
    counter = cv.CounterUnwrapper(COUNTER_BITS, LATE_PACKETS)
    last_pc: int | None = None
    gaps = missing = dropped = kept = 0
    first: dict[str, dict[str, int]] = {}  # the first reboot / late / repeat: its line, the value before and there
    types = {"SampleTimeFine": INT, **{c: FLOAT for cols in f.groups.values() for c in cols}}
    if "PacketCounter" in f.names:
        types["PacketCounter"] = INT
    vectors = SensorColumns(sensor.name, {k: list(f.groups[k]) for k in ("acc", "gyr", "mag") if k in f.groups},
                            {"gyr": units.factor("gyr", f.gyr_unit)})
    for lines, cols in stream_columns(_layout(f), types, process_rows(per_block)):
        raw = cols["SampleTimeFine"]
        bad = np.flatnonzero((raw < 0) | (raw >= np.int64(1) << TIME_BITS))
        if bad.size:
            raise InputFormatError(f.path, f"SampleTimeFine {int(raw[bad[0]])} is not a 32-bit µs count",
                                   line=lines(bad[0]), column="SampleTimeFine")
        u, keep, _ = time(raw)
        before = time.before_first_row  # None before the first chunk: -1 is no SampleTimeFine
        prev = np.concatenate([[-1 if before is None else before], raw[:-1]])
        for what, rows in (("reboot", time.chunk_reboots), ("late", time.chunk_late),
                           ("repeat", np.flatnonzero(raw == prev))):
            if rows.size and what not in first:
                first[what] = {"line": lines(rows[0]), "a": int(prev[rows[0]]), "b": int(raw[rows[0]])}
        dropped += int(np.count_nonzero(~keep))
        kept += int(np.count_nonzero(keep))
        if "PacketCounter" in types:  # gaps between the kept rows' unwrapped counters
            pc = counter(cols["PacketCounter"])[0][keep]
            d = np.diff(pc, prepend=pc[:1] if last_pc is None else last_pc)
            gaps += int(np.count_nonzero(d > 1))
            missing += int(np.sum(d[d > 1] - 1))
            last_pc = int(pc[-1]) if pc.size else last_pc
        if not np.any(keep):
            continue
        sel = {c: v[keep] for c, v in cols.items()}
        q_src = _orientation(f, sel)
        name, acc, gyr, mag, _ = vectors.vectors(sel)
        if acc is None and "free_acc" in f.groups and q_src is not None:
            free = np.stack([sel[c] for c in f.groups["free_acc"]], axis=1)
            acc = np.einsum("nji,nj->ni", cv.quat_to_matrix(q_src), free + cv.GRAVITY * up_src)
        q = None if q_src is None else cv.frame_to_enu(q_src, frame)
        yield np.int64(offset_ns) + u[keep] * 1000, (name, acc, gyr, mag, q)
    boundary.check_time_order(f.path, sensor.name, dropped, kept)  # (a reversed file: its rows are all late)
    sensor.extra.update(packet_gaps=gaps, missing_packets=missing, dropped_non_increasing_time_rows=dropped,
                        sample_time_fine_wraps=time.wraps, sample_time_fine_reboots=time.reboots, late_rows=time.late,
                        repeated_rows=time.repeats)
    facts = [(time.reboots, "reboot", "SampleTimeFine jumps backwards {n} time(s) (first at line {line}: {a} -> {b}), "
              "which looks like a sensor reboot; the time in between is unknown, so the samples after it continue "
              f"one sample period ({time.reboot_step} µs) later (check the recording there)"),
             (time.late, "late", f"SampleTimeFine goes backwards {{n}} time(s) by at most {LATE_US / 1e6:g} s (first "
              "at line {line}: {a} -> {b}): late or swapped rows, dropped (never reordered)"),
             (time.repeats, "repeat", "{n} duplicated row(s) (SampleTimeFine {b} of the row before repeated, first at "
              "line {line}) dropped")]
    warnings.extend(f"{f.path.name}: " + text.format(n=n, **first[k]) for n, k, text in facts if n)


def _clock(files: list[DotFile], synced: bool, options: ConvertOptions, warnings: list[str]
           ) -> tuple[list[int], int, str]:
    """Each export's ns offset (``t = offset + SampleTimeFine · 1000``, SampleTimeFine on the axis the synced
    sensors share), the recording's start (ns) and the clock source: ``start_ns``, else the header StartTime
    (one session offset, their median, when the sensors are synced)."""
    mod = 1 << TIME_BITS  # each first SampleTimeFine on one unwrapped axis: synced sensors share the clock
    stf = [f.first_stf - mod * round((f.first_stf - files[0].first_stf) / mod) if synced else f.first_stf
           for f in files]
    if options.start_ns is not None:
        cv.check_log_time(options.start_ns, "start")
        clock = "--start + SampleTimeFine (µs)"
        offsets = [options.start_ns - (min(stf) if synced else s) * 1000 for s in stf]
    else:
        if missing := [f.path.name for f in files if f.start_ns is None]:
            raise InputFormatError(files[0].path if len(missing) == 1 else ", ".join(missing),
                                   "expected a 'StartTime:' header line for the absolute time; give start_ns instead")
        offsets = [f.start_ns - s * 1000 for f, s in zip(files, stf, strict=True)]
        clock = "header StartTime (GMT offset applied) + " + (
            "shared SampleTimeFine (µs), synced sensors" if synced else "SampleTimeFine (µs), per sensor")
        if synced:
            if (spread := (max(offsets) - min(offsets)) / 1e6) > 0:
                warnings.append(f"StartTime and SampleTimeFine disagree by up to {spread:.1f} ms across the "
                                "synced sensors; one session offset (their median) is used")
            offsets = [int(np.median(offsets))] * len(files)
    offsets = [off + (s - f.first_stf) * 1000 for off, s, f in zip(offsets, stf, files, strict=True)]
    return offsets, min(cv.check_log_time(off + f.first_stf * 1000, f"{f.path.name}: start time")
                        for f, off in zip(files, offsets, strict=True)), clock


def _sensor_info(f: DotFile, used: set[str], det: tuple[str, float] | None, warnings: list[str]) -> SensorInfo:
    """One export's sensor: its name and placement from the file name prefix (``LFemur_20210820_...``) or the
    DeviceTag (made unique), its channels and what its header says."""
    prefix = m.group("prefix") if (m := _FILE_RE.match(f.path.stem)) else ""
    tag = f.header.get("DeviceTag", "")
    placement = prefix if prefix and not re.fullmatch(r"[0-9A-Fa-f]{2}([-:][0-9A-Fa-f]{2}){5}", prefix) else ""
    base, by_tag = boundary.sensor_name(prefix or tag or f.path.stem, "dot"), boundary.sensor_name(tag, "")
    name = next(c for c in chain([base], [f"{base}_{by_tag}"] if by_tag else [], (f"{base}_{k}" for k in count(2)))
                if c not in used)
    used.add(name)
    has_q = "quat" in f.groups or "euler" in f.groups
    ch = [c for c, ok in (("acc", "acc" in f.groups or ("free_acc" in f.groups and has_q)),
                          ("gyr", "gyr" in f.groups), ("mag", "mag" in f.groups)) if ok]
    extra: dict = {
        "file": f.path.name,
        **{key: f.header.get(line, "") for key, line in HEADER_FIELDS.items()},
        "columns": f.names,
        "gyr_unit_in_file": f.gyr_unit if "gyr" in f.groups else "",
        "acc_source": ("Acc columns (sensor frame)" if "acc" in f.groups else
                       "rebuilt from FreeAcc and the orientation: acc = R_GS^T (free_acc + 9.81 up)"
                       if "acc" in ch else ""),
        "mag_unit_in_file": "a.u. (Xsens: ~1 = field at calibration; kept, scale 1)" if "mag" in ch else "",
    }
    if f.first_row_zero:
        extra["dropped_first_row"] = {"line": f.data_line, "reason": "all values zero"}
        warnings.append(f"{f.path.name}: first data row (line {f.data_line}) is all zeros; dropped")
    if det is not None:
        extra["heading_detected"] = {"frame": det[0], "deviation_deg": round(det[1], 3)}
    return SensorInfo(name=name, device_id=tag, product="Xsens DOT",
                      firmware=f.header.get("FirmwareVersion", ""), nominal_rate_hz=f.rate_hz, placement=placement,
                      channels=tuple(ch), orientation_sources=("reference",) if has_q else (), extra=extra)


class XsensDotConverter:
    name = NAME
    description = "Xsens DOT app CSV export (sep=, line, Key:,Value header, PacketCounter,SampleTimeFine,...)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """A ``PacketCounter,SampleTimeFine`` column line and a ``sep=`` or ``DeviceTag:`` line in the header."""
        lines = [ln.strip() for ln in head.decode("utf-8-sig", errors="replace").splitlines()[:MAX_HEADER_LINES]]
        has_cols = any(ln.startswith("PacketCounter") and "SampleTimeFine" in ln for ln in lines)
        has_hdr = (any(ln.lower().startswith("sep=") for ln in lines[:2])
                   or any(ln.startswith("DeviceTag:") for ln in lines))
        return has_cols and has_hdr

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        files = [parse_header(Path(p)) for p in paths]
        if not files:
            raise UserError("xsens-dot: no input files")
        detected = [_read_head(f) for f in files]
        warnings: list[str] = []
        synced = len(files) > 1 and all(f.header.get("SyncStatus", "").lower() == "synced" for f in files)
        offsets, start_ns, clock = _clock(files, synced, options, warnings)

        frame, _ = boundary.choose_frame(options, None, "ENU", "documented")
        used: set[str] = set()
        sensors = [_sensor_info(f, used, det, warnings) for f, det in zip(files, detected, strict=True)]
        det_frames = {d[0] for d in detected if d is not None}
        source_frame = {
            "header": None,
            "documented": "ENU, y = magnetic north (Xsens DOT user manual: local earth frame L)",
            "detected": sorted(det_frames)[0] if len(det_frames) == 1 else (sorted(det_frames) or None),
            "assumed": None if options.global_frame or det_frames else "ENU (no magnetometer to detect from)",
            "override": boundary.frame_override(options),
            "used": frame,
        }
        if det_frames and not options.global_frame and det_frames != {"ENU"}:
            warnings.append(f"heading detected from the magnetometer suggests {sorted(det_frames)}, not the "
                            "documented ENU; set global_frame to use it")
        per_block = boundary.seconds_per_block(max((f.rate_hz or 0.0) for f in files), options.block_s, 60.0)
        blocks = (b for f, s, off in zip(files, sensors, offsets, strict=True)
                  for b in _blocks(f, s, off, frame, per_block, warnings))
        return boundary.build(boundary.Facts(
            NAME, inputs=[f.path for f in files], sensors=sensors, blocks=blocks,
            files={s.name: f.path for s, f in zip(sensors, files, strict=True)}, warnings=warnings, start_ns=start_ns,
            clock_source=clock, source_frame=source_frame, session=files[0].header.get("StartTime", "").split(" ")[0],
            extra={"device_family": "Xsens DOT", "synced": synced, "gravity_for_free_acc_m_s2": cv.GRAVITY}), options)


register(XsensDotConverter())
