"""The evaluate stage: score an archive's orientation estimates against its reference."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa

from toolkit.archive.reader import Archive
from toolkit.errors import ParameterError
from toolkit.inputs import Inputs
from toolkit.metrics.evaluate import Evaluation, evaluate_archive
from toolkit.progress import SILENT, Progress

__all__ = ["EvaluateOptions", "EvaluateResult", "Evaluation", "evaluate"]


@dataclass
class EvaluateOptions:
    """What to score and how (definitions of the measures in ``docs/accuracy.md``)."""

    reference: str = "reference"
    """Orientation source compared against."""
    estimates: list[str] | None = None
    """Estimate sources to score; None: every orientation source except the reference."""
    max_lag_s: float = 0.5
    """Delay search range, ± seconds."""
    chunk_s: float = 300.0
    """Seconds of samples scored at a time (bounds memory)."""
    timeline_bins: int = 600
    """Bins of the error timeline over the recording's span."""
    align: str = "none"
    """``heading``: estimate and remove a constant heading offset of the reference's frame before scoring
    (:mod:`toolkit.metrics.heading_alignment`); ``none``: score as stored."""
    progress: Progress = field(default=SILENT, repr=False)

    def check(self) -> None:
        if not self.max_lag_s >= 0:
            raise ParameterError("max_lag_s", "expected a delay range of 0 s or more", self.max_lag_s)
        if not self.chunk_s > 0:
            raise ParameterError("chunk_s", "expected a positive number of seconds", self.chunk_s)
        if self.timeline_bins < 1:
            raise ParameterError("timeline_bins", "expected at least 1", self.timeline_bins)
        if self.estimates and self.reference in self.estimates:
            raise ParameterError("estimates", f"{self.reference!r} is the reference itself", self.estimates)


@dataclass
class EvaluateResult:
    """An :class:`~toolkit.metrics.evaluate.Evaluation` and the recording it is of."""

    evaluation: Evaluation
    subject: str
    session: str

    @property
    def title(self) -> str:
        return f"{self.subject} {self.session}".strip()

    def as_dict(self) -> dict[str, Any]:
        return self.evaluation.as_dict()

    def rows(self) -> list[dict[str, Any]]:
        """One dict per sensor and estimate, then the pooled rows (``sensor="all"``): the scalar measures
        (degrees, ms; None where undefined), as in the ``gyrofree evaluate`` table."""
        ev = self.evaluation
        out = []
        per = [(s, name, r) for s, rs in ev.sensors.items() for name, r in rs.items()]
        per += [("all", name, r) for name, r in ev.overall.items()]
        for sensor, name, r in per:
            out.append({"sensor": sensor, "estimate": name,
                        **{k: v for k, v in r.items() if v is None or isinstance(v, (int, float))}})
        return out

    def to_arrow(self) -> pa.Table:
        """:meth:`rows` as a table."""
        return pa.Table.from_pylist(self.rows())

    def to_pandas(self) -> Any:
        """:meth:`rows` as a pandas DataFrame (needs pandas)."""
        return self.to_arrow().to_pandas()

    def to_polars(self) -> Any:
        """:meth:`rows` as a polars DataFrame (needs polars)."""
        import polars as pl

        return pl.from_arrow(self.to_arrow())


def evaluate(inputs: Inputs, options: EvaluateOptions | None = None) -> EvaluateResult:
    """Score every estimate of every sensor of the archive ``inputs`` that has a reference channel."""
    options = options or EvaluateOptions()
    options.check()
    with Archive(inputs) as a:
        total = sum(int(a.sensor_stats.get(s, {}).get("samples") or 0)
                    * len(set(a.orientation_sources(s)) - {options.reference}) for s in a.sensor_names)
        with options.progress.task("evaluating", total=total or None, unit="samples") as task:
            ev = evaluate_archive(a, reference=options.reference, estimates=options.estimates,
                                  max_lag_s=options.max_lag_s, chunk_s=options.chunk_s,
                                  timeline_bins=options.timeline_bins, align=options.align,
                                  on_samples=task.advance)
        return EvaluateResult(ev, a.info.subject, a.info.session)
