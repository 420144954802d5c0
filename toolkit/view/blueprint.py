"""The blueprint attached to every ``.rrd``: where each view sits.

Tabs, left to right: **Trial** (3-D boxes and body, the event log, and one tab per sensor stacking acc, gyr,
mag and its error timelines), **Errors** (every sensor's error timelines together), and **Overview** (the
whole span: coverage, signal magnitudes and error envelopes, plus the gap log).  Views name their origin
entities from :mod:`toolkit.view.signals`, :mod:`~toolkit.view.error_timelines` and :mod:`~toolkit.view.overview`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import rerun as rr
import rerun.blueprint as rrb
from rerun.encodings import AbsoluteTimeRange

from toolkit.view.error_timelines import error_path
from toolkit.view.signals import signal_path
from toolkit.view.timeline import TIMELINE


@dataclass
class Layout:
    """What the recording holds, known before any sample is logged."""

    sensors: list[str]
    channels: dict[str, list[str]]
    """Sensor -> the IMU channels it carries (``acc``, ``gyr``, ``mag``)."""
    estimates: list[str] = field(default_factory=list)
    has_reference: bool = False
    has_orientation: bool = False
    has_body: bool = False
    has_overview: bool = True
    window: tuple[int, int] | None = None
    """The full-rate window ``[start, end)`` (ns): the time panel selects it and the Trial plots show it."""
    span: tuple[int, int] | None = None
    """The whole recording ``[start, end)`` (ns): the Overview plots show it."""


def _absolute_range(window: tuple[int, int] | None) -> rr.VisibleTimeRange | None:
    if window is None:
        return None
    w0, w1 = window
    return rr.VisibleTimeRange(TIMELINE, start=rr.TimeRangeBoundary.absolute(nanos=int(w0)),
                               end=rr.TimeRangeBoundary.absolute(nanos=int(w1)))


def _axis(window: tuple[int, int] | None) -> rrb.TimeAxis | None:
    """The plot's x axis shows ``window`` (the visible time range only limits what is queried)."""
    if window is None:
        return None
    return rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.absolute(nanos=int(window[0])),
                                                end=rr.TimeRangeBoundary.absolute(nanos=int(window[1]))))


def _plot(origin: str, name: str, window: tuple[int, int] | None, contents: str | list[str] = "$origin/**"
          ) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, contents=contents, name=name, time_ranges=_absolute_range(window),
                              axis_x=_axis(window))


def _sensor_tab(layout: Layout, sensor: str) -> rrb.Vertical:
    views: list[rrb.View] = [_plot(signal_path(sensor, ch), f"{sensor} {ch}", layout.window)
                             for ch in layout.channels[sensor]]
    if layout.has_reference:
        views += [_plot(error_path(sensor, e), f"{sensor} {e} error", layout.window) for e in layout.estimates]
    return rrb.Vertical(*views, name=sensor)


def build_blueprint(layout: Layout) -> rrb.Blueprint:
    """A blueprint for ``layout`` (views only for entities the recording will hold)."""
    spatial: list[rrb.View] = []
    if layout.has_orientation:
        spatial.append(rrb.Spatial3DView(origin="/world", name="Sensor orientations"))
    if layout.has_body:
        spatial.append(rrb.Spatial3DView(origin="/body", name="Body"))
    left = rrb.Vertical(*spatial, rrb.TextLogView(origin="/events", name="Events"),
                        row_shares=[3] * len(spatial) + [1])
    sensors = rrb.Tabs(*[_sensor_tab(layout, s) for s in layout.sensors], name="Sensors")
    tabs: list[rrb.Container] = [rrb.Horizontal(left, sensors, column_shares=[2, 3], name="Trial")]
    if layout.has_reference and layout.estimates:
        tabs.append(rrb.Grid(*[_plot(f"/errors/{s}", f"{s} errors", layout.window) for s in layout.sensors],
                             name="Errors"))
    if layout.has_overview:
        over: list[rrb.View] = [_plot("/overview/coverage", "Coverage (gaps at 0)", layout.span)]
        for ch in ("acc", "gyr", "mag"):
            if any(ch in layout.channels[s] for s in layout.sensors):
                # Query expressions know no mid-path wildcard: every sensor's entity is listed.
                contents = [f"/overview/signals/{s}/{ch}_norm" for s in layout.sensors]
                over.append(_plot("/overview/signals", f"|{ch}| envelopes", layout.span, contents))
        if layout.has_reference and layout.estimates:
            for part in ("total", "heading", "inclination"):
                contents = [f"/overview/errors/{s}/{e}/{part}" for s in layout.sensors for e in layout.estimates]
                over.append(_plot("/overview/errors", f"{part.capitalize()} error envelopes [deg]", layout.span,
                                  contents))
        over.append(rrb.TextLogView(origin="/overview/gaps", name="Gaps (whole recording)"))
        tabs.append(rrb.Vertical(*over, name="Overview"))
    # Side panels start collapsed so the views get the room; the time panel keeps its time bar with the
    # full-rate window selected.  Paused: a following cursor would drag the plots to the newest data (the
    # overview's last minute of a long recording); paused, the Trial plots show the window and the Overview
    # plots the whole span.
    selection = None if layout.window is None else AbsoluteTimeRange(min=int(layout.window[0]),
                                                                      max=int(layout.window[1]))
    time_panel = rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="paused",
                               time_selection=selection)
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         time_panel)
