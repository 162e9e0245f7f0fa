"""The time a message takes on an emulated line: so many bits at the line's rate, one after another.

An emulated device hands its bytes over a pseudo-terminal (or a python-can bus), which moves
them at memory speed. :class:`Wire` gives them the time a real line would: a message put on
the wire at ``t`` (or as soon as the wire is free of the one before) has fully arrived
``bits / rate_bps`` later. The device acts on a request once its last bit has arrived, and
releases its reply when the reply's last bit would have, so a host that waits for whole
replies (as the backends do) sees the line's timing. A full-duplex serial line is two wires,
one each way; a CAN bus is one wire both sides share.

The emulator's own latency (its thread waking, Python) comes on top, so an emulated line is
never faster than the real one: :func:`wait_until` sleeps to within ``spin_s`` of the time,
then spins. A device's firmware owns its processor; on a shared host the emulator's threads
can ask for real-time priority (:func:`device_priority`) so that other work does not stretch
the line's time.
"""
from __future__ import annotations

import os
import time
from typing import Callable


def device_priority(priority: int | None) -> str | None:
    """Put the calling thread at SCHED_FIFO ``priority`` (1..99; None or 0: leave it); the
    reason when the system refuses (it needs root or CAP_SYS_NICE), else None."""
    if not priority:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "real-time priority: not available on this system"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (PermissionError, OSError) as exc:
        return f"real-time priority {priority} refused ({exc}); the device keeps the time the system gives it"
    return None


class Wire:
    """One wire at ``rate_bps`` bit/s (None: no time at all, the messages pass at once).

    Args:
        rate_bps: the line's rate, bit/s, or None.
        clock: seconds on a monotonic clock (tests give a fake one).
    """

    def __init__(self, rate_bps: float | None, clock: Callable[[], float] = time.perf_counter) -> None:
        if rate_bps is not None and not rate_bps > 0:
            raise ValueError(f"rate_bps={rate_bps!r}; allowed: > 0 bit/s or None")
        self.rate_bps = rate_bps
        self._clock = clock
        self._free_at = 0.0
        #: Bits carried so far.
        self.bits = 0

    def arrival(self, bits: int, start_s: float | None = None) -> float:
        """When the last bit of a message of ``bits`` bits, put on the wire at ``start_s``
        (default now; later when the wire is still busy), has arrived, s on the clock."""
        now = self._clock() if start_s is None else start_s
        self.bits += int(bits)
        if self.rate_bps is None:
            return now
        begin = max(now, self._free_at)
        self._free_at = begin + bits / self.rate_bps
        return self._free_at


def wait_until(t_s: float, clock: Callable[[], float] = time.perf_counter,
               sleep: Callable[[float], None] = time.sleep, spin_s: float = 2e-4) -> None:
    """Return at ``t_s`` on ``clock`` (at once if it has passed): sleep, then spin the last ``spin_s``."""
    rest = t_s - clock()
    if rest > spin_s:
        sleep(rest - spin_s)
    while clock() < t_s:
        pass
