"""The loop's clock paced by the device: each tick waits for the next edge of its sample clock.

A DAQ in hardware-timed single point (``nidaqmx.timing = "hw_single_point"``) samples its
inputs and updates its output on its own clock at the loop rate; the host only has to be
there in time. :class:`DeviceClock` is the loop's clock for such a rig (the session takes it
when :meth:`drivers.base.Rig.sample_clock` offers one): ``wait_next`` returns at the next
edge instead of at a host deadline, and the rest of the loop is unchanged.

Deadlines are the device's edges, kept on the host's monotonic clock: an edge the host
waited for is on time (lateness 0: the device woke it); an edge that had passed before the
wait (the device says so) is late, and every edge since the previous tick is counted as a
missed deadline (``missed``: at least one, the late one), as the issue of a real clock's
missed tick would be. A device whose clock stops (no edge within the rig's timeout) gives a
tick anyway, late by the time waited, so that the read that follows fails and the
interlocks count it (``safety.max_failed_reads``).

It is a real clock (``kind = "real"``): time is the host's monotonic clock since ``start``,
and the real-time knobs of :class:`~rigctl.control.clock.RealClock` apply to it.
"""
from __future__ import annotations

from typing import Any, Iterable

from drivers.base import SampleClock
from drivers.errors import DeviceError
from rigctl.control.clock import RealClock


class DeviceClock(RealClock):
    """A real clock whose ticks are the edges of a device's sample clock.

    Args:
        source: the device's sample clock (:class:`drivers.base.SampleClock`).
        rt_priority, cpu_affinity, timer_slack_ns, rt_strict: as :class:`RealClock`'s.
        time_ns: monotonic time source in ns (tests inject a fake one).
    """

    def __init__(self, source: SampleClock, rt_priority: int | None = None, cpu_affinity: Iterable[int] | None = None,
                 timer_slack_ns: int | None = None, rt_strict: bool = False, **kwargs: Any) -> None:
        super().__init__(source.period_s, wait="sleep", rt_priority=rt_priority, cpu_affinity=cpu_affinity,
                         timer_slack_ns=timer_slack_ns, rt_strict=rt_strict, **kwargs)
        self.source = source
        self._edge_ns = 0     # the current tick's edge, host ns
        #: Waits that found no edge within the rig's timeout (the device's clock stopped).
        self.stalls = 0

    def wait_next(self) -> tuple[float, float, int]:
        """Wait for the next edge: ``(tick_start_s, edge_s, missed)`` (see the module docstring)."""
        try:
            late = self.source.wait()
        except DeviceError:
            late = True
            self.stalls += 1
        now = self._time_ns()
        if self._k == 0:
            # The first edge defines time zero (the device's clock ran during the set-up).
            self._t0_ns = self._edge_ns = now
            self._k = 1
            return 0.0, 0.0, 0
        period = self._period_ns
        missed = 0
        if late:
            missed = max(1, (now - self._edge_ns) // period)
            self._edge_ns += missed * period
            self.missed_total += missed
        else:
            self._edge_ns = now
        self._k += missed or 1  # the deadlines this tick used: its own, and those it skipped
        t0 = self._t0_ns
        return (now - t0) * 1e-9, (self._edge_ns - t0) * 1e-9, missed
