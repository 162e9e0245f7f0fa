"""The live view's layout in the rerun viewer: the operator's blueprint.

Short titles with the unit, one unit per panel; no legend over the traces: a panel with
several series names their colours in its title (the colours are set, not the viewer's
choice: :data:`rigctl.view.encoding.COLORS`); big readouts of gap, set point, supply
pressure, state and the trip's cause on top; the film fields of one pad at their physical
size with a colour scale; the panels few and tall enough for their axes to carry several
labels, the rarely read ones (timing, the disk) in tabs beside the events; the events as
a table a line wide (time, kind, source, detail) and as a log; rig time (``t``) the
timeline the viewer opens on.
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

    def ts(name: str, contents: list[str]) -> Any:
        # No legend: it would sit over the traces; the title names the colours instead.
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents,
                                  plot_legend=rrb.PlotLegend(visible=False), **kw)

    gap = ts("Gap (µm): estimate white · set point yellow · probes blue"
             + (" · true gap orange" if sim else ""), ["gap/**"])
    side = [
        ts("Gap error (µm)", ["error/**"]),
        ts("Supply pressure (kPa)", ["supply/**"]),
        ts("Valve (V)", ["valve/**"]),
        ts("Friction power loss (W)", ["sim/power_loss_W"]) if sim else ts("Lateness (µs)", ["timing/lateness_us"]),
    ]
    law = ts("Law (V): gap blue · offset orange · rate green", ["pid/**"])
    readout = rrb.TextDocumentView(name="Now", origin=READOUT_PATH)
    rest = [rrb.TextDocumentView(name="Events", origin=EVENTS_TABLE_PATH), law,
            rrb.TextLogView(name="Event log", origin=EVENTS_PATH)]
    if sim:
        rest.append(ts("Load red · film green (N)", ["sim/force_N"]))
    rest += [ts("Lateness (µs)", ["timing/lateness_us"]), ts("Compute (µs)", ["timing/compute_us"]),
             ts("Missed ticks", ["timing/missed_ticks"]), ts("Tilt (µrad): x blue · y orange", ["disk/tilt_urad"]),
             ts("Runout (µm)", ["disk/runout_um"]), rrb.TextLogView(name="Live view", origin=STATUS_PATH)]
    events = rrb.Tabs(*rest)
    left: list[Any] = [readout, gap]
    shares = [1.3, 3]
    if film and sim:
        bounds = {} if film_bounds_mm is None else {
            "visual_bounds": rrb.VisualBounds2D(x_range=film_bounds_mm[0], y_range=film_bounds_mm[1])}
        left.append(rrb.Horizontal(rrb.Spatial2DView(name="Film pressure (kPa)", origin=PRESSURE_MAP, **bounds),
                                   rrb.Spatial2DView(name="Film temperature (°C)", origin=TEMPERATURE_MAP, **bounds)))
        shares.append(2)
    right = rrb.Vertical(rrb.Grid(*side, grid_columns=2), events, row_shares=[5, 3])
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=shares), right, column_shares=[3, 2]),
        rrb.TimePanel(timeline="t", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
