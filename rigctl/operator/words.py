"""Operator commands as words (``set-point 90e-6``, ``pump on``): parsed, checked and sent.

One vocabulary for the control socket, ``rigctl ctl`` and the console; every word goes to
the loop's command methods with its source, so every path meets the same state checks.

=============================  =====================================================
words                          loop command
=============================  =====================================================
``status``                     (no command: the latest frame and the state, as JSON)
``set-point M``                ``set_set_point(M)`` (a step; the ramp rate is kept)
``ramp M RATE``                ``set_set_point(M, RATE)``: to M metres at RATE m/s
``mode active|passive|manual`` ``set_mode``
``valve V``                    ``set_manual_voltage(V)`` (what manual mode applies)
``pump on|off``                ``set_pump``
``gains KP KI KD``             ``set_gains`` (V/mm, V/(mm s), V s/mm)
``mark TEXT...``               ``mark``
``trip [REASON...]``           ``trip``
``reset``                      ``reset_safety``
``disarm``                     ``disarm`` (running -> armed)
``stop``                       ``stop``
``fault KIND [KEY=VALUE...]``  ``inject_fault``: the simulated rig's fault of a
                               ``[[sim.faults]]`` table (its kinds and keys); without
                               ``start_s``, from the tick that applies it
=============================  =====================================================
"""
from __future__ import annotations

import math
from typing import Any, Callable

from drivers.backends.sim_faults import FAULT_KINDS, fault_from_keys
from rigctl.control.commands import Ticket
from rigctl.control.frame import INDEX, Mode, SafetyState
from rigctl.control.states import CommandRefused

#: Words and their argument synopsis (for errors and help).
USAGE: dict[str, str] = {
    "status": "status",
    "set-point": "set-point M",
    "ramp": "ramp M RATE_M_PER_S",
    "mode": "mode active|passive|manual",
    "valve": "valve V",
    "pump": "pump on|off",
    "gains": "gains KP KI KD",
    "mark": "mark TEXT",
    "trip": "trip [REASON]",
    "reset": "reset",
    "disarm": "disarm",
    "stop": "stop",
    "fault": "fault KIND [KEY=VALUE ...]",
}

#: How long a caller waits for the loop to drain a command, s (a loop that is not
#: ticking, or a real clock far behind, answers "queued").
WAIT_S = 2.0


class WordError(ValueError):
    """Words that do not make a command; the message names the word, the value and the form."""


def _number(word: str, text: str, unit: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise WordError(f"{word}: {text!r} is not a number of {unit}") from None
    if not math.isfinite(v):
        raise WordError(f"{word}: {text!r} must be a finite number of {unit}")
    return v


def _fault_keys(args: list[str]) -> dict[str, Any]:
    """``KIND KEY=VALUE ...`` as the keys of a fault (numbers where they read as one), checked."""
    if not args:
        raise WordError(f"fault needs a kind: {USAGE['fault']}; kinds: {', '.join(FAULT_KINDS)}")
    keys: dict[str, Any] = {"kind": args[0]}
    for a in args[1:]:
        key, eq, text = a.partition("=")
        if not eq or not key:
            raise WordError(f"fault: {a!r} is not KEY=VALUE: {USAGE['fault']}")
        try:
            keys[key] = float(text)
        except ValueError:
            keys[key] = text
    try:
        fault_from_keys(keys)
    except ValueError as e:
        raise WordError(f"fault: {e}") from None
    return keys


def parse(argv: list[str]) -> tuple[str, Callable[[Any, str], Ticket] | None]:
    """The command word and a function ``(loop, source) -> Ticket`` (None for ``status``)."""
    if not argv:
        raise WordError(f"no command; commands: {', '.join(USAGE)}")
    word, args = argv[0], argv[1:]
    if word not in USAGE:
        raise WordError(f"unknown command {word!r}; commands: {', '.join(USAGE)}")

    def arity(n: int) -> None:
        if len(args) != n:
            raise WordError(f"{word} takes {n} argument{'s' if n != 1 else ''}: {USAGE[word]}")

    if word == "status":
        arity(0)
        return word, None
    if word == "set-point":
        arity(1)
        m = _number(word, args[0], "m")
        return word, lambda loop, src: loop.set_set_point(m, source=src)
    if word == "ramp":
        arity(2)
        m, rate = _number(word, args[0], "m"), _number(word, args[1], "m/s")
        return word, lambda loop, src: loop.set_set_point(m, rate, source=src)
    if word == "mode":
        arity(1)
        if args[0] not in [m.label for m in Mode]:
            raise WordError(f"mode: {args[0]!r}; allowed: {', '.join(m.label for m in Mode)}")
        return word, lambda loop, src: loop.set_mode(args[0], source=src)
    if word == "valve":
        arity(1)
        v = _number(word, args[0], "V")
        return word, lambda loop, src: loop.set_manual_voltage(v, source=src)
    if word == "pump":
        arity(1)
        if args[0] not in ("on", "off"):
            raise WordError(f"pump: {args[0]!r}; allowed: on, off")
        on = args[0] == "on"
        return word, lambda loop, src: loop.set_pump(on, source=src)
    if word == "gains":
        arity(3)
        kp, ki, kd = (_number(word, a, "V per mm") for a in args)
        return word, lambda loop, src: loop.set_gains(kp, ki, kd, source=src)
    if word == "mark":
        if not args:
            raise WordError(f"mark needs a text: {USAGE[word]}")
        text = " ".join(args)
        return word, lambda loop, src: loop.mark(text, source=src)
    if word == "fault":
        keys = _fault_keys(args)
        return word, lambda loop, src: loop.inject_fault(keys, source=src)
    if word == "trip":
        reason = " ".join(args) or "operator trip"
        return word, lambda loop, src: loop.trip(reason, source=src)
    arity(0)
    method = {"reset": "reset_safety", "disarm": "disarm", "stop": "stop"}[word]
    return word, lambda loop, src: getattr(loop, method)(source=src)


def status(loop: Any, run_name: str = "") -> dict[str, Any]:
    """The session's state and latest frame, SI (NaN as None so that it is plain JSON)."""
    f = loop.last_frame

    def val(name: str) -> Any:
        if f is None:
            return None
        v = f[INDEX[name]]
        return None if isinstance(v, float) and not math.isfinite(v) else v

    safety = val("safety")
    return {
        "run": run_name,
        "state": loop.state,
        "mode": loop.mode,
        "safety": None if safety is None else SafetyState(safety).label,
        "safety_reason": loop.safety.reason,
        "tick": val("tick"),
        "t_s": val("t_s"),
        "set_point_m": val("set_point_m"),
        "gap_m": val("gap_m"),
        "probes_m": [val(f"gap_{i}_m") for i in range(1, 5)],
        "sensor_ok": val("sensor_ok"),
        "supply_pressure_Pa": val("supply_pressure_Pa"),
        "valve_voltage_V": val("valve_voltage_V"),
        "pump_on": None if val("pump_on") is None else bool(val("pump_on")),
        "missed_ticks": val("missed_ticks"),
    }


def execute(loop: Any, argv: list[str], source: str, run_name: str = "", wait_s: float = WAIT_S) -> dict[str, Any]:
    """Run one command given as words; the reply as a plain dict (``ok``, and ``error`` or details).

    A command is sent with ``source`` and waited for until the loop has applied or refused
    it (at most ``wait_s``, s)."""
    try:
        word, send = parse(argv)
    except WordError as e:
        return {"ok": False, "error": str(e)}
    if send is None:
        return {"ok": True, "status": status(loop, run_name)}
    try:
        ticket = send(loop, source)
    except CommandRefused as e:
        return {"ok": False, "command": word, "error": str(e)}
    except ValueError as e:  # a value the loop does not allow (its message names it)
        return {"ok": False, "command": word, "error": f"{word}: {e}"}
    if not ticket.wait(wait_s):
        return {"ok": True, "command": word, "queued": True,
                "note": f"queued; not applied within {wait_s} s (is the loop ticking?)"}
    if not ticket.accepted:
        return {"ok": False, "command": word, "error": f"{word} refused: {ticket.reason}", "t_s": ticket.t_s}
    return {"ok": True, "command": word, "t_s": ticket.t_s}
