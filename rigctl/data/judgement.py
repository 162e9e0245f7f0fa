"""What a run's summary says of its course and over which part it judges the gap.

A session's summary lists every session state, mode and set point the run had, with the
time each began (``states``, ``modes``, ``set_points_m``: ``[t_s, value]`` pairs, from its
events), and ends with the ones it ended in (``mode``, ``set_point_m``). The gap's figures
and verdict (:mod:`rigctl.data.verdict`) are over the judged part of the run:

* a plan's steady part, when the plan marks one (``do = "steady"``, ``on = true`` to
  ``on = false``, or to the end): never its lift-off or its shut-down;
* else from ``loop.settle_s`` after the last change of what the loop drives (a mode, a set
  point, the start of running out of armed or after a reset; with none: from ``settle_s``),
  to the end: a trip is inside the part judged, not the start of another.

The statistics of the frame stream (:class:`~rigctl.data.stats.RunStats`) take every frame
from ``settle_s`` on; when the judged part is another one, its figures are computed again
from the recording over that part (:func:`figures_over`).
"""
from __future__ import annotations

import math
import os
from typing import Any, Iterable, Optional

import numpy as np

from rigctl.control.frame import DTYPE
from rigctl.data.reading import read_recording
from rigctl.data.stats import RunStats

#: The columns :func:`figures_over` reads.
_COLUMNS = ("t_s", "tick", "gap_m", "error_m", "true_gap_m", "power_loss_W", "lateness_s", "compute_s",
            "missed_ticks")
#: Event kinds that change what the loop does.
_CHANGES = ("mode", "set_point", "state")


class Course:
    """A session's course, gathered from its events as they come (``on_event``)."""

    def __init__(self) -> None:
        self.states: list[list[Any]] = []
        self.modes: list[list[Any]] = []
        self.set_points: list[list[Any]] = []
        self.steady: list[tuple[float, bool]] = []   # plan marks: (t_s, on)
        self.last_change_s = 0.0

    def on_event(self, t_s: float, kind: str, detail: dict) -> None:
        """One event of the loop (kinds as the event log writes them)."""
        t = float(t_s)
        if kind == "start":
            if detail.get("mode") is not None and not self.modes:
                self.modes.append([t, detail["mode"]])
            if detail.get("set_point_m") is not None and not self.set_points:
                self.set_points.append([t, float(detail["set_point_m"])])
        elif kind == "state":
            self.states.append([t, detail.get("to")])
        elif kind == "mode":
            if not detail.get("applies_at"):
                self.modes.append([t, detail.get("to")])
        elif kind == "set_point":
            self.set_points.append([t, float(detail.get("set_point_m", math.nan))])
        elif kind == "plan" and detail.get("do") == "steady" and detail.get("status") == "done":
            self.steady.append((t, bool(detail.get("on", True))))
        # A change of what the loop drives: a mode, a set point, the start of running (out of
        # armed, or a reset). A trip or a stop is not: the part judged goes on through it.
        if kind in _CHANGES and not (kind == "state" and detail.get("to") != "running") \
                and not detail.get("applies_at"):
            self.last_change_s = t

    def windows(self, settle_s: float) -> tuple[Optional[list[tuple[float, float]]], str]:
        """The judged part: (start, end) pairs of rig time, s (None: from ``settle_s`` on,
        what the stream's statistics already cover), and its description."""
        if self.steady:
            out: list[tuple[float, float]] = []
            # A plan that only ends the steady part (a shut-down plan on its own): it began
            # settle_s into the run.
            start: Optional[float] = None if self.steady[0][1] else settle_s
            for t, on in self.steady:
                if on and start is None:
                    start = t
                elif not on and start is not None:
                    out.append((start, t))
                    start = None
            if start is not None:
                out.append((start, math.inf))
            text = ", ".join(f"{a:.2f}..{'the end' if math.isinf(b) else f'{b:.2f} s'}" for a, b in out)
            return out, f"the plan's steady part ({text or 'empty'})"
        start = self.last_change_s + settle_s
        if self.last_change_s <= 0.0:
            return None, f"the frames from {settle_s:g} s (loop.settle_s)"
        return [(start, math.inf)], (f"the frames from {start:.2f} s (loop.settle_s after the last change of "
                                     f"mode, set point or running, at {self.last_change_s:.2f} s)")

    def figures(self) -> dict[str, Any]:
        """``states``, ``modes``, ``set_points_m`` and the ones the run ended in."""
        out: dict[str, Any] = {"states": self.states, "modes": self.modes, "set_points_m": self.set_points}
        if self.modes:
            out["mode"] = self.modes[-1][1]
        if self.set_points:
            out["set_point_m"] = self.set_points[-1][1]
        return out


def figures_over(run_path: str | os.PathLike, windows: Iterable[tuple[float, float]], rate_hz: float,
                 settle_s: float) -> dict[str, Any]:
    """The statistics' gap, oscillation and power figures of a recorded run over ``windows``
    (the judged part), from its recording."""
    table = read_recording(run_path).select(list(_COLUMNS))
    stats = RunStats(rate_hz, settle_s=settle_s, windows=list(windows))
    rows = np.zeros(table.num_rows, dtype=DTYPE)
    for name in _COLUMNS:
        rows[name] = table.column(name).to_numpy()
    stats.add(rows)
    r = stats.result()
    keys = ("steady_frames", "gap_missing_frames", "gap_mean_m", "gap_rms_error_m", "gap_mean_error_m",
            "gap_peak_to_peak_m", "true_gap_peak_to_peak_m", "power_loss_mean_W")
    return {k: r[k] for k in keys}


def _spans(items: list[tuple[float, str]]) -> str:
    """``"a 0.00..1.00 s, b 1.00 s..the end"`` of (start, label) items, a label repeated once."""
    merged: list[tuple[float, str]] = []
    for t, label in items:
        if merged and merged[-1][0] == t:
            merged.pop()  # two changes on one tick (running, then manual): the last is what ran
        if not merged or merged[-1][1] != label:
            merged.append((t, label))
    parts = []
    for i, (t, label) in enumerate(merged):
        end = f"{merged[i + 1][0]:.2f} s" if i + 1 < len(merged) else "the end"
        parts.append(f"{label} {t:.2f}..{end}")
    return ", ".join(parts)


def _pairs(v: Any) -> list[tuple[float, Any]]:
    return [(float(p[0]), p[1]) for p in v if isinstance(p, list) and len(p) == 2
            and isinstance(p[0], (int, float))] if isinstance(v, list) else []


def describe_course(summary: dict[str, Any]) -> tuple[str, str]:
    """The summary's course in words: what drove the valve when (the mode while running, the
    session state otherwise: ``"armed 0.00..0.20 s, manual 0.20..0.43 s, active 0.43 s..the end"``),
    and the set points (``"92.000 um 0.38..0.93 s, 99.000 um 0.93..the end"``)."""
    timeline = sorted([(t, "state", v) for t, v in _pairs(summary.get("states"))]
                      + [(t, "mode", v) for t, v in _pairs(summary.get("modes"))], key=lambda x: x[0])
    state, mode, items = "running", None, []
    for t, kind, v in timeline:
        if kind == "state":
            if v == "stopped":
                continue
            state = v
        else:
            mode = v
        label = mode if state == "running" else state
        if label is not None:
            items.append((t, str(label)))
    sps = [(t, f"{v * 1e6:.3f} um") for t, v in _pairs(summary.get("set_points_m")) if isinstance(v, (int, float))]
    return _spans(items), _spans(sps)
