"""The operator's numbers: big readouts of gap, set point, supply pressure and state, and the
events as a table (kind, source, detail).

Readouts are a markdown document (``readout``) logged every ``READOUT_EVERY_S`` of rig time
from the frames; the session state (idle, armed, running, tripped, stopped) comes from the
``state`` events, the mode and safety from the frames. The events table (``event_table``)
holds one row per event with ``kind``, ``source`` and ``detail`` columns beside the text log.
"""
from __future__ import annotations

import bisect
from typing import Any, Callable, Sequence

import numpy as np
import rerun as rr

from rigctl.control.frame import INDEX, Mode, SafetyState

READOUT_PATH = "readout"
EVENTS_TABLE_PATH = "event_table"
#: Rig time between two readouts, s.
READOUT_EVERY_S = 0.25

_FIELDS = ("t_s", "tick", "gap_m", "set_point_m", "supply_pressure_Pa", "mode", "safety")


class SessionStates:
    """The session state at any rig time, from the ``state`` events seen so far."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._state: list[str] = []

    def add(self, t_s: float, kind: str, detail: dict) -> None:
        if kind == "state" and "to" in detail:
            k = bisect.bisect_right(self._t, t_s)
            self._t.insert(k, float(t_s))
            self._state.insert(k, str(detail["to"]))

    def at(self, t_s: float) -> str:
        k = bisect.bisect_right(self._t, t_s)
        return self._state[k - 1] if k else ""


def readout_text(gap_m: float, set_point_m: float, supply_Pa: float, mode: int, safety: int, state: str) -> str:
    """The readout as markdown: the numbers large, units written out."""
    head = " · ".join(s for s in (state.upper(), Mode(int(mode)).label, f"safety {SafetyState(int(safety)).label}") if s)
    return (f"## gap {gap_m * 1e6:.2f} µm   ·   set point {set_point_m * 1e6:.2f} µm   ·   "
            f"supply {supply_Pa * 1e-3:.2f} kPa\n## {head}\n")


def send_readouts(rec: Any, column: Callable[[int], np.ndarray], n: int, states: SessionStates,
                  last_t: float) -> float:
    """Log a readout at every ``READOUT_EVERY_S`` of rig time after ``last_t`` (s) among ``n``
    frames given column-wise; returns the time of the last one logged (or ``last_t``)."""
    if n == 0:
        return last_t
    c = {name: np.asarray(column(INDEX[name])) for name in _FIELDS}
    t = c["t_s"].astype(np.float64)
    picks, nxt = [], last_t + READOUT_EVERY_S
    for k in range(n):
        if t[k] >= nxt or (last_t < 0 and not picks):
            picks.append(k)
            nxt = t[k] + READOUT_EVERY_S
    if not picks:
        return last_t
    texts = [readout_text(float(c["gap_m"][k]), float(c["set_point_m"][k]), float(c["supply_pressure_Pa"][k]),
                          int(c["mode"][k]), int(c["safety"][k]), states.at(float(t[k]))) for k in picks]
    idx = np.array(picks)
    rec.send_columns(READOUT_PATH,
                     indexes=[rr.TimeColumn("t", duration=t[idx]), rr.TimeColumn("tick", sequence=c["tick"][idx].astype(np.int64))],
                     columns=rr.TextDocument.columns(text=texts, media_type=["text/markdown"] * len(texts)))
    return float(t[picks[-1]])


def send_event_rows(rec: Any, events: Sequence[tuple[float, str, dict]], rate_hz: float) -> None:
    """One row per event in the events table: kind, source, detail (the rest, as text)."""
    for t_s, kind, detail in events:
        rest = {k: v for k, v in detail.items() if k != "source"}
        rec.set_time("t", duration=float(t_s))
        rec.set_time("tick", sequence=int(round(float(t_s) * rate_hz)))
        text = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rest.items())
        rec.log(EVENTS_TABLE_PATH, rr.AnyValues(kind=kind, source=str(detail.get("source", "loop")),
                                                detail=text[:200]))


class Readouts:
    """The readouts of one stream: the session states seen so far, the last readout's time."""

    def __init__(self) -> None:
        self.states = SessionStates()
        self.last_t = -1.0

    def events(self, events: Sequence[tuple[float, str, dict]]) -> None:
        for t_s, kind, detail in events:
            self.states.add(t_s, kind, detail)

    def frames(self, rec: Any, column: Callable[[int], np.ndarray], n: int) -> None:
        self.last_t = send_readouts(rec, column, n, self.states, self.last_t)
