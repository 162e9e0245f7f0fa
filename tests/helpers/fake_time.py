"""Monotonic time in ns that a test moves by hand: the real clock's tests and the loop's."""
from __future__ import annotations


class FakeTime:
    """Monotonic ns time that only moves when told to, or when slept/spun on."""

    def __init__(self, t0_ns: int = 1_000_000_000, spin_step_ns: int = 1000, wake_late_ns: int = 0):
        self.t = t0_ns
        self.spin_step_ns = spin_step_ns
        self.wake_late_ns = wake_late_ns
        self.sleeps: list[float] = []
        self.reads = 0

    def time_ns(self) -> int:
        self.reads += 1
        now = self.t
        self.t += self.spin_step_ns  # each read costs a little time (spinning advances)
        return now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += round(s * 1e9) + self.wake_late_ns

    def work(self, s: float) -> None:
        self.t += round(s * 1e9)
