"""``gyrofree``: our offline accelerometer + magnetometer estimator — a motion-model smoother (no gyroscope).

The orientation is a state that *moves*: orientation ``q`` (sensor -> ENU, y = magnetic north) and angular
rate ``ω`` (sensor frame), with ``ω`` a random walk (white angular acceleration) that decays towards rest.
A multiplicative (error-state) extended Kalman filter runs forward over the recording and a
Rauch–Tung–Striebel pass runs backward over it (:mod:`toolkit.estimators.gyrofree_kernel` has the
equations), so each estimate uses the samples before *and after* it:

* **Rotation vs. translation.**  The process noise is anisotropic: across the measured field direction
  ``m̂`` (rotations the magnetometer sees) it is ``qw``; about ``m̂`` (rotations only the accelerometer can
  see) it is ``qw_par`` ≪ ``qw``.  When the field vector is still in the sensor frame, the model therefore
  holds the orientation, and a changing acc is explained as linear acceleration and averaged over seconds
  instead of being followed.
* **Robust weights.**  Acc's variance is ``sigma_acc² + k_lin · L`` with ``L`` a running average
  (``tau_lin_s``) of the linear-acceleration power seen along gravity, ``((‖a‖ − g)/g)²``, plus ``lin_dip``
  times the part across it in the acc–field plane: the raw acc's squared dip deviation against the field
  (radians ≈ g) beyond the field's own against the predicted vertical, counted only where ``‖m‖`` is within
  ``mag_norm_tol`` (a field off against both verticals is a disturbance, not acceleration).  A level, not a
  per-sample rejection (rejecting samples by their own norm biases the average of a zero-mean
  acceleration).  Mag's variance grows with the distance of ``‖m‖`` from the local field
  (``mag_norm_tol``) and of its dip — measured against the *filter's* vertical, not the raw acc — from the
  local dip (``mag_dip_tol_deg``).  Both
  can also be inflated when their innovation exceeds ``acc_gate`` / ``mag_gate`` predicted standard
  deviations (0: off).
* **Bridging.**  Across a disturbed stretch the smoother interpolates with both ends known (the backward
  pass carries the later end back), instead of freezing a sensor-frame vector.

**Rates.**  The filter runs on *nodes*: the mean of each ``dec = max(1, floor(fs / node_rate_hz))``
consecutive samples (95 Hz for BROAD's 285.7 Hz, every sample at ≤ 100 Hz); the output for each sample is its
node's smoothed state propagated by the smoothed rate to the sample's time.

**Lever arm (optional, off by default).**  With ``lever_window_s`` > 0 a first pass at ``lever_node_rate_hz``
fits, per chunk, the offset ``r`` of the sensor from the point it turns about, and the estimate runs on acc
minus the rigid-body term ``α × r + ω × (ω × r)`` (:mod:`toolkit.estimators.gyrofree_lever`).

**Streaming, bounded memory, block-size independent.**  The forward filter is a recursion over nodes and
is carried across blocks.  The backward pass runs over fixed windows of ``window_s`` of nodes, each
starting from the filtered state ``lag_s`` after the window's end (a fixed-lag approximation of the
full smoother, exact at a segment's end).  Windows are counted in nodes from the segment's start, so the
result does not depend on how the recording is cut into blocks; memory holds ``window_s + lag_s`` of
nodes.  A time gap longer than ``max_gap_s`` ends a segment (flushed as a recording end; a new filter
starts after it).  The local field's magnitude and dip are learned from the first ``init_s`` of the
recording (samples with ``| ‖a‖ − g | < 1 m/s²``) unless ``field`` / ``dip_deg`` are given; those first
samples are held back until then.

Parameters were chosen by leave-one-group-out cross-validation over the BROAD groups
(``docs/accuracy.md``).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from toolkit.conventions import GRAVITY
from toolkit.estimators import gyrofree_kernel as kern
from toolkit.estimators.base import MAX_SPAN_SAMPLES, span_samples
from toolkit.estimators.gap_segments import SegmentedEstimator
from toolkit.estimators.gyrofree_lever import LeverArmSmoother
from toolkit.estimators.gyrofree_zerophase import dip_angle_deg
from toolkit.estimators.registry import register

MIN_GATE = 1e-6
"""The smallest positive ``acc_gate`` / ``mag_gate`` (innovation thresholds in standard deviations): the
kernel divides by the gate squared, which a smaller one rounds to 0."""


def local_field(acc: NDArray[np.float64], mag: NDArray[np.float64], g: float = GRAVITY,
                still_tol: float = 1.0, norm_tol: float = 0.05) -> tuple[float, float]:
    """Local field magnitude (median ‖m‖) and dip (degrees, median ``asin(â·m̂)``, ≈ −69° in Berlin) from
    the samples whose acc norm is within ``still_tol`` m/s² of ``g`` (and, for the dip, whose field norm is
    within ``norm_tol`` of the magnitude).  NaN when no sample qualifies."""
    with np.errstate(invalid="ignore"):
        na = np.linalg.norm(acc, axis=1)
        nm = np.linalg.norm(mag, axis=1)
        still = np.isfinite(na) & np.isfinite(nm) & (nm > 0) & (np.abs(na - g) < still_tol)
    if not still.any():
        return float("nan"), float("nan")
    field = float(np.median(nm[still]))
    sel = still & (np.abs(nm - field) <= norm_tol)
    dip = dip_angle_deg(acc[sel], mag[sel])
    dip = dip[np.isfinite(dip)]
    return field, (float(np.median(dip)) if dip.size else float("nan"))


class GyroFreeSmoother:
    """The streaming core for one segment after another: nodes -> forward filter -> windowed RTS -> samples.

    ``prm`` is the kernel's parameter vector (:mod:`toolkit.estimators.gyrofree_kernel`), ``dec`` samples per
    node, ``window`` / ``lag`` in nodes, ``dt_sample`` in seconds.  With ``nodes`` it returns the smoothed
    *nodes* instead of samples: rows ``[q (4), ω (3, rad/s, sensor frame), samples in the node]``.
    """

    def __init__(self, prm: NDArray[np.float64], dec: int, window: int, lag: int, dt_sample: float,
                 nodes: bool = False):
        self.prm, self.dec, self.window, self.lag, self.dt_sample = prm, int(dec), int(window), int(lag), dt_sample
        self.nodes = nodes
        self._width = 8 if nodes else 4
        cap = self.window + self.lag + 1
        self._q = np.empty((cap, 4))
        self._w = np.empty((cap, 3))
        self._p = np.empty((cap, 6, 6))
        self._pp = np.empty((cap, 6, 6))
        self._first = np.zeros(cap, dtype=np.bool_)
        self._n = 0  # nodes in the buffer
        self._raw_a = np.empty((0, 3))
        self._raw_m = np.empty((0, 3))
        self._reset_filter()

    def _reset_filter(self) -> None:
        self._st = np.zeros(9)
        self._st[8] = -1.0  # no linear-acceleration level yet
        self._pcov = np.zeros((6, 6))

    def _forward(self, na: NDArray[np.float64], nm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Filter nodes, emitting every window that is complete; returns the emitted samples' quaternions."""
        out = []
        i = 0
        while i < na.shape[0]:
            cap = self.window + self.lag
            take = min(na.shape[0] - i, cap - self._n)
            s = slice(self._n, self._n + take)
            kern.forward(na[i:i + take], nm[i:i + take], self.prm, self._st, self._pcov, self._q[s], self._w[s],
                         self._p[s], self._pp[s])
            self._n += take
            i += take
            if self._n == cap:
                out.append(self._emit(self.window))
        return np.concatenate(out) if out else np.empty((0, self._width))

    def _emit(self, k: int, last_dec: int | None = None) -> NDArray[np.float64]:
        """Smooth the buffered nodes backwards from the last one; return samples of the first ``k`` nodes."""
        n = self._n
        qs, ws = np.empty((n, 4)), np.empty((n, 3))
        kern.backward(self._q[:n], self._w[:n], self._p[:n], self._pp[:n], self.prm, self._first[:n], qs, ws)
        full = k if last_dec is None else k - 1
        if self.nodes:
            out = np.empty((k, 8))
            out[:, :4], out[:, 4:7], out[:, 7] = qs[:k], ws[:k], self.dec
            if last_dec is not None:
                out[k - 1, 7] = last_dec
        else:
            out = np.empty((full * self.dec + (0 if last_dec is None else last_dec), 4))
            kern.expand(qs[:full], ws[:full], self.dec, self.dt_sample, out[:full * self.dec])
            if last_dec is not None:
                kern.expand(qs[full:k], ws[full:k], last_dec, self.dt_sample, out[full * self.dec:])
        rest = slice(k, n)
        m = n - k
        self._q[:m], self._w[:m] = self._q[rest], self._w[rest]
        self._p[:m], self._pp[:m] = self._p[rest], self._pp[rest]
        self._n = m
        return out

    def push(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]:
        """Append samples; return the quaternions (k, 4) of the oldest samples that are now final."""
        a = np.concatenate([self._raw_a, acc]) if self._raw_a.shape[0] else acc
        m = np.concatenate([self._raw_m, mag]) if self._raw_m.shape[0] else mag
        nn = a.shape[0] // self.dec
        used = nn * self.dec
        self._raw_a, self._raw_m = a[used:].copy(), m[used:].copy()
        if nn == 0:
            return np.empty((0, self._width))
        na, nm = np.empty((nn, 3)), np.empty((nn, 3))
        kern.average_nodes(np.ascontiguousarray(a[:used]), np.ascontiguousarray(m[:used]), self.dec, na, nm)
        return self._forward(na, nm)

    def flush(self) -> NDArray[np.float64]:
        """End the segment: smooth and return everything held back; the next sample starts a new filter."""
        r = self._raw_a.shape[0]
        if r:
            # the last, partial node (the buffer has room: it is emptied whenever it is full)
            na, nm = np.empty((1, 3)), np.empty((1, 3))
            kern.average_nodes(self._raw_a, self._raw_m, r, na, nm)
            s = slice(self._n, self._n + 1)
            kern.forward(na, nm, self.prm, self._st, self._pcov, self._q[s], self._w[s], self._p[s], self._pp[s])
            self._n += 1
        out = self._emit(self._n, last_dec=r if r else None) if self._n else np.empty((0, self._width))
        self._raw_a, self._raw_m = np.empty((0, 3)), np.empty((0, 3))
        self._reset_filter()
        return out


@register
class GyroFree(SegmentedEstimator):
    """Offline acc + mag estimator: motion-model EKF forward, RTS backward, robust acc/mag weights."""

    name: ClassVar[str] = "gyrofree"
    defaults: ClassVar[dict[str, Any]] = {
        "node_rate_hz": 100.0,
        "qw": 577.35,
        "qw_par": 0.0173205,
        "tau_w_s": 1.0,
        "sigma_acc": 0.0288675,
        "k_lin": 1.0,
        "tau_lin_s": 2.0,
        "acc_gate": 4.0,
        "sigma_mag": 0.02,
        "mag_norm_tol": 0.259808,
        "mag_dip_tol_deg": 5.0,
        "mag_gate": 4.0,
        "mag_cut": 3.0,
        "lin_dip": 0.333333,
        "window_s": 30.0,
        "lag_s": 10.0,
        "init_s": 10.0,
        "max_gap_s": 0.5,
        "lever_window_s": 0.0,
        "lever_rate_s": 0.2,
        "lever_node_rate_hz": 25.0,
        "lever_ridge": 1.0,
        "g": GRAVITY,
        "field": float("nan"),
        "dip_deg": float("nan"),
    }
    description: ClassVar[str] = ("offline, gyro-free: orientation + angular-rate EKF forward, RTS backward, "
                                  "robust acc/mag weights (linear acceleration, magnetic disturbance)")

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        self.check_parameters(
            positive=("node_rate_hz", "tau_w_s", "sigma_acc", "sigma_mag", "mag_norm_tol", "mag_dip_tol_deg",
                      "tau_lin_s", "window_s", "max_gap_s"),
            non_negative=("qw", "qw_par", "k_lin", "acc_gate", "mag_gate", "mag_cut", "lin_dip", "lag_s", "init_s",
                          "lever_window_s", "lever_rate_s", "lever_ridge"))
        if float(self.params["lever_window_s"]) > 0 and not float(self.params["lever_node_rate_hz"]) > 0:
            raise ValueError(f"{self.name}: lever_node_rate_hz must be > 0, not {self.params['lever_node_rate_hz']!r}")
        p = self.params
        if not float(p["g"]) > 0:
            raise ValueError(f"{self.name}: g must be > 0 m/s^2, not {p['g']!r}")
        for key in ("acc_gate", "mag_gate"):  # the kernel divides by the gate squared
            if 0.0 < float(p[key]) < MIN_GATE:
                raise ValueError(f"{self.name}: {key} must be 0 (no gate) or at least {MIN_GATE:g}, not {p[key]!r}")
        self.dec = self._decimation(float(p["node_rate_hz"]))
        self._check_spans()
        self.begin(float(p["max_gap_s"]), float(p["init_s"]), float(p["field"]), float(p["dip_deg"]))

    def _decimation(self, node_rate_hz: float, key: str = "node_rate_hz") -> int:
        if not self.fs / node_rate_hz <= MAX_SPAN_SAMPLES:
            raise ValueError(f"{self.name}: {key} = {node_rate_hz:g} Hz puts {self.fs / node_rate_hz:.3g} samples "
                             f"in a node; expected at most {MAX_SPAN_SAMPLES:,} (>= {self.fs / MAX_SPAN_SAMPLES:g} Hz)")
        return max(1, int(math.floor(self.fs / node_rate_hz + 1e-9)))

    def _check_spans(self) -> None:
        """Refuse (ValueError) time parameters whose buffers would exceed ``MAX_SPAN_SAMPLES`` nodes."""
        p = self.params
        node_hz = self.fs / self.dec
        span_samples(self.name, "window_s + lag_s", float(p["window_s"]) + float(p["lag_s"]), node_hz)
        span_samples(self.name, "init_s", float(p["init_s"]), self.fs)
        if float(p["lever_window_s"]) > 0:
            lever_hz = self.fs / self._decimation(float(p["lever_node_rate_hz"]), "lever_node_rate_hz")
            span_samples(self.name, "window_s + lag_s", float(p["window_s"]) + float(p["lag_s"]), lever_hz)
            for key in ("lever_window_s", "lever_rate_s"):
                span_samples(self.name, key, float(p[key]), lever_hz)

    def kernel_parameters(self, field: float, dip_deg: float, dec: int | None = None) -> NDArray[np.float64]:
        """The kernel's parameter vector for a local field of magnitude ``field`` and dip ``dip_deg``, nodes
        of ``dec`` samples (default: the estimator's)."""
        p = self.params
        prm = np.zeros(kern.N_PRM)
        dt = (self.dec if dec is None else dec) / self.fs
        prm[kern.P_DT] = dt
        prm[kern.P_QW] = float(p["qw"])
        prm[kern.P_QWPAR] = float(p["qw_par"])
        prm[kern.P_PHI] = math.exp(-dt / float(p["tau_w_s"]))
        prm[kern.P_SA2] = float(p["sigma_acc"]) * float(p["sigma_acc"])  # not ** 2: 1e308 gives inf, not OverflowError
        prm[kern.P_TAUA] = math.inf
        prm[kern.P_CA] = float(p["acc_gate"])
        prm[kern.P_KA] = float(p["k_lin"])
        prm[kern.P_EMA] = 1.0 - math.exp(-dt / float(p["tau_lin_s"]))
        prm[kern.P_SM2] = float(p["sigma_mag"]) * float(p["sigma_mag"])
        prm[kern.P_TAUM] = float(p["mag_norm_tol"]) if math.isfinite(field) else math.inf
        prm[kern.P_TAUD] = math.radians(float(p["mag_dip_tol_deg"])) if math.isfinite(dip_deg) else math.inf
        prm[kern.P_CM] = float(p["mag_gate"])
        prm[kern.P_MCUT] = float(p["mag_cut"])
        prm[kern.P_KDIP] = float(p["lin_dip"])
        prm[kern.P_G] = float(p["g"])
        prm[kern.P_FIELD] = field if math.isfinite(field) else 1.0
        prm[kern.P_DIP] = math.radians(dip_deg) if math.isfinite(dip_deg) else 0.0
        prm[kern.P_P0TH] = 0.1
        prm[kern.P_P0W] = 1.0
        return prm

    def _smoother(self, field: float, dip_deg: float, dec: int, nodes: bool = False) -> GyroFreeSmoother:
        p = self.params
        dt_node = dec / self.fs
        window = max(1, int(round(float(p["window_s"]) / dt_node)))
        lag = int(round(float(p["lag_s"]) / dt_node))
        return GyroFreeSmoother(self.kernel_parameters(field, dip_deg, dec), dec, window, lag, 1.0 / self.fs,
                                nodes)

    def make_smoother(self, field: float, dip_deg: float) -> GyroFreeSmoother | LeverArmSmoother:
        p = self.params
        second = self._smoother(field, dip_deg, self.dec)
        if not float(p["lever_window_s"]) > 0:
            return second
        dec1 = self._decimation(float(p["lever_node_rate_hz"]))
        first = self._smoother(field, dip_deg, dec1, nodes=True)
        dt1 = dec1 / self.fs
        chunk = max(1, int(round(float(p["lever_window_s"]) / dt1)))
        half = max(1, int(round(0.5 * float(p["lever_rate_s"]) / dt1)))
        return LeverArmSmoother(first, second, chunk, half, dec1, dt1, float(p["g"]), float(p["lever_ridge"]))

    def learn_field(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> tuple[float, float]:
        """:func:`local_field` of the first samples, where ``field`` / ``dip_deg`` are not given."""
        field, dip = local_field(acc, mag, float(self.params["g"]))
        given_field, given_dip = float(self.params["field"]), float(self.params["dip_deg"])
        return (given_field if math.isfinite(given_field) else field,
                given_dip if math.isfinite(given_dip) else dip)


estimate_array = GyroFree.estimate_array
"""All-at-once convenience: ``estimate_array(acc, mag, fs, t_ns=None, **params)`` -> quaternions (n, 4)."""
