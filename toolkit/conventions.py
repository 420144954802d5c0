"""The one place that owns gyrofree's conventions.

Everything inside gyrofree uses these conventions; converters and exporters convert at the boundary.

* **Quaternion**: unit quaternion, scalar first ``(w, x, y, z)``, mapping **sensor -> global**:
  ``v_global = q ⊗ v_sensor ⊗ q*``. Arrays have shape ``(..., 4)``, dtype float64.
* **Rotation matrix**: ``R_GS`` maps sensor -> global, ``v_global = R_GS @ v_sensor``; shape ``(..., 3, 3)``.
* **Euler angles**: Xsens/aerospace ZYX: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``, stored as
  ``(roll, pitch, yaw)`` in **degrees** at the boundary, radians inside (see :func:`euler_zyx_to_matrix`).
* **Global frame**: ENU with **y toward magnetic north**, z up.  Vendor frames (NWU, NED) are mapped
  with :func:`frame_to_enu`.
* **Units**: acceleration m/s² including gravity (+9.81 on the up axis at rest); angular rate rad/s;
  magnetic field normalised to a local magnitude of about 1 (see :func:`robust_field_scale`).
* **Time**: int64 nanoseconds since the Unix epoch (UTC).  Never before :data:`EARLIEST_NS`.
"""

from __future__ import annotations

import datetime as dt
import re

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.errors import GyrofreeError, ParameterError

GRAVITY = 9.81
"""Nominal gravity magnitude in m/s², as used by the seed paper (γ = | ‖a‖ − 9.81 |)."""

EARLIEST_NS = 946_684_800_000_000_000
"""2000-01-01T00:00:00Z in ns since the epoch: no log time may be earlier."""

LATEST_NS = (1 << 63) - 1
"""2262-04-11T23:47:16.854775807Z: the last time int64 nanoseconds can hold."""

TIME_RANGE_TEXT = "2000-01-01T00:00:00Z to 2262-04-11T23:47:16Z"
"""The accepted range of log times, as messages state it."""

NS_PER_S = 1_000_000_000

GLOBAL_FRAMES = ("ENU", "NWU", "NED")

# Rows are the source frame's axes expressed in ENU, so v_enu = M @ v_src.
_TO_ENU: dict[str, NDArray[np.float64]] = {
    "ENU": np.eye(3),
    # NWU: x = north, y = west, z = up  ->  east = -y, north = x, up = z
    "NWU": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    # NED: x = north, y = east, z = down ->  east = y, north = x, up = -z
    "NED": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}


# ---------------------------------------------------------------------------------------------------------
# quaternions
# ---------------------------------------------------------------------------------------------------------


def _row_scale(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """The largest absolute component of each row, ``v.shape[:-1]`` (1 for all-zero, NaN or infinite rows),
    taken column by column (a reduction over a last axis of 3 or 4 is ~5x slower; the same values)."""
    a = np.abs(v)
    s = a[..., 0].copy()
    for j in range(1, v.shape[-1]):
        np.maximum(s, a[..., j], out=s)  # NaN propagates, as in np.max
    with np.errstate(invalid="ignore"):
        return np.where((s > 0) & np.isfinite(s), s, 1.0)


def scaled_rows(v: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(v / s, s)`` with ``s`` (..., 1) the largest absolute component of each row (1 for all-zero rows):
    squares and cross products of the scaled rows cannot overflow (finite values up to 1.8e308 keep their
    direction), and NaN or infinite rows stay NaN/infinite."""
    v = np.asarray(v, dtype=np.float64)
    s = _row_scale(v)[..., None]
    return v / s, s


def _norms(v: NDArray[np.float64], s: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``np.linalg.norm(v / s, axis=-1)`` bit for bit (``s`` of shape ``v.shape[:-1]``, or None for 1), but
    summed column by column: a reduction over a last axis of 3 or 4 runs ~5x slower than whole-column
    operations. The squares are added in column order, as numpy's reduction adds them, so every finite or
    infinite norm has the same bits; in a row holding NaNs of both signs (or with payloads) numpy's loops
    differ in which NaN they keep, so NaN rows are handed to ``np.linalg.norm`` itself."""
    rows = v.reshape(-1, v.shape[-1])  # 2-D, so that a single row is not summed by numpy's scalar arithmetic
    scale = None if s is None else np.reshape(s, -1)
    total = np.zeros(rows.shape[0])
    for j in range(rows.shape[1]):
        u = rows[:, j] if scale is None else rows[:, j] / scale
        total = u * u if j == 0 else total + u * u
    norm = np.sqrt(total)
    nan = np.isnan(norm)
    if nan.any():
        sub = rows[nan] if scale is None else rows[nan] / scale[nan, None]
        norm[nan] = np.linalg.norm(sub, axis=-1)
    return norm.reshape(v.shape[:-1])


def row_norm(v: ArrayLike) -> NDArray[np.float64]:
    """Euclidean norm along the last axis without overflow: ``‖(1e300, 1e300, 0)‖`` is 1.414e300, not inf.
    The rows are scaled by their largest absolute component as in :func:`scaled_rows`."""
    v = np.asarray(v, dtype=np.float64)
    s = _row_scale(v)
    with np.errstate(invalid="ignore"):
        return _norms(v, s) * s


def quat_normalize(q: ArrayLike) -> NDArray[np.float64]:
    """Return ``q / ‖q‖`` along the last axis (NaN rows stay NaN; all-zero and infinite rows become NaN)."""
    q = np.asarray(q, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return q / _norms(q)[..., None]


def quat_conj(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(p: ArrayLike, q: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``p ⊗ q`` (scalar first), broadcasting over leading axes."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_rotate(q: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors: ``q ⊗ v ⊗ q*`` (sensor -> global for our quaternions)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


def quat_canonical(q: ArrayLike) -> NDArray[np.float64]:
    """Pick the hemisphere with ``w >= 0`` (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=np.float64)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix ``R_GS`` of unit quaternion(s) ``q`` (sensor -> global)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion(s) ``(w, x, y, z)`` with ``w >= 0`` of rotation matrices ``R_GS``.

    Uses Shepperd's method (the largest of the four diagonal combinations), which stays accurate for
    every rotation, and renormalises the result.
    """
    from toolkit.conventions_kernel import matrix_to_quat_rows

    r = np.asarray(r, dtype=np.float64)
    q = np.empty(r.shape[:-2] + (4,))
    matrix_to_quat_rows(r.reshape(-1, 3, 3), q.reshape(-1, 4))
    return q


def euler_zyx_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray[np.float64]:
    """``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` from angles in **radians** (Xsens/aerospace order)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw)))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty(cr.shape + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def matrix_to_euler_zyx(r: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`euler_zyx_to_matrix`: ``(..., 3)`` array of (roll, pitch, yaw) in radians."""
    r = np.asarray(r, dtype=np.float64)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_angle(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation angle of unit quaternion(s) in radians, in ``[0, π]``: ``2·acos|w|``."""
    q = quat_normalize(q)
    return 2.0 * np.arccos(np.clip(np.abs(q[..., 0]), 0.0, 1.0))


# ---------------------------------------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------------------------------------


def frame_matrix_to_enu(frame: str) -> NDArray[np.float64]:
    """Matrix ``M`` with ``v_enu = M @ v_frame`` for a global frame named ENU, NWU or NED."""
    try:
        return _TO_ENU[frame.upper()].copy()
    except KeyError:
        raise ValueError(f"unknown global frame {frame!r}; expected one of {', '.join(GLOBAL_FRAMES)}") from None


def frame_to_enu(q: ArrayLike, frame: str) -> NDArray[np.float64]:
    """Re-express sensor -> ``frame`` orientations as sensor -> ENU (y = magnetic north)."""
    q_frame = matrix_to_quat(frame_matrix_to_enu(frame))
    return quat_mul(q_frame, np.asarray(q, dtype=np.float64))


def detect_heading_frame(q_sensor_to_global: ArrayLike, mag: ArrayLike) -> tuple[str, float]:
    """Detect which horizontal axis of an export's global frame points to magnetic north.

    Rotates the magnetometer samples into the export's global frame with its own orientations and looks
    at the mean horizontal direction of the field.

    Returns ``(frame, heading_deg)``: ``"ENU"`` when the field points along +y, ``"NWU"`` along +x,
    ``"NED"`` is not distinguished here (z up is assumed by both of the Xsens conventions we meet), and the
    angle in degrees of the horizontal field from the axis named (a quality figure: small is good).
    """
    q = np.asarray(q_sensor_to_global, dtype=np.float64)
    m = np.asarray(mag, dtype=np.float64)
    ok = np.all(np.isfinite(q), axis=-1) & np.all(np.isfinite(m), axis=-1)
    if not np.any(ok):
        raise ValueError("no sample with both an orientation and a magnetic field to detect the heading from")
    mg = quat_rotate(q[ok], m[ok])
    with np.errstate(over="ignore", invalid="ignore"):
        hn = np.linalg.norm(mg[:, :2], axis=1, keepdims=True)
        good = (hn[:, 0] > 0) & np.isfinite(hn[:, 0])
    if not np.any(good):
        raise ValueError("the magnetic field has no horizontal direction to detect the heading from")
    h = np.mean(mg[good, :2] / hn[good], axis=0)
    az = np.degrees(np.arctan2(h[0], h[1]))  # angle of the field from +y, positive toward +x
    if abs(az) <= 45.0:
        return "ENU", float(abs(az))
    if 45.0 < az <= 135.0:
        return "NWU", float(abs(az - 90.0))
    # Neither +y nor +x: report the nearest and let the caller decide.
    return ("ENU", float(abs(az))) if abs(az) < 90 else ("NWU", float(abs(az - 90.0)))


# ---------------------------------------------------------------------------------------------------------
# units and time
# ---------------------------------------------------------------------------------------------------------


def robust_field_scale(mag: ArrayLike) -> float:
    """Robust magnitude of a magnetometer recording (median of ‖m‖ over finite samples).

    Dividing by it normalises the field to a local magnitude of about 1 (µT data; Xsens a.u. are ≈ 1).
    """
    m = np.asarray(mag, dtype=np.float64)
    n = np.linalg.norm(m, axis=-1)
    n = n[np.isfinite(n) & (n > 0)]
    if n.size == 0:
        raise ValueError("magnetometer has no finite, non-zero sample to scale by")
    return float(np.median(n))


def seconds_to_ns(t_s: ArrayLike) -> NDArray[np.int64]:
    """Seconds (float) -> int64 ns, rounded to the nearest ns."""
    return np.rint(np.asarray(t_s, dtype=np.float64) * NS_PER_S).astype(np.int64)


def ns_to_seconds(t_ns: ArrayLike, t0_ns: int = 0) -> NDArray[np.float64]:
    """int64 ns -> float seconds relative to ``t0_ns`` (subtracting first keeps ns precision)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(np.float64) / NS_PER_S


def check_log_time(t_ns: int, what: str = "time", parameter: str | None = None) -> int:
    """Refuse log times outside :data:`EARLIEST_NS` .. :data:`LATEST_NS` (a missing start time must not end up
    as 1970, and a time past 2262 does not fit int64 ns).

    The error is a :class:`~toolkit.errors.ParameterError` of ``parameter`` when the time came from one
    (``start_ns``), else a :class:`~toolkit.errors.GyrofreeError` about ``what`` (``"x.csv: start time"``).
    """
    t = int(t_ns)
    if EARLIEST_NS <= t <= LATEST_NS:
        return t
    problem = "is before 2000-01-01" if t < EARLIEST_NS else "is after 2262-04-11, past what int64 ns hold"
    if parameter is not None:
        raise ParameterError(parameter, f"{problem}; accepted are {TIME_RANGE_TEXT}", t)
    hint = ": give an absolute start time" if t < EARLIEST_NS else ""
    raise GyrofreeError(f"{what} {t} ns {problem}{hint}; accepted are {TIME_RANGE_TEXT}")


def parse_time(text: str | int | dt.datetime | None, parameter: str = "start_ns", in_range: bool = True
               ) -> int | None:
    """ISO 8601 (``2024-01-31T08:00:00Z``, ``2024-01-31 08:00:00.5+01:00``; a naive time is UTC), an aware or
    naive :class:`datetime.datetime`, or ns since the epoch (int or digits) -> int ns since the epoch (UTC);
    None or ``""`` -> None.  Exact to the nanosecond (no float on the way).  Text that is none of these and
    times outside :data:`TIME_RANGE_TEXT` raise :class:`~toolkit.errors.ParameterError` of ``parameter``
    (``in_range=False``: the time is returned unchecked, for a caller that says itself what is wrong with it)."""
    def done(t: int) -> int:
        return check_log_time(t, parameter=parameter) if in_range else t

    if text is None or (isinstance(text, str) and text == ""):
        return None
    if isinstance(text, bool):
        raise ParameterError(parameter, "expected ISO 8601 or ns since the epoch", text)
    if isinstance(text, (int, np.integer)):
        return done(int(text))
    if isinstance(text, dt.datetime):
        d, frac_ns = text.replace(microsecond=0), text.microsecond * 1000
    else:
        s = str(text).strip()
        if s.lstrip("-").isdigit():
            return done(int(s))
        d, frac_ns = _parse_iso(s, text, parameter)
    if d.tzinfo is None:
        d = d.replace(tzinfo=dt.UTC)
    return done(datetime_ns(d) + frac_ns)


def datetime_ns(d: dt.datetime) -> int:
    """An aware :class:`datetime.datetime` -> ns since the epoch (exact to the µs; no float rounding)."""
    delta = d - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (delta.days * 86400 + delta.seconds) * NS_PER_S + delta.microseconds * 1000


_ISO_FRACTION = re.compile(r"^(?P<head>[^.,]*[T ]\d{2}:\d{2}:\d{2})[.,](?P<frac>\d+)(?P<tail>.*)$")


def _parse_iso(s: str, original: object, parameter: str) -> tuple[dt.datetime, int]:
    """``(datetime without sub-seconds, sub-second ns)``: Python's parser stops at microseconds."""
    frac_ns = 0
    m = _ISO_FRACTION.match(s)
    if m:
        digits = m["frac"]
        if len(digits) > 9:
            raise ParameterError(parameter, "expected at most 9 digits of seconds' fraction (ns)", original)
        frac_ns = int(digits.ljust(9, "0"))
        s = m["head"] + m["tail"]
    try:
        d = dt.datetime.fromisoformat(s.replace("Z", "+00:00").replace("z", "+00:00"))
    except (ValueError, OverflowError):
        raise ParameterError(parameter, "expected ISO 8601 such as 2024-01-31T08:00:00Z, or ns since the epoch",
                             original) from None
    return d.replace(microsecond=0), frac_ns


def increasing_mask(t_ns: ArrayLike, last_ns: int | None = None,
                    keep: NDArray[np.bool_] | None = None) -> NDArray[np.bool_]:
    """Rows to keep so that time increases strictly, continuing after ``last_ns`` (the previous block's end).

    A row at or before the latest kept time (a repeated or late sample) is dropped, never reordered.
    ``keep`` pre-selects rows (False rows are dropped and do not advance the time).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    prev = np.iinfo(np.int64).min if last_ns is None else int(last_ns)
    if keep is None:  # a dropped row is below the running maximum anyway: the maximum of all rows before
        return t > np.maximum.accumulate(np.concatenate([[prev], t[:-1]]))
    before = np.maximum.accumulate(np.concatenate([[prev], np.where(keep, t, prev)]))[:-1]
    return keep & (t > before)


class CounterUnwrapper:
    """Unwrap a ``bits``-bit sample counter chunk by chunk, telling wraps from reboots and late packets.

    For a step ``d`` from one row's counter to the next:

    * ``d > 0`` is a step forward (``d - 1`` packets dropped when ``d > 1``), unless it is within
      ``late_window`` of a whole turn (a late packet from just before a wrap): then it is a step back;
    * ``d == 0`` repeats the previous packet;
    * ``-late_window <= d < 0`` is a late (swapped) packet;
    * a larger step back is a **wrap** when the way forward across the maximum, ``d mod 2**bits``, is at most
      ``max_forward`` (default half the range), else a **reboot** (the counter restarted; the time in between
      is unknown, so the next row continues ``reboot_step`` later).

    Each call returns the unwrapped counter ``u``, the rows to ``keep`` (those above every earlier row: late
    and repeated packets are dropped, never reordered) and each row's ``step`` from the last kept row
    (1 for the very first row).  Counts of wraps, reboots, late and repeated packets accumulate.
    """

    def __init__(self, bits: int, late_window: int, reboot_step: int = 1, max_forward: int | None = None):
        self.bits = bits
        self.late_window = late_window
        self.max_forward = (1 << (bits - 1)) if max_forward is None else int(max_forward)
        """Longest way forward across the maximum still taken for a wrap (default half the range)."""
        self.reboot_step = int(reboot_step)
        """Counter steps the row after a reboot is placed after the row before it (one sample period in counts
        for a time counter keeps the axis regular; 1 for a packet counter)."""
        self.last_raw: int | None = None
        self.last: int | None = None
        """Unwrapped value of the previous row."""
        self.top: int | None = None
        """Largest unwrapped value kept so far."""
        self.reboots = self.late = self.repeats = 0
        self.chunk_reboots = np.zeros(0, np.int64)
        """Row indices (in the last chunk) where a reboot was taken."""
        self.chunk_late = np.zeros(0, np.int64)
        """Row indices (in the last chunk) of late packets."""
        self.before_first_row: int | None = None
        """Raw counter of the row before the last chunk's first row."""

    @property
    def wraps(self) -> int:
        """How often the kept counter passed its maximum (a late packet across a wrap does not count twice)."""
        return 0 if self.top is None else int(self.top >> self.bits)

    def __call__(self, raw: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        c = np.asarray(raw, dtype=np.int64)
        if c.size == 0:
            z = np.zeros(0, np.int64)
            return z, np.zeros(0, bool), z
        m = np.int64(1) << self.bits
        first_call = self.last_raw is None
        self.before_first_row = self.last_raw
        d = np.diff(c) if first_call else np.diff(c, prepend=self.last_raw)
        back = d < 0
        late = (back & (d >= -self.late_window)) | (d >= m - self.late_window)
        across = np.mod(d, m)
        wrap = back & ~late & (across <= self.max_forward)
        reboot = back & ~late & ~wrap
        step = d.copy()
        step[d >= m - self.late_window] -= m
        step[wrap] = across[wrap]
        step[reboot] = self.reboot_step
        start = int(c[0]) if first_call else int(self.last)  # type: ignore[arg-type]
        u = start + np.cumsum(step)
        if first_call:
            u = np.concatenate([[start], u])
        low = np.iinfo(np.int64).min if self.top is None else self.top
        before = np.maximum.accumulate(np.concatenate([[low], u[:-1]]))
        keep = u > before
        stepped = u - before
        if first_call:
            keep[0] = True
            stepped[0] = 1
        shift = 1 if first_call else 0
        self.chunk_reboots = np.flatnonzero(reboot) + shift
        self.chunk_late = np.flatnonzero(late) + shift
        self.reboots += int(np.count_nonzero(reboot))
        self.late += int(np.count_nonzero(late))
        self.repeats += int(np.count_nonzero(d == 0))
        self.last_raw, self.last = int(c[-1]), int(u[-1])
        self.top = int(max(before[-1], u[-1]))
        return u.astype(np.int64), keep, stepped.astype(np.int64)
