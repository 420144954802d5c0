"""Streaming an archive through orientation estimators (``gyrofree process``).

One pass over the input in log-time order: every imu, orientation and event block, metadata record and
attachment is copied to the output, and each sensor's imu blocks are also fed, in time order, to that
sensor's estimators, whose quaternions are written as ``/<subject>/<sensor>/orientation/<name>`` blocks
aligned with the input timestamps (one orientation block per input block), at the estimates' quantum
(default 1e-7: :data:`~toolkit.archive.quantum.PROCESSED`) while every copied channel keeps its values bit
for bit.  The output is therefore a superset of the input; an estimate channel the input already has is
*replaced* (its old blocks and its ``gyrofree.channel`` record are dropped), never duplicated.

Memory does not grow with the recording: blocks are handled in batches of a bounded number of samples
(the estimators carry their own state).  Sensors are independent, so with ``workers > 1`` a batch's sensors
run on threads (the numba kernels release the GIL) while the main thread reads and writes the next batch.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolkit.archive.quantum import PROCESSED, Quantum
from toolkit.archive.reader import Archive
from toolkit.archive.topics import calibration_topic, orientation_topic
from toolkit.archive.typed_messages import copy_typed_messages
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration import record as calibration_record
from toolkit.calibration.segments import SegmentedMagCalibration
from toolkit.errors import InputError, ParameterError
from toolkit.estimators import registry
from toolkit.estimators.base import Estimator
from toolkit.estimators.registry import EstimatorSpec, as_spec
from toolkit.inputs import Inputs
from toolkit.model import ImuBlock, OrientationBlock, SensorInfo, sample_rate_hz
from toolkit.safe_output import check_output
from toolkit.thread_pool import available_cores

BATCH_SAMPLES = 65_536
"""Imu samples (over all sensors) gathered before a round of estimation: bounds memory, and lets each
estimator see a few thousand samples per call instead of one block (numpy's per-call cost dominates at
~100 samples)."""
BATCH_BLOCKS = 1024
"""...and at most this many blocks."""

MAG_CALIBRATION_MODES = ("none", "auto")
"""``process(mag_calibration=...)``: the field as stored, or calibrated (stored record, else fitted)."""

DEFAULT_ESTIMATORS = ("seed", "gyrofree", "vqf")
"""What ``process`` runs without ``--estimator``: each on every sensor that has its inputs (``gyrofree`` only
once it is registered; ``vqf`` only where a gyroscope exists)."""


@dataclass
class ChannelReport:
    """What one estimate channel received and produced."""

    topic: str
    sensor: str
    estimator: str
    parameters: dict[str, Any]
    inputs: list[str]
    samples: int = 0
    estimated: int = 0
    """Samples with a finite quaternion."""
    seconds: float = 0.0
    """Time spent in the estimator (thread time, summed over blocks)."""
    mag_calibration: str = ""
    """Topic of the magnetometer calibration applied to its mag input ('' for the field as stored)."""
    source: str = ""
    """The channel's source name (the topic's last segment): the estimator's name unless the spec named it."""

    def __post_init__(self) -> None:
        self.source = self.source or self.estimator


@dataclass
class ProcessReport:
    output: Path
    channels: list[ChannelReport] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    """Default estimators not run on a sensor, and why."""
    replaced: list[str] = field(default_factory=list)
    """Topics of the input that were recomputed."""
    copied_blocks: int = 0
    seconds: float = 0.0
    calibration: list[str] = field(default_factory=list)
    """What ``--mag-calibration auto`` did per sensor (reused, fitted with its quality, or why not)."""
    quantum: str = "exact"
    """The estimates' quantum (``1e-07``, or ``exact``: lossless float64), as their channels' metadata says."""
    angle_error_max_rad: str = ""
    """The worst-case angle (rad) between an estimate as stored and as computed ('' when exact)."""


def sensor_rate(archive: Archive, sensor: SensorInfo) -> float:
    """The sample rate (Hz) estimators get (:func:`toolkit.model.sample_rate_hz`); an
    :class:`~toolkit.errors.InputError` when the archive has none."""
    rate = sample_rate_hz(sensor, archive.sensor_stats.get(sensor.name))
    if rate is None:
        raise InputError(archive.paths[0], f"sensor {sensor.name} has neither a nominal nor an observed sample "
                         "rate; estimators need one")
    return rate


def sensor_channels(archive: Archive, sensor: SensorInfo) -> tuple[str, ...]:
    """What ``sensor`` carries: its ``channels`` metadata, or (when a writer left that empty) the channels of
    its first imu block."""
    if sensor.channels:
        return tuple(sensor.channels)
    for block in archive.iter_imu(sensor.name):
        return tuple(c for c in ("acc", "gyr", "mag") if getattr(block, c) is not None)
    return ()


def missing_inputs(cls: type[Estimator], channels: Sequence[str]) -> list[str]:
    """Required inputs of ``cls`` that are not among ``channels``."""
    return [c for c in cls.inputs if c not in channels]


class _Channel:
    """One estimator on one sensor, pairing its (possibly delayed) output rows with input timestamps."""

    def __init__(self, est: Estimator, sensor: str, report: ChannelReport,
                 calibration: SegmentedMagCalibration | None = None):
        self.est = est
        self.sensor = sensor
        self.report = report
        self.calibration = calibration
        # the magnetometer's delay: the realigner holds rows back until their field has arrived
        self._realign = None if calibration is None else calibration.realigner()
        self.use = set(est.inputs) | set(getattr(est, "optional_inputs", ()))
        self._pending: deque[NDArray[np.int64]] = deque()
        self._offset = 0
        self._partial: list[NDArray[np.float64]] = []

    def feed(self, blocks: list[ImuBlock]) -> list[OrientationBlock]:
        """Estimate consecutive blocks of the sensor in one call; one output block per input block."""
        t = np.concatenate([b.t_ns for b in blocks]) if len(blocks) > 1 else blocks[0].t_ns
        cols = []
        for c in ("acc", "mag", "gyr"):
            parts = [getattr(b, c) for b in blocks]
            if c not in self.use or all(p is None for p in parts):
                cols.append(None)
            elif len(parts) == 1:
                cols.append(parts[0])
            else:
                cols.append(np.concatenate([np.full((len(b), 3), np.nan) if p is None else p
                                            for b, p in zip(blocks, parts, strict=True)]))
        if self.calibration is not None and cols[1] is not None:
            cols[1] = self.calibration.correct(t, cols[1])
        for b in blocks:
            self._pending.append(b.t_ns)
        self.report.samples += int(t.size)
        if self._realign is not None:
            t, cols = self._realign.feed(t, cols[0], cols[1], cols[2])
        return self._pair(self._update(t, cols))

    def _update(self, t: NDArray[np.int64], cols: list[NDArray[np.float64] | None]) -> NDArray[np.float64]:
        if t.size == 0:
            return np.empty((0, 4))
        t0 = time.thread_time()
        q = self.est.update(t, *cols)
        self.report.seconds += time.thread_time() - t0
        return q

    def finish(self) -> list[OrientationBlock]:
        out: list[OrientationBlock] = []
        if self._realign is not None:
            t, cols = self._realign.flush()
            out += self._pair(self._update(t, cols))
        out += self._pair(self.est.finish())
        left = sum(t.size for t in self._pending) - self._offset
        if left:
            raise RuntimeError(f"estimator {self.est.name} on {self.sensor}: {left} samples without an estimate")
        return out

    def _pair(self, q: NDArray[np.float64]) -> list[OrientationBlock]:
        """Pair estimate rows with the oldest unanswered timestamps; emit one block per complete input block
        (rows of a block answered only in part are held until the rest arrive)."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
        out: list[OrientationBlock] = []
        i = 0
        while i < q.shape[0]:
            if not self._pending:
                raise RuntimeError(f"estimator {self.est.name} on {self.sensor}: more estimates than samples")
            t = self._pending[0]
            k = min(t.size - self._offset, q.shape[0] - i)
            self._partial.append(q[i : i + k])
            i += k
            self._offset += k
            if self._offset == t.size:
                rows = self._partial[0] if len(self._partial) == 1 else np.concatenate(self._partial)
                out.append(OrientationBlock(self.sensor, self.report.source, t, rows))
                self._pending.popleft()
                self._offset = 0
                self._partial = []
        self.report.estimated += int(np.count_nonzero(np.all(np.isfinite(q), axis=1)))
        return out


Plan = dict[str, list[EstimatorSpec]]
"""Sensor name -> the estimate channels to make for it."""
SpecLike = str | EstimatorSpec | tuple[str, dict[str, Any]]
"""An estimator spec string (``seed:window_s=0.2,name=seed_w02``), an :class:`EstimatorSpec`, or an
``(estimator, parameters)`` pair."""


def check_specs(specs: Sequence[SpecLike]) -> list[EstimatorSpec]:
    """Specs as :class:`EstimatorSpec`, refusing two that would write the same channel."""
    out = [as_spec(s) for s in specs]
    seen: dict[str, EstimatorSpec] = {}
    for spec in out:
        if spec.name in seen:
            raise ParameterError("estimators", f"channel {spec.name!r} is given twice (also by "
                                 f"{str(seen[spec.name])!r}); each variant needs its own name=, e.g. "
                                 f"{spec.estimator}:...,name={spec.estimator}_2", str(spec))
        seen[spec.name] = spec
    return out


def plan(archive: Archive, specs: Sequence[SpecLike] | None,
         sensors: Sequence[str] | None = None) -> tuple[Plan, list[str]]:
    """Which estimate channels are made on which sensor.

    Explicit ``specs`` run on every selected sensor and refuse a sensor without their inputs, and a channel
    name the input already uses for something that is no estimate (the reference, say); without specs the
    :data:`DEFAULT_ESTIMATORS` run wherever their inputs exist.  Returns the plan and the list of skipped
    (default) combinations with the reason.
    """
    chosen = [archive.sensor(s) for s in sensors] if sensors else list(archive.sensors)
    if not chosen:
        raise InputError(archive.paths[0], "the archive has no sensor")
    out: Plan = {s.name: [] for s in chosen}
    carried = {s.name: sensor_channels(archive, s) for s in chosen}
    skipped: list[str] = []
    if specs:
        checked = check_specs(specs)
        kinds = {r.get("topic"): r.get("kind") for r in archive.channel_records}
        for spec in checked:
            cls = spec.cls
            for s in chosen:
                miss = missing_inputs(cls, carried[s.name])
                if miss:
                    have = ", ".join(carried[s.name]) or "nothing"
                    raise InputError(archive.paths[0], f"estimator {cls.name} needs {', '.join(cls.inputs)} but "
                                     f"sensor {s.name} has no {', '.join(miss)} (it has {have}); choose other "
                                     "sensors or another estimator")
                if spec.name in archive.orientation_sources(s.name) and \
                        kinds.get(orientation_topic(archive.subject, s.name, spec.name)) != "estimate":
                    raise ParameterError("estimators", f"{archive.paths[0]} already has orientation/{spec.name} of "
                                         f"sensor {s.name}, and it is no estimate; give the channel another "
                                         "name=", str(spec))
                out[s.name].append(spec)
    else:
        available = set(registry.names())
        for name in DEFAULT_ESTIMATORS:
            if name not in available:
                continue
            cls = registry.get(name)
            for s in chosen:
                miss = missing_inputs(cls, carried[s.name])
                if miss:
                    skipped.append(f"{name} on {s.name}: no {', '.join(miss)}")
                else:
                    out[s.name].append(EstimatorSpec(name))
        if not any(out.values()):
            raise InputError(archive.paths[0], "no sensor has the inputs of any default estimator "
                             f"({'; '.join(skipped)})")
    return out, skipped


def process(inputs: Inputs, output: str | Path, specs: Sequence[SpecLike] | None = None, *,
            sensors: Sequence[str] | None = None, force: bool = False, workers: int = 0,
            on_samples: Callable[[int], None] | None = None, mag_calibration: str = "auto",
            quantum: Quantum = PROCESSED) -> ProcessReport:
    """Copy the archive ``inputs`` to ``output`` and add the estimate channels of ``specs``.

    ``specs`` are estimator specs (see :func:`toolkit.estimators.registry.parse_spec`); None runs the
    defaults.  ``mag_calibration`` ``auto`` (the default): every sensor with an estimator that uses the
    calibrated field (:meth:`Estimator.uses_mag_calibration`; not ``seed`` as published) gets a
    magnetometer calibration — the one stored in the input, else one fitted from the recording per stretch of
    constant distortion and stored in the output (:mod:`toolkit.calibration.record`) — and those estimators
    get the corrected field; ``none``: the field as stored
    (stored calibrations are copied either way).
    ``workers`` threads estimate different sensors at once (0: one per core, at most one per sensor).
    ``on_samples(n)`` is called as input samples are consumed (progress).
    ``quantum.orientation`` is the estimates' quantum (:meth:`~toolkit.archive.quantum.Quantum.for_estimates`:
    the copied channels stay exact; ``acc``, ``gyr`` and ``mag`` must not be set).
    """
    quantum.for_estimates(())  # refuse a bad quantum before anything is read
    started = time.perf_counter()
    archive = Archive(inputs)
    try:
        return _process(archive, Path(output), specs, sensors, force, workers, on_samples, started, mag_calibration,
                        quantum)
    finally:
        archive.close()


def _done(value: list[OrientationBlock]) -> Future[list[OrientationBlock]]:
    f: Future[list[OrientationBlock]] = Future()
    f.set_result(value)
    return f


def _process(archive: Archive, output: Path, specs: Sequence[SpecLike] | None,
             sensors: Sequence[str] | None, force: bool, workers: int,
             on_samples: Callable[[int], None] | None, started: float, mag_calibration: str = "auto",
             quantum: Quantum = PROCESSED) -> ProcessReport:
    if mag_calibration not in MAG_CALIBRATION_MODES:
        raise ParameterError("mag_calibration", f"expected one of {', '.join(MAG_CALIBRATION_MODES)}",
                             mag_calibration)
    check_output(output, force, inputs=archive.paths, replace_inputs=True)
    todo, skipped = plan(archive, specs, sensors)
    report = ProcessReport(output=output, skipped=skipped)
    subject = archive.subject
    estimators: dict[str, list[tuple[EstimatorSpec, Estimator]]] = {}
    for sensor in archive.sensors:
        if not todo.get(sensor.name):
            continue
        fs = sensor_rate(archive, sensor)
        for spec in todo[sensor.name]:
            try:
                est = spec.cls(fs, **spec.params)
            except ValueError as e:
                raise ParameterError("estimators", str(e), str(spec)) from None
            estimators.setdefault(sensor.name, []).append((spec, est))
    stored = calibration_record.read_records(archive.paths)
    calibrations: dict[str, SegmentedMagCalibration] = {}
    if mag_calibration == "auto":
        # Only sensors with an estimator that reads the corrected field are calibrated: fitting costs two more
        # passes over the sensor's imu channel, wasted on estimators that read the field as stored (seed).
        with_mag = [s.name for s in archive.sensors if "mag" in sensor_channels(archive, s)
                    and any(est.uses_mag_calibration() for _, est in estimators.get(s.name, ()))]
        calibrations = {s: stored[s] for s in with_mag if s in stored}
        report.calibration = [f"{s}: stored mag calibration reused ({calibration_record.describe(c)})"
                              for s, c in calibrations.items()]
        fitted, notes = calibration_record.fit_sensors(archive, [s for s in with_mag if s not in stored])
        calibrations.update(fitted)
        report.calibration += notes
    records = {**stored, **calibrations}
    channels: dict[str, list[_Channel]] = {}
    for sensor in archive.sensors:
        for spec, est in estimators.get(sensor.name, ()):
            cls = spec.cls
            used = [c for c in (*cls.inputs, *cls.optional_inputs) if c in sensor_channels(archive, sensor)]
            topic = orientation_topic(subject, sensor.name, spec.name)
            rep = ChannelReport(topic, sensor.name, cls.name, dict(est.params), used, source=spec.name)
            cal = calibrations.get(sensor.name) if est.uses_mag_calibration() else None
            if cal is not None:
                rep.mag_calibration = calibration_topic(subject, sensor.name)
            report.channels.append(rep)
            channels.setdefault(sensor.name, []).append(_Channel(est, sensor.name, rep, cal))
    new_topics = {c.topic for c in report.channels}
    replaced = {(c.sensor, c.source) for c in report.channels}
    report.replaced = sorted(t for t in new_topics if archive.has_channel(t))
    stored_at = quantum.for_estimates(replaced, [(c.sensor, c.source, c.metadata.get("quantum", ""))
                                                 for c in archive.channels()
                                                 if c.kind == "orientation" and (c.sensor, c.source) not in replaced])
    meta = quantum.orientation_metadata("", "")  # what every estimate channel's metadata says
    report.quantum, report.angle_error_max_rad = meta["quantum"], meta["angle_error_max_rad"]

    # With more than one worker the estimation of a batch runs on threads (one task per sensor) while the
    # main thread reads and writes the next batch: a pipeline two batches deep, which uses a second core
    # even for a one-sensor archive.  Results are written in the same order either way.
    n_workers = workers if workers > 0 else available_cores()
    pool = ThreadPoolExecutor(max_workers=max(1, min(n_workers, len(channels)))) if n_workers > 1 else None
    inflight: list[Future[list[OrientationBlock]]] = []

    def run_sensor(sensor: str, blocks: list[ImuBlock]) -> list[OrientationBlock]:
        out: list[OrientationBlock] = []
        for ch in channels[sensor]:
            out += ch.feed(blocks)
        return out

    def collect(writer: ArchiveWriter) -> None:
        for fut in inflight:
            for ob in fut.result():
                writer.write(ob)
        inflight.clear()

    def flush(batch: dict[str, list[ImuBlock]], writer: ArchiveWriter) -> None:
        items = [(s, bl) for s, bl in batch.items() if bl]
        batch.clear()
        collect(writer)  # the previous batch first: one task per sensor at a time, output order kept
        # Without a pool the batch is estimated now but written at the same point as with one (after the next
        # batch's copy), so the archive's bytes do not depend on the number of workers.
        inflight.extend(pool.submit(run_sensor, s, bl) if pool is not None else _done(run_sensor(s, bl))
                        for s, bl in items)

    try:
        with ArchiveWriter(output, archive.info, archive.sensors, force=force, inputs=archive.paths,
                           replace_inputs=True, quantum=stored_at) as writer:
            for rec in archive.channel_records:
                if rec.get("topic") not in new_topics:
                    writer.add_channel_metadata(rec)
            for rep in report.channels:
                writer.add_channel_metadata(dict(topic=rep.topic, sensor=rep.sensor, source=rep.source,
                                                 estimator=rep.estimator, parameters=rep.parameters,
                                                 inputs=rep.inputs, kind="estimate",
                                                 **({"mag_calibration": rep.mag_calibration}
                                                    if rep.mag_calibration else {})))
            for name, cal in records.items():
                calibration_record.write_record(writer, subject, name, cal)
            for path in archive.paths:  # the other typed records (those of an earlier process, any write_message)
                copy_typed_messages(path, writer, skip={calibration_topic(subject, name) for name in records})
            for name, media_type, data in archive.attachments():
                writer.attach(name, data, media_type)
            batch: dict[str, list[ImuBlock]] = {}
            held = blocks_held = 0
            source = ", ".join(map(str, archive.paths))
            for block in archive.iter_blocks(per_chunk=True):
                if isinstance(block, OrientationBlock) and (block.sensor, block.source) in replaced:
                    continue
                writer.write_copied(block, source)
                report.copied_blocks += 1
                if isinstance(block, ImuBlock):
                    if on_samples is not None:
                        on_samples(len(block))
                    if block.sensor in channels:
                        batch.setdefault(block.sensor, []).append(block)
                        held += len(block)
                        blocks_held += 1
                        if held >= BATCH_SAMPLES or blocks_held >= BATCH_BLOCKS:
                            flush(batch, writer)
                            held = blocks_held = 0
            flush(batch, writer)
            collect(writer)
            for chs in channels.values():
                for ch in chs:
                    for ob in ch.finish():
                        writer.write(ob)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    report.seconds = time.perf_counter() - started
    return report
