"""Turning archives into Rerun recordings (``.rrd``): the whole ``gyrofree view`` job, streamed.

One pass over the whole span builds the overview (:mod:`toolkit.view.overview`); a second pass over the
full-rate window — ``--start/--end``, by default the first hour — logs signals, orientations, the body and
error timelines at full rate (3-D views decimated).  Everything is read from the archive block by block and
sent in bounded pieces, so memory does not grow with the recording's length.  With ``split="day"`` each UTC
day becomes one ``.rrd`` holding that day at full rate plus the overview of the whole recording.

Each ``.rrd`` is written under a temporary name (:mod:`toolkit.safe_output`) and all are renamed together
once every one is complete: a failure leaves none of them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from toolkit import __version__
from toolkit.archive.metadata import iso_from_ns
from toolkit.archive.reader import Archive
from toolkit.errors import ParameterError, UserError
from toolkit.metrics.orientation_error import error_angles
from toolkit.model import ImuBlock, OrientationBlock, sample_rate_hz
from toolkit.progress import Task
from toolkit.safe_output import Outputs
from toolkit.streams import Dropped, OrientationCursor, batch_imu, paired_orientations
from toolkit.thread_pool import available_cores
from toolkit.view.blueprint import Layout, build_blueprint
from toolkit.view.body import BodyStream, body_mapping, log_body_legend
from toolkit.view.colors import sensor_label, source_colors
from toolkit.view.error_timelines import ErrorStream, log_error_styles
from toolkit.view.events import log_event_blocks, log_gaps
from toolkit.view.gaps import GapTracker, period_ns
from toolkit.view.options import ViewOptions
from toolkit.view.orientation import OrientationStream, log_box_styles, log_world_legend
from toolkit.view.overview import Overview, auto_interval_ns, event_overview_path
from toolkit.view.rrd_budget import BYTES_PER_ROW, SizeEstimate, scalar_row, size_text
from toolkit.view.signals import QUANTITIES, log_signal_styles, log_signals

APPLICATION_ID = "gyrofree"
DAY_NS = 86_400 * 10**9
HOUR_NS = 3_600 * 10**9


def _options(options: ViewOptions | None, kw: dict[str, Any]) -> ViewOptions:
    opts = options or ViewOptions()
    unknown = set(kw) - {f.name for f in dataclasses.fields(ViewOptions)}
    if unknown:
        raise TypeError(f"unknown view option(s): {', '.join(sorted(unknown))}")
    return opts.replace(**kw) if kw else opts


def write_rrd(archive_paths: str | Path | Iterable[str | Path], rrd_path: str | Path,
              options: ViewOptions | None = None, **kw: Any) -> Path:
    """Write the Rerun recording of an archive; returns the ``.rrd`` path (the first day's with ``split="day"``).

    ``kw`` are :class:`ViewOptions` fields (``sensors=``, ``start_ns=``, ``end_ns=``, ``split=``, ...).
    """
    return write_rrds(archive_paths, rrd_path, options, **kw)[0]


def write_rrds(archive_paths: str | Path | Iterable[str | Path], rrd_path: str | Path,
               options: ViewOptions | None = None, **kw: Any) -> list[Path]:
    """Like :func:`write_rrd`, returning every file written (one per day with ``split="day"``)."""
    opts = _options(options, kw)
    with Archive(archive_paths) as archive:
        return ViewSession(archive, opts).write(Path(rrd_path))


def recording_span(archive: Archive, sensors: list[str]) -> tuple[int, int]:
    """``[first sample, last sample + 1)`` of the sensors, from the writer's statistics (MCAP log times are
    block starts, so the file's end time would cut the last block off)."""
    firsts = [archive.sensor_stats.get(s, {}).get("first_ns") for s in sensors]
    lasts = [archive.sensor_stats.get(s, {}).get("last_ns") for s in sensors]
    firsts = [int(x) for x in firsts if x is not None]
    lasts = [int(x) for x in lasts if x is not None]
    lo = min(firsts) if firsts else archive.start_ns
    hi = max(lasts) if lasts else archive.end_ns + archive.max_block_ns
    return lo, hi + 1


def day_rrd_name(path: Path, day_start_ns: int) -> Path:
    """``OUT.rrd`` -> ``OUT.20240131.rrd`` (UTC day)."""
    iso = iso_from_ns(day_start_ns)
    return path.with_name(f"{path.stem}.{iso[0:4]}{iso[5:7]}{iso[8:10]}{path.suffix}")


class ViewSession:
    """One archive, the chosen sensors and window: writes one or several ``.rrd`` files."""

    def __init__(self, archive: Archive, options: ViewOptions):
        self.archive, self.options = archive, options
        names = archive.sensor_names
        if options.sensors:
            missing = [s for s in options.sensors if s not in names]
            if missing:
                raise UserError(f"{archive.paths[0]}: no sensor {', '.join(missing)}; the archive has "
                                f"{', '.join(names)}")
            names = [s for s in names if s in options.sensors]
        self.sensors = names
        self.info = {s.name: s for s in archive.sensors}
        self.span = recording_span(archive, self.sensors)
        if options.split not in ("none", "day"):
            raise ParameterError("split", "expected none or day", options.split)
        channels = archive.channels()
        self.imu_channels = {s: [] for s in self.sensors}
        self.sources: dict[str, list[str]] = {s: [] for s in self.sensors}
        for c in channels:
            if c.sensor in self.sources and c.kind == "orientation":
                self.sources[c.sensor].append(c.source)
        all_sources = sorted({x for v in self.sources.values() for x in v})
        ref = options.reference
        self.source_order = ([ref] if ref in all_sources else []) + [x for x in all_sources if x != ref]
        if options.estimates is not None:
            unknown = [e for e in options.estimates if e not in all_sources]
            if unknown:
                raise UserError(f"{archive.paths[0]}: no orientation source {', '.join(unknown)}; the archive has "
                                f"{', '.join(all_sources) or 'none'}")
            self.estimates = list(options.estimates)
        else:
            self.estimates = [x for x in all_sources if x != ref]
        self.has_reference = ref in all_sources
        if not self.has_reference and ref != ViewOptions.reference:  # a reference named must be there
            raise UserError(f"{archive.paths[0]}: no orientation source {ref} to compare the estimates with; the "
                            f"archive has {', '.join(all_sources) or 'none'}")
        self.periods = {s: self._period(s) for s in self.sensors}
        self.mapping = body_mapping({s: self.info[s].placement for s in self.sensors})
        self.colors = source_colors(self.source_order, ref)
        """One colour per orientation source, used by every panel and the 3-D views."""
        self.labels = {s: sensor_label(s, self.info[s].placement) for s in self.sensors}
        self.stats: dict[str, Any] = {}

    # -- description ---------------------------------------------------------------------------------------
    def _period(self, sensor: str) -> int:
        rate = sample_rate_hz(self.info[sensor], self.archive.sensor_stats.get(sensor))
        if rate:
            return period_ns(np.empty(0, np.int64), rate)
        first = next(self.archive.iter_imu(sensor), None)
        return period_ns(first.t_ns) if first is not None else 0

    def _channels_of(self, sensor: str) -> list[str]:
        if not self.imu_channels[sensor]:
            declared = [c for c in self.info[sensor].channels if c in QUANTITIES]
            if not declared:
                b = next(self.archive.iter_imu(sensor), None)
                declared = [c for c in QUANTITIES if b is not None and getattr(b, c) is not None]
            self.imu_channels[sensor] = declared
        return self.imu_channels[sensor]

    def layout(self, window: tuple[int, int] | None = None, overview: Overview | None = None) -> Layout:
        return Layout(
            labels=self.labels,
            sources=self.source_order,
            event_paths=sorted(overview.events) if overview is not None else [],
            active_tab=self.options.first_tab,
            envelope_s=None if window is None or self.envelope_bin_ns(window) is None
            else self.envelope_bin_ns(window) / 1e9,
            sensors=self.sensors,
            channels={s: self._channels_of(s) for s in self.sensors},
            estimates=self.estimates,
            has_reference=self.has_reference,
            has_orientation=bool(self.source_order),
            has_body=bool(self.mapping) and bool(self.source_order),
            has_overview=self.options.overview,
            window=window,
            span=self.span,
        )

    def windows(self) -> list[tuple[int, int]]:
        """Full-rate windows, one per output file."""
        lo, hi = self.span
        if self.options.split == "day":
            s0 = (self.options.start_ns or lo) // DAY_NS * DAY_NS
            end = self.options.end_ns or hi
            return [(max(d, self.options.start_ns or lo), min(d + DAY_NS, end)) for d in range(s0, end, DAY_NS)]
        start = self.options.start_ns if self.options.start_ns is not None else lo
        end = self.options.end_ns if self.options.end_ns is not None else start + int(self.options.window_s * 1e9)
        if end <= start:
            raise ParameterError("end_ns", "must be after the start")
        if start >= hi or end <= lo:
            raise UserError(f"the window {iso_from_ns(start)} .. {iso_from_ns(end)} holds no data; the recording "
                            f"spans {iso_from_ns(lo)} .. {iso_from_ns(hi)}")
        return [(max(start, lo), min(end, hi))]

    # -- writing -------------------------------------------------------------------------------------------
    def envelope_bin_ns(self, window: tuple[int, int]) -> int | None:
        """The envelope bin for ``window`` (None: full rate), chosen by its length."""
        if (window[1] - window[0]) / 1e9 <= self.options.full_rate_max_s:
            return None
        return max(int(self.options.envelope_bin_s * 1e9), 1)

    def estimate(self, window: tuple[int, int]) -> SizeEstimate:
        """Rows and bytes the ``.rrd`` of ``window`` will hold (see :mod:`toolkit.view.rrd_budget`)."""
        est = SizeEstimate()
        dur = (window[1] - window[0]) / 1e9
        env = self.envelope_bin_ns(window)
        per_s = {s: (1e9 / self.periods[s] if self.periods[s] else 0.0) for s in self.sensors}
        chans = {s: len(self._channels_of(s)) for s in self.sensors}
        n_est = {s: sum(1 for e in self.estimates if e in self.sources[s]) if self.has_reference
                 and self.options.reference in self.sources[s] else 0 for s in self.sensors}
        n_src = {s: len([x for x in self.source_order if x in self.sources[s]]) for s in self.sensors}
        rates = sorted({round(r, 3) for r in per_s.values()})
        rate_txt = f"{rates[0]:g} Hz" if len(rates) == 1 else "their rates"
        n = len(self.sensors)
        if env is None:
            samples = {s: math.ceil(per_s[s] * dur) for s in self.sensors}  # samples in the window at full rate
            est.add("signals", sum(chans[s] * samples[s] for s in self.sensors), BYTES_PER_ROW["scalar3"],
                    f"{n} sensors' {sum(chans.values())} channels × {dur:,.0f} s × {rate_txt}")
            est.add("errors", sum(3 * n_est[s] * samples[s] for s in self.sensors), BYTES_PER_ROW["scalar1"],
                    f"{sum(n_est.values())} estimate series × 3 angles × {dur:,.0f} s × {rate_txt}")
            box_rate = {s: min(per_s[s], self.options.orientation_rate_hz) for s in self.sensors}
            body_rate = self.options.body_rate_hz
        else:
            bins = math.ceil(dur / (env / 1e9))
            est.add("signals", sum(chans[s] for s in self.sensors) * bins, BYTES_PER_ROW["scalar9"],
                    f"{sum(chans.values())} channels × {bins:,.0f} bins of {env / 1e9:g} s")
            est.add("errors", sum(3 * n_est[s] for s in self.sensors) * bins, BYTES_PER_ROW["scalar3"],
                    f"{sum(n_est.values())} estimate series × 3 angles × {bins:,.0f} bins")
            box_rate = {s: 1e9 / env for s in self.sensors}
            body_rate = 1e9 / env
        est.add("3-D boxes", sum(n_src[s] * math.ceil(box_rate[s] * dur) for s in self.sensors),
                BYTES_PER_ROW["transform"],
                f"{sum(n_src.values())} boxes × {dur:,.0f} s × their display rate")
        if self.mapping and self.source_order:
            est.add("body", len(self.source_order) * math.ceil(body_rate * dur), BYTES_PER_ROW["body"],
                    f"{len(self.source_order)} figures × {dur:,.0f} s × {body_rate:g} Hz")
        if self.options.overview:
            span_ns = self.span[1] - self.span[0]
            interval = int(self.options.overview_interval_s * 1e9) if self.options.overview_interval_s \
                else auto_interval_ns(max(span_ns, 1))
            bins = -(-span_ns // interval)
            series = sum(1 + chans[s] + 3 * n_est[s] for s in self.sensors)
            est.add("overview", series * bins, scalar_row(3), f"{series} series × {bins:,} bins")
        return est

    def check_budget(self, path: Path, window: tuple[int, int]) -> SizeEstimate:
        """Refuse (before anything is written) a file whose estimate exceeds ``max_rrd_bytes``."""
        est = self.estimate(window)
        limit = self.options.max_rrd_bytes
        if limit is not None and est.file_bytes > limit:
            raise UserError(f"{path}: the recording would be about {size_text(est.file_bytes)}, over its size "
                            f"budget of {size_text(limit)} (max_rrd_bytes): {est.explain()}. Nothing was "
                            "written; choose a shorter window (start_ns/end_ns, window_s), fewer sensors or "
                            "estimates, envelopes for shorter windows (full_rate_max_s), or a larger "
                            "max_rrd_bytes")
        return est

    def write(self, rrd_path: Path) -> list[Path]:
        windows = self.windows()
        paths = [rrd_path] if self.options.split == "none" else [day_rrd_name(rrd_path, w[0]) for w in windows]
        outputs = Outputs(force=self.options.force, inputs=self.archive.paths, text_names=True)
        for p in paths:
            outputs.check(p)
        self.stats["files"] = {}
        for p, w in zip(paths, windows, strict=True):
            env = self.envelope_bin_ns(w)
            self.stats["files"][str(p)] = {"estimated_bytes": int(self.check_budget(p, w).file_bytes),
                                           "resolution": "full rate" if env is None else f"{env / 1e9:g}-s envelopes"}
        overview = self.build_overview() if self.options.overview else None
        with outputs:
            for p, w in zip(paths, windows, strict=True):
                self._write_one(p, outputs.reserve(p), w, overview)
        return paths

    def _write_one(self, path: Path, tmp: Path, window: tuple[int, int],
                   overview: tuple[Overview, dict] | None) -> None:
        info = self.archive.info
        rid = f"{info.subject}-{info.session or 'session'}-{info.start_ns or self.span[0]}"
        if self.options.split == "day":
            rid += f"-{iso_from_ns(window[0])[:10]}"
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid, send_properties=False)
        check_room(path, tmp)
        try:
            layout = self.layout(window, overview[0] if overview is not None else None)
            rec.save(tmp, default_blueprint=build_blueprint(layout))
            self._log_description(rec, window, overview)
            if overview is not None:
                ov, gaps = overview
                ov.log(rec, self.options.rows_per_send, self.colors)
                log_gaps(rec, "/overview/gaps", gaps, self.options.rows_per_send)
            dur = (window[1] - window[0]) / 1e9
            total = sum(int(dur * 1e9 / self.periods[s]) * (1 + len(self.sources[s]))
                        for s in self.sensors if self.periods[s])
            with self.options.progress.task(f"window {iso_from_ns(window[0])[:19]}", total=total or None,
                                            unit="samples") as task:
                self._log_window(rec, window, task)
            log_event_blocks(rec, self.archive.iter_events(), self.options.rows_per_send)
            rec.flush()
            rec.disconnect()
            check_complete(path, tmp)
        except RuntimeError as e:
            # Rerun's file writer runs on its own thread; a failed write (a full disk, a file-size limit)
            # surfaces here as "File-writer thread shut down prematurely".
            _disconnect(rec)
            if "writ" not in str(e).lower():
                raise
            raise UserError(f"{path}: writing the recording failed ({e}); is the disk full? Nothing was "
                            "written there and an existing file is untouched") from None
        except BaseException:
            _disconnect(rec)
            raise


    def _log_description(self, rec: rr.RecordingStream, window: tuple[int, int],
                         overview: tuple[Overview, dict] | None) -> None:
        info = self.archive.info
        start = info.start_ns or self.span[0]
        rec.send_recording_name(" ".join(x for x in (info.subject, info.session) if x) or "gyrofree")
        rec.send_recording_start_time_nanos(int(start))
        props: dict[str, Any] = {
            "subject": info.subject, "session": info.session, "start_time": iso_from_ns(start),
            "end_time": iso_from_ns(self.span[1]), "clock_source": info.clock_source, "frame": info.frame,
            "converter": f"{info.converter} {info.converter_version}".strip(),
            "sources": [s.name for s in info.sources], "archives": [p.name for p in self.archive.paths],
            "window_start": iso_from_ns(window[0]), "window_end": iso_from_ns(window[1]),
            "reference": self.options.reference if self.has_reference else "", "estimates": self.estimates,
            "viewer": f"gyrofree {__version__}",
        }
        if overview is not None:
            props["overview_interval_s"] = overview[0].interval / 1e9
        rec.send_property("recording", rr.AnyValues(**_clean(props)))
        for s in self.sensors:
            si, st = self.info[s], self.archive.sensor_stats.get(s, {})
            seg = next((k for k, v in self.mapping.items() if v == s), "")
            props = {
                "device_id": si.device_id, "product": si.product, "firmware": si.firmware,
                "nominal_rate_hz": si.nominal_rate_hz, "observed_rate_hz": st.get("observed_rate_hz"),
                "placement": si.placement, "body_segment": seg, "channels": list(si.channels),
                "orientation_sources": self.sources[s], "samples": st.get("samples"), "gaps": st.get("gaps"),
                "gap_total_s": st.get("gap_total_s"),
                "samples_not_advancing": self.stats.get("dropped_samples", {}).get(s),
            }
            rec.send_property(f"sensor.{s}", rr.AnyValues(**_clean(props)))

    def build_overview(self) -> tuple[Overview, dict[str, tuple[np.ndarray, np.ndarray, int]]]:
        """Stream the whole span once into envelopes; returns it with the gaps of every sensor."""
        ov = Overview(self.span[0], self.span[1],
                      int(self.options.overview_interval_s * 1e9) if self.options.overview_interval_s else None)
        gaps: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        self.stats["overview_gaps"] = {}
        for ev in self.archive.iter_events():
            if not ev.sensor or ev.sensor in self.sensors:
                ov.add_intervals(event_overview_path(ev.sensor, ev.track), ev.start_ns, ev.end_ns)
        n_est = {s: sum(1 for e in self.estimates if e in self.sources[s])
                 if self.has_reference and self.options.reference in self.sources[s] else 0 for s in self.sensors}
        total = sum(self._samples(s) * (1 + n_est[s]) for s in self.sensors)
        with self.options.progress.task("overview", total=total or None, unit="samples") as task:
            self._overview_pass(ov, gaps, task)
        return ov, gaps

    def _samples(self, sensor: str) -> int:
        return int(self.archive.sensor_stats.get(sensor, {}).get("samples") or 0)

    def _overview_pass(self, ov: Overview, gaps: dict[str, tuple[np.ndarray, np.ndarray, int]], task: Task) -> None:
        """Every sensor's envelopes, gaps and dropped samples.  The sensors are independent, so with two cores
        they are read on threads at once (each on its own open of the archive: a file handle is not shared
        between threads; the decoding, decompression and folds release the GIL); their results are merged in
        sensor order, so the overview is the same whatever the number of threads."""
        lock = threading.Lock()

        def advance(n: int) -> None:
            with lock:
                task.advance(n)

        workers = min(available_cores(), len(self.sensors))
        if workers < 2:
            parts = [self._sensor_overview(self.archive, s, ov.part(), advance) for s in self.sensors]
        else:
            with ThreadPoolExecutor(workers, thread_name_prefix="gyrofree-overview") as pool:
                futures = [pool.submit(self._sensor_overview_opened, s, ov.part(), advance) for s in self.sensors]
                try:
                    parts = [f.result() for f in futures]
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
        for s, (part, sensor_gaps, count, dropped) in zip(self.sensors, parts, strict=True):
            ov.merge(part)
            gaps[s] = sensor_gaps
            self.stats["overview_gaps"][s] = count
            self.stats.setdefault("dropped_samples", {})[s] = dropped

    def _sensor_overview_opened(self, s: str, ov: Overview, advance: Callable[[int], None]) -> tuple[
            Overview, tuple[np.ndarray, np.ndarray, int], int, int]:
        with Archive(self.archive.paths) as archive:
            return self._sensor_overview(archive, s, ov, advance)

    def _sensor_overview(self, archive: Archive, s: str, ov: Overview, advance: Callable[[int], None]) -> tuple[
            Overview, tuple[np.ndarray, np.ndarray, int], int, int]:
        """One sensor's part of the overview (into ``ov``), its gaps, gap count and samples dropped."""
        per = self.periods[s]
        tracker = GapTracker(per, int(self.options.min_gap_event_s * 1e9))
        dropped = Dropped()
        for b in batch_imu(archive.iter_imu(s, per_chunk=True), dropped=dropped):
            tracker.push(b.t_ns)
            advance(len(b))
            if per:
                ov.add_samples(f"/overview/coverage/{s}", b.t_ns, 1e9 / per)
            for ch in QUANTITIES:
                v = getattr(b, ch)
                if v is not None:
                    ov.add_norms(f"/overview/signals/{s}/{ch}_norm", b.t_ns, v)
        before, after = tracker.gaps()
        if self.has_reference and self.options.reference in self.sources[s]:
            for e in self.estimates:
                if e not in self.sources[s]:
                    continue
                pairs = paired_orientations(archive.iter_orientation(s, e, per_chunk=True),
                                            archive.iter_orientation(s, self.options.reference, per_chunk=True))
                for t, q_est, q_ref in pairs:
                    advance(t.size)
                    tot, head, inc = error_angles(q_est, q_ref)
                    for part, ang in (("total", tot), ("heading", head), ("inclination", inc)):
                        ov.add(f"/overview/errors/{s}/{e}/{part}", t, np.degrees(ang))
        return ov, (before, after, per), tracker.count, dropped.samples

    def _chunks(self, start: int, end: int) -> Iterable[tuple[int, int]]:
        step = max(int(self.options.chunk_s * 1e9), 1)
        for c0 in range(int(start), int(end), step):
            yield c0, min(c0 + step, int(end))

    def _log_window(self, rec: rr.RecordingStream, window: tuple[int, int], task: Task) -> None:
        w0, w1 = window
        rows = self.options.rows_per_send
        counts: dict[str, Any] = {}
        gaps: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        env = self.envelope_bin_ns(window)
        box_rate = self.options.orientation_rate_hz if env is None else 1e9 / env
        body_rate = self.options.body_rate_hz if env is None else 1e9 / env
        for s in self.sensors:
            chans = self._channels_of(s)
            log_signal_styles(rec, s, chans, envelopes=env is not None)
            tracker = GapTracker(self.periods[s])

            def tracked(blocks: Iterable[ImuBlock], tracker: GapTracker = tracker) -> Iterable[ImuBlock]:
                for b in blocks:
                    tracker.push(b.t_ns)
                    task.advance(len(b))
                    yield b

            counts[s] = log_signals(rec, s, tracked(batch_imu(self.archive.iter_imu(s, w0, w1, per_chunk=True))),
                                    self.periods[s], rows, env)
            gaps[s] = (*tracker.gaps(), self.periods[s])
        log_gaps(rec, "/events/gaps", gaps, rows)

        boxes: dict[tuple[str, str], OrientationStream] = {}
        errs: dict[tuple[str, str], ErrorStream] = {}
        if self.source_order:
            log_world_legend(rec, [self.labels[s] for s in self.sensors], self.source_order, self.colors)
        for i, s in enumerate(self.sensors):
            for j, src in enumerate(self.source_order):
                if src in self.sources[s]:
                    log_box_styles(rec, src, s, self.colors[src])
                    boxes[(s, src)] = OrientationStream(rec, src, j, s, i, box_rate, rows,
                                                        start_ns=w0)
            if self.has_reference and self.options.reference in self.sources[s]:
                for e in self.estimates:
                    if e in self.sources[s]:
                        log_error_styles(rec, s, e, self.colors[e], envelopes=env is not None)
                        errs[(s, e)] = ErrorStream(rec, s, e, self.periods[s], rows, env)
        bodies = {}
        if self.mapping and self.source_order:
            log_body_legend(rec, self.source_order, self.colors)
            for j, src in enumerate(self.source_order):
                bodies[src] = BodyStream(rec, src, j, self.mapping, self.colors[src], body_rate,
                                         rows)
        cursors = {(s, src): OrientationCursor(self.archive.iter_orientation(s, src, w0, w1, per_chunk=True), s, src)
                   for s in self.sensors for src in self.source_order if src in self.sources[s]}
        for c0, c1 in self._chunks(w0, w1):
            got: dict[tuple[str, str], OrientationBlock] = {}
            for key, cursor in cursors.items():
                b = cursor.take_until(c1)
                if b is not None:
                    got[key] = b
                    boxes[key].push(b)
                    task.advance(len(b))
            for (s, e), stream in errs.items():
                if (s, e) in got and (s, self.options.reference) in got:
                    stream.push(got[(s, e)], got[(s, self.options.reference)])
            for src, body in bodies.items():
                body.push(c0, c1, {s: (got[(s, src)].t_ns, got[(s, src)].q, self.periods[s])
                                   for s in self.mapping.values() if (s, src) in got})
        for st in boxes.values():
            st.flush()
        self.stats["window_rows"] = {
            "signals": counts,
            "orientation": {f"{s}/{src}": st.rows_sent for (s, src), st in boxes.items()},
            "errors": {f"{s}/{e}": st.close() for (s, e), st in errs.items()},
            "body": {src: b.rows_sent for src, b in bodies.items()},
            "gaps": {s: int(g[0].size) for s, g in gaps.items()},
        }


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    """Drop empty values (AnyValues cannot hold None) and make lists of strings."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if v is None or v == "" or v == []:
            continue
        out[k] = [str(x) for x in v] if isinstance(v, (list, tuple)) else v
    return out


def _disconnect(rec: rr.RecordingStream) -> None:
    try:
        rec.disconnect()
    except RuntimeError:
        pass  # already failing: the temporary is removed by the caller


MIN_ROOM = 1024 * 1024
"""Bytes that must be free (and allowed by a file-size limit) before an ``.rrd`` is started: Rerun's file
sink hangs when its very first write fails."""
_RRD_END = b"RRF2FOOT"
"""How an ``.rrd`` written with its footer ends (then a 4-byte version); Rerun logs a failed write (a full
disk) but still returns normally, leaving a file cut short."""


def check_room(path: Path, tmp: Path) -> None:
    """Refuse to start an ``.rrd`` on a disk (or under a file-size limit) with less than :data:`MIN_ROOM`."""
    import resource

    st = os.statvfs(tmp)
    free = st.f_bavail * st.f_frsize
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    room = min(free, soft if soft != resource.RLIM_INFINITY else free)
    if room < MIN_ROOM:
        raise UserError(f"{path}: only {room // 1024} KiB can be written there (a full disk or a file-size "
                        "limit); nothing was written")


def check_complete(path: Path, tmp: Path) -> None:
    """Refuse an ``.rrd`` that does not end with Rerun's footer: a write failed on the way (a full disk)."""
    with open(tmp, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 12))
        tail = f.read()
    if len(tail) < 12 or tail[:8] != _RRD_END:
        raise UserError(f"{path}: writing the recording failed (it was cut short at {size} bytes: is the disk "
                        "full?); nothing was written there and an existing file is untouched")
