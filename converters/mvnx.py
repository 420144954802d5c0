"""Xsens MVN ``.mvnx`` (XML, versions 3 and 4): body-worn sensors and MVN's segment orientations.

Read in one streaming pass by element name with ``iterparse`` (each frame dropped once read, numbers converted
with one numpy call per element and block: memory stays flat).  Calibration frames (identity, tpose, npose) are
skipped; ``normal`` frames give ``sensorOrientation`` (-> ``orientation/reference``), ``sensorAcceleration`` (or
the specific force rebuilt from ``sensorFreeAcceleration``), ``sensorAngularVelocity``, ``sensorMagneticField``,
and each segment's ``orientation`` as a pseudo-sensor ``segment.<label>`` with only a reference orientation.
MVN's global frame is NWU (detected from the magnetometer when present).  Absolute time comes from the
frames' ``ms`` attribute, else ``start_ns``, ``recDateMSecsSinceEpoch``, ``recDate``; sample times follow
``index / frameRate`` when it matches the ``time`` attribute.  Personal metadata (subject label, original
file name, comments) is withheld unless ``keep_personal_metadata``.  Details: docs/formats.md.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import itertools
import re
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from converters import boundary
from converters.csv_stream import cut_blocks, is_number
from converters.registry import ConvertOptions, register
from toolkit import conventions as cv
from toolkit.archive.topics import sanitize_name
from toolkit.errors import InputFormatError, ParameterError, UserError
from toolkit.inputs import open_input
from toolkit.model import Block, Recording, SensorInfo

ELEMENTS: dict[str, tuple[str, int]] = {"sensorAcceleration": ("sensor", 3), "sensorFreeAcceleration": ("sensor", 3),
                                         "sensorAngularVelocity": ("sensor", 3), "sensorMagneticField": ("sensor", 3),
                                         "sensorOrientation": ("sensor", 4), "orientation": ("segment", 4)}
"""Element of a normal frame -> whose numbers it holds (each sensor's or each segment's) and how many per one."""
GRAVITY_REBUILD = cv.GRAVITY
"""m/s² added back (along global +z) when rebuilding the specific force from free acceleration."""
DETECT_FRAMES = 600
"""Normal frames at the start the heading convention is detected from."""
SEGMENT_PREFIX = "segment."
_COMMENT = re.compile(rb"<!--.*?-->", re.DOTALL)
_ROOT = re.compile(rb"<(?:[A-Za-z_][\w.-]*:)?mvnx[\s>/]")
Frame = tuple[dict[str, str], dict[str, str]]
"""A normal frame: its attributes and the text of each child element."""


def _local(tag: str) -> str:
    return tag[tag.rfind("}") + 1:]


@dataclass
class MvnxHeader:
    """What precedes the frames, filled in while the frames are read (the calibration counts, at the end), and
    what :func:`_layout` and :func:`_describe` decide from it and the first frames."""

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
    read: list[str] = field(default_factory=list)
    """The elements converted, sensors' (in :data:`ELEMENTS` order) then segments'."""
    segment_labels: list[str] = field(default_factory=list)
    rate_hz: float | None = None
    frame: str = "NWU"
    acc_from: str | None = None
    epoch0_ns: int = 0
    """Absolute time (ns) of ``time = 0``."""
    index0: int | None = None
    time0_ms: float = 0.0
    warned_index: bool = False
    last: tuple[int, Frame] | None = None
    """The last frame read and its time (ns)."""


def _iterparse(path: Path, header: MvnxHeader) -> Iterator[Frame]:
    """Every normal frame, in file order; fills ``header`` on the way.  Each frame is removed from the tree once
    read, so memory stays flat."""
    frames_el = None
    seen_root = in_frames = False
    frames_tag = frame_tag = ""
    local: dict[str, str] = {}
    with open_input(path, "; expected an .mvnx file") as f:
        try:
            for ev, el in ET.iterparse(f, events=("start", "end")):
                if in_frames:  # fast path: only the end of a <frame> (or of <frames>) matters here
                    if ev == "end" and el.tag == frame_tag:
                        typ = el.get("type", "")
                        if typ == "normal":
                            texts = {local.get(ch.tag) or local.setdefault(ch.tag, _local(ch.tag)): ch.text or ""
                                     for ch in el}
                            header.elements = header.elements or [_local(ch.tag) for ch in el]
                            yield dict(el.attrib), texts
                        else:
                            header.calibration[typ or "(no type)"] += 1
                        el.clear()
                        frames_el.clear()  # drop it from its parent too: the tree stays one frame deep
                    in_frames = not (ev == "end" and el.tag == frames_tag)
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
                    elif name == "frames" and frames_el is None:
                        frames_el, header.frames, in_frames = el, dict(el.attrib), True
                        frames_tag, frame_tag = el.tag, el.tag[:-1]  # same namespace, "frames" -> "frame"
                elif name == "segments":  # complete at its end: its <segment> children are the labels
                    header.segments += [(k.get("label", ""), k.get("id", "")) for k in el if _local(k.tag) == "segment"]
                    el.clear()
                elif name == "sensors":
                    header.sensors += [k.get("label", "") for k in el if _local(k.tag) == "sensor"]
                elif name == "joint":
                    header.joints += 1
                    el.clear()
                elif name == "mvn":
                    header.mvn = dict(el.attrib)
                elif name == "comment" and frames_el is None and (el.text or "").strip():
                    header.comments.append(el.text.strip())
        except ET.ParseError as e:  # the parser's message, and its position
            raise InputFormatError(path, f"not well-formed XML ({e}); expected an MVNX file",
                                   line=e.position[0]) from None
        except LookupError as e:  # an <?xml encoding="..."?> that Python does not know
            raise InputFormatError(path, f"the XML declaration names an encoding Python does not know ({e}); "
                                   "expected UTF-8 or another standard encoding", line=1) from None
    if frames_el is None:  # (a file without a root element is a ParseError above)
        raise InputFormatError(path, "no <frames> element; expected mvnx → subject → frames")


def _bad_frame(path: Path, frames: list[Frame], i: int, message: str) -> None:
    """Raise an InputFormatError about frame ``i`` of a block, naming its line (found by a streaming scan of the
    text for its ``index``/``time`` attributes: the error path only)."""
    idx, tm = frames[i][0].get("index"), frames[i][0].get("time")
    pats = [re.compile(rf'<(?:\w+:)?frame\b[^>]*\bindex="{re.escape(idx)}"')] if idx is not None else []
    if tm is not None:
        pats.append(re.compile(rf'<(?:\w+:)?frame\b[^>]*\btime="{re.escape(tm)}"[^>]*type="normal"'))
    with open(path, encoding="utf-8", errors="replace") as f:
        line = next((n for n, text in enumerate(f, 1) if "frame" in text and any(p.search(text) for p in pats)), None)
    raise InputFormatError(path, f"frame index={idx} time={tm}: {message}", line=line)


def _layout(path: Path, h: MvnxHeader) -> None:
    """Check the header and decide the elements read, the labels and the rate."""
    h.read = [e for e in ELEMENTS if e in h.elements]
    if not h.read:
        raise InputFormatError(path, f"normal frames carry none of {', '.join(ELEMENTS)} (found "
                               f"{', '.join(h.elements) or 'nothing'})")
    rate = h.subject.get("frameRate")
    try:
        rate_hz = float(rate) if rate else None
    except ValueError:
        raise InputFormatError(path, f"subject frameRate={rate!r}; expected a rate in Hz") from None
    h.rate_hz = boundary.check_rate(rate_hz if rate_hz and rate_hz > 0 else None, path, "subject frameRate")
    h.segment_labels = [lab for lab, _ in h.segments]
    for what, labels, count_attr in (("segment", h.segment_labels, "segmentCount"), ("sensor", h.sensors,
                                                                                     "sensorCount")):
        declared = h.frames.get(count_attr) or (h.subject.get(count_attr) if what == "segment" else None)
        if declared and not declared.strip().isdigit():
            raise InputFormatError(path, f"{count_attr}={declared!r}; expected a whole number")
        if declared and labels and int(declared) != len(labels):
            raise InputFormatError(path, f"{count_attr}={declared} but {len(labels)} <{what}> labels; expected "
                                   "them to agree")


def _decode(path: Path, frames: list[Frame], h: MvnxHeader) -> dict[str, NDArray[np.float64]]:
    """Element texts of a block -> arrays ``(frames, count, width)``; the first block's counts name unlabelled
    sensors and segments (``sensor1``, ...)."""
    out: dict[str, NDArray[np.float64]] = {}
    for name in h.read:
        what, width = ELEMENTS[name]
        texts = [texts.get(name) for _, texts in frames]
        labels = h.sensors if what == "sensor" else h.segment_labels
        if None in texts:
            _bad_frame(path, frames, texts.index(None), f"has no <{name}> element; expected it in every normal "
                       "frame like the first")
        if not labels:
            labels.extend(f"{what}{i + 1}" for i in range(len(texts[0].split()) // width))
        want = len(labels) * width
        try:  # one C-level parse per element and block: one row per frame
            flat = np.loadtxt([tx.replace("\n", " ").replace("\r", " ") for tx in texts], dtype=np.float64,
                              ndmin=2, comments=None)
        except ValueError:
            flat = None
        if flat is None or flat.shape != (len(frames), want):
            for i, tx in enumerate(texts):
                if (bad := next((tok for tok in tx.split() if not is_number(tok)), None)) is not None:
                    _bad_frame(path, frames, i, f"<{name}> holds {bad[:30]!r}; expected space-separated numbers")
                if len(tx.split()) != want:
                    _bad_frame(path, frames, i, f"<{name}> holds {len(tx.split())} numbers; expected {want} "
                               f"({width} per {what} × {len(labels)} {what}s)")
            raise InputFormatError(path, f"<{name}>: unreadable numbers in frames index={frames[0][0].get('index')}"
                                   f"..{frames[-1][0].get('index')}")
        out[name] = flat.reshape(len(frames), len(labels), width)
    return out


def _attr(path: Path, frames: list[Frame], name: str, required: bool = False) -> NDArray[np.float64]:
    """Attribute ``name`` of each frame as a number, NaN where absent or empty (an InputFormatError when
    ``required``); a value that is no finite number (that ns can hold) is an InputFormatError naming its frame."""
    texts = [a.get(name) or "nan" for a, _ in frames]
    try:
        v = np.array(texts, dtype=np.float64)
    except ValueError:
        v = np.array([float(t) if is_number(t) else np.inf for t in texts])
    bad = np.flatnonzero(~(np.abs(v) < 2**53) & (required | ~np.isnan(v)))
    if bad.size:
        i = int(bad[0])
        _bad_frame(path, frames, i, f"attribute {name}={frames[i][0].get(name)!r}; expected a finite number"
                   + (" (ms since the start)" if name == "time" else ""))
    return v


def _rec_date_ns(text: str) -> int | None:
    """``recDate`` such as ``Thu Jun 09 12:02:17.583 2016`` (local time of the PC) -> ns, read as UTC."""
    for fmt in ("%a %b %d %H:%M:%S.%f %Y", "%a %b %d %H:%M:%S %Y", "%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S"):
        try:
            return cv.datetime_ns(_dt.datetime.strptime(" ".join(text.split()), fmt).replace(tzinfo=_dt.UTC))
        except ValueError:
            continue
    return None


def _clock(path: Path, h: MvnxHeader, first: Frame, options: ConvertOptions, warnings: list[str]) -> str:
    """The clock source; sets ``h``'s first index and time and the ns of ``time = 0``: the frames' epoch ``ms``, else
    ``start_ns``, recDateMSecsSinceEpoch, recDate (each skipped, with a warning, when it gives a start before 2000)."""
    index0, h.time0_ms, ms0 = (float(_attr(path, [first], k, k == "time")[0]) for k in ("index", "time", "ms"))
    h.index0 = None if np.isnan(index0) else int(index0)
    subj, t0_rel = h.subject, int(round(h.time0_ms * 1e6))
    candidates: list[tuple[str, int]] = []  # (clock source, ns of time = 0), in order of preference
    if not np.isnan(ms0):
        candidates.append(("mvnx:frame-ms", int(round((ms0 - h.time0_ms) * 1e6))))
    if options.start_ns is not None:
        candidates.append(("--start", cv.check_log_time(options.start_ns, parameter="start_ns") - t0_rel))
    if subj.get("recDateMSecsSinceEpoch"):
        try:
            candidates.append(("mvnx:recDateMSecsSinceEpoch", int(subj["recDateMSecsSinceEpoch"]) * 1_000_000))
        except ValueError:
            raise InputFormatError(path, f"recDateMSecsSinceEpoch={subj['recDateMSecsSinceEpoch']!r}; expected "
                                   "integer ms since the epoch") from None
    if (rec_date := _rec_date_ns(subj.get("recDate", ""))) is not None:
        candidates.append(("mvnx:recDate (local time of the recording PC, read as UTC)", rec_date))
    usable = [(c, e) for c, e in candidates if e + t0_rel >= cv.EARLIEST_NS]
    warnings.extend(f"{c} gives a start before 2000; not used" for c, e in candidates if (c, e) not in usable)
    if not usable:
        raise ParameterError("start_ns", f"needed: {path} has no absolute time (no usable ms attribute on frames, "
                             "recDateMSecsSinceEpoch or recDate); expected the recording's start")
    clock, h.epoch0_ns = usable[0]
    if options.start_ns is not None and clock != "--start":
        warnings.append(f"start_ns ignored: the frames carry their own epoch time ({clock})")
    if clock.startswith("mvnx:recDate "):
        warnings.append(f"start time from recDate {subj['recDate']!r}, the recording PC's local time without a "
                        "time zone, read as UTC; set start_ns for the exact time")
    return clock


def _describe(path: Path, h: MvnxHeader, arrays: dict[str, NDArray], first: list[Frame],
              options: ConvertOptions) -> boundary.Facts:
    """The recording's facts but its blocks: the sensors and the descriptions; decides ``h``'s frame,
    acceleration source and clock."""
    warnings: list[str] = []
    subj = h.subject
    clock = _clock(path, h, first[0], options, warnings)

    detected = err = mag_mag = None  # heading frame from the magnetometer rotated into MVN's global frame
    if "sensorOrientation" in arrays and "sensorMagneticField" in arrays:
        m = arrays["sensorMagneticField"].reshape(-1, 3)
        with contextlib.suppress(ValueError):  # the field shows no heading
            detected, err = cv.detect_heading_frame(cv.quat_normalize(arrays["sensorOrientation"].reshape(-1, 4)), m)
            mag_mag = cv.robust_field_scale(m)
    h.frame, how = boundary.choose_frame(options, detected, "NWU", "MVN default: x = magnetic north, y = west, z = up")
    h.acc_from = next((e for e in ("sensorAcceleration", "sensorFreeAcceleration") if e in h.read), None)
    if h.acc_from == "sensorFreeAcceleration" and "sensorOrientation" not in h.read:
        warnings.append("sensorFreeAcceleration without sensorOrientation: cannot rebuild the sensor-frame "
                        "acceleration; no acc channel")
        h.acc_from = None
    channels = tuple(c for c, ok in (("acc", h.acc_from), ("gyr", "sensorAngularVelocity" in h.read),
                                     ("mag", "sensorMagneticField" in h.read)) if ok)
    has_q = "sensorOrientation" in h.read
    acc_note = {"sensorAcceleration": "sensorAcceleration (sensor frame, with gravity) as recorded",
                "sensorFreeAcceleration": f"rebuilt from sensorFreeAcceleration and sensorOrientation: "
                                          f"a_S = R_GS^T (a_free + {GRAVITY_REBUILD} m/s^2 * z_up)",
                None: "none"}[h.acc_from]
    sensors = [SensorInfo(
        name=sanitize_name(lab), product="Xsens MVN motion tracker", nominal_rate_hz=h.rate_hz, placement=lab,
        channels=channels, orientation_sources=("reference",) if has_q else (),
        extra={"kind": "imu", "mvn_label": lab, "acc_source": acc_note, "acc_rebuilt": h.acc_from ==
               "sensorFreeAcceleration", "mag_unit": "a.u. (MVN, ~1; kept as is)", "mag_scale": 1.0,
               "reference": "sensorOrientation (MVN fusion)" if has_q else None})
        for lab in (h.sensors if any(ELEMENTS[e][0] == "sensor" for e in h.read) else [])]
    sensors += [SensorInfo(
        name=SEGMENT_PREFIX + sanitize_name(lab), product="Xsens MVN body segment (biomechanical model)",
        nominal_rate_hz=h.rate_hz, placement=lab, channels=(), orientation_sources=("reference",),
        extra={"kind": "body-segment", "mvn_label": lab, "segment_id": sid,
               "reference": "segment orientation q_GB from MVN's body model (not a sensor)"})
        for lab, sid in ((h.segments or [(s, "") for s in h.segment_labels]) if "orientation" in h.read else [])]

    keep = options.keep_personal_metadata
    mvnx_meta: dict[str, Any] = {
        "mvnx_version": h.version, "mvn_version": h.mvn.get("version", ""), "mvn_build": h.mvn.get("build", ""),
        "frame_rate_hz": h.rate_hz, "segment_count": len(h.segment_labels), "sensor_count": len(h.sensors),
        "joint_count": h.joints,
        **{k: subj[k] for k in ("configuration", "userScenario", "processingQuality", "recDate",
                                "recDateMSecsSinceEpoch") if k in subj},
        "calibration_frames_skipped": dict(h.calibration),
        "elements_read": h.read, "elements_not_converted": [e for e in h.elements if e not in h.read],
        "gravity_rebuild_m_s2": GRAVITY_REBUILD if h.acc_from == "sensorFreeAcceleration" else None,
    }
    if keep:
        mvnx_meta.update(subject_label=subj.get("label", ""), originalFilename=subj.get("originalFilename", ""),
                         comments=h.comments)
    else:
        withheld = [k for k in ("label", "originalFilename") if subj.get(k)] + (["comment"] if h.comments else [])
        mvnx_meta["personal_metadata"] = (f"withheld: {', '.join(withheld)} (set keep_personal_metadata to keep them)"
                                          if withheld else "none found")
    return boundary.Facts(
        "mvnx", [path], sensors, (), {s.name: path for s in sensors},
        cv.check_log_time(h.epoch0_ns + int(round(h.time0_ms * 1e6)), "recording start"), clock,
        {"header": "none (MVN: x = magnetic north, y = west, z = up)", "detected": detected,
         "heading_error_deg": None if err is None else round(err, 2), "used": h.frame, "how": how,
         "assumed": how.startswith("assumed"), "mag_magnitude_au": mag_mag},
        warnings, subject=subj.get("label") if keep and subj.get("label") else "mvn", session=path.stem,
        extra={"mvnx": mvnx_meta, "time": "t0 + (index - index0)/frameRate when it matches the time attribute "
                                          "within 1 ms, else the time attribute (ms)",
               "ms_attribute_max_deviation_ms": None})


def _times(path: Path, frames: list[Frame], h: MvnxHeader, facts: boundary.Facts) -> NDArray[np.int64]:
    """The frames' times in ns: ``index / frameRate`` from the first frame where it agrees with the ``time``
    attribute (ms) within 1 ms, else ``time``; the largest deviation of the ``ms`` attribute is recorded."""
    index, time_ms, ms = (_attr(path, frames, k, k == "time") for k in ("index", "time", "ms"))
    far = np.flatnonzero(~(np.abs(time_ms * 1e6 + h.epoch0_ns) <= cv.LATEST_NS))
    if far.size:
        _bad_frame(path, frames, int(far[0]), f"attribute time={frames[int(far[0])][0].get('time')!r}: the time is "
                   f"outside {cv.TIME_RANGE_TEXT}; expected ms since the start")
    t = h.epoch0_ns + np.rint(time_ms * 1e6).astype(np.int64)
    if h.rate_hz and h.index0 is not None and not np.isnan(index).any():
        rel_ns = np.rint((index - h.index0) * (1e9 / h.rate_hz)).astype(np.int64)
        if np.all(np.abs(rel_ns / 1e6 + h.time0_ms - time_ms) <= 1.0 + 1e-6):
            t = h.epoch0_ns + int(round(h.time0_ms * 1e6)) + rel_ns
        elif not h.warned_index:
            h.warned_index = True
            facts.warnings.append("frame time attributes do not follow index/frameRate; used the time "
                                  "attribute (ms resolution) where they differ")
    if not np.isnan(ms).all():
        dev = float(np.nanmax(np.abs(ms - (h.epoch0_ns / 1e6 + time_ms))))
        prev = facts.extra.get("ms_attribute_max_deviation_ms") or 0.0
        facts.extra["ms_attribute_max_deviation_ms"] = round(max(prev, dev), 3)
    bad = np.flatnonzero(np.diff(t, prepend=t[0] - 1 if h.last is None else h.last[0]) <= 0)
    if bad.size:  # the frame before the first is the previous block's last
        i = int(bad[0])
        before = frames[i - 1][0] if i else h.last[1][0]  # type: ignore[index]
        _bad_frame(path, frames, i, f"time does not increase (previous frame index={before.get('index')} "
                   f"time={before.get('time')}); expected increasing frame times")
    h.last = (int(t[-1]), frames[-1])
    return t


def _blocks(path: Path, frames: Iterator[Frame], h: MvnxHeader, facts: boundary.Facts, block_s: float
            ) -> Iterator[Block]:
    """Blocks of ``block_s`` seconds of frames: each sensor's IMU and reference blocks, then the segments'."""
    per = boundary.seconds_per_block(h.rate_hz, block_s, 60.0)
    q_frame = cv.frame_to_enu(np.array([1.0, 0.0, 0.0, 0.0]), h.frame)  # sensor -> ENU = q_frame ⊗ q
    up = np.array([0.0, 0.0, GRAVITY_REBUILD])  # z is up in MVN's frame, whichever way x points
    while block := list(itertools.islice(frames, per)):
        arrays = _decode(path, block, h)
        t = _times(path, block, h, facts)
        q = cv.quat_normalize(arrays["sensorOrientation"]) if "sensorOrientation" in arrays else None
        acc = arrays.get("sensorAcceleration")  # read only when it is the acceleration's source
        if h.acc_from == "sensorFreeAcceleration":
            acc = cv.quat_rotate(cv.quat_conj(q), arrays["sensorFreeAcceleration"] + up)
        values = (acc, arrays.get("sensorAngularVelocity"), arrays.get("sensorMagneticField"),
                  None if q is None else cv.quat_mul(q_frame, q))  # each (frames, sensors, 3 or 4) or None
        rows = [(sanitize_name(lab), *(None if v is None else v[:, k] for v in values))
                for k, lab in enumerate(h.sensors)]
        if "orientation" in arrays:
            q_seg = cv.quat_mul(q_frame, cv.quat_normalize(arrays["orientation"]))
            rows += [(SEGMENT_PREFIX + sanitize_name(lab), None, None, None, q_seg[:, k])
                     for k, lab in enumerate(h.segment_labels)]
        yield from cut_blocks(t, t.size, rows)  # a sensor without IMU elements gives no IMU block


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
        frames = _iterparse(path, header)
        first = list(itertools.islice(frames, DETECT_FRAMES))
        if not first:
            raise InputFormatError(path, "no frame of type \"normal\"; expected recorded frames after the "
                                   "calibration frames")
        _layout(path, header)
        facts = _describe(path, header, _decode(path, first, header), first, options)
        facts.blocks = _blocks(path, itertools.chain(first, frames), header, facts, options.block_s)
        return boundary.build(facts, options)


register(MvnxConverter())
