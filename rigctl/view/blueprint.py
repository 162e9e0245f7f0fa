"""The live view's layout in the rerun viewer: the operator's blueprint.

Short titles with the unit, one unit per panel, the legend in a corner of the panels with
several series (none where there is one), big readouts of gap, set point, supply pressure
and state on top, the film fields of one pad at their physical size with a colour scale,
the events as a table (kind, source, detail) and as a log, rig time (``t``) the timeline
the viewer opens on.
"""
from __future__ import annotations

from typing import Any

import rerun.blueprint as rrb

from rigctl.view.encoding import EVENTS_PATH, STATUS_PATH
from rigctl.view.film_map import PRESSURE_MAP, TEMPERATURE_MAP
from rigctl.view.readouts import EVENTS_TABLE_PATH, READOUT_PATH


def default_blueprint(sim: bool = True, film: bool = True, live_window_s: float | None = 10.0,
                      film_bounds_mm: tuple[list[float], list[float]] | None = None) -> Any:
    """The operator's layout: readouts and the gap large on the left, the rest beside it.

    ``live_window_s``: the time series show the last this many seconds before the time
    cursor (a scrolling window for the live view); None shows the whole recording.
    ``film_bounds_mm``: x and y ranges of the pad maps (mm), from the bearing's geometry.
    """
    kw: dict[str, Any] = {}
    if live_window_s is not None:
        kw["time_ranges"] = rrb.VisibleTimeRange(
            "t", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(live_window_s)),
            end=rrb.TimeRangeBoundary.cursor_relative())

    def ts(name: str, contents: list[str], legend: bool = False) -> Any:
        # The legend sits in a corner; a single series needs none (the title names it).
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents,
                                  plot_legend=rrb.PlotLegend(corner="LeftTop", visible=legend), **kw)

    gap = ts("Gap (µm)", ["gap/**"], legend=True)
    side = [
        ts("Gap error (µm)", ["error/**"]),
        ts("Supply pressure (kPa)", ["supply/**"]),
        ts("Valve (V)", ["valve/**"]),
        ts("PID terms (V)", ["pid/**"], legend=True),
        ts("Tilt (µrad)", ["disk/tilt_urad"], legend=True),
        ts("Runout (µm)", ["disk/runout_um"]),
        ts("Loop timing (µs)", ["timing/tick_us"], legend=True),
        ts("Missed ticks", ["timing/missed_ticks"]),
    ]
    if sim:
        side += [ts("Load, film force (N)", ["sim/force_N"], legend=True), ts("Power loss (W)", ["sim/power_loss_W"])]
    readout = rrb.TextDocumentView(name="Now", origin=READOUT_PATH)
    events = rrb.Tabs(
        rrb.DataframeView(name="Events", origin=EVENTS_TABLE_PATH, query=rrb.archetypes.DataframeQuery(
            timeline="t", auto_scroll=True,
            select=["t", *(f"{EVENTS_TABLE_PATH}:{c}" for c in ("kind", "source", "detail"))])),
        rrb.TextLogView(name="Event log", origin=EVENTS_PATH),
        rrb.TextLogView(name="Live view", origin=STATUS_PATH),
    )
    left: list[Any] = [readout, gap]
    shares = [1, 3]
    if film and sim:
        bounds = {} if film_bounds_mm is None else {
            "visual_bounds": rrb.VisualBounds2D(x_range=film_bounds_mm[0], y_range=film_bounds_mm[1])}
        left.append(rrb.Horizontal(rrb.Spatial2DView(name="Film pressure (kPa)", origin=PRESSURE_MAP, **bounds),
                                   rrb.Spatial2DView(name="Film temperature (°C)", origin=TEMPERATURE_MAP, **bounds)))
        shares.append(2)
    right = rrb.Vertical(rrb.Grid(*side, grid_columns=2), events, row_shares=[2, 1])
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[3, 2]),
        rrb.TimePanel(timeline="t", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
