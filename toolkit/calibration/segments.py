"""Time-segmented magnetometer calibration: a distortion that changes during the recording.

A magnet attached to the sensor (or removed), a sensor re-mounted near metal: the hard and soft iron
change mid-recording, so no single ellipsoid fits the whole recording (:mod:`toolkit.calibration.mag`).
This module splits the recording into stretches of constant distortion, fits and checks each stretch on
its own with :class:`~toolkit.calibration.mag.MagCalibrationFitter`, and applies each stretch's correction
to its own samples (:class:`SegmentedMagCalibration`).

**The change-point rule.**  Within a stretch of constant distortion every raw sample lies on one ellipsoid
``‖W (m − b)‖ = 1`` *whatever the rotation*; a change of ``b`` or ``W`` moves the samples off it.  So a
change point is a time where the samples before and after are explained much better by two ellipsoids than
by one.  The ellipsoid is fitted linearly (trace-normalised quadric, Markovsky et al. 2004):

    ‖m‖² ≈ θ · u(m),   u = (x²+y²−2z², x²−2y²+z², 2xy, 2xz, 2yz, 2x, 2y, 2z, 1)

whose residual is ``‖m − c‖² − R² ≈ 2 R Δ`` for a sphere (``Δ`` the norm error), so it measures the
field-norm error in the field's units, also when the origin lies outside the ellipsoid (a magnet
stronger than the earth's field).  Every sample adds ``[u, ‖m‖²] [u, ‖m‖²]ᵀ`` to the sums of its time
window (:data:`WINDOW_S`); the least-squares residual ``SSE(i, j)`` of any run of windows then follows
from prefix sums in O(1).  Binary segmentation: a run of windows is split at the window boundary ``τ``
that lowers ``SSE(i, j) − SSE(i, τ) − SSE(τ, j)`` most, when both sides last at least
:data:`MIN_SEGMENT_S`, and the split is kept when the norm error it explains,

    Δ_explained = ½ √( (SSE(i, j) − SSE(i, τ) − SSE(τ, j)) / N(i, j) ),

exceeds :data:`STEP_TOL` (a step of the field's norm that rotation cannot explain); splitting goes on in
the two halves, at most :data:`MAX_SEGMENTS` stretches in all.  The window a change falls in holds samples
of both sides, so a run's end windows next to another change point are left out when its splits are searched
and their steps measured (the guard the stretches' fits keep, :data:`GUARD_S`); otherwise a stretch beside
a change splits off a few seconds to bend its quadric through that window.  Rotation alone never moves a sample off its
ellipsoid, so a sensor turning in an undisturbed (or constantly distorted) field gives one stretch; a
transient disturbance of the *surroundings* (a magnet the sensor passes) can also cause a split — each
stretch still has to pass the fit's own checks (constant norm, constant dip to gravity).

**Per stretch.**  The samples within :data:`GUARD_S` of a change point (the magnet being brought in) are fitted
on by neither side.  A stretch that is too short or too still to fit, or whose fit does not make its norm
and dip more constant, is left uncalibrated with a :class:`~toolkit.calibration.mag.MagCalibrationWarning`
saying why: its field is passed on as stored, so the estimators' own disturbance weights (``gyrofree``: the
norm and the dip against their local values) distrust it, instead of a wrong fit making a distorted field
look clean.  (Marking such a stretch's mag as missing was measured and rejected: on BROAD 32–36 ``gyrofree``
then goes 60 s without heading, 77–85° total RMSE.)

**Memory** is bounded: the window sums are capped at :data:`MAX_WINDOWS` windows (beyond that adjacent
windows are merged and the window doubles), each stretch's fitter at its cells (:data:`~toolkit.calibration.
mag.MAX_CELLS`), and the stretches at :data:`MAX_SEGMENTS`.  The recording is streamed twice: once for the
change points (:class:`ChangePointDetector`), once for the stretches' fits (:class:`SegmentedFitter`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from toolkit.calibration.latency import FieldRealigner, MagDelay, MagDelayEstimator, shift_field
from toolkit.calibration.mag import MERGE_ROWS, MagCalibration, MagCalibrationFitter, MagCalibrationWarning
from toolkit.conventions import GRAVITY

WINDOW_S = 0.5
"""Time resolution of the change points (seconds): samples are summed per window of this length."""
MAX_WINDOWS = 8192
"""Windows kept at most; beyond that adjacent windows are merged (the window doubles): bounded memory."""
MIN_SEGMENT_S = 5.0
"""Shortest stretch a change point may cut off (seconds; the fitter's own minimum span)."""
STEP_TOL = 0.05
"""Smallest norm step (in the field's units: 5 % of the field) a change point must explain.  BROAD's
undisturbed, tapping and stationary-magnet trials: ≤ 0.023 at their best split; the attached-magnet trials'
change points: 0.085–0.20."""
MAX_SEGMENTS = 16
"""Stretches at most (the strongest change points are kept first)."""
PAIR_GRID = 64
"""Cells of the coarse grid on which a pair of change points (a stretch that differs from both sides) is
searched when no single change point explains a step; the refinement then places them to the window."""
GUARD_S = 0.5
"""Samples this close to a change point (seconds) are fitted on by neither stretch."""
FIELD_LIMIT = 1e3
"""Largest component (field units, ‖m‖ ≈ 1) of a row the detector sums: beyond it the row is no field reading
(a damaged or saturated value) and, squared twice in the sums, would overflow them."""
_NU = 9
"""Terms of the linear ellipsoid model u(m)."""


def _design(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows ``[u(m), ‖m‖²]`` (n, 10) of the trace-normalised quadric fit (module docstring)."""
    x, y, z = m[:, 0], m[:, 1], m[:, 2]
    xx, yy, zz = x * x, y * y, z * z
    return np.stack([xx + yy - 2 * zz, xx - 2 * yy + zz, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z,
                     np.ones_like(x), xx + yy + zz], axis=1)


@njit(cache=True)
def _window_design_sums(m, inv, n_windows):  # noqa: ANN001, ANN202
    """``out[w] = Σ d[r] d[r]ᵀ`` over the rows ``r`` of window ``inv[r] = w`` with ``d = [u(m), ‖m‖²]`` the
    quadric's design row (:func:`_design`, computed here row by row: the same floating-point operations),
    summed in row order; no (n, 10) design array is formed."""
    k = _NU + 1
    out = np.zeros((n_windows, k, k))
    d = np.empty(k)
    for r in range(m.shape[0]):
        x, y, z = m[r, 0], m[r, 1], m[r, 2]
        xx, yy, zz = x * x, y * y, z * z
        d[0] = xx + yy - 2 * zz
        d[1] = xx - 2 * yy + zz
        d[2] = 2 * x * y
        d[3] = 2 * x * z
        d[4] = 2 * y * z
        d[5] = 2 * x
        d[6] = 2 * y
        d[7] = 2 * z
        d[8] = 1.0
        d[9] = xx + yy + zz
        w = inv[r]
        for i in range(k):
            di = d[i]
            for j in range(k):
                out[w, i, j] += di * d[j]
    return out


def _sse(s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares residual of ``‖m‖² ≈ θ·u`` from sums ``s`` (..., 10, 10) of ``[u, ‖m‖²]`` outer products."""
    a = s[..., :_NU, :_NU]
    b = s[..., :_NU, _NU]
    yy = s[..., _NU, _NU]
    tr = np.trace(a, axis1=-2, axis2=-1)
    ridge = (1e-10 * np.maximum(tr, 1e-300))[..., None, None] * np.eye(_NU)
    theta = np.linalg.solve(a + ridge, b[..., None])[..., 0]
    return np.maximum(yy - np.einsum("...i,...i->...", b, theta), 0.0)


@dataclass(frozen=True)
class ChangePoint:
    """A time at which the magnetometer's distortion changed."""

    t_ns: int
    """The window boundary (ns since the epoch; sample times otherwise as given)."""
    step: float
    """Norm error the split explains (field units; :data:`STEP_TOL` is the threshold)."""


class ChangePointDetector:
    """Streaming detection of changes of the magnetometer's distortion (module docstring): :meth:`add`
    blocks in time order, then :meth:`finish`.  ``mag`` normalised (‖m‖ ≈ 1), any frame."""

    def __init__(self, window_s: float = WINDOW_S):
        self.win_ns = int(round(window_s * 1e9))
        self.origin: int | None = None
        self.ids = np.empty(0, np.int64)
        self.sums = np.empty((0, _NU + 1, _NU + 1))
        self.n = np.empty(0)
        self._pending: list[tuple[NDArray[np.int64], NDArray[np.float64]]] = []
        self._pending_rows = 0

    def add(self, mag: ArrayLike, t_ns: ArrayLike) -> None:
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        if t.size != m.shape[0]:
            raise ValueError(f"mag calibration: t_ns has {t.size} entries for {m.shape[0]} rows")
        if t.size == 0:
            return
        if self.origin is None:
            self.origin = int(t[0])
        self._pending.append((t.copy(), m.copy()))
        self._pending_rows += t.size
        if self._pending_rows >= MERGE_ROWS:
            self._merge_pending()

    def _merge_pending(self) -> None:
        if not self._pending:
            return
        t = np.concatenate([p[0] for p in self._pending])
        m = np.concatenate([p[1] for p in self._pending])
        self._pending, self._pending_rows = [], 0
        fin = np.all(np.abs(m) < FIELD_LIMIT, axis=1)  # NaN and inf compare False
        t, m = t[fin], m[fin]
        if t.size == 0:
            return
        assert self.origin is not None
        ids = (t - self.origin) // self.win_ns
        if ids.size > 1 and np.all(ids[1:] >= ids[:-1]):  # time order (the usual case): windows are runs
            first = np.r_[True, ids[1:] != ids[:-1]]
            u, inv = ids[first], np.cumsum(first) - 1
        else:
            u, inv = np.unique(ids, return_inverse=True)
        inv = inv.reshape(-1)
        s = _window_design_sums(np.ascontiguousarray(m), inv, u.size)
        self._append(u, s, np.bincount(inv, minlength=u.size).astype(np.float64))

    def _append(self, ids: NDArray[np.int64], sums: NDArray[np.float64], n: NDArray[np.float64]) -> None:
        if self.ids.size and ids.size and ids[0] >= self.ids[-1]:
            # blocks come in time order: the new windows follow the old ones, sharing at most the last one
            # (the same sums, in the same order, as the general merge below)
            if ids[0] == self.ids[-1]:
                self.sums[-1] += sums[0]
                self.n[-1] += n[0]
                ids, sums, n = ids[1:], sums[1:], n[1:]
            self.ids = np.concatenate([self.ids, ids])
            self.sums = np.concatenate([self.sums, sums])
            self.n = np.concatenate([self.n, n])
        else:
            ids_all = np.concatenate([self.ids, ids])
            u, inv = np.unique(ids_all, return_inverse=True)
            s_all = np.concatenate([self.sums, sums])
            n_all = np.concatenate([self.n, n])
            out = np.zeros((u.size, _NU + 1, _NU + 1))
            np.add.at(out, inv, s_all)
            self.ids, self.sums, self.n = u, out, np.bincount(inv, weights=n_all, minlength=u.size)
        while self.ids.size > MAX_WINDOWS:
            self.win_ns *= 2
            ids2 = self.ids // 2  # sorted, so equal halves are adjacent: sum each run in order
            starts = np.flatnonzero(np.r_[True, ids2[1:] != ids2[:-1]])
            self.ids = ids2[starts]
            self.sums = np.add.reduceat(self.sums, starts, axis=0)
            self.n = np.add.reduceat(self.n, starts)

    def finish(self, min_segment_s: float = MIN_SEGMENT_S, step_tol: float = STEP_TOL,
               max_segments: int = MAX_SEGMENTS) -> list[ChangePoint]:
        """The change points, in time order (empty: one stretch of constant distortion)."""
        self._merge_pending()
        k = self.ids.size
        if k < 2 or self.origin is None:
            return []
        # window i covers [origin + ids[i]·win, origin + (ids[i]+1)·win); a boundary before window i is at ids[i]·win
        start_ns = self.origin + self.ids * self.win_ns
        end_ns = start_ns + self.win_ns
        min_ns = int(round(min_segment_s * 1e9))

        def guarded(i: int, j: int, tau: int | None = None) -> tuple[int, int]:
            """Run (i, j) without its end windows where those ends are other change points (not the
            recording's ends): the window a change falls in holds samples of both sides, and a stretch
            bending its ellipsoid through them must not count as a change of its own (the guard the
            stretches' fits keep, :data:`GUARD_S`).  Each side of ``tau``, or the run, keeps two windows."""
            left, right = (tau, tau) if tau is not None else (i + (j - i) // 2,) * 2
            return (i + 1 if i > 0 and left - i > 2 else i), (j - 1 if j < k and j - right > 2 else j)

        def best_split(i: int, j: int, shortest_ns: int = min_ns, guard: bool = True) -> tuple[float, int] | None:
            if guard:
                i, j = guarded(i, j)
            taus = np.arange(i + 1, j)
            keep = (start_ns[taus] - start_ns[i] >= shortest_ns) & (end_ns[j - 1] - start_ns[taus] >= shortest_ns)
            if not keep.any():
                return None
            # sums of each side as forward / backward running sums from the run's ends: no difference of
            # large prefix sums, whose rounding the normal equations would amplify
            left = np.cumsum(self.sums[i:j - 1], axis=0)
            right = np.cumsum(self.sums[j - 1:i:-1], axis=0)[::-1]
            n_l = np.cumsum(self.n[i:j - 1])
            n_r = np.cumsum(self.n[j - 1:i:-1])[::-1]
            whole = _sse(left[-1] + self.sums[j - 1])
            gain = np.maximum(whole - _sse(left) - _sse(right), 0.0)
            gain = np.where(keep & (n_l > 0) & (n_r > 0), gain, -1.0)
            b = int(np.argmax(gain))  # the split's place: the largest drop of the residual (maximum likelihood)
            if gain[b] < 0:
                return None
            # its size: the norm step whose mean shift between the sides explains the drop
            step = 0.5 * float(np.sqrt(gain[b] * (n_l[b] + n_r[b]) / (n_l[b] * n_r[b])))
            return step, int(taus[b])

        def step_at(i: int, tau: int, j: int) -> float:
            i, j = guarded(i, j, tau)
            sl, sr = self.sums[i:tau].sum(axis=0), self.sums[tau:j].sum(axis=0)
            n_l, n_r = float(self.n[i:tau].sum()), float(self.n[tau:j].sum())
            gain = max(float(_sse(sl + sr) - _sse(sl) - _sse(sr)), 0.0)
            return 0.5 * float(np.sqrt(gain * (n_l + n_r) / (n_l * n_r))) if n_l > 0 and n_r > 0 else 0.0

        def best_pair(i: int, j: int) -> tuple[float, int, int] | None:
            """The best 'epidemic' split of run (i, j): a middle stretch whose distortion differs from the
            one before and after it (a magnet attached, then removed) — which a single split can miss when
            the middle is short.  Searched on a grid of at most PAIR_GRID cells."""
            i, j = guarded(i, j)
            edges = np.unique(np.linspace(i, j, min(j - i, PAIR_GRID) + 1).round().astype(np.int64))
            g = edges.size - 1
            if g < 3:
                return None
            cells = np.add.reduceat(self.sums[i:j], edges[:-1] - i, axis=0)
            nc = np.add.reduceat(self.n[i:j], edges[:-1] - i)
            t_edge = np.append(start_ns[edges[:-1]], end_ns[j - 1])
            fwd = np.concatenate([np.zeros((1, *cells.shape[1:])), np.cumsum(cells, axis=0)])  # Σ cells[:g1]
            bwd = np.concatenate([np.cumsum(cells[::-1], axis=0)[::-1], np.zeros((1, *cells.shape[1:]))])
            nf = np.concatenate([[0.0], np.cumsum(nc)])
            nb = np.concatenate([np.cumsum(nc[::-1])[::-1], [0.0]])
            whole = float(_sse(fwd[-1]))
            best: tuple[float, int, int] | None = None
            for g1 in range(1, g - 1):
                g2 = np.arange(g1 + 1, g)
                ok = ((t_edge[g1] - t_edge[0] >= min_ns) & (t_edge[g2] - t_edge[g1] >= min_ns)
                      & (t_edge[g] - t_edge[g2] >= min_ns))
                if not ok.any():
                    continue
                g2 = g2[ok]
                mid = np.cumsum(cells[g1:g2[-1]], axis=0)[g2 - g1 - 1]  # Σ cells[g1:g2], summed from g1
                n_m = np.cumsum(nc[g1:g2[-1]])[g2 - g1 - 1]
                n_o = nf[g1] + nb[g2]
                gain = whole - _sse(fwd[g1] + bwd[g2]) - _sse(mid)
                gain = np.where((n_m > 0) & (n_o > 0), gain, -1.0)
                q = int(np.argmax(gain))
                if gain[q] > 0 and (best is None or gain[q] > best[0]):
                    step = 0.5 * float(np.sqrt(gain[q] * (n_m[q] + n_o[q]) / (n_m[q] * n_o[q])))
                    best = (float(gain[q]), int(edges[g1]), int(edges[g2[q]]), step)  # type: ignore[assignment]
            if best is None:
                return None
            return best[3], best[1], best[2]  # type: ignore[misc]

        def candidate(i: int, j: int) -> tuple[float, tuple[int, ...]] | None:
            one = best_split(i, j)
            if one is not None and one[0] > step_tol:
                return one[0], (one[1],)
            two = best_pair(i, j)
            if two is not None and two[0] > step_tol:
                return two[0], (two[1], two[2])
            return None

        def refine(taus: list[int]) -> list[int]:
            """Move each split to the best place between its neighbours, however close (a split placed while
            its run still held another change, or on the coarse pair grid, lands on the change); then drop the
            weakest split while it explains no step above the threshold, and the weaker split of a stretch
            shorter than ``min_segment_s``; until nothing moves."""
            taus = sorted(set(taus))
            for _ in range(8 * max_segments):
                moved = False
                for q in range(len(taus)):
                    lo, hi = (taus[q - 1] if q else 0), (taus[q + 1] if q + 1 < len(taus) else k)
                    # placed on every window: the change's own window is what decides where it falls
                    best = best_split(lo, hi, 0, guard=False)
                    if best is not None and best[1] != taus[q]:
                        taus[q], moved = best[1], True
                bounds = [0, *taus, k]
                steps = [step_at(bounds[q], bounds[q + 1], bounds[q + 2]) for q in range(len(taus))]
                if not steps:
                    break
                if min(steps) <= step_tol:
                    del taus[int(np.argmin(steps))]
                    continue
                length = [end_ns[bounds[q + 1] - 1] - start_ns[bounds[q]] for q in range(len(bounds) - 1)]
                short = int(np.argmin(length))
                if length[short] < min_ns:
                    # its bounding splits are taus[short - 1] and taus[short]; drop the weaker
                    pair = [q for q in (short - 1, short) if 0 <= q < len(taus)]
                    del taus[min(pair, key=lambda q: steps[q])]
                    continue
                if not moved:
                    break
            return taus

        # binary segmentation: split the run whose best split (or, failing that, best pair of splits) explains
        # the largest step, while it exceeds the threshold; after every split, refine all of them
        taus: list[int] = []
        cand: dict[tuple[int, int], tuple[float, tuple[int, ...]] | None] = {}
        for _ in range(4 * max_segments):
            if len(taus) + 1 >= max_segments:
                break
            bounds = [0, *taus, k]
            runs = list(zip(bounds[:-1], bounds[1:], strict=True))
            for r in runs:
                if r not in cand:
                    cand[r] = candidate(*r)
            scored = [(c[0], c[1]) for r in runs if (c := cand[r]) is not None]
            if not scored:
                break
            new = max(scored)[1]
            if len(taus) + 1 + len(new) > max_segments:
                new = new[:1]
            before = list(taus)
            taus = refine([*taus, *new])
            if taus == before:
                break
        bounds = [0, *taus, k]
        return [ChangePoint(int(start_ns[tau]), step_at(bounds[q], tau, bounds[q + 2])) for q, tau in enumerate(taus)]


@dataclass(frozen=True)
class MagCalibrationSegment:
    """One stretch of constant distortion: its time range and its calibration (None: left uncalibrated)."""

    start_ns: int | None
    """Start of the stretch (ns; None: from the recording's start)."""
    end_ns: int | None
    """End of the stretch, exclusive (None: to the recording's end)."""
    calibration: MagCalibration | None
    """The stretch's fit (its own ``start_ns``/``end_ns`` are the samples it was fitted on)."""
    reason: str = ""
    """Why the stretch was left uncalibrated ('' when it has a calibration)."""

    def as_dict(self) -> dict[str, Any]:
        return {"start_ns": self.start_ns, "end_ns": self.end_ns, "reason": self.reason,
                "calibration": None if self.calibration is None else self.calibration.as_dict()}


@dataclass(frozen=True)
class SegmentedMagCalibration:
    """A sensor's magnetometer calibration as stretches of constant distortion, in time order.

    ``apply(t_ns, mag)`` corrects each sample with its stretch's calibration; samples of an uncalibrated
    stretch pass unchanged.  One stretch without time bounds is an ordinary, whole-recording calibration.
    """

    segments: tuple[MagCalibrationSegment, ...]
    change_points: tuple[ChangePoint, ...] = ()
    first_ns: int | None = None
    """First sample time of the recording the stretches were found on (None: unknown)."""
    last_ns: int | None = None
    """...and its last."""
    delay: MagDelay | None = None
    """The magnetometer's delay behind the accelerometer (:mod:`toolkit.calibration.latency`; None: not
    estimated)."""

    @staticmethod
    def single(cal: MagCalibration) -> SegmentedMagCalibration:
        """A whole-recording calibration (an old record) as one stretch."""
        return SegmentedMagCalibration((MagCalibrationSegment(None, None, cal),))

    @property
    def calibrated(self) -> bool:
        """Whether any stretch has a calibration."""
        return any(s.calibration is not None for s in self.segments)

    def correct(self, t_ns: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
        """Each sample corrected by its stretch's calibration and turned onto the accelerometer's axes (the
        misalignment, when one is corrected), at its own time (no delay): mag (n, 3) at times ``t_ns`` (n,)
        ns; NaN rows stay NaN; rows of an uncalibrated stretch are only turned."""
        m = self.stretch_corrected(t_ns, mag)
        r = None if self.delay is None else self.delay.rotation
        return m if r is None else m @ r.T

    def stretch_corrected(self, t_ns: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
        """Each sample corrected by its stretch's calibration only (rows of an uncalibrated stretch pass
        unchanged)."""
        m = np.asarray(mag, dtype=np.float64)
        if len(self.segments) == 1:
            c = self.segments[0].calibration
            return m if c is None else c.apply(m)
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        bounds = np.array([s.start_ns for s in self.segments[1:]], dtype=np.int64)
        which = np.searchsorted(bounds, t, side="right")
        out = m.copy()
        for k in np.unique(which):
            c = self.segments[int(k)].calibration
            if c is not None:
                rows = which == k
                out[rows] = c.apply(m[rows])
        return out

    def trusted(self, t_ns: ArrayLike, mag: ArrayLike, guard_s: float = GUARD_S) -> NDArray[np.float64]:
        """:meth:`stretch_corrected`, with NaN for the rows of uncalibrated stretches and within ``guard_s`` of a change
        point: the field an undisturbed-field criterion (the delay's) may be measured on."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        out = np.array(self.stretch_corrected(t, mag), dtype=np.float64, copy=True)
        bounds = np.array([s.start_ns for s in self.segments[1:]], dtype=np.int64)
        which = np.searchsorted(bounds, t, side="right")
        bad = np.array([s.calibration is None for s in self.segments])[which]
        if bounds.size:
            g = int(round(guard_s * 1e9))
            nb = np.clip(np.searchsorted(bounds, t), 0, bounds.size - 1)
            pb = np.clip(nb - 1, 0, bounds.size - 1)
            bad |= (np.abs(t - bounds[nb]) < g) | (np.abs(t - bounds[pb]) < g)
        out[bad] = np.nan
        return out

    @property
    def delay_s(self) -> float:
        """The magnetometer's delay behind the accelerometer that :meth:`apply` removes (seconds; 0: none)."""
        return 0.0 if self.delay is None else self.delay.delay_s

    def apply(self, t_ns: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
        """Corrected field for mag (n, 3) at times ``t_ns`` (n,) ns of a whole recording: :meth:`correct`,
        then the field at ``t + delay`` (:func:`~toolkit.calibration.latency.shift_field`).  Block by block,
        use :meth:`realigner` for the delay (it holds rows back until their field has arrived)."""
        m = self.correct(t_ns, mag)
        return shift_field(t_ns, m, self.delay_s) if self.delay_s else m

    def realigner(self) -> FieldRealigner | None:
        """A streaming remover of the delay (None when there is none)."""
        return FieldRealigner(self.delay_s) if self.delay_s else None

    def as_dict(self) -> dict[str, Any]:
        return {"first_ns": self.first_ns, "last_ns": self.last_ns, "segments": [s.as_dict() for s in self.segments],
                "change_points": [{"t_ns": c.t_ns, "step": c.step} for c in self.change_points],
                "delay": None if self.delay is None else asdict(self.delay)}


class SegmentedFitter:
    """Second pass: one :class:`MagCalibrationFitter` per stretch between ``change_points``
    (:meth:`add` blocks in time order, then :meth:`finish`)."""

    def __init__(self, fs: float, change_points: list[ChangePoint], g: float = GRAVITY, guard_s: float = GUARD_S):
        self.change_points = tuple(change_points)
        self.bounds = np.array([c.t_ns for c in change_points], dtype=np.int64)
        self.guard_ns = int(round(guard_s * 1e9)) if change_points else 0
        self.fitters = [MagCalibrationFitter(fs, g) for _ in range(len(change_points) + 1)]

    def add(self, acc: ArrayLike | None, mag: ArrayLike, t_ns: ArrayLike) -> None:
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        a = None if acc is None else np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        if not self.change_points:
            self.fitters[0].add(a, m, t)
            return
        which = np.searchsorted(self.bounds, t, side="right")
        near = np.zeros(t.size, dtype=np.bool_)
        if self.guard_ns:
            nb = np.clip(np.searchsorted(self.bounds, t), 0, self.bounds.size - 1)
            pb = np.clip(nb - 1, 0, self.bounds.size - 1)
            near = (np.abs(t - self.bounds[nb]) < self.guard_ns) | (np.abs(t - self.bounds[pb]) < self.guard_ns)
        for k in np.unique(which):
            rows = (which == k) & ~near
            if rows.any():
                self.fitters[int(k)].add(None if a is None else a[rows], m[rows], t[rows])

    def finish(self) -> SegmentedMagCalibration:
        """Fit every stretch; a stretch that cannot be fitted warns (:class:`MagCalibrationWarning`, with the
        stretch's time range) and stays uncalibrated."""
        segs = []
        edges: list[int | None] = [None, *[int(b) for b in self.bounds], None]
        n = len(self.fitters)
        for k, f in enumerate(self.fitters):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MagCalibrationWarning)
                cal = f.finish() if f.rows else None
            reason = "" if cal is not None else (f.reason or "mag calibration: no finite mag samples; left "
                                                 "uncalibrated")
            if cal is None:
                if n > 1:
                    span = (f"{(f.end_ns - f.start_ns) / 1e9:.1f} s of samples"
                            if f.start_ns is not None and f.end_ns is not None else "no samples")
                    reason = f"stretch {k + 1} of {n} ({span}): {reason}"
                warnings.warn(reason, MagCalibrationWarning, stacklevel=2)
            segs.append(MagCalibrationSegment(edges[k], edges[k + 1], cal, reason))
        starts = [f.start_ns for f in self.fitters if f.start_ns is not None]
        ends = [f.end_ns for f in self.fitters if f.end_ns is not None]
        return SegmentedMagCalibration(tuple(segs), self.change_points, min(starts) if starts else None,
                                       max(ends) if ends else None)


Blocks = Callable[[], Iterable[tuple["NDArray[np.float64] | None", "NDArray[np.float64]", "NDArray[np.int64]"]]]
"""A recording as a function that streams it from its start, each time it is called: ``(acc or None, mag,
t_ns)`` blocks in time order."""


def fit_streamed(blocks: Blocks, fs: float) -> SegmentedMagCalibration:
    """The segmented calibration of a recording streamed by ``blocks`` (called once or twice, then once more
    for the delay): the first pass sums the change points' windows *and* fits the recording as one stretch,
    so a recording without a change point (the usual case) is read once for the fit; with change points a
    second pass fits each stretch (the first pass's whole-recording fit is then discarded).  A calibrated
    recording is read once more for the magnetometer's delay, until :attr:`~toolkit.calibration.latency.
    MagDelayEstimator.enough`.  Stretches that cannot be fitted warn (:class:`MagCalibrationWarning`)."""
    det = ChangePointDetector()
    whole = SegmentedFitter(fs, [])
    for a, m, t in blocks():
        det.add(m, t)
        whole.add(a, m, t)
    cps = det.finish()
    fitter = whole
    if cps:
        fitter = SegmentedFitter(fs, cps)
        for a, m, t in blocks():
            fitter.add(a, m, t)
    cal = fitter.finish()
    if not cal.calibrated:
        return cal
    delay = MagDelayEstimator(fs)
    for a, m, t in blocks():
        if a is not None:
            delay.add(a, cal.trusted(t, m))
            if delay.enough:
                break
    return with_delay(cal, delay.finish())


def fit_segmented_mag_calibration(acc: ArrayLike | None, mag: ArrayLike, fs: float, t_ns: ArrayLike | None = None,
                                  block: int = 65_536) -> SegmentedMagCalibration:
    """Change points, then a calibration per stretch, then the magnetometer's delay, over whole arrays
    (streamed in blocks of ``block``: :func:`fit_streamed`).

    ``acc`` (N, 3) m/s² with gravity, ``mag`` (N, 3) normalised, sensor frame; ``fs`` Hz; ``t_ns`` sample
    times (default: ``i / fs`` from 0).  A stretch that cannot be fitted gives a
    :class:`~toolkit.calibration.mag.MagCalibrationWarning` and stays uncalibrated.
    """
    m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
    a = None if acc is None else np.asarray(acc, dtype=np.float64).reshape(-1, 3)
    t = (np.round(np.arange(m.shape[0]) * (1e9 / fs)).astype(np.int64) if t_ns is None
         else np.asarray(t_ns, dtype=np.int64).reshape(-1))

    def blocks() -> Iterator[tuple[NDArray[np.float64] | None, NDArray[np.float64], NDArray[np.int64]]]:
        for i in range(0, m.shape[0], block):
            yield None if a is None else a[i : i + block], m[i : i + block], t[i : i + block]

    return fit_streamed(blocks, fs)


def with_delay(cal: SegmentedMagCalibration, delay: MagDelay | None) -> SegmentedMagCalibration:
    """``cal`` with the magnetometer delay ``delay`` (:class:`~toolkit.calibration.latency.MagDelayEstimator`
    over :meth:`SegmentedMagCalibration.trusted`)."""
    return replace(cal, delay=delay)
