"""Xsens MVN ``.mvnx`` (XML, versions 3 and 4): body-worn sensors and MVN's segment orientations.

Read by element name with ``iterparse`` (each frame dropped once read, numbers converted with one numpy call
per element and block: memory stays flat).  Calibration frames (identity, tpose, npose) are skipped;
``normal`` frames give ``sensorOrientation`` (-> ``orientation/reference``), ``sensorAcceleration`` (or the
specific force rebuilt from ``sensorFreeAcceleration``), ``sensorAngularVelocity``, ``sensorMagneticField``,
and each segment's ``orientation`` as a pseudo-sensor ``segment.<label>`` with only a reference orientation.
MVN's global frame is NWU (detected from the magnetometer when present).  Absolute time comes from the
frames' ``ms`` attribute, else ``--start``, ``recDateMSecsSinceEpoch``, ``recDate``; sample times follow
``index / frameRate`` when it matches the ``time`` attribute.  Personal metadata (subject label, original
file name, comments) is withheld unless ``--keep-personal-metadata``.  Details: docs/formats.md.
"""

from __future__ import annotations

import datetime as _dt
import re
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from converters.boundary import apply_placement, check_rate, choose_frame, finish, recording_info
from converters.csv_stream import is_number
from converters.registry import ConvertOptions, register
from toolkit.archive.topics import sanitize_name
from toolkit.conventions import (
    EARLIEST_NS,
    GRAVITY,
    LATEST_NS,
    TIME_RANGE_TEXT,
    check_log_time,
    datetime_ns,
    detect_heading_frame,
    frame_to_enu,
    quat_conj,
    quat_mul,
    quat_normalize,
    quat_rotate,
    robust_field_scale,
)
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, ImuBlock, OrientationBlock, Recording, RecordingInfo, SensorInfo

SENSOR_ELEMENTS: dict[str, int] = {"sensorAcceleration": 3, "sensorFreeAcceleration": 3,
                                   "sensorAngularVelocity": 3, "sensorMagneticField": 3, "sensorOrientation": 4}
SEGMENT_ELEMENTS: dict[str, int] = {"orientation": 4}
GRAVITY_REBUILD = GRAVITY
"""m/s² added back (along global +z) when rebuilding the specific force from free acceleration."""
DETECT_FRAMES = 600
SEGMENT_PREFIX = "segment."
_COMMENT = re.compile(rb"<!--.*?-->", re.DOTALL)
_ROOT = re.compile(rb"<(?:[A-Za-z_][\w.-]*:)?mvnx[\s>/]")


def _local(tag: str) -> str:
    return tag[tag.rfind("}") + 1:]


@dataclass
class MvnxHeader:
    """What precedes the frames, plus the first normal frames (for detection)."""

    version: str = ""
    mvn: dict[str, str] = field(default_factory=dict)
    comments: list[str] = field(default_factory=list)
    subject: dict[str, str] = field(default_factory=dict)
    segments: list[tuple[str, str]] = field(default_factory=list)
    """(label, id) in file order."""
    sensors: list[str] = field(default_factory=list)
    joints: int = 0
    frames: dict[str, str] = field(default_factory=dict)
    elements: list[str] = field(default_factory=list)
    """Child elements of the first normal frame, in order."""
    calibration: Counter = field(default_factory=Counter)


@dataclass
class _Frames:
    """A block of normal frames: their attributes and the raw text of each element we read."""

    index: list[str] = field(default_factory=list)
    time: list[str] = field(default_factory=list)
    ms: list[str | None] = field(default_factory=list)
    rows: list[dict[str, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time)


def _iterparse(path: Path, header: MvnxHeader, wanted: set[str] | None) -> Iterator[tuple[dict, dict[str, str]]]:
    """Yield ``(attributes, {element: text})`` of each normal frame; fills ``header`` on the way.

    ``wanted`` limits the element texts kept (``None``: all, for the first pass).  Processed frames are
    removed from the tree at once, so memory stays flat.
    """
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None
    depth_sensors = depth_segments = False
    frames_el = None
    seen_root = in_frames = False
    frames_tag = frame_tag = ""
    local: dict[str, str] = {}
    with f:
        try:
            for ev, el in ET.iterparse(f, events=("start", "end")):
                if in_frames:  # fast path: only the end of a <frame> (or of <frames>) matters here
                    if ev == "start":
                        continue
                    tag = el.tag
                    if tag == frame_tag:
                        typ = el.get("type", "")
                        if typ == "normal":
                            texts = {}
                            for ch in el:
                                cname = local.get(ch.tag) or local.setdefault(ch.tag, _local(ch.tag))
                                if wanted is None or cname in wanted:
                                    texts[cname] = ch.text or ""
                            if not header.elements:
                                header.elements = [_local(ch.tag) for ch in el]
                            yield dict(el.attrib), texts
                        else:
                            header.calibration[typ or "(no type)"] += 1
                        el.clear()
                        frames_el.clear()  # drop it from its parent too: the tree stays one frame deep
                    elif tag == frames_tag:
                        in_frames = False
                    continue
                name = _local(el.tag)
                if ev == "start":
                    if not seen_root:
                        if name != "mvnx":
                            raise InputFormatError(path, f"root element is <{name}>; expected <mvnx>")
                        seen_root = True
                        header.version = el.get("version", "")
                    elif name == "subject":
                        header.subject = dict(el.attrib)
                    elif name == "segments":
                        depth_segments = True
                    elif name == "sensors":
                        depth_sensors = True
                    elif name == "frames" and frames_el is None:
                        frames_el = el
                        header.frames = dict(el.attrib)
                        in_frames = True
                        frames_tag = el.tag
                        frame_tag = el.tag[:-1]  # same namespace, "frames" -> "frame"
                    continue
                if name == "segment" and depth_segments:
                    header.segments.append((el.get("label", ""), el.get("id", "")))
                    el.clear()
                elif name == "segments":
                    depth_segments = False
                elif name == "sensor" and depth_sensors:
                    header.sensors.append(el.get("label", ""))
                elif name == "sensors":
                    depth_sensors = False
                elif name == "joint":
                    header.joints += 1
                    el.clear()
                elif name == "mvn":
                    header.mvn = dict(el.attrib)
                elif name == "comment" and frames_el is None:
                    if (el.text or "").strip():
                        header.comments.append(el.text.strip())
        except ET.ParseError as e:
            line = e.position[0] if getattr(e, "position", None) else None
            raise InputFormatError(path, f"not well-formed XML ({e.msg if hasattr(e, 'msg') else e}); "
                                   "expected an MVNX file", line=line) from None
        except LookupError as e:  # an <?xml encoding="..."?> that Python does not know
            raise InputFormatError(path, f"the XML declaration names an encoding Python does not know ({e}); "
                                   "expected UTF-8 or another standard encoding", line=1) from None
    if not seen_root:
        raise InputFormatError(path, "no <mvnx> root element; expected an MVNX file")
    if frames_el is None:
        raise InputFormatError(path, "no <frames> element; expected mvnx → subject → frames")


def _frame_line(path: Path, index: str | None, time: str | None) -> int | None:
    """Line of the ``<frame>`` with this index/time (error path only: a streaming scan of the text)."""
    pats = []
    if index is not None:
        pats.append(re.compile(rf'<(?:\w+:)?frame\b[^>]*\bindex="{re.escape(index)}"'))
    if time is not None:
        pats.append(re.compile(rf'<(?:\w+:)?frame\b[^>]*\btime="{re.escape(time)}"[^>]*type="normal"'))
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            if "frame" in line and any(p.search(line) for p in pats):
                return lineno
    return None


class MvnxConverter:
    name = "mvnx"
    description = "Xsens MVN .mvnx XML export (versions 3 and 4)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """An ``<mvnx`` element outside XML comments near the start of the file."""
        return not head.startswith((b"\xff\xfe", b"\xfe\xff")) and bool(_ROOT.search(_COMMENT.sub(b"", head)))

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"mvnx: one .mvnx file (one MVN session) per archive; got {len(paths)}: "
                            f"{', '.join(p.name for p in paths)}. Convert each file on its own")
        path = Path(paths[0])
        header = MvnxHeader()
        first = _Frames()
        for attrs, texts in _iterparse(path, header, None):
            _append(first, attrs, texts)
            if len(first) >= DETECT_FRAMES:
                break
        if not len(first):
            raise InputFormatError(path, "no frame of type \"normal\"; expected recorded frames after the "
                                   "calibration frames")
        layout = _layout(path, header)
        arrays = _decode(path, first, layout, header)
        info, sensors, plan = _describe(path, header, layout, arrays, first, options)
        apply_placement(sensors, [path], options, info.warnings)
        blocks = _blocks(path, layout, plan, info, options.block_s)
        return finish(info, sensors, blocks, {s.name: path for s in sensors})


@dataclass
class _Layout:
    sensors: list[str]
    segments: list[str]
    sensor_elements: list[str]
    segment_elements: list[str]
    rate_hz: float | None


def _layout(path: Path, h: MvnxHeader) -> _Layout:
    present = h.elements
    sensor_el = [e for e in SENSOR_ELEMENTS if e in present]
    segment_el = [e for e in SEGMENT_ELEMENTS if e in present]
    if not sensor_el and not segment_el:
        raise InputFormatError(path, f"normal frames carry none of {', '.join([*SENSOR_ELEMENTS, *SEGMENT_ELEMENTS])}"
                               f" (found {', '.join(present) or 'nothing'})")
    segs = [lab for lab, _ in h.segments]
    sens = list(h.sensors)
    rate = h.subject.get("frameRate")
    try:
        rate_hz = float(rate) if rate else None
    except ValueError:
        raise InputFormatError(path, f"subject frameRate={rate!r}; expected a rate in Hz") from None
    rate_hz = check_rate(rate_hz if rate_hz and rate_hz > 0 else None, path, "subject frameRate")
    for what, labels, count_attr in (("segment", segs, "segmentCount"), ("sensor", sens, "sensorCount")):
        declared = h.frames.get(count_attr) or (h.subject.get(count_attr) if what == "segment" else None)
        if declared and not declared.strip().isdigit():
            raise InputFormatError(path, f"{count_attr}={declared!r}; expected a whole number")
        if declared and labels and int(declared) != len(labels):
            raise InputFormatError(path, f"{count_attr}={declared} but {len(labels)} <{what}> labels; expected "
                                   "them to agree")
    return _Layout(sens, segs, sensor_el, segment_el, rate_hz)


def _append(fr: _Frames, attrs: dict, texts: dict[str, str]) -> None:
    fr.index.append(attrs.get("index"))
    fr.time.append(attrs.get("time"))
    fr.ms.append(attrs.get("ms"))
    fr.rows.append(texts)


def _decode(path: Path, fr: _Frames, layout: _Layout, h: MvnxHeader) -> dict[str, NDArray[np.float64]]:
    """Element texts of a block -> arrays ``(frames, count, width)``; counts fill in missing labels."""
    n = len(fr)
    out: dict[str, NDArray[np.float64]] = {}
    for name in layout.sensor_elements + layout.segment_elements:
        width = SENSOR_ELEMENTS.get(name) or SEGMENT_ELEMENTS[name]
        texts = [r.get(name) for r in fr.rows]
        labels = layout.sensors if name in SENSOR_ELEMENTS else layout.segments
        if None in texts:
            _bad_frame(path, fr, texts.index(None), f"has no <{name}> element; expected it in every normal frame "
                       "like the first")
        if not labels:
            count = len(texts[0].split()) // width
            labels.extend(f"{'sensor' if name in SENSOR_ELEMENTS else 'segment'}{i + 1}" for i in range(count))
        want = len(labels) * width
        try:  # one C-level parse per element and block: one row per frame
            flat = np.loadtxt([tx.replace("\n", " ").replace("\r", " ") for tx in texts], dtype=np.float64,
                              ndmin=2, comments=None)
        except ValueError:
            flat = None
        if flat is None or flat.shape != (n, want):
            for i, tx in enumerate(texts):
                bad = next((tok for tok in tx.split() if not is_number(tok)), None)
                if bad is not None:
                    _bad_frame(path, fr, i, f"<{name}> holds {bad[:30]!r}; expected space-separated numbers")
                got = len(tx.split())
                if got != want:
                    what = "sensor" if name in SENSOR_ELEMENTS else "segment"
                    _bad_frame(path, fr, i, f"<{name}> holds {got} numbers; expected {want} ({width} per {what} "
                               f"× {len(labels)} {what}s)")
            raise InputFormatError(path, f"<{name}>: unreadable numbers in frames index={fr.index[0]}..{fr.index[-1]}")
        out[name] = flat.reshape(n, len(labels), width)
    return out


def _bad_frame(path: Path, fr: _Frames, i: int, message: str) -> None:
    idx, tm = fr.index[i], fr.time[i]
    line = _frame_line(path, idx, tm)
    raise InputFormatError(path, f"frame index={idx} time={tm}: {message}", line=line)


# ---------------------------------------------------------------------------------------------------------
# description
# ---------------------------------------------------------------------------------------------------------


@dataclass
class _Plan:
    frame: str
    acc_from: str | None
    epoch0_ns: int
    """Absolute time (ns) of ``time = 0``."""
    index0: int | None
    time0_ms: float
    rate_hz: float | None
    names: dict[str, str]
    """label -> sensor name (sensors) and segment label -> pseudo-sensor name."""
    warnings_done: set[str] = field(default_factory=set)


def _parse_rec_date(text: str) -> int | None:
    """``recDate`` such as ``Thu Jun 09 12:02:17.583 2016`` (local time of the PC) -> ns, read as UTC."""
    for fmt in ("%a %b %d %H:%M:%S.%f %Y", "%a %b %d %H:%M:%S %Y", "%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S"):
        try:
            d = _dt.datetime.strptime(" ".join(text.split()), fmt).replace(tzinfo=_dt.UTC)
        except ValueError:
            continue
        return datetime_ns(d)
    return None


def _num(path: Path, fr: _Frames, i: int, name: str, text: str | None) -> float:
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        v = np.nan
    if not abs(v) < 2**53:  # NaN, inf and values no ns time can hold
        _bad_frame(path, fr, i, f"attribute {name}={text!r}; expected a finite number")
    return v


def _clock(path: Path, first: _Frames, subj: dict[str, str], time0: float, options: ConvertOptions,
           warnings: list[str]) -> tuple[str, int]:
    """(clock source, ns of ``time = 0``): the frames' epoch ``ms``, else ``--start``, recDateMSecsSinceEpoch,
    recDate (each skipped, with a warning, when it gives a start before 2000)."""
    t0_rel = int(round(time0 * 1e6))
    candidates: list[tuple[str, int]] = []  # (clock source, ns of time = 0), in order of preference
    if first.ms[0] not in (None, ""):
        candidates.append(("mvnx:frame-ms", int(round((_num(path, first, 0, "ms", first.ms[0]) - time0) * 1e6))))
    if options.start_ns is not None:
        candidates.append(("--start", check_log_time(options.start_ns, parameter="start_ns") - t0_rel))
    if subj.get("recDateMSecsSinceEpoch"):
        try:
            candidates.append(("mvnx:recDateMSecsSinceEpoch", int(subj["recDateMSecsSinceEpoch"]) * 1_000_000))
        except ValueError:
            raise InputFormatError(path, f"recDateMSecsSinceEpoch={subj['recDateMSecsSinceEpoch']!r}; expected "
                                   "integer ms since the epoch") from None
    rec_date = _parse_rec_date(subj.get("recDate", ""))
    if rec_date is not None:
        candidates.append(("mvnx:recDate (local time of the recording PC, read as UTC)", rec_date))
    usable = [(c, e) for c, e in candidates if e + t0_rel >= EARLIEST_NS]
    for c, _ in candidates:
        if (c, _) not in usable:
            warnings.append(f"{c} gives a start before 2000; not used")
    if not usable:
        raise UserError(f"{path}: no absolute time (no usable ms attribute on frames, recDateMSecsSinceEpoch or "
                        "recDate); pass --start ISO8601")
    clock, epoch0 = usable[0]
    if options.start_ns is not None and clock != "--start":
        warnings.append(f"--start ignored: the frames carry their own epoch time ({clock})")
    if clock.startswith("mvnx:recDate "):
        warnings.append(f"start time from recDate {subj['recDate']!r}, the recording PC's local time without a "
                        "time zone, read as UTC; pass --start for the exact time")
    return clock, epoch0


def _describe(path: Path, h: MvnxHeader, layout: _Layout, arrays: dict[str, NDArray], first: _Frames,
              options: ConvertOptions) -> tuple[RecordingInfo, list[SensorInfo], _Plan]:
    warnings: list[str] = []
    time0 = _num(path, first, 0, "time", first.time[0])
    index0 = int(_num(path, first, 0, "index", first.index[0])) if first.index[0] not in (None, "") else None
    subj = h.subject
    clock, epoch0 = _clock(path, first, subj, time0, options, warnings)

    # heading frame from the magnetometer rotated into MVN's global frame
    detected = err = None
    mag_mag = None
    if "sensorOrientation" in arrays and "sensorMagneticField" in arrays:
        q = arrays["sensorOrientation"].reshape(-1, 4)
        m = arrays["sensorMagneticField"].reshape(-1, 3)
        try:
            detected, err = detect_heading_frame(quat_normalize(q), m)
            mag_mag = robust_field_scale(m)
        except ValueError:
            pass
    frame, how = choose_frame(options, detected, "NWU", "MVN default: x = magnetic north, y = west, z = up")

    acc_from = ("sensorAcceleration" if "sensorAcceleration" in layout.sensor_elements else
                "sensorFreeAcceleration" if "sensorFreeAcceleration" in layout.sensor_elements else None)
    if acc_from == "sensorFreeAcceleration" and "sensorOrientation" not in layout.sensor_elements:
        warnings.append("sensorFreeAcceleration without sensorOrientation: cannot rebuild the sensor-frame "
                        "acceleration; no acc channel")
        acc_from = None
    channels = tuple(c for c, ok in (("acc", acc_from), ("gyr", "sensorAngularVelocity" in layout.sensor_elements),
                                     ("mag", "sensorMagneticField" in layout.sensor_elements)) if ok)
    has_sensor_q = "sensorOrientation" in layout.sensor_elements
    names: dict[str, str] = {}
    sensors: list[SensorInfo] = []
    acc_note = {"sensorAcceleration": "sensorAcceleration (sensor frame, with gravity) as recorded",
                "sensorFreeAcceleration": f"rebuilt from sensorFreeAcceleration and sensorOrientation: "
                                          f"a_S = R_GS^T (a_free + {GRAVITY_REBUILD} m/s^2 * z_up)",
                None: "none"}[acc_from]
    if layout.sensor_elements:
        for lab in layout.sensors:
            name = sanitize_name(lab)
            names[lab] = name
            sensors.append(SensorInfo(
                name=name, product="Xsens MVN motion tracker", nominal_rate_hz=layout.rate_hz, placement=lab,
                channels=channels, orientation_sources=("reference",) if has_sensor_q else (),
                extra={"kind": "imu", "mvn_label": lab, "acc_source": acc_note, "acc_rebuilt": acc_from ==
                       "sensorFreeAcceleration", "mag_unit": "a.u. (MVN, ~1; kept as is)", "mag_scale": 1.0,
                       "reference": "sensorOrientation (MVN fusion)" if has_sensor_q else None}))
    if layout.segment_elements:
        for (lab, sid) in h.segments or [(s, "") for s in layout.segments]:
            name = SEGMENT_PREFIX + sanitize_name(lab)
            names[SEGMENT_PREFIX + lab] = name
            sensors.append(SensorInfo(
                name=name, product="Xsens MVN body segment (biomechanical model)", nominal_rate_hz=layout.rate_hz,
                placement=lab, channels=(), orientation_sources=("reference",),
                extra={"kind": "body-segment", "mvn_label": lab, "segment_id": sid,
                       "reference": "segment orientation q_GB from MVN's body model (not a sensor)"}))

    keep = options.keep_personal_metadata
    mvnx_meta: dict[str, Any] = {
        "mvnx_version": h.version, "mvn_version": h.mvn.get("version", ""), "mvn_build": h.mvn.get("build", ""),
        "frame_rate_hz": layout.rate_hz, "segment_count": len(layout.segments), "sensor_count": len(layout.sensors),
        "joint_count": h.joints,
        **{k: subj[k] for k in ("configuration", "userScenario", "processingQuality", "recDate",
                                "recDateMSecsSinceEpoch") if k in subj},
        "calibration_frames_skipped": dict(h.calibration),
        "elements_read": layout.sensor_elements + layout.segment_elements,
        "elements_not_converted": [e for e in h.elements if e not in layout.sensor_elements + layout.segment_elements],
        "gravity_rebuild_m_s2": GRAVITY_REBUILD if acc_from == "sensorFreeAcceleration" else None,
    }
    if keep:
        mvnx_meta.update(subject_label=subj.get("label", ""), originalFilename=subj.get("originalFilename", ""),
                         comments=h.comments)
    else:
        withheld = [k for k in ("label", "originalFilename") if subj.get(k)] + (["comment"] if h.comments else [])
        mvnx_meta["personal_metadata"] = (f"withheld: {', '.join(withheld)} (pass --keep-personal-metadata)"
                                          if withheld else "none found")
    info = recording_info(
        "mvnx", [path], options, warnings, subject=subj.get("label") if keep and subj.get("label") else "mvn",
        session=path.stem,
        start_ns=check_log_time(epoch0 + int(round(time0 * 1e6)), "recording start"),
        clock_source=clock,
        source_frame={"header": "none (MVN: x = magnetic north, y = west, z = up)", "detected": detected,
                      "heading_error_deg": None if err is None else round(err, 2), "used": frame, "how": how,
                      "assumed": how.startswith("assumed"), "mag_magnitude_au": mag_mag},
        extra={"mvnx": mvnx_meta, "time": "t0 + (index - index0)/frameRate when it matches the time attribute "
                                          "within 1 ms, else the time attribute (ms)",
               "ms_attribute_max_deviation_ms": None},
    )
    plan = _Plan(frame=frame, acc_from=acc_from, epoch0_ns=epoch0, index0=index0, time0_ms=time0,
                 rate_hz=layout.rate_hz, names=names)
    return info, sensors, plan


# ---------------------------------------------------------------------------------------------------------
# streaming
# ---------------------------------------------------------------------------------------------------------


def _times(path: Path, fr: _Frames, plan: _Plan, info: RecordingInfo) -> NDArray[np.int64]:
    n = len(fr)
    try:
        time_ms = np.array(fr.time, dtype=np.float64)
    except (TypeError, ValueError):
        i = next(i for i, t in enumerate(fr.time) if not is_number(t or ""))
        _bad_frame(path, fr, i, f"attribute time={fr.time[i]!r}; expected ms since the start")
        raise
    far = np.flatnonzero(~(np.abs(time_ms * 1e6 + plan.epoch0_ns) <= LATEST_NS))
    if far.size:
        _bad_frame(path, fr, int(far[0]), f"attribute time={fr.time[int(far[0])]!r}: the time is outside "
                   f"{TIME_RANGE_TEXT}; expected ms since the start")
    t = None
    if plan.rate_hz and plan.index0 is not None:
        try:
            idx = np.array(fr.index, dtype=np.int64)
        except (TypeError, ValueError):
            idx = None
        if idx is not None:
            rel_ns = np.rint((idx - plan.index0) * (1e9 / plan.rate_hz)).astype(np.int64)
            if np.all(np.abs(rel_ns / 1e6 + plan.time0_ms - time_ms) <= 1.0 + 1e-6):
                t = plan.epoch0_ns + int(round(plan.time0_ms * 1e6)) + rel_ns
            elif "index" not in plan.warnings_done:
                plan.warnings_done.add("index")
                info.warnings.append("frame time attributes do not follow index/frameRate; used the time "
                                     "attribute (ms resolution) where they differ")
    if t is None:
        t = plan.epoch0_ns + np.rint(time_ms * 1e6).astype(np.int64)
    if any(m not in (None, "") for m in fr.ms):
        try:
            ms = np.array([np.nan if m in (None, "") else m for m in fr.ms], dtype=np.float64)
            dev = float(np.nanmax(np.abs(ms - (plan.epoch0_ns / 1e6 + time_ms)))) if n else 0.0
            prev = info.extra.get("ms_attribute_max_deviation_ms") or 0.0
            info.extra["ms_attribute_max_deviation_ms"] = round(max(prev, dev), 3)
        except ValueError:
            pass
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        _bad_frame(path, fr, i, f"time does not increase (previous frame index={fr.index[i - 1]} "
                   f"time={fr.time[i - 1]}); expected increasing frame times")
    return t


def _blocks(path: Path, layout: _Layout, plan: _Plan, info: RecordingInfo, block_s: float) -> Iterator[Block]:
    per = max(1, int(round(block_s * (plan.rate_hz or 60.0))))
    wanted = set(layout.sensor_elements + layout.segment_elements)
    header = MvnxHeader()
    fr = _Frames()
    last_t: int | None = None
    for attrs, texts in _iterparse(path, header, wanted):
        _append(fr, attrs, texts)
        if len(fr) >= per:
            last_t = yield from _emit(path, fr, layout, plan, info, last_t)
            fr = _Frames()
    if len(fr):
        yield from _emit(path, fr, layout, plan, info, last_t)


def _emit(path: Path, fr: _Frames, layout: _Layout, plan: _Plan, info: RecordingInfo,
          last_t: int | None) -> Iterator[Block]:
    arrays = _decode(path, fr, layout, MvnxHeader())
    t = _times(path, fr, plan, info)
    q_frame = frame_to_enu(np.array([1.0, 0.0, 0.0, 0.0]), plan.frame)  # sensor -> ENU = q_frame ⊗ q
    if last_t is not None and t[0] <= last_t:
        _bad_frame(path, fr, 0, "time does not increase from the previous frame; expected increasing frame times")
    if layout.sensor_elements:
        q_src = quat_normalize(arrays["sensorOrientation"]) if "sensorOrientation" in arrays else None
        for k, lab in enumerate(layout.sensors):
            name = plan.names[lab]
            acc = gyr = mag = None
            if plan.acc_from == "sensorAcceleration":
                acc = arrays["sensorAcceleration"][:, k]
            elif plan.acc_from == "sensorFreeAcceleration":
                up = np.array([0.0, 0.0, GRAVITY_REBUILD])  # z is up in MVN's frame, whichever way x points
                acc = quat_rotate(quat_conj(q_src[:, k]), arrays["sensorFreeAcceleration"][:, k] + up)
            if "sensorAngularVelocity" in arrays:
                gyr = arrays["sensorAngularVelocity"][:, k]
            if "sensorMagneticField" in arrays:
                mag = arrays["sensorMagneticField"][:, k]
            if acc is not None or gyr is not None or mag is not None:
                yield ImuBlock(name, t, acc, gyr, mag)
            if q_src is not None:
                yield OrientationBlock(name, "reference", t, quat_mul(q_frame, q_src[:, k]))
    if "orientation" in arrays:
        q_seg = quat_normalize(arrays["orientation"])
        for k, lab in enumerate(layout.segments):
            yield OrientationBlock(plan.names[SEGMENT_PREFIX + lab], "reference", t, quat_mul(q_frame, q_seg[:, k]))
    return int(t[-1])


register(MvnxConverter())
