"""The view stage: an archive -> Rerun recording(s) (``.rrd``).  (First version; the views engineer owns it.)"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from toolkit.archive.reader import Archive
from toolkit.inputs import Inputs
from toolkit.view.options import ViewOptions

__all__ = ["ViewOptions", "ViewResult", "view"]


@dataclass
class ViewResult:
    """What a view wrote."""

    paths: list[Path]
    """The ``.rrd`` files (one per UTC day with ``split="day"``)."""
    dropped_samples: dict[str, int] = field(default_factory=dict)
    """Samples per sensor left out because they go back in time."""
    seconds: float = 0.0
    files: dict[str, dict[str, object]] = field(default_factory=dict)
    """Per ``.rrd``: ``resolution`` (``full rate`` or ``1-s envelopes``) and ``estimated_bytes``."""

    @property
    def size_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.paths)


def view(inputs: Inputs, rrd: str | Path, options: ViewOptions | None = None) -> ViewResult:
    """Write the Rerun recording of the archive ``inputs`` to ``rrd`` (see :mod:`toolkit.view.session`)."""
    from toolkit.view.session import ViewSession  # Rerun loads here, not with the pipeline

    t0 = time.perf_counter()
    with Archive(inputs) as archive:
        session = ViewSession(archive, options or ViewOptions())
        paths = session.write(Path(rrd))
    dropped = {s: n for s, n in session.stats.get("dropped_samples", {}).items() if n}
    return ViewResult(paths, dropped, time.perf_counter() - t0, dict(session.stats.get("files", {})))
