"""Operator commands as words (``set-point 90e-6``, ``pump on``): parsed and checked.

One vocabulary for the control socket, ``rigctl ctl`` and the console. This module only
reads words into a :class:`Command` (the word and its values, SI) and names what is wrong
with them; :mod:`rigctl.operator.dispatch` sends a command to a loop, where it meets the
same state checks from every source. It imports the standard library alone, so that
``rigctl ctl`` refuses a bad command before it looks for a session, in a few milliseconds.

=============================  =====================================================
words                          loop command
=============================  =====================================================
``status``                     (no command: the latest frame and the state, as JSON)
``events [AFTER]``             (no command: the session's recent events, numbered;
                               those after number AFTER, or the last 20)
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
                               ``[[sim.faults]]`` table (its kinds and keys, checked
                               by the session); without ``start_s``, from the tick
                               that applies it
=============================  =====================================================
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

from drivers.errors import BadInputError

#: Words and their argument synopsis (for errors and help).
USAGE: dict[str, str] = {
    "status": "status",
    "events": "events [AFTER]",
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

#: Words answered from what the session shows, without a command to the loop.
QUERIES = frozenset({"status", "events"})

#: The control modes (the labels of rigctl.control.frame.Mode; a test keeps them equal).
MODES = ("passive", "manual", "active")

#: Events an ``events`` answer holds at most (ask again with the last number for more).
EVENTS_PER_ANSWER = 50


class WordError(BadInputError):
    """Words that do not make a command; the message names the word, the value and the form."""


class Command(NamedTuple):
    """One checked command: its word and its values (SI), as :func:`parse` reads them.

    ``values`` by word: set-point ``(m,)``; ramp ``(m, m_per_s)``; mode ``(label,)``; valve
    ``(V,)``; pump ``(on,)``; gains ``(kp, ki, kd)``; mark and trip ``(text,)``; events
    ``(after,)`` (None: the last 20); fault ``(keys,)`` (a dict: kind and KEY=VALUE
    pairs, numbers where they read as one); none for the others.
    """

    word: str
    values: tuple[Any, ...] = ()


def _number(word: str, text: str, unit: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise WordError(f"{word}: {text!r} is not a number of {unit}") from None
    if not math.isfinite(v):
        raise WordError(f"{word}: {text!r} must be a finite number of {unit}")
    return v


def _fault_keys(args: Sequence[str]) -> dict[str, Any]:
    """``KIND KEY=VALUE ...`` as the keys of a fault (numbers where they read as one)."""
    if not args:
        raise WordError(f"fault needs a kind: {USAGE['fault']}")
    keys: dict[str, Any] = {"kind": args[0]}
    for a in args[1:]:
        key, eq, text = a.partition("=")
        if not eq or not key:
            raise WordError(f"fault: {a!r} is not KEY=VALUE: {USAGE['fault']}")
        try:
            keys[key] = float(text)
        except ValueError:
            keys[key] = text
    return keys


def parse(argv: Sequence[str]) -> Command:
    """The command the words make; :class:`WordError` naming the word, the value and the form."""
    if not argv:
        raise WordError(f"no command; commands: {', '.join(USAGE)}")
    word, args = argv[0], list(argv[1:])
    if word not in USAGE:
        raise WordError(f"unknown command {word!r}; commands: {', '.join(USAGE)}")

    def arity(n: int) -> None:
        if len(args) != n:
            raise WordError(f"{word} takes {n} argument{'s' if n != 1 else ''}: {USAGE[word]}")

    if word == "events":
        if len(args) > 1:
            raise WordError(f"events takes at most 1 argument: {USAGE[word]}")
        if not args:
            return Command(word, (None,))
        if not args[0].isdigit():
            raise WordError(f"events: {args[0]!r} is not an event number (an integer >= 0)")
        return Command(word, (int(args[0]),))
    if word == "set-point":
        arity(1)
        return Command(word, (_number(word, args[0], "m"),))
    if word == "ramp":
        arity(2)
        return Command(word, (_number(word, args[0], "m"), _number(word, args[1], "m/s")))
    if word == "mode":
        arity(1)
        if args[0] not in MODES:
            raise WordError(f"mode: {args[0]!r}; allowed: {', '.join(MODES)}")
        return Command(word, (args[0],))
    if word == "valve":
        arity(1)
        return Command(word, (_number(word, args[0], "V"),))
    if word == "pump":
        arity(1)
        if args[0] not in ("on", "off"):
            raise WordError(f"pump: {args[0]!r}; allowed: on, off")
        return Command(word, (args[0] == "on",))
    if word == "gains":
        arity(3)
        return Command(word, tuple(_number(word, a, "V per mm") for a in args))
    if word == "mark":
        if not args:
            raise WordError(f"mark needs a text: {USAGE[word]}")
        return Command(word, (" ".join(args),))
    if word == "fault":
        return Command(word, (_fault_keys(args),))
    if word == "trip":
        return Command(word, (" ".join(args) or "operator trip",))
    arity(0)
    return Command(word)
