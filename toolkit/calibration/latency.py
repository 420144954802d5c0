"""The magnetometer's delay relative to the accelerometer, estimated from the recording, and its correction.

**Why.**  Many IMUs sample (or filter) the magnetometer later than the accelerometer.  An estimator that fuses
the two then pairs the gravity of one instant with the field of an earlier one, and while the sensor turns
that is an orientation error proportional to the rate (BROAD's magnetometer: about 4 samples, 14 ms, behind
its accelerometer, which the reference shows to within 0.2 sample).

**Criterion.**  In an undisturbed (calibrated) field the angle between gravity and the field — the dip — is
constant whatever the orientation.  A delay ``d`` of the field makes the measured dip ``asin(−â(t)·m̂(t−d))``
vary with the rotation, so ``d`` is the shift of the field that makes the dip most constant: for every
integer sample shift ``ℓ`` in ``[−K, K]`` (``K`` = :data:`MAX_DELAY_S` · fs) the variance of
``asin(−â(t)·m̂(t+ℓ))`` is summed over the quasi-static samples, and the minimum, refined by a parabola
through its neighbours, is the delay (sub-sample).  Quasi-static: ``| ‖a‖ − g | <`` :data:`STATIC_TOL` and
``‖a − ā‖ <`` :data:`STATIC_TOL` (``ā`` the :data:`SMOOTH_S` moving average: no jerk), where the
accelerometer reads gravity; both vectors are averaged over :data:`SMOOTH_S` (the same filter on both, so
their relative timing is kept) against sample noise.  The variance is taken within :data:`CHUNK_S` chunks (a
slow drift of the dip does not count) and pooled.

**Is it known?**  The chunks are dealt round-robin into :data:`GROUPS` groups; each group gives its own
estimate, and their spread gives a standard error.  The delay is used only when enough quasi-static samples
turned the sensor (:data:`MIN_STATIC_S`), every estimate lies inside the searched range, and it differs from
zero by more than :data:`SIGNIFICANCE` standard errors and :data:`MIN_DELAY_SAMPLES` of a sample; otherwise
it is 0 (not corrected).

**Correction** (:func:`shift_field`, :class:`FieldRealigner`): the field at sample time ``t`` is replaced by
the (linearly interpolated) field at ``t + d``; rows beyond the recording's ends take the nearest sample.
Streaming holds back the rows whose ``t + d`` has not arrived yet (at most ``d`` of samples), so the result
does not depend on how the recording is cut into blocks.

**Misalignment** (:attr:`MagDelay.rotation_estimate_rad`).  The magnetometer's axes may be turned a little
against the accelerometer's (two chips on one board); the hard/soft-iron fit cannot see that (its ``W`` is
symmetric: the ellipsoid fixes it only up to a rotation), but the dip can: with the field turned by a small
rotation vector ``θ`` the dip becomes ``dip − θ·g``, ``g = (m̂ × â) / cos(dip)`` to first order, so the
within-chunk variance of the dip is the quadratic ``S − 2 θ·b + θᵀ G θ`` of sums that are kept per lag and
group (``b = Σ (dip − mean)(g − mean)``, ``G = Σ (g − mean)(g − mean)ᵀ``), and its minimum, one Gauss–Newton
step from no rotation, is ``θ = G⁻¹ b`` (at the delay's shift; the delay is then estimated once more with the
field turned).  It counts as known when, fitted on three groups, it makes the dip more constant on the fourth
(summed over the four: cross-validated), when ``Σ (θᵢ / seᵢ)² >`` :data:`ROTATION_CHI2` (the groups'
spread), and when it is at most :data:`MAX_ROTATION_DEG`.  It is estimated, stored and reported; applied
(``m_corrected = R W (m − b)``, ``R = exp([θ]×)``, before the shift) only with :data:`APPLY_ROTATION`,
which is off: on BROAD it did not help.

Memory is bounded: the estimator keeps ``2K + SMOOTH_S · fs`` rows of context and per-chunk sums.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY, quat_to_matrix

MAX_DELAY_S = 0.05
"""Largest delay searched (seconds, either sign): 14 samples at BROAD's 285.7 Hz, 5 at 100 Hz."""
SMOOTH_S = 0.1
"""Moving-average window (seconds) of both vectors, and of the jerk test."""
STATIC_TOL = 0.3
"""m/s²: quasi-static when ``| ‖a‖ − g |`` and ``‖a − ā‖`` are both below this."""
CHUNK_S = 10.0
"""The dip's variance is taken within chunks of this length (seconds)."""
GROUPS = 4
"""Chunks are dealt round-robin into this many groups for the standard error."""
MIN_STATIC_S = 20.0
"""Quasi-static samples (seconds' worth) needed for an estimate."""
ENOUGH_STATIC_S = 600.0
"""Quasi-static samples (seconds' worth) after which more change nothing that matters: :attr:`MagDelayEstimator.
enough` tells the caller to stop feeding (a long recording costs what its first ten quasi-static minutes cost)."""
MAX_ROTATION_DEG = 3.0
"""Largest misalignment believed (degrees): chips on one board are aligned to a degree or two; more is not a
misalignment but something the dip's other errors make up."""
ROTATION_CHI2 = 14.16
"""The rotation is applied only when ``Σ (θᵢ / seᵢ)²`` exceeds this (3 degrees of freedom: 3 σ)..."""
APPLY_ROTATION = False
"""Whether a misalignment that passes its tests is applied.  False (estimated, stored and reported only):
on BROAD it passes its tests on no trial (02, 05, 07: not more constant on the chunks left out; 03: chi²
10.5), its estimates on the one sensor's trials disagree beyond a misalignment's constancy (02 (+0.31, +0.18,
+0.13)°, 03 (−1.08, −0.29, −0.94)°, 05 (+0.25, −0.46, −0.57)°, standard errors 0.24–0.79°), and applied
regardless it changes ``gyrofree`` on 02 / 03 / 05 by +0.13 / −0.06 / +0.24° (docs/calibration.md)."""
EVAL_ROWS = 32_768
"""Rows buffered before they are evaluated together."""
EVAL_RATE_HZ = 50.0
"""The dip is evaluated on every n-th sample, n = round(fs / this): consecutive samples of a smoothed signal
say the same (all samples enter the moving means)."""
SIGNIFICANCE = 3.0
"""The delay is used only when it is this many standard errors away from zero..."""
MIN_DELAY_SAMPLES = 0.1
"""...and at least this share of a sample period (smaller shifts change nothing that matters)."""

VALUE_LIMIT = 1e6
"""Rows with a component beyond this (m/s² or field units) are damaged readings and are skipped."""


@dataclass(frozen=True)
class MagDelay:
    """The magnetometer's delay behind the accelerometer (seconds; > 0: the field arrives late), and the
    misalignment of its axes to the accelerometer's."""

    delay_s: float
    """The delay applied (0 when it was not established)."""
    se_s: float
    """Its standard error from the groups' spread (seconds; NaN when not estimated)."""
    estimate_s: float
    """The estimate before the significance test (NaN when there was none)."""
    static_s: float
    """Quasi-static samples used, in seconds."""
    reason: str = ""
    """Why no delay is applied ('' when one is)."""
    rotation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Rotation vector (radians) of the misalignment applied: the field's axes turned onto the
    accelerometer's, ``m_aligned = R m`` with ``R = exp([rotation_rad]×)`` (0: none)."""
    rotation_se_rad: tuple[float, float, float] = (float("nan"),) * 3  # type: ignore[assignment]
    """Standard errors of the estimate's components (the groups' spread; NaN when there was none)."""
    rotation_estimate_rad: tuple[float, float, float] = (float("nan"),) * 3  # type: ignore[assignment]
    """The estimate before the tests and :data:`APPLY_ROTATION` (NaN when there was none)."""
    rotation_reason: str = ""
    """Why no rotation is applied ('' when one is)."""

    @property
    def rotated(self) -> bool:
        """Whether a misalignment is corrected (:attr:`rotation` is not None)."""
        return any(self.rotation_rad)

    @cached_property
    def rotation(self) -> NDArray[np.float64] | None:
        """The rotation matrix ``R`` applied to the field (None: none); built once, on first use."""
        if not self.rotated:
            return None
        from toolkit.quaternion_kernel import qexp  # compiled: loaded only when a rotation is applied

        return quat_to_matrix(np.array(qexp(*self.rotation_rad)))


def _moving_mean(x: NDArray[np.float64], w: int) -> NDArray[np.float64]:
    """Centred moving mean over ``w`` rows (odd); NaN where the window is incomplete or holds a NaN row."""
    n = x.shape[0]
    out = np.full_like(x, np.nan)
    if n < w:
        return out
    fin = np.all(np.isfinite(x), axis=1)
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), np.where(fin[:, None], x, 0.0)]), axis=0)
    cn = np.concatenate([[0], np.cumsum(fin)])
    h = w // 2
    full = (cn[w:] - cn[:-w]) == w
    out[h : n - h] = np.where(full[:, None], (c[w:] - c[:-w]) / w, np.nan)
    return out


def _parabola_min(v: NDArray[np.float64]) -> float | None:
    """Sub-sample position of the minimum of ``v`` (index units), None when it lies at an end."""
    j = int(np.nanargmin(v))
    if j == 0 or j == v.size - 1:
        return None
    y0, y1, y2 = v[j - 1], v[j], v[j + 1]
    den = y0 - 2.0 * y1 + y2
    return float(j) if den <= 0 else float(j + 0.5 * (y0 - y2) / den)


class MagDelayEstimator:
    """Streaming estimate of :class:`MagDelay` (module docstring): :meth:`add` blocks of acc (m/s²) and the
    *calibrated* field (any scale; NaN rows where the field is not trusted) in time order, then
    :meth:`finish`.  ``fs`` Hz: the sample shifts are in rows of the stream."""

    def __init__(self, fs: float, g: float = GRAVITY):
        self.fs = float(fs)
        self.g = float(g)
        self.k = max(1, int(np.ceil(MAX_DELAY_S * fs)))
        self.w = max(1, int(round(SMOOTH_S * fs))) | 1
        self.chunk = max(1, int(round(CHUNK_S * fs)))
        self.h = self.w // 2
        self.step = max(1, int(round(fs / EVAL_RATE_HZ)))
        self._a = np.empty((0, 3))
        self._m = np.empty((0, 3))
        self._start = 0  # global row index of self._a[0]
        self._next = 0  # next global row to evaluate
        nl = 2 * self.k + 1
        self._open: dict[int, NDArray[np.float64]] = {}  # chunk -> [n, s1(ℓ)…, s2(ℓ)…]
        self.n = np.zeros(GROUPS)
        self.ss = np.zeros((GROUPS, nl))
        self.sb = np.zeros((GROUPS, nl, 3))  # within-chunk Σ (dip − mean)(g − mean) per lag, g = ∂(−dip)/∂θ
        self.sg = np.zeros((GROUPS, nl, 3, 3))  # within-chunk Σ (g − mean)(g − mean)ᵀ
        self.static = 0
        self._pending: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        self._pending_rows = 0

    @property
    def enough(self) -> bool:
        """Whether :data:`ENOUGH_STATIC_S` of quasi-static samples have gone in (more may still be added)."""
        return self.static * self.step / self.fs >= ENOUGH_STATIC_S

    def add(self, acc: ArrayLike, mag: ArrayLike) -> None:
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"mag delay: acc {a.shape} and mag {m.shape} must have the same rows")
        # a damaged row (NaN, or values no sensor reads, which would overflow the squares) takes no part
        bad = ~(np.all(np.abs(a) < VALUE_LIMIT, axis=1) & np.all(np.abs(m) < VALUE_LIMIT, axis=1))
        if bad.any():
            a, m = np.where(bad[:, None], np.nan, a), np.where(bad[:, None], np.nan, m)
        self._pending.append((a.copy(), m.copy()))  # callers reuse their arrays
        self._pending_rows += a.shape[0]
        if self._pending_rows >= EVAL_ROWS:
            self._merge_pending()

    def _merge_pending(self, final: bool = False) -> None:
        """Evaluate the buffered rows (one pass per :data:`EVAL_ROWS` rows, not per block: archives hand over
        ~1-s blocks)."""
        if self._pending:
            self._a = np.vstack([self._a, *[p[0] for p in self._pending]])
            self._m = np.vstack([self._m, *[p[1] for p in self._pending]])
            self._pending, self._pending_rows = [], 0
        self._evaluate(final=final)

    def _evaluate(self, final: bool) -> None:
        k, h = self.k, self.h
        n = self._a.shape[0]
        lo = self._next - self._start
        hi = n - k - h  # rows whose every shifted, smoothed field is available
        if final:
            hi = n - k - h
        if hi <= lo:
            return
        with np.errstate(invalid="ignore", divide="ignore"):
            na = np.linalg.norm(self._a, axis=1)
            a_s = _moving_mean(self._a, self.w)
            m_s = _moving_mean(self._m / np.linalg.norm(self._m, axis=1, keepdims=True), self.w)
            au = a_s / np.linalg.norm(a_s, axis=1, keepdims=True)
            mu = m_s / np.linalg.norm(m_s, axis=1, keepdims=True)
            rows = np.arange(lo, hi)
            rows = rows[(rows - k >= 0) & ((rows + self._start) % self.step == 0)]
            jerk = np.linalg.norm(self._a[rows] - a_s[rows], axis=1)
            ar = au[rows]
            ok = (np.abs(na[rows] - self.g) < STATIC_TOL) & (jerk < STATIC_TOL) & np.all(np.isfinite(ar), axis=1)
            dips, gs = [], []
            for ell in range(-k, k + 1):
                v = mu[rows + ell]
                c = np.einsum("ij,ij->i", ar, v)
                dips.append(np.arcsin(np.clip(-c, -1.0, 1.0)))
                # the dip of R v for a small rotation θ: dip − θ·g, g = (v × a) / cos(dip)
                gs.append(np.cross(v, ar) / np.sqrt(np.maximum(1.0 - c * c, 1e-12))[:, None])
            d = np.stack(dips, axis=1)  # (rows, lags)
            gd = np.stack(gs, axis=1)  # (rows, lags, 3)
        ok &= np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(gd), axis=(1, 2))
        rows_g = rows[ok] + self._start
        d, gd = d[ok], gd[ok]
        self.static += int(rows_g.size)
        chunks = rows_g // self.chunk
        nl = 2 * k + 1
        for c in np.unique(chunks):
            sel = chunks == c
            x, g = d[sel], gd[sel]
            acc_ = self._open.setdefault(int(c), np.zeros(1 + nl * 17))
            acc_[0] += x.shape[0]
            body = acc_[1:].reshape(nl, 17)  # per lag: Σd, Σd², Σg (3), Σdg (3), Σggᵀ (9)
            body[:, 0] += x.sum(axis=0)
            body[:, 1] += (x * x).sum(axis=0)
            body[:, 2:5] += g.sum(axis=0)
            body[:, 5:8] += np.einsum("rl,rli->li", x, g)
            body[:, 8:] += np.einsum("rli,rlj->lij", g, g).reshape(nl, 9)
        self._next = hi + self._start
        current = self._next // self.chunk
        for c in [c for c in self._open if c < current or final]:
            self._close(c)
        keep = max(0, hi - k - h - 1)
        self._a, self._m = self._a[keep:], self._m[keep:]
        self._start += keep

    def _close(self, c: int) -> None:
        s = self._open.pop(c)
        nl = 2 * self.k + 1
        n = s[0]
        if n < 2:
            return
        g = c % GROUPS
        body = s[1:].reshape(nl, 17)
        sd, sg = body[:, 0], body[:, 2:5]
        self.n[g] += n
        self.ss[g] += body[:, 1] - sd ** 2 / n  # within-chunk sums of squared deviations
        self.sb[g] += body[:, 5:8] - sd[:, None] * sg / n
        self.sg[g] += body[:, 8:].reshape(nl, 3, 3) - sg[:, :, None] * sg[:, None, :] / n

    def finish(self) -> MagDelay:
        self._merge_pending(final=True)
        for c in list(self._open):
            self._close(c)
        static_s = self.static * self.step / self.fs
        nan = float("nan")
        if static_s < MIN_STATIC_S or np.any(self.n < 2):
            return MagDelay(0.0, nan, nan, static_s, f"mag delay: too few quasi-static samples ({static_s:.1f} s, "
                            f"needs {MIN_STATIC_S:g} s spread over the recording); not corrected",
                            rotation_reason="mag alignment: too few quasi-static samples; not corrected")
        theta = np.zeros(3)
        first = self._delay(theta)
        if first is None:
            return MagDelay(0.0, nan, nan, static_s, f"mag delay: the dip is most constant at the end of the "
                            f"searched range (±{MAX_DELAY_S * 1e3:g} ms); not corrected",
                            rotation_reason="mag alignment: not estimated (the dip is no function of the delay "
                            "here: the field is not undisturbed)")
        rot = self._rotation(int(round(first[0] * self.fs)) + self.k)
        if any(rot[0]) and not APPLY_ROTATION:
            rot = ((0.0, 0.0, 0.0), rot[1], rot[2], f"{describe_rotation(rot[2], rot[1])}, passes its tests, "
                   "reported only (APPLY_ROTATION); not corrected")
        if any(rot[0]):  # with the misalignment removed, the delay once more (the two are estimated jointly)
            again = self._delay(np.asarray(rot[0]))
            first = again if again is not None else first
        est, se, delay, reason = first
        return MagDelay(delay, se, est, static_s, reason, *rot)

    def _delay(self, theta: NDArray[np.float64]) -> tuple[float, float, float, str] | None:
        """(estimate, standard error, delay applied, why not) from the dip's variance per shift with the field
        turned by ``theta``; None when the minimum lies at the end of the range."""
        def var(ss: NDArray[np.float64], sb: NDArray[np.float64], sg: NDArray[np.float64], n: float) \
                -> NDArray[np.float64]:
            return (ss - 2.0 * sb @ theta + np.einsum("i,lij,j->l", theta, sg, theta)) / n

        pooled = _parabola_min(var(self.ss.sum(axis=0), self.sb.sum(axis=0), self.sg.sum(axis=0), self.n.sum()))
        groups = [_parabola_min(var(self.ss[g], self.sb[g], self.sg[g], self.n[g])) for g in range(GROUPS)]
        if pooled is None or any(x is None for x in groups):
            return None
        est = (pooled - self.k) / self.fs
        se = float(np.std([(x - self.k) / self.fs for x in groups], ddof=1) / np.sqrt(GROUPS))  # type: ignore[operator]
        if not (abs(est) > SIGNIFICANCE * se and abs(est) * self.fs >= MIN_DELAY_SAMPLES):
            return est, se, 0.0, (f"mag delay: {est * 1e3:.1f} ± {se * 1e3:.1f} ms is not distinguishable from 0; "
                                  "not corrected")
        return est, se, est, ""

    def _rotation(self, lag: int) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                           tuple[float, float, float], str]:
        """The misalignment at shift index ``lag``: the rotation that makes the dip most constant (one
        Gauss–Newton step from none: ``θ = (Σ g gᵀ)⁻¹ Σ g (dip − mean)``), applied only when it is known —
        it makes the dip more constant on each group of chunks *left out* of its fit (cross-validated), its
        components are jointly :data:`ROTATION_CHI2` from zero in the groups' standard errors, and it is at
        most :data:`MAX_ROTATION_DEG`."""
        zero, nan3 = (0.0, 0.0, 0.0), (float("nan"),) * 3
        sg, sb, ss = self.sg[:, lag], self.sb[:, lag], self.ss[:, lag]
        try:
            theta = np.linalg.solve(sg.sum(axis=0), sb.sum(axis=0))
            each = np.array([np.linalg.solve(sg[g], sb[g]) for g in range(GROUPS)])
            out = [np.linalg.solve(sg.sum(axis=0) - sg[g], sb.sum(axis=0) - sb[g]) for g in range(GROUPS)]
        except np.linalg.LinAlgError:
            return zero, nan3, nan3, "mag alignment: the orientations do not determine a rotation; not corrected"
        se = each.std(axis=0, ddof=1) / np.sqrt(GROUPS)
        cv = sum(ss[g] - 2.0 * out[g] @ sb[g] + out[g] @ sg[g] @ out[g] for g in range(GROUPS))
        t3 = (float(theta[0]), float(theta[1]), float(theta[2]))
        s3 = (float(se[0]), float(se[1]), float(se[2]))
        deg = float(np.degrees(np.linalg.norm(theta)))
        chi2 = float(np.sum((theta / se) ** 2))
        if not cv < ss.sum():
            why = "not more constant on the chunks left out of its fit"
        elif not chi2 > ROTATION_CHI2:
            why = f"not distinguishable from none (chi² {chi2:.1f}, needs {ROTATION_CHI2})"
        elif deg > MAX_ROTATION_DEG:
            why = f"{deg:.1f}° is more than a misalignment ({MAX_ROTATION_DEG:g}°)"
        else:
            return t3, s3, t3, ""
        return zero, s3, t3, f"{describe_rotation(t3, s3)}: {why}; not corrected"


def describe_rotation(rot: tuple[float, float, float], se: tuple[float, float, float]) -> str:
    """``mag alignment (x, y, z) ± (…)° estimated`` of a rotation vector and its standard errors (radians)."""
    r, s = np.degrees(rot), np.degrees(se)
    return (f"mag alignment ({r[0]:+.2f}, {r[1]:+.2f}, {r[2]:+.2f})° ± ({s[0]:.2f}, {s[1]:.2f}, {s[2]:.2f})° "
            "estimated")


def _at(t: NDArray[np.int64], m: NDArray[np.float64], tq: NDArray[np.int64]) -> NDArray[np.float64]:
    """``m`` linearly interpolated at times ``tq`` (ns, integers: the weights come from exact integer
    differences, so the result does not depend on which rows around them are given); beyond the ends the
    nearest row."""
    if t.size == 1:
        return np.repeat(m, tq.size, axis=0)
    j = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
    w = np.clip((tq - t[j]) / (t[j + 1] - t[j]), 0.0, 1.0)[:, None]
    with np.errstate(invalid="ignore"):
        mid = m[j] + w * (m[j + 1] - m[j])
    return np.where(w == 0.0, m[j], np.where(w == 1.0, m[j + 1], mid))  # on a sample: that sample, NaN or not


def shift_field(t_ns: ArrayLike, mag: ArrayLike, delay_s: float) -> NDArray[np.float64]:
    """The field at ``t + delay_s`` for every sample time ``t`` (ns), linearly interpolated between the two
    samples around it (a NaN neighbour gives NaN); the ends take the nearest sample."""
    m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
    if delay_s == 0 or m.shape[0] == 0:
        return m
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    return _at(t, m, t + int(round(delay_s * 1e9)))


class FieldRealigner:
    """Streaming :func:`shift_field`: :meth:`feed` blocks of ``(t_ns, acc, mag, gyr)`` (acc/gyr may be None)
    and get back the rows whose shifted field is known, all columns held back together; :meth:`flush` at the
    end returns the rest.  The output equals :func:`shift_field` of the whole recording, whatever the blocks."""

    def __init__(self, delay_s: float):
        self.delay_ns = int(round(float(delay_s) * 1e9))
        self._t = np.empty(0, np.int64)
        self._cols: list[NDArray[np.float64] | None] | None = None
        self._done = 0  # rows of the buffer already returned (kept as the past context)

    def feed(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None, mag: NDArray[np.float64] | None,
             gyr: NDArray[np.float64] | None) -> tuple[NDArray[np.int64], list[NDArray[np.float64] | None]]:
        """Rows ``(t, [acc, mag, gyr])`` whose field at ``t + delay`` is known; a column that is None stays None
        (NaN rows where it is missing in some blocks only; mag is never None in the output)."""
        t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        if t_ns.size == 0:
            return self._emit(self._done) if self._cols is not None else (t_ns, [acc, mag, gyr])
        cols = [acc, mag, gyr]
        if self._cols is None:
            self._cols = [None if c is None and i != 1 else np.empty((0, 3)) for i, c in enumerate(cols)]
        n_old = self._t.size
        self._t = np.concatenate([self._t, t_ns])
        merged: list[NDArray[np.float64] | None] = []
        for b, c in zip(self._cols, cols, strict=True):
            if b is None and c is None:
                merged.append(None)
                continue
            old = np.full((n_old, 3), np.nan) if b is None else b
            new = np.full((t_ns.size, 3), np.nan) if c is None else np.asarray(c, dtype=np.float64).reshape(-1, 3)
            merged.append(np.vstack([old, new]))
        self._cols = merged
        # rows whose t + delay has been reached by the samples seen; a later row may still be its neighbour
        ready = int(np.searchsorted(self._t, self._t[-1] - max(self.delay_ns, 0), side="left"))
        return self._emit(ready)

    def flush(self) -> tuple[NDArray[np.int64], list[NDArray[np.float64] | None]]:
        """The rows still held back (their field beyond the last sample: the last sample's)."""
        if self._cols is None:
            return np.empty(0, np.int64), [None, np.empty((0, 3)), None]
        return self._emit(self._t.size)

    def _emit(self, ready: int) -> tuple[NDArray[np.int64], list[NDArray[np.float64] | None]]:
        assert self._cols is not None
        lo = self._done
        t, m = self._t, self._cols[1]
        assert m is not None
        if ready <= lo:
            return t[:0], [None if c is None else c[:0] for c in self._cols]
        out = [None if c is None else c[lo:ready] for c in self._cols]
        out[1] = _at(t, m, t[lo:ready] + self.delay_ns)
        out_t = t[lo:ready]
        # keep the rows the next queries may interpolate from: the sample before t[ready] + min(delay, 0)
        first = t[ready] if ready < t.size else t[-1]
        drop = max(0, int(np.searchsorted(t, first + min(self.delay_ns, 0), side="right")) - 2)
        self._t = t[drop:]
        self._cols = [None if c is None else c[drop:] for c in self._cols]
        self._done = ready - drop
        return out_t, out
