"""Compiled per-sample physics of :mod:`toolkit.simulate` (numba): true orientation, angular rate,
specific force and magnetic field of one sensor at given times.

The trajectory (see :mod:`toolkit.simulate`)::

    q(t) = q_yaw(t) ⊗ exp(tilt(t)) ⊗ exp(swing(t)) ⊗ q_mount          sensor -> ENU

``yaw`` and ``tilt`` (posture) move from one rest state to the next during an activity bout with a
C²-smooth step; ``swing`` is the activity envelope times sums of sinusoids on the rotation vector.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from toolkit.quaternion_kernel import qexp, qmul, rotate_to_sensor

RAMP_S = 2.0
"""Seconds over which an activity bout fades in and out."""


@njit(cache=True, inline="always")
def _smooth(x: float) -> float:
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


@njit(cache=True)
def _locate(t: float, edges: np.ndarray) -> tuple[int, float, float]:
    """From-state index, transition progress and activity envelope at time ``t``."""
    j = np.searchsorted(edges, t, side="right") - 1
    if j < 0:
        j = 0
    k = j // 2
    if j % 2 == 0:
        return k, 0.0, 0.0
    t0 = edges[j]
    t1 = edges[j + 1]
    dur = t1 - t0
    ramp = min(RAMP_S, 0.5 * dur)
    return k, _smooth((t - t0) / dur), _smooth(min(t - t0, t1 - t) / ramp)


@njit(cache=True, inline="always")
def _sines(t, freq, amp, phase, a, env):  # noqa: ANN001, ANN202 - env · Σ_c amp sin(2π f t + φ) on axis a
    if env == 0.0:
        return 0.0
    acc = 0.0
    for c in range(freq.shape[1]):
        acc += amp[a, c] * math.sin(2.0 * math.pi * freq[a, c] * t + phase[a, c])
    return env * acc


@njit(cache=True)
def _orientation(t, edges, yaw, posture, postures, freq, amp, phase, mount):  # noqa: ANN001, ANN202
    k, s, env = _locate(t, edges)
    yw = yaw[k] + (yaw[k + 1] - yaw[k]) * s
    pa = postures[posture[k]]
    pb = postures[posture[k + 1]]
    t0 = pa[0] + (pb[0] - pa[0]) * s
    t1 = pa[1] + (pb[1] - pa[1]) * s
    t2 = pa[2] + (pb[2] - pa[2]) * s
    s0 = _sines(t, freq, amp, phase, 0, env)
    s1 = _sines(t, freq, amp, phase, 1, env)
    s2 = _sines(t, freq, amp, phase, 2, env)
    q = (math.cos(0.5 * yw), 0.0, 0.0, math.sin(0.5 * yw))
    e = qexp(t0, t1, t2)
    q = qmul(q[0], q[1], q[2], q[3], e[0], e[1], e[2], e[3])
    e = qexp(s0, s1, s2)
    q = qmul(q[0], q[1], q[2], q[3], e[0], e[1], e[2], e[3])
    q = qmul(q[0], q[1], q[2], q[3], mount[0], mount[1], mount[2], mount[3])
    return q, env


@njit(cache=True, nogil=True)
def simulate_truth(t, edges, yaw, posture, postures, freq, amp, phase, acc_freq, acc_amp, acc_phase, mount,
                   field, dist_start, dist_end, dist_vec, h, gravity, out_q, out_gyr, out_acc,
                   out_mag):  # noqa: ANN001, ANN201
    """Fill ``out_q`` (n, 4), ``out_gyr`` (n, 3) rad/s (body frame, central differences with step ``h`` s),
    ``out_acc`` (n, 3) m/s² (specific force in the sensor frame) and ``out_mag`` (n, 3) (normalised field
    plus disturbance, sensor frame) for times ``t`` (s since the start); all noise-free."""
    for i in range(t.size):
        ti = t[i]
        q, env = _orientation(ti, edges, yaw, posture, postures, freq, amp, phase, mount)
        qp, _ = _orientation(ti + h, edges, yaw, posture, postures, freq, amp, phase, mount)
        qm, _ = _orientation(ti - h, edges, yaw, posture, postures, freq, amp, phase, mount)
        # Pick the same hemisphere for the difference quotient (q and -q are the same rotation).
        sp = 1.0 if q[0] * qp[0] + q[1] * qp[1] + q[2] * qp[2] + q[3] * qp[3] >= 0 else -1.0
        sm = 1.0 if q[0] * qm[0] + q[1] * qm[1] + q[2] * qm[2] + q[3] * qm[3] >= 0 else -1.0
        d0 = (sp * qp[0] - sm * qm[0]) / (2 * h)
        d1 = (sp * qp[1] - sm * qm[1]) / (2 * h)
        d2 = (sp * qp[2] - sm * qm[2]) / (2 * h)
        d3 = (sp * qp[3] - sm * qm[3]) / (2 * h)
        w = qmul(q[0], -q[1], -q[2], -q[3], d0, d1, d2, d3)
        out_q[i, 0] = q[0]
        out_q[i, 1] = q[1]
        out_q[i, 2] = q[2]
        out_q[i, 3] = q[3]
        out_gyr[i, 0] = 2 * w[1]
        out_gyr[i, 1] = 2 * w[2]
        out_gyr[i, 2] = 2 * w[3]
        f0 = _sines(ti, acc_freq, acc_amp, acc_phase, 0, env)
        f1 = _sines(ti, acc_freq, acc_amp, acc_phase, 1, env)
        f2 = _sines(ti, acc_freq, acc_amp, acc_phase, 2, env) + gravity
        v = rotate_to_sensor(q[0], q[1], q[2], q[3], f0, f1, f2)
        out_acc[i, 0] = v[0]
        out_acc[i, 1] = v[1]
        out_acc[i, 2] = v[2]
        m0, m1, m2 = field[0], field[1], field[2]
        if dist_start.size:
            j = np.searchsorted(dist_start, ti, side="right") - 1
            if j >= 0 and ti < dist_end[j]:
                b = math.sin(math.pi * (ti - dist_start[j]) / max(dist_end[j] - dist_start[j], 1e-9)) ** 2
                m0 += b * dist_vec[j, 0]
                m1 += b * dist_vec[j, 1]
                m2 += b * dist_vec[j, 2]
        v = rotate_to_sensor(q[0], q[1], q[2], q[3], m0, m1, m2)
        out_mag[i, 0] = v[0]
        out_mag[i, 1] = v[1]
        out_mag[i, 2] = v[2]
