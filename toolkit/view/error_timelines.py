"""Error timelines: the deviation of each estimate from the reference, per sensor, in degrees.

Entity ``/errors/<sensor>/<estimate>`` holds three series: total, heading and inclination error
(:func:`toolkit.metrics.orientation_error.error_angles`, BROAD's definitions).  Estimate and reference are compared at
the sample times they share; samples the other side lacks are left out, and lines break at gaps.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.metrics.orientation_error import error_angles
from toolkit.model import OrientationBlock
from toolkit.view.timeline import ROWS_PER_SEND, ScalarStream

ERROR_PARTS = ("total", "heading", "inclination")
ERROR_COLORS = [[230, 60, 60], [60, 120, 230], [60, 180, 90]]


def error_path(sensor: str, estimate: str) -> str:
    return f"/errors/{sensor}/{estimate}"


def log_error_styles(rec: rr.RecordingStream, sensor: str, estimate: str) -> None:
    names = [f"{estimate} {p} error [deg]" for p in ERROR_PARTS]
    rec.log(error_path(sensor, estimate), rr.SeriesLines(names=names, colors=ERROR_COLORS, widths=[1.5, 1.0, 1.0]),
            static=True)


def aligned_errors(est: OrientationBlock, ref: OrientationBlock) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``(t, angles)`` at the times both carry: angles (n, 3) total/heading/inclination in degrees."""
    t, ie, ir = np.intersect1d(est.t_ns, ref.t_ns, assume_unique=True, return_indices=True)
    if t.size == 0:
        return t.astype(np.int64), np.empty((0, 3))
    tot, head, inc = error_angles(est.q[ie], ref.q[ir])
    return t.astype(np.int64), np.degrees(np.stack([tot, head, inc], axis=1))


class ErrorStream:
    """Error timeline of one estimate of one sensor, fed window by window."""

    def __init__(self, rec: rr.RecordingStream, sensor: str, estimate: str, period_ns: int,
                 rows: int = ROWS_PER_SEND):
        self.stream = ScalarStream(rec, error_path(sensor, estimate), period_ns, rows)

    def push(self, est: OrientationBlock, ref: OrientationBlock) -> None:
        t, ang = aligned_errors(est, ref)
        self.stream.push(t, ang)

    def close(self) -> int:
        self.stream.flush()
        return self.stream.rows_sent
