"""The live view's layout in the rerun viewer: the operator's blueprint."""
from __future__ import annotations

from typing import Any

import rerun.blueprint as rrb

from rigctl.view.encoding import EVENTS_PATH, FILM_PRESSURE_PATH, FILM_TEMPERATURE_PATH


def default_blueprint(sim: bool = True, film: bool = True, live_window_s: float | None = 10.0) -> Any:
    """The operator's layout: gap vs set point large on the left, the rest beside it.

    ``live_window_s``: the time series show the last this many seconds before the time
    cursor (a scrolling window for the live view); None shows the whole recording.
    """
    kw: dict[str, Any] = {}
    if live_window_s is not None:
        kw["time_ranges"] = rrb.VisibleTimeRange(
            "t", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(live_window_s)),
            end=rrb.TimeRangeBoundary.cursor_relative())

    def ts(name: str, contents: Any) -> Any:
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents, **kw)

    gap = ts("Gap vs set point (um)", ["gap/**"])
    side = [
        ts("Error (um)", ["error/**"]),
        ts("Supply pressure (kPa)", ["supply/**"]),
        ts("Valve voltage (V)", ["valve/**"]),
        ts("PID terms (V)", ["pid/**"]),
        ts("Disk tilt (urad) and runout (um)", ["disk/**"]),
        ts("Loop timing (us) and missed ticks", ["timing/**"]),
    ]
    if sim:
        side.append(ts("Simulated rig: load, film force (N), power loss (W)", ["sim/**"]))
    bottom: list[Any] = [rrb.TextLogView(name="Events", origin=EVENTS_PATH),
                         rrb.TextLogView(name="Live view", origin="liveview")]
    if film and sim:
        bottom = [rrb.TensorView(name="Film pressure (kPa)", origin=FILM_PRESSURE_PATH),
                  rrb.TensorView(name="Film temperature (deg C)", origin=FILM_TEMPERATURE_PATH)] + bottom
    left = rrb.Vertical(gap, rrb.Horizontal(*bottom), row_shares=[3, 1])
    right = rrb.Grid(*side, grid_columns=2)
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=False)
