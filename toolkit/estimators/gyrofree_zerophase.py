"""``zerophase``: gyrofree v1, an offline accelerometer + magnetometer estimator (no gyroscope).

It was ``gyrofree`` until the motion-model smoother (:mod:`toolkit.estimators.gyrofree`) replaced it; kept
because it is a cheap, exactly zero-phase smoother of the two vectors.

The seed's trailing average delays the estimate by half its window, and during motion that lag costs more
than the averaging saves.  An archive is offline, so the smoothing can look ahead:

1. **Trust** — each sample gets a weight per vector (1 trusted, 0 rejected):

   * acc: finite and ``| ‖a‖ − g | ≤ acc_tol`` (m/s², default 2 g, i.e. readings above 3 g): an impact is
     not a gravity direction.  Tighter tolerances were worse on every recording we have (the centripetal
     accelerations of a rotating sensor average out over the kernel; rejecting them leaves one-sided
     windows), so only hard impacts are rejected;
   * mag: finite, ``| ‖m‖ − field | ≤ mag_tol`` (normalised field units) and the dip angle
     ``asin(a·m / (‖a‖‖m‖))`` within ``dip_tol_deg`` of the local dip: a magnet or iron nearby changes the
     field's size or its angle to gravity.  The local field is ``field`` / ``dip_deg`` when given, otherwise
     learned from the first ``dip_init_s`` seconds: ``field`` = median ‖m‖ of the samples whose acc norm is
     within tolerance (Xsens a.u. sit near 0.95, not exactly 1), ``dip`` = median dip of those whose mag
     norm is too (the estimator holds those samples back until it knows them).

2. **Zero-phase smoothing** — each vector is smoothed *in the sensor frame* by normalised convolution
   with a centred Gaussian kernel of standard deviation ``sigma_acc_s`` / ``sigma_mag_s`` (truncated at
   ±4σ): ``s[i] = Σ_j k[j−i]·w[j]·x[j] / Σ_j k[j−i]·w[j]``.  The kernel is symmetric, so there is no lag;
   rejected samples simply drop out of the average and their neighbours fill in.  Missing (NaN) rows are
   rejected samples.

3. **Hold** — where the trusted share of the kernel ``Σ k·w`` is below ``min_weight`` (a disturbance
   longer than the kernel), the vector holds the last trusted smoothed direction.  Before the first
   trusted sample there is no estimate (NaN).

4. **Frame** — the right-handed east/north/up frame of the smoothed vectors
   (:func:`toolkit.estimators.triad.acc_mag_matrix`, the seed's corrected frame), as a quaternion
   sensor -> ENU (y = magnetic north).

Kernels count samples, not time: the recording's nominal rate ``fs`` converts σ to samples.  A time gap
longer than ``max_gap_s`` (0.5 s; from ``t_ns``) ends a segment: nothing is smoothed or held across it, as
if the recording ended and restarted there; shorter gaps (dropped packets) are smoothed over as if the
samples were adjacent.

**Streaming**: the estimator keeps the last ``2H`` samples (``H`` = the kernel half-width) and returns a
sample once ``H`` later samples have arrived; :meth:`GyroFree.finish` flushes the last ``H``.  Each output
is the same dot product of the kernel with the same ``2H + 1`` samples whatever the block boundaries, so a
recording streamed block by block gives the all-at-once result (to the last bits of the convolution's
summation order), with memory bounded by ``2H`` samples (plus the ``dip_init_s`` hold-back at the start).

Tuned on BROAD trials 02 and 07 and the Xsens trial MT_012005D6_031 (see ``docs/accuracy.md``).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.conventions import GRAVITY, matrix_to_quat
from toolkit.estimators.base import span_samples
from toolkit.estimators.gap_segments import SegmentedEstimator
from toolkit.estimators.registry import register
from toolkit.estimators.triad import acc_mag_matrix


def gaussian_kernel(sigma_samples: float, half_width: int) -> NDArray[np.float64]:
    """Centred Gaussian kernel of ``2·half_width + 1`` taps (σ in samples), summing to 1.

    ``sigma_samples = 0`` gives the identity kernel (no smoothing).
    """
    t = np.arange(-half_width, half_width + 1, dtype=np.float64)
    if sigma_samples <= 0:
        return (t == 0).astype(np.float64)
    k = np.exp(-0.5 * (t / sigma_samples) ** 2)
    k[np.abs(t) > math.ceil(4.0 * sigma_samples)] = 0.0
    return k / k.sum()


def dip_angle_deg(acc: ArrayLike, mag: ArrayLike) -> NDArray[np.float64]:
    """Angle (degrees) of the field above the plane normal to ``acc``: ``asin(a·m / (‖a‖‖m‖))``.

    With ``acc`` along up, this is minus the magnetic inclination (about −69° in Berlin); NaN where a row is
    missing or zero.
    """
    a = np.asarray(acc, dtype=np.float64)
    m = np.asarray(mag, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.sum(a * m, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(m, axis=-1))
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def _smooth(x: NDArray[np.float64], w: NDArray[np.float64], k: NDArray[np.float64]) -> tuple[
        NDArray[np.float64], NDArray[np.float64]]:
    """Normalised 'valid' convolution of rows ``x`` (n, 3) weighted by ``w`` (n,) with kernel ``k`` (2H+1).

    Returns the smoothed rows (n − 2H, 3) and the kernel weight ``Σ k·w`` (n − 2H,) of each.
    """
    xw = np.where(w[:, None] > 0, x, 0.0) * w[:, None]
    # np.convolve flips the kernel; ours is symmetric, so this is the centred weighted sum.
    den = np.convolve(w, k, mode="valid")
    num = np.stack([np.convolve(xw[:, j], k, mode="valid") for j in range(3)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = num / den[:, None]
    return s, den


class GyroFreeSmoother:
    """The streaming core: trust weights -> zero-phase weighted smoothing -> hold -> frame.

    Parameters are those of :class:`GyroFree` with σ already in samples; ``dip_deg`` must be known.
    """

    def __init__(self, sigma_acc: float, sigma_mag: float, acc_tol: float, mag_tol: float, dip_tol_deg: float,
                 dip_deg: float, min_weight: float, g: float, field: float):
        self.h = int(max(math.ceil(4.0 * sigma_acc), math.ceil(4.0 * sigma_mag), 0))
        self.k_acc = gaussian_kernel(sigma_acc, self.h)
        self.k_mag = gaussian_kernel(sigma_mag, self.h)
        self.acc_tol, self.mag_tol, self.dip_tol = float(acc_tol), float(mag_tol), float(dip_tol_deg)
        self.dip0 = float(dip_deg)
        self.min_weight, self.g, self.field = float(min_weight), float(g), float(field)
        # History: H rows of zero weight stand for "before the recording".
        self._acc = np.zeros((self.h, 3))
        self._mag = np.zeros((self.h, 3))
        self._wa = np.zeros(self.h)
        self._wm = np.zeros(self.h)
        self._last_a = np.full(3, np.nan)
        self._last_m = np.full(3, np.nan)

    def weights(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> tuple[
            NDArray[np.float64], NDArray[np.float64]]:
        """Trust weights (n,) of acc and mag rows (1.0 trusted, 0.0 rejected or missing)."""
        with np.errstate(invalid="ignore"):
            na = np.linalg.norm(acc, axis=1)
            nm = np.linalg.norm(mag, axis=1)
            ok_a = np.isfinite(na) & (np.abs(na - self.g) <= self.acc_tol)
            ok_m = np.isfinite(nm) & (np.abs(nm - self.field) <= self.mag_tol)
            dip = dip_angle_deg(acc, mag)
            # No usable acc on this sample: the dip cannot be checked, the norm test alone decides.
            ok_m &= ~np.isfinite(dip) | (np.abs(dip - self.dip0) <= self.dip_tol)
        return ok_a.astype(np.float64), ok_m.astype(np.float64)

    def push(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]:
        """Append rows; return quaternions (k, 4) of the oldest rows that now have H rows after them."""
        wa, wm = self.weights(acc, mag)
        self._acc = np.concatenate([self._acc, np.nan_to_num(acc, nan=0.0)])
        self._mag = np.concatenate([self._mag, np.nan_to_num(mag, nan=0.0)])
        self._wa = np.concatenate([self._wa, wa])
        self._wm = np.concatenate([self._wm, wm])
        return self._emit()

    def flush(self) -> NDArray[np.float64]:
        """Return the rows still held back, as at the end of a segment (zero-weight rows after it), and
        start a new segment: fresh zero-weight history and no held direction."""
        z3, z1 = np.zeros((self.h, 3)), np.zeros(self.h)
        self._acc, self._mag = np.concatenate([self._acc, z3]), np.concatenate([self._mag, z3])
        self._wa, self._wm = np.concatenate([self._wa, z1]), np.concatenate([self._wm, z1])
        q = self._emit()
        self._acc, self._mag = z3.copy(), z3.copy()
        self._wa, self._wm = z1.copy(), z1.copy()
        self._last_a = np.full(3, np.nan)
        self._last_m = np.full(3, np.nan)
        return q

    def _emit(self) -> NDArray[np.float64]:
        n = self._wa.shape[0]
        if n <= 2 * self.h:
            return np.empty((0, 4))
        sa, da = _smooth(self._acc, self._wa, self.k_acc)
        sm, dm = _smooth(self._mag, self._wm, self.k_mag)
        sa, self._last_a = _hold(sa, da >= self.min_weight, self._last_a)
        sm, self._last_m = _hold(sm, dm >= self.min_weight, self._last_m)
        keep = slice(n - 2 * self.h, n)
        self._acc, self._mag = self._acc[keep].copy(), self._mag[keep].copy()
        self._wa, self._wm = self._wa[keep].copy(), self._wm[keep].copy()
        return matrix_to_quat(acc_mag_matrix(sa, sm)).reshape(-1, 4)


def _hold(s: NDArray[np.float64], ok: NDArray[np.bool_], last: NDArray[np.float64]) -> tuple[
        NDArray[np.float64], NDArray[np.float64]]:
    """Replace rows where ``ok`` is false by the last ok row (``last`` before the block); return new last."""
    idx = np.where(ok, np.arange(ok.size), -1)
    np.maximum.accumulate(idx, out=idx)
    out = np.where((idx >= 0)[:, None], s[np.maximum(idx, 0)], last[None, :])
    new_last = out[-1].copy() if out.shape[0] else last
    return out, new_last


@register
class ZeroPhase(SegmentedEstimator):
    """Offline acc + mag estimator: trust weights, zero-phase Gaussian smoothing, hold, acc/mag frame."""

    name: ClassVar[str] = "zerophase"
    description: ClassVar[str] = ("offline, gyro-free: rejects disturbed acc/mag samples, zero-phase Gaussian "
                                  "smoothing of both vectors, holds the last trusted direction, acc/mag frame")
    defaults: ClassVar[dict[str, Any]] = {
        "sigma_acc_s": 0.08,
        "sigma_mag_s": 0.06,
        "acc_tol": 2.0 * GRAVITY,
        "mag_tol": 0.1,
        "dip_tol_deg": 20.0,
        "dip_deg": float("nan"),
        "dip_init_s": 10.0,
        "min_weight": 0.05,
        "max_gap_s": 0.5,
        "g": GRAVITY,
        "field": float("nan"),
    }

    def __init__(self, fs: float, **params: Any):
        super().__init__(fs, **params)
        self.check_parameters(positive=("max_gap_s",), non_negative=(
            "sigma_acc_s", "sigma_mag_s", "acc_tol", "mag_tol", "dip_tol_deg", "dip_init_s", "min_weight"))
        p = self.params
        for key in ("sigma_acc_s", "sigma_mag_s", "dip_init_s"):  # the history and the held-back samples
            span_samples(self.name, key, float(p[key]), self.fs)
        self.begin(float(p["max_gap_s"]), float(p["dip_init_s"]), float(p["field"]), float(p["dip_deg"]))

    def make_smoother(self, field: float, dip0: float) -> GyroFreeSmoother:
        """The smoother once the local field is known (a test that cannot be made rejects nothing)."""
        p = self.params
        return GyroFreeSmoother(
            float(p["sigma_acc_s"]) * self.fs, float(p["sigma_mag_s"]) * self.fs, float(p["acc_tol"]),
            float(p["mag_tol"]) if math.isfinite(field) else math.inf,
            float(p["dip_tol_deg"]) if math.isfinite(dip0) else math.inf,
            dip0 if math.isfinite(dip0) else 0.0, float(p["min_weight"]), float(p["g"]),
            field if math.isfinite(field) else 1.0)

    def learn_field(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> tuple[float, float]:
        """Local field magnitude and dip (degrees) learned from the first samples.

        Magnitude: ``field`` when given, else the median ‖m‖ of the samples whose acc norm is within
        tolerance.  Dip: ``dip_deg`` when given, else the median dip of the samples whose acc and mag norms
        are both within tolerance.  NaN when no sample qualifies.
        """
        p = self.params
        with np.errstate(invalid="ignore"):
            nm = np.linalg.norm(mag, axis=1)
            ok_a = np.abs(np.linalg.norm(acc, axis=1) - float(p["g"])) <= float(p["acc_tol"])
        field = float(p["field"])
        if not math.isfinite(field):
            sel = nm[ok_a & np.isfinite(nm) & (nm > 0)]
            field = float(np.median(sel)) if sel.size else float("nan")
        dip0 = float(p["dip_deg"])
        if not math.isfinite(dip0) and math.isfinite(field):
            with np.errstate(invalid="ignore"):
                ok = ok_a & (np.abs(nm - field) <= float(p["mag_tol"]))
            dip = dip_angle_deg(acc[ok], mag[ok])
            dip = dip[np.isfinite(dip)]
            dip0 = float(np.median(dip)) if dip.size else float("nan")
        return field, dip0


estimate_array = ZeroPhase.estimate_array
"""All-at-once convenience: ``estimate_array(acc, mag, fs, t_ns=None, **params)`` -> quaternions (n, 4)."""
