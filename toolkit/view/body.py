"""A stick-figure body driven by the sensor orientations (a simple kinematic chain, nominal segment lengths).

Each sensor with a known body placement (``SensorInfo.placement``: OpenSense names such as ``pelvis``,
``femur_r``; OPPORTUNITY ``BACK``/``RUA``/``RLA``/``LUA``/``LLA``; Xsens MVN segment names) drives one
segment.  Calibration: the subject is assumed to stand upright, facing magnetic north (+y), arms down, at the
first displayed instant ``t0``; a segment's orientation at ``t`` is the nominal standing pose rotated by its
sensor's rotation since then, ``D(t) = R_GS(t) · R_GS(t0)ᵀ`` (global frame, ENU).  Segments without a sensor
turn with their parent; the pelvis is the root, fixed at ``ROOT`` (it turns, it does not translate).

Entity ``/body/<source>``: :class:`rr.LineStrips3D`, one two-point strip per bone, at ``rate_hz`` (or the
slowest driving sensor's rate, if lower).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from toolkit.conventions import quat_to_matrix
from toolkit.streams import nearest
from toolkit.view.timeline import ROWS_PER_SEND, send_pieces


@dataclass(frozen=True)
class Segment:
    name: str
    parent: str | None
    attach: str | None
    """Point of the parent segment where this segment's proximal joint sits."""
    points: dict[str, tuple[float, float, float]]
    """Named points relative to the proximal joint, in the standing pose (metres, ENU, facing +y)."""
    bones: tuple[tuple[str, str], ...]
    """Pairs of points drawn as lines (``origin`` is the proximal joint)."""


def _limb(name: str, parent: str, attach: str, tip: str, vec: tuple[float, float, float]) -> Segment:
    return Segment(name, parent, attach, {tip: vec}, (("origin", tip),))


_ARM = (("humerus", "elbow", (0.0, 0.0, -0.30)), ("radius", "wrist", (0.0, 0.0, -0.25)),
        ("hand", "fingers", (0.0, 0.0, -0.08)))
_LEG = (("femur", "knee", (0.0, 0.0, -0.43)), ("tibia", "ankle", (0.0, 0.0, -0.42)),
        ("calcn", "toe", (0.0, 0.16, -0.05)))
"""A limb from the trunk outwards: (segment, its tip point, vector to the tip) per link."""


def _side(side: str, parent: str, joint: str,
          links: tuple[tuple[str, str, tuple[float, float, float]], ...]) -> tuple[Segment, ...]:
    """The limb ``links`` of one side (``r``/``l``), hanging from ``parent``'s point ``<joint>_<side>``."""
    out = []
    attach = f"{joint}_{side}"
    for name, tip, vec in links:
        out.append(_limb(f"{name}_{side}", parent, attach, tip, vec))
        parent, attach = f"{name}_{side}", tip
    return tuple(out)


# Nominal adult proportions (about 1.75 m tall), standing pose; right side is +x (east) when facing north.
SEGMENTS: tuple[Segment, ...] = (
    Segment("pelvis", None, None, {"hip_r": (0.09, 0.0, -0.05), "hip_l": (-0.09, 0.0, -0.05), "lumbar": (0, 0, 0.1)},
            (("hip_l", "origin"), ("origin", "hip_r"), ("origin", "lumbar"))),
    Segment("torso", "pelvis", "lumbar",
            {"neck": (0.0, 0.0, 0.45), "shoulder_r": (0.18, 0.0, 0.42), "shoulder_l": (-0.18, 0.0, 0.42)},
            (("origin", "neck"), ("shoulder_l", "neck"), ("neck", "shoulder_r"))),
    _limb("head", "torso", "neck", "top", (0.0, 0.02, 0.22)),
    *_side("r", "torso", "shoulder", _ARM),
    *_side("l", "torso", "shoulder", _ARM),
    *_side("r", "pelvis", "hip", _LEG),
    *_side("l", "pelvis", "hip", _LEG),
)
SEGMENT_NAMES = tuple(s.name for s in SEGMENTS)
ROOT = np.array([0.0, 0.0, 1.0])
SOURCE_SPACING_M = 1.0
UNDRIVEN_COLOR = [110, 110, 110]

_ALIASES = {
    # OpenSense / OpenSim
    **{n.replace("_", ""): n for n in SEGMENT_NAMES},
    "ulnar": "radius_r", "ulnal": "radius_l", "thorax": "torso",
    # OPPORTUNITY (Xsens IMUs of the motion jacket and shoes)
    "back": "torso", "rua": "humerus_r", "rla": "radius_r", "lua": "humerus_l", "lla": "radius_l",
    "rshoe": "calcn_r", "lshoe": "calcn_l",
    # Xsens MVN segments
    "l5": "pelvis", "l3": "pelvis", "t12": "torso", "t8": "torso", "sternum": "torso", "neck": "head",
    "rightupperarm": "humerus_r", "rightforearm": "radius_r", "righthand": "hand_r",
    "leftupperarm": "humerus_l", "leftforearm": "radius_l", "lefthand": "hand_l",
    "rightupperleg": "femur_r", "rightlowerleg": "tibia_r", "rightfoot": "calcn_r",
    "leftupperleg": "femur_l", "leftlowerleg": "tibia_l", "leftfoot": "calcn_l",
}


def segment_for(placement: str) -> str | None:
    """Canonical segment of a placement name (case, ``_``, ``-`` and blanks ignored), None if unknown."""
    key = re.sub(r"[^a-z0-9]", "", placement.lower())
    return _ALIASES.get(key)


def body_mapping(placements: dict[str, str]) -> dict[str, str]:
    """``{sensor: placement}`` -> ``{segment: sensor}`` for the recognised placements (first sensor wins)."""
    out: dict[str, str] = {}
    for sensor, placement in placements.items():
        seg = segment_for(placement or "")
        if seg is not None and seg not in out:
            out[seg] = sensor
    return out


def bone_count() -> int:
    return sum(len(s.bones) for s in SEGMENTS)


def bone_colors(mapping: dict[str, str], color: list[int]) -> list[list[int]]:
    """One colour per bone: the source colour for sensor-driven segments, grey for the rest."""
    return [color if s.name in mapping else UNDRIVEN_COLOR for s in SEGMENTS for _ in s.bones]


def pose_strips(rotations: dict[str, NDArray[np.float64]], n: int,
                origin: NDArray[np.float64] = ROOT) -> NDArray[np.float64]:
    """Bones for ``n`` instants: (n, bones, 2, 3) points in metres (ENU).

    ``rotations`` maps a segment to its (n, 3, 3) rotation since calibration; missing segments turn with
    their parent (the root with the identity).
    """
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    rot: dict[str, NDArray[np.float64]] = {}
    joints: dict[tuple[str, str], NDArray[np.float64]] = {}
    strips = []
    for s in SEGMENTS:
        r = rotations.get(s.name, rot[s.parent] if s.parent else eye)
        rot[s.name] = r
        base = np.broadcast_to(origin, (n, 3)) if s.parent is None else joints[(s.parent, s.attach or "")]
        pts = {"origin": base}
        for name, vec in s.points.items():
            pts[name] = base + r @ np.asarray(vec)
            joints[(s.name, name)] = pts[name]
        for a, b in s.bones:
            strips.append(np.stack([pts[a], pts[b]], axis=1))
    return np.stack(strips, axis=1)


def bone_array(strips: NDArray[np.float64]) -> pa.Array:
    """(..., 2, 3) bone end points as Rerun's ``LineStrip3D`` Arrow array (two points a strip), built in one go:
    Rerun's own conversion walks the strips in a Python loop (~1 µs each; a day's body view has millions)."""
    dtype = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    points = np.ascontiguousarray(strips, dtype=np.float32).reshape(-1)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(points), type=dtype.value_type)
    offsets = pa.array(np.arange(0, len(inner) + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, inner, type=dtype)


def log_body_legend(rec: rr.RecordingStream, sources: list[str], colors: dict[str, list[int]]) -> None:
    """Each figure's source name above its head, in its colour (static)."""
    rec.log("/body/legend", rr.Points3D([ROOT + [SOURCE_SPACING_M * j, 0.0, 0.95] for j in range(len(sources))],
                                        labels=sources, colors=[colors[s] for s in sources], radii=0.03,
                                        show_labels=True), static=True)


def body_eye(n_sources: int) -> rrb.EyeControls3D:
    """A camera behind and a little above the figures (they face north, +y) that frames all of them."""
    cx = SOURCE_SPACING_M * (max(n_sources, 1) - 1) / 2
    dist = max(2.2, 0.9 * SOURCE_SPACING_M * n_sources + 0.6)
    return rrb.EyeControls3D(position=[cx + 0.3, -dist, 1.5], look_target=[cx, 0.0, 1.0], eye_up=[0.0, 0.0, 1.0])


class BodyStream:
    """Stick figure of one orientation source, fed window by window with each driving sensor's orientations."""

    def __init__(self, rec: rr.RecordingStream, source: str, source_index: int, mapping: dict[str, str],
                 color: list[int], rate_hz: float, rows: int = ROWS_PER_SEND):
        self.rec, self.mapping, self.rows = rec, mapping, rows
        self.path = f"/body/{source}"
        self.period = int(round(1e9 / rate_hz))
        self.origin = ROOT + np.array([SOURCE_SPACING_M * source_index, 0.0, 0.0])
        self._r0: dict[str, NDArray[np.float64]] = {}
        self.rows_sent = 0
        rec.log(self.path, rr.LineStrips3D.from_fields(colors=bone_colors(mapping, color), radii=[0.015]),
                static=True)

    def push(self, start_ns: int, end_ns: int, orientations: dict[str, tuple[NDArray[np.int64],
                                                                               NDArray[np.float64],
                                                                               int]]) -> None:
        """Add the window ``[start_ns, end_ns)``; ``orientations[sensor] = (t_ns, q, sample period ns)``.

        Instants where any driving sensor has no sample within 1.5 periods are left out (the body shows the
        gap instead of a made-up pose).
        """
        # Never more instants than the slowest driving sensor has samples.
        period = max([self.period] + [per for _, _, per in orientations.values()])
        first = -(-start_ns // period) * period
        grid = np.arange(first, end_ns, period, dtype=np.int64)
        if grid.size == 0 or not self.mapping:
            return
        ok = np.ones(grid.size, bool)
        picks: dict[str, NDArray[np.float64]] = {}
        for seg, sensor in self.mapping.items():
            t, q, per = orientations.get(sensor, (np.empty(0, np.int64), np.empty((0, 4)), 0))
            idx, near = nearest(t, grid, int(1.5 * max(per, 1)))
            qq = q[idx] if t.size else np.full((grid.size, 4), np.nan)
            ok &= near & np.all(np.isfinite(qq), axis=1)
            picks[seg] = qq
        if not ok.any():
            return
        grid = grid[ok]
        rots = {}
        for seg, qq in picks.items():
            r = quat_to_matrix(qq[ok])
            if seg not in self._r0:
                self._r0[seg] = r[0]
            rots[seg] = r @ self._r0[seg].T
        strips = pose_strips(rots, grid.size, self.origin)
        k = strips.shape[1]

        def columns(sl: slice) -> object:
            rows = sl.stop - sl.start
            return rr.LineStrips3D.columns(strips=bone_array(strips[sl])).partition([k] * rows)

        self.rows_sent += send_pieces(self.rec, self.path, grid, columns, self.rows)
