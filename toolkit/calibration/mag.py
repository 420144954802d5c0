"""Magnetometer hard- and soft-iron calibration fitted from the recording itself.

**Model.**  An undisturbed magnetometer that carries magnetised (hard-iron) and magnetisable (soft-iron)
material reads ``m_raw = D · m + b`` for the local field ``m`` in the sensor frame: ``b`` is a constant
offset (a magnet fixed to the sensor is exactly that) and ``D`` a linear distortion.  The raw samples then
lie on an ellipsoid instead of a sphere.  The correction is

    ``m_corrected = W · (m_raw − b)``    (``MagCalibration.apply``: ``(m − offset) @ soft_iron.T``)

with ``W`` symmetric positive definite (the ellipsoid fixes ``W`` up to a rotation; the symmetric choice
rotates the field least) and scaled so that ``‖m_corrected‖ = 1`` on the fitted ellipsoid, the project's
normalised field (:mod:`toolkit.conventions`).  Without enough orientation coverage for the nine
parameters of ``b`` and ``W`` only the hard-iron offset and one scale are fitted (``W = I / r``).

**What is fitted on.** The recording is streamed (:class:`MagCalibrationFitter`): every finite mag sample
falls into a cube ("cell") of a fixed grid over the raw field space (edge :data:`CELL_EDGE`), and only the
per-cell count and sums are kept, so memory is bounded by the number of cells the field visits (at most
:data:`MAX_CELLS`; beyond that the grid is coarsened), never by the recording's length. Every cell is one
point of the fit, weighted by √count: each direction of the field counts about equally however long the
sensor rested there. Quasi-static samples (``| ‖a‖ − g | <`` :data:`STATIC_ACC_TOL`) also add their mean acc
direction to their cell, for the dip check.

**The fit** is a robust (Cauchy loss) least-squares fit of ``‖W (p − b)‖ = 1`` over the cell means ``p``,
started from a linear sphere fit; cells of a transient disturbance are outliers of it.

**The check.**  An undisturbed field has a constant norm and a constant dip angle to gravity.  Over the
cells, the robust spread (1.4826 · median absolute deviation) of the norm (relative to its median) and of
the dip angle (quasi-static cells) is measured before and after the correction; the calibration is
accepted only when both get smaller, or when the norm's spread falls below :data:`NORM_GAIN_WAIVES_DIP` of
its raw value (a large distortion, which the norm measures directly; the dip measures the accelerometer's
linear acceleration too).  Otherwise, and when the recording is too short or too still to fit
(too few samples or cells, or field directions that span too little of the sphere), a
:class:`MagCalibrationWarning` says why and no calibration is returned.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY

CELL_EDGE = 0.03
"""Edge of a grid cell in the normalised field's units (‖m‖ ≈ 1 as converted): 3 % of the field."""
MERGE_ROWS = 65_536
"""Rows buffered before they are summed into the cells (bounds the buffer; one grouping per batch)."""
MAX_CELLS = 40_000
"""Cells kept at most; beyond that the grid edge is doubled (bounded memory whatever the recording)."""
STATIC_ACC_TOL = 0.5
"""m/s²: a sample is quasi-static (its acc is gravity) when ``| ‖a‖ − g |`` is below this."""
MIN_SPAN_S = 5.0
"""A recording shorter than this (seconds) is too short to fit."""
MIN_SAMPLES = 250
"""...and one with fewer finite mag samples."""
MIN_CELLS = 40
"""Fewer occupied cells than this: the field hardly changed direction (too still)."""
MIN_STATIC_CELLS = 10
"""Quasi-static cells needed to measure the dip's spread."""
MIN_SPREAD_OFFSET = 0.08
"""Smallest ratio of the smallest to the largest eigenvalue of the covariance of the corrected field
directions for the hard-iron fit (0 for directions on one circle, 1 for the whole sphere; a cap of ±35° is
≈ 0.02, a hemisphere 0.25).  BROAD's slow/fast rotation trials: 0.32–0.45; the translation trials, which
rotate little: ≤ 0.06, where the fitted offsets were not trustworthy."""
MIN_SPREAD_SOFT = 0.2
"""...for the full hard + soft-iron fit (needs directions spread over about a hemisphere)."""
MIN_EXTENT = 0.25
"""Raw field points spread (RMS along their widest axis, relative to the median norm) above which a
degenerate fit is not blamed on a still sensor."""
NORM_GAIN_WAIVES_DIP = 0.5
"""A fit that brings the norm's relative spread below this share of its raw value is accepted even when the
dip's spread grows (the check, module docstring): a distortion that large is what the norm measures
directly, while the dip over quasi-static cells measures the accelerometer too — in BROAD 35's and 36's
magnet stretches (fast rotation) even the reference's exact field has a larger dip spread than the raw one
(per sample 9.9° vs 8.3°, 9.3° vs 8.4°), and the refused fits were 3.0° and 3.5° from it against the raw
field's 8.6° and 6.1° (docs/calibration.md)."""
MAX_ANISOTROPY = 1.5
"""Largest ratio of the soft-iron matrix's eigenvalues believed (larger: fall back to hard iron only)."""
COVERAGE_DIRECTIONS = 200
"""Directions (a Fibonacci sphere) for the reported coverage figure."""

_KEY_BITS = 21
_KEY_HALF = 1 << (_KEY_BITS - 1)


class MagCalibrationWarning(UserWarning):
    """A magnetometer calibration could not be fitted or was not accepted (the message says why)."""


@dataclass(frozen=True)
class MagCalibration:
    """A hard- and soft-iron correction of one sensor's magnetometer, with its fit quality.

    ``apply(mag) = (mag − offset) @ soft_iron.T``: raw normalised field -> corrected field of norm ≈ 1, both
    in the sensor frame.
    """

    offset: NDArray[np.float64]
    """Hard-iron offset ``b`` (3,) in the units of the mag it was fitted on (normalised, docs/design.md §2)."""
    soft_iron: NDArray[np.float64]
    """Symmetric positive definite ``W`` (3, 3), including the scale to a unit field."""
    model: str
    """``"hard-iron"`` (offset and one scale) or ``"hard+soft-iron"`` (offset and full ``W``)."""
    norm_spread_before: float
    """Robust spread of ‖m‖ over the cells relative to its median, raw."""
    norm_spread_after: float
    """...after the correction."""
    dip_spread_before_deg: float
    """Robust spread of the dip angle to gravity over the quasi-static cells (degrees), raw."""
    dip_spread_after_deg: float
    """...after the correction."""
    dip_deg: float
    """Median dip angle after the correction (degrees below the horizontal; > 0 in the northern hemisphere)."""
    coverage: float
    """Share (0–1) of the sphere of field directions (corrected) that the recording visited."""
    spread_ratio: float
    """Smallest / largest eigenvalue of the corrected cell directions' covariance (0 planar, 1 sphere)."""
    inlier_share: float
    """Share of the cells whose corrected norm is within 3 robust sigmas of 1."""
    samples: int
    """Finite mag samples fitted on."""
    static_samples: int
    """Quasi-static samples among them (used for the dip)."""
    cells: int
    """Grid cells (points of the fit)."""
    span_s: float
    """Time span of the samples fitted on, seconds."""
    start_ns: int | None = None
    """First sample time fitted on (ns since the epoch), when the times were given."""
    end_ns: int | None = None
    """Last sample time fitted on."""

    def apply(self, mag: ArrayLike) -> NDArray[np.float64]:
        """Corrected field ``(mag − offset) @ soft_iron.T`` for mag (..., 3); NaN rows stay NaN."""
        m = np.asarray(mag, dtype=np.float64)
        return (m - self.offset) @ self.soft_iron.T

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists for the arrays)."""
        d = asdict(self)
        d["offset"] = [float(v) for v in self.offset]
        d["soft_iron"] = [[float(v) for v in row] for row in self.soft_iron]
        return d


@dataclass
class _Cells:
    """Per-cell sums over the samples seen: sorted int64 keys and aligned sums."""

    keys: NDArray[np.int64]
    n: NDArray[np.float64]
    sm: NDArray[np.float64]
    ns: NDArray[np.float64]
    sms: NDArray[np.float64]
    sas: NDArray[np.float64]

    @staticmethod
    def empty() -> _Cells:
        return _Cells(np.empty(0, np.int64), np.empty(0), np.empty((0, 3)), np.empty(0), np.empty((0, 3)),
                      np.empty((0, 3)))

    @staticmethod
    def group(keys: NDArray[np.int64], n: NDArray[np.float64], sm: NDArray[np.float64], ns: NDArray[np.float64],
              sms: NDArray[np.float64], sas: NDArray[np.float64]) -> _Cells:
        """Sum rows with equal keys."""
        u, inv = np.unique(keys, return_inverse=True)
        k = u.size

        def s1(x: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.bincount(inv, weights=x, minlength=k)

        def s3(x: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.stack([s1(x[:, j]) for j in range(3)], axis=1)

        return _Cells(u, s1(n), s3(sm), s1(ns), s3(sms), s3(sas))

    def merge(self, o: _Cells) -> _Cells:
        return _Cells.group(np.concatenate([self.keys, o.keys]), np.concatenate([self.n, o.n]),
                            np.concatenate([self.sm, o.sm]), np.concatenate([self.ns, o.ns]),
                            np.concatenate([self.sms, o.sms]), np.concatenate([self.sas, o.sas]))


def _cell_keys(m: NDArray[np.float64], edge: float) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """int64 key of each row's grid cell and which rows fit in the key range."""
    idx = np.floor(m / edge)
    ok = np.all(np.abs(idx) < _KEY_HALF - 1, axis=1)
    i = idx[ok].astype(np.int64) + _KEY_HALF
    return (i[:, 0] << (2 * _KEY_BITS)) | (i[:, 1] << _KEY_BITS) | i[:, 2], ok


class MagCalibrationFitter:
    """Streaming fit of a :class:`MagCalibration`: :meth:`add` blocks in time order, then :meth:`finish`.

    ``fs`` is the sample rate in Hz (for the span when no times are given); ``g`` the gravity magnitude for
    the quasi-static test.  Memory is bounded by :data:`MAX_CELLS` whatever the number of samples.
    """

    def __init__(self, fs: float, g: float = GRAVITY):
        if not (fs > 0 and np.isfinite(fs)):
            raise ValueError(f"mag calibration: the sample rate must be > 0 Hz, not {fs}")
        self.fs = float(fs)
        self.g = float(g)
        self.edge = CELL_EDGE
        self.cells = _Cells.empty()
        self.samples = 0
        self.static_samples = 0
        self.rows = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._pending: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        self._pending_rows = 0
        self.reason: str | None = None
        """Why :meth:`finish` returned None (also issued as a :class:`MagCalibrationWarning`)."""

    def add(self, acc: ArrayLike | None, mag: ArrayLike, t_ns: ArrayLike | None = None) -> None:
        """Add a block: ``acc`` (n, 3) m/s² in the sensor frame (None: no dip check), ``mag`` (n, 3)
        normalised, ``t_ns`` (n,) sample times (optional). NaN rows are skipped."""
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        n = m.shape[0]
        if n == 0:
            return
        a = None if acc is None else np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        if a is not None and a.shape != m.shape:
            raise ValueError(f"mag calibration: acc {a.shape} and mag {m.shape} must have the same rows")
        if t_ns is not None:
            t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
            if t.size != n:
                raise ValueError(f"mag calibration: t_ns has {t.size} entries for {n} rows")
            self.start_ns = int(t[0]) if self.start_ns is None else self.start_ns
            self.end_ns = int(t[-1])
        self.rows += n
        self._pending.append((m.copy(), np.full_like(m, np.nan) if a is None else a.copy()))  # callers reuse arrays
        self._pending_rows += n
        if self._pending_rows >= MERGE_ROWS:
            self._merge_pending()

    def _merge_pending(self) -> None:
        """Sum the buffered rows into the cells (one grouping per :data:`MERGE_ROWS` rows, not per block:
        archives hand over ~1-s blocks)."""
        if not self._pending:
            return
        m = np.concatenate([p[0] for p in self._pending]) if len(self._pending) > 1 else self._pending[0][0]
        a = np.concatenate([p[1] for p in self._pending]) if len(self._pending) > 1 else self._pending[0][1]
        self._pending, self._pending_rows = [], 0
        fin = np.all(np.isfinite(m), axis=1)
        m, a = m[fin], a[fin]
        if m.shape[0] == 0:
            return
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # a damaged acc row: not static
            na = np.linalg.norm(a, axis=1)
            static = np.isfinite(na) & (np.abs(na - self.g) < STATIC_ACC_TOL)
            au = np.where(static[:, None], a / na[:, None], 0.0)
        keys, ok = _cell_keys(m, self.edge)
        m, static, au = m[ok], static[ok], au[ok]
        sf = static.astype(np.float64)
        blk = _Cells.group(keys, np.ones(m.shape[0]), m, sf, m * sf[:, None], au)
        self.cells = self.cells.merge(blk)
        self.samples += int(m.shape[0])
        self.static_samples += int(static.sum())
        while self.cells.keys.size > MAX_CELLS:
            self._coarsen()

    def _coarsen(self) -> None:
        self.edge *= 2.0
        c = self.cells
        keys, ok = _cell_keys(c.sm / c.n[:, None], self.edge)
        self.cells = _Cells.group(keys, c.n[ok], c.sm[ok], c.ns[ok], c.sms[ok], c.sas[ok])

    def _fail(self, why: str) -> None:
        self.reason = why
        warnings.warn(why, MagCalibrationWarning, stacklevel=3)

    def finish(self) -> MagCalibration | None:
        """Fit, check and return the calibration, or None with a :class:`MagCalibrationWarning` (and
        :attr:`reason`) when the recording cannot be fitted or the fit does not make the field more
        constant."""
        self._merge_pending()
        span_s = ((self.end_ns - self.start_ns) / 1e9 if self.start_ns is not None and self.end_ns is not None
                  else max(self.rows - 1, 0) / self.fs)
        c = self.cells
        if self.samples < MIN_SAMPLES or span_s < MIN_SPAN_S:
            self._fail(f"mag calibration: the recording is too short to fit ({self.samples} finite mag samples "
                       f"over {span_s:.1f} s; needs {MIN_SAMPLES} over {MIN_SPAN_S:g} s); left uncalibrated")
            return None
        p = c.sm / c.n[:, None]
        w = np.sqrt(c.n)
        if c.keys.size < MIN_CELLS:
            self._fail(f"mag calibration: the recording is too still to fit (the field visited {c.keys.size} "
                       f"grid cells, needs {MIN_CELLS}: rotate the sensor through more orientations); left "
                       "uncalibrated")
            return None
        static = c.ns > 0
        if int(static.sum()) < MIN_STATIC_CELLS:
            self._fail(f"mag calibration: too few quasi-static samples to check the dip angle "
                       f"({int(static.sum())} cells with | |a| - g | < {STATIC_ACC_TOL} m/s^2; needs "
                       f"{MIN_STATIC_CELLS}); left uncalibrated")
            return None
        offset, soft, sigma, spread = _fit_sphere(p, w)
        if spread < MIN_SPREAD_OFFSET and _spread_ratio(p) >= MIN_SPREAD_OFFSET and _extent(p) >= MIN_EXTENT:
            self._fail("mag calibration: no single ellipsoid fits the field (it spans the sphere, but every fit "
                       "degenerates: a disturbance that moves with the sensor part of the time, or a calibration "
                       "that changed during the recording?); left uncalibrated")
            return None
        if spread < MIN_SPREAD_OFFSET:
            self._fail(f"mag calibration: the recording is too still to fit (its field directions span too little "
                       f"of the sphere: eigenvalue ratio {spread:.3f}, needs {MIN_SPREAD_OFFSET}; rotate the sensor "
                       "through more orientations); left uncalibrated")
            return None
        model = "hard-iron"
        if spread >= MIN_SPREAD_SOFT:
            full = _fit_full(p, w, offset, soft, sigma)
            if full is not None:
                offset, soft, sigma = full
                model = "hard+soft-iron"
        ms = c.sms[static] / c.ns[static, None]
        as_ = c.sas[static] / c.ns[static, None]
        norm_before = _relative_spread(np.linalg.norm(p, axis=1))
        dip_before = _robust_spread(_dip_deg(ms, as_))
        corr = (p - offset) @ soft.T
        norms = np.linalg.norm(corr, axis=1)
        norm_after = _relative_spread(norms)
        dips = _dip_deg((ms - offset) @ soft.T, as_)
        dip_after = _robust_spread(dips)
        large = norm_after < NORM_GAIN_WAIVES_DIP * norm_before
        if not (norm_after < norm_before and (dip_after < dip_before or large)):
            self._fail(f"mag calibration: the fit does not make the field more constant (norm spread "
                       f"{norm_before:.4f} -> {norm_after:.4f}, dip spread {dip_before:.2f} -> {dip_after:.2f} deg); "
                       "left uncalibrated")
            return None
        u = corr / norms[:, None]
        self.reason = None
        return MagCalibration(
            offset=offset, soft_iron=soft, model=model,
            norm_spread_before=norm_before, norm_spread_after=norm_after,
            dip_spread_before_deg=dip_before, dip_spread_after_deg=dip_after,
            dip_deg=float(np.median(dips)), coverage=_coverage(u), spread_ratio=_spread_ratio(u),
            inlier_share=float(np.mean(np.abs(norms - 1.0) < 3.0 * sigma)),
            samples=self.samples, static_samples=self.static_samples, cells=int(c.keys.size), span_s=float(span_s),
            start_ns=self.start_ns, end_ns=self.end_ns)


def fit_mag_calibration(acc: ArrayLike | None, mag: ArrayLike, fs: float, t_ns: ArrayLike | None = None,
                        block: int = 65_536) -> MagCalibration | None:
    """Fit a hard- and soft-iron calibration over whole arrays (streamed in blocks of ``block`` rows).

    ``acc`` (N, 3) m/s² with gravity, ``mag`` (N, 3) normalised (≈ 1), both in the sensor frame; ``fs`` Hz;
    ``t_ns`` optional sample times.  Returns None, with a :class:`MagCalibrationWarning` saying why, when
    the recording is too short or too still, or when the fit does not make the norm and dip more constant.
    """
    m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
    a = None if acc is None else np.asarray(acc, dtype=np.float64).reshape(-1, 3)
    t = None if t_ns is None else np.asarray(t_ns, dtype=np.int64).reshape(-1)
    fitter = MagCalibrationFitter(fs)
    for i in range(0, m.shape[0], block):
        fitter.add(None if a is None else a[i : i + block], m[i : i + block], None if t is None else t[i : i + block])
    return fitter.finish()


# ---------------------------------------------------------------------------------------------------------
# fit and quality measures
# ---------------------------------------------------------------------------------------------------------


def _robust_spread(x: NDArray[np.float64]) -> float:
    """1.4826 · median absolute deviation (the standard deviation for normal data)."""
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _relative_spread(norms: NDArray[np.float64]) -> float:
    return _robust_spread(norms) / float(np.median(norms))


def _dip_deg(m: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Dip of the field below the horizontal (degrees): ``asin(−m̂·â)`` with ``a`` pointing up."""
    c = np.einsum("ij,ij->i", m, a) / (np.linalg.norm(m, axis=1) * np.linalg.norm(a, axis=1))
    return np.degrees(np.arcsin(np.clip(-c, -1.0, 1.0)))


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _spread_ratio(p: NDArray[np.float64]) -> float:
    """Smallest / largest eigenvalue of the covariance of points ``p`` (k, 3)."""
    if p.shape[0] < 4:
        return 0.0
    ev = np.linalg.eigvalsh(np.cov(p, rowvar=False))
    return float(max(ev[0], 0.0) / ev[-1]) if ev[-1] > 0 else 0.0


def _extent(p: NDArray[np.float64]) -> float:
    """RMS spread of points ``p`` along their widest axis relative to their median norm."""
    if p.shape[0] < 2:
        return 0.0
    return float(np.sqrt(max(np.linalg.eigvalsh(np.cov(p, rowvar=False))[-1], 0.0))
                 / np.median(np.linalg.norm(p, axis=1)))


def _coverage(u: NDArray[np.float64]) -> float:
    """Share of :data:`COVERAGE_DIRECTIONS` equal-area cells (nearest Fibonacci direction) holding a unit
    vector of ``u``."""
    k = COVERAGE_DIRECTIONS
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    nearest = np.argmax(u @ d.T, axis=1)
    return float(np.unique(nearest).size / k)


def _sym(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])


def _fit_sphere(p: NDArray[np.float64], w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                         float, float]:
    """Robust fit of the hard-iron model ``‖s (p − b)‖ = 1`` (``W = s·I``) to points ``p`` with weights
    ``w``: returns (b, W, residual sigma, spread ratio of the corrected directions).

    Cauchy-loss least squares from two starts — the origin with the median norm (the field as converted)
    and the weighted linear sphere fit ``‖p‖² = 2 p·c + d``.  Of the fits whose corrected directions are
    not degenerate (:func:`_spread_ratio` ≥ :data:`MIN_SPREAD_OFFSET`; a sphere far larger than the
    points passes through any small patch of them) the one with the lower robust cost wins: a transient
    disturbance can pull the linear fit far off.  With none, the best degenerate one is returned (the
    caller refuses it by its spread ratio).
    """
    sw = np.sqrt(w / w.mean())
    lhs = np.column_stack([2.0 * p, np.ones(p.shape[0])]) * sw[:, None]
    sol = np.linalg.lstsq(lhs, np.einsum("ij,ij->i", p, p) * sw, rcond=None)[0]
    r_lin = float(np.sqrt(max(sol[3] + sol[:3] @ sol[:3], 1e-12)))
    starts = [(np.zeros(3), float(np.median(np.linalg.norm(p, axis=1)))), (sol[:3], r_lin)]
    sigma = max(_robust_spread(np.linalg.norm(p, axis=1) / starts[0][1] - 1.0), 2e-3)

    def res(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return sw * (np.exp(x[3]) * np.linalg.norm(p - x[:3], axis=1) - 1.0)

    def jac(x: NDArray[np.float64]) -> NDArray[np.float64]:
        d = p - x[:3]
        nd = np.linalg.norm(d, axis=1, keepdims=True)
        s = np.exp(x[3])
        return sw[:, None] * np.hstack([-s * d / nd, s * nd])

    def cost(r: NDArray[np.float64]) -> float:
        return float(np.sum(np.log1p((r / sigma) ** 2)))

    from scipy.optimize import least_squares

    fits = []
    for c0, r0 in starts:
        f = least_squares(res, np.r_[c0, -np.log(r0)], jac=jac, loss="cauchy", f_scale=sigma, x_scale="jac",
                          max_nfev=100)
        b, soft = f.x[:3], np.exp(f.x[3]) * np.eye(3)
        spread = _spread_ratio(_unit((p - b) @ soft.T))
        fits.append((spread < MIN_SPREAD_OFFSET, cost(f.fun), b, soft, spread))
    _, _, b, soft, spread = min(fits, key=lambda t: (t[0], t[1]))
    sigma_s = max(_robust_spread(np.linalg.norm((p - b) @ soft.T, axis=1) - 1.0), 2e-3)
    return b, soft, sigma_s, spread


def _fit_full(p: NDArray[np.float64], w: NDArray[np.float64], b_s: NDArray[np.float64], soft_s: NDArray[np.float64],
              sigma_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64], float] | None:
    """Robust fit of the full model ``‖W (p − b)‖ = 1`` (W symmetric) started from the hard-iron fit;
    None when ``W`` is not positive definite or more anisotropic than :data:`MAX_ANISOTROPY`."""
    sw = np.sqrt(w / w.mean())

    def res(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return sw * (np.linalg.norm((p - x[:3]) @ _sym(x[3:]), axis=1) - 1.0)

    def jac(x: NDArray[np.float64]) -> NDArray[np.float64]:
        d = p - x[:3]
        y = d @ _sym(x[3:])
        ny = np.linalg.norm(y, axis=1, keepdims=True)
        u = y / ny
        j = np.empty((p.shape[0], 9))
        j[:, :3] = -u @ _sym(x[3:])
        j[:, 3:6] = u * d
        j[:, 6] = u[:, 0] * d[:, 1] + u[:, 1] * d[:, 0]
        j[:, 7] = u[:, 0] * d[:, 2] + u[:, 2] * d[:, 0]
        j[:, 8] = u[:, 1] * d[:, 2] + u[:, 2] * d[:, 1]
        return sw[:, None] * j

    from scipy.optimize import least_squares

    k = soft_s[0, 0]
    f = least_squares(res, np.r_[b_s, k, k, k, 0.0, 0.0, 0.0], jac=jac, loss="cauchy", f_scale=sigma_s,
                      x_scale="jac", max_nfev=100)
    soft = _sym(f.x[3:])
    ev = np.linalg.eigvalsh(soft)
    if ev[0] <= 0 or ev[-1] / ev[0] > MAX_ANISOTROPY:
        return None
    b = f.x[:3]
    return b, soft, max(_robust_spread(np.linalg.norm((p - b) @ soft.T, axis=1) - 1.0), 2e-3)
