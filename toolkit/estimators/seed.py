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

       P⁻ = P + q;   K = P⁻ / (P⁻ + R);   x ← x + K (z − x);   P = K · R

   (``P = K·R`` equals the Joseph form ``(1 − K)² P⁻ + K² R`` that filterpy's ``KalmanFilter.update``
   computes, for this optimal K; it agrees with filterpy to ~1e-15 and shortens the recursion's chain).
   The three components of a vector share R and P0, so they share P: two P recursions per sample.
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


@numba.njit(cache=True, nogil=True, inline="always")
def _average(vec: np.ndarray, k: int, ring: np.ndarray, ring_ok: np.ndarray, pos: int, full: bool, v: int,
             s0: float, s1: float, s2: float, c: float) -> tuple:  # pragma: no cover - compiled
    """One sliding-average step of vector ``v`` (0 mag, 1 acc): drop the oldest ring row, add ``vec[k]``."""
    o = 3 * v
    if full and ring_ok[pos, v] != 0.0:
        c -= 1.0
        s0 -= ring[pos, o]
        s1 -= ring[pos, o + 1]
        s2 -= ring[pos, o + 2]
    a0, a1, a2 = vec[k, 0], vec[k, 1], vec[k, 2]
    if np.isfinite(a0) and np.isfinite(a1) and np.isfinite(a2):
        ring_ok[pos, v] = 1.0
        ring[pos, o], ring[pos, o + 1], ring[pos, o + 2] = a0, a1, a2
        c += 1.0
        s0 += a0
        s1 += a1
        s2 += a2
    else:
        ring_ok[pos, v] = 0.0
        ring[pos, o], ring[pos, o + 1], ring[pos, o + 2] = 0.0, 0.0, 0.0
    return s0, s1, s2, c


@numba.njit(cache=True, nogil=True, inline="always")
def _kalman(z0: float, z1: float, z2: float, nominal: float, x0: float, x1: float, x2: float, p: float,
            have: float, q: float) -> tuple:  # pragma: no cover - compiled
    """One predict + update of a 3-vector whose components share P and R (diagonal, scalar form)."""
    if have == 0.0:
        x0, x1, x2, have = z0, z1, z2, 1.0
    r = abs(np.sqrt(z0 * z0 + z1 * z1 + z2 * z2) - nominal)
    pp = p + q
    s = pp + r
    kg = pp / s if s > 0.0 else 0.0
    x0 += kg * (z0 - x0)
    x1 += kg * (z1 - x1)
    x2 += kg * (z2 - x2)
    p = kg * r  # = (1 − K)² P⁻ + K² R (filterpy's Joseph form) for the optimal K, with a shorter chain
    return x0, x1, x2, p, have


@numba.njit(cache=True, nogil=True)
def _seed_kernel(mag: np.ndarray, acc: np.ndarray, ring: np.ndarray, ring_ok: np.ndarray, st: np.ndarray,
                 ipos: np.ndarray, q: float, g: float, field: float, z_out: np.ndarray,
                 x_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Advance the seed filter over the rows of ``mag``, ``acc`` (n, 3); write x (n, 6) = [m | a] and, if
    ``z_out`` has n rows, the low-passed measurements z (n, 6).

    State, updated in place: ``ring`` (W, 6) last raw rows (0 where missing), ``ring_ok`` (W, 2) 1.0 where
    the mag / acc part was finite, ``ipos`` = [next ring slot, rows in the ring (≤ W)] and ``st`` (16,) =
    [window sums (6), finite counts (2), x (6), P of mag, P of acc] plus ``st[16:18]`` = 1 once the mag /
    acc state exists.  (The three components of a vector share R and P0, hence one P per vector.)
    """
    w = ring.shape[0]
    n = mag.shape[0]
    want_z = z_out.shape[0] == n
    sm0, sm1, sm2, sa0, sa1, sa2, cm, ca = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7]
    xm0, xm1, xm2, xa0, xa1, xa2, pm, pa = st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15]
    hm, ha = st[16], st[17]
    pos, filled = ipos[0], ipos[1]
    nan = np.nan
    for k in range(n):
        full = filled == w
        if not full:
            filled += 1
        sm0, sm1, sm2, cm = _average(mag, k, ring, ring_ok, pos, full, 0, sm0, sm1, sm2, cm)
        sa0, sa1, sa2, ca = _average(acc, k, ring, ring_ok, pos, full, 1, sa0, sa1, sa2, ca)
        pos += 1
        if pos == w:
            pos = 0
            # re-sum from the ring so that the running sums cannot drift over long recordings
            sm0 = sm1 = sm2 = sa0 = sa1 = sa2 = cm = ca = 0.0
            for i in range(w):
                sm0 += ring[i, 0]
                sm1 += ring[i, 1]
                sm2 += ring[i, 2]
                sa0 += ring[i, 3]
                sa1 += ring[i, 4]
                sa2 += ring[i, 5]
                cm += ring_ok[i, 0]
                ca += ring_ok[i, 1]
        if cm > 0.0:
            inv = 1.0 / cm
            zm0, zm1, zm2 = sm0 * inv, sm1 * inv, sm2 * inv
            xm0, xm1, xm2, pm, hm = _kalman(zm0, zm1, zm2, field, xm0, xm1, xm2, pm, hm, q)
        else:
            zm0 = zm1 = zm2 = nan
            if hm != 0.0:
                pm += q
        if ca > 0.0:
            inv = 1.0 / ca
            za0, za1, za2 = sa0 * inv, sa1 * inv, sa2 * inv
            xa0, xa1, xa2, pa, ha = _kalman(za0, za1, za2, g, xa0, xa1, xa2, pa, ha, q)
        else:
            za0 = za1 = za2 = nan
            if ha != 0.0:
                pa += q
        if want_z:
            z_out[k, 0], z_out[k, 1], z_out[k, 2] = zm0, zm1, zm2
            z_out[k, 3], z_out[k, 4], z_out[k, 5] = za0, za1, za2
        if hm != 0.0:
            x_out[k, 0], x_out[k, 1], x_out[k, 2] = xm0, xm1, xm2
        else:
            x_out[k, 0] = x_out[k, 1] = x_out[k, 2] = nan
        if ha != 0.0:
            x_out[k, 3], x_out[k, 4], x_out[k, 5] = xa0, xa1, xa2
        else:
            x_out[k, 3] = x_out[k, 4] = x_out[k, 5] = nan
    st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7] = sm0, sm1, sm2, sa0, sa1, sa2, cm, ca
    st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15] = xm0, xm1, xm2, xa0, xa1, xa2, pm, pa
    st[16], st[17] = hm, ha
    ipos[0], ipos[1] = pos, filled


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
        self._ipos = np.zeros(2, np.int64)
        self._st = np.zeros(18)
        self._st[8:14] = np.nan
        self._st[14:16] = float(p0)

    @property
    def x(self) -> NDArray[np.float64]:
        """Filter state ``[m; a]`` (NaN until the first measurement of each vector)."""
        return self._st[8:14].copy()

    @property
    def p(self) -> NDArray[np.float64]:
        """Diagonal of the covariance P (six entries; the components of one vector share theirs)."""
        return np.repeat(self._st[14:16], 3)

    def step(self, acc: ArrayLike, mag: ArrayLike, *,
             want_z: bool = True) -> tuple[NDArray[np.float64] | None, NDArray[np.float64]]:
        """Filter one block: acc (n, 3) m/s², mag (n, 3) normalised -> (z, x), each (n, 6) ``[m | a]``.

        ``z`` is the low-passed measurement fed to the Kalman filter (None unless ``want_z``), ``x`` the
        state after its update.
        """
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"seed: acc {a.shape} and mag {m.shape} must have the same number of rows")
        n = a.shape[0]
        z = np.empty((n if want_z else 0, 6))
        x = np.empty((n, 6))
        if n:
            _seed_kernel(m, a, self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g, self.field, z, x)
        return (z if want_z else None), x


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
        _, x = self.filter.step(acc, mag, want_z=False)
        return seed_orientation(x, acc, mag)
