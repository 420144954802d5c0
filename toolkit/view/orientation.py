"""Sensor orientations in 3-D: every sensor as a small box with axes, one row of boxes per source.

Entities: ``/world/<source>/<sensor>`` carries a :class:`rr.Transform3D` over time (rotation sensor -> ENU,
translation = the box's fixed place in the grid); its child ``…/box`` is a static box (the sensor's
casing, x longest) and the transform shows its axes (x red, y green, z blue).  The reference and each
estimate sit side by side, each in its own colour.  Orientations are decimated to ``rate_hz`` for display.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.model import OrientationBlock
from toolkit.view.timeline import ROWS_PER_SEND, send_pieces

SOURCE_COLORS = [[200, 200, 200], [240, 150, 40], [70, 160, 240], [120, 200, 90], [220, 90, 200], [240, 220, 70]]
"""Box colours: the reference first, then one per estimate."""
BOX_HALF_SIZES = [0.06, 0.04, 0.015]
SPACING_M = 0.3


def source_color(index: int) -> list[int]:
    return SOURCE_COLORS[index % len(SOURCE_COLORS)]


def world_path(source: str, sensor: str) -> str:
    return f"/world/{source}/{sensor}"


def to_rerun_xyzw(q_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """gyrofree's scalar-first ``(w, x, y, z)`` -> Rerun's scalar-last ``(x, y, z, w)``."""
    return np.asarray(q_wxyz, dtype=np.float64)[:, [1, 2, 3, 0]]


def log_box_styles(rec: rr.RecordingStream, source: str, source_index: int, sensor: str, label: str) -> None:
    """Static box, label and axes of one sensor in one source's row."""
    path = world_path(source, sensor)
    rec.log(path, rr.TransformAxes3D(0.08), static=True)
    rec.log(f"{path}/box", rr.Boxes3D(half_sizes=[BOX_HALF_SIZES], colors=[source_color(source_index)],
                                      labels=[label], fill_mode="solid"), static=True)


def grid_translation(source_index: int, sensor_index: int) -> NDArray[np.float64]:
    """Place of a box: sensors along x, sources along y (metres)."""
    return np.array([SPACING_M * sensor_index, SPACING_M * source_index, 0.0])


class Decimator:
    """Keep the first sample of every ``1/rate_hz`` bin of the absolute timeline, across blocks."""

    def __init__(self, rate_hz: float):
        self.bin_ns = int(round(1e9 / rate_hz)) if rate_hz > 0 else 0
        self._last_bin: int | None = None

    def select(self, t_ns: NDArray[np.int64]) -> NDArray[np.intp]:
        if self.bin_ns == 0 or t_ns.size == 0:
            return np.arange(t_ns.size)
        bins = np.asarray(t_ns, dtype=np.int64) // self.bin_ns
        first = np.ones(bins.size, bool)
        first[1:] = bins[1:] != bins[:-1]
        if self._last_bin is not None:
            first &= bins != self._last_bin
        self._last_bin = int(bins[-1])
        return np.flatnonzero(first)


class OrientationStream:
    """One orientation channel into its box's transform, decimated to ``rate_hz``, sent in bounded pieces."""

    def __init__(self, rec: rr.RecordingStream, source: str, source_index: int, sensor: str, sensor_index: int,
                 rate_hz: float, rows: int = ROWS_PER_SEND):
        self.rec, self.rows = rec, rows
        self.path = world_path(source, sensor)
        self.offset = grid_translation(source_index, sensor_index)
        self.dec = Decimator(rate_hz)
        self._t: list[NDArray[np.int64]] = []
        self._q: list[NDArray[np.float64]] = []
        self._n = 0
        self.rows_sent = 0

    def push(self, b: OrientationBlock) -> None:
        keep = self.dec.select(b.t_ns)
        q = b.q[keep]
        ok = np.all(np.isfinite(q), axis=1)
        if not ok.any():
            return
        self._t.append(b.t_ns[keep][ok])
        self._q.append(q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True))
        self._n += int(ok.sum())
        if self._n >= self.rows:
            self.flush()

    def flush(self) -> None:
        if not self._t:
            return
        t = np.concatenate(self._t)
        q = to_rerun_xyzw(np.concatenate(self._q))
        self._t, self._q, self._n = [], [], 0
        trans = np.broadcast_to(self.offset, (t.size, 3))
        self.rows_sent += send_pieces(self.rec, self.path, t,
                                      lambda sl: rr.Transform3D.columns(translation=trans[sl], quaternion=q[sl]),
                                      self.rows)


def log_orientations(rec: rr.RecordingStream, source: str, source_index: int, sensor: str, sensor_index: int,
                     blocks: Iterable[OrientationBlock], rate_hz: float, rows: int = ROWS_PER_SEND) -> int:
    """Stream one orientation channel into the box's transform, decimated to ``rate_hz``; returns rows sent."""
    s = OrientationStream(rec, source, source_index, sensor, sensor_index, rate_hz, rows)
    for b in blocks:
        s.push(b)
    s.flush()
    return s.rows_sent
