"""The blueprint attached to every ``.rrd``: where each view sits.

Tabs, left to right:

* **Trial** — the 3-D sensor boxes (one row per source, a colour legend) and the stick figures, the event
  log, and one tab per sensor stacking acc, gyr, mag and the estimators' total error;
* **Errors** — one panel per sensor with every estimator's total error, each estimator in its own colour
  (the same as its boxes and figure): "which estimator is worse on this sensor" at a glance;
* **Error split** — the same per sensor, split into heading and inclination error;
* **Overview** — the whole span: an *All sensors* tab (coverage, magnitude envelopes, gap and event log) and
  one tab per sensor (coverage with its event bars, magnitude envelopes, the estimators' total-error
  envelopes).

Views name their origin entities from :mod:`toolkit.view.signals`, :mod:`~toolkit.view.error_timelines`,
:mod:`~toolkit.view.orientation` and :mod:`~toolkit.view.overview`.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import rerun as rr
import rerun.blueprint as rrb
from rerun.encodings import AbsoluteTimeRange

from toolkit.view.body import body_eye
from toolkit.view.error_timelines import error_path
from toolkit.view.orientation import world_eye
from toolkit.view.overview import ALL_SENSORS
from toolkit.view.signals import signal_path
from toolkit.view.timeline import TIMELINE

TAB_NAMES = ("Trial", "Errors", "Error split", "Overview")

PAUSED = {"play_state": "paused"} if "play_state" in inspect.signature(rrb.TimePanel.__init__).parameters else {}
"""The time panel's paused start where the blueprint can say it (rerun-sdk up to 0.45; 0.46's TimePanel has no
play state: it became a setting of the running viewer)."""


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
    labels: dict[str, str] = field(default_factory=dict)
    """Sensor -> its name in panel titles (``pelvis (00B42279)``)."""
    sources: list[str] = field(default_factory=list)
    """Orientation sources in display order (the reference first): rows of the 3-D grid."""
    event_paths: list[str] = field(default_factory=list)
    """Overview event entities (``/overview/events/<sensor|all>/<track>``)."""
    active_tab: str | None = None
    envelope_s: float | None = None
    """Bin of the full-resolution window's envelopes (s); None: the window is at full rate."""

    def label(self, sensor: str) -> str:
        return self.labels.get(sensor, sensor)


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


def _resolution(layout: Layout) -> str:
    return "" if layout.envelope_s is None else f" ({layout.envelope_s:g}-s min / mean / max)"


def _errors(layout: Layout, sensor: str, part: str) -> list[str]:
    return [error_path(sensor, e, part) for e in layout.estimates]


def _sensor_tab(layout: Layout, sensor: str) -> rrb.Vertical:
    views: list[rrb.View] = [_plot(signal_path(sensor, ch), f"{layout.label(sensor)} {ch}{_resolution(layout)}",
                                   layout.window) for ch in layout.channels[sensor]]
    if layout.has_reference and layout.estimates:
        views.append(_plot(f"/errors/{sensor}", f"{layout.label(sensor)} total error [deg]{_resolution(layout)}",
                           layout.window, _errors(layout, sensor, "total")))
    return rrb.Vertical(*views, name=layout.label(sensor))


def _overview_sensor_tab(layout: Layout, sensor: str) -> rrb.Vertical:
    events = [p for p in layout.event_paths if p.split("/")[3] in (sensor, ALL_SENSORS)]
    name = layout.label(sensor)
    views: list[rrb.View] = [_plot("/overview", f"{name}: coverage (gaps at 0) and events", layout.span,
                                   [f"/overview/coverage/{sensor}", *events])]
    for ch in layout.channels[sensor]:
        views.append(_plot(f"/overview/signals/{sensor}", f"{name}: |{ch}| min / mean / max", layout.span,
                           [f"/overview/signals/{sensor}/{ch}_norm"]))
    if layout.has_reference and layout.estimates:
        views.append(_plot(f"/overview/errors/{sensor}", f"{name}: total error min / mean / max [deg]",
                           layout.span, [f"/overview/errors/{sensor}/{e}/total" for e in layout.estimates]))
    shares = [1.0] * len(views)
    if layout.has_reference and layout.estimates:
        shares[-1] = 2.5  # the question the tab answers: which estimator is worse, when
    return rrb.Vertical(*views, row_shares=shares, name=name)


def _overview(layout: Layout) -> rrb.Tabs:
    views: list[rrb.View] = [_plot("/overview", "Coverage (gaps at 0) and events", layout.span,
                                   ["/overview/coverage/**", *layout.event_paths])]
    for ch in ("acc", "gyr", "mag"):
        if any(ch in layout.channels[s] for s in layout.sensors):
            # Query expressions know no mid-path wildcard: every sensor's entity is listed.
            contents = [f"/overview/signals/{s}/{ch}_norm" for s in layout.sensors]
            views.append(_plot("/overview/signals", f"|{ch}| envelopes, all sensors", layout.span, contents))
    log = rrb.TextLogView(origin="/", contents=["/overview/gaps/**", "/events/**", "- /events/gaps"],
                          name="Gaps and events (whole recording)")
    every = rrb.Horizontal(rrb.Vertical(*views), log, column_shares=[3, 1], name="All sensors")
    return rrb.Tabs(every, *[_overview_sensor_tab(layout, s) for s in layout.sensors], name="Overview")


def _error_grid(layout: Layout, parts: tuple[str, ...], name: str) -> rrb.Grid:
    cells: list[rrb.Container | rrb.View] = []
    for s in layout.sensors:
        plots = [_plot(f"/errors/{s}", f"{layout.label(s)} {p} error [deg]{_resolution(layout)}", layout.window,
                       _errors(layout, s, p)) for p in parts]
        cells.append(plots[0] if len(plots) == 1 else rrb.Vertical(*plots, name=layout.label(s)))
    return rrb.Grid(*cells, name=name)


def build_blueprint(layout: Layout) -> rrb.Blueprint:
    """A blueprint for ``layout`` (views only for entities the recording will hold)."""
    spatial: list[rrb.View] = []
    if layout.has_orientation:
        spatial.append(rrb.Spatial3DView(origin="/world", name="Sensor orientations (rows: sources, legend left)",
                                         eye_controls=world_eye(len(layout.sensors), len(layout.sources))))
    if layout.has_body:
        spatial.append(rrb.Spatial3DView(origin="/body", name="Body", eye_controls=body_eye(len(layout.sources))))
    left = rrb.Vertical(*spatial, rrb.TextLogView(origin="/events", name="Events"),
                        row_shares=[3] * len(spatial) + [1])
    sensors = rrb.Tabs(*[_sensor_tab(layout, s) for s in layout.sensors], name="Sensors")
    tabs: list[rrb.Container] = [rrb.Horizontal(left, sensors, column_shares=[2, 3], name="Trial")]
    if layout.has_reference and layout.estimates:
        tabs.append(_error_grid(layout, ("total",), "Errors"))
        tabs.append(_error_grid(layout, ("heading", "inclination"), "Error split"))
    if layout.has_overview:
        tabs.append(_overview(layout))
    # Side panels start collapsed so the views get the room; the time panel keeps its time bar with the
    # full-rate window selected.  Paused: a following cursor would drag the plots to the newest data (the
    # overview's last minute of a long recording); paused, the Trial plots show the window and the Overview
    # plots the whole span.
    selection = None if layout.window is None else AbsoluteTimeRange(min=int(layout.window[0]),
                                                                      max=int(layout.window[1]))
    time_panel = rrb.TimePanel(state="collapsed", timeline=TIMELINE, time_selection=selection, **PAUSED)
    names = [t.name for t in tabs]
    active = names.index(layout.active_tab) if layout.active_tab in names else None  # by index: names only
    # match views, not containers
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), time_panel)
