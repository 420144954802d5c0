"""Summary accuracy measures of one orientation estimate against a reference, accumulated block by block.

Every measure is computed over the *scored* samples: both quaternions finite and, where the recording has
a movement mask, inside it.  The accumulators keep sums (merged with Chan's pairwise formulas, so they do
not lose precision over multi-day recordings) and a bounded lag window, never the samples themselves.

Measures (all angles in degrees; the definitions are in ``docs/accuracy.md``):

* **deviation** — the seed paper's deviation angle: the angle of the rotation between estimate and
  reference, ``2·acos|w|`` of ``q_err = q_est ⊗ q_ref*`` (the geodesic distance on SO(3)); its mean and
  (population) standard deviation over time.
* **correlation** — Pearson's r over time of each of the 9 elements of ``R_GS`` (estimate vs reference),
  averaged over the elements whose reference varies (standard deviation > 1e-6).  Rotation matrices
  have no sign ambiguity, so no hemisphere alignment is needed; ``correlation_quat`` is the same on the 4
  quaternion components after flipping ``q_est`` into the hemisphere of ``q_ref`` sample by sample
  (``q`` and ``−q`` are one rotation), for comparison with papers that correlate quaternions.
* **RMSE** — BROAD's total, heading and inclination error (:mod:`toolkit.metrics.orientation_error`), root mean
  square over the scored samples.
* **delay** — the lag ``d`` that maximises the cross-correlation of the estimate's and the reference's
  mean-removed ``R_GS`` elements (summed over the 9 elements): ``est(t) ≈ ref(t − d)``, so **a positive
  delay means the estimate lags behind the reference**.  Searched over ``±max_lag`` samples of the
  paired sequence and reported in ms with the median sample period.  A best lag *on* the search limit
  (``|d| = max_lag``) is no measurement — the true delay may be anywhere beyond it — so it is flagged
  (``delay_at_limit``) and its ``delay_ms`` / ``delay_samples`` are None.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import quat_to_matrix
from toolkit.metrics.orientation_error import error_angles

MIN_REFERENCE_STD = 1e-6
"""Matrix elements whose reference standard deviation is below this are left out of the correlation."""


@dataclass
class Moments:
    """Count, means and (co)variance sums of paired columns ``x``, ``y`` (each (n, k)), mergeable (Chan)."""

    k: int
    n: float = 0.0
    mx: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    my: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    cxx: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    cyy: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]
    cxy: NDArray[np.float64] = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        for name in ("mx", "my", "cxx", "cyy", "cxy"):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(self.k))

    def add(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        """Add rows ``x``, ``y`` (n, k) (all finite)."""
        nb = float(x.shape[0])
        if nb == 0:
            return
        mxb, myb = x.mean(axis=0), y.mean(axis=0)
        dx, dy = x - mxb, y - myb
        self.merge(Moments(self.k, nb, mxb, myb, np.einsum("ij,ij->j", dx, dx), np.einsum("ij,ij->j", dy, dy),
                           np.einsum("ij,ij->j", dx, dy)))

    def merge(self, o: Moments) -> None:
        if o.n == 0:
            return
        if self.n == 0:
            self.n, self.mx, self.my = o.n, o.mx.copy(), o.my.copy()
            self.cxx, self.cyy, self.cxy = o.cxx.copy(), o.cyy.copy(), o.cxy.copy()
            return
        n = self.n + o.n
        dx, dy = o.mx - self.mx, o.my - self.my
        f = self.n * o.n / n
        self.cxx = self.cxx + o.cxx + dx * dx * f
        self.cyy = self.cyy + o.cyy + dy * dy * f
        self.cxy = self.cxy + o.cxy + dx * dy * f
        self.mx = self.mx + dx * (o.n / n)
        self.my = self.my + dy * (o.n / n)
        self.n = n

    def pearson(self) -> NDArray[np.float64]:
        """Pearson r per column; NaN where the reference (``y``) or the estimate does not vary."""
        with np.errstate(invalid="ignore", divide="ignore"):
            r = self.cxy / np.sqrt(self.cxx * self.cyy)
        ok = (self.n > 1) & (np.sqrt(self.cyy / max(self.n, 1.0)) > MIN_REFERENCE_STD) & (self.cxx > 0)
        return np.where(ok, r, np.nan)


class LagCorrelator:
    """Cross-correlation of two multichannel sequences over lags ``−max_lag … max_lag``, streamed.

    For each lag ``k`` it sums, over every pair of valid samples ``(x[s], y[s − k])``, the counts, sums,
    squares and products needed for Pearson's r of the pairs, so each lag is normalised on its own pairs.
    Each pair is counted once, when its later member arrives (invalid samples are zeroed and weighted 0, so
    every lag is a few matrix-vector products over contiguous slices).  Memory: the last ``max_lag``
    samples of both sequences.
    """

    def __init__(self, channels: int, max_lag: int):
        self.c, self.max_lag = int(channels), int(max(0, max_lag))
        nl = 2 * self.max_lag + 1
        self._n = np.zeros(nl)
        self._sx = np.zeros((nl, self.c))
        self._sy = np.zeros((nl, self.c))
        self._sxx = np.zeros((nl, self.c))
        self._syy = np.zeros((nl, self.c))
        self._sxy = np.zeros((nl, self.c))
        self._hx = np.zeros((0, self.c))
        self._hy = np.zeros((0, self.c))
        self._hv = np.zeros(0)

    def add(self, x: NDArray[np.float64], y: NDArray[np.float64], valid: NDArray[np.bool_]) -> None:
        """Append samples ``x``, ``y`` (n, c) of which ``valid`` (n,) are scored."""
        if x.shape[0] == 0:
            return
        hn = self._hv.shape[0]
        v = np.asarray(valid, dtype=bool)
        bx = np.vstack([self._hx, np.where(v[:, None], x, 0.0)])
        by = np.vstack([self._hy, np.where(v[:, None], y, 0.0)])
        bv = np.concatenate([self._hv, v.astype(np.float64)])
        bx2, by2 = bx * bx, by * by
        total = bv.shape[0]
        for li, k in enumerate(range(-self.max_lag, self.max_lag + 1)):
            first = max(hn, abs(k))  # index of the later member of the first new pair (x[s], y[s - k])
            if first >= total:
                continue
            if k >= 0:
                xs, ys = slice(first, total), slice(first - k, total - k)
            else:
                xs, ys = slice(first + k, total + k), slice(first, total)
            va, vb = bv[xs], bv[ys]
            # einsum, not @: BLAS threads cost more than they give on these small products
            self._n[li] += np.einsum("i,i->", va, vb)
            self._sx[li] += np.einsum("i,ij->j", vb, bx[xs])
            self._sy[li] += np.einsum("i,ij->j", va, by[ys])
            self._sxx[li] += np.einsum("i,ij->j", vb, bx2[xs])
            self._syy[li] += np.einsum("i,ij->j", va, by2[ys])
            self._sxy[li] += np.einsum("ij,ij->j", bx[xs], by[ys])
        keep = min(self.max_lag, total)
        self._hx, self._hy, self._hv = bx[total - keep:], by[total - keep:], bv[total - keep:]

    def correlation(self) -> NDArray[np.float64]:
        """Correlation per lag (2·max_lag + 1,): the summed covariance over the summed standard deviations
        of the channels (channels whose reference does not vary add nothing)."""
        n = self._n[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            cov = self._sxy - self._sx * self._sy / n
            vx = np.maximum(self._sxx - self._sx ** 2 / n, 0.0)
            vy = np.maximum(self._syy - self._sy ** 2 / n, 0.0)
            r = cov.sum(axis=1) / np.sqrt(vx.sum(axis=1) * vy.sum(axis=1))
        return np.where(self._n > 1, r, np.nan)

    def best_lag(self) -> int | None:
        """The lag (samples) with the largest correlation; the smallest |lag| wins a tie; None if no data."""
        c = self.correlation()
        if not np.any(np.isfinite(c)):
            return None
        lags = np.arange(-self.max_lag, self.max_lag + 1)
        c = np.where(np.isfinite(c), c, -np.inf)
        best = np.flatnonzero(c >= c.max() - 1e-12)
        return int(lags[best[np.argmin(np.abs(lags[best]))]])


def align_hemisphere(q: ArrayLike, q_ref: ArrayLike) -> NDArray[np.float64]:
    """``q`` with each row's sign chosen so that its dot product with ``q_ref`` is >= 0."""
    q = np.asarray(q, dtype=np.float64)
    s = np.sign(np.sum(q * np.asarray(q_ref, dtype=np.float64), axis=-1, keepdims=True))
    return q * np.where(s == 0, 1.0, s)


class OrientationStats:
    """Accumulates every summary measure of one estimate vs one reference; feed paired blocks in time order.

    ``max_lag`` (samples) bounds the delay search; ``period_s`` converts it to ms (median period if None).
    """

    def __init__(self, max_lag: int = 0, period_s: float | None = None):
        self.samples = 0
        self.scored = 0
        self._sq = np.zeros(3)  # Σ total², heading², inclination² (rad²)
        self._dev = Moments(1)  # deviation angle (deg) as x (y unused)
        self._mat = Moments(9)
        self._quat = Moments(4)
        self._lag = LagCorrelator(9, max_lag)
        self._max_dev = 0.0
        self.period_s = period_s
        self._dt_sum = 0.0
        self._dt_n = 0

    def add(self, q_est: ArrayLike, q_ref: ArrayLike, scored: ArrayLike | None = None,
            t_ns: ArrayLike | None = None) -> None:
        """Add paired samples: ``q_est``, ``q_ref`` (n, 4) on the same times; ``scored`` (n,) the movement
        mask (True where the sample counts; None = all), ``t_ns`` (n,) to measure the sample period."""
        qe = np.asarray(q_est, dtype=np.float64).reshape(-1, 4)
        qr = np.asarray(q_ref, dtype=np.float64).reshape(-1, 4)
        n = qe.shape[0]
        self.samples += n
        ok = np.all(np.isfinite(qe), axis=1) & np.all(np.isfinite(qr), axis=1)
        if scored is not None:
            ok &= np.asarray(scored, dtype=bool)
        if t_ns is not None and n > 1:
            d = np.diff(np.asarray(t_ns, dtype=np.int64)).astype(np.float64)
            self._dt_sum += float(np.median(d)) * (n - 1)
            self._dt_n += n - 1
        re = np.where(ok[:, None, None], quat_to_matrix(np.where(ok[:, None], qe, 1.0)), 0.0).reshape(n, 9)
        rr = np.where(ok[:, None, None], quat_to_matrix(np.where(ok[:, None], qr, 1.0)), 0.0).reshape(n, 9)
        self._lag.add(re, rr, ok)
        k = int(ok.sum())
        if k == 0:
            return
        self.scored += k
        total, heading, incl = error_angles(qe[ok], qr[ok])
        self._sq += np.array([np.sum(total ** 2), np.sum(heading ** 2), np.sum(incl ** 2)])
        dev = np.degrees(total)
        self._max_dev = max(self._max_dev, float(dev.max()))
        self._dev.add(dev[:, None], dev[:, None])
        self._mat.add(re[ok], rr[ok])
        qa = align_hemisphere(qe[ok], qr[ok])
        self._quat.add(qa / np.linalg.norm(qa, axis=1, keepdims=True), qr[ok] / np.linalg.norm(qr[ok], axis=1,
                                                                                                keepdims=True))

    def result(self) -> dict[str, Any]:
        """The measures as a JSON-ready dict (degrees, ms; None where undefined)."""
        def fin(v: float) -> float | None:
            return float(v) if v is not None and math.isfinite(v) else None

        n = self.scored
        rmse = np.degrees(np.sqrt(self._sq / n)) if n else np.full(3, np.nan)
        corr = self._mat.pearson()
        corr_q = self._quat.pearson()
        period = self.period_s if self.period_s else (self._dt_sum / self._dt_n / 1e9 if self._dt_n else None)
        lag = self._lag.best_lag()
        at_limit = lag is not None and self._lag.max_lag > 0 and abs(lag) >= self._lag.max_lag
        if at_limit:
            lag = None
        return {
            "samples": int(self.samples),
            "scored": int(n),
            "deviation_mean_deg": fin(self._dev.mx[0]) if n else None,
            "deviation_std_deg": fin(math.sqrt(self._dev.cxx[0] / n)) if n else None,
            "deviation_max_deg": fin(self._max_dev) if n else None,
            "correlation": fin(float(np.nanmean(corr))) if np.any(np.isfinite(corr)) else None,
            "correlation_elements": [fin(v) for v in corr],
            "correlation_quat": fin(float(np.nanmean(corr_q))) if np.any(np.isfinite(corr_q)) else None,
            "total_rmse_deg": fin(rmse[0]),
            "heading_rmse_deg": fin(rmse[1]),
            "inclination_rmse_deg": fin(rmse[2]),
            "delay_samples": lag,
            "delay_ms": fin(lag * period * 1e3) if lag is not None and period else None,
            "delay_at_limit": bool(at_limit),
            "max_lag_samples": self._lag.max_lag,
            "max_lag_ms": fin(self._lag.max_lag * period * 1e3) if period else None,
        }


def combine(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Overall measures of several sensors' results: RMSEs and deviation pooled over all scored samples
    (weighted by their counts); correlation and delay as the mean of the sensors' values."""
    rs = [r for r in results if r.get("scored")]
    out: dict[str, Any] = {"sensors": len(results), "samples": sum(int(r["samples"]) for r in results),
                           "scored": sum(int(r["scored"]) for r in rs)}
    n = out["scored"]
    if not n:
        return out | {k: None for k in ("deviation_mean_deg", "deviation_std_deg", "correlation", "total_rmse_deg",
                                        "heading_rmse_deg", "inclination_rmse_deg", "delay_ms")}
    w = np.array([r["scored"] for r in rs], dtype=np.float64)
    for key in ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"):
        out[key] = float(np.sqrt(np.sum(w * np.array([r[key] for r in rs]) ** 2) / n))
    mean = np.array([r["deviation_mean_deg"] for r in rs])
    std = np.array([r["deviation_std_deg"] for r in rs])
    out["deviation_mean_deg"] = float(np.sum(w * mean) / n)
    out["deviation_std_deg"] = float(np.sqrt(np.sum(w * (std ** 2 + mean ** 2)) / n - out["deviation_mean_deg"] ** 2))
    for key in ("correlation", "correlation_quat", "delay_ms"):
        vals = [r[key] for r in rs if r.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    out["delay_at_limit_sensors"] = sum(1 for r in rs if r.get("delay_at_limit"))  # not in the mean delay
    return out


def in_intervals(t_ns: ArrayLike, starts: ArrayLike, ends: ArrayLike) -> NDArray[np.bool_]:
    """True where ``t`` lies in one of the half-open intervals ``[start, end)`` (any order, may overlap)."""
    t = np.asarray(t_ns, dtype=np.int64)
    s = np.asarray(starts, dtype=np.int64)
    e = np.asarray(ends, dtype=np.int64)
    if s.size == 0:
        return np.zeros(t.shape, dtype=bool)
    order = np.argsort(s, kind="stable")
    s, e = s[order], np.maximum.accumulate(e[order])  # running max end covers overlapping intervals
    i = np.searchsorted(s, t, side="right") - 1
    return (i >= 0) & (t < e[np.maximum(i, 0)])
