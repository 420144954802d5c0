"""``gyrofree``'s lever-arm stage: the rigid-body linear acceleration of a sensor turning about a pivot.

A sensor at a constant offset ``r`` (m, sensor frame) from the point it turns about feels, besides gravity,

    a_lin = α × r + ω × (ω × r) = A(ω, α) · r,        A = [α]× + [ω]× [ω]×

(``ω`` rad/s, ``α = dω/dt`` rad/s², sensor frame; the pivot's own acceleration is left out).  Given ``ω`` and
``α`` this is linear in ``r``, so ``r`` is the least-squares solution of ``ā − g R̂ᵀ e_up ≈ A r`` over a
stretch of nodes (``ā`` the node's mean acc), with ``R̂`` and ``ω`` the smoothed nodes of a *first pass* of
the smoother (at a lower node rate, ``lever_node_rate_hz``) and ``α`` the central difference of ``ω``.
The second pass, the estimate, then runs on ``acc − A r`` (``A`` interpolated linearly between the first
pass's node centres).

Streaming and block-size independent: the first pass's nodes are cut into *chunks* of a fixed number of
nodes counted from the segment's start.  Each chunk's ``r`` is fitted on that chunk, regularised towards the
previous chunk's (a ridge of ``ridge`` (rad/s²)² per node: where the chunk hardly turns, ``A`` is near zero
and the previous ``r`` stands); the ``r`` applied to a sample is linear between the fits of the chunks
around it, each taken at its chunk's centre (so a chunk is corrected once the next one is fitted).  Memory
holds two chunks plus the first pass's latency.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from toolkit.quaternion_kernel import qlog, qmul, rotate_to_sensor


@numba.njit(cache=True, nogil=True)
def rate_terms(q, dt, half, lo, out_a):  # pragma: no cover - compiled
    """``A(ω, α)`` (m, 3, 3) of nodes ``lo − 1 … lo + m − 2`` of the orientations ``q`` (n, 4), ``dt`` s
    apart (NaN rows and rows outside ``q``: NaN); the nodes outside the range are context.

    ``ω`` is the rate of the orientation itself, ``Log(q_{k−1}⁻¹ ⊗ q_{k+1}) / 2dt`` (sensor frame;
    one-sided at the array's ends) — not the smoother's rate state, which its decay towards rest pulls
    low — averaged over the ``2·half + 1`` nodes around; ``α`` the central difference of that average over
    ``±half`` nodes.
    """
    n = q.shape[0]
    m = out_a.shape[0]
    k0 = max(0, lo - 1 - half)
    k1 = min(n, lo - 1 + m + half)
    w = np.full((n, 3), np.nan)
    for k in range(max(0, k0 - half), min(n, k1 + half)):
        a = max(0, k - 1)
        b = min(n - 1, k + 1)
        if b > a and math.isfinite(q[a, 0]) and math.isfinite(q[b, 0]):
            d0, d1, d2, d3 = qmul(q[a, 0], -q[a, 1], -q[a, 2], -q[a, 3], q[b, 0], q[b, 1], q[b, 2], q[b, 3])
            v0, v1, v2 = qlog(d0, d1, d2, d3)
            inv = 1.0 / ((b - a) * dt)
            w[k, 0], w[k, 1], w[k, 2] = v0 * inv, v1 * inv, v2 * inv
    ws = np.full((n, 3), np.nan)
    for k in range(k0, k1):
        c = 0
        s0 = s1 = s2 = 0.0
        for j in range(max(0, k - half), min(n, k + half + 1)):
            if math.isfinite(w[j, 0]):
                s0 += w[j, 0]
                s1 += w[j, 1]
                s2 += w[j, 2]
                c += 1
        if c > 0:
            ws[k, 0], ws[k, 1], ws[k, 2] = s0 / c, s1 / c, s2 / c
    for j in range(m):
        k = lo - 1 + j
        ok = 0 <= k < n
        if ok:
            b0 = max(0, k - half)
            b1 = min(n - 1, k + half)
            ok = b1 > b0 and math.isfinite(ws[b0, 0]) and math.isfinite(ws[b1, 0]) and math.isfinite(ws[k, 0])
        if not ok:
            for i in range(3):
                for i2 in range(3):
                    out_a[j, i, i2] = np.nan
            continue
        inv = 1.0 / ((b1 - b0) * dt)
        al0, al1, al2 = (ws[b1, 0] - ws[b0, 0]) * inv, (ws[b1, 1] - ws[b0, 1]) * inv, (ws[b1, 2] - ws[b0, 2]) * inv
        w0, w1, w2 = ws[k, 0], ws[k, 1], ws[k, 2]
        # [α]× + [ω]×[ω]×, with [ω]×[ω]× = ω ωᵀ − |ω|² I
        ww = w0 * w0 + w1 * w1 + w2 * w2
        out_a[j, 0, 0], out_a[j, 0, 1], out_a[j, 0, 2] = w0 * w0 - ww, w0 * w1 - al2, w0 * w2 + al1
        out_a[j, 1, 0], out_a[j, 1, 1], out_a[j, 1, 2] = w1 * w0 + al2, w1 * w1 - ww, w1 * w2 - al0
        out_a[j, 2, 0], out_a[j, 2, 1], out_a[j, 2, 2] = w2 * w0 - al1, w2 * w1 + al0, w2 * w2 - ww


@numba.njit(cache=True, nogil=True)
def node_means(acc, counts, out):  # pragma: no cover - compiled
    """Mean of the finite rows of ``acc`` per node, ``counts`` (m,) consecutive rows each (NaN if none)."""
    i = 0
    for j in range(counts.shape[0]):
        c = 0
        s0 = s1 = s2 = 0.0
        for k in range(i, i + int(counts[j])):
            if math.isfinite(acc[k, 0]) and math.isfinite(acc[k, 1]) and math.isfinite(acc[k, 2]):
                s0 += acc[k, 0]
                s1 += acc[k, 1]
                s2 += acc[k, 2]
                c += 1
        i += int(counts[j])
        if c > 0:
            out[j, 0], out[j, 1], out[j, 2] = s0 / c, s1 / c, s2 / c
        else:
            out[j, 0] = out[j, 1] = out[j, 2] = np.nan


@numba.njit(cache=True, nogil=True)
def fit(acc, q, amat, g, ridge, r):  # pragma: no cover - compiled
    """Fit the lever arm ``r`` (3,, m, sensor frame) in place over a chunk.

    Least squares of ``acc − g R̂ᵀ e_up`` (m/s², ``R̂`` from ``q``) on ``A r`` over the rows where all are
    finite, with a ridge ``ridge`` (rad/s²)² per row towards the ``r`` passed in (the previous chunk's); ``r``
    is kept when the chunk does not determine it (no ridge, and no rows or no turn).
    """
    n = acc.shape[0]
    m = np.zeros((3, 3))
    b = np.zeros(3)
    cnt = 0
    for k in range(n):
        if not (math.isfinite(amat[k, 0, 0]) and math.isfinite(acc[k, 0]) and math.isfinite(acc[k, 1])
                and math.isfinite(acc[k, 2]) and math.isfinite(q[k, 0])):
            continue
        u0, u1, u2 = rotate_to_sensor(q[k, 0], q[k, 1], q[k, 2], q[k, 3], 0.0, 0.0, g)
        y0, y1, y2 = acc[k, 0] - u0, acc[k, 1] - u1, acc[k, 2] - u2
        for i in range(3):
            b[i] += amat[k, 0, i] * y0 + amat[k, 1, i] * y1 + amat[k, 2, i] * y2
            for j in range(3):
                m[i, j] += amat[k, 0, i] * amat[k, 0, j] + amat[k, 1, i] * amat[k, 1, j] + amat[k, 2, i] * amat[k, 2, j]
        cnt += 1
    lam = ridge * max(cnt, 1)
    for i in range(3):
        m[i, i] += lam
        b[i] += lam * r[i]
    if np.linalg.det(m) == 0.0:  # no ridge and a chunk that does not turn (or has no rows): r stays
        return
    r[:] = np.linalg.solve(m, b)


@numba.njit(cache=True, nogil=True)
def correct(acc, amat, counts, dec, r_before, r, r_after, out):  # pragma: no cover - compiled
    """``out = acc − A(t) r(t)`` (samples, 3) over a chunk of nodes.

    ``amat`` (m + 2, 3, 3): ``A`` of the chunk's ``m`` nodes with one node of context on each side (NaN:
    none); ``counts`` (m,) samples per node, ``dec`` the samples of a full node (the spacing of node centres).
    ``A(t)`` is linear between the node centres; ``r(t)`` linear between the chunk fits, each taken at its
    chunk's centre (``r_before`` the previous chunk's, ``r`` this one's, ``r_after`` the next one's).
    Samples without ``A`` pass unchanged.
    """
    m = counts.shape[0]
    total = 0
    for j in range(m):
        total += int(counts[j])
    i = 0
    for j in range(m):
        cj = int(counts[j])
        a = amat[j + 1]
        centre = 0.5 * (cj - 1)
        for s in range(cj):
            u = (s - centre) / dec
            nb = amat[j + 2] if u >= 0.0 else amat[j]
            f = abs(u)
            have = math.isfinite(a[0, 0])
            use_nb = math.isfinite(nb[0, 0])
            g = (i + 0.5) / total - 0.5  # the sample's place in the chunk, −½ … ½ (0: the chunk's centre)
            other = r_before if g < 0.0 else r_after
            g = abs(g)
            s0, s1, s2 = r[0] + g * (other[0] - r[0]), r[1] + g * (other[1] - r[1]), r[2] + g * (other[2] - r[2])
            for d in range(3):
                if have:
                    c = a[d, 0] * s0 + a[d, 1] * s1 + a[d, 2] * s2
                    if use_nb:
                        c += f * ((nb[d, 0] * s0 + nb[d, 1] * s1 + nb[d, 2] * s2) - c)
                    out[i, d] = acc[i, d] - c
                else:
                    out[i, d] = acc[i, d]
            i += 1


def _append(buf: NDArray[np.float64], rows: NDArray[np.float64]) -> NDArray[np.float64]:
    """``buf`` followed by ``rows`` (no copy when either is empty)."""
    if buf.shape[0] == 0:
        return rows
    return np.concatenate([buf, rows]) if rows.shape[0] else buf


class LeverArmSmoother:
    """Two passes of the segment smoother with the lever-arm stage between them (the module's docstring).

    ``first`` a segment smoother returning nodes (``GyroFreeSmoother(..., nodes=True)``), ``second`` one
    returning samples; ``chunk`` first-pass nodes per fit, ``half`` the rate's averaging half-width in
    nodes, ``dec`` samples per first-pass node, ``dt_node`` its spacing (s), ``g`` m/s², ``ridge``
    (rad/s²)².
    """

    def __init__(self, first: Any, second: Any, chunk: int, half: int, dec: int, dt_node: float, g: float,
                 ridge: float):
        self.first, self.second = first, second
        self.chunk, self.half, self.dec = int(chunk), int(half), int(dec)
        self.dt, self.g, self.ridge = float(dt_node), float(g), float(ridge)
        self.context = 2 * self.half + 2
        """Nodes of context a chunk's rate terms need on each side: its edge nodes' ``A`` and one node beyond
        (:func:`rate_terms`: ``α`` differences the averaged rate ``half`` nodes away, which averages the rate
        ``half`` nodes further, which differences the orientations one node further)."""
        self.r = np.zeros(3)
        """The lever arm (m, sensor frame) of the last chunk fitted."""
        self._reset()

    def _reset(self) -> None:
        self._acc = np.empty((0, 3))  # samples not yet fitted, from the first node after the history
        self._mag = np.empty((0, 3))
        self._nodes = np.empty((0, 8))  # first-pass nodes: the history, then the ones not yet fitted
        self._hist = 0  # nodes at the start of ``_nodes`` already fitted (context for the rate)
        self._pending: tuple[Any, ...] | None = None  # a fitted chunk waiting for the next one's r
        self.r = np.zeros(3)

    def _fit(self, m: int) -> NDArray[np.float64]:
        """Fit the ``m`` nodes after the history; pass the chunk fitted before on; return its quaternions."""
        h = self._hist
        nodes = self._nodes
        ext = min(nodes.shape[0], h + m + self.context)
        amat = np.empty((m + 2, 3, 3))
        rate_terms(np.ascontiguousarray(nodes[:ext, :4]), self.dt, self.half, h, amat)
        counts = np.ascontiguousarray(nodes[h:h + m, 7])
        ns = int(counts.sum())
        acc = self._acc[:ns]
        means = np.empty((m, 3))
        node_means(acc, counts, means)
        r_before = self.r.copy()
        fit(means, np.ascontiguousarray(nodes[h:h + m, :4]), amat[1:m + 1], self.g, self.ridge, self.r)
        out = self._release(self.r)
        if out is None:  # the segment's first chunk
            r_before = self.r.copy()
            out = np.empty((0, 4))
        self._pending = (acc, self._mag[:ns], amat, counts, r_before, self.r.copy())
        self._acc, self._mag = self._acc[ns:], self._mag[ns:]
        keep = max(0, h + m - self.context)  # the next chunk's history
        self._nodes = nodes[keep:]
        self._hist = h + m - keep
        return out

    def _release(self, r_after: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Correct the pending chunk with the next chunk's fit ``r_after`` and run it through the second pass."""
        if self._pending is None:
            return None
        acc, mag, amat, counts, r_before, r = self._pending
        self._pending = None
        acc2 = np.empty((acc.shape[0], 3))
        correct(np.ascontiguousarray(acc), amat, counts, self.dec, r_before, r, r_after, acc2)
        return self.second.push(acc2, np.ascontiguousarray(mag))

    def push(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]:
        """Append samples; return the quaternions (k, 4) of the oldest samples the second pass has finished."""
        self._acc, self._mag = _append(self._acc, acc), _append(self._mag, mag)
        self._nodes = _append(self._nodes, self.first.push(acc, mag))
        out = [np.empty((0, 4))]
        while self._nodes.shape[0] - self._hist >= self.chunk + self.context:
            out.append(self._fit(self.chunk))
        return np.concatenate(out)

    def flush(self) -> NDArray[np.float64]:
        """End the segment: both passes' rest; the next sample starts a new segment (and ``r`` from zero)."""
        self._nodes = _append(self._nodes, self.first.flush())
        out = [np.empty((0, 4))]
        while self._nodes.shape[0] - self._hist >= self.chunk:
            out.append(self._fit(self.chunk))
        if self._nodes.shape[0] > self._hist:
            out.append(self._fit(self._nodes.shape[0] - self._hist))
        last = self._release(self.r)
        if last is not None:
            out.append(last)
        out.append(self.second.flush())
        self._reset()
        return np.concatenate(out)
