"""Evaluate the orientation estimates of an archive against its reference, streaming through it.

For each sensor with a ``orientation/<reference>`` channel and each estimate channel of that sensor, the
estimate and the reference are paired on **equal timestamps** (an estimator writes one quaternion per IMU
sample and converters put the reference on the same clock; samples present in only one of the two are not
scored), the movement mask (event track ``movement``, of the sensor or recording-wide) selects the
scored samples when the archive has one, and :class:`~toolkit.metrics.summary.OrientationStats`
accumulates the measures.  Pairs are handed on in chunks of ``chunk_s`` seconds, so memory stays bounded
by a chunk whatever the recording's length.

With ``align="heading"`` a constant heading offset between the reference's global frame and magnetic north
is estimated per sensor and estimate over the scored samples (a first pass,
:mod:`toolkit.metrics.heading_alignment`) and removed from the reference before scoring (a second pass);
the offset is reported as ``heading_offset_deg``.  Optical and MVN references are not aligned to north.

The result also holds a coarse timeline of the error per sensor and estimate (RMS total error per bin of
the recording's span / ``timeline_bins``) for plots.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolkit.archive.reader import Archive
from toolkit.errors import ParameterError, UserError
from toolkit.metrics.heading_alignment import HeadingOffset, align_heading
from toolkit.metrics.orientation_error import error_angles
from toolkit.metrics.summary import OrientationStats, combine, in_intervals
from toolkit.model import sample_rate_hz
from toolkit.streams import paired_orientations

MOVEMENT_TRACK = "movement"
ALIGNMENTS = ("none", "heading")
"""What ``evaluate_archive(align=...)`` can remove from the reference before scoring."""


@dataclass
class Timeline:
    """RMS total error (degrees) per time bin; NaN where a bin has no scored sample."""

    bin_s: float
    t0_ns: int
    sq: NDArray[np.float64]
    n: NDArray[np.float64]

    def add(self, t_ns: NDArray[np.int64], err_rad: NDArray[np.float64]) -> None:
        i = ((t_ns - self.t0_ns) // int(self.bin_s * 1e9)).astype(np.int64)
        i = np.clip(i, 0, self.sq.size - 1)
        self.sq += np.bincount(i, weights=err_rad ** 2, minlength=self.sq.size)
        self.n += np.bincount(i, minlength=self.sq.size)

    def as_dict(self) -> dict[str, Any]:
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.degrees(np.sqrt(self.sq / self.n))
        t = (np.arange(self.sq.size) + 0.5) * self.bin_s
        return {"bin_s": self.bin_s, "t_s": t.tolist(),
                "total_deg": [None if not np.isfinite(v) else float(v) for v in rms]}


@dataclass
class Evaluation:
    """Measures per sensor and estimate, pooled per estimate, and error timelines."""

    reference: str
    estimates: list[str]
    movement_mask: bool
    align: str = "none"
    sensors: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    overall: dict[str, dict[str, Any]] = field(default_factory=dict)
    timelines: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    source: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"reference": self.reference, "estimates": self.estimates, "movement_mask": self.movement_mask,
                "align": self.align, "inputs": self.source, "sensors": self.sensors, "overall": self.overall,
                "timelines": self.timelines}


def movement_intervals(archive: Archive) -> dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]]:
    """Movement intervals per sensor name ('' for recording-wide ones)."""
    out: dict[str, tuple[list[NDArray[np.int64]], list[NDArray[np.int64]]]] = {}
    for ev in archive.iter_events(MOVEMENT_TRACK):
        s, e = out.setdefault(ev.sensor, ([], []))
        s.append(ev.start_ns)
        e.append(ev.end_ns)
    return {k: (np.concatenate(s), np.concatenate(e)) for k, (s, e) in out.items()}


def _scored_pairs(archive: Archive, sensor: str, name: str, reference: str, chunk: int,
                  starts: NDArray[np.int64] | None, ends: NDArray[np.int64] | None) -> Iterator[
        tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]]:
    """``(t, q_est, q_ref, scored)`` chunks of the estimate ``name`` paired with the reference of ``sensor``;
    ``scored`` is the movement mask (all True without one)."""
    for t, qe, qr in paired_orientations(archive.iter_orientation(sensor, name),
                                         archive.iter_orientation(sensor, reference), chunk):
        yield t, qe, qr, (in_intervals(t, starts, ends) if starts is not None else np.ones(t.size, dtype=bool))


def evaluate_archive(archive: Archive, reference: str = "reference", estimates: list[str] | None = None,
                     max_lag_s: float = 0.5, chunk_s: float = 300.0, timeline_bins: int = 600,
                     align: str = "none", on_samples: Callable[[int], None] | None = None) -> Evaluation:
    """Score every estimate of every sensor that has ``orientation/<reference>`` (see the module doc).

    ``estimates`` None means every orientation source of the sensor except the reference; ``align`` one of
    :data:`ALIGNMENTS`.  Raises :class:`~toolkit.errors.ParameterError` (of ``reference``, ``estimates``,
    ``align``) or :class:`UserError` when nothing can be scored or a named estimate is absent everywhere.
    ``on_samples(n)`` is called as estimate samples are scored (progress).
    """
    if align not in ALIGNMENTS:
        raise ParameterError("align", f"expected one of {', '.join(ALIGNMENTS)}", align)
    sensors = [s.name for s in archive.sensors if reference in archive.orientation_sources(s.name)]
    if not sensors:
        have = ", ".join(archive.orientation_sources()) or "none"
        raise ParameterError("reference", f"{archive.paths[0]} has no orientation/{reference} channel to evaluate "
                             f"against (orientation sources: {have})", reference)
    wanted = list(estimates) if estimates else sorted({src for s in sensors for src in archive.orientation_sources(s)}
                                                       - {reference})
    if not wanted:
        raise UserError(f"{archive.paths[0]}: no estimate to evaluate (only orientation/{reference}); "
                        "run `gyrofree process` first")
    for name in wanted:
        if name == reference:
            raise ParameterError("estimates", "that is the reference itself", name)
        if not any(name in archive.orientation_sources(s) for s in sensors):
            have = ", ".join(sorted({x for s in sensors for x in archive.orientation_sources(s)} - {reference}))
            raise UserError(f"{archive.paths[0]}: no orientation/{name} channel for a sensor with a reference; "
                            f"estimates present: {have or 'none'}")
    moves = movement_intervals(archive)
    ev = Evaluation(reference, wanted, bool(moves), align=align, source=[str(p) for p in archive.paths])
    span_s = max((archive.end_ns - archive.start_ns) / 1e9, 1e-3)
    bin_s = max(span_s / timeline_bins, 1e-3)
    for sensor in sensors:
        rate = sample_rate_hz(archive.sensor(sensor), archive.sensor_stats.get(sensor)) or 100.0
        max_lag = int(round(max_lag_s * rate))
        iv = [moves[k] for k in (sensor, "") if k in moves]
        starts = np.concatenate([a for a, _ in iv]) if iv else None
        ends = np.concatenate([b for _, b in iv]) if iv else None
        for name in wanted:
            if name not in archive.orientation_sources(sensor):
                continue
            chunk = max(int(chunk_s * rate), 1)
            psi = None
            if align == "heading":
                offset = HeadingOffset()
                for _, qe, qr, scored in _scored_pairs(archive, sensor, name, reference, chunk, starts, ends):
                    offset.add(qe[scored], qr[scored])
                psi = offset.offset()
            stats = OrientationStats(max_lag=max_lag, period_s=1.0 / rate)
            tl = Timeline(bin_s, archive.start_ns, np.zeros(timeline_bins + 1), np.zeros(timeline_bins + 1))
            for t, qe, qr, scored in _scored_pairs(archive, sensor, name, reference, chunk, starts, ends):
                if on_samples is not None:
                    on_samples(int(t.size))
                if psi is not None:
                    qr = align_heading(qr, psi)
                stats.add(qe, qr, scored, t)
                ok = scored & np.all(np.isfinite(qe), axis=1) & np.all(np.isfinite(qr), axis=1)
                if ok.any():
                    total, _, _ = error_angles(qe[ok], qr[ok])
                    tl.add(t[ok], total)
            result = stats.result()
            if align == "heading":
                result["heading_offset_deg"] = None if psi is None else float(np.degrees(psi))
            ev.sensors.setdefault(sensor, {})[name] = result
            ev.timelines.setdefault(sensor, {})[name] = tl.as_dict()
    if not any(r["samples"] for per in ev.sensors.values() for r in per.values()):
        raise UserError(f"{archive.paths[0]}: no estimate sample has a {reference} sample at the same time "
                        "(estimates and reference are paired on equal timestamps)")
    for name in wanted:
        ev.overall[name] = combine([ev.sensors[s][name] for s in ev.sensors if name in ev.sensors[s]])
    return ev
