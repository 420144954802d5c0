"""Xsens MT Manager text exports (``.txt``) -> :class:`~toolkit.model.Recording` (format ``xsens-mt``).

One file per sensor; the files of one trial (``MT_012005D6_031-000_<DeviceId>.txt``) become one recording on a
common time axis.  Each file is parsed once: its first rows (:meth:`Export.read_ahead`) decide the time base,
rate, clock and heading convention and are streamed first, then the rest follows in blocks of
``options.block_s`` seconds while counts, gaps and the sha256 are filled in; a later row contradicting a
decision is refused with its line.  Time comes from ``SampleTimeFine`` (10 kHz ticks) when every file has it,
else ``PacketCounter`` at the update rate; dropped packets are gaps, late and repeated packets are dropped and
counted.  Orientations are re-expressed sensor -> ENU from the export frame the magnetometer shows (MTw/Awinda
default NWU).  Policy: :mod:`converters.boundary`; the quirks handled: docs/formats.md.
"""

from __future__ import annotations

import datetime as dt
import heapq
import os
import re
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from converters import boundary, registry
from converters import xsens_mt_header as hdr
from converters.xsens_mt_table import DEFAULT_CHUNK_BYTES, MtTableReader, TableChunk
from toolkit import conventions as cv
from toolkit.archive.topics import sanitize_name
from toolkit.conventions_kernel import cells_to_quat_rows, quat_mul_left_rows
from toolkit.errors import InputFormatError, ParameterError, UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, Recording, SensorInfo, SourceFile

NAME = "xsens-mt"
STF_TICK_NS = 100_000
"""SampleTimeFine counts 10 kHz ticks."""
FALLBACK_CLOCK = "fallback-epoch-2000"
DEFAULT_FRAME = "NWU"
"""MTw/Awinda exports: global x = magnetic north (*checked* on the OpenSim files, whatever the header says)."""
HEADING_SAMPLES = 30_000
"""Samples (from the start of a file) the heading convention is detected from."""
WINDOW_ROWS = HEADING_SAMPLES
"""Rows (at least) read before the first block is streamed."""
RATIO_SAMPLES = 100_000
"""SampleTimeFine steps (the first of the file, however it is chunked) the ticks per packet are the median of."""
HEADING_WARN_DEG = 30.0
_DEVICE_IN_NAME = re.compile(r"_([0-9A-Fa-f]{8})$")
UTC_RANGES = {"Year": (2000, 2262), "Month": (1, 13), "Day": (1, 32), "Hour": (0, 24), "Minute": (0, 60),
              "Second": (0, 61), "Nano": (0, 1e9)}
"""Plausible values ``[low, high)`` of the ``UTC_*`` columns a valid time is read from."""
UTC_VALID_BIT = 0x04
"""``UTC_Valid`` flag bit meaning 'valid UTC' (Xsens: 0x01 time of week, 0x02 week number, 0x04 UTC)."""
LATE_PACKETS = 64
"""A PacketCounter step back by at most this many packets is a late (swapped) packet, not a wrap or reboot."""
COUNTERS = {"PacketCounter": (16, LATE_PACKETS), "SampleTimeFine": (32, 10_000)}
"""Bits and late window of the two counters (SampleTimeFine: 1 s of 10 kHz ticks), in the order they are read."""
ORIENTATIONS = ("quat", "mat", "euler")
"""The orientation column groups, in order of preference (the three agree, *checked* on the OpenSim files)."""


def _integral(path: Path, chunk: TableChunk, name: str, bits: int) -> NDArray[np.int64]:
    """Column ``name`` as int64: whole numbers from 0 to ``2**bits - 1``."""
    values = chunk.columns[name]
    bad = np.flatnonzero(~((values >= 0) & (values < 2.0**bits) & (values == np.round(values))))
    if bad.size:
        what = "is empty" if np.isnan(v := values[bad[0]]) else f"is {float(v)!r}"
        raise InputFormatError(path, f"{name} {what}; expected a whole number from 0 to {(1 << bits) - 1}",
                               line=chunk.line(bad[0]), column=name)
    return values.astype(np.int64)


def _first_utc(cols: dict[str, NDArray[np.float64]]) -> tuple[int, int] | None:
    """Row and ns since the epoch of the first row whose ``UTC_*`` columns hold a valid time, None without one."""
    ok = np.logical_and.reduce([(low <= cols[f"UTC_{k}"]) & (cols[f"UTC_{k}"] < high)
                                for k, (low, high) in UTC_RANGES.items()])
    if (v := cols.get("UTC_Valid")) is not None:
        ok &= np.isfinite(v) & ((np.nan_to_num(v).astype(np.int64) & UTC_VALID_BIT) != 0)
    if not ok.any():
        return None
    i = int(np.argmax(ok))
    y, mo, d, h, mi, s, nano = (int(cols[f"UTC_{k}"][i]) for k in UTC_RANGES)
    return i, cv.datetime_ns(dt.datetime(y, mo, 1, h, mi, tzinfo=dt.UTC)) + ((d - 1) * 86400 + s) * cv.NS_PER_S + nano


def to_quaternion(columns: dict[str, NDArray[np.float64]], kind: str, to_enu: NDArray[np.float64] | None = None
                  ) -> NDArray[np.float64]:
    """(n, 4) unit quaternions (w, x, y, z), sensor -> the export's global frame, from the ``kind`` columns; with
    ``to_enu`` (the quaternion export frame -> ENU, (4,)) sensor -> ENU, ``to_enu ⊗ q`` (the bits of
    :func:`toolkit.conventions.frame_to_enu`).

    ``quat``: (w, x, y, z); ``mat``: ``Mat[i][j]`` is row i, column j of ``R_GS`` (the names, not the positions,
    say which); ``euler``: Roll Pitch Yaw in degrees, ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.  Rows with a NaN
    stay NaN; a matrix whose determinant is not 1 (within 0.05: not a rotation, e.g. all zeros) gives NaN.
    """
    left = np.empty(0) if to_enu is None or kind != "mat" else to_enu  # mat: in the same compiled pass
    v = None if kind == "mat" else np.stack([columns[c] for c in hdr.KNOWN_GROUPS[kind]], axis=1)
    if kind == "quat":
        with np.errstate(invalid="ignore", divide="ignore"):  # NaN and all-zero rows become NaN
            q = cv.quat_normalize(v)
    else:
        r = None if v is None else cv.euler_zyx_to_matrix(*np.radians(v).T)
        cells = tuple(columns[f"Mat[{i + 1}][{j + 1}]"] if r is None else r[:, i, j]
                      for j in range(3) for i in range(3))
        cells_to_quat_rows(cells, q := np.empty((cells[0].size, 4)), left)  # with the determinant check
    if to_enu is not None and not left.size:
        quat_mul_left_rows(to_enu, q, q)
    return q


class Rows(NamedTuple):
    """What streaming needs of one parsed chunk: its field vectors ``(n, 3)``, each counter unwrapped
    (:class:`~toolkit.conventions.CounterUnwrapper`'s ``(unwrapped, rows to keep, step from the last kept
    row)``) and the orientation (export frame) as quaternions."""

    vectors: dict[str, NDArray[np.float64]]
    ticks: dict[str, tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]]
    """The counters, and ``row`` (the row number in the file, every row kept)."""
    q: NDArray[np.float64] | None
    enu: bool = False
    """Whether ``q`` is sensor -> ENU already (else sensor -> the export frame)."""
    stf_reboots: NDArray[np.int64] | None = None
    """Rows where SampleTimeFine restarted (a reboot: unwrapped one tick after the row before)."""


class Export:
    """One export being read: its header, the facts its rows showed so far, and the rows read ahead."""

    def __init__(self, path: Path, chunk_bytes: int):
        self.path = path
        self.header = h = hdr.read_header(path)
        said, m = h.text("DeviceId"), _DEVICE_IN_NAME.search(path.stem)
        name_id = m.group(1).upper() if m else ""
        self.device_id = (said or name_id).upper()
        self.name = sanitize_name(self.device_id or path.stem)
        self.id_note = (f"file name says {name_id}, header says {said}" if name_id and said and name_id != said.upper()
                        else "")
        self.columns = set(h.columns)
        self.orientation = next((k for k in ORIENTATIONS if set(hdr.KNOWN_GROUPS[k]) <= self.columns), None)
        self.channels = tuple(c for c in ("acc", "gyr", "mag") if set(hdr.KNOWN_GROUPS[c]) <= self.columns)
        self.vectors = [c for c in ("mag", "acc") if c in self.channels and self.orientation]
        """Field vectors the heading is detected from (with an orientation)."""
        include = [*COUNTERS, *(c for g in ("utc", self.orientation, *self.channels) if g for c in hdr.KNOWN_GROUPS[g])]
        self.reader = MtTableReader(h, include=include, chunk_bytes=chunk_bytes)
        self.chunks = iter(self.reader)
        self.source = SourceFile(name=path.name, sha256="", size=0)
        """Filled in when the file has been read to its end."""
        self.clocks = {c: cv.CounterUnwrapper(*COUNTERS[c]) for c in COUNTERS if c in self.columns}
        """The counters present (SampleTimeFine only while every row so far has it)."""
        self.first: dict[str, int] = {}
        self.rows = self.gaps = self.dropped_packets = self.n_ratios = self.samples = self.dropped_rows = 0
        self.first_event: dict[str, str] = {}
        """Where the first ``reboot`` / ``late`` packet is: ``first at line L: counter before -> counter there``."""
        self.ratios: list[NDArray[np.float64]] = []
        self.utc: tuple[dict[str, int], int] | None = None
        """First valid UTC row: (ticks of each counter since the file's first row, absolute ns)."""
        self.base: str | None = None
        """The time axis once it is chosen: from then on a row contradicting it is refused."""
        self.watch_utc = all(f"UTC_{k}" in self.columns for k in UTC_RANGES)
        """Whether the UTC columns are looked at for the first valid time (not once the clock is settled)."""
        self.rate_from = ""
        self.ahead: deque[Rows] = deque()
        self.heading: list[dict[str, NDArray[np.float64]]] = []
        self.to_enu: NDArray[np.float64] | None = None
        """The quaternion export frame -> ENU once the frame is chosen: later chunks' orientations are converted
        straight to ENU."""
        """``q`` and the field vectors of the samples the heading is detected from (all finite), per chunk."""
        self.read_ahead()

    def read_ahead(self) -> None:
        """Parse and keep the rows the decisions are made from (see the module docstring), or the whole file."""
        for chunk in self.chunks:
            rows = self.observe(chunk)  # held: the field vectors copied out of the chunk's table, which can go
            rows = rows._replace(vectors={k: np.ascontiguousarray(v) for k, v in rows.vectors.items()})
            self.ahead.append(rows)
            if self.vectors and self.samples < HEADING_SAMPLES:
                found = np.hstack([rows.q, *(rows.vectors[v] for v in self.vectors)])  # type: ignore[list-item]
                i = np.flatnonzero(np.all(np.isfinite(found), axis=1))[: HEADING_SAMPLES - self.samples]
                self.heading.append({"q": rows.q[i], **{v: rows.vectors[v][i] for v in self.vectors}})  # type: ignore[index]
                self.samples += i.size
            if (self.rows >= WINDOW_ROWS and (self.samples >= HEADING_SAMPLES or not self.vectors)
                    and (self.n_ratios >= RATIO_SAMPLES or "SampleTimeFine" not in self.clocks)):
                break
        if self.rows == 0:
            raise InputFormatError(self.path, "no data rows after the column header line",
                                   line=self.header.data_line - 1)

    def observe(self, chunk: TableChunk) -> Rows:
        """Unwrap the counters of one chunk and update the counts, the rate evidence and the first UTC time."""
        self.rows += chunk.n
        cols, ticks, prev = chunk.columns, {}, {}
        for name, un in list(self.clocks.items()):
            if name == "SampleTimeFine" and not np.all(np.isfinite(cols[name])):  # MT Manager leaves it empty
                if self.base == name:
                    raise InputFormatError(self.path, f"{name} is empty; expected it in every row like the first rows, "
                                           "which the time axis was taken from", column=name,
                                           line=chunk.line(int(np.argmin(np.isfinite(cols[name])))))
                del self.clocks[name]
                continue
            prev[name] = un.last
            ticks[name] = un(_integral(self.path, chunk, name, un.bits))
            self.first.setdefault(name, int(ticks[name][0][0]))
        if (c := ticks.get("PacketCounter")) is not None:
            kept = c[2][c[1]]
            self.gaps += int(np.count_nonzero(kept > 1))
            self.dropped_packets += int(np.sum(kept[kept > 1] - 1))
            un = self.clocks["PacketCounter"]
            for what, rows in (("reboot", un.chunk_reboots), ("late", un.chunk_late)):
                if rows.size and what not in self.first_event:
                    i, pc = int(rows[0]), cols["PacketCounter"]
                    before = int(pc[i - 1]) if i > 0 else un.before_first_row
                    self.first_event[what] = f"first at line {chunk.line(i)}: {before} -> {int(pc[i])}"
        if (s := ticks.get("SampleTimeFine")) is not None and self.n_ratios < RATIO_SAMPLES:
            steps = {k: np.diff(u, prepend=u[0] if prev[k] is None else prev[k]) for k, (u, _, _) in ticks.items()}
            ds, dcu = steps["SampleTimeFine"], steps.get("PacketCounter", np.ones(s[0].size, np.int64))
            ok = (dcu > 0) & (ds > 0)
            self.ratios.append(ds[ok] / dcu[ok])
            self.n_ratios += int(np.count_nonzero(ok))
        row = self.rows - chunk.n + np.arange(chunk.n, dtype=np.int64)
        ticks["row"] = (row, np.ones(chunk.n, bool), np.ones(chunk.n, np.int64))
        if self.utc is None and self.watch_utc and (found := _first_utc(cols)):
            i, abs_ns = found
            if self.base is not None:
                raise InputFormatError(self.path, "the first valid UTC time comes after the rows the recording's "
                                       "clock was taken from; expected it in the first rows (or give start_ns)",
                                       line=chunk.line(i), column="UTC_Valid")
            # (the row number too: without counters the time axis is the row's)
            self.utc = ({k: int(u[i]) - self.first.get(k, 0) for k, (u, _, _) in ticks.items()}, abs_ns)
        q = to_quaternion(cols, self.orientation, self.to_enu) if self.orientation else None
        vectors = {v: chunk.stacked(hdr.KNOWN_GROUPS[v]) for v in self.channels}  # (views of the parse)
        stf = self.clocks["SampleTimeFine"].chunk_reboots.copy() if "SampleTimeFine" in ticks else None
        return Rows(vectors, ticks, q, self.to_enu is not None, stf)

    @property
    def stf_ticks_per_packet(self) -> float | None:
        """SampleTimeFine ticks per packet: the median of the first :data:`RATIO_SAMPLES` steps (None without one)."""
        if not self.n_ratios:
            return None  # (not from one row)
        return float(np.median(np.concatenate(self.ratios)[:RATIO_SAMPLES]))  # the first steps, however chunked

    def frame(self, options: registry.ConvertOptions, warnings: list[str]) -> dict[str, Any]:
        """The export frame to map from: what the header says, what the first rows show and how it was chosen
        (:func:`converters.boundary.choose_frame`; the default is NED when z points down, else NWU); a warning
        when magnetic north is more than :data:`HEADING_WARN_DEG` off the detected axis.

        From the first :data:`HEADING_SAMPLES` samples with an orientation and the field: gravity's reaction (acc
        rotated into the export frame) points along +z (ENU, NWU) or -z (NED); the magnetic field rotated into
        the export frame points along +x (NWU, NED) or +y (ENU) (:func:`toolkit.conventions.detect_heading_frame`,
        with the vertical flipped for a z-down frame).
        """
        h = {k: np.concatenate([d[k] for d in self.heading]) for k in ("q", *self.vectors)} if self.samples else {}
        # vertical component of gravity's reaction in the export frame: R[2, :] · a
        up = "" if "acc" not in h else "+z" if np.sum(np.einsum(
            "nj,nj->n", cv.quat_to_matrix(h["q"])[:, 2, :], h["acc"])) >= 0 else "-z"
        found, dev = "", None
        lacking = ((self.orientation is None, "no orientation columns"),
                   (not self.vectors, "no magnetometer or accelerometer columns"),
                   (not self.samples, "no sample with an orientation and a field"),
                   ("mag" not in self.vectors, "no magnetometer columns (vertical from the accelerometer only)"))
        reason = next((why for lacks, why in lacking if lacks), "")
        if not reason:
            # look at a z-down frame through its z-up mirror about x: (x, y, z) -> (x, -y, -z)
            q = cv.quat_mul(np.array([0.0, 1.0, 0.0, 0.0]), h["q"]) if up == "-z" else h["q"]
            try:
                found, dev = cv.detect_heading_frame(q, h["mag"])
            except ValueError as e:  # the field has no horizontal direction (the samples are all finite)
                reason = str(e)
        detected = ("NED" if found == "NWU" else "") if up == "-z" else found  # x north with z down is NED
        if found:  # (no reason yet: the detection ran)
            reason = ("magnetic field and gravity rotated into the export's global frame" if detected else
                      "z points down but magnetic north is not along x: not ENU/NWU/NED")
        out: dict[str, Any] = {"header": self.header.text("Coordinate system").upper(), "detected": detected,
                               "up": up, "detection": reason}
        if dev is not None:
            out.update(heading_deviation_deg=round(dev, 3), detection_samples=self.samples)
        default = (("NED", "z points down, so NED: x = magnetic north") if up == "-z"
                   else (DEFAULT_FRAME, "MTw/Awinda default: x = magnetic north"))
        used, how = boundary.choose_frame(options, detected, *default)
        out.update(used=used, how=how, assumed=how.startswith("assumed"))
        if how == "detected" and dev > HEADING_WARN_DEG:  # type: ignore[operator]
            warnings.append(f"{self.path.name}: magnetic north is {dev:.0f} deg off the detected {detected} axis; "
                            "the heading convention is uncertain")
        return out

    def counts(self) -> dict[str, Any]:
        """The counter facts of ``SensorInfo.extra`` (final once the file has been read to its end); the rows
        dropped (late and repeated packets, and rows after a late one that are not later either) when there are."""
        dropped = {"dropped_non_increasing_time_rows": self.dropped_rows} if self.dropped_rows else {}
        if (un := self.clocks.get("PacketCounter")) is None:
            return {"rows": self.rows, **dropped}
        top, first = un.top or 0, self.first.get("PacketCounter", 0)
        return {"rows": self.rows, **dropped, "packet_counter_first": self.first.get("PacketCounter"),
                "packet_counter_last": top % (1 << un.bits), "packet_counter_wraps": un.wraps,
                "packets_expected": top - first + 1, "gaps": self.gaps, "dropped_packets": self.dropped_packets,
                "repeated_packets": un.repeats, "late_packets": un.late, "counter_reboots": un.reboots}

    def counter_warnings(self, base: str) -> list[str]:
        """Warnings about a PacketCounter that rebooted, went back (late packets) or repeated; ``base`` the time
        axis (on SampleTimeFine the samples keep their own times across a PacketCounter reboot)."""
        if (un := self.clocks.get("PacketCounter")) is None:
            return []
        after = ("the samples keep their SampleTimeFine times" if base == "SampleTimeFine" else
                 "the time in between is unknown, so the samples after it continue one packet later")
        facts = [(un.reboots, "PacketCounter jumps backwards {n} time(s) ({reboot}), which looks like a sensor reboot; "
                  f"{after} (check the recording there)"),
                 (un.late, f"PacketCounter goes backwards {{n}} time(s) by at most {LATE_PACKETS} packets ({{late}}): "
                  "late or swapped packets, dropped (never reordered)"),
                 (un.repeats, "{n} duplicated packet(s) (the PacketCounter of the row before repeated) dropped")]
        return [f"{self.path.name}: " + text.format(n=n, **self.first_event) for n, text in facts if n]

    @staticmethod
    def _windows(new: list[NDArray], start_ns: int, block_ns: int) -> list[tuple[int, list[NDArray]]]:
        """The rows ``new`` (t, then the other columns) cut at the block edges ``start_ns + k·block_ns``: ``(k,
        views of the rows of block k)`` in order."""
        if not new[0].size:
            return []
        w = (new[0] - start_ns) // block_ns
        edges = [0, *(np.flatnonzero(np.diff(w)) + 1).tolist(), w.size]
        return [(int(w[a]), [x[a:b] for x in new]) for a, b in zip(edges[:-1], edges[1:], strict=False)]

    def blocks(self, axis: TimeAxis, frame: str, block_s: float) -> Iterator[tuple[int, Block]]:
        """Blocks of this export as ``(block index on the common axis, block)``, in time order.

        Block ``k`` holds the samples in ``[start + k·block_s, start + (k+1)·block_s)``, so blocks of different
        sensors line up.  The runs of dropped packets whose next kept row is in block ``k`` come just before it
        as one :class:`EventBlock` on track ``gaps`` (so the archive does not depend on the read chunks).  Late
        and repeated packets are dropped.
        """
        block_ns = max(1, int(round(block_s * cv.NS_PER_S)))
        last_t, first = None, self.first.get(axis.base, 0)
        pending: list[NDArray] = []  # t, then the channels and q of the rows not yet emitted
        held = np.zeros((0, 4), np.int64)  # gap events not yet emitted: block of the row after, start, end, packets
        kept = 0  # rows kept on the time axis (and self.dropped_rows: late and repeated packets)
        # after a SampleTimeFine reboot the samples go on one packet later, not the tick the unwrapper steps
        restarts, late_by = 0, round(1e4 / axis.rates[self.name]) - 1 if axis.base == "SampleTimeFine" else 0
        ahead = (self.ahead.popleft() for _ in range(len(self.ahead)))  # the rows read ahead, released as they go
        self.to_enu = cv.matrix_to_quat(cv.frame_matrix_to_enu(frame))  # the chunks after them: q in ENU
        for rows in chain(ahead, map(self.observe, self.chunks), [None]):  # None: the end, the last block goes out
            if rows is not None:
                u, keep, _ = rows.ticks[axis.base]
                if late_by and (restarts or (rows.stf_reboots is not None and rows.stf_reboots.size)):
                    n = np.zeros(u.size, np.int64)
                    n[rows.stf_reboots if rows.stf_reboots is not None else []] = 1
                    n = restarts + np.cumsum(n)
                    u, restarts = u + n * late_by, int(n[-1])
                t = axis.times(self.name, u - first)
                # a gap event spans the kept rows around each run of drops (rows without a counter have none)
                _, ckeep, cstep = rows.ticks.get("PacketCounter", rows.ticks["row"])
                kept_t, kept_step = t[ckeep], cstep[ckeep]
                gi = np.flatnonzero(kept_step > 1)
                before = np.concatenate([[kept_t[0] if last_t is None else last_t], kept_t[:-1]])
                if gi.size:
                    held = np.concatenate([held, np.stack([(kept_t[gi] - axis.start_ns) // block_ns, before[gi],
                                                           kept_t[gi], kept_step[gi] - 1], axis=1)])
                last_t = int(kept_t[-1]) if kept_t.size else last_t
                kept += (n_kept := int(np.count_nonzero(keep)))
                self.dropped_rows += keep.size - n_kept
                keep = slice(None) if n_kept == keep.size else keep  # type: ignore[assignment]  # no copies: none drop
                new = [t[keep], *(rows.vectors[c][keep] for c in self.channels)]
                if rows.q is not None:
                    q = rows.q[keep]
                    if not rows.enu:  # (in place: the rows read ahead are not used again)
                        quat_mul_left_rows(self.to_enu, q, q)
                    new.append(q)
                windows = self._windows(new, axis.start_ns, block_ns)
                if pending and pending[0].size:  # the last window of the chunk before: on, or one of its own
                    wl = int((pending[0][0] - axis.start_ns) // block_ns)
                    if windows and windows[0][0] == wl:  # (no windows: every row of the chunk was dropped)
                        windows[0] = (wl, [np.concatenate([a, b]) for a, b in zip(pending, windows[0][1], strict=True)])
                    else:
                        windows.insert(0, (wl, pending))
                pending = windows.pop()[1] if windows else pending  # the last window may go on in the next chunk
            else:
                windows = [(int((pending[0][0] - axis.start_ns) // block_ns), pending)] if pending and pending[0].size \
                    else []
            for k, (t, *chans) in windows:  # only the first window of a chunk is copied (joined to the last one's)
                if held.size and (gone := held[:, 0] <= k if rows is not None else np.ones(len(held), bool)).any():
                    yield k, EventBlock("gaps", held[gone, 1], held[gone, 2],  # (the end: every event left)
                                        [f"{n} packets dropped" for n in held[gone, 3].tolist()], self.name)
                    held = held[~gone]
                if self.channels:
                    yield k, ImuBlock(self.name, t, **dict(zip(self.channels, chans, strict=False)))
                if self.orientation:
                    yield k, OrientationBlock(self.name, "reference", t, chans[-1])
        boundary.check_time_order(self.path, self.name, self.dropped_rows, kept)  # (a reversed file: all late)
        self.source.sha256, self.source.size = self.reader.sha256, self.reader.size


@dataclass
class TimeAxis:
    """Common time axis of the files of one trial: ``t = start_ns + round((u - first + offset) · tick_ns)``."""

    base: str
    """``SampleTimeFine``, ``PacketCounter`` or ``row`` (no counter at all)."""
    rates: dict[str, float]
    """Each file's update rate (Hz): the same for all but on SampleTimeFine, which times every sample itself."""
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


def _rate_of(e: Export, options: registry.ConvertOptions, warnings: list[str]) -> float | None:
    """The update rate: the header's, else from the SampleTimeFine steps, else ``options.rate_hz``."""
    ticks, given = e.stf_ticks_per_packet, options.rate_hz
    found = {"header": e.header.update_rate_hz,
             "SampleTimeFine": round(1e9 / (ticks * STF_TICK_NS), 6) if ticks else None,
             "--rate": boundary.check_rate(float(given), e.path, "rate") if given else None}
    e.rate_from, rate = next(((k, r) for k, r in found.items() if r is not None), ("", None))
    if e.rate_from != "--rate" and given and abs(rate - given) > 1e-6 * rate:  # type: ignore[operator]
        warnings.append(f"{e.path.name}: rate_hz {given:g} ignored; the export says {rate:g} Hz ({e.rate_from})")
    return rate


def build_axis(exports: list[Export], options: registry.ConvertOptions, warnings: list[str]) -> TimeAxis:
    """Choose the time base, the rate and the absolute start of the files of one trial."""
    rates = {e.name: _rate_of(e, options, warnings) for e in exports}
    base = next((c for c in reversed(COUNTERS) if all(c in e.clocks for e in exports)), "row")
    if base == "row":
        if any(e.columns & set(COUNTERS) for e in exports):
            lacking = [e.path.name for e in exports if "PacketCounter" not in e.columns]
            raise UserError(f"{', '.join(lacking)}: no PacketCounter column while the other files of the trial "
                            "have one; the files cannot be put on one time axis (convert them separately)")
        warnings.append("no PacketCounter or SampleTimeFine column: time is the row number at the update rate "
                        "and dropped packets cannot be seen")
    if missing := [e.path.name for e in exports if rates[e.name] is None]:
        raise ParameterError("rate_hz", f"needed: {', '.join(missing)}: the export has no '// Update Rate' header "
                             "line and not enough SampleTimeFine values to derive the sample rate from")
    if base != "SampleTimeFine" and len(set(rates.values())) > 1:  # SampleTimeFine times each sample itself
        raise UserError("the files have different update rates (" + ", ".join(
            f"{e.path.name}: {rates[e.name]:g} Hz" for e in exports) + "); convert them separately")
    rate = rates[exports[0].name]
    tick_ns = STF_TICK_NS if base == "SampleTimeFine" else 1e9 / float(rate)  # type: ignore[arg-type]
    half, firsts = 1 << (COUNTERS.get(base, (1, 0))[0] - 1), {e.name: e.first.get(base, 0) for e in exports}
    # each file's first tick from the first file's, modulo the counter as the nearest signed value (the files
    # of one trial start close together)
    rel = {n: (f - firsts[exports[0].name] + half) % (2 * half) - half for n, f in firsts.items()}
    low = min(rel.values())
    axis = TimeAxis(base=base, rates=rates, tick_ns=float(tick_ns), start_ns=0, clock_source="",  # type: ignore[arg-type]
                    offsets={n: r - low for n, r in rel.items()})

    utc = next((e for e in exports if e.utc is not None), None)  # UTC columns first, then the header's start
    found = None if utc is not None or options.start_ns is not None else next(  # (read only when it is used)
        ((t, "header") for e in exports if (t := e.header.start_ns) is not None), None)
    if utc is not None:
        ticks, abs_ns = utc.utc  # type: ignore[misc]
        found = abs_ns - int(axis.times(utc.name, np.array([ticks.get(base, 0)], dtype=np.int64))[0]), "utc-columns"
    axis.start_ns, axis.clock_source = boundary.start_time(
        options, found, cv.EARLIEST_NS, FALLBACK_CLOCK, warnings,
        "the export has no absolute time (Start Time: Unknown, no valid UTC columns) and no start_ns was given: "
        "time starts at the fallback 2000-01-01T00:00:00Z")
    for e in exports:  # from here on a row contradicting these choices is refused
        e.base = base
        e.watch_utc = e.watch_utc and axis.clock_source not in ("--start", "utc-columns")
        if base != "SampleTimeFine":  # then it only gave the ticks per packet, from the rows read ahead
            e.clocks.pop("SampleTimeFine", None)
        unused = set(COUNTERS) - set(e.clocks) | (set() if e.watch_utc else set(hdr.KNOWN_GROUPS["utc"]))
        e.reader.include = tuple(c for c in e.reader.include if c not in unused)  # not converted any more
    return axis


def _sensor_info(e: Export, axis: TimeAxis, frame: dict[str, Any]) -> SensorInfo:
    extra = {**e.header.metadata(), "time_base": axis.base, "rate_from": e.rate_from,
             "start_offset_s": round(axis.offsets[e.name] * axis.tick_ns / 1e9, 9), "frame": frame,
             "orientation_columns": e.orientation or "", **e.counts()}
    if "mag" in e.channels:
        extra.update({"mag_unit": "a.u.", "mag_scale": 1.0})
    optional = {"sample_time_fine_ticks_per_packet": e.stf_ticks_per_packet, "device_id_note": e.id_note}
    extra.update({k: v for k, v in optional.items() if v})  # the facts this export has
    return SensorInfo(name=e.name, device_id=e.device_id, product=e.header.text("ProductCode"),
                      firmware=e.header.text("Firmware Version"), nominal_rate_hz=axis.rates[e.name],
                      channels=e.channels, orientation_sources=("reference",) if e.orientation else (), extra=extra)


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
        exports = [Export(p, self.chunk_bytes) for p in paths]
        for e in exports:
            if (other := next(o for o in exports if o.name == e.name)) is not e:
                raise UserError(f"{e.path.name} and {other.path.name} are the same sensor ({e.name}); "
                                "convert files of one trial, one file per sensor")
            if not e.device_id:
                warnings.append(f"{e.path.name}: no DeviceId in the header or the file name; sensor named {e.name}")
            if e.id_note:
                warnings.append(f"{e.path.name}: {e.id_note}; the header's id is used")
        axis = build_axis(exports, options, warnings)
        stems = sorted({_DEVICE_IN_NAME.sub("", p.stem) for p in paths})  # the trial: the names without the id
        frames = {e.name: e.frame(options, warnings) for e in exports}
        sensors = [_sensor_info(e, axis, frames[e.name]) for e in exports]
        keys = ("header", "detected", "used", "how")
        source_frame = {k: v.pop() if len(v := {f[k] for f in frames.values()}) == 1 else "mixed" for k in keys}
        source_frame.update(assumed=any(f["assumed"] for f in frames.values()),
                            sensors={n: {k: f[k] for k in keys} for n, f in frames.items()})

        def blocks() -> Iterator[Block]:
            streams = [e.blocks(axis, frames[e.name]["used"], options.block_s) for e in exports]
            # block by block on the common axis; merge keeps the files' order within a block
            yield from (block for _, block in heapq.merge(*streams, key=lambda item: item[0]))
            for e, s in zip(exports, sensors, strict=True):  # the counts are final once the files are read
                s.extra.update(e.counts())
                warnings.extend(e.counter_warnings(axis.base))

        # --attach-source is done by `gyrofree convert` itself (streaming the files), not by holding them here.
        return boundary.build(boundary.Facts(
            NAME, inputs=paths, sensors=sensors, blocks=blocks(), files={e.name: e.path for e in exports},
            start_ns=axis.start_ns, clock_source=axis.clock_source, source_frame=source_frame, warnings=warnings,
            session=sanitize_name(stems[0] if len(stems) == 1 else os.path.commonprefix(stems).rstrip("_-")),
            sources=[e.source for e in exports],  # name and size now, sha256 once read (one pass per file)
            extra={"time_base": axis.base, "source_units": {"acc": "m/s^2", "gyr": "rad/s", "mag": "a.u."},
                   "mag_scale": 1.0}), options)


CONVERTER = registry.register(XsensMtConverter())
