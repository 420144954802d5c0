"""The export stage: archive topics -> Parquet tables, or orientation sources -> OpenSim ``.sto`` tables."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from toolkit.errors import ParameterError
from toolkit.export.opensim import GROUNDS, export_sto
from toolkit.export.parquet import export as export_parquet
from toolkit.inputs import Inputs, archive_paths
from toolkit.progress import SILENT, Progress

__all__ = ["FORMATS", "ExportOptions", "ExportResult", "export"]

FORMATS = ("parquet", "sto")


@dataclass
class ExportOptions:
    """What to export."""

    format: str = "parquet"
    """``parquet`` (one flat table per topic, :mod:`toolkit.export.parquet`) or ``sto`` (one OpenSim
    quaternion table per orientation source, :mod:`toolkit.export.opensim`)."""
    topics: list[str] | None = None
    """Parquet: topics to export (default: every imu and orientation topic)."""
    sources: list[str] | None = None
    """sto: orientation sources to export (default: all, one file each)."""
    ground: str = "enu"
    """sto: ``enu`` (z up; OpenSense's sensor_to_opensim_rotations -1.5707963 0 0) or ``opensim`` (y up)."""
    sensors: list[str] | None = None
    """sto: the sensors (columns) to export (default: all with the source)."""
    start_ns: int | None = None
    end_ns: int | None = None
    """Window ``[start_ns, end_ns)``, ns since the epoch (default: everything)."""
    force: bool = False
    """Replace existing files."""
    progress: Progress = field(default=SILENT, repr=False)

    def check(self) -> None:
        if self.format not in FORMATS:
            raise ParameterError("format", f"expected one of {', '.join(FORMATS)}", self.format)
        if self.ground not in GROUNDS:
            raise ParameterError("ground", f"expected one of {', '.join(GROUNDS)}", self.ground)
        if self.start_ns is not None and self.end_ns is not None and self.end_ns <= self.start_ns:
            raise ParameterError("end_ns", "must be after the start (the window is [start, end))", self.end_ns)


@dataclass
class ExportResult:
    """Rows written per output file."""

    outputs: dict[str, int]


def export(inputs: Inputs, output: str | Path, options: ExportOptions | None = None) -> ExportResult:
    """Export the archive ``inputs``: ``output`` is one file (``.parquet`` / ``.sto``: one topic or source) or a
    folder (one file each)."""
    o = options or ExportOptions()
    o.check()
    if o.format == "sto":
        written = export_sto(archive_paths(inputs), Path(output), o.sources, ground=o.ground, sensors=o.sensors,
                             force=o.force, start_ns=o.start_ns, end_ns=o.end_ns, progress=o.progress)
    else:
        written = export_parquet(archive_paths(inputs), Path(output), o.topics, force=o.force, start_ns=o.start_ns,
                                 end_ns=o.end_ns, progress=o.progress)
    return ExportResult(written)
