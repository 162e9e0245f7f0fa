"""The operator's numbers: big readouts of gap, set point, supply pressure, state and the
trip's cause, and the events as a table (time, kind, source, detail).

Readouts are a markdown document (``readout``) logged every ``READOUT_EVERY_S`` of rig time
from the frames; the session state (idle, armed, running, tripped, stopped) and the trip's
cause come from the ``state`` and ``safety`` events, the mode and safety from the frames.
The events table (``event_table``) is a markdown document too, logged at every event: the
last :data:`TABLE_ROWS` events, the latest first, a line each with its whole detail (a table view of one
column per field would cut each to a few characters), so scrubbing the timeline shows the
events up to that time.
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


#: Events the table shows at a time: the latest ones.
TABLE_ROWS = 14


class SessionStates:
    """The session state and the trip's cause at any rig time, from the ``state`` and
    ``safety`` events seen so far."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._state: list[str] = []
        self._trip_t: list[float] = []
        self._trip: list[str] = []

    def add(self, t_s: float, kind: str, detail: dict) -> None:
        if kind == "state" and "to" in detail:
            k = bisect.bisect_right(self._t, t_s)
            self._t.insert(k, float(t_s))
            self._state.insert(k, str(detail["to"]))
        elif kind == "safety" and detail.get("to") == "tripped":
            k = bisect.bisect_right(self._trip_t, t_s)
            self._trip_t.insert(k, float(t_s))
            self._trip.insert(k, str(detail.get("reason") or detail.get("cause") or "tripped"))
        elif kind == "trip" and detail.get("reason"):
            k = bisect.bisect_right(self._trip_t, t_s)
            self._trip_t.insert(k, float(t_s))
            self._trip.insert(k, str(detail["reason"]))

    def at(self, t_s: float) -> str:
        k = bisect.bisect_right(self._t, t_s)
        return self._state[k - 1] if k else ""

    def trip_at(self, t_s: float) -> str:
        """Why the rig tripped last, at or before ``t_s`` ("" before any trip)."""
        k = bisect.bisect_right(self._trip_t, t_s)
        return self._trip[k - 1] if k else ""


def readout_text(gap_m: float, set_point_m: float, supply_Pa: float, mode: int, safety: int, state: str,
                 trip: str = "") -> str:
    """The readout as markdown: the numbers large, units written out; while tripped, why."""
    head = " · ".join(s for s in (state.upper(), Mode(int(mode)).label, f"safety {SafetyState(int(safety)).label}") if s)
    gap = "no estimate" if gap_m != gap_m else f"{gap_m * 1e6:.2f} µm"
    text = (f"## gap {gap}   ·   set point {set_point_m * 1e6:.2f} µm   ·   "
            f"supply {supply_Pa * 1e-3:.2f} kPa\n## {head}\n")
    if int(safety) == SafetyState.TRIPPED and trip:
        text += f"\n**tripped: {trip}**\n"
    return text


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
                          int(c["mode"][k]), int(c["safety"][k]), states.at(float(t[k])), states.trip_at(float(t[k])))
             for k in picks]
    idx = np.array(picks)
    rec.send_columns(READOUT_PATH,
                     indexes=[rr.TimeColumn("t", duration=t[idx]), rr.TimeColumn("tick", sequence=c["tick"][idx].astype(np.int64))],
                     columns=rr.TextDocument.columns(text=texts, media_type=["text/markdown"] * len(texts)))
    return float(t[picks[-1]])


def event_row(t_s: float, kind: str, detail: dict) -> str:
    """One event as a row of the markdown table: time, kind, source, detail (the rest)."""
    rest = {k: v for k, v in detail.items() if k != "source"}
    text = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rest.items())
    text = text.replace("|", "/").replace("\n", " ")
    if len(text) > 160:
        text = text[:157] + "..."
    return f"| {float(t_s):.4f} | **{kind}** | {detail.get('source', 'loop')} | {text} |"


def events_table(rows: Sequence[str]) -> str:
    """The markdown table of some event rows (in the order given: the latest first)."""
    return "| t (s) | kind | source | detail |\n|---:|---|---|---|\n" + "\n".join(rows) + "\n"


class EventTable:
    """The events table of one stream: the rows so far; at each event the latest
    :data:`TABLE_ROWS` of them as one document at the event's time."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, str]] = []

    def send(self, rec: Any, events: Sequence[tuple[float, str, dict]], rate_hz: float) -> None:
        if not events:
            return
        times, texts = [], []
        for t_s, kind, detail in sorted(events, key=lambda e: float(e[0])):
            bisect.insort(self.rows, (float(t_s), event_row(t_s, kind, detail)))
            k = bisect.bisect_right(self.rows, (float(t_s), "\uffff"))
            times.append(float(t_s))
            # The latest first: whatever the panel's height, the newest events show.
            texts.append(events_table([r for _, r in reversed(self.rows[max(0, k - TABLE_ROWS):k])]))
        t = np.array(times)
        rec.send_columns(EVENTS_TABLE_PATH,
                         indexes=[rr.TimeColumn("t", duration=t),
                                  rr.TimeColumn("tick", sequence=np.round(t * rate_hz).astype(np.int64))],
                         columns=rr.TextDocument.columns(text=texts, media_type=["text/markdown"] * len(texts)))


def send_event_rows(rec: Any, events: Sequence[tuple[float, str, dict]], rate_hz: float,
                    table: EventTable | None = None) -> None:
    """The events in the events table (``table``: the stream's, which keeps the rows so far)."""
    (table or EventTable()).send(rec, events, rate_hz)


class Readouts:
    """The readouts of one stream: the session states seen so far, the last readout's time."""

    def __init__(self) -> None:
        self.states = SessionStates()
        self.table = EventTable()
        self.last_t = -1.0

    def events(self, events: Sequence[tuple[float, str, dict]]) -> None:
        for t_s, kind, detail in events:
            self.states.add(t_s, kind, detail)

    def frames(self, rec: Any, column: Callable[[int], np.ndarray], n: int) -> None:
        self.last_t = send_readouts(rec, column, n, self.states, self.last_t)
