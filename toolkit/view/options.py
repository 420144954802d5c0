"""What ``gyrofree view`` shows (:class:`ViewOptions`), importable without Rerun: the pipeline, the CLI and a
study's workers name the options without paying for the viewer's imports."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from toolkit.progress import SILENT, Progress

ROWS_PER_SEND = 100_000


@dataclass
class ViewOptions:
    """What ``gyrofree view`` shows.  Times are ns since the epoch (UTC)."""

    sensors: list[str] | None = None
    """Sensors to show (default: all)."""
    start_ns: int | None = None
    end_ns: int | None = None
    """Full-rate window; default ``[start, start + window_s)`` of the recording."""
    window_s: float = 3600.0
    """Length of the default full-rate window (s) when ``end_ns`` is not given."""
    split: str = "none"
    """``none`` or ``day``: one ``.rrd`` per UTC day, each the day at full rate plus the whole overview."""
    reference: str = "reference"
    estimates: list[str] | None = None
    """Orientation sources compared with the reference (default: every other source)."""
    overview: bool = True
    overview_interval_s: float | None = None
    """Overview bin width (default: automatic, one minute for anything longer than ~33 h)."""
    orientation_rate_hz: float = 25.0
    body_rate_hz: float = 20.0
    min_gap_event_s: float = 1.0
    """Overview gap log lists gaps at least this long (every gap in the full-rate window is listed)."""
    rows_per_send: int = ROWS_PER_SEND
    chunk_s: float = 600.0
    """Time windows the archive is read in (s): bounds the memory of a pass."""
    force: bool = False
    full_rate_max_s: float = 7200.0
    """Windows up to this long are shown at full rate; longer ones (a day of ``split="day"``) in envelopes."""
    envelope_bin_s: float = 1.0
    """Bin of the min / mean / max envelopes that show a window longer than ``full_rate_max_s``."""
    max_rrd_bytes: int | None = 10**9
    """Size budget of every ``.rrd`` (estimated before writing); ``None``: no limit."""
    progress: Progress = dataclasses.field(default=SILENT, repr=False)
    """Where the passes report how far they got (samples read)."""
    first_tab: str | None = None
    """The blueprint tab the viewer opens on (``Trial``, ``Errors``, ``Error split``, ``Overview``; default
    the first)."""

    def replace(self, **kw: Any) -> ViewOptions:
        return dataclasses.replace(self, **kw)
