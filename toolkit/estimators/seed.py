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
estimator writes nothing but its (n, 4) output (the kernel's passes: :func:`_seed_kernel`).  A long call
(``toolkit.estimate`` on a whole recording) is pipelined over two threads: the recursion here, the frames
and the output of the blocks already filtered on a second thread (:meth:`SeedFilter.quaternions`); the
numbers are the same.  The filter
state and the sliding-average ring buffer are carried across blocks, so streaming a recording block by
block gives the same numbers as one big array.  The running window sums are re-summed every ``W``
samples, so they do not drift over multi-day recordings: a second set of sums adds each incoming row from
zero and replaces the running sums when it holds the last ``W`` rows (the same additions in the same order
as summing those rows afresh, without reading them again).
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future
from typing import Any, ClassVar

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY
from toolkit.estimators.base import Estimator, span_samples
from toolkit.estimators.registry import register
from toolkit.estimators.triad import DEGENERATE_NORM, acc_mag_quaternion
from toolkit.thread_pool import LazyThreadPool, available_cores, spare_cores


def _prefetcher(write: int) -> Any:
    """A compiled hint ``f(a, i)``: the cache line of ``a[i]`` (``i`` along the first axis, any layout) will be
    read (``write`` 0: x86 ``prefetcht0``) or written (1: ``prefetchw``) soon, so that it is fetched while
    other work runs instead of stalling the access that needs it.  No effect on any value; ``i`` may lie
    beyond the array (a prefetch never faults: the hint is dropped)."""

    @intrinsic
    def prefetch(typingctx: Any, a: Any, i: Any) -> Any:  # pragma: no cover - compiled
        if not (isinstance(a, types.Array) and isinstance(i, types.Integer)):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            ary = context.make_array(signature.args[0])(context, builder, args[0])
            stride = cgutils.unpack_tuple(builder, ary.strides, signature.args[0].ndim)[0]
            off = builder.mul(context.cast(builder, args[1], signature.args[1], types.intp), stride)
            i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
            addr = builder.inttoptr(builder.add(builder.ptrtoint(ary.data, cgutils.intp_t), off), i8p)
            fn = builder.module.declare_intrinsic("llvm.prefetch", [i8p],
                                                  ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
            builder.call(fn, [addr, i32(write), i32(3), i32(1)])  # keep in every cache level; data
            return context.get_dummy_value()

        return types.void(a, i), codegen

    return prefetch


_prefetch_read = _prefetcher(0)
_prefetch_write = _prefetcher(1)


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _frame_quaternion(a0: float, a1: float, a2: float, m0: float, m1: float, m2: float,
                      valid: float) -> tuple:  # pragma: no cover - compiled
    """Quaternion ``(w, x, y, z)``, ``w >= 0``, of the right-handed east/north/up frame of acc ``a`` and mag
    ``m`` (NaN for a degenerate frame or where ``valid`` is 0): what
    :func:`toolkit.estimators.triad.acc_mag_quaternion` gives for one sample — the same cross products and
    Shepperd's method — to rounding (~1e-16).

    The rows are left unnormalised: ``A·E·R_GS`` has rows ``A·east``, ``north = a × east`` and ``E·a``
    (``east = m × a``, ``A = ‖a‖``, ``E = ‖east‖``), so Shepperd's ``1 + tr`` candidates are ``A·E`` times
    theirs and one square root and one division, ``0.5 / sqrt(A·E·t)``, scale every component.  Written
    without branches (selects only), so that a loop over it is vectorised."""
    na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    e0 = m1 * a2 - m2 * a1
    e1 = m2 * a0 - m0 * a2
    e2 = m0 * a1 - m1 * a0
    ne = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    n0 = a1 * e2 - a2 * e1
    n1 = a2 * e0 - a0 * e2
    n2 = a0 * e1 - a1 * e0
    ae = na * ne
    r00, r01, r02 = na * e0, na * e1, na * e2  # A·E·(east row)
    r20, r21, r22 = ne * a0, ne * a1, ne * a2  # A·E·(up row); the north row is n itself
    # Shepperd: the largest of 1 + tr and 1 + 2 r_ii − tr (times A·E) picks the case
    t0 = ae + (r00 + n1 + r22)
    t1 = ae + r00 - n1 - r22
    t2 = ae + n1 - r00 - r22
    t3 = ae + r22 - r00 - n1
    c01 = t0 >= t1
    ta = t0 if c01 else t1
    c23 = t2 >= t3
    tb = t2 if c23 else t3
    cab = ta >= tb
    tt = ta if cab else tb
    f = 0.5 / np.sqrt(ae * tt)
    h = tt * f
    qa = (r21 - n2) * f
    qb = (r02 - r20) * f
    qc = (n0 - r01) * f
    qd = (r01 + n0) * f
    qe = (r02 + r20) * f
    qf = (n2 + r21) * f
    w = (h if c01 else qa) if cab else (qb if c23 else qc)
    x = (qa if c01 else h) if cab else (qd if c23 else qe)
    y = (qb if c01 else qd) if cab else (h if c23 else qf)
    z = (qc if c01 else qe) if cab else (qf if c23 else h)
    sign = -1.0 if w < 0.0 else 1.0
    ok = (valid != 0.0) & (na > DEGENERATE_NORM) & (ne > DEGENERATE_NORM * max(na, 1.0))
    sign = sign if ok else np.nan
    return w * sign, x * sign, y * sign, z * sign


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _kalman_update(x0: float, x1: float, x2: float, p: float, z0: float, z1: float, z2: float, r: float,
                   q: float) -> tuple:  # pragma: no cover - compiled
    """Predict + update of one vector's state ``x`` (its three components share ``P``) with the measurement
    ``z`` of noise ``r``; returns the new ``x0, x1, x2, p``.

    ``P⁻ = P + q;  K = P⁻ / (P⁻ + R);  x += K (z − x);  P = K·R`` (= filterpy's Joseph form
    ``(1 − K)² P⁻ + K² R`` for the optimal K); ``K = 0`` where ``P⁻ + R = 0``.  The kernel's lean path calls
    it directly (every R there exists and both states have started: no checks, ~5 % off the recursion)."""
    pp = p + q
    sk = pp + r
    kg = pp / sk
    kg = kg if sk > 0.0 else 0.0
    return x0 + kg * (z0 - x0), x1 + kg * (z1 - x1), x2 + kg * (z2 - x2), kg * r


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _kalman_step(x0: float, x1: float, x2: float, p: float, have: float, z0: float, z1: float, z2: float,
                 r: float, q: float) -> tuple:  # pragma: no cover - compiled
    """:func:`_kalman_update` where the measurement may be missing (``r`` NaN: predict only) and the state
    may not exist yet (``have`` 0: the first measurement sets it).  Returns the new ``x0, x1, x2, p, have``."""
    if r == r:
        if have == 0.0:
            x0, x1, x2, have = z0, z1, z2, 1.0
        x0, x1, x2, p = _kalman_update(x0, x1, x2, p, z0, z1, z2, r, q)
    elif have != 0.0:
        p += q
    return x0, x1, x2, p, have


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _zeroed(v0: float, v1: float, v2: float) -> tuple:  # pragma: no cover - compiled
    """``(v0, v1, v2, 1.0)``, or zeros where a component is not finite (a missing row)."""
    ok = np.isfinite(v0) & np.isfinite(v1) & np.isfinite(v2)
    return (v0 if ok else 0.0), (v1 if ok else 0.0), (v2 if ok else 0.0), (1.0 if ok else 0.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _history(mag: np.ndarray, acc: np.ndarray, ring: np.ndarray, ring_ok: np.ndarray, k0: int, k1: int,
             hmag: np.ndarray, hacc: np.ndarray) -> None:  # pragma: no cover - compiled
    """Rows ``k0 … k1 − 1`` of the window's history into ``hmag`` / ``hacc`` (rows from 0): each
    ``[v (3), 1]``, or zeros where the row is missing; rows ``k < 0`` are the previous block's, ``ring[k + W]``."""
    w = ring.shape[0]
    for k in range(k0, k1):
        u = k - k0
        if k >= 0:
            hmag[u, 0], hmag[u, 1], hmag[u, 2], hmag[u, 3] = _zeroed(mag[k, 0], mag[k, 1], mag[k, 2])
            hacc[u, 0], hacc[u, 1], hacc[u, 2], hacc[u, 3] = _zeroed(acc[k, 0], acc[k, 1], acc[k, 2])
        else:
            r = k + w
            hmag[u, 0], hmag[u, 1], hmag[u, 2], hmag[u, 3] = ring[r, 0], ring[r, 1], ring[r, 2], ring_ok[r, 0]
            hacc[u, 0], hacc[u, 1], hacc[u, 2], hacc[u, 3] = ring[r, 3], ring[r, 4], ring[r, 5], ring_ok[r, 1]


CHUNK = 256
"""Samples the kernel handles per pass (its scratch arrays stay in the L1 cache)."""


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _chunk_quaternions(x: np.ndarray, j0: int, c: int, qs: np.ndarray, q_out: np.ndarray,
                       k0: int) -> None:  # pragma: no cover - compiled
    """Quaternions of the states in columns ``j0 … j0 + c − 1`` of ``x`` (7, ·) (rows: ``[m | a]``, then 1.0
    where the sample's own rows are finite) into rows ``k0 …`` of ``q_out`` (·, 4): the frame computed into the
    per-component scratch rows ``qs`` (4, ≥ c), so that the loop is vectorised, then interleaved."""
    for j in range(c):
        u = j0 + j
        qs[0, j], qs[1, j], qs[2, j], qs[3, j] = _frame_quaternion(
            x[3, u], x[4, u], x[5, u], x[0, u], x[1, u], x[2, u], x[6, u])
    for j in range(c):
        q_out[k0 + j, 0] = qs[0, j]
        q_out[k0 + j, 1] = qs[1, j]
        q_out[k0 + j, 2] = qs[2, j]
        q_out[k0 + j, 3] = qs[3, j]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _frame_kernel(xp: np.ndarray, n: int, q_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Quaternions (n, 4) into ``q_out`` of the first ``n`` samples of ``xp`` (chunks, 7, :data:`CHUNK`), as
    :func:`_seed_kernel` writes them (its ``xp_out``): the frame pass of the kernel on its own, so that
    another thread can run it while the kernel filters the next block."""
    qs = np.empty((4, CHUNK))
    for c0 in range(0, n, CHUNK):
        if c0 + CHUNK < n:  # the next chunk's states (written on another core), fetched meanwhile
            ahead = xp[c0 // CHUNK + 1]
            for r in range(7):
                for j in range(0, CHUNK, 8):
                    _prefetch_read(ahead[r], j)
        _chunk_quaternions(xp[c0 // CHUNK], 0, min(CHUNK, n - c0), qs, q_out, c0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _seed_kernel(mag: np.ndarray, acc: np.ndarray, ring: np.ndarray, ring_ok: np.ndarray, st: np.ndarray,
                 ipos: np.ndarray, q: float, g: float, field: float, z_out: np.ndarray, x_out: np.ndarray,
                 q_out: np.ndarray, xp_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Advance the seed filter over the rows of ``mag``, ``acc`` (n, 3); write, for each output that has n
    rows, the low-passed measurements z (n, 6), the states x (n, 6) = [m | a] and the quaternions q (n, 4)
    of their frame (NaN where the sample's own acc or mag row is missing); and where ``xp_out`` (chunks, 7,
    :data:`CHUNK`) holds n samples, chunk by chunk the states by component (rows 0–5) and 1.0 where the
    sample's own acc and mag rows are finite (row 6), for :func:`_frame_kernel` (the serial pass writes them
    there directly instead of into its scratch).

    State, updated in place: ``ring`` (W, 6) the last W raw rows, oldest first (0 where missing, and before
    the window has filled), ``ring_ok`` (W, 2) 1.0 where the mag / acc part of those rows was finite,
    ``ipos`` = [samples since the window sums were last re-summed] and ``st`` (26,) =
    [window sums (6), finite counts (2), x (6), P of mag, P of acc], ``st[16:18]`` = 1 once the mag /
    acc state exists, and ``st[18:26]`` the sums and counts of the rows since the last re-sum (mag, its
    count, acc, its count), which become the window sums every W samples.  (The three components of a
    vector share R and P0, hence one P per vector.)

    Each :data:`CHUNK` of samples goes through two passes: a serial one (running window sums, the noise
    ``R = | ‖z‖ − nominal |``, the Kalman recursions) and the frame and quaternion (vectorised into
    per-component scratch rows, then interleaved into the output).  A chunk whose rows and window are all
    finite, with both states started, is filtered straight from the input: the window's counts stay W and
    every R exists.  (It is tried whenever the counts say the W rows before it are finite and both states
    have started; a row of its own that is not finite shows as an R that is not, and the chunk starts again
    on the other path.)  Any other chunk first copies its window's rows, zeros where missing, into a
    history (the first W rows of a block from ``ring``) and keeps the counts.  Both do the same operations
    on the same values, so the result depends neither on which one ran nor on the chunking nor on the
    blocks the caller feeds.  Both prefetch the output a chunk ahead for writing; the first also the input
    two chunks ahead.
    """
    w = ring.shape[0]
    n = mag.shape[0]
    want_z = z_out.shape[0] == n
    want_x = x_out.shape[0] == n
    want_q = q_out.shape[0] == n
    want_xp = xp_out.shape[0] * CHUNK >= n > 0
    sm0, sm1, sm2, sa0, sa1, sa2, cm, ca = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7]
    xm0, xm1, xm2, xa0, xa1, xa2, pm, pa = st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15]
    hm, ha = st[16], st[17]
    tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca = st[18], st[19], st[20], st[21], st[22], st[23], st[24], st[25]
    phase = ipos[0]  # samples since the last re-sum of the window
    nan = np.nan
    cm_inv = ca_inv = icm = ica = 0.0  # the count whose reciprocal icm / ica holds
    hmag = np.empty((w + CHUNK, 4))  # a chunk's window rows [m (3), 1], zeros where missing, oldest first
    hacc = np.empty((w + CHUNK, 4))
    # rows 0-5 the states after the update (NaN before a vector's first measurement), row 6 1.0 where the
    # sample's own acc and mag rows are finite
    scratch = np.empty((7, CHUNK))
    qs = np.empty((4, CHUNK))  # quaternion components, one row each (so the frame pass is vectorised)
    # the output the next chunk writes, prefetched for writing a chunk ahead (sample k's first element is
    # element k · per of it): without this the stores to fresh lines stall the serial pass (−15 % of its time)
    if want_q:
        ahead, per = q_out.reshape(-1), 4
    elif want_xp:
        ahead, per = xp_out.reshape(-1), 7  # chunk after chunk, 7 · CHUNK elements each
    elif want_x:
        ahead, per = x_out.reshape(-1), 6
    else:
        ahead, per = scratch.reshape(-1), 0
    for c0 in range(0, n, CHUNK):
        c = min(CHUNK, n - c0)
        x = xp_out[c0 // CHUNK] if want_xp else scratch
        lean = False
        if not want_z and c0 >= w and cm == w and ca == w and hm != 0.0 and ha != 0.0:
            # the W rows before the chunk are finite (the counts say so): filter it straight from the input
            # unless one of its own rows is not (then R is not finite at that sample: start again below)
            if cm != cm_inv:
                cm_inv, icm = cm, 1.0 / cm
            if ca != ca_inv:
                ca_inv, ica = ca, 1.0 / ca
            before = (sm0, sm1, sm2, cm, sa0, sa1, sa2, ca, tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca,
                      xm0, xm1, xm2, xa0, xa1, xa2, pm, pa, phase)
            lean = True
            for j in range(c):
                k = numba.uint64(c0 + j)  # unsigned indices: no negative-index wraparound to compute
                o = numba.uint64(c0 + j - w)
                _prefetch_write(ahead, (k + CHUNK) * per)
                _prefetch_read(mag, k + 2 * CHUNK)  # the input two chunks ahead
                _prefetch_read(acc, k + 2 * CHUNK)
                vm0, vm1, vm2, va0, va1, va2 = mag[k, 0], mag[k, 1], mag[k, 2], acc[k, 0], acc[k, 1], acc[k, 2]
                sm0, sm1, sm2 = sm0 + (vm0 - mag[o, 0]), sm1 + (vm1 - mag[o, 1]), sm2 + (vm2 - mag[o, 2])
                sa0, sa1, sa2 = sa0 + (va0 - acc[o, 0]), sa1 + (va1 - acc[o, 1]), sa2 + (va2 - acc[o, 2])
                tm0, tm1, tm2, tcm = tm0 + vm0, tm1 + vm1, tm2 + vm2, tcm + 1.0
                ta0, ta1, ta2, tca = ta0 + va0, ta1 + va1, ta2 + va2, tca + 1.0
                phase += 1
                if phase == w:
                    phase = 0
                    sm0, sm1, sm2, cm, sa0, sa1, sa2, ca = tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca
                    tm0 = tm1 = tm2 = tcm = ta0 = ta1 = ta2 = tca = 0.0
                zm0, zm1, zm2, za0, za1, za2 = sm0 * icm, sm1 * icm, sm2 * icm, sa0 * ica, sa1 * ica, sa2 * ica
                rm = abs(np.sqrt(zm0 * zm0 + zm1 * zm1 + zm2 * zm2) - field)
                ra = abs(np.sqrt(za0 * za0 + za1 * za1 + za2 * za2) - g)
                # A NaN or infinite value in this row makes its window sum, hence z and R, NaN or infinite
                # (the rows before it are finite, so nothing else is); so R finite at every sample means
                # finite rows, where this path computes what the history path does.
                if not rm + ra < np.inf:
                    lean = False
                    break
                xm0, xm1, xm2, pm = _kalman_update(xm0, xm1, xm2, pm, zm0, zm1, zm2, rm, q)
                xa0, xa1, xa2, pa = _kalman_update(xa0, xa1, xa2, pa, za0, za1, za2, ra, q)
                x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j] = xm0, xm1, xm2, xa0, xa1, xa2
                x[6, j] = 1.0
            if not lean:
                (sm0, sm1, sm2, cm, sa0, sa1, sa2, ca, tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca,
                 xm0, xm1, xm2, xa0, xa1, xa2, pm, pa, phase) = before  # the history path redoes the chunk
        if not lean:
            _history(mag, acc, ring, ring_ok, c0 - w, c0 + c, hmag, hacc)
            for j in range(c):
                i = w + j  # this sample's history row; row j is the one that leaves the window
                _prefetch_write(ahead, (c0 + j + CHUNK) * per)
                # running window sums: add the new row, drop the one W back (zeros before the window fills)
                sm0, sm1, sm2, cm = (sm0 + (hmag[i, 0] - hmag[j, 0]), sm1 + (hmag[i, 1] - hmag[j, 1]),
                                     sm2 + (hmag[i, 2] - hmag[j, 2]), cm + (hmag[i, 3] - hmag[j, 3]))
                sa0, sa1, sa2, ca = (sa0 + (hacc[i, 0] - hacc[j, 0]), sa1 + (hacc[i, 1] - hacc[j, 1]),
                                     sa2 + (hacc[i, 2] - hacc[j, 2]), ca + (hacc[i, 3] - hacc[j, 3]))
                tm0, tm1, tm2, tcm = tm0 + hmag[i, 0], tm1 + hmag[i, 1], tm2 + hmag[i, 2], tcm + hmag[i, 3]
                ta0, ta1, ta2, tca = ta0 + hacc[i, 0], ta1 + hacc[i, 1], ta2 + hacc[i, 2], tca + hacc[i, 3]
                phase += 1
                if phase == w:
                    phase = 0
                    sm0, sm1, sm2, cm, sa0, sa1, sa2, ca = tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca
                    tm0 = tm1 = tm2 = tcm = ta0 = ta1 = ta2 = tca = 0.0
                # the low-passed measurement (NaN where the window is empty) and its R
                zm0 = zm1 = zm2 = za0 = za1 = za2 = nan
                if cm > 0.0:
                    if cm != cm_inv:  # the count changes only while the window fills or around missing rows
                        cm_inv, icm = cm, 1.0 / cm
                    zm0, zm1, zm2 = sm0 * icm, sm1 * icm, sm2 * icm
                if ca > 0.0:
                    if ca != ca_inv:
                        ca_inv, ica = ca, 1.0 / ca
                    za0, za1, za2 = sa0 * ica, sa1 * ica, sa2 * ica
                if want_z:
                    k = c0 + j
                    z_out[k, 0], z_out[k, 1], z_out[k, 2], z_out[k, 3], z_out[k, 4], z_out[k, 5] = (
                        zm0, zm1, zm2, za0, za1, za2)
                rm = abs(np.sqrt(zm0 * zm0 + zm1 * zm1 + zm2 * zm2) - field)
                ra = abs(np.sqrt(za0 * za0 + za1 * za1 + za2 * za2) - g)
                # predict + update: P⁻ = P + q; K = P⁻ / (P⁻ + R); x += K (z − x); P = K·R
                xm0, xm1, xm2, pm, hm = _kalman_step(xm0, xm1, xm2, pm, hm, zm0, zm1, zm2, rm, q)
                xa0, xa1, xa2, pa, ha = _kalman_step(xa0, xa1, xa2, pa, ha, za0, za1, za2, ra, q)
                x[0, j], x[1, j], x[2, j] = (xm0, xm1, xm2) if hm != 0.0 else (nan, nan, nan)
                x[3, j], x[4, j], x[5, j] = (xa0, xa1, xa2) if ha != 0.0 else (nan, nan, nan)
                x[6, j] = hmag[i, 3] * hacc[i, 3]
        if want_x:
            for j in range(c):
                for i in range(6):
                    x_out[c0 + j, i] = x[i, j]
        if want_q:
            _chunk_quaternions(x, 0, c, qs, q_out, c0)
    # the window's last W rows, oldest first, for the next block
    _history(mag, acc, ring, ring_ok, n - w, n, hmag, hacc)
    for u in range(w):
        ring[u, 0], ring[u, 1], ring[u, 2], ring_ok[u, 0] = hmag[u, 0], hmag[u, 1], hmag[u, 2], hmag[u, 3]
        ring[u, 3], ring[u, 4], ring[u, 5], ring_ok[u, 1] = hacc[u, 0], hacc[u, 1], hacc[u, 2], hacc[u, 3]
    st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7] = sm0, sm1, sm2, sa0, sa1, sa2, cm, ca
    st[8], st[9], st[10], st[11], st[12], st[13], st[14], st[15] = xm0, xm1, xm2, xa0, xa1, xa2, pm, pa
    st[16], st[17] = hm, ha
    st[18], st[19], st[20], st[21], st[22], st[23], st[24], st[25] = tm0, tm1, tm2, tcm, ta0, ta1, ta2, tca
    ipos[0] = phase


_NO_ROWS6 = np.empty((0, 6))
_NO_ROWS4 = np.empty((0, 4))
_NO_CHUNKS = np.empty((0, 7, CHUNK))

PIPELINE_BLOCK = 32_768
"""Samples per block when :meth:`SeedFilter.quaternions` splits a long call over two threads."""
PIPELINE_BUFFERS = 4
"""State buffers of :data:`PIPELINE_BLOCK` samples (7 × 8 bytes each) in flight between the two threads: the
filter runs up to three blocks ahead of the frames, so that neither waits for the other on a busy machine."""
FRAME_POOL = LazyThreadPool(1, "gyrofree-seed-frames")
"""The second thread of :meth:`SeedFilter.quaternions`'s pipeline (made on first use, again in a forked child)."""


def _second_core_free() -> bool:
    return available_cores() >= 2 and spare_cores() >= 1


def window_samples(window_s: float, fs: float) -> int:
    """Sliding-average length in samples: ``max(1, round(window_s · fs))`` (round half to even), at most
    :data:`~toolkit.estimators.base.MAX_SPAN_SAMPLES`."""
    if not (window_s >= 0.0 and np.isfinite(window_s)):
        raise ValueError(f"seed: window_s must be >= 0 seconds, not {window_s}")
    if not (fs > 0.0 and np.isfinite(fs)):
        raise ValueError(f"seed: the sample rate must be > 0 Hz, not {fs}")
    return max(1, span_samples("seed", "window_s", window_s, fs))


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
        self._st = np.zeros(26)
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
                         _NO_ROWS4, _NO_CHUNKS)
        return (z if want_z else None), x

    def quaternions(self, acc: ArrayLike, mag: ArrayLike, *, pipeline_block: int | None = None) -> NDArray[np.float64]:
        """Filter one block and return its orientations (n, 4) sensor -> ENU directly: the frame and the
        quaternion of :func:`seed_orientation` computed inside the compiled recursion (no state arrays).

        ``pipeline_block`` (samples): split the work over two threads in blocks of this size — this thread
        filters block k while a second one computes the frames of earlier blocks and writes them (taking the
        output's page faults; :meth:`_pipelined`) — or 0: one thread, one pass.  ``None`` (the default)
        pipelines a call of at least ``4 ·`` :data:`PIPELINE_BLOCK` samples when a second core is free at
        the start (the pipeline spends ~25 % more CPU time in all, moving data between the cores, so it is
        slower where the cores are shared).  The numbers are the same either way: the same compiled
        operations on the same values."""
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"seed: acc {a.shape} and mag {m.shape} must have the same number of rows")
        n = a.shape[0]
        if pipeline_block is None:
            pipeline_block = PIPELINE_BLOCK if n >= 4 * PIPELINE_BLOCK and _second_core_free() else 0
        q = np.empty((n, 4))
        if 0 < pipeline_block < n:
            self._pipelined(m, a, q, int(pipeline_block))
        elif n:
            _seed_kernel(m, a, self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g, self.field,
                         _NO_ROWS6, _NO_ROWS6, q, _NO_CHUNKS)
        return q

    def _pipelined(self, m: NDArray[np.float64], a: NDArray[np.float64], q: NDArray[np.float64],
                   block: int) -> None:
        """:meth:`quaternions` over two threads: the filter here, block by block, into :data:`PIPELINE_BUFFERS`
        rotating state buffers (chunks, 7, :data:`CHUNK`); the frames of each filled buffer are queued for the
        pool's thread (both kernels release the GIL).

        When this thread needs a buffer back and its frames are not done yet, the second thread is not
        keeping up (on a busy machine it may not run at all): this thread then computes the frames of the
        queued blocks the other has not started (newest first), waits for the one in progress, and filters
        the rest of the call in one pass (:func:`_seed_kernel` with quaternion output, no buffers)."""
        n = m.shape[0]
        chunks = -(-block // CHUNK)
        buffers = [np.empty((chunks, 7, CHUNK)) for _ in range(PIPELINE_BUFFERS)]
        pool = FRAME_POOL.get()
        jobs: deque[tuple[Future[None], tuple[NDArray[np.float64], int, NDArray[np.float64]]]] = deque()
        k0 = i = 0
        try:
            while k0 < n:
                if len(jobs) == PIPELINE_BUFFERS:
                    if not jobs[0][0].done():
                        break
                    jobs.popleft()[0].result()  # the frames that read this buffer
                k1 = min(n, k0 + block)
                xp = buffers[i % PIPELINE_BUFFERS]
                i += 1
                _seed_kernel(m[k0:k1], a[k0:k1], self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g,
                             self.field, _NO_ROWS6, _NO_ROWS6, _NO_ROWS4, xp)
                args = (xp, k1 - k0, q[k0:k1])
                jobs.append((pool.submit(_frame_kernel, *args), args))
                k0 = k1
        finally:
            while jobs:
                job, args = jobs.pop()
                if job.cancel():
                    _frame_kernel(*args)
                else:
                    job.result()
        if k0 < n:
            _seed_kernel(m[k0:], a[k0:], self._ring, self._ring_ok, self._st, self._ipos, self.q, self.g, self.field,
                         _NO_ROWS6, _NO_ROWS6, q[k0:], _NO_CHUNKS)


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
    reads_time: ClassVar[bool] = False

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        p = self.params
        if str(p["mag_calibration"]).strip().lower() not in ("on", "off", "true", "false", "1", "0", "yes", "no"):
            raise ValueError(f"seed: mag_calibration must be on or off, not {p['mag_calibration']!r}")
        self.window = window_samples(float(p["window_s"]), self.fs)
        self.filter = SeedFilter(self.window, q=float(p["q"]), p0=float(p["p0"]), g=float(p["g"]),
                                 field=float(p["field"]))

    def update(self, t_ns: NDArray[np.int64] | None, acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Quaternions (n, 4) for the n samples of the block (causal: nothing is held back).  The times are
        not read: the sliding average counts samples (module docstring)."""
        if acc is None or mag is None:
            raise ValueError("seed needs acc and mag")
        return self.filter.quaternions(acc, mag)
