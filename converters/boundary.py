"""The boundary every conversion passes: one home for the policy that turns a format's facts into a recording.

A format module parses its files and reports what it found: sensors and their columns, and evidence about
the rate, the clock and the heading convention.  This module decides, the same way for every format:

* **frame** (:func:`choose_frame`): ``global_frame`` (``--global-frame``, checked here) wins, else the heading
  convention detected from the data, else the format's documented default, recorded as assumed;
* **clock** (:func:`start_time`): ``start_ns`` (``--start``) wins, else the format's own absolute time, else
  the format's documented fallback date, with a warning when the format asks for one; every start must lie
  in :data:`toolkit.conventions.TIME_RANGE_TEXT`;
* **rates** (:func:`check_rate`): refused outside :data:`toolkit.limits.RATE_HZ`;
* **placement** (:func:`apply_placement`): the ``placement`` file (OpenSense ``myIMUMappings.xml`` or TOML),
  or an OpenSense mapping beside the inputs, sets each sensor's body segment;
* **names** (:func:`sensor_name`): free text becomes a topic segment (:func:`toolkit.archive.topics.
  sanitize_name`);
* **samples** (:func:`guarded`): each sensor's time must increase strictly; rows that do not are dropped,
  counted and warned about, and a stream that would lose most of its rows is refused; the doubts of
  :class:`converters.quality.QualityMonitor` (NaN runs, values out of range) become warnings;
* **metadata** (:func:`build`): the recording's description with converter, version and sources.

A format's ``convert`` ends in :func:`build`, handing over its :class:`Facts`; the rest is done here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from converters import placement as placement_mod
from converters import quality
from converters.registry import ConvertOptions, source_file
from toolkit import __version__
from toolkit.archive.topics import sanitize_name
from toolkit.conventions import GLOBAL_FRAMES, TIME_RANGE_TEXT, check_log_time, detect_heading_frame, increasing_mask
from toolkit.errors import InputFormatError, ParameterError
from toolkit.limits import RATE_HZ
from toolkit.model import Block, ImuBlock, OrientationBlock, Recording, RecordingInfo, SensorInfo, SourceFile

INT64_MAX = (1 << 63) - 1


def frame_override(options: ConvertOptions) -> str | None:
    """``global_frame`` upper-cased, or None when not given; a UserError for a frame that is not one of ours."""
    if not options.global_frame:
        return None
    frame = options.global_frame.strip().upper()
    if frame not in GLOBAL_FRAMES:
        raise ParameterError("global_frame", f"expected one of {', '.join(GLOBAL_FRAMES)}", options.global_frame)
    return frame


def choose_frame(options: ConvertOptions, detected: str | None, default: str, default_note: str
                 ) -> tuple[str, str]:
    """The export's global frame and how it was chosen: the override, else ``detected``, else ``default``."""
    if override := frame_override(options):
        return override, "global_frame"
    return (detected, "detected") if detected else (default, f"assumed ({default_note})")


def start_time(options: ConvertOptions, found: tuple[int, str] | None, fallback_ns: int, fallback_clock: str,
               warnings: list[str], warning: str | None = None, what: str = "recording start") -> tuple[int, str]:
    """``(start ns, clock source)``: ``start_ns`` (``--start``), else the file's own ``(ns, source)``, else the
    documented fallback (``warning`` appended to ``warnings`` when given)."""
    if options.start_ns is not None:
        return check_log_time(options.start_ns, parameter="start_ns"), "--start"
    if found is not None:
        return check_log_time(found[0], what), found[1]
    if warning:
        warnings.append(warning)
    return check_log_time(fallback_ns, what), fallback_clock


def detect_heading(q: NDArray, mag: NDArray) -> tuple[str, float] | None:
    """The heading convention the samples show and its deviation (deg)
    (:func:`toolkit.conventions.detect_heading_frame`), or None when they cannot show one (no sample with an
    orientation and a field, or a field without a horizontal direction)."""
    try:
        return detect_heading_frame(q, mag)
    except ValueError:
        return None


def check_rate(rate_hz: float | None, path: object, what: str = "sample rate", line: int | None = None
               ) -> float | None:
    """``rate_hz`` when inside :data:`toolkit.limits.RATE_HZ` (None passes); an InputFormatError saying the range."""
    if rate_hz is None:
        return None
    if not RATE_HZ.holds(float(rate_hz)):
        raise InputFormatError(path, f"{what} {rate_hz!r} Hz: expected a rate {RATE_HZ.text()}", line=line)
    return float(rate_hz)


def time_to_ns(values: NDArray, factor: float, path: object, line_of: Callable[[int], int], column: object = None,
               offset_ns: int | None = None) -> NDArray[np.int64]:
    """Time values in a unit of ``factor`` ns (+ ``offset_ns``) -> int64 ns, exact for large epoch values (whole
    and fractional parts apart).  Refuses empty cells and values that int64 ns cannot hold and, with
    ``offset_ns``, results past int64 ns; the message names the line (``line_of(i)``: the file line of value
    ``i``)."""
    v = np.asarray(values)
    with np.errstate(invalid="ignore", over="ignore"):
        approx = v.astype(np.float64) * factor
        bad = ~np.isfinite(approx) | (np.abs(approx) > INT64_MAX / 2)
        if offset_ns is not None:
            bad |= np.abs(approx + offset_ns) > INT64_MAX * (1 - 1e-12)  # rows before the start are the guard's
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        found = "an empty cell" if np.isnan(approx[i]) else repr(v[i].item())
        raise InputFormatError(path, f"expected a time within {TIME_RANGE_TEXT} (int64 nanoseconds), found "
                               f"{found}" + ("" if offset_ns is None else " (relative to the start)"),
                               line=line_of(i), column=column)
    if v.dtype.kind == "i":
        t = v.astype(np.int64) * np.int64(round(factor))
    else:
        whole = np.floor(v)
        t = whole.astype(np.int64) * np.int64(round(factor)) + np.rint((v - whole) * factor).astype(np.int64)
    return t if offset_ns is None else t + np.int64(offset_ns)


def sensor_name(text: str, fallback: str = "sensor") -> str:
    """A topic segment for a sensor from free text (a label, a file-name prefix, a device tag)."""
    name = sanitize_name(text) if text.strip("_ ") else fallback
    return fallback if name == "unnamed" else name


def apply_placement(sensors: list[SensorInfo], paths: list[Path], options: ConvertOptions,
                    warnings: list[str]) -> None:
    """Set the body segment of every sensor the placement mapping names (by device id or name): the
    ``placement`` file, else an OpenSense mapping beside the inputs (when it is for their trial)."""
    if (found := options.placement or placement_mod.find_next_to(paths)) is None:
        return
    mapping = placement_mod.read_placement(found)
    if options.placement is None and mapping.trial_prefix and not all(p.name.startswith(mapping.trial_prefix)
                                                                      for p in paths):
        warnings.append(f"{found.name} next to the inputs is for trial {mapping.trial_prefix!r}; not applied")
        return
    for s in sensors:
        if segment := mapping.segment_for(s.device_id, s.name):
            s.placement = segment
            s.extra["placement_source"] = mapping.source
            if model := mapping.model_names.get(s.device_id.upper()) or mapping.model_names.get(s.name.upper()):
                s.extra["opensense_name_in_model"] = model
    if options.placement is not None and not any(s.extra.get("placement_source") for s in sensors):
        warnings.append(f"{mapping.source} names none of the sensors {', '.join(s.name for s in sensors)}")


@dataclass
class Facts:
    """What a format found in its files, with the clock and frame it settled by :func:`start_time` and
    :func:`choose_frame`: everything :func:`build` needs to make the recording."""

    converter: str
    inputs: list[Path]
    """The data files (a placement mapping is looked for beside them)."""
    sensors: list[SensorInfo]
    blocks: Iterable[Block]
    """Streamed lazily, each sensor's in time order; a generator may still add to ``warnings``."""
    files: dict[str, Path]
    """Sensor name -> the file its rows come from (for messages)."""
    start_ns: int
    clock_source: str
    source_frame: dict[str, Any]
    warnings: list[str]
    session: str = ""
    subject: str = "subject"
    """The subject when ``options.subject`` is not given."""
    extra: dict[str, Any] = field(default_factory=dict)
    other_sources: list[Path] = field(default_factory=list)
    """Files besides the inputs recorded as sources (a column mapping)."""
    sources: list[SourceFile] | None = None
    """The sources as the format describes them (its sha256 filled while streaming); None: each input's and
    other source's name, size and sha256 read here."""


def build(facts: Facts, options: ConvertOptions) -> Recording:
    """The recording of a format's facts: the placement applied to its sensors, its description (subject,
    ``options.subject`` first; converter, version, sources) and its blocks passed through :func:`guarded`."""
    apply_placement(facts.sensors, facts.inputs, options, facts.warnings)
    sources = facts.sources if facts.sources is not None else [
        source_file(Path(p)) for p in [*facts.inputs, *facts.other_sources]]
    info = RecordingInfo(subject=sanitize_name(options.subject or facts.subject), converter=facts.converter,
                         converter_version=__version__, sources=sources, warnings=facts.warnings,
                         session=facts.session, start_ns=facts.start_ns, clock_source=facts.clock_source,
                         source_frame=facts.source_frame, extra=facts.extra)
    return Recording(info, facts.sensors, guarded(facts.blocks, facts.sensors, facts.warnings, facts.files))


def guarded(blocks: Iterable[Block], sensors: list[SensorInfo], warnings: list[str], files: dict[str, Path]
            ) -> Iterator[Block]:
    """``blocks`` with each sensor's time made strictly increasing, and the doubts about them as warnings.

    Rows at or before the latest earlier time of their stream (sensor, and orientation source) are dropped,
    never reordered; at the end, the counts go into ``SensorInfo.extra["dropped_non_increasing_time_rows"]``
    and a warning.  When more rows were dropped than kept, the stream is refused (an InputFormatError).
    """
    by_name = {s.name: s for s in sensors}
    last: dict[tuple[str, str], int] = {}
    kept: Counter[str] = Counter()
    dropped: Counter[str] = Counter()
    monitors: dict[str, quality.QualityMonitor] = {}
    for block in blocks:
        if isinstance(block, ImuBlock | OrientationBlock):
            key = (block.sensor, block.source if isinstance(block, OrientationBlock) else "")
            keep = increasing_mask(block.t_ns, last.get(key))
            n_drop = int(block.t_ns.size - np.count_nonzero(keep))
            if n_drop:
                block = replace(block, **{k: v[keep] for k, v in vars(block).items() if isinstance(v, np.ndarray)})
            if key[1] == "":
                dropped[block.sensor] += n_drop
                kept[block.sensor] += int(block.t_ns.size)
            if block.t_ns.size == 0:
                continue
            last[key] = int(block.t_ns[-1])
            if isinstance(block, ImuBlock):
                mon = monitors.get(block.sensor) or monitors.setdefault(block.sensor,
                                                                        quality.QualityMonitor(block.sensor))
                mon.update(block.t_ns, block.acc, block.gyr, block.mag)
        yield block
    for name, n in (+dropped).items():  # the sensors that dropped rows
        where = files.get(name) or f"sensor {name}"
        total = n + kept[name]
        check_time_order(where, name, n, kept[name])
        warnings.append(f"{Path(where).name}: {n} of {total} rows of sensor {name} dropped: their time does not come "
                        "later than the rows before them (repeated or going back; never reordered)")
        if name in by_name:
            by_name[name].extra["dropped_non_increasing_time_rows"] = n
    for mon in monitors.values():
        warnings.extend(mon.warnings())


def check_time_order(where: object, sensor: str, dropped: int, kept: int) -> None:
    """Refuse a sensor's stream that dropped more rows than it kept because their time (or counter) did not come
    later than the rows before them: a reversed or unsorted file, not a few late rows (an InputFormatError)."""
    if dropped > kept:
        raise InputFormatError(where, f"{dropped} of {dropped + kept} rows of sensor {sensor} do not come later than "
                               "the rows before them (time repeats or goes back); expected increasing time. Is the "
                               "file sorted by time?")


def seconds_per_block(rate_hz: float | None, block_s: float, default_hz: float) -> int:
    """Rows per archive block of ``block_s`` seconds at ``rate_hz`` (``default_hz`` when unknown)."""
    return max(1, int(round((rate_hz or default_hz) * block_s)))

