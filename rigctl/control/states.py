"""Session states, in the manner of ros2_control's lifecycle: which command each allows.

::

    idle --open--> armed --mode--> running [active | passive | manual]
                     ^  <-disarm--    |
                     |                | interlock or trip
                     +---- reset -- tripped      (reset returns to the state it interrupted)
    any state but stopped --stop--> stopped

* ``idle``: the loop exists, the rig is not open; nothing is driven.
* ``armed``: the rig is open; the probes, pressure and temperature are read, shown and
  recorded; the outputs are held in the rig's safe state; the interlocks are not
  evaluated (nothing is driven for them to stop), an operator trip still latches.
* ``running``: the control mode (active, passive or manual) drives the valve and the pump.
* ``tripped``: the safe state, latched until ``reset``; a ``mode``, ``manual_voltage`` or
  ``pump`` command meanwhile drives nothing: it is what the reset applies. The reset
  resumes from the safe command (active mode takes over from the safe voltage, manual mode
  holds it), never from the command that tripped, unless the operator chose otherwise.
* ``stopped``: the end; nothing is driven and nothing is accepted.

This module is pure (no clock, no thread, no rig): the loop asks it, at the start of a
tick when it drains its command queue, whether a command is allowed and which state
follows. Command names are the event kinds of :class:`rigctl.control.frame.EventKind`.
"""
from __future__ import annotations

from enum import IntEnum


class SessionState(IntEnum):
    """The session's lifecycle state; :attr:`label` is its name in events and status."""

    IDLE = 0
    ARMED = 1
    RUNNING = 2
    TRIPPED = 3
    STOPPED = 4

    @property
    def label(self) -> str:
        return self.name.lower()


IDLE, ARMED, RUNNING, TRIPPED, STOPPED = (SessionState.IDLE, SessionState.ARMED, SessionState.RUNNING,
                                          SessionState.TRIPPED, SessionState.STOPPED)

#: Operator commands, by their event kind label.
COMMANDS = ("set_point", "mode", "manual_voltage", "gains", "pump", "reset", "trip", "mark",
            "disarm", "stop", "inject")

# Why a command is refused in a state ({state} and {reason} are filled in). A command
# missing from a state's row is allowed there.
_REFUSALS: dict[SessionState, dict[str, str]] = {
    IDLE: {c: "idle: the session has not started" for c in COMMANDS if c != "stop"},
    ARMED: {
        "pump": "armed: the outputs are held safe; start running first (mode passive|manual|active)",
        "reset": "armed: nothing is tripped",
        "disarm": "armed already",
    },
    RUNNING: {
        "reset": "running: nothing is tripped",
    },
    # A tripped session takes mode, manual_voltage and pump as the choice its reset applies
    # (nothing is driven until then): so the operator can lower the voltage first.
    TRIPPED: {
        "disarm": "tripped ({reason}): reset first",
    },
    STOPPED: {c: "stopped: the session has ended" for c in COMMANDS},
}


class CommandRefused(ValueError):
    """A command the session's state does not allow; the message says why."""


def refusal(state: SessionState, command: str, trip_reason: str = "") -> str | None:
    """Why ``command`` is refused in ``state``, or None when it is allowed.

    Raises ValueError for a command name that is not one of :data:`COMMANDS`.
    """
    if command not in COMMANDS:
        raise ValueError(f"command {command!r}; allowed: {', '.join(COMMANDS)}")
    why = _REFUSALS[state].get(command)
    return None if why is None else why.format(state=state.label, reason=trip_reason or "latched")


def after(state: SessionState, command: str, resume: SessionState = RUNNING) -> SessionState:
    """The state an allowed ``command`` leads to from ``state``.

    ``resume`` is the state a trip interrupted (where ``reset`` returns). A trip of a
    tripped session stays tripped; every other command leaves the state as it is.
    """
    if command == "stop":
        return STOPPED
    if command == "mode" and state == ARMED:
        return RUNNING
    if command == "disarm" and state == RUNNING:
        return ARMED
    if command == "trip" and state in (ARMED, RUNNING):
        return TRIPPED
    if command == "reset" and state == TRIPPED:
        return resume if resume in (ARMED, RUNNING) else ARMED
    return state


def tripped_by_interlock(state: SessionState) -> SessionState:
    """The state after an interlock trips: only a running session is watched by them."""
    return TRIPPED if state == RUNNING else state
