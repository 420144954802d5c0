"""``seed``: the seed paper's accelerometer + magnetometer estimator, exactly (DESIGN §3).

Per sample ``k`` (acc ``a`` in m/s² with gravity, mag ``m`` normalised to ≈ 1, both in the sensor frame):

1. **Low-pass**: a *trailing* sliding average of the last ``W = max(1, round(window_s · fs))`` samples, as a
   live sensor would compute it (no look-ahead, so the estimate lags by ``(W − 1)/2`` samples).  Before ``W``
   samples exist the average is over the samples seen so far (sample 0 is passed through unchanged).
   The window counts samples, not time: a gap in time does not reset it.
2. **Adaptive linear Kalman filter** on the state ``x = [m; a]`` with ``F = H = I6``, ``Q = q·I6``
   (``q = 0.2``) and ``R = diag(δ·I3, γ·I3)``.  The *measurement* is the low-passed sample ``z_k`` of
   step 1 (the filter's input is the output of step 1), and ``δ = | ‖z_m‖ − field |``,
   ``γ = | ‖z_a‖ − g |`` are computed from that same current measurement ``z_k`` (``field = 1``,
   ``g = 9.81``).  ``x0`` is the first measurement ``z_0`` and ``P0 = p0·I6``; the filter predicts then
   updates at every sample, the first included (so at k = 0 the state stays ``z_0`` and P shrinks).
   All matrices are diagonal, so it is six independent scalar recursions::

       P⁻ = P + q;   K = P⁻ / (P⁻ + R);   x ← x + K (z − x);   P = (1 − K)² P⁻ + K² R

   (the covariance update is the Joseph form, as filterpy's ``KalmanFilter.update`` computes it).
3. **Frame** from the filtered ``s_m = x[0:3]``, ``s_a = x[3:6]``: the paper writes ``r_y = s_m × s_a``,
   ``r_z = s_a``, ``r_x = r_z × r_y``, ``T = [r_x r_y r_z]``, which is a *reflection* (det −1).  We use the
   right-handed frame with the same axes, ``east = norm(s_m × s_a)``, ``up = norm(s_a)``,
   ``north = up × east``, ``R_GS`` rows ``east, north, up`` (:func:`toolkit.estimators.triad.acc_mag_matrix`).

Edge cases:

* **R = 0** (``‖z‖`` exactly on its nominal value): ``K = 1``, the state jumps to the measurement and
  ``P = 0`` for that component; the next prediction makes ``P⁻ = q > 0`` again.  Only ``P⁻ + R = 0`` (which
  needs ``q = 0`` and ``P = 0``) is undefined; then ``K = 0`` (the state is kept).
* **Missing samples** (NaN in an acc or mag row): the row is left out of its sliding average (the average
  is over the finite rows of the window).  If the whole window is missing the measurement is missing: the
  filter only predicts (``P += q``, state kept).  The estimate of a sample whose own acc or mag row is
  missing is NaN (no measurement, no estimate) — the state carries on to the next finite sample.  Before
  the first finite measurement of a vector the state of that vector does not exist and the output is NaN.

The recursion runs in one numba kernel (``nogil``) over a block; the filter state and the sliding-average
ring buffer are carried across blocks, so streaming a recording block by block gives the same numbers as
one big array.  The running window sums are re-summed from the ring every ``W`` samples, so they do not
drift over multi-day recordings.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY
from toolkit.estimators.base import Estimator
from toolkit.estimators.registry import register
from toolkit.estimators.triad import acc_mag_quaternion


@numba.njit(cache=True, nogil=True)
def _seed_kernel(raw: np.ndarray, ring: np.ndarray, ring_ok: np.ndarray, sums: np.ndarray, counts: np.ndarray,
                 ipos: np.ndarray, x: np.ndarray, p: np.ndarray, have: np.ndarray, q: float, g: float,
                 field: float, z_out: np.ndarray, x_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Advance the seed filter over ``raw`` (n, 6) = [mag | acc] rows; write z (n, 6) and x (n, 6).

    State (updated in place): ``ring`` (W, 6) last raw rows (0 where missing), ``ring_ok`` (W, 2) 1.0 where
    the mag / acc part was finite, ``sums`` (6,) and ``counts`` (2,) over the ring, ``ipos[0]`` next ring
    slot, ``ipos[1]`` rows seen (capped at W); ``x``, ``p`` (6,) the filter; ``have`` (2,) 1 once the mag /
    acc state exists.
    """
    w = ring.shape[0]
    n = raw.shape[0]
    for k in range(n):
        pos = ipos[0]
        # -- sliding average: drop the oldest row (once the ring is full), add the new one -----------------
        if ipos[1] == w:
            for v in range(2):
                if ring_ok[pos, v] != 0.0:
                    counts[v] -= 1.0
                    for j in range(3):
                        sums[3 * v + j] -= ring[pos, 3 * v + j]
        else:
            ipos[1] += 1
        for v in range(2):
            ok = True
            for j in range(3):
                if not np.isfinite(raw[k, 3 * v + j]):
                    ok = False
            if ok:
                ring_ok[pos, v] = 1.0
                counts[v] += 1.0
                for j in range(3):
                    ring[pos, 3 * v + j] = raw[k, 3 * v + j]
                    sums[3 * v + j] += raw[k, 3 * v + j]
            else:
                ring_ok[pos, v] = 0.0
                for j in range(3):
                    ring[pos, 3 * v + j] = 0.0
        pos += 1
        if pos == w:
            pos = 0
            # re-sum from the ring: running sums must not drift over long recordings
            for c in range(6):
                s = 0.0
                for i in range(w):
                    s += ring[i, c]
                sums[c] = s
            for v in range(2):
                s = 0.0
                for i in range(w):
                    s += ring_ok[i, v]
                counts[v] = s
        ipos[0] = pos
        # -- adaptive Kalman filter, per vector (v = 0: mag, v = 1: acc) ---------------------------------------
        for v in range(2):
            if counts[v] > 0.0:
                nz = 0.0
                for j in range(3):
                    zj = sums[3 * v + j] / counts[v]
                    z_out[k, 3 * v + j] = zj
                    nz += zj * zj
                r = abs(np.sqrt(nz) - (field if v == 0 else g))
                if have[v] == 0.0:
                    have[v] = 1.0
                    for j in range(3):
                        x[3 * v + j] = z_out[k, 3 * v + j]
                for j in range(3):
                    c = 3 * v + j
                    pp = p[c] + q
                    s = pp + r
                    kg = pp / s if s > 0.0 else 0.0
                    x[c] += kg * (z_out[k, c] - x[c])
                    p[c] = (1.0 - kg) * (1.0 - kg) * pp + kg * kg * r
            else:
                for j in range(3):
                    z_out[k, 3 * v + j] = np.nan
                    if have[v] != 0.0:
                        p[3 * v + j] += q
            for j in range(3):
                x_out[k, 3 * v + j] = x[3 * v + j] if have[v] != 0.0 else np.nan


def window_samples(window_s: float, fs: float) -> int:
    """Sliding-average length in samples: ``max(1, round(window_s · fs))`` (round half to even)."""
    if not (window_s >= 0.0 and np.isfinite(window_s)):
        raise ValueError(f"seed: window_s must be >= 0 seconds, not {window_s}")
    if not (fs > 0.0 and np.isfinite(fs)):
        raise ValueError(f"seed: the sample rate must be > 0 Hz, not {fs}")
    return max(1, int(round(window_s * fs)))


class SeedFilter:
    """The seed's low-pass + adaptive Kalman filter as a streaming object (state carried across calls).

    ``window`` in samples; ``q``, ``p0`` the process noise and initial covariance (per component);
    ``g`` (m/s²) and ``field`` (normalised) the nominal magnitudes in δ and γ.
    """

    def __init__(self, window: int, q: float = 0.2, p0: float = 1.0, g: float = GRAVITY, field: float = 1.0):
        if window < 1:
            raise ValueError("seed: the window must hold at least one sample")
        if not (q >= 0.0 and p0 >= 0.0):
            raise ValueError("seed: q and p0 must be >= 0")
        self.window = int(window)
        self.q, self.g, self.field = float(q), float(g), float(field)
        self._ring = np.zeros((self.window, 6))
        self._ring_ok = np.zeros((self.window, 2))
        self._sums = np.zeros(6)
        self._counts = np.zeros(2)
        self._ipos = np.zeros(2, np.int64)
        self.x = np.full(6, np.nan)
        """Filter state ``[m; a]`` (NaN until the first measurement of each vector)."""
        self.p = np.full(6, float(p0))
        """Diagonal of the covariance P."""
        self._have = np.zeros(2)

    def step(self, acc: ArrayLike, mag: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Filter one block: acc (n, 3) m/s², mag (n, 3) normalised -> (z, x), each (n, 6) ``[m | a]``.

        ``z`` is the low-passed measurement fed to the Kalman filter, ``x`` the state after its update.
        """
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"seed: acc {a.shape} and mag {m.shape} must have the same number of rows")
        raw = np.ascontiguousarray(np.concatenate([m, a], axis=1))
        n = raw.shape[0]
        z = np.empty((n, 6))
        x = np.empty((n, 6))
        if n:
            _seed_kernel(raw, self._ring, self._ring_ok, self._sums, self._counts, self._ipos, self.x, self.p,
                         self._have, self.q, self.g, self.field, z, x)
        return z, x


def seed_orientation(x: ArrayLike, acc: ArrayLike | None = None, mag: ArrayLike | None = None) -> NDArray[np.float64]:
    """Quaternions (n, 4) sensor -> ENU from filter states ``x`` (n, 6) ``[m | a]``.

    Where the raw ``acc`` / ``mag`` row (if given) is missing the output is NaN (see the module docstring).
    """
    xs = np.asarray(x, dtype=np.float64).reshape(-1, 6)
    q = acc_mag_quaternion(xs[:, 3:6], xs[:, 0:3])
    if acc is not None and mag is not None:
        missing = ~(np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(mag), axis=1))
        q[missing] = np.nan
    return q


@register
class Seed(Estimator):
    """The seed paper's method (trailing sliding average + adaptive linear KF + acc/mag frame)."""

    name: ClassVar[str] = "seed"
    inputs: ClassVar[tuple[str, ...]] = ("acc", "mag")
    defaults: ClassVar[dict[str, Any]] = {"window_s": 0.1, "q": 0.2, "p0": 1.0, "g": GRAVITY, "field": 1.0}
    description: ClassVar[str] = "seed paper: trailing sliding average, adaptive linear KF, acc/mag frame"

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        p = self.params
        self.window = window_samples(float(p["window_s"]), self.fs)
        self.filter = SeedFilter(self.window, q=float(p["q"]), p0=float(p["p0"]), g=float(p["g"]),
                                 field=float(p["field"]))

    def update(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Quaternions (n, 4) for the n samples of the block (causal: nothing is held back)."""
        if acc is None or mag is None:
            raise ValueError("seed needs acc and mag")
        _, x = self.filter.step(acc, mag)
        return seed_orientation(x, acc, mag)
