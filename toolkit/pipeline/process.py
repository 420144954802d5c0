"""The process stage: an archive -> the same archive plus estimated-orientation channels."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from toolkit.archive.quantum import PROCESSED, Quantum
from toolkit.archive.reader import Archive
from toolkit.errors import ParameterError
from toolkit.inputs import Inputs
from toolkit.processing import DEFAULT_ESTIMATORS, ChannelReport, ProcessReport, SpecLike, check_specs
from toolkit.processing import process as process_archive
from toolkit.progress import SILENT, Progress

__all__ = ["DEFAULT_ESTIMATORS", "ChannelReport", "ProcessOptions", "ProcessReport", "process"]


@dataclass
class ProcessOptions:
    """Which estimate channels to make, and how."""

    estimators: list[SpecLike] | None = None
    """Estimator specs (``"seed"``, ``"seed:window_s=0.2,name=seed_w02"``, an
    :class:`~toolkit.estimators.registry.EstimatorSpec`); None: the :data:`DEFAULT_ESTIMATORS` wherever their
    inputs exist."""
    sensors: list[str] | None = None
    """Only these sensors (default: all)."""
    force: bool = False
    """Replace an existing output (also the input itself)."""
    workers: int = 0
    """Threads estimating sensors in parallel (0: one per CPU core, at most one per sensor)."""
    mag_calibration: str = "auto"
    """``auto`` (the default): calibrate each sensor's magnetometer (the stored calibration, else one fitted
    from the recording per stretch of constant distortion, and stored) for the estimators that use it;
    ``none``: the field as stored (docs/accuracy.md has the measurements behind the default)."""
    quantum: str = ""
    """The estimates' quantum, ``orientation=1e-6`` (a power of ten) or ``orientation=exact`` (lossless float64);
    default :data:`toolkit.archive.quantum.PROCESSED` (1e-7).  The copied channels always stay exact."""
    progress: Progress = field(default=SILENT, repr=False)

    def check(self) -> None:
        if self.workers < 0:
            raise ParameterError("workers", "expected 0 (one per core) or a positive number of threads",
                                 self.workers)
        if self.estimators:
            check_specs(self.estimators)
        self.stored_at()

    def stored_at(self) -> Quantum:
        """:attr:`quantum` parsed over :data:`~toolkit.archive.quantum.PROCESSED` (a ParameterError if bad)."""
        q = Quantum.parse(self.quantum, PROCESSED)
        try:
            q.for_estimates(())
        except ParameterError as e:
            raise ParameterError("quantum", e.reason, self.quantum) from None  # as typed
        return q


def process(inputs: Inputs, output: str | Path, options: ProcessOptions | None = None) -> ProcessReport:
    """Copy the archive ``inputs`` (files, folders, globs: one recording) to ``output`` with the estimate
    channels ``/<subject>/<sensor>/orientation/<name>`` added (see :mod:`toolkit.processing`)."""
    options = options or ProcessOptions()
    options.check()
    with Archive(inputs) as a:
        total = sum(int(a.sensor_stats.get(s, {}).get("samples") or 0) for s in a.sensor_names)
    with options.progress.task("processing", total=total or None, unit="samples") as task:
        return process_archive(inputs, output, options.estimators, sensors=options.sensors, force=options.force,
                               workers=options.workers, on_samples=task.advance,
                               mag_calibration=options.mag_calibration, quantum=options.stored_at())
