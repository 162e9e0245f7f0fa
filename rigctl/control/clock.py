"""The loop's two clocks: virtual (as fast as possible) and real (absolute deadlines).

Both have the same interface, so the control loop is the same code on both:

* ``start()``: time zero of the run (tick 0's deadline).
* ``now() -> float``: time since ``start``, s.
* ``wait_next() -> (tick_start_s, deadline_s, missed)``: block until the next
  tick's deadline and return when the tick actually starts, its deadline and how
  many deadlines were skipped to get there (0 on time).
* ``period_s``, ``missed_total``.

Virtual clock: time advances by exactly one period per tick, no waiting; tick k
starts at exactly ``k * period_s`` (computed by multiplication, so no drift).

Real clock: deadlines are absolute, ``t0 + k * period`` on a monotonic
nanosecond clock (``time.perf_counter_ns``), so lateness never accumulates.
Waiting is ``"sleep"`` (``time.sleep`` only; cheapest, OS wake-up jitter),
``"spin"`` (busy-wait; best timing, one core at 100 %) or ``"hybrid"`` (sleep
until ``spin_s`` before the deadline, then spin; the default). The spin runs in
compiled code with the GIL released (:mod:`rigctl.control.spin`), so the other
threads (the recorder's writer above all) run while the loop waits.

Late ticks: when ``wait_next`` is entered after tick k's deadline (the previous
tick overran), tick k starts immediately as a *late* tick if it is late by less
than ``max_lateness_s`` (default one period, i.e. it still starts inside its own
slot). Otherwise tick k, and every deadline since, is *missed*: they are counted,
and the clock skips forward to the latest deadline it can still start within
``max_lateness_s`` of, or else waits for the next future one. There is never a
burst of catch-up ticks: at most one tick per period slot, always on the
original grid. ``max_lateness_s=0`` gives the strict rule "a late tick is
dropped and the loop waits for the next future deadline". A wait that ends beyond the
slot (the process was stopped, or the OS gave it no CPU) is treated the same way: the
deadlines that passed meanwhile are missed, so ``missed`` always counts the slots between
two ticks (the observer law predicts through exactly those).

Real-time knobs (all off in :class:`RealClock` itself; a session turns them on where the
machine permits, :mod:`rigctl.control.realtime`; Linux): SCHED_FIFO priority
(``os.sched_setscheduler``), CPU affinity (``os.sched_setaffinity``), the process's other
threads kept off the loop's CPUs, and timer slack (``prctl(PR_SET_TIMERSLACK)``), applied
by ``start()`` to the thread that calls it and taken back by ``finish()``. Each failure
(e.g. SCHED_FIFO needs root or CAP_SYS_NICE) gives a clear message in
:attr:`RealClock.rt_messages` and a :class:`RealTimeWarning`, never a crash, unless
``rt_strict=True``; :attr:`RealClock.realtime` is what was in force.
"""
from __future__ import annotations

import os
import sys
import time
import warnings
from typing import Callable, Iterable

from rigctl.control import spin
from rigctl.control.realtime import (HELPER_NICE, RealTimeError, RealTimeWarning, configure_realtime,
                                     give_threads_back, in_force, keep_threads_off, switch_interval_for)
from rigctl.control.spin import spin_buffer, spin_until

__all__ = ["Clock", "RealClock", "RealTimeError", "RealTimeWarning", "VirtualClock"]

_WAITS = ("hybrid", "sleep", "spin")


def _check_period(period_s: float) -> float:
    try:
        p = float(period_s)
    except (TypeError, ValueError):
        raise ValueError(f"period_s={period_s!r}; allowed: a number > 0 s") from None
    if not (p > 0.0 and p < 3600.0):
        raise ValueError(f"period_s={period_s!r} s; allowed: 0 < period_s < 3600 s")
    return p


class VirtualClock:
    """Time advances by exactly one period per tick, as fast as the CPU allows.

    Args:
        period_s: tick period, s.
    """

    kind = "virtual"

    def __init__(self, period_s: float) -> None:
        self.period_s = _check_period(period_s)
        self._k = 0  # index of the next tick
        self._t = 0.0  # time of the current tick, s
        self.missed_total = 0

    def start(self) -> None:
        """Reset time to zero; the next ``wait_next`` returns tick 0 at t = 0."""
        self._k = 0
        self._t = 0.0
        self.missed_total = 0

    def now(self) -> float:
        """Virtual time, s: the start of the current tick (time stands still inside a tick)."""
        return self._t

    def wait_next(self) -> tuple[float, float, int]:
        """Advance to the next tick: ``(tick_start_s, deadline_s, missed=0)``, both exactly ``k*period``."""
        t = self._k * self.period_s
        self._k += 1
        self._t = t
        return t, t, 0

    @property
    def ticks(self) -> int:
        """Ticks started since ``start``."""
        return self._k

    def skip(self, n: int) -> None:
        """``n`` ticks ran elsewhere (a compiled batch): the clock stands at the last one's start."""
        if n > 0:
            self._k += n
            self._t = (self._k - 1) * self.period_s


def _scheduling() -> tuple | None:
    """The calling thread's policy, parameters and CPUs (None where the OS has no such calls)."""
    try:
        return os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    except (AttributeError, OSError):
        return None


def _set_scheduling(saved: tuple | None) -> None:
    if saved is None:
        return
    policy, param, cpus = saved
    try:
        os.sched_setscheduler(0, policy, param)
        os.sched_setaffinity(0, cpus)
    except OSError:
        pass


class RealClock:
    """Absolute deadlines on a monotonic clock; sleep, spin or sleep-then-spin.

    Args:
        period_s: tick period, s.
        wait: ``"hybrid"`` (sleep then spin), ``"sleep"`` or ``"spin"``.
        spin_s: in hybrid mode, how long before the deadline sleeping stops and
            spinning starts, s (covers the OS wake-up latency; 0.2 ms default).
        max_lateness_s: a tick may start at most this late, s, else it is missed
            (default: one period).
        rt_priority, cpu_affinity, timer_slack_ns: real-time knobs, applied on
            ``start()`` to the thread that calls it (see
            :func:`rigctl.control.realtime.configure_realtime`).
        other_cpus: CPUs for the process's other threads while the clock runs (None:
            leave them); with ``rt_priority`` they also get a better share of them
            (:func:`rigctl.control.realtime.keep_threads_off`).
        rt_strict: raise :class:`RealTimeError` when a knob fails instead of warning.
        time_ns: monotonic time source in ns (tests inject a fake one).
        sleep: sleep function taking seconds (tests inject a fake one).
    """

    kind = "real"

    def __init__(
        self,
        period_s: float,
        wait: str = "hybrid",
        spin_s: float = 2e-4,
        max_lateness_s: float | None = None,
        rt_priority: int | None = None,
        cpu_affinity: Iterable[int] | None = None,
        timer_slack_ns: int | None = None,
        rt_strict: bool = False,
        other_cpus: Iterable[int] | None = None,
        time_ns: Callable[[], int] = time.perf_counter_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.period_s = _check_period(period_s)
        if wait not in _WAITS:
            raise ValueError(f"wait={wait!r}; allowed: {', '.join(_WAITS)}")
        self.wait = wait
        spin_s = float(spin_s)
        if not 0.0 <= spin_s <= 1.0:
            raise ValueError(f"spin_s={spin_s!r} s; allowed: 0 <= spin_s <= 1 s")
        self.spin_s = spin_s
        if max_lateness_s is None:
            max_lateness_s = self.period_s
        max_lateness_s = float(max_lateness_s)
        if not 0.0 <= max_lateness_s <= self.period_s:
            raise ValueError(f"max_lateness_s={max_lateness_s!r} s; allowed: 0 <= max_lateness_s <= "
                             f"period_s ({self.period_s} s)")
        self.max_lateness_s = max_lateness_s
        self.rt_priority = rt_priority
        self.cpu_affinity = None if cpu_affinity is None else tuple(cpu_affinity)
        self.timer_slack_ns = timer_slack_ns
        self.rt_strict = rt_strict
        self.other_cpus = None if other_cpus is None else tuple(other_cpus)
        self.rt_messages: list[str] = []
        #: What was in force on the loop's thread once started (policy, priority, CPUs, wait).
        self.realtime: dict = {}
        self._restore: tuple | None = None
        self._time_ns = time_ns
        self._sleep = sleep
        # The spin without the GIL reads perf_counter_ns's clock, so only with that clock;
        # compiled here, long before the first deadline (once per process).
        self._spin_nogil = time_ns is time.perf_counter_ns and wait != "sleep" and spin.prepare()
        self._spin_buffer = spin_buffer()
        self._period_ns = max(1, round(self.period_s * 1e9))
        self._spin_ns = round(spin_s * 1e9)
        self._max_late_ns = round(max_lateness_s * 1e9)
        self._t0_ns = time_ns()
        self._k = 0
        self.missed_total = 0

    def start(self) -> None:
        """Apply the real-time knobs, then set time zero to now.

        The first ``wait_next`` returns at once as tick 0 and re-anchors time zero
        to that instant (tick k's deadline is then ``k * period_s`` after it).
        """
        self.finish()  # a clock started twice gives back what the first start took
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(switch_interval_for(self.period_s, switch_s))
        own = others = None
        failed: list[str] = []
        if any(k is not None for k in (self.rt_priority, self.cpu_affinity, self.timer_slack_ns, self.other_cpus)):
            own = _scheduling()
            self.rt_messages = configure_realtime(self.rt_priority, self.cpu_affinity, self.timer_slack_ns)
            failed = [m for m in self.rt_messages if m.startswith("failed")]
            fifo = self.rt_priority is not None and not any("SCHED_FIFO" in m for m in failed)
            if self.other_cpus is not None or fifo:
                others = keep_threads_off(self.other_cpus, HELPER_NICE if fifo else None)
        self._restore = (own, others, switch_s)
        if failed:
            if self.rt_strict:
                self.finish()
                raise RealTimeError("; ".join(failed))
            for m in failed:
                warnings.warn(m, RealTimeWarning, stacklevel=2)
        self.realtime = {**in_force(), "wait": self.wait, "spin_s": self.spin_s if self.wait == "hybrid" else None,
                         "other_cpus": list(self.other_cpus) if self.other_cpus else None,
                         "switch_interval_s": sys.getswitchinterval()}
        self._t0_ns = self._time_ns()
        self._k = 0
        self.missed_total = 0

    def finish(self) -> None:
        """Give back what ``start`` took: the calling thread's scheduling and CPUs, the other
        threads' CPUs and niceness (the loop calls it when its run ends, however it ends)."""
        restore, self._restore = self._restore, None
        if restore is None:
            return
        own, others, switch_s = restore
        _set_scheduling(own)
        if others:
            give_threads_back(others)
        sys.setswitchinterval(switch_s)

    def now(self) -> float:
        """Time since ``start``, s."""
        return (self._time_ns() - self._t0_ns) * 1e-9

    def wait_next(self) -> tuple[float, float, int]:
        """Wait for the next tick: ``(tick_start_s, deadline_s, missed)``.

        ``missed`` is the number of deadlines skipped on this call (see module
        docstring); the running total is :attr:`missed_total`.
        """
        time_ns = self._time_ns
        period = self._period_ns
        k = self._k
        now = time_ns()
        if k == 0:
            # Tick 0 defines the grid: time zero is re-anchored to it, so the
            # setup between start() and the first tick cannot make it late.
            self._t0_ns = now
            self._k = 1
            return 0.0, 0.0, 0
        t0 = self._t0_ns
        deadline = t0 + k * period
        missed = 0
        max_late = self._max_late_ns
        while True:
            late = now - deadline
            if late > 0:
                # Overran: tick k is late. Skip to the latest deadline already
                # passed; if even that one is too late, to the next future one.
                n = late // period
                if late - n * period > max_late:
                    n += 1
                if n:
                    missed += n
                    k += n
                    deadline = t0 + k * period
            if now >= deadline:
                break
            now = self._wait_until(now, deadline)
            if now - deadline <= max_late:
                break
            # Woke up beyond the slot (the process was stopped, or not given its CPU): the
            # deadlines that passed meanwhile are missed too, as for an overrun.
        self.missed_total += missed
        self._k = k + 1
        return (now - t0) * 1e-9, (deadline - t0) * 1e-9, missed

    def _wait_until(self, now: int, deadline: int) -> int:
        """Sleep, spin or both from ``now`` to ``deadline`` (ns); the time on waking, ns."""
        time_ns = self._time_ns
        wait = self.wait
        if wait == "sleep":
            self._sleep((deadline - now) * 1e-9)
            return time_ns()
        if wait == "hybrid":
            rem = deadline - now - self._spin_ns
            if rem > 0:
                self._sleep(rem * 1e-9)
        now = time_ns()
        if now < deadline:
            if self._spin_nogil:
                now = spin_until(deadline, self._spin_buffer)
            else:
                while now < deadline:
                    now = time_ns()
        return now

    @property
    def ticks(self) -> int:
        """Index of the next tick (ticks started plus deadlines missed)."""
        return self._k


Clock = VirtualClock | RealClock
