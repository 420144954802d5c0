"""The export stage: archive topics -> Parquet tables.  (First version; the views engineer owns it.)"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from toolkit.export.parquet import export as export_parquet
from toolkit.inputs import Inputs, archive_paths
from toolkit.progress import SILENT, Progress

__all__ = ["ExportOptions", "ExportResult", "export"]


@dataclass
class ExportOptions:
    """What to export."""

    topics: list[str] | None = None
    """Topics to export (default: every imu and orientation topic)."""
    start_ns: int | None = None
    end_ns: int | None = None
    """Window ``[start_ns, end_ns)``, ns since the epoch (default: everything)."""
    force: bool = False
    """Replace existing files."""
    progress: Progress = field(default=SILENT, repr=False)


@dataclass
class ExportResult:
    """Rows written per output file."""

    outputs: dict[str, int]


def export(inputs: Inputs, output: str | Path, options: ExportOptions | None = None) -> ExportResult:
    """Export topics of the archive ``inputs``: ``output`` is a ``.parquet`` file (one topic) or a folder."""
    o = options or ExportOptions()
    written = export_parquet(archive_paths(inputs), Path(output), o.topics, force=o.force, start_ns=o.start_ns,
                             end_ns=o.end_ns)
    return ExportResult(written)
