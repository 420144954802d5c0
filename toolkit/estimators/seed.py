"""``seed``: the seed paper's accelerometer + magnetometer estimator, exactly (docs/design.md §3).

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

The recursion, the frame and the quaternion run in one numba kernel (``nogil``) over a block, so the
estimator writes nothing but its (n, 4) output (the kernel's passes: :func:`_seed_kernel`).  The filter
state and the sliding-average ring buffer are carried across blocks, so streaming a recording block by
block gives the same numbers as one big array.  The running window sums are re-summed from the ring every
``W`` samples, so they do not drift over multi-day recordings.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY
from toolkit.estimators.base import Estimator
from toolkit.estimators.registry import register
from toolkit.estimators.triad import DEGENERATE_NORM, acc_mag_quaternion


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _frame_quaternion(a0: float, a1: float, a2: float, m0: float, m1: float, m2: float,
                      valid: float) -> tuple:  # pragma: no cover - compiled
    """Quaternion ``(w, x, y, z)``, ``w >= 0``, of the right-handed east/north/up frame of acc ``a`` and mag
    ``m`` (NaN for a degenerate frame or where ``valid`` is 0): what
    :func:`toolkit.estimators.triad.acc_mag_quaternion` gives for one sample — the same cross products and
    Shepperd's method — to rounding (~1e-16): reciprocals are multiplied instead of divided, and the
    renormalisation, which changes the quaternion of an orthonormal frame by rounding only, is left out.
    Written without branches (selects only), so that a loop over it is vectorised."""
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e0 = m1 * a2 - m2 * a1
    e1 = m2 * a0 - m0 * a2
    e2 = m0 * a1 - m1 * a0
    ne = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    inv = 1.0 / (na * ne)
    ia, ie = ne * inv, na * inv
    u0, u1, u2 = a0 * ia, a1 * ia, a2 * ia
    e0, e1, e2 = e0 * ie, e1 * ie, e2 * ie
    n0 = u1 * e2 - u2 * e1
    n1 = u2 * e0 - u0 * e2
    n2 = u0 * e1 - u1 * e0
    # R_GS rows east, north, up; Shepperd: the largest of 1 + tr and 1 + 2 r_ii − tr picks the case
    t0 = 1.0 + (e0 + n1 + u2)
    t1 = 1.0 + e0 - n1 - u2
    t2 = 1.0 + n1 - e0 - u2
    t3 = 1.0 + u2 - e0 - n1
    c01 = t0 >= t1
    ta = t0 if c01 else t1
    c23 = t2 >= t3
    tb = t2 if c23 else t3
    cab = ta >= tb
    rr = np.sqrt(ta if cab else tb)
    f = 0.5 / rr
    h = 0.5 * rr
    qa = (u1 - n2) * f
    qb = (e2 - u0) * f
    qc = (n0 - e1) * f
    qd = (e1 + n0) * f
    qe = (e2 + u0) * f
    qf = (n2 + u1) * f
    w = (h if c01 else qa) if cab else (qb if c23 else qc)
    x = (qa if c01 else h) if cab else (qd if c23 else qe)
    y = (qb if c01 else qd) if cab else (h if c23 else qf)
    z = (qc if c01 else qe) if cab else (qf if c23 else h)
    sign = -1.0 if w < 0.0 else 1.0
    ok = (valid != 0.0) & (na > DEGENERATE_NORM) & (ne > DEGENERATE_NORM * max(na, 1.0))
    sign = sign if ok else np.nan
    return w * sign, x * sign, y * sign, z * sign


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _kalman_step(x0: float, x1: float, x2: float, p: float, have: float, z0: float, z1: float, z2: float,
                 r: float, q: float) -> tuple:  # pragma: no cover - compiled
    """Predict + update of one vector's state ``x`` (its three components share ``P``) with the measurement
    ``z`` of noise ``r`` (NaN: no measurement, predict only); ``have`` is 1 once the state exists (the first
    measurement sets it).  Returns the new ``x0, x1, x2, p, have``.

    ``P⁻ = P + q;  K = P⁻ / (P⁻ + R);  x += K (z − x);  P = K·R`` (= filterpy's Joseph form
    ``(1 − K)² P⁻ + K² R`` for the optimal K)."""
    if r == r:
        if have == 0.0:
            x0, x1, x2, have = z0, z1, z2, 1.0
        pp = p + q
        sk = pp + r
        kg = pp / sk if sk > 0.0 else 0.0
        x0 += kg * (z0 - x0)
        x1 += kg * (z1 - x1)
        x2 += kg * (z2 - x2)
        p = kg * r
    elif have != 0.0:
        p += q
    return x0, x1, x2, p, have


CHUNK = 256
"""Samples the kernel handles per pass (its scratch arrays stay in the L1 cache)."""


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _seed_kernel(mag: np.ndarray, acc: np.ndarray, ring: np.ndarray, ring_ok: np.ndarray, st: np.ndarray,
                 ipos: np.ndarray, q: float, g: float, field: float, z_out: np.ndarray, x_out: np.ndarray,
                 q_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Advance the seed filter over the rows of ``mag``, ``acc`` (n, 3); write, for each output that has n
    rows, the low-passed measurements z (n, 6), the states x (n, 6) = [m | a] and the quaternions q (n, 4)
    of their frame (NaN where the sample's own acc or mag row is missing).

    State, updated in place: ``ring`` (W, 6) the last W raw rows, oldest first (0 where missing, and before
    the window has filled), ``ring_ok`` (W, 2) 1.0 where the mag / acc part of those rows was finite,
    ``ipos`` = [samples since the window sums were last re-summed] and ``st`` (18,) =
    [window sums (6), finite counts (2), x (6), P of mag, P of acc] plus ``st[16:18]`` = 1 once the mag /
    acc state exists.  (The three components of a vector share R and P0, hence one P per vector.)

    Each :data:`CHUNK` of samples goes through five passes: the rows with missing values zeroed
    (vectorised), the running window sums (serial adds), the noise ``R = | ‖z‖ − nominal |`` (vectorised),
    the Kalman recursions (serial: one division per vector and sample) and the frame and quaternion
    (vectorised into per-component scratch rows, then interleaved into the output).
    Every sample gets exactly the operations of a one-pass loop, so the result depends neither on the
    chunking nor on the blocks the caller feeds.
    """
    w = ring.shape[0]
    n = mag.shape[0]
    want_z = z_out.shape[0] == n
    want_x = x_out.shape[0] == n
    want_q = q_out.shape[0] == n
    sm0, sm1, sm2, sa0, sa1, sa2, cm, ca = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7]
    xm0, xm1, xm2, xa0, xa1, xa2, pm, pa = st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15]
    hm, ha = st[16], st[17]
    phase = ipos[0]  # samples since the last re-sum of the window
    hist = np.empty((8, w + CHUNK))  # [mag (3), mag count, acc (3), acc count] of the window's rows, oldest first
    for u in range(w):
        for v in range(3):
            hist[v, u] = ring[u, v]
            hist[4 + v, u] = ring[u, 3 + v]
        hist[3, u] = ring_ok[u, 0]
        hist[7, u] = ring_ok[u, 1]
    nan = np.nan
    cm_inv = ca_inv = icm = ica = 0.0  # the count whose reciprocal icm / ica holds
    z = np.empty((6, CHUNK))  # low-passed measurements [m | a]; NaN where the window is empty
    r = np.empty((2, CHUNK))  # their R (mag, acc)
    x = np.empty((6, CHUNK))  # states after the update; NaN before a vector's first measurement
    present = np.empty(CHUNK)  # 1.0 where the sample's own acc and mag rows are finite
    qs = np.empty((4, CHUNK))  # quaternion components, one row each (so the frame pass is vectorised)
    for c0 in range(0, n, CHUNK):
        c = min(CHUNK, n - c0)
        # 1a. this chunk's rows, missing ones as zeros with a zero count, after the window's last W rows
        for j in range(c):
            k = c0 + j
            m0, m1, m2 = mag[k, 0], mag[k, 1], mag[k, 2]
            okm = np.isfinite(m0) & np.isfinite(m1) & np.isfinite(m2)
            hist[0, w + j] = m0 if okm else 0.0
            hist[1, w + j] = m1 if okm else 0.0
            hist[2, w + j] = m2 if okm else 0.0
            hist[3, w + j] = 1.0 if okm else 0.0
            a0, a1, a2 = acc[k, 0], acc[k, 1], acc[k, 2]
            oka = np.isfinite(a0) & np.isfinite(a1) & np.isfinite(a2)
            hist[4, w + j] = a0 if oka else 0.0
            hist[5, w + j] = a1 if oka else 0.0
            hist[6, w + j] = a2 if oka else 0.0
            hist[7, w + j] = 1.0 if oka else 0.0
            present[j] = 1.0 if okm & oka else 0.0
        # 1b. running window sums: add the new row, drop the one W back (zeros before the window fills)
        for j in range(c):
            i = w + j
            o = i - w
            sm0 += hist[0, i] - hist[0, o]
            sm1 += hist[1, i] - hist[1, o]
            sm2 += hist[2, i] - hist[2, o]
            cm += hist[3, i] - hist[3, o]
            sa0 += hist[4, i] - hist[4, o]
            sa1 += hist[5, i] - hist[5, o]
            sa2 += hist[6, i] - hist[6, o]
            ca += hist[7, i] - hist[7, o]
            phase += 1
            if phase == w:
                phase = 0
                # re-sum the window so that the running sums cannot drift over long recordings
                sm0 = sm1 = sm2 = sa0 = sa1 = sa2 = cm = ca = 0.0
                for u in range(o + 1, i + 1):
                    sm0 += hist[0, u]
                    sm1 += hist[1, u]
                    sm2 += hist[2, u]
                    cm += hist[3, u]
                    sa0 += hist[4, u]
                    sa1 += hist[5, u]
                    sa2 += hist[6, u]
                    ca += hist[7, u]
            if cm > 0.0:
                if cm != cm_inv:  # the count changes only while the window fills or around missing rows
                    cm_inv, icm = cm, 1.0 / cm
                z[0, j], z[1, j], z[2, j] = sm0 * icm, sm1 * icm, sm2 * icm
            else:
                z[0, j] = z[1, j] = z[2, j] = nan
            if ca > 0.0:
                if ca != ca_inv:
                    ca_inv, ica = ca, 1.0 / ca
                z[3, j], z[4, j], z[5, j] = sa0 * ica, sa1 * ica, sa2 * ica
            else:
                z[3, j] = z[4, j] = z[5, j] = nan
        for v in range(8):  # the window's last W rows lead the next chunk
            for u in range(w):
                hist[v, u] = hist[v, c + u]
        # 2. measurement noise from the current measurement (NaN where there is none)
        for j in range(c):
            r[0, j] = abs(np.sqrt(z[0, j] * z[0, j] + z[1, j] * z[1, j] + z[2, j] * z[2, j]) - field)
            r[1, j] = abs(np.sqrt(z[3, j] * z[3, j] + z[4, j] * z[4, j] + z[5, j] * z[5, j]) - g)
        # 3. predict + update: P⁻ = P + q; K = P⁻ / (P⁻ + R); x += K (z − x); P = K·R
        for j in range(c):
            xm0, xm1, xm2, pm, hm = _kalman_step(xm0, xm1, xm2, pm, hm, z[0, j], z[1, j], z[2, j], r[0, j], q)
            xa0, xa1, xa2, pa, ha = _kalman_step(xa0, xa1, xa2, pa, ha, z[3, j], z[4, j], z[5, j], r[1, j], q)
            x[0, j], x[1, j], x[2, j] = (xm0, xm1, xm2) if hm != 0.0 else (nan, nan, nan)
            x[3, j], x[4, j], x[5, j] = (xa0, xa1, xa2) if ha != 0.0 else (nan, nan, nan)
        if want_z:
            for j in range(c):
                for i in range(6):
                    z_out[c0 + j, i] = z[i, j]
        if want_x:
            for j in range(c):
                for i in range(6):
                    x_out[c0 + j, i] = x[i, j]
        # 4. frame and quaternion
        if want_q:
            for j in range(c):
                qs[0, j], qs[1, j], qs[2, j], qs[3, j] = _frame_quaternion(
                    x[3, j], x[4, j], x[5, j], x[0, j], x[1, j], x[2, j], present[j])
            for j in range(c):
                q_out[c0 + j, 0] = qs[0, j]
                q_out[c0 + j, 1] = qs[1, j]
                q_out[c0 + j, 2] = qs[2, j]
                q_out[c0 + j, 3] = qs[3, j]
    st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7] = sm0, sm1, sm2, sa0, sa1, sa2, cm, ca
    st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15] = xm0, xm1, xm2, xa0, xa1, xa2, pm, pa
    st[16], st[17] = hm, ha
    for u in range(w):
        for v in range(3):
            ring[u, v] = hist[v, u]
            ring[u, 3 + v] = hist[4 + v, u]
        ring_ok[u, 0] = hist[3, u]
        ring_ok[u, 1] = hist[7, u]
    ipos[0] = phase


_NO_ROWS6 = np.empty((0, 6))
_NO_ROWS4 = np.empty((0, 4))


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
        self._ipos = np.zeros(1, np.int64)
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
            _seed_kernel(m, a, self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g, self.field, z, x,
                         _NO_ROWS4)
        return (z if want_z else None), x

    def quaternions(self, acc: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
        """Filter one block and return its orientations (n, 4) sensor -> ENU directly: the frame and the
        quaternion of :func:`seed_orientation` computed inside the compiled recursion (no state arrays)."""
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"seed: acc {a.shape} and mag {m.shape} must have the same number of rows")
        q = np.empty((a.shape[0], 4))
        if a.shape[0]:
            _seed_kernel(m, a, self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g, self.field,
                         _NO_ROWS6, _NO_ROWS6, q)
        return q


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
    defaults: ClassVar[dict[str, Any]] = {"window_s": 0.1, "q": 0.2, "p0": 1.0, "g": GRAVITY, "field": 1.0,
                                          "mag_calibration": "off"}
    """``mag_calibration``: ``on`` lets ``process --mag-calibration auto`` feed it the calibrated field (the
    published method, the default, reads it as measured); the arrays of ``toolkit.estimate`` are used as
    given either way."""
    description: ClassVar[str] = "seed paper: trailing sliding average, adaptive linear KF, acc/mag frame"

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        p = self.params
        if str(p["mag_calibration"]).strip().lower() not in ("on", "off", "true", "false", "1", "0", "yes", "no"):
            raise ValueError(f"seed: mag_calibration must be on or off, not {p['mag_calibration']!r}")
        self.window = window_samples(float(p["window_s"]), self.fs)
        self.filter = SeedFilter(self.window, q=float(p["q"]), p0=float(p["p0"]), g=float(p["g"]),
                                 field=float(p["field"]))

    def update(self, t_ns: NDArray[np.int64], acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Quaternions (n, 4) for the n samples of the block (causal: nothing is held back)."""
        if acc is None or mag is None:
            raise ValueError("seed needs acc and mag")
        return self.filter.quaternions(acc, mag)
