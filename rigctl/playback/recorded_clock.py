"""A recorded run's own tick times, for its replay through the controller.

A real-clock run's ticks did not start one period apart: some started late, and the
clock skipped the deadlines a late tick had passed (rigctl.control.clock.RealClock). The
control law saw those periods (its derivative, its integral, the observer's prediction
over the skipped slots) and the interlocks saw the lateness. :class:`RecordedClock`
gives the replayed loop the same: tick ``k`` of the recording had its deadline at
``(k + m) P`` (``m`` the deadlines missed before it: the frame's ``missed_ticks``, ``P``
the period in whole nanoseconds, as the real clock keeps it) and started ``lateness_s``
after it. Both are rounded numbers (the start as a float of nanoseconds, the lateness as
their difference), so the rebuilt start may differ from the original in its last digit.

It has the virtual clock's interface (nothing is waited for) and ``kind = "recorded"``.
"""
from __future__ import annotations

import numpy as np

__all__ = ["RecordedClock", "tick_starts"]


def tick_starts(ticks: np.ndarray, missed_total: np.ndarray, lateness_s: np.ndarray,
                period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(start, deadline) of each recorded tick, s, from its frame's ``tick``, ``missed_ticks``
    and ``lateness_s`` (the real clock's grid: whole nanoseconds per period)."""
    period_ns = max(1, round(period_s * 1e9))
    k = ticks.astype(np.int64) + missed_total.astype(np.int64)
    deadline = (k * period_ns) * 1e-9
    return deadline + lateness_s, deadline


class RecordedClock:
    """The tick times of a recording (see the module docstring).

    Args:
        period_s: the recorded loop period, s.
        ticks, missed_total, lateness_s: the recording's ``tick``, ``missed_ticks`` and
            ``lateness_s`` columns, one row per tick replayed; past the last row the
            clock goes on one period a tick.
    """

    kind = "recorded"

    def __init__(self, period_s: float, ticks: np.ndarray, missed_total: np.ndarray,
                 lateness_s: np.ndarray) -> None:
        self.period_s = float(period_s)
        self._start, self._deadline = tick_starts(ticks, missed_total, lateness_s, self.period_s)
        self._missed = missed_total.astype(np.int64)
        self._i = 0
        self._t = 0.0
        self.missed_total = 0

    def start(self) -> None:
        """Back to the recording's first tick."""
        self._i = 0
        self._t = 0.0
        self.missed_total = 0

    def now(self) -> float:
        """The start of the current tick, s."""
        return self._t

    def wait_next(self) -> tuple[float, float, int]:
        """The next recorded tick: ``(tick_start_s, deadline_s, missed)``."""
        i = self._i
        self._i += 1
        if i < len(self._start):
            total = int(self._missed[i])
            missed = total - self.missed_total
            self.missed_total = total
            self._t = float(self._start[i])
            return self._t, float(self._deadline[i]), missed
        n = len(self._start)
        last = float(self._deadline[-1]) if n else 0.0
        self._t = last + (i - n + 1) * self.period_s
        return self._t, self._t, 0

    @property
    def ticks(self) -> int:
        """Index of the next tick (ticks started plus deadlines missed)."""
        return self._i + self.missed_total
