"""Event tracks: gaps found in the sample times and the archive's event channels, as text logs.

* ``/events/gaps`` — one WARN entry per gap in the displayed window, at the last sample before it;
* ``/overview/gaps`` — the gaps of the whole recording at least ``min_gap_s`` long (shorter ones are counted
  in the recording properties and visible in ``/overview/coverage``);
* ``/events/<track>`` (``/events/<sensor>/<track>`` for per-sensor tracks) — the archive's event channels
  (labels, disturbances, movement masks), one INFO entry per interval, at its start.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from toolkit.model import EventBlock
from toolkit.view.timeline import ROWS_PER_SEND, send_pieces


def describe_gap(sensor: str, before_ns: int, after_ns: int, period_ns: int) -> str:
    dur = (after_ns - before_ns) / 1e9
    missing = max(int(round((after_ns - before_ns) / period_ns)) - 1, 0) if period_ns > 0 else 0
    return f"{sensor}: gap of {dur:.3f} s ({missing} samples missing)"


def log_gaps(rec: rr.RecordingStream, path: str, gaps: dict[str, tuple[NDArray[np.int64], NDArray[np.int64], int]],
             rows: int = ROWS_PER_SEND) -> int:
    """``gaps[sensor] = (last_before, first_after, period_ns)`` -> one WARN text entry per gap."""
    t_all: list[NDArray[np.int64]] = []
    text: list[str] = []
    for sensor, (before, after, period) in gaps.items():
        t_all.append(np.asarray(before, dtype=np.int64))
        text += [describe_gap(sensor, int(b), int(a), period) for b, a in zip(before, after, strict=True)]
    if not text:
        return 0
    t = np.concatenate(t_all)
    order = np.argsort(t, kind="stable")
    t = t[order]
    text = [text[i] for i in order]

    def columns(sl: slice) -> object:
        return rr.TextLog.columns(text=text[sl], level=["WARN"] * (sl.stop - sl.start))

    return send_pieces(rec, path, t, columns, rows)


def event_path(block: EventBlock) -> str:
    return f"/events/{block.sensor}/{block.track}" if block.sensor else f"/events/{block.track}"


def log_event_blocks(rec: rr.RecordingStream, blocks: Iterable[EventBlock], rows: int = ROWS_PER_SEND) -> int:
    """Every interval of the archive's event channels as an INFO entry at its start; returns entries sent."""
    n = 0
    for b in blocks:
        if len(b) == 0:
            continue
        start = np.asarray(b.start_ns, dtype=np.int64)
        dur = (np.asarray(b.end_ns, dtype=np.int64) - start) / 1e9
        text = [f"{b.track}: {lab} ({d:.3f} s)" for lab, d in zip(b.label, dur, strict=True)]
        n += send_pieces(rec, event_path(b), start,
                         lambda sl, text=text: rr.TextLog.columns(text=text[sl], level=["INFO"] * (sl.stop - sl.start)),
                         rows)
    return n
