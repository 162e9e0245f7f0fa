"""Operator commands on their way to the tick: a ticket per command, and their sources.

Every command (console, control socket, plan, Python, replay) is validated in the
caller's thread, queued with a :class:`Ticket`, and applied or refused at the start of
a tick by the loop (:mod:`rigctl.control.states` says which). The ticket tells the
caller which, and why; waiting on it is optional (Python callers usually do not).
"""
from __future__ import annotations

import threading

#: Where a command can come from (recorded in its event as ``source``).
SOURCES = ("python", "console", "socket", "plan", "replay", "config")


class Ticket:
    """The outcome of one queued command, settled by the loop thread when it drains it.

    Attributes:
        command: the command's event kind label (``"set_point"``, ``"trip"``, ...).
        source: where it came from (one of :data:`SOURCES`).
        accepted: True once applied, False once refused, None while queued.
        reason: why it was refused ("" otherwise).
        t_s: loop time at which it was drained, s (None while queued).
    """

    __slots__ = ("command", "source", "accepted", "reason", "t_s", "_done")

    def __init__(self, command: str, source: str) -> None:
        if source not in SOURCES:
            raise ValueError(f"source={source!r}; allowed: {', '.join(SOURCES)}")
        self.command = command
        self.source = source
        self.accepted: bool | None = None
        self.reason = ""
        self.t_s: float | None = None
        self._done = threading.Event()

    def settle(self, accepted: bool, t_s: float, reason: str = "") -> None:
        """Record the outcome (loop thread)."""
        self.accepted = accepted
        self.reason = reason
        self.t_s = t_s
        self._done.set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the loop has drained the command (at most ``timeout_s``, s); True if it has."""
        return self._done.wait(timeout_s)

    def __repr__(self) -> str:
        state = "queued" if self.accepted is None else "accepted" if self.accepted else f"refused: {self.reason}"
        return f"Ticket({self.command!r}, source={self.source!r}, {state})"
