"""Compiled recursions of ``gyrofree``: a multiplicative (error-state) EKF on SO(3) × R³ and its RTS pass.

State of node k: orientation ``q`` (w, x, y, z) sensor -> ENU (``R = R_GS``) and angular rate ``ω`` (rad/s,
sensor frame).  Error state ``δx = [δθ, δω]`` with the *right* (sensor-frame) perturbation
``R = R̂ · Exp(δθ)``.  Model, nodes ``dt`` apart::

    R_{k+1} = R_k · Exp(ω_k dt)           ω_{k+1} = φ ω_k + w_k,    φ = exp(−dt / tau_w)

``w`` is white angular acceleration with spectral density ``S = qw·(I − m̂m̂ᵀ) + qw_par·m̂m̂ᵀ`` (rad²/s³),
``m̂`` the node's measured field direction (the predicted ``R̂ᵀ m_G`` where it has none or is
implausible): rotations about the field are the ones only the accelerometer
can see, and they get a much smaller density.  Linearised, ``δx_{k+1} = F δx_k``,
``F = [[Exp(−ω dt), dt·I], [0, φ·I]]``, ``Q = [[dt³/3, dt²/2], [dt²/2, dt]] ⊗ S``.

Measurements are vectors in the sensor frame, ``z = Rᵀ v + noise``: acc in units of g, ``z = a / g`` with
``v = e_up`` (not normalised: a zero-mean linear acceleration averages out of the vector but not out of its
direction), and the field direction ``z = m / ‖m‖`` with ``v = m_G = (0, cos dip, sin dip)``.  With
``ẑ = R̂ᵀ v``, ``z ≈ ẑ + [ẑ]× δθ``, so ``H = [[ẑ]×, 0]``.
The three components are applied as sequential scalar updates of one linearisation.

Robust weights (measurement variances, per node):

* acc: ``r_a = σ_a² · (1 + (‖a‖ − g)² / tau_a²) + k_lin · L`` with ``L`` an exponential average of
  ``((‖a‖ − g)/g)²`` (the linear-acceleration power; ``tau_a = ∞`` switches the per-sample term off), then inflated
  by ``(d / (c_a · s))⁴`` when the innovation ``d = ‖z − ẑ‖`` exceeds ``c_a`` times its predicted
  standard deviation ``s`` (redescending: far outliers lose their influence);
* mag: ``r_m = σ_m² · (1 + D)²`` with ``D = (‖m‖ − f)² / tau_m² + min(dip_f − dip0, dip_a − dip0)² /
  tau_dip²``, the dip measured against the filter's own vertical (``dip_f = asin(û · m̂)``) and against the
  raw acc (``dip_a``), the smaller deviation counting (a disturbance changes the dip against any vertical,
  fast motion only the raw acc's); a sample with ``D > mag_cut²`` is rejected outright; then the same
  innovation inflation with ``c_m``.

The backward (Rauch–Tung–Striebel) pass on the group: with ``x̂⁻_{k+1} = (q_k ⊗ Exp(ω_k dt), φ ω_k)``,
``e_{k+1} = [Log(q̂⁻_{k+1}⁻¹ ⊗ q^s_{k+1}), ω^s_{k+1} − φ ω_k]``, ``δ_k = P_k Fᵀ (P⁻_{k+1})⁻¹ e_{k+1}`` and
``q^s_k = q_k ⊗ Exp(δθ_k)``, ``ω^s_k = ω_k + δω_k``.  Only the smoothed means are needed, so the gain is
never formed: one 6×6 Cholesky solve per node.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from toolkit.quaternion_kernel import qexp, qlog, qmul, rotate_to_sensor

# Layout of the per-node parameter vector ``prm`` (float64).
(P_DT, P_QW, P_PHI, P_SA2, P_TAUA, P_CA, P_SM2, P_TAUM, P_TAUD, P_CM, P_G, P_FIELD, P_DIP, P_P0TH, P_P0W,
 P_QWPAR, P_KA, P_EMA, P_MCUT, P_KDIP) = range(20)
N_PRM = 20
AXIS_TRUST = 4.0
"""Squared tolerance units within which the measured field direction sets the axis of the process noise."""


@numba.njit(cache=True, nogil=True, inline="always")
def _dip_angle(mx, my, mz, nm, v0, v1, v2, nv):  # pragma: no cover - compiled
    """``asin(m̂ · v̂)`` (radians) of the field ``m`` (norm ``nm``) against a vertical ``v`` (norm ``nv``)."""
    return math.asin(min(1.0, max(-1.0, (mx * v0 + my * v1 + mz * v2) / (nm * nv))))


@numba.njit(cache=True, nogil=True, inline="always")
def _field_deviation(nm, dip_f, dip_r, have_a, dip, taud, field, taum):  # pragma: no cover - compiled
    """Squared deviation of a field sample from the local field, in tolerance units: norm term plus the
    *smaller* of the dip terms against the filter's vertical (``dip_f``, radians) and against the raw acc
    (``dip_r``).  A magnetic disturbance changes the dip against any vertical; fast motion only the raw
    acc's."""
    dn = (nm - field) / taum
    dd = (dip_f - dip) / taud
    dd2 = dd * dd
    if have_a:
        dr = (dip_r - dip) / taud
        dd2 = min(dd2, dr * dr)
    return dn * dn + dd2


@numba.njit(cache=True, nogil=True)
def _update_vector(x, p, zh, z, r, c, hrow, ph, h):  # pragma: no cover - compiled
    """Measurement update of the error state ``x`` (6,) and ``p`` (6, 6) with a unit-vector measurement.

    ``zh`` predicted (3,), ``z`` measured (3,), ``r`` its variance, ``c`` the innovation threshold
    (inflate ``r`` beyond it; ``c <= 0``: never).  ``hrow``, ``ph`` (6,) and ``h`` (3, 3) scratch.  Returns
    the ``r`` used.
    """
    # H = [[ẑ]×, 0]; rows of the skew matrix of ẑ
    h[0, 0], h[0, 1], h[0, 2] = 0.0, -zh[2], zh[1]
    h[1, 0], h[1, 1], h[1, 2] = zh[2], 0.0, -zh[0]
    h[2, 0], h[2, 1], h[2, 2] = -zh[1], zh[0], 0.0
    if c > 0.0:
        d2 = 0.0
        hph = 0.0
        for i in range(3):
            e = z[i] - zh[i]
            for a in range(3):
                e -= h[i, a] * x[a]
            d2 += e * e
            for a in range(3):
                for b in range(3):
                    hph += h[i, a] * p[a, b] * h[i, b]
        s2 = hph / 2.0 + r  # the skew rows span a plane: two effective components
        if d2 > 2.0 * c * c * s2:
            f = d2 / (2.0 * c * c * s2)
            r = r * f * f  # redescending: an innovation far beyond c·s has less and less influence
    for i in range(3):
        for a in range(6):
            hrow[a] = 0.0
        hrow[0], hrow[1], hrow[2] = h[i, 0], h[i, 1], h[i, 2]
        y = z[i] - zh[i]
        for a in range(3):
            y -= hrow[a] * x[a]
        s = r
        for a in range(6):
            acc = 0.0
            for b in range(3):
                acc += p[a, b] * hrow[b]
            ph[a] = acc
        for a in range(3):
            s += hrow[a] * ph[a]
        if s <= 0.0:
            continue
        inv = 1.0 / s
        for a in range(6):
            x[a] += ph[a] * inv * y
        for a in range(6):
            ka = ph[a] * inv
            for b in range(6):
                p[a, b] -= ka * ph[b]
    return r


@numba.njit(cache=True, nogil=True)
def forward(acc, mag, prm, st, p, q_out, w_out, p_out, pp_out):  # pragma: no cover - compiled
    """Forward filter over nodes: ``acc``, ``mag`` (n, 3) node measurements (NaN row: none).

    State carried in place: ``st`` (9,) = [q (4), ω (3), started, linear-acceleration power], ``p``
    (6, 6).  Writes, per node, the filtered ``q_out`` (n, 4), ``w_out`` (n, 3), ``p_out`` (n, 6, 6) and
    the predicted covariance
    ``pp_out`` (n, 6, 6) of that node (from the previous one; unused for the first node of a segment).
    """
    n = acc.shape[0]
    dt, qw, phi = prm[P_DT], prm[P_QW], prm[P_PHI]
    g, field = prm[P_G], prm[P_FIELD]
    dip = prm[P_DIP]
    mg0, mg1, mg2 = 0.0, math.cos(dip), math.sin(dip)
    x = np.zeros(6)
    hrow = np.zeros(6)
    ph = np.zeros(6)
    fp = np.zeros((6, 6))
    zh = np.zeros(3)
    z = np.zeros(3)
    c11, c12, c22 = dt ** 3 / 3.0, dt * dt / 2.0, dt
    qpar, ka, ema = prm[P_QWPAR], prm[P_KA], prm[P_EMA]
    sq = np.zeros((3, 3))
    amat = np.zeros((3, 3))
    hs = np.zeros((3, 3))
    for k in range(n):
        ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
        mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
        have_a = math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)
        have_m = math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz)
        na = math.sqrt(ax * ax + ay * ay + az * az) if have_a else 0.0
        nm = math.sqrt(mx * mx + my * my + mz * mz) if have_m else 0.0
        have_a = have_a and na > 0.0
        have_m = have_m and nm > 0.0
        # the field's dip against the raw acc and (once predicted) against the filter's vertical, radians
        dip_r = _dip_angle(mx, my, mz, nm, ax, ay, az, na) if have_a and have_m else 0.0
        dip_p = np.nan
        if st[7] == 0.0:
            # start: the TRIAD frame of the first node with both vectors (ω = 0)
            ok = have_a and have_m
            if ok:
                ux, uy, uz = ax / na, ay / na, az / na
                ex, ey, ez = my * uz - mz * uy, mz * ux - mx * uz, mx * uy - my * ux
                ne = math.sqrt(ex * ex + ey * ey + ez * ez)
                ok = not ne <= 1e-12 * nm  # no horizontal field: no heading
            if not ok:
                for a in range(4):
                    q_out[k, a] = np.nan
                for a in range(3):
                    w_out[k, a] = np.nan
                continue
            ex, ey, ez = ex / ne, ey / ne, ez / ne
            nx, ny, nz = uy * ez - uz * ey, uz * ex - ux * ez, ux * ey - uy * ex
            # R_GS rows east, north, up -> quaternion (Shepperd)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = ex, ey, ez, nx, ny, nz, ux, uy, uz
            tr = r00 + r11 + r22
            if tr >= r00 and tr >= r11 and tr >= r22:
                s = 2.0 * math.sqrt(1.0 + tr)
                q0, q1, q2, q3 = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
            elif r00 >= r11 and r00 >= r22:
                s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
                q0, q1, q2, q3 = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
            elif r11 >= r22:
                s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
                q0, q1, q2, q3 = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
            else:
                s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
                q0, q1, q2, q3 = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
            st[0], st[1], st[2], st[3] = q0, q1, q2, q3
            st[4], st[5], st[6] = 0.0, 0.0, 0.0
            st[7] = 1.0
            for a in range(6):
                for b in range(6):
                    p[a, b] = 0.0
            for a in range(3):
                p[a, a] = prm[P_P0TH]
                p[a + 3, a + 3] = prm[P_P0W]
            for a in range(6):
                for b in range(6):
                    pp_out[k, a, b] = p[a, b]
        else:
            # predict: q ← q ⊗ Exp(ω dt), ω ← φ ω, P ← F P Fᵀ + Q
            wx, wy, wz = st[4], st[5], st[6]
            e0, e1, e2, e3 = qexp(wx * dt, wy * dt, wz * dt)
            q0, q1, q2, q3 = qmul(st[0], st[1], st[2], st[3], e0, e1, e2, e3)
            st[0], st[1], st[2], st[3] = q0, q1, q2, q3
            st[4], st[5], st[6] = phi * wx, phi * wy, phi * wz
            # A = Exp(−ω dt) as a matrix: R(e)ᵀ
            a00 = 1.0 - 2.0 * (e2 * e2 + e3 * e3)
            a01 = 2.0 * (e1 * e2 + e0 * e3)
            a02 = 2.0 * (e1 * e3 - e0 * e2)
            a10 = 2.0 * (e1 * e2 - e0 * e3)
            a11 = 1.0 - 2.0 * (e1 * e1 + e3 * e3)
            a12 = 2.0 * (e2 * e3 + e0 * e1)
            a20 = 2.0 * (e1 * e3 + e0 * e2)
            a21 = 2.0 * (e2 * e3 - e0 * e1)
            a22 = 1.0 - 2.0 * (e1 * e1 + e2 * e2)
            amat[0, 0], amat[0, 1], amat[0, 2] = a00, a01, a02
            amat[1, 0], amat[1, 1], amat[1, 2] = a10, a11, a12
            amat[2, 0], amat[2, 1], amat[2, 2] = a20, a21, a22
            # fp = F P
            for b in range(6):
                for i in range(3):
                    fp[i, b] = (amat[i, 0] * p[0, b] + amat[i, 1] * p[1, b] + amat[i, 2] * p[2, b]
                                + dt * p[i + 3, b])
                    fp[i + 3, b] = phi * p[i + 3, b]
            # P = fp Fᵀ
            for a in range(6):
                for i in range(3):
                    p[a, i] = amat[i, 0] * fp[a, 0] + amat[i, 1] * fp[a, 1] + amat[i, 2] * fp[a, 2] + dt * fp[a, i + 3]
                    p[a, i + 3] = phi * fp[a, i + 3]
            # Q: spectral density qw across the measured field direction m̂ (rotations the magnetometer
            # sees) and qw_par about it (rotations only the accelerometer sees); the predicted direction
            # R̂ᵀ m_G where the field is implausible (norm and dip deviation beyond AXIS_TRUST in squared
            # tolerance units: a disturbance must not turn the axes) or missing
            u0, u1, u2 = rotate_to_sensor(q0, q1, q2, q3, mg0, mg1, mg2)
            if have_m:
                v0, v1, v2 = rotate_to_sensor(q0, q1, q2, q3, 0.0, 0.0, 1.0)
                dip_p = _dip_angle(mx, my, mz, nm, v0, v1, v2, 1.0)
                dev = _field_deviation(nm, dip_p, dip_r, have_a, dip, prm[P_TAUD], field, prm[P_TAUM])
                if dev < AXIS_TRUST:
                    u0, u1, u2 = mx / nm, my / nm, mz / nm
            hs[0, 0], hs[0, 1], hs[0, 2] = u0, u1, u2
            for i in range(3):
                for j in range(3):
                    sq[i, j] = (qpar - qw) * hs[0, i] * hs[0, j]
                sq[i, i] += qw
            for i in range(3):
                for j in range(3):
                    p[i, j] += c11 * sq[i, j]
                    p[i, j + 3] += c12 * sq[i, j]
                    p[i + 3, j] += c12 * sq[i, j]
                    p[i + 3, j + 3] += c22 * sq[i, j]
            for a in range(6):
                for b in range(6):
                    pp_out[k, a, b] = p[a, b]
        for a in range(6):
            x[a] = 0.0
        q0, q1, q2, q3 = st[0], st[1], st[2], st[3]
        u0, u1, u2 = rotate_to_sensor(q0, q1, q2, q3, 0.0, 0.0, 1.0)
        if have_a:
            zh[0], zh[1], zh[2] = u0, u1, u2
            # acc in units of g, not normalised: a zero-mean linear acceleration averages out of the vector,
            # but not out of its direction (normalising weighs the two half-periods differently)
            z[0], z[1], z[2] = ax / g, ay / g, az / g
            da = (na - g) / prm[P_TAUA]
            # linear-acceleration power: exponential average of (‖a‖ − g)² / g² (a level, not a per-sample
            # weight: weighting samples by their own norm would bias the average of a zero-mean acceleration)
            dg = (na - g) / g
            lin = dg * dg
            if have_m and prm[P_KDIP] > 0.0 and abs(nm - field) < prm[P_TAUM]:
                # the component in the acc–field plane, across acc, which the norm all but misses: the raw
                # acc's dip deviation (radians ≈ g) beyond the field's own against the predicted vertical —
                # a field that is off against both verticals is a disturbance, not linear acceleration
                if not math.isfinite(dip_p):  # the first node of a segment: no prediction
                    dip_p = _dip_angle(mx, my, mz, nm, u0, u1, u2, 1.0)
                dr = dip_r - dip
                df = dip_p - dip
                lin += prm[P_KDIP] * max(0.0, dr * dr - df * df)
            st[8] = lin if st[8] < 0.0 else st[8] + ema * (lin - st[8])
            _update_vector(x, p, zh, z, prm[P_SA2] * (1.0 + da * da) + ka * st[8], prm[P_CA], hrow, ph, hs)
        if have_m:
            v0, v1, v2 = rotate_to_sensor(q0, q1, q2, q3, mg0, mg1, mg2)
            # the vertical after the acc update (first order: û ≈ u + u × δθ... via [u]× δθ)
            uu0 = u0 + (u1 * x[2] - u2 * x[1])
            uu1 = u1 + (u2 * x[0] - u0 * x[2])
            uu2 = u2 + (u0 * x[1] - u1 * x[0])
            # predicted mag including the acc correction: ẑ + [ẑ]× δθ is what the update itself uses
            zh[0], zh[1], zh[2] = v0, v1, v2
            z[0], z[1], z[2] = mx / nm, my / nm, mz / nm
            nu = math.sqrt(uu0 * uu0 + uu1 * uu1 + uu2 * uu2)
            dip_u = _dip_angle(mx, my, mz, nm, uu0 / nu, uu1 / nu, uu2 / nu, 1.0)
            dev = _field_deviation(nm, dip_u, dip_r, have_a, dip, prm[P_TAUD], field, prm[P_TAUM])
            cut = prm[P_MCUT]
            if cut <= 0.0 or dev < cut * cut:  # beyond ``cut`` tolerances the sample is no field at all
                fm = 1.0 + dev
                _update_vector(x, p, zh, z, prm[P_SM2] * fm * fm, prm[P_CM], hrow, ph, hs)
        # inject the error state: q ← q ⊗ Exp(δθ), ω ← ω + δω
        e0, e1, e2, e3 = qexp(x[0], x[1], x[2])
        q0, q1, q2, q3 = qmul(st[0], st[1], st[2], st[3], e0, e1, e2, e3)
        nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        st[0], st[1], st[2], st[3] = q0 / nq, q1 / nq, q2 / nq, q3 / nq
        st[4] += x[3]
        st[5] += x[4]
        st[6] += x[5]
        for a in range(4):
            q_out[k, a] = st[a]
        for a in range(3):
            w_out[k, a] = st[4 + a]
        for a in range(6):
            for b in range(6):
                p_out[k, a, b] = p[a, b]


@numba.njit(cache=True, nogil=True)
def backward(q_f, w_f, p_f, pp, prm, first, q_s, w_s):  # pragma: no cover - compiled
    """RTS pass over nodes ``0 … n−1`` of one window, from the last (smoothed = filtered) backwards.

    ``first`` (n,) bool: node starts a segment (no link to the node before it).  Writes ``q_s`` (n, 4) and
    ``w_s`` (n, 3); NaN nodes (no estimate yet) stay NaN.
    """
    n = q_f.shape[0]
    dt, phi = prm[P_DT], prm[P_PHI]
    c = np.zeros((6, 6))
    y = np.zeros(6)
    e = np.zeros(6)
    fty = np.zeros(6)
    if n == 0:
        return
    for a in range(4):
        q_s[n - 1, a] = q_f[n - 1, a]
    for a in range(3):
        w_s[n - 1, a] = w_f[n - 1, a]
    for k in range(n - 2, -1, -1):
        for a in range(4):
            q_s[k, a] = q_f[k, a]
        for a in range(3):
            w_s[k, a] = w_f[k, a]
        if first[k + 1] or not math.isfinite(q_f[k, 0]) or not math.isfinite(q_s[k + 1, 0]):
            continue
        wx, wy, wz = w_f[k, 0], w_f[k, 1], w_f[k, 2]
        e0, e1, e2, e3 = qexp(wx * dt, wy * dt, wz * dt)
        p0, p1, p2, p3 = qmul(q_f[k, 0], q_f[k, 1], q_f[k, 2], q_f[k, 3], e0, e1, e2, e3)
        # Log(q̂⁻⁻¹ ⊗ q^s)
        d0, d1, d2, d3 = qmul(p0, -p1, -p2, -p3, q_s[k + 1, 0], q_s[k + 1, 1], q_s[k + 1, 2], q_s[k + 1, 3])
        e[0], e[1], e[2] = qlog(d0, d1, d2, d3)
        e[3] = w_s[k + 1, 0] - phi * wx
        e[4] = w_s[k + 1, 1] - phi * wy
        e[5] = w_s[k + 1, 2] - phi * wz
        # Cholesky of the predicted covariance of node k+1, then y = P⁻⁻¹ e
        ok = True
        for i in range(6):
            for j in range(i + 1):
                s = pp[k + 1, i, j]
                for m in range(j):
                    s -= c[i, m] * c[j, m]
                if i == j:
                    if s <= 0.0:
                        ok = False
                        break
                    c[i, i] = math.sqrt(s)
                else:
                    c[i, j] = s / c[j, j]
            if not ok:
                break
        if not ok:
            continue
        for i in range(6):
            s = e[i]
            for m in range(i):
                s -= c[i, m] * y[m]
            y[i] = s / c[i, i]
        for i in range(5, -1, -1):
            s = y[i]
            for m in range(i + 1, 6):
                s -= c[m, i] * y[m]
            y[i] = s / c[i, i]
        # Fᵀ y with F = [[A, dt I], [0, φ I]], A = Exp(−ω dt) = R(e)ᵀ, so Aᵀ = R(e)
        r0, r1, r2 = rotate_to_sensor(e0, -e1, -e2, -e3, y[0], y[1], y[2])  # R(e)ᵀᵀ y = R(e) y
        fty[0], fty[1], fty[2] = r0, r1, r2
        fty[3] = dt * y[0] + phi * y[3]
        fty[4] = dt * y[1] + phi * y[4]
        fty[5] = dt * y[2] + phi * y[5]
        # δ = P_k Fᵀ y
        dth0 = dth1 = dth2 = 0.0
        for b in range(6):
            dth0 += p_f[k, 0, b] * fty[b]
            dth1 += p_f[k, 1, b] * fty[b]
            dth2 += p_f[k, 2, b] * fty[b]
        for a in range(3):
            s = 0.0
            for b in range(6):
                s += p_f[k, 3 + a, b] * fty[b]
            w_s[k, a] = w_f[k, a] + s
        g0, g1, g2, g3 = qexp(dth0, dth1, dth2)
        q0, q1, q2, q3 = qmul(q_f[k, 0], q_f[k, 1], q_f[k, 2], q_f[k, 3], g0, g1, g2, g3)
        nq = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q_s[k, 0], q_s[k, 1], q_s[k, 2], q_s[k, 3] = q0 / nq, q1 / nq, q2 / nq, q3 / nq


@numba.njit(cache=True, nogil=True)
def average_nodes(acc, mag, dec, out_a, out_m):  # pragma: no cover - compiled
    """Mean of the finite rows of each group of ``dec`` consecutive rows (NaN row if none)."""
    n = acc.shape[0] // dec
    for k in range(n):
        for src, dst in ((acc, out_a), (mag, out_m)):
            s0 = s1 = s2 = 0.0
            c = 0
            for j in range(k * dec, (k + 1) * dec):
                v0, v1, v2 = src[j, 0], src[j, 1], src[j, 2]
                if math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2):
                    s0 += v0
                    s1 += v1
                    s2 += v2
                    c += 1
            if c > 0:
                dst[k, 0], dst[k, 1], dst[k, 2] = s0 / c, s1 / c, s2 / c
            else:
                dst[k, 0] = dst[k, 1] = dst[k, 2] = np.nan


@numba.njit(cache=True, nogil=True)
def expand(q_s, w_s, dec, dt_sample, out):  # pragma: no cover - compiled
    """Full-rate quaternions: sample j of node k is ``q_k ⊗ Exp(ω_k (j − c) dt_sample)``, c the node's
    centre ``(dec − 1) / 2``.  ``out`` (n·dec, 4)."""
    n = q_s.shape[0]
    half = 0.5 * (dec - 1)
    for k in range(n):
        for j in range(dec):
            tau = (j - half) * dt_sample
            e0, e1, e2, e3 = qexp(w_s[k, 0] * tau, w_s[k, 1] * tau, w_s[k, 2] * tau)
            q0, q1, q2, q3 = qmul(q_s[k, 0], q_s[k, 1], q_s[k, 2], q_s[k, 3], e0, e1, e2, e3)
            if q0 < 0.0:
                q0, q1, q2, q3 = -q0, -q1, -q2, -q3
            i = k * dec + j
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = q0, q1, q2, q3
