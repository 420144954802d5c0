"""Xsens MT Manager text exports (``.txt``) -> :class:`~toolkit.model.Recording` (``--format xsens-mt``).

One file per sensor; the files of one trial (``MT_012005D6_031-000_<DeviceId>.txt``) become one recording
on a common time axis.  A first streaming pass reads the time columns (counters, gaps, rate, UTC) and the
first samples (heading convention); :attr:`Recording.blocks` then streams the samples in blocks of
``options.block_s`` seconds.  Relative time comes from ``SampleTimeFine`` (10 kHz ticks) when every file has
it, else ``PacketCounter`` at the update rate; dropped packets are gaps, late and repeated packets are
dropped and counted.  Orientations are re-expressed sensor -> ENU from the export frame the magnetometer
shows (MTw/Awinda default NWU).  Frame, clock, placement and sample policy: :mod:`converters.boundary`;
the details, with the quirks handled: docs/formats.md.
"""

from __future__ import annotations

import datetime as dt
import heapq
import os
import re
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from converters import boundary, registry
from converters import xsens_mt_header as hdr
from converters import xsens_mt_orientation as ori
from converters.xsens_mt_table import DEFAULT_CHUNK_BYTES, MtTableReader, TableChunk
from toolkit import conventions as cv
from toolkit.archive.topics import sanitize_name
from toolkit.conventions import CounterUnwrapper
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, Recording, SensorInfo

NAME = "xsens-mt"
COUNTER_BITS = 16
STF_BITS = 32
STF_TICK_NS = 100_000
"""SampleTimeFine counts 10 kHz ticks."""
FALLBACK_START_NS = cv.EARLIEST_NS
FALLBACK_CLOCK = "fallback-epoch-2000"
DEFAULT_FRAME = "NWU"
"""MTw/Awinda exports: global x = magnetic north (*checked* on the OpenSim files, whatever the header says)."""
HEADING_SAMPLES = 30_000
"""Samples (from the start of a file) the heading convention is detected from."""
HEADING_WARN_DEG = 30.0
_DEVICE_IN_NAME = re.compile(r"_([0-9A-Fa-f]{8})$")
UTC_VALID_BIT = 0x04
"""``UTC_Valid`` flag bit meaning 'valid UTC' (Xsens: 0x01 time of week, 0x02 week number, 0x04 UTC)."""


# -------------------------------------------------------------------------------------------------------
# streaming counter unwrapping (toolkit.conventions.CounterUnwrapper): the late windows of this format
# -------------------------------------------------------------------------------------------------------


LATE_PACKETS = 64
"""A PacketCounter step back by at most this many packets is a late (swapped) packet, not a wrap or reboot."""
LATE_TICKS = 10_000
"""The same for SampleTimeFine, in 10 kHz ticks (1 s)."""


def _signed_mod(d: int, bits: int) -> int:
    """``d`` modulo 2**bits, as the nearest signed value (files of one trial start close together)."""
    m = 1 << bits
    return ((d + m // 2) % m) - m // 2


def _steps(u: NDArray[np.int64], prev: int | None) -> NDArray[np.int64]:
    """Steps between consecutive values, including the one from ``prev`` (the previous chunk's last)."""
    return np.diff(u) if prev is None else np.diff(u, prepend=prev)


def _integral(path: Path, chunk: TableChunk, name: str, values: NDArray[np.float64], bits: int | None = None
              ) -> NDArray[np.int64]:
    """``values`` as int64: non-negative whole numbers, and below ``2**bits`` when ``bits`` is given."""
    bad = np.flatnonzero(~np.isfinite(values) | (values != np.round(values)) | (values < 0) | (values >= 2.0**53))
    if bad.size:
        v = values[bad[0]]
        what = "is empty" if not np.isfinite(v) else f"is {v!r}"
        raise InputFormatError(path, f"{name} {what}; expected a non-negative whole number", line=chunk.line(bad[0]),
                               column=name)
    out = values.astype(np.int64)
    if bits is not None and (big := np.flatnonzero(out >= 1 << bits)).size:
        raise InputFormatError(path, f"{name} {out[big[0]]} does not fit in {bits} bits", line=chunk.line(big[0]),
                               column=name)
    return out


# -------------------------------------------------------------------------------------------------------
# first pass: time columns
# -------------------------------------------------------------------------------------------------------


@dataclass
class FileScan:
    """What the first pass learnt about one export."""

    path: Path
    header: hdr.MtHeader
    name: str
    device_id: str
    rows: int = 0
    has_counter: bool = False
    has_stf: bool = False
    stf_complete: bool = True
    counter_first: int | None = None
    counter_last_unwrapped: int | None = None
    stf_first: int | None = None
    stf_last_unwrapped: int | None = None
    gaps: int = 0
    dropped_packets: int = 0
    repeated_packets: int = 0
    late_packets: int = 0
    wraps: int = 0
    reboots: int = 0
    first_event: dict[str, tuple[int, int | None, int]] = field(default_factory=dict)
    """First ``reboot`` / ``late`` packet: (file line, counter before, counter there)."""
    stf_ticks_per_packet: float | None = None
    utc: tuple[int, int, int] | None = None
    """(counter ticks since the file's first packet, SampleTimeFine ticks since the first, absolute ns)."""
    orientation: str | None = None
    channels: tuple[str, ...] = ()
    heading: dict[str, Any] = field(default_factory=dict)
    """Result of :func:`detect_heading`."""
    notes: dict[str, Any] = field(default_factory=dict)
    """Facts for the metadata found on the way (``rate_from``, ``device_id_note``)."""


def _utc_ns(cols: dict[str, NDArray[np.float64]]) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Valid-UTC mask and ns since the epoch of every row that has the ``UTC_*`` columns."""
    n = len(next(iter(cols.values())))
    if not all(c in cols for c in hdr.UTC_COLUMNS[:7]):
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    y, mo, d = cols["UTC_Year"], cols["UTC_Month"], cols["UTC_Day"]
    h, mi, s, nano = cols["UTC_Hour"], cols["UTC_Minute"], cols["UTC_Second"], cols["UTC_Nano"]
    ok = np.all(np.isfinite(np.stack([y, mo, d, h, mi, s, nano])), axis=0)
    ok &= (y >= 2000) & (y < 2262) & (mo >= 1) & (mo <= 12) & (d >= 1) & (d <= 31) & (h < 24) & (mi < 60) & (s < 61)
    ok &= (nano >= 0) & (nano < 1e9)
    if "UTC_Valid" in cols:
        v = cols["UTC_Valid"]
        ok &= np.isfinite(v) & ((np.nan_to_num(v).astype(np.int64) & UTC_VALID_BIT) != 0)
    t = np.zeros(n, dtype=np.int64)
    if np.any(ok):
        months = (y[ok].astype(np.int64) - 1970) * 12 + (mo[ok].astype(np.int64) - 1)
        days = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64) + d[ok].astype(np.int64) - 1
        sec = days * 86400 + h[ok].astype(np.int64) * 3600 + mi[ok].astype(np.int64) * 60 + s[ok].astype(np.int64)
        t[ok] = sec * cv.NS_PER_S + nano[ok].astype(np.int64)
    return ok, t


def scan_file(path: Path, chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> FileScan:
    """First pass over one export: header, counters, gaps, SampleTimeFine rate and the first valid UTC."""
    header = hdr.read_header(path)
    device = header.device_id
    m = _DEVICE_IN_NAME.search(path.stem)
    name_id = m.group(1).upper() if m else ""
    device = (device or name_id).upper()
    name = sanitize_name(device or path.stem)
    groups = header.groups()
    scan = FileScan(path=path, header=header, name=name, device_id=device,
                    has_counter=groups["counter"], has_stf=groups["sample_time_fine"],
                    orientation=ori.representation(header.columns),
                    channels=tuple(c for c in ("acc", "gyr", "mag") if groups[c]))
    scan.stf_complete = scan.has_stf
    if name_id and header.device_id and name_id != header.device_id.upper():
        scan.notes["device_id_note"] = f"file name says {name_id}, header says {header.device_id}"
    include = list(hdr.TIME_COLUMNS) + list(hdr.UTC_COLUMNS)
    cnt = CounterUnwrapper(COUNTER_BITS, LATE_PACKETS)
    stf = CounterUnwrapper(STF_BITS, LATE_TICKS)
    ratios: list[NDArray[np.float64]] = []
    n_ratios = 0
    for chunk in MtTableReader(header, include=include, chunk_bytes=chunk_bytes):
        scan.rows += chunk.n
        u = us = None
        if scan.has_counter:
            raw = _integral(path, chunk, "PacketCounter", chunk.columns["PacketCounter"], COUNTER_BITS)
            prev = cnt.last
            u, keep, step = cnt(raw)
            if scan.counter_first is None:
                scan.counter_first = int(raw[0])
            kept = step[keep]
            scan.gaps += int(np.count_nonzero(kept > 1))
            scan.dropped_packets += int(np.sum(kept[kept > 1] - 1))
            scan.counter_last_unwrapped = int(cnt.top)  # type: ignore[arg-type]
            for what, rows in (("reboot", cnt.chunk_reboots), ("late", cnt.chunk_late)):
                if rows.size and what not in scan.first_event:
                    i = int(rows[0])
                    before = int(raw[i - 1]) if i > 0 else cnt.before_first_row
                    scan.first_event[what] = (chunk.line(i), before, int(raw[i]))
        if scan.has_stf and scan.stf_complete:
            v = chunk.columns["SampleTimeFine"]
            if not np.all(np.isfinite(v)):
                scan.stf_complete = False
            else:
                raw_s = _integral(path, chunk, "SampleTimeFine", v, STF_BITS)
                prev_s = stf.last
                us, _, _ = stf(raw_s)
                if scan.stf_first is None:
                    scan.stf_first = int(raw_s[0])
                scan.stf_last_unwrapped = int(stf.top)  # type: ignore[arg-type]
                if n_ratios < 100_000:
                    ds = _steps(us, prev_s)
                    if u is not None:
                        dcu = _steps(u, prev)
                        ok = (dcu > 0) & (ds > 0)
                        r = ds[ok] / dcu[ok]
                    else:
                        r = ds[ds > 0].astype(np.float64)
                    ratios.append(r)
                    n_ratios += r.size
        if scan.utc is None and any(c in chunk.columns for c in hdr.UTC_COLUMNS):
            ok_utc, t = _utc_ns(chunk.columns)
            if np.any(ok_utc):
                i = int(np.flatnonzero(ok_utc)[0])
                ct = int(u[i] - scan.counter_first) if u is not None else 0
                st = int(us[i] - scan.stf_first) if us is not None and scan.stf_first is not None else 0
                scan.utc = (ct, st, int(t[i]))
    scan.wraps, scan.reboots = cnt.wraps, cnt.reboots
    scan.late_packets, scan.repeated_packets = cnt.late, cnt.repeats
    if scan.rows == 0:
        raise InputFormatError(path, "no data rows after the column header line", line=header.data_line - 1)
    all_ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    if all_ratios.size:  # one row (or no step forward) says nothing about the rate
        scan.stf_ticks_per_packet = float(np.median(all_ratios))
    if not scan.stf_complete:
        scan.stf_first = scan.stf_last_unwrapped = None
    return scan


# -------------------------------------------------------------------------------------------------------
# heading convention
# -------------------------------------------------------------------------------------------------------


def detect_heading(scan: FileScan, limit: int = HEADING_SAMPLES,
                   chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> dict[str, Any]:
    """Detect the export's global frame from its first ``limit`` samples with an orientation.

    The vertical: gravity's reaction (acc, rotated into the export frame) points along +z (ENU, NWU) or
    -z (NED).  The heading: the magnetic field rotated into the export frame points along +x (NWU, NED) or
    +y (ENU) (:func:`toolkit.conventions.detect_heading_frame`, with the vertical flipped for a z-down frame).

    Returns ``{"detected": "NWU"|"ENU"|"NED"|None, "up": "+z"|"-z"|None, "heading_deviation_deg": float,
    "samples": int, "reason": str}``.
    """
    if scan.orientation is None:
        return {"detected": None, "up": None, "reason": "no orientation columns"}
    vectors = [c for c in ("mag", "acc") if c in scan.channels]
    if not vectors:
        return {"detected": None, "up": None, "reason": "no magnetometer or accelerometer columns"}
    names = {"mag": hdr.MAG_COLUMNS, "acc": hdr.ACC_COLUMNS}
    include = ori.needed_columns(scan.orientation) + [c for v in vectors for c in names[v]]
    up_sum, up_n = 0.0, 0
    qs: list[NDArray[np.float64]] = []
    ms: list[NDArray[np.float64]] = []
    n = 0
    for chunk in MtTableReader(scan.header, include=include, chunk_bytes=chunk_bytes):
        q = ori.to_quaternion(chunk.columns, scan.orientation)
        vec = {v: np.stack([chunk.columns[c] for c in names[v]], axis=1) for v in vectors}
        ok = np.all(np.isfinite(q), axis=1)
        for v in vectors:
            ok &= np.all(np.isfinite(vec[v]), axis=1)
        if "acc" in vec:  # vertical component of gravity's reaction in the export frame: R[2, :] · a
            r = cv.quat_to_matrix(q[ok][: limit - n])
            up_sum += float(np.sum(np.einsum("nj,nj->n", r[:, 2, :], vec["acc"][ok][: limit - n])))
            up_n += r.shape[0]
        if "mag" in vec:
            qs.append(q[ok][: limit - n])
            ms.append(vec["mag"][ok][: limit - n])
        n += int(ok.sum())
        if n >= limit:
            break
    if n == 0:
        return {"detected": None, "up": None, "reason": "no sample with an orientation and a field"}
    up = None
    if up_n:
        up = "+z" if up_sum >= 0 else "-z"
    if "mag" not in vectors:
        return {"detected": None, "up": up, "samples": min(n, limit),
                "reason": "no magnetometer columns (vertical from the accelerometer only)"}
    q, m = np.concatenate(qs)[:limit], np.concatenate(ms)[:limit]
    if up == "-z":  # look at a z-down frame through its z-up mirror about x: (x, y, z) -> (x, -y, -z)
        q = cv.quat_mul(np.array([0.0, 1.0, 0.0, 0.0]), q)
    try:
        frame, dev = cv.detect_heading_frame(q, m)
    except ValueError:
        frame, dev = "", float("nan")
    if not np.isfinite(dev):
        return {"detected": None, "up": up, "samples": int(q.shape[0]),
                "reason": "the magnetic field has no horizontal direction to detect the heading from"}
    out = {"detected": frame, "up": up, "heading_deviation_deg": round(dev, 3), "samples": int(q.shape[0]),
           "reason": "magnetic field and gravity rotated into the export's global frame"}
    if up == "-z":
        if frame == "NWU":  # x north with z down: NED
            out["detected"] = "NED"
        else:
            out.update(detected=None, reason="z points down but magnetic north is not along x: not ENU/NWU/NED")
    return out


def choose_frame(scan: FileScan, options: registry.ConvertOptions) -> dict[str, Any]:
    """The export frame to map from, with what the header said, what was detected and how it was chosen
    (:func:`converters.boundary.choose_frame`; the default is NED when z points down, else NWU)."""
    out: dict[str, Any] = {"header": scan.header.coordinate_system, "detected": scan.heading.get("detected") or "",
                           "up": scan.heading.get("up") or "", "detection": scan.heading.get("reason", "")}
    if "heading_deviation_deg" in scan.heading:
        out["heading_deviation_deg"] = scan.heading["heading_deviation_deg"]
        out["detection_samples"] = scan.heading["samples"]
    default = (("NED", "z points down, so NED: x = magnetic north") if out["up"] == "-z"
               else (DEFAULT_FRAME, "MTw/Awinda default: x = magnetic north"))
    used, how = boundary.choose_frame(options, out["detected"], *default)
    out.update(used=used, how=how, assumed=how.startswith("assumed"))
    return out


# -------------------------------------------------------------------------------------------------------
# the common time axis
# -------------------------------------------------------------------------------------------------------


@dataclass
class TimeAxis:
    """Common time axis of the files of one trial: ``t = start_ns + round((u - first + offset) · tick_ns)``."""

    base: str
    """``SampleTimeFine``, ``PacketCounter`` or ``row`` (no counter at all)."""
    rate_hz: float | None
    tick_ns: float
    start_ns: int
    clock_source: str
    offsets: dict[str, int]
    """Ticks from the trial's first sample to each file's first sample."""

    def times(self, name: str, ticks_since_first: NDArray[np.int64]) -> NDArray[np.int64]:
        ticks = ticks_since_first + self.offsets[name]
        if self.base == "SampleTimeFine":
            return self.start_ns + ticks * STF_TICK_NS
        return self.start_ns + np.rint(ticks * self.tick_ns).astype(np.int64)


def _rate_of(scan: FileScan, options: registry.ConvertOptions, warnings: list[str]) -> float | None:
    rate = scan.header.update_rate_hz
    if rate is None and scan.stf_ticks_per_packet:
        rate = round(1e9 / (scan.stf_ticks_per_packet * STF_TICK_NS), 6)
        scan.notes["rate_from"] = "SampleTimeFine"
    elif rate is not None:
        scan.notes["rate_from"] = "header"
    if rate is None and options.rate_hz:
        rate = boundary.check_rate(float(options.rate_hz), scan.path, "rate")
        scan.notes["rate_from"] = "--rate"
    elif rate is not None and options.rate_hz and abs(rate - options.rate_hz) > 1e-6 * rate:
        warnings.append(f"{scan.path.name}: --rate {options.rate_hz:g} ignored; the export says {rate:g} Hz "
                        f"({scan.notes['rate_from']})")
    return rate


def _parse_header_start(text: str) -> int | None:
    if not text or text.strip().lower() in ("unknown", "n/a", ""):
        return None
    try:
        d = dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        return None
    ns = cv.datetime_ns(d if d.tzinfo else d.replace(tzinfo=dt.UTC))
    return ns if cv.EARLIEST_NS <= ns <= cv.LATEST_NS else None


def build_axis(scans: list[FileScan], options: registry.ConvertOptions, warnings: list[str]) -> TimeAxis:
    """Choose the time base, the rate and the absolute start of the files of one trial."""
    rates = {s.name: _rate_of(s, options, warnings) for s in scans}
    if all(s.has_stf and s.stf_complete for s in scans):
        base, bits = "SampleTimeFine", STF_BITS
        firsts = {s.name: int(s.stf_first) for s in scans}  # type: ignore[arg-type]
    elif all(s.has_counter for s in scans):
        base, bits = "PacketCounter", COUNTER_BITS
        firsts = {s.name: int(s.counter_first) for s in scans}  # type: ignore[arg-type]
    elif not any(s.has_counter or s.has_stf for s in scans):
        base, bits = "row", 0
        firsts = {s.name: 0 for s in scans}
        warnings.append("no PacketCounter or SampleTimeFine column: time is the row number at the update rate "
                        "and dropped packets cannot be seen")
    else:
        lacking = [s.path.name for s in scans if not s.has_counter]
        raise UserError(f"{', '.join(lacking)}: no PacketCounter column while the other files of the trial have "
                        "one; the files cannot be put on one time axis (convert them separately)")
    missing = [s.path.name for s in scans if rates[s.name] is None]
    if missing:
        raise UserError(f"{', '.join(missing)}: the export has no '// Update Rate' header line and not enough "
                        "SampleTimeFine values to derive the sample rate from; give it with --rate HZ")
    if base != "SampleTimeFine":  # SampleTimeFine times each sample itself; the counter needs one rate
        distinct = sorted({rates[s.name] for s in scans})
        if len(distinct) > 1:
            raise UserError("the files have different update rates (" + ", ".join(
                f"{s.path.name}: {rates[s.name]:g} Hz" for s in scans) + "); convert them separately")
    rate = rates[scans[0].name]
    tick_ns = STF_TICK_NS if base == "SampleTimeFine" else 1e9 / float(rate)  # type: ignore[arg-type]
    ref = firsts[scans[0].name]
    rel = {n: (_signed_mod(f - ref, bits) if bits else 0) for n, f in firsts.items()}
    low = min(rel.values())
    offsets = {n: r - low for n, r in rel.items()}
    axis = TimeAxis(base=base, rate_hz=rate, tick_ns=float(tick_ns), start_ns=0, clock_source="", offsets=offsets)

    utc = next(((s, s.utc) for s in scans if s.utc is not None), None)
    header_start = next(((s, t) for s in scans if (t := _parse_header_start(s.header.start_time_text))), None)
    found = None
    if utc is not None:
        s, (ct, st, abs_ns) = utc
        ticks = st if base == "SampleTimeFine" else ct
        found = abs_ns - int(axis.times(s.name, np.array([ticks], dtype=np.int64))[0]), "utc-columns"
    elif header_start is not None:
        found = header_start[1], "header"
    axis.start_ns, axis.clock_source = boundary.start_time(
        options, found, FALLBACK_START_NS, FALLBACK_CLOCK, warnings,
        "the export has no absolute time (Start Time: Unknown, no valid UTC columns) and no --start was given: "
        "time starts at the fallback 2000-01-01T00:00:00Z")
    return axis


# -------------------------------------------------------------------------------------------------------
# streaming the samples
# -------------------------------------------------------------------------------------------------------


@dataclass
class _Pending:
    """Rows parsed but not yet emitted (the last, unfinished block of the previous chunk)."""

    t: NDArray[np.int64]
    chans: dict[str, NDArray[np.float64]]
    q: NDArray[np.float64] | None

    def extend(self, other: _Pending) -> _Pending:
        if self.t.size == 0:
            return other
        return _Pending(np.concatenate([self.t, other.t]),
                        {k: np.concatenate([v, other.chans[k]]) for k, v in self.chans.items()},
                        None if self.q is None or other.q is None else np.concatenate([self.q, other.q]))

    def take(self, sl: slice) -> _Pending:
        return _Pending(self.t[sl], {k: v[sl] for k, v in self.chans.items()},
                        None if self.q is None else self.q[sl])


def stream_file(scan: FileScan, axis: TimeAxis, frame: str, order: int, block_s: float = 1.0,
                chunk_bytes: int = DEFAULT_CHUNK_BYTES) -> Iterator[tuple[int, int, Block]]:
    """Blocks of one export as ``(block index on the common axis, order, block)``, in time order.

    Block ``k`` holds the samples in ``[start + k·block_s, start + (k+1)·block_s)``, so blocks of different
    sensors line up.  Also yields an :class:`EventBlock` on track ``gaps`` for every run of dropped packets.
    Late and repeated packets are dropped.
    """
    block_ns = max(1, int(round(block_s * cv.NS_PER_S)))
    chan_cols = {c: cols for c, cols in (("acc", hdr.ACC_COLUMNS), ("gyr", hdr.GYR_COLUMNS),
                                         ("mag", hdr.MAG_COLUMNS)) if c in scan.channels}
    include = [c for cols in chan_cols.values() for c in cols]
    if scan.orientation:
        include += ori.needed_columns(scan.orientation)
    base_col = {"SampleTimeFine": "SampleTimeFine", "PacketCounter": "PacketCounter"}.get(axis.base)
    if base_col:
        include.append(base_col)
    if scan.has_counter and base_col != "PacketCounter":
        include.append("PacketCounter")
    to_enu = cv.matrix_to_quat(cv.frame_matrix_to_enu(frame))
    base = (CounterUnwrapper(STF_BITS, LATE_TICKS) if axis.base == "SampleTimeFine"
            else CounterUnwrapper(COUNTER_BITS, LATE_PACKETS))
    counter = base if axis.base == "PacketCounter" else CounterUnwrapper(COUNTER_BITS, LATE_PACKETS)
    last_counter_t: int | None = None
    first: int | None = None
    rows_seen = 0
    pending = _Pending(np.zeros(0, np.int64), {c: np.zeros((0, 3)) for c in chan_cols},
                       np.zeros((0, 4)) if scan.orientation else None)

    def emit(p: _Pending, final: bool) -> Generator[tuple[int, int, Block], None, _Pending]:
        """Yield the blocks of the complete windows of ``p`` (all of them when ``final``); return the rest."""
        if p.t.size == 0:
            return p
        w = (p.t - axis.start_ns) // block_ns
        edges = [0, *(np.flatnonzero(np.diff(w)) + 1).tolist(), p.t.size]
        last = len(edges) - 1 if final else len(edges) - 2
        for a, b in zip(edges[:last], edges[1:last + 1], strict=True):
            part = p.take(slice(a, b))
            k = int(w[a])
            if chan_cols:
                yield k, order, ImuBlock(scan.name, part.t, part.chans.get("acc"), part.chans.get("gyr"),
                                         part.chans.get("mag"))
            if part.q is not None:
                yield k, order, OrientationBlock(scan.name, "reference", part.t, part.q)
        return p.take(slice(edges[last], None))

    for chunk in MtTableReader(scan.header, include=include, chunk_bytes=chunk_bytes):
        cols = chunk.columns
        if base_col:
            u, keep, step = base(_integral(scan.path, chunk, base_col, cols[base_col]))
        else:
            u = rows_seen + np.arange(chunk.n, dtype=np.int64)
            keep = np.ones(chunk.n, dtype=bool)
        rows_seen += chunk.n
        if first is None:
            first = int(u[0])
        t = axis.times(scan.name, u - first)
        gap_events = None
        if scan.has_counter:
            if counter is base:
                ckeep, cstep = keep, step
            else:
                _, ckeep, cstep = counter(cols["PacketCounter"].astype(np.int64))
            kept_t, kept_step = t[ckeep], cstep[ckeep]
            prev_t = np.concatenate([[kept_t[0] if last_counter_t is None else last_counter_t], kept_t[:-1]])
            gi = np.flatnonzero(kept_step > 1)
            if gi.size:
                gap_events = EventBlock("gaps", prev_t[gi], kept_t[gi],
                                        [f"{int(n) - 1} packets dropped" for n in kept_step[gi]], sensor=scan.name)
            if kept_t.size:
                last_counter_t = int(kept_t[-1])
        chans = {c: np.stack([cols[n] for n in names], axis=1)[keep] for c, names in chan_cols.items()}
        q = None
        if scan.orientation:
            q = cv.quat_mul(to_enu, ori.to_quaternion(cols, scan.orientation)[keep])
        pending = pending.extend(_Pending(t[keep], chans, q))
        if gap_events is not None and pending.t.size:  # keyed by the first block to come: keys never decrease
            yield int((pending.t[0] - axis.start_ns) // block_ns), order, gap_events
        pending = yield from emit(pending, final=False)
    yield from emit(pending, final=True)


# -------------------------------------------------------------------------------------------------------
# the converter
# -------------------------------------------------------------------------------------------------------


def _session_name(paths: list[Path]) -> str:
    stems = {_DEVICE_IN_NAME.sub("", p.stem) for p in paths}
    if len(stems) == 1:
        return stems.pop()
    return os.path.commonprefix(sorted(stems)).rstrip("_-")


def _counter_warnings(scan: FileScan) -> list[str]:
    """Warnings about a PacketCounter that rebooted, went back (late packets) or repeated."""
    out = []
    name = scan.path.name
    if scan.reboots:
        line, before, after = scan.first_event["reboot"]
        out.append(f"{name}: PacketCounter jumps backwards {scan.reboots} time(s) (first at line {line}: "
                   f"{before} -> {after}), which looks like a sensor reboot; the time in between is unknown, so "
                   "the samples after it continue one packet later (check the recording there)")
    if scan.late_packets:
        line, before, after = scan.first_event["late"]
        out.append(f"{name}: PacketCounter goes backwards {scan.late_packets} time(s) by at most {LATE_PACKETS} "
                   f"packets (first at line {line}: {before} -> {after}): late or swapped packets, dropped "
                   "(never reordered)")
    if scan.repeated_packets:
        out.append(f"{name}: {scan.repeated_packets} duplicated packet(s) (the PacketCounter of the row before "
                   "repeated) dropped")
    return out


def _sensor_info(scan: FileScan, axis: TimeAxis, frame: dict[str, Any]) -> SensorInfo:
    h = scan.header
    extra = h.metadata()
    extra.update({
        "rows": scan.rows,
        "time_base": axis.base,
        "rate_from": scan.notes.get("rate_from", ""),
        "start_offset_s": round(axis.offsets[scan.name] * axis.tick_ns / 1e9, 9),
        "frame": frame,
        "orientation_columns": scan.orientation or "",
    })
    if scan.has_counter:
        extra.update({"packet_counter_first": scan.counter_first,
                      "packet_counter_last": (scan.counter_last_unwrapped or 0) % (1 << COUNTER_BITS),
                      "packet_counter_wraps": scan.wraps,
                      "packets_expected": (scan.counter_last_unwrapped or 0) - (scan.counter_first or 0) + 1,
                      "gaps": scan.gaps, "dropped_packets": scan.dropped_packets,
                      "repeated_packets": scan.repeated_packets, "late_packets": scan.late_packets,
                      "counter_reboots": scan.reboots})
    if scan.stf_ticks_per_packet:
        extra["sample_time_fine_ticks_per_packet"] = scan.stf_ticks_per_packet
    if "mag" in scan.channels:
        extra.update({"mag_unit": "a.u.", "mag_scale": 1.0})
    if "device_id_note" in scan.notes:
        extra["device_id_note"] = scan.notes["device_id_note"]
    return SensorInfo(name=scan.name, device_id=scan.device_id, product=h.product, firmware=h.firmware,
                      nominal_rate_hz=axis.rate_hz, channels=scan.channels,
                      orientation_sources=("reference",) if scan.orientation else (), extra=extra)


def _summary(values: dict[str, Any]) -> Any:
    distinct = {repr(v) for v in values.values()}
    return next(iter(values.values())) if len(distinct) == 1 else "mixed"


class XsensMtConverter:
    """Converter for Xsens MT Manager text exports (one sensor per file)."""

    name = NAME
    description = "Xsens MT Manager text export (.txt, tab/comma/semicolon/space separated)"

    def __init__(self, chunk_bytes: int = DEFAULT_CHUNK_BYTES):
        self.chunk_bytes = chunk_bytes

    def sniff(self, path: Path, head: bytes) -> bool:
        """True for an MT Manager export: ``//`` header lines and/or its column line (by content)."""
        return hdr.sniff(head)

    def convert(self, paths: list[Path], options: registry.ConvertOptions) -> Recording:
        """Convert the exports of one trial (one sensor per file) into a streaming Recording."""
        paths = [Path(p) for p in paths]
        if not paths:
            raise UserError("no input files")
        warnings: list[str] = []
        scans = [scan_file(p, self.chunk_bytes) for p in paths]
        seen: dict[str, Path] = {}
        for s in scans:
            if s.name in seen:
                raise UserError(f"{s.path.name} and {seen[s.name].name} are the same sensor ({s.name}); "
                                "convert files of one trial, one file per sensor")
            seen[s.name] = s.path
            if not s.device_id:
                warnings.append(f"{s.path.name}: no DeviceId in the header or the file name; sensor named {s.name}")
            if "device_id_note" in s.notes:
                warnings.append(f"{s.path.name}: {s.notes['device_id_note']}; the header's id is used")
            warnings.extend(_counter_warnings(s))
        axis = build_axis(scans, options, warnings)
        frames = {}
        for s in scans:
            s.heading.update(detect_heading(s, chunk_bytes=self.chunk_bytes))
            frames[s.name] = choose_frame(s, options)
            f = frames[s.name]
            if f.get("heading_deviation_deg", 0.0) > HEADING_WARN_DEG and f["how"] == "detected":
                warnings.append(f"{s.path.name}: magnetic north is {f['heading_deviation_deg']:.0f} deg off the "
                                f"detected {f['detected']} axis; the heading convention is uncertain")
        sensors = [_sensor_info(s, axis, frames[s.name]) for s in scans]
        boundary.apply_placement(sensors, paths, options, warnings)
        keys = ("header", "detected", "used", "how")
        source_frame = {k: _summary({n: f[k] for n, f in frames.items()}) for k in keys}
        source_frame.update(assumed=any(f["assumed"] for f in frames.values()),
                            sensors={n: {k: f[k] for k in keys} for n, f in frames.items()})
        info = boundary.recording_info(
            NAME, paths, options, warnings, session=sanitize_name(_session_name(paths)), start_ns=axis.start_ns,
            clock_source=axis.clock_source, source_frame=source_frame,
            extra={"time_base": axis.base, "source_units": {"acc": "m/s^2", "gyr": "rad/s", "mag": "a.u."},
                   "mag_scale": 1.0})
        # --attach-source is done by `gyrofree convert` itself (streaming the files), not by holding them here.
        return boundary.finish(info, sensors, self._blocks(scans, axis, frames, options.block_s),
                               {s.name: s.path for s in scans})

    def _blocks(self, scans: list[FileScan], axis: TimeAxis, frames: dict[str, dict[str, Any]],
                block_s: float) -> Iterator[Block]:
        streams = [stream_file(s, axis, frames[s.name]["used"], i, block_s, self.chunk_bytes)
                   for i, s in enumerate(scans)]
        for _, _, block in heapq.merge(*streams, key=lambda item: (item[0], item[1])):
            yield block


CONVERTER = registry.register(XsensMtConverter())
