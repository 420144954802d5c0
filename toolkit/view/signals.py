"""Raw sensor signals: acc, gyr and mag of every sensor as named, coloured series with units.

Entities: ``/signals/<sensor>/acc`` (m/s², with gravity), ``/signals/<sensor>/gyr`` (rad/s) and
``/signals/<sensor>/mag`` (normalised, |m| ≈ 1), each with three series x, y, z in the sensor frame.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr

from toolkit.model import ImuBlock
from toolkit.view.envelopes import EnvelopeStream, log_envelope_styles
from toolkit.view.timeline import ROWS_PER_SEND, ScalarStream

QUANTITIES: dict[str, str] = {"acc": "m/s²", "gyr": "rad/s", "mag": "normalised"}
"""Channel -> unit shown in the series names."""

AXIS_COLORS = {
    "acc": [[230, 70, 60], [60, 180, 75], [60, 110, 230]],
    "gyr": [[245, 130, 48], [145, 210, 60], [70, 190, 230]],
    "mag": [[200, 40, 140], [30, 140, 110], [120, 90, 220]],
}


def signal_path(sensor: str, channel: str) -> str:
    return f"/signals/{sensor}/{channel}"


def series_names(channel: str) -> list[str]:
    """``["acc x [m/s²]", "acc y [m/s²]", "acc z [m/s²]"]`` and so on."""
    unit = QUANTITIES[channel]
    return [f"{channel} {a} [{unit}]" for a in "xyz"]


def log_signal_styles(rec: rr.RecordingStream, sensor: str, channels: Iterable[str], envelopes: bool = False
                      ) -> None:
    """Static SeriesLines styling (names with units, colours) for the sensor's channels; with ``envelopes``
    for the min / mean / max series of each axis."""
    for ch in channels:
        if envelopes:
            log_envelope_styles(rec, signal_path(sensor, ch), series_names(ch), AXIS_COLORS[ch])
        else:
            rec.log(signal_path(sensor, ch), rr.SeriesLines(names=series_names(ch), colors=AXIS_COLORS[ch],
                                                            widths=[1.0] * 3), static=True)


def log_signals(rec: rr.RecordingStream, sensor: str, blocks: Iterable[ImuBlock], period_ns: int,
                rows: int = ROWS_PER_SEND, envelope_bin_ns: int | None = None) -> dict[str, int]:
    """Stream the sensor's IMU blocks into its signal entities; returns rows sent per channel.

    Lines break at gaps longer than 1.5 periods (``period_ns``).  With ``envelope_bin_ns`` every bin of that
    length becomes one row of min / mean / max per axis (:mod:`toolkit.view.envelopes`).
    """
    streams: dict[str, ScalarStream | EnvelopeStream] = {}
    for b in blocks:
        for ch in QUANTITIES:
            v = getattr(b, ch)
            if v is None:
                continue
            if ch not in streams:
                path = signal_path(sensor, ch)
                streams[ch] = (EnvelopeStream(rec, path, envelope_bin_ns, rows, period_ns) if envelope_bin_ns
                               else ScalarStream(rec, path, period_ns, rows))
            streams[ch].push(b.t_ns, np.asarray(v, dtype=np.float64))
    for s in streams.values():
        s.flush()
    return {ch: s.rows_sent for ch, s in streams.items()}
