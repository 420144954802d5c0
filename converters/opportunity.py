"""OPPORTUNITY activity-recognition dataset (Roggen et al., INSS 2010): the ``.dat`` files of the full dataset.

250 space-separated numeric columns per row at 30 Hz (``column_names.txt``): column 1 is ms since the start
of the run, then the sensors, then seven label tracks.  gyrofree takes the five Xsens MTx IMUs of the jacket
(BACK, RUA, RLA, LUA, LLA; units restored from the dataset's integer scaling) and the labels, which become
event tracks ``labels.<column>`` named from ``label_legend.txt``.  Quaternion layout and direction, gyro unit,
magnetometer scale and heading convention are *checked* on the first :data:`CHECK_ROWS` rows rather than
assumed.  Lost samples stay NaN rows at their time and are also events on the sensor's ``missing`` track.
The files carry no date: the documented fallback :data:`FALLBACK_START_NS` (2012-06-01) unless ``start_ns``.
The file is read in chunks of :data:`CHUNK_ROWS` rows.  Details: docs/formats.md.
"""

from __future__ import annotations

import io
import itertools
import re
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from converters import boundary
from converters.csv_stream import cut_blocks, is_number
from converters.registry import SNIFF_BYTES, ConvertOptions, register
from converters.runs import RunTracker
from toolkit.conventions import frame_to_enu, quat_conj, quat_mul, quat_rotate, robust_field_scale
from toolkit.errors import InputFormatError, UserError
from toolkit.inputs import open_input
from toolkit.model import Block, EventBlock, Recording, SensorInfo

N_COLUMNS = 250
RATE_HZ = 30.0
G_OPPORTUNITY = 9.8
"""The gravity constant of OPPORTUNITY's own unit conversion (``round(v / 9.8 · 1000)``)."""
IMUS: dict[str, int] = {"BACK": 37, "RUA": 50, "RLA": 63, "LUA": 76, "LLA": 89}
"""IMU -> 0-based index of its first column (accX); 13 columns each: acc, gyro, magnetic, Quaternion1..4."""
LABEL_TRACKS: dict[str, int] = {
    "Locomotion": 243, "HL_Activity": 244, "LL_Left_Arm": 245, "LL_Left_Arm_Object": 246,
    "LL_Right_Arm": 247, "LL_Right_Arm_Object": 248, "ML_Both_Arms": 249,
}
"""Label track -> 0-based column index."""
QUANTITIES = ("accX", "accY", "accZ", "gyroX", "gyroY", "gyroZ", "magneticX", "magneticY", "magneticZ",
              "Quaternion1", "Quaternion2", "Quaternion3", "Quaternion4")
"""The 13 columns of each IMU, as ``column_names.txt`` names them (``InertialMeasurementUnit <IMU> <quantity>``)."""
COLUMN_NAMES = ({0: "MILLISEC"} | {c0 + k: f"InertialMeasurementUnit {imu} {q}" for imu, c0 in IMUS.items()
                                   for k, q in enumerate(QUANTITIES)} | {c: track for track, c in LABEL_TRACKS.items()})
"""0-based column -> its name in ``column_names.txt``, for the columns converted."""
USED_COLUMNS = sorted(COLUMN_NAMES)
"""The columns converted (0-based); the others are not validated beyond their count."""
FALLBACK_START_NS = 1_338_508_800_000_000_000
"""2012-06-01T00:00:00Z: the start time used when ``start_ns`` is not given (the files carry no date)."""
CHUNK_ROWS = 9000
"""Rows read at a time: 5 minutes at 30 Hz, a whole number of 1-second blocks."""
CHECK_ROWS = 9000
"""Rows at the start of the file used to check quaternion direction, heading frame and magnetometer scale."""
PLACEMENT = {"BACK": "back", "RUA": "right upper arm", "RLA": "right lower arm", "LUA": "left upper arm",
             "LLA": "left lower arm"}

BUILTIN_LEGEND = resources.files("toolkit") / "data" / "opportunity" / "label_legend.txt"
"""The dataset's own ``label_legend.txt``, bundled (with the dataset's README and its terms) for runs that come
without it."""
_LEGEND_LINE = re.compile(r"^\s*(\d+)\s+-\s+(\S+)\s+-\s+(.+?)\s*$")
_COLUMN_LINE = re.compile(r"^\s*Column:\s*(\d+)\s+(.*?)\s*(?:;.*)?$")


def builtin_legend() -> dict[str, dict[int, str]]:
    """The label names of the dataset's ``label_legend.txt`` (used when the file is not beside the data)."""
    return read_legend(Path(str(BUILTIN_LEGEND)))


def read_legend(path: Path) -> dict[str, dict[int, str]]:
    """Parse ``label_legend.txt`` (``<code>   -   <track>   -   <name>`` lines; others are headings)."""
    legend: dict[str, dict[int, str]] = {}
    for line in path.read_text(encoding="latin-1").splitlines():
        if m := _LEGEND_LINE.match(line):
            legend.setdefault(m.group(2), {})[int(m.group(1))] = m.group(3)
    return legend


def check_column_names(path: Path) -> None:
    """Verify that a ``column_names.txt`` describes the layout this converter reads (IMU and label columns)."""
    lines = enumerate(path.read_text(encoding="latin-1").splitlines(), 1)
    names = {int(m.group(1)) - 1: (m.group(2), n) for n, line in lines if (m := _COLUMN_LINE.match(line))}
    for col, want in COLUMN_NAMES.items():
        got, lineno = names.get(col, ("", None))
        if got != want:
            raise InputFormatError(path, f"column {col + 1} is {got or 'not described'!r}; expected {want!r} "
                                   "(gyrofree reads the 250-column layout of the full OPPORTUNITY dataset)",
                                   line=lineno)


class OpportunityConverter:
    name = "opportunity"
    description = "OPPORTUNITY dataset .dat (250 space-separated numeric columns, 30 Hz, ms time, labels)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """Numeric space-separated rows of exactly 250 columns whose first column is a time in ms."""
        lines = head.split(b"\n")[:-1] if len(head) >= SNIFF_BYTES else head.split(b"\n")  # the last may be cut
        rows = [ln.split() for ln in lines if ln.strip()][:3]
        return bool(rows) and all(len(r) == N_COLUMNS and all(is_number(t) for t in r) and float(r[0]) >= 0
                                  and float(r[0]).is_integer() for r in rows)

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"opportunity: one .dat file (one run of one subject) per archive; got {len(paths)}: "
                            f"{', '.join(p.name for p in paths)}. Convert each run on its own")
        path = Path(paths[0])
        if (path.parent / "column_names.txt").is_file():
            check_column_names(path.parent / "column_names.txt")
        legend_file = path.parent / "label_legend.txt"  # the dataset's documentation files, when beside the run
        legend = read_legend(legend_file) if legend_file.is_file() else builtin_legend()
        if (first := next(_read_chunks(path, CHECK_ROWS), None)) is None:
            raise InputFormatError(path, f"no data rows; expected rows of {N_COLUMNS} space-separated numbers")
        warnings: list[str] = []
        checks = {imu: _check_imu(imu, first[1], c0, warnings) for imu, c0 in IMUS.items()}
        detected = [c["heading_frame_detected"] for c in checks.values() if c["heading_frame_detected"]]
        frame, how = boundary.choose_frame(options, max(set(detected), key=detected.count) if detected else None,
                                           "NWU", "Xsens MTx default: x = magnetic north")
        if len(set(detected)) > 1:
            warnings.append(f"IMUs disagree about the heading frame ({', '.join(sorted(set(detected)))}); "
                            f"using {frame} for all")
        start_ns, clock = boundary.start_time(
            options, None, FALLBACK_START_NS, "fallback:opportunity-publication", warnings, "OPPORTUNITY files carry "
            "no date: times start at the fallback 2012-06-01T00:00Z; set start_ns for the real start")
        sensors = [SensorInfo(name=imu, product="Xsens MTx", nominal_rate_hz=RATE_HZ, placement=PLACEMENT[imu],
                              channels=("acc", "gyr", "mag"), orientation_sources=("reference",), extra=c)
                   for imu, c in checks.items()]
        return boundary.build(boundary.Facts(
            self.name, [path], sensors, _blocks(path, start_ns, frame, {s.name: s for s in sensors}, legend,
                                                options.block_s), {s.name: path for s in sensors}, start_ns, clock,
            {"header": "none (MTx default x = magnetic north, y = west, z = up)",
             "detected": sorted(set(detected)) if detected else None, "used": frame, "how": how,
             "assumed": how.startswith("assumed")},
            warnings, subject="opportunity", session=path.stem,
            extra={"dataset": "OPPORTUNITY Activity Recognition Dataset (Roggen et al., INSS 2010)",
                   "time": "column 1 (ms since the run started); t = start + (ms - ms_first) * 1e6 ns",
                   "unit_restoration": {"acc": "stored * 9.8 / 1000 (milli-g)", "gyr": "stored / 1000 (assumed rad/s)",
                                        "mag": "stored / 1000 (assumed Xsens a.u.)",
                                        "quat": "stored / 1000, renormalised"},
                   "converted_columns": "1 (time), 38-102 (Xsens IMUs BACK RUA RLA LUA LLA), 244-250 (labels)",
                   "label_legend": "label_legend.txt beside the file" if legend_file.is_file() else "built in"}),
            options)


def _read_chunks(path: Path, rows: int) -> Iterator[tuple[int, NDArray[np.float64]]]:
    """``(first line number, array (n, 250))`` for consecutive chunks of lines (the columns not converted NaN).

    Cells are separated by any whitespace.  Only the converted columns are parsed; every line must have 250
    cells (counted on the chunk's bytes at once) and be numbers where converted, else :func:`_raise_bad_line`.
    """
    with io.TextIOWrapper(open_input(path, "; expected an OPPORTUNITY .dat file"), "latin-1", newline=None) as f:
        lineno = 1
        while raw := list(itertools.islice(f, rows)):
            first, lineno = lineno, lineno + len(raw)
            text = np.frombuffer("".join(raw).encode("latin-1"), np.uint8)
            space = text <= 32  # a cell starts where a non-space byte follows a space (or starts the chunk)
            cells = np.count_nonzero(~space & np.concatenate([[True], space[:-1]]))
            if cells == 0:
                continue
            try:
                arr = np.full((len(raw), N_COLUMNS), np.nan)
                arr[:, USED_COLUMNS] = np.loadtxt(raw, dtype=np.float64, ndmin=2, usecols=USED_COLUMNS)
            except ValueError:  # a line too short, a blank line (fewer rows) or a cell that is no number
                arr = None
            if arr is None or cells != N_COLUMNS * len(raw):
                _raise_bad_line(path, raw, first)
            yield first, arr


def _raise_bad_line(path: Path, raw: list[str], first: int) -> None:
    """Find the first malformed line of a chunk (error path only) and say what was expected there."""
    for k, ln in enumerate(raw):
        toks = ln.split()
        if not toks:
            raise InputFormatError(path, f"blank line; expected {N_COLUMNS} space-separated numbers", line=first + k)
        if len(toks) != N_COLUMNS:
            raise InputFormatError(path, f"{len(toks)} columns; expected {N_COLUMNS} space-separated numbers "
                                   "(OPPORTUNITY .dat layout)", line=first + k)
        if (bad := next((j for j, tok in enumerate(toks) if not is_number(tok)), None)) is not None:
            raise InputFormatError(path, f"{toks[bad][:30]!r} is not a number (or NaN)", line=first + k, column=bad + 1)
    raise InputFormatError(path, f"unreadable rows; expected {N_COLUMNS} space-separated numbers", line=first)


def _imu_columns(rows: NDArray[np.float64], c0: int) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Units restored: acc m/s², gyr rad/s, mag a.u., quaternion (w, x, y, z) renormalised (NaN if unusable)."""
    acc = rows[:, c0:c0 + 3] * (G_OPPORTUNITY / 1000.0)
    gyr = rows[:, c0 + 3:c0 + 6] / 1000.0
    mag = rows[:, c0 + 6:c0 + 9] / 1000.0
    q = rows[:, c0 + 9:c0 + 13] / 1000.0
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(norm > 0.5, q / norm, np.nan)
    return acc, gyr, mag, q


def _consistency(q: NDArray, acc: NDArray, mag: NDArray) -> float:
    """How constant gravity (pointing up) and the magnetic field are once rotated by ``q`` into the global frame.

    Sum of the mean resultant lengths of the rotated unit vectors (each 1 when perfectly constant), the
    gravity term signed by its up component; 2 is a perfect fit.  Only the right quaternion direction keeps
    both vectors fixed while the sensor turns.
    """
    a = quat_rotate(q, acc / np.linalg.norm(acc, axis=1, keepdims=True))
    score = float(np.mean(a[:, 2]))
    okm = np.all(np.isfinite(mag), axis=1)
    if np.count_nonzero(okm) >= 10:
        m = quat_rotate(q[okm], mag[okm] / np.linalg.norm(mag[okm], axis=1, keepdims=True))
        score += float(np.linalg.norm(np.mean(m, axis=0)))
    return score


def _orient(q: NDArray, scalar_last: bool, conjugate: bool) -> NDArray:
    """Stored quaternion columns -> (w, x, y, z) sensor -> global, for the layout the check found."""
    if scalar_last:
        q = np.roll(q, 1, axis=-1)
    return quat_conj(q) if conjugate else q


def _gyro_ratio(q: NDArray, gyr: NDArray, ms: NDArray) -> float | None:
    """Median of |gyro| over the rate of turn between consecutive quaternions (1 when gyro is in rad/s)."""
    ok = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(gyr), axis=1)
    dt = np.diff(ms) / 1000.0
    k = np.flatnonzero(ok[:-1] & ok[1:] & (dt > 0) & (dt < 1.5 / RATE_HZ))
    if k.size < 10:
        return None
    dq = quat_mul(quat_conj(q[k]), q[k + 1])
    rate = 2.0 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=1), np.abs(dq[:, 0])) / dt[k]
    g = 0.5 * (np.linalg.norm(gyr[k], axis=1) + np.linalg.norm(gyr[k + 1], axis=1))
    sel = rate > 0.2  # quaternions stored to 1e-3 cannot resolve slow turns
    if np.count_nonzero(sel) < 10:
        return None
    return float(np.median(g[sel] / rate[sel]))


def _check_imu(imu: str, rows: NDArray[np.float64], c0: int, warnings: list[str]) -> dict:
    """Quaternion layout and direction, heading frame, magnetometer scale and gyro unit of one IMU (its sensor's
    ``extra``); what differs from the Xsens defaults is a warning."""
    acc, gyr, mag, q = _imu_columns(rows, c0)
    ok = np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(q), axis=1)
    out: dict = {"check_rows": int(rows.shape[0]), "scalar_last": False, "conjugate": False,
                 "heading_frame_detected": None, "heading_error_deg": None, "mag_scale": 1000.0,
                 "mag_magnitude_au": None, "gyr_rate_ratio": None,
                 "mag_unit": "unknown (documented round(v * 1000)); assumed Xsens a.u.",
                 "gyr_unit": "unknown (documented round(v * 1000)); assumed rad/s"}
    if np.count_nonzero(ok) >= 10:
        scores = {(last, conj): _consistency(_orient(q[ok], last, conj), acc[ok], mag[ok])
                  for last in (False, True) for conj in (False, True)}
        best = max(scores, key=scores.__getitem__)
        if scores[best] > scores[(False, False)] + 0.02:  # a sensor that does not turn cannot tell: keep the default
            out["scalar_last"], out["conjugate"] = best
        out["consistency"] = {f"{'xyzw' if last else 'wxyz'} {'global->sensor' if conj else 'sensor->global'}":
                              round(v, 4) for (last, conj), v in scores.items()}
        out["quaternion_direction"] = "global -> sensor (conjugated)" if out["conjugate"] else "sensor -> global"
        out["quaternion_layout"] = f"Quaternion1..4 = {'x, y, z, w' if out['scalar_last'] else 'w, x, y, z'}"
        if out["conjugate"] or out["scalar_last"]:
            warnings.append(f"{imu}: quaternions fit {out['quaternion_layout']}, {out['quaternion_direction']} "
                            "better than the Xsens default (w, x, y, z, sensor -> global); read them so")
        ratio = _gyro_ratio(_orient(q, out["scalar_last"], out["conjugate"]), gyr, rows[:, 0])
        r = out["gyr_rate_ratio"] = None if ratio is None else round(ratio, 3)
        if r is not None and not 0.7 <= r <= 1.4:
            warnings.append(f"{imu}: |gyro| is {r:g} x the rate of turn of the quaternions; its unit may not be "
                            "rad/s" + (" (looks like deg/s)" if 40 <= r <= 80 else ""))
    okm = np.all(np.isfinite(mag), axis=1) & np.any(mag != 0.0, axis=1)
    if np.count_nonzero(okm) >= 10:
        scale = robust_field_scale(mag[okm])
        out["mag_magnitude_au"] = round(scale, 4)
        if not 0.5 <= scale <= 2.0:
            out["mag_scale"] = 1000.0 * scale
        both = okm & ok
        if np.count_nonzero(both) >= 10 and (found := boundary.detect_heading(
                _orient(q[both], out["scalar_last"], out["conjugate"]), mag[both])):
            out["heading_frame_detected"], out["heading_error_deg"] = found[0], round(found[1], 2)
    return out


def _blocks(path: Path, start_ns: int, frame: str, sensors: dict[str, SensorInfo],
            legend: dict[str, dict[int, str]], block_s: float) -> Iterator[Block]:
    """Each chunk's IMU and reference blocks, sensor by sensor, then the runs of missing samples and labels that
    closed in it (each ends where the next begins; the last one a period after the last row)."""
    period_ns = int(round(1e9 / RATE_HZ))
    per = boundary.seconds_per_block(RATE_HZ, block_s, RATE_HZ)
    runs = {key: RunTracker(0, period_ns) for key in [*IMUS, *LABEL_TRACKS]}
    for s in sensors.values():
        s.extra.update(missing_samples=0, first_complete_ns=None, last_complete_ns=None)
    ms_first: float | None = None
    last_ms = -np.inf

    def events(key: str, starts: NDArray, ends: NDArray, vals: NDArray) -> Iterator[EventBlock]:
        """The closed runs of an IMU's ``missing`` track or of label track ``key``, when there are any."""
        if starts.size and key in IMUS:
            yield EventBlock("missing", starts, ends, ["missing"] * starts.size, key)
        elif starts.size:
            names = legend.get(key, {})
            yield EventBlock(f"labels.{key}", starts, ends, [names.get(int(v), str(int(v))) for v in vals])

    for first_line, rows in _read_chunks(path, CHUNK_ROWS):
        ms = rows[:, 0]
        back = np.flatnonzero(~(np.diff(np.concatenate([[last_ms], ms])) > 0))
        if back.size:
            k = int(back[0])
            raise InputFormatError(path, f"time {float(ms[k]):g} ms does not increase (previous "
                                   f"{float(ms[k - 1]) if k else last_ms:g} ms); expected column 1 to be increasing ms",
                                   line=first_line + k, column=1)
        ms_first = float(ms[0]) if ms_first is None else ms_first
        last_ms = float(ms[-1])
        t = boundary.time_to_ns(ms - ms_first, 1e6, path, lambda i, line=first_line: line + i, 1, start_ns)
        for imu, c0 in IMUS.items():
            s = sensors[imu]
            acc, gyr, mag, q = _imu_columns(rows, c0)
            mag = mag * (1000.0 / s.extra["mag_scale"])
            q = frame_to_enu(_orient(q, s.extra["scalar_last"], s.extra["conjugate"]), frame)
            lost = ~np.all(np.isfinite(np.concatenate([acc, gyr, mag, q], axis=1)), axis=1)
            s.extra["missing_samples"] += int(np.count_nonzero(lost))
            good = np.flatnonzero(~lost)
            if good.size:
                s.extra["first_complete_ns"] = s.extra["first_complete_ns"] or int(t[good[0]])
                s.extra["last_complete_ns"] = int(t[good[-1]])
            yield from cut_blocks(t, per, [(imu, acc, gyr, mag, q)])
            yield from events(imu, *runs[imu].feed(lost.astype(np.int64), t))
        for track, col in LABEL_TRACKS.items():
            yield from events(track, *runs[track].feed(np.nan_to_num(rows[:, col], nan=0.0).astype(np.int64), t))
    for key, tracker in runs.items():
        yield from events(key, *tracker.finish())


register(OpportunityConverter())
