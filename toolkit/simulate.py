"""A physically consistent simulated long recording (``gyrofree simulate``).

The subject alternates rest periods and activity bouts.  Between rests the whole body turns (a new heading)
and may change posture (standing, sitting, lying); during bouts every segment swings with a sum of
low-frequency sinusoids (gait band and slower components) on its rotation vector, and the body accelerates
(linear acceleration, also sums of sinusoids).  Everything is an analytic function of time, so any sample
can be computed on its own: the recording is generated in windows of samples, deterministic given the seed,
and independent of the window and block sizes.

Per sample, with the true orientation ``q`` (sensor -> ENU, ``R = R_GS``):

* ``acc = Rᵀ (a_lin + g·ẑ) + noise`` in m/s² (``g`` = :data:`toolkit.conventions.GRAVITY`), so at rest
  ``‖acc‖ ≈ g`` and ``R·acc ≈ +g·ẑ``;
* ``mag = Rᵀ (m₀ + d(t)) + noise``, ``m₀ = (0, cos dip, −sin dip)`` (y = magnetic north, field pointing
  down in the northern hemisphere, magnitude 1), ``d(t)`` a magnetic disturbance near a ferrous object
  (``--disturbance``, logged on the event track ``disturbance`` of its sensor);
* ``gyr = 2·vec(q* ⊗ q̇) + noise`` in rad/s (the body-frame angular rate, ``q̇`` by central differences
  of the analytic trajectory with a step of 10 µs);
* ``orientation/reference`` is the noise-free ``q``.

Noise comes from a counter-based generator (Philox) keyed by the seed and the sensor and addressed by the
sample index, so sample ``i`` gets the same noise whatever window it is computed in.  ``--gaps`` drops
single packets (probability :attr:`SimConfig.drop_probability`) and adds longer outages; both are absent
time (no sample), never NaN.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from toolkit import __version__, limits
from toolkit.conventions import GRAVITY, LATEST_NS, NS_PER_S, TIME_RANGE_TEXT, check_log_time
from toolkit.errors import ParameterError, UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, Recording, RecordingInfo, SensorInfo
from toolkit.simulate_kernel import RAMP_S, simulate_truth

DEFAULT_START_NS = 1_704_067_200 * NS_PER_S
"""2024-01-01T00:00:00Z: the fixed default start, so that a simulation is reproducible."""

PLACEMENTS = (
    "pelvis", "torso", "femur_r", "tibia_r", "foot_r", "femur_l", "tibia_l", "foot_l",
    "humerus_r", "radius_r", "hand_r", "humerus_l", "radius_l", "hand_l", "head", "sternum", "upperarm_r",
)
"""Body segments given to sensors in order (``--sensors 5``: pelvis, torso, femur_r, tibia_r, foot_r)."""

# Swing amplitude (rad) of each segment's rotation vector during activity, and of its linear acceleration
# (m/s²).  Distal segments move more.
_SWING = {"pelvis": 0.12, "torso": 0.10, "head": 0.10, "sternum": 0.10, "femur": 0.45, "tibia": 0.6,
          "foot": 0.7, "humerus": 0.35, "upperarm": 0.35, "radius": 0.45, "hand": 0.55}
_LIN_ACC = {"pelvis": 1.5, "torso": 1.2, "head": 1.2, "sternum": 1.2, "femur": 2.0, "tibia": 3.0,
            "foot": 4.0, "humerus": 1.8, "upperarm": 1.8, "radius": 2.5, "hand": 3.0}

# Postures as a rotation vector (rad) per segment; segments not listed stay upright.
_POSTURES: tuple[dict[str, tuple[float, float, float]], ...] = (
    {},  # standing
    {"femur": (math.pi / 2, 0.0, 0.0), "foot": (0.0, 0.0, 0.0)},  # sitting: thighs horizontal
    {"*": (math.pi / 2, 0.0, 0.0)},  # lying on the back
)
_POSTURE_P = (0.5, 0.35, 0.15)

_N_COMPONENTS = 5  # sinusoids per axis
_DIFF_STEP_S = 1e-5
_U_PER_SAMPLE = 12  # uniforms drawn per sample: 10 for 9 normals (Box-Muller pairs), 1 for drops, 1 spare


@dataclass(frozen=True)
class SimConfig:
    """What to simulate.  Durations in seconds, rates in Hz, the field's dip in degrees."""

    sensors: int = 5
    duration_s: float = 3600.0
    rate_hz: float = 50.0
    seed: int = 0
    gaps: bool = False
    disturbance: bool = False
    subject: str = "sim"
    start_ns: int = DEFAULT_START_NS
    dip_deg: float = 65.0
    block_s: float = 0.0
    """Length of the blocks yielded in seconds, 0 = one block per window (does not change any value; the
    archive writer cuts blocks into messages of about a second)."""
    window_samples: int = 8192
    """Samples computed per step (memory/speed only; does not change any value)."""
    workers: int = 1
    """Threads computing sensors in parallel (the compiled kernel releases the GIL; no value changes)."""
    acc_noise: float = 0.02
    gyr_noise: float = 0.005
    mag_noise: float = 0.005
    drop_probability: float = 0.002
    outage_every_s: float = 2 * 3600.0
    disturbance_every_s: float = 45 * 60.0
    rest_mean_s: float = 8 * 60.0
    bout_mean_s: float = 3 * 60.0

    @property
    def n_samples(self) -> int:
        """Sample slots of the recording (before gaps are cut out)."""
        return int(math.floor(self.duration_s * self.rate_hz + 1e-9))


def parse_duration(text: str) -> float:
    """``24h``, ``90m``, ``1d12h``, ``30s``, ``1.5h`` or a bare number of seconds -> seconds."""
    s = text.strip().lower()
    try:
        return float(s)
    except ValueError:
        pass
    parts = re.findall(r"(\d+(?:\.\d+)?)\s*(w|d|h|min|m|s)", s)
    if not parts or re.sub(r"(\d+(?:\.\d+)?)\s*(w|d|h|min|m|s)", "", s).strip():
        raise UserError(f"duration {text!r}: expected e.g. 24h, 90m, 1d12h, 30s or a number of seconds")
    scale = {"w": 7 * 86400, "d": 86400, "h": 3600, "min": 60, "m": 60, "s": 1}
    return sum(float(v) * scale[u] for v, u in parts)


def placement_names(n: int) -> list[str]:
    """Placement (and sensor) names for ``n`` sensors; beyond the list, names get a numeric suffix."""
    out = []
    for i in range(n):
        base = PLACEMENTS[i % len(PLACEMENTS)]
        out.append(base if i < len(PLACEMENTS) else f"{base}_{i // len(PLACEMENTS) + 1}")
    return out


def _segment_kind(placement: str) -> str:
    base = placement.split("_")[0]
    return base if base in _SWING else "torso"


def _smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)  # C2-smooth: continuous angular acceleration


def _rotvec_to_quat(r: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.linalg.norm(r, axis=-1)
    q = np.empty(r.shape[:-1] + (4,))
    q[..., 0] = np.cos(0.5 * a)
    q[..., 1:] = r * (0.5 * np.sinc(a / (2 * np.pi)))[..., None]
    return q


def _random_intervals(rng: np.random.Generator, duration_s: float, every_s: float, dur_lo: float,
                      dur_hi: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Non-overlapping intervals (start, end) in s: exponential spacing, log-uniform durations."""
    n = max(4, int(2 * duration_s / every_s) + 8)
    starts, ends = [], []
    t = 0.0
    while True:
        gaps = rng.exponential(every_s, n)
        durs = np.exp(rng.uniform(np.log(dur_lo), np.log(dur_hi), n))
        for g, d in zip(gaps, durs, strict=True):
            t += g
            if t >= duration_s:
                return np.array(starts), np.array(ends)
            starts.append(t)
            ends.append(min(t + d, duration_s))
            t += d


@dataclass
class _Schedule:
    """Rest/bout segments shared by the whole body: segment ``j`` spans ``[edges[j], edges[j+1])``;
    even ``j`` are rests in state ``j // 2``, odd ``j`` bouts from state ``j // 2`` to the next."""

    edges: NDArray[np.float64]
    yaw: NDArray[np.float64]
    posture: NDArray[np.int64]

    @classmethod
    def make(cls, cfg: SimConfig) -> _Schedule:
        rng = np.random.Generator(np.random.Philox(key=np.random.SeedSequence([cfg.seed, 1]).generate_state(2)))
        edges = [0.0]
        while edges[-1] < cfg.duration_s:
            rest = rng.lognormal(np.log(cfg.rest_mean_s) - 0.5, 1.0)
            bout = rng.lognormal(np.log(cfg.bout_mean_s) - 0.5, 1.0)
            edges += [edges[-1] + max(rest, 5.0), edges[-1] + max(rest, 5.0) + max(bout, 6.0)]
        n_states = len(edges) // 2 + 1
        yaw = np.cumsum(rng.uniform(-np.pi, np.pi, n_states))
        posture = rng.choice(len(_POSTURE_P), size=n_states, p=_POSTURE_P)
        posture[0] = 0
        return cls(np.array(edges + [np.inf]), yaw, posture)

    def locate(self, t: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                      NDArray[np.float64]]:
        """For times ``t`` (s): from-state index, transition progress (0 at rest) and activity envelope."""
        j = np.maximum(np.searchsorted(self.edges, t, side="right") - 1, 0)
        k = j // 2
        bout = (j % 2) == 1
        t0, t1 = self.edges[j], self.edges[j + 1]
        dur = t1 - t0
        u = np.where(bout, (t - t0) / dur, 0.0)
        s = np.where(bout, _smoothstep(u), 0.0)
        ramp = np.minimum(RAMP_S, 0.5 * dur)
        env = np.where(bout, _smoothstep(np.minimum(t - t0, t1 - t) / ramp), 0.0)
        return k, s, env


@dataclass
class _SensorModel:
    """Everything fixed about one simulated sensor."""

    index: int
    name: str
    kind: str
    mount: NDArray[np.float64]  # (4,) segment -> sensor mounting rotation
    freq: NDArray[np.float64]  # (3, K) Hz of the swing components per rotation-vector axis
    amp: NDArray[np.float64]  # (3, K) rad
    phase: NDArray[np.float64]  # (3, K)
    acc_freq: NDArray[np.float64]
    acc_amp: NDArray[np.float64]  # m/s²
    acc_phase: NDArray[np.float64]
    postures: NDArray[np.float64]  # (n_postures, 3) rotation vectors
    noise_key: NDArray[np.uint64]
    dist_start: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    dist_end: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    dist_vec: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    out_start: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    out_end: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))

    @classmethod
    def make(cls, cfg: SimConfig, index: int, name: str) -> _SensorModel:
        ss = np.random.SeedSequence([cfg.seed, 2, index])
        rng = np.random.Generator(np.random.Philox(key=ss.generate_state(2)))
        kind = _segment_kind(name)
        k = _N_COMPONENTS
        cadence = 0.9  # Hz, shared by all segments: a walking rhythm
        harmonics = np.array([1.0, 2.0, 3.0])
        freq = np.empty((3, k))
        freq[:, :3] = cadence * harmonics * rng.uniform(0.97, 1.03, (3, 3))
        freq[:, 3:] = rng.uniform(0.05, 0.4, (3, k - 3))
        weights = np.array([1.0, 0.4, 0.15, 0.5, 0.3])[:k]
        amp = _SWING[kind] * weights * rng.uniform(0.3, 1.0, (3, k)) / weights.sum()
        phase = rng.uniform(0, 2 * np.pi, (3, k))
        acc_freq = cadence * np.array([1.0, 2.0, 2.0, 4.0]) * rng.uniform(0.97, 1.03, (3, 4))
        acc_amp = _LIN_ACC[kind] * np.array([0.5, 1.0, 0.3, 0.2]) * rng.uniform(0.3, 1.0, (3, 4)) / 2.0
        acc_phase = rng.uniform(0, 2 * np.pi, (3, 4))
        mount = _rotvec_to_quat(rng.normal(0.0, np.radians(10.0), 3))
        postures = np.array([p.get(kind, p.get("*", (0.0, 0.0, 0.0))) for p in _POSTURES], dtype=float)
        noise_key = np.random.SeedSequence([cfg.seed, 3, index]).generate_state(2, dtype=np.uint64)
        m = cls(index, name, kind, mount, freq, amp, phase, acc_freq, acc_amp, acc_phase, postures, noise_key)
        if cfg.disturbance:
            drng = np.random.Generator(np.random.Philox(key=np.random.SeedSequence([cfg.seed, 4, index])
                                                        .generate_state(2)))
            m.dist_start, m.dist_end = _random_intervals(drng, cfg.duration_s, cfg.disturbance_every_s, 10.0, 120.0)
            direction = drng.normal(size=(m.dist_start.size, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            m.dist_vec = direction * drng.uniform(0.15, 0.8, (m.dist_start.size, 1))
        if cfg.gaps:
            grng = np.random.Generator(np.random.Philox(key=np.random.SeedSequence([cfg.seed, 5, index])
                                                        .generate_state(2)))
            m.out_start, m.out_end = _random_intervals(grng, cfg.duration_s, cfg.outage_every_s, 2.0, 300.0)
        return m


def check_config(cfg: SimConfig) -> None:
    """Refuse a configuration outside the accepted ranges (:mod:`toolkit.limits`), naming the parameter and
    the range: e.g. an infinite duration would never end and a huge rate would not fit int64 ns steps."""
    for name, value in (("sensors", cfg.sensors), ("rate", cfg.rate_hz), ("duration", cfg.duration_s),
                        ("dip", cfg.dip_deg), ("seed", cfg.seed), ("workers", cfg.workers)):
        limits.check(name, value, limits.BY_PARAMETER["duration_s" if name == "duration" else name])
    if cfg.rate_hz * cfg.duration_s < 1:
        raise UserError(f"duration {cfg.duration_s:g} s at rate {cfg.rate_hz:g} Hz holds no sample")
    check_log_time(cfg.start_ns, parameter="start_ns")
    end_ns = cfg.start_ns + int(math.ceil(cfg.duration_s)) * NS_PER_S
    if end_ns > LATEST_NS:
        raise ParameterError("start_ns", f"with a duration of {cfg.duration_s:g} s the simulation would end after "
                             f"2262-04-11, past what int64 ns hold; accepted are {TIME_RANGE_TEXT}", cfg.start_ns)
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", cfg.subject):
        raise ParameterError("subject", "expected letters, digits, '_', '.' or '-' (it becomes a topic segment)",
                             cfg.subject)


class Simulator:
    """Generate a simulated recording window by window.

    >>> sim = Simulator(SimConfig(sensors=2, duration_s=10))
    >>> rec = sim.recording()        # RecordingInfo, SensorInfo list and a lazy block iterator
    """

    def __init__(self, cfg: SimConfig):
        check_config(cfg)
        self.cfg = cfg
        self.schedule = _Schedule.make(cfg)
        self.models = [_SensorModel.make(cfg, i, name) for i, name in enumerate(placement_names(cfg.sensors))]
        dip = math.radians(cfg.dip_deg)
        self.field = np.array([0.0, math.cos(dip), -math.sin(dip)])
        self.window = max(1, int(cfg.window_samples))
        self.block_len = max(1, int(round(cfg.block_s * cfg.rate_hz))) if cfg.block_s > 0 else self.window

    # -- description ---------------------------------------------------------------------------------------
    def info(self) -> RecordingInfo:
        cfg = self.cfg
        return RecordingInfo(
            subject=cfg.subject,
            session="simulated",
            start_ns=cfg.start_ns,
            clock_source="simulated (--start)",
            frame="ENU",
            source_frame={"header": "ENU", "detected": "ENU", "note": "simulated in ENU, y = magnetic north"},
            converter="simulate",
            converter_version=__version__,
            extra={"simulation": {k: v for k, v in asdict(cfg).items() if k not in ("window_samples", "workers")},
                   "field_enu": self.field.tolist(), "gravity_m_s2": GRAVITY},
        )

    def sensor_infos(self) -> list[SensorInfo]:
        out = []
        for m in self.models:
            extra = {"simulated": True, "mount_quaternion": m.mount.tolist(),
                     "noise_std": {"acc": self.cfg.acc_noise, "gyr": self.cfg.gyr_noise, "mag": self.cfg.mag_noise}}
            if self.cfg.gaps:
                extra["outages"] = int(m.out_start.size)
            if self.cfg.disturbance:
                extra["disturbances"] = int(m.dist_start.size)
            out.append(SensorInfo(name=m.name, device_id=f"SIM{m.index:05d}", product="gyrofree simulator",
                                  firmware=__version__, nominal_rate_hz=self.cfg.rate_hz, placement=m.name,
                                  channels=("acc", "gyr", "mag"), orientation_sources=("reference",),
                                  extra=extra))
        return out

    def recording(self) -> Recording:
        return Recording(self.info(), self.sensor_infos(), self.blocks())

    # -- physics -------------------------------------------------------------------------------------------
    def truth(self, m: _SensorModel, t: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Noise-free ``q`` (n, 4) sensor -> ENU, ``gyr`` (n, 3) rad/s, ``acc`` (n, 3) m/s², ``mag`` (n, 3)
        of sensor ``m`` at times ``t`` (s since the start)."""
        t = np.ascontiguousarray(t, dtype=np.float64)
        n = t.size
        out = {"q": np.empty((n, 4)), "gyr": np.empty((n, 3)), "acc": np.empty((n, 3)), "mag": np.empty((n, 3))}
        sch = self.schedule
        simulate_truth(t, sch.edges, sch.yaw, sch.posture, m.postures, m.freq, m.amp, m.phase, m.acc_freq, m.acc_amp,
                m.acc_phase, m.mount, self.field, m.dist_start, m.dist_end, m.dist_vec, _DIFF_STEP_S, GRAVITY,
                out["q"], out["gyr"], out["acc"], out["mag"])
        return out

    def noise(self, m: _SensorModel, i0: int, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Standard normals (n, 9) and uniforms (n,) for samples ``i0 .. i0+n`` (addressed by index)."""
        per = _U_PER_SAMPLE // 4  # Philox counter steps per sample (4 outputs per step)
        gen = np.random.Generator(np.random.Philox(key=m.noise_key, counter=per * i0))
        u = gen.random((n, _U_PER_SAMPLE))
        r = np.sqrt(-2.0 * np.log1p(-u[:, 0:5]))  # 1 - u in (0, 1]
        a = 2 * np.pi * u[:, 5:10]
        z = np.concatenate([r * np.cos(a), r * np.sin(a)], axis=1)[:, :9]
        return z, u[:, 10]

    def keep_mask(self, m: _SensorModel, t: NDArray[np.float64], u_drop: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which samples were received (``--gaps``: single dropped packets and outages are absent)."""
        if not self.cfg.gaps:
            return np.ones(t.shape, dtype=bool)
        keep = u_drop >= self.cfg.drop_probability
        if m.out_start.size:
            j = np.searchsorted(m.out_start, t, side="right") - 1
            ok = j >= 0
            keep &= ~(ok & (t < m.out_end[np.where(ok, j, 0)]))
        return keep

    def sample_times_ns(self, i: NDArray[np.int64]) -> NDArray[np.int64]:
        return self.cfg.start_ns + np.rint(i * (1e9 / self.cfg.rate_hz)).astype(np.int64)

    def compute(self, m: _SensorModel, i0: int, n: int) -> dict[str, NDArray]:
        """All columns for sample slots ``i0 .. i0+n`` of sensor ``m`` (gaps not yet removed)."""
        cfg = self.cfg
        i = np.arange(i0, i0 + n, dtype=np.int64)
        t = i / cfg.rate_hz
        c = self.truth(m, t)
        q, acc, gyr, mag = c["q"], c["acc"], c["gyr"], c["mag"]
        z, u = self.noise(m, i0, n)
        acc += cfg.acc_noise * z[:, 0:3]
        gyr += cfg.gyr_noise * z[:, 3:6]
        mag += cfg.mag_noise * z[:, 6:9]
        return {"t_ns": self.sample_times_ns(i), "t_s": t, "q": q, "acc": acc, "gyr": gyr, "mag": mag,
                "keep": self.keep_mask(m, t, u)}

    # -- streaming -----------------------------------------------------------------------------------------
    def blocks(self) -> Iterator[Block]:
        """Window by window: for each sensor its ``imu`` and ``orientation/reference`` blocks (about
        ``block_s`` each, or the whole window) and the disturbance events that start in the window."""
        n_total = self.cfg.n_samples
        rate = self.cfg.rate_hz
        pool = ThreadPoolExecutor(self.cfg.workers) if self.cfg.workers > 1 and len(self.models) > 1 else None
        try:
            for i0 in range(0, n_total, self.window):
                yield from self._window_blocks(i0, min(self.window, n_total - i0), rate, pool)
        finally:
            if pool is not None:
                pool.shutdown()

    def _window_blocks(self, i0: int, n: int, rate: float, pool: ThreadPoolExecutor | None) -> Iterator[Block]:
        t_lo, t_hi = i0 / rate, (i0 + n) / rate
        if pool is not None:
            computed = list(pool.map(lambda m: self.compute(m, i0, n), self.models))
        else:
            computed = [self.compute(m, i0, n) for m in self.models]
        for m, c in zip(self.models, computed, strict=True):
            for b0 in range(0, n, self.block_len):
                sl = slice(b0, min(b0 + self.block_len, n))
                keep = c["keep"][sl]
                if not np.any(keep):
                    continue
                t_ns = c["t_ns"][sl][keep]
                yield ImuBlock(m.name, t_ns, c["acc"][sl][keep], c["gyr"][sl][keep], c["mag"][sl][keep])
                yield OrientationBlock(m.name, "reference", t_ns, c["q"][sl][keep])
            if m.dist_start.size:
                sel = (m.dist_start >= t_lo) & (m.dist_start < t_hi)
                if np.any(sel):
                    yield EventBlock("disturbance", self.sample_times_ns_f(m.dist_start[sel]),
                                     self.sample_times_ns_f(m.dist_end[sel]),
                                     ["disturbance"] * int(np.count_nonzero(sel)), sensor=m.name)

    def sample_times_ns_f(self, t_s: NDArray[np.float64]) -> NDArray[np.int64]:
        """Times in s since the start -> int64 ns since the epoch."""
        return self.cfg.start_ns + np.rint(t_s * 1e9).astype(np.int64)

    def progress_total(self) -> int:
        """Sample slots over all sensors (for a progress bar)."""
        return self.cfg.n_samples * len(self.models)
