"""Sensor orientations in 3-D: every sensor as a small box with axes, one row of boxes per source.

Entities: ``/world/<source>/<sensor>`` carries a :class:`rr.Transform3D` over time (rotation sensor -> ENU,
translation = the box's fixed place in the grid); its child ``…/box`` is a static box (the sensor's
casing, x longest) and the transform shows its axes (x red, y green, z blue).  Sensors stand in columns along
x, sources in rows along y, :data:`SPACING_M` apart — more than twice the box's largest extent, so boxes never
overlap whatever their orientation.  The boxes carry no labels; ``/world/legend/sensors`` names each column
in front of the grid and ``/world/legend/sources`` is the colour legend: one dot per row in the source's
colour, labelled with its name.  :func:`world_eye` sets a camera that frames the whole grid.
Orientations are decimated to ``rate_hz`` for display.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from toolkit.model import OrientationBlock
from toolkit.view.timeline import ROWS_PER_SEND, BufferedRows, send_pieces

BOX_HALF_SIZES = [0.07, 0.045, 0.018]
SPACING_M = 0.4
"""Grid pitch (m): the box's half diagonal is 0.085 m, so neighbours stay > 0.2 m apart."""
AXES_LENGTH_M = 0.1
LEAD_NS = 10**9
"""A stream starting at most this long after the window start shows its first orientation from the start."""


def world_path(source: str, sensor: str) -> str:
    return f"/world/{source}/{sensor}"


def to_rerun_xyzw(q_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """gyrofree's scalar-first ``(w, x, y, z)`` -> Rerun's scalar-last ``(x, y, z, w)``."""
    return np.asarray(q_wxyz, dtype=np.float64)[:, [1, 2, 3, 0]]


def log_box_styles(rec: rr.RecordingStream, source: str, sensor: str, color: list[int]) -> None:
    """Static box and axes of one sensor in one source's row."""
    path = world_path(source, sensor)
    rec.log(path, rr.TransformAxes3D(AXES_LENGTH_M), static=True)
    rec.log(f"{path}/box", rr.Boxes3D(half_sizes=[BOX_HALF_SIZES], colors=[color], fill_mode="solid"), static=True)


def grid_translation(source_index: int, sensor_index: int) -> NDArray[np.float64]:
    """Place of a box: sensors along x, sources along y (metres)."""
    return np.array([SPACING_M * sensor_index, SPACING_M * source_index, 0.0])


def log_world_legend(rec: rr.RecordingStream, sensor_labels: list[str], sources: list[str],
                     colors: dict[str, list[int]]) -> None:
    """Column names in front of the grid and the colour legend of the rows (static)."""
    rec.log("/world/legend/sensors", rr.Points3D([[SPACING_M * i, -0.6 * SPACING_M, 0.0]
                                                  for i in range(len(sensor_labels))],
                                                 labels=sensor_labels, colors=[[100, 100, 100]], radii=0.004,
                                                 show_labels=True), static=True)
    rec.log("/world/legend/sources", rr.Points3D([[-1.4 * SPACING_M, SPACING_M * j, 0.0] for j in range(len(sources))],
                                                 labels=sources, colors=[colors[s] for s in sources], radii=0.04,
                                                 show_labels=True), static=True)


def world_eye(n_sensors: int, n_sources: int) -> rrb.EyeControls3D:
    """A camera in front of and above the grid that frames every box and label (z up)."""
    cx = SPACING_M * (max(n_sensors, 1) - 1) / 2 - 0.4 * SPACING_M
    cy = SPACING_M * (max(n_sources, 1) - 1) / 2
    extent = max(SPACING_M * (n_sensors + 1.5), SPACING_M * (n_sources + 1.5), 0.8)
    dist = 0.75 * extent + 0.2
    return rrb.EyeControls3D(position=[cx, cy - 0.75 * dist, 0.75 * dist], look_target=[cx, cy, 0.0],
                             eye_up=[0.0, 0.0, 1.0])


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


class OrientationStream(BufferedRows):
    """One orientation channel into its box's transform, decimated to ``rate_hz``, sent in bounded pieces."""

    def __init__(self, rec: rr.RecordingStream, source: str, source_index: int, sensor: str, sensor_index: int,
                 rate_hz: float, rows: int = ROWS_PER_SEND, start_ns: int | None = None):
        super().__init__(rows)
        self.rec = rec
        self.start_ns = start_ns
        """Window start: a first orientation at most :data:`LEAD_NS` later is also shown from here (a sensor
        starting a few ms after the window would otherwise be missing from the first frame, where the viewer's
        time cursor opens)."""
        self.path = world_path(source, sensor)
        self.offset = grid_translation(source_index, sensor_index)
        self.dec = Decimator(rate_hz)

    def push(self, b: OrientationBlock) -> None:
        keep = self.dec.select(b.t_ns)
        q = b.q[keep]
        ok = np.all(np.isfinite(q), axis=1)
        if not ok.any():
            return
        t = b.t_ns[keep][ok]
        q = q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True)
        first = self.rows_sent == 0 and not self.pending
        if self.start_ns is not None and first and 0 < t[0] - self.start_ns <= LEAD_NS:
            t, q = np.r_[np.int64(self.start_ns), t], np.vstack([q[:1], q])
        self.start_ns = None
        self._add(t, q)

    def send_rows(self, t_ns: NDArray[np.int64], values: NDArray[np.float64]) -> int:
        q = to_rerun_xyzw(values)
        trans = np.broadcast_to(self.offset, (t_ns.size, 3))
        return send_pieces(self.rec, self.path, t_ns,
                           lambda sl: rr.Transform3D.columns(translation=trans[sl], quaternion=q[sl]), self.rows)

    def flush(self) -> None:
        """Send everything pending."""
        self._send()


def log_orientations(rec: rr.RecordingStream, source: str, source_index: int, sensor: str, sensor_index: int,
                     blocks: Iterable[OrientationBlock], rate_hz: float, rows: int = ROWS_PER_SEND) -> int:
    """Stream one orientation channel into the box's transform, decimated to ``rate_hz``; returns rows sent."""
    s = OrientationStream(rec, source, source_index, sensor, sensor_index, rate_hz, rows)
    for b in blocks:
        s.push(b)
    s.flush()
    return s.rows_sent
