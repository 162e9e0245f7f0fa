"""Checked command words (:mod:`rigctl.operator.words`) to a loop's commands, and the
session's status as plain JSON.

Every source that speaks in words (the control socket, and through it ``rigctl ctl`` and
the console) goes through :func:`submit`: the loop's command methods with the source, so
each meets the same state checks. :func:`submit` never waits: it returns the command's
:class:`~rigctl.control.commands.Ticket`, which the loop settles at the start of a tick;
:func:`answer` turns a settled (or still queued) ticket into the reply. :func:`execute`
is both in one call, waiting, for a caller with a thread to spare (Python, a test).
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from drivers.backends.sim_faults import fault_from_keys
from rigctl.control.commands import Ticket
from rigctl.control.frame import INDEX, SafetyState, TripCause
from rigctl.control.states import CommandRefused
from rigctl.operator.words import Command, WordError, parse

#: How long :func:`execute` waits for the loop to drain a command, s (a loop that is not
#: ticking, or a real clock far behind, answers "queued").
WAIT_S = 2.0

_STATUS_FIELDS = {"tick": "tick", "t_s": "t_s", "set_point_m": "set_point_m", "gap_m": "gap_m",
                  "error_m": "error_m", "sensor_ok": "sensor_ok", "supply_pressure_Pa": "supply_pressure_Pa",
                  "valve_voltage_V": "valve_voltage_V", "missed_ticks": "missed_ticks",
                  "lateness_s": "lateness_s", "power_loss_W": "power_loss_W"}
_I_SAFETY, _I_CAUSE, _I_PUMP = INDEX["safety"], INDEX["trip_cause"], INDEX["pump_on"]
_I_PROBES = [INDEX[f"gap_{i}_m"] for i in range(1, 5)]


def submit(loop: Any, command: Command, source: str) -> Ticket:
    """Send ``command`` (not a query) to ``loop`` with ``source``; its ticket, at once.

    Raises :class:`~rigctl.control.states.CommandRefused` when the session state refuses it
    now, ValueError (naming the value and what is allowed) when the loop does not allow
    the value, :class:`WordError` for a fault the simulated rig does not know."""
    w, v = command.word, command.values
    if w == "set-point":
        return loop.set_set_point(v[0], source=source)
    if w == "ramp":
        return loop.set_set_point(v[0], v[1], source=source)
    if w == "mode":
        return loop.set_mode(v[0], source=source)
    if w == "valve":
        return loop.set_manual_voltage(v[0], source=source)
    if w == "pump":
        return loop.set_pump(v[0], source=source)
    if w == "gains":
        return loop.set_gains(*v, source=source)
    if w == "mark":
        return loop.mark(v[0], source=source)
    if w == "trip":
        return loop.trip(v[0], source=source)
    if w == "fault":
        try:
            fault_from_keys(v[0])
        except ValueError as e:
            raise WordError(f"fault: {e}") from None
        return loop.inject_fault(v[0], source=source)
    method = {"reset": "reset_safety", "disarm": "disarm", "stop": "stop"}.get(w)
    if method is None:
        raise WordError(f"{w!r} is not a command to the loop")
    return getattr(loop, method)(source=source)


def refused(word: str, error: BaseException) -> dict[str, Any]:
    """The reply to a command refused before it was queued (by :func:`submit`)."""
    if isinstance(error, (CommandRefused, WordError)):
        return {"ok": False, "command": word, "error": str(error)}
    return {"ok": False, "command": word, "error": f"{word}: {error}"}  # the loop's own check


def answer(word: str, ticket: Ticket, waited_s: float) -> dict[str, Any]:
    """The reply for a queued command: applied, refused by the loop, or still queued."""
    if ticket.accepted is None:
        return {"ok": True, "command": word, "queued": True,
                "note": f"queued; not applied within {waited_s:g} s (is the loop ticking?)"}
    if not ticket.accepted:
        return {"ok": False, "command": word, "error": f"{word} refused: {ticket.reason}", "t_s": ticket.t_s}
    return {"ok": True, "command": word, "t_s": ticket.t_s}


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def status(loop: Any, run_name: str = "") -> dict[str, Any]:
    """The session's state and latest frame, SI (NaN as None so that it is plain JSON)."""
    f = loop.last_frame
    out: dict[str, Any] = {"run": run_name, "state": loop.state, "mode": loop.mode,
                           "law": getattr(getattr(loop, "law", None), "label", None),
                           "safety": None, "safety_reason": loop.safety.reason, "trip_cause": None}
    if f is None:
        out.update({k: None for k in _STATUS_FIELDS})
        out.update(probes_m=[None] * 4, pump_on=None)
        return out
    out.update({k: _finite(f[INDEX[name]]) for k, name in _STATUS_FIELDS.items()})
    safety = SafetyState(int(f[_I_SAFETY]))
    out["safety"] = safety.label
    if safety == SafetyState.TRIPPED:
        out["trip_cause"] = TripCause(int(f[_I_CAUSE])).label
    out["probes_m"] = [_finite(f[i]) for i in _I_PROBES]
    out["pump_on"] = bool(f[_I_PUMP])
    return out


def execute(loop: Any, argv: Sequence[str], source: str, run_name: str = "",
            wait_s: float = WAIT_S) -> dict[str, Any]:
    """Run one command given as words and wait for the loop (at most ``wait_s``, s); the
    reply as a plain dict (``ok``, and ``error`` or details). ``events`` is the socket's
    (:class:`rigctl.operator.control_socket.ControlServer`): here it is refused."""
    try:
        command = parse(argv)
    except WordError as e:
        return {"ok": False, "error": str(e)}
    if command.word == "status":
        return {"ok": True, "status": status(loop, run_name)}
    if command.word == "events":
        return {"ok": False, "command": "events", "error": "events: only a session's control socket keeps them"}
    try:
        ticket = submit(loop, command, source)
    except ValueError as e:  # CommandRefused and WordError are ValueErrors too
        return refused(command.word, e)
    ticket.wait(wait_s)
    return answer(command.word, ticket, wait_s)
