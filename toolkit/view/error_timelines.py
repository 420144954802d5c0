"""Error timelines: the deviation of each estimate from the reference, per sensor, in degrees.

Entities ``/errors/<sensor>/<estimate>/<total|heading|inclination>`` hold one series each
(:func:`toolkit.metrics.orientation_error.error_angles`, BROAD's definitions), drawn in the estimate's colour
(:mod:`toolkit.view.colors`), so a panel of one sensor's total errors shows every estimator in its own colour.
Estimate and reference are compared at the sample times they share; lines break at gaps.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.metrics.orientation_error import error_angles
from toolkit.model import OrientationBlock
from toolkit.view.envelopes import EnvelopeStream, log_envelope_styles
from toolkit.view.timeline import ROWS_PER_SEND, ScalarStream

ERROR_PARTS = ("total", "heading", "inclination")


def error_path(sensor: str, estimate: str, part: str = "total") -> str:
    return f"/errors/{sensor}/{estimate}/{part}"


def log_error_styles(rec: rr.RecordingStream, sensor: str, estimate: str, color: list[int],
                     envelopes: bool = False) -> None:
    for part in ERROR_PARTS:
        if envelopes:
            log_envelope_styles(rec, error_path(sensor, estimate, part), [f"{estimate} {part} [deg]"], [color])
            continue
        rec.log(error_path(sensor, estimate, part),
                rr.SeriesLines(names=[f"{estimate} {part} [deg]"], colors=[color],
                               widths=[1.5 if part == "total" else 1.0]), static=True)


def aligned_errors(est: OrientationBlock, ref: OrientationBlock) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``(t, angles)`` at the times both carry: angles (n, 3) total/heading/inclination in degrees."""
    t, ie, ir = np.intersect1d(est.t_ns, ref.t_ns, assume_unique=True, return_indices=True)
    if t.size == 0:
        return t.astype(np.int64), np.empty((0, 3))
    tot, head, inc = error_angles(est.q[ie], ref.q[ir])
    return t.astype(np.int64), np.degrees(np.stack([tot, head, inc], axis=1))


class ErrorStream:
    """Error timelines of one estimate of one sensor, fed window by window."""

    def __init__(self, rec: rr.RecordingStream, sensor: str, estimate: str, period_ns: int,
                 rows: int = ROWS_PER_SEND, envelope_bin_ns: int | None = None):
        self.streams: list[ScalarStream | EnvelopeStream] = [
            EnvelopeStream(rec, error_path(sensor, estimate, p), envelope_bin_ns, rows, period_ns) if envelope_bin_ns
            else ScalarStream(rec, error_path(sensor, estimate, p), period_ns, rows) for p in ERROR_PARTS]

    def push(self, est: OrientationBlock, ref: OrientationBlock) -> None:
        t, ang = aligned_errors(est, ref)
        for k, s in enumerate(self.streams):
            s.push(t, ang[:, k])

    def close(self) -> int:
        """Rows sent per part."""
        for s in self.streams:
            s.flush()
        return self.streams[0].rows_sent
