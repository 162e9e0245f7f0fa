"""How a session ends: the rig stopped when the recording fails, interrupts that cannot
cut the close short, and the safety figures every summary carries.

:class:`SessionWatch` sits between a run folder and its loop. When the run cannot record
any more (a full disk, a read-only folder, the writer thread stopped or stalled) it asks
the loop for a trip and a stop: the command is applied at the start of the next tick, so
the rig is in its safe state within one tick of the failure being found, and the failure
itself is found within one batch interval (the writer's next write). It keeps the latest
trip's cause, value and time from the loop's events and writes ``safety`` (the state at
the end), ``trips`` and, for a run that ended tripped, ``trip_cause``, ``trip_reason`` and
``trip_t_s`` into the summary, also for a run that was interrupted or ended by an error
(the loop then never returns its own summary).

:func:`~rigctl.interrupts.interrupts_once` (kept in a module of its own, which every command
line can load at no cost) turns the first SIGINT or SIGTERM into :class:`KeyboardInterrupt`
and only notes the later ones, so a second Ctrl-C a few milliseconds after the first cannot
abandon the recording without its end-of-stream marker or the rig outside its safe state.
"""
from __future__ import annotations

import logging
from typing import Any, Optional

from rigctl.control.frame import INDEX, EventKind, SafetyState, TripCause
from rigctl.data.run_folder import RunFolder
from rigctl.interrupts import interrupts_once  # noqa: F401 (the session's: rigctl.session.run imports it here)

log = logging.getLogger(__name__)

_I_SAFETY = INDEX["safety"]
#: The commands' source in the event log: the session's own code.
COMMAND_SOURCE = "python"


class SessionWatch:
    """Watches one session's run folder and loop (see the module docstring).

    Args:
        run: the session's run folder.
        stall_s: a writer that finishes no write for this long while frames wait has
            failed, s (on the recorder's clock).
    """

    def __init__(self, run: RunFolder, stall_s: float = 2.0) -> None:
        self.run = run
        self.stall_s = float(stall_s)
        self.loop: Any = None
        #: The latest trip (time, reason, cause, value, limit); a reset leaves it, but a
        #: run that ends untripped does not report it as its trip.
        self.trip: Optional[dict[str, Any]] = None
        self.trips = 0
        #: An oscillation that handed the rig to the passive bearing (time, reason).
        self.fallback: Optional[dict[str, Any]] = None
        self.stopped_for_recording: Optional[str] = None

    def attach(self, loop: Any) -> None:
        """Stop ``loop`` (trip, then stop) as soon as the run cannot record."""
        self.loop = loop
        self.run.add_failure_callback(self._recording_failed)

    def _recording_failed(self, reason: str) -> None:
        loop = self.loop
        if loop is None or self.stopped_for_recording is not None:
            return
        self.stopped_for_recording = reason
        # Both are commands of the loop's queue, safe from any thread: the next tick
        # drives the safe state, and the loop ends after it. Each on its own: a trip the
        # session state refuses (already tripped) must not keep the loop from stopping.
        for command in (lambda: loop.trip(f"recording failed: {reason}", source=COMMAND_SOURCE,
                                          cause=TripCause.RECORDING),
                        lambda: loop.stop(source=COMMAND_SOURCE)):
            try:
                command()
            except Exception as exc:  # noqa: BLE001 (CommandRefused, or a loop already ended)
                log.error("recording failed, and the loop refused a command: %s", exc)

    def on_event(self, t_s: float, kind: Any, detail: dict) -> None:
        """The loop's events: keeps the latest trip (time, cause, value, limit) and counts them."""
        try:
            k = EventKind.parse(kind)
        except ValueError:
            return
        if k == EventKind.SAFETY and detail.get("to") == SafetyState.TRIPPED.label:
            self.trips += 1
            self.trip = {"t_s": float(t_s), "reason": detail.get("reason"), "cause": detail.get("cause"),
                         "value": detail.get("value"), "limit": detail.get("limit")}
        elif k == EventKind.OSCILLATION and self.fallback is None:
            self.fallback = {"t_s": float(t_s), "reason": detail.get("reason")}

    def progress(self, tick: int, t_s: float) -> None:
        """Called on the loop thread every progress interval: a stalled writer fails the run."""
        self.run.health(self.stall_s)

    def safety_figures(self, loop_summary: Optional[dict] = None) -> dict[str, Any]:
        """For the summary: ``safety`` (the state at the end), ``trips`` (how many), and for a
        run that ended tripped ``trip_cause``, ``trip_reason``, ``trip_t_s`` (and the tripping
        value and limit when the loop gives them); None for a run that did not."""
        state = None
        if loop_summary is not None:
            state = loop_summary.get("safety")
        if state is None and self.loop is not None:
            frame = getattr(self.loop, "last_frame", None)
            if frame is not None:
                state = SafetyState(int(frame[_I_SAFETY])).label
        trip = self.trip
        if state is None and trip is not None:
            state = SafetyState.TRIPPED.label
        out: dict[str, Any] = {"safety": state, "trips": self.trips, "trip_cause": None, "trip_reason": None,
                               "trip_t_s": None}
        if self.fallback is not None:
            out["fell_back_to_passive"] = dict(self.fallback)
        if state != SafetyState.TRIPPED.label:
            return out
        t, ls = trip or {}, loop_summary or {}
        out["trip_cause"] = ls.get("trip_cause") or t.get("cause") or t.get("reason") or ls.get("safety_reason")
        out["trip_reason"] = t.get("reason") or ls.get("safety_reason")
        out["trip_t_s"] = t.get("t_s")
        for k in ("value", "limit"):
            if t.get(k) is not None:
                out[f"trip_{k}"] = t[k]
        return out
