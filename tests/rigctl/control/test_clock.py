"""Clocks: the virtual one exactly, the real one's deadline logic on a fake time source."""
from __future__ import annotations

import sys
import threading
import time

import pytest

from rigctl.control import spin
from rigctl.control.clock import RealClock, VirtualClock

from fake_time import FakeTime


def test_virtual_clock_exact():
    c = VirtualClock(5e-4)
    c.start()
    out = [c.wait_next() for _ in range(100_001)]
    for k in (0, 1, 2, 1000, 100_000):
        t, d, m = out[k]
        assert t == d == k * 5e-4  # multiplication, not accumulation: no drift
        assert m == 0
    assert c.now() == 100_000 * 5e-4
    assert c.missed_total == 0 and c.ticks == 100_001
    c.start()
    assert c.wait_next() == (0.0, 0.0, 0)


def make(period_s=1e-3, wait="hybrid", **kw):
    ft = FakeTime(spin_step_ns=kw.pop("spin_step_ns", 1000), wake_late_ns=kw.pop("wake_late_ns", 0))
    c = RealClock(period_s, wait=wait, time_ns=ft.time_ns, sleep=ft.sleep, **kw)
    c.start()
    return c, ft


def test_real_clock_on_time_ticks_hit_their_deadlines():
    c, ft = make(1e-3, "hybrid", spin_s=2e-4)
    for k in range(10):
        t, d, m = c.wait_next()
        assert d == pytest.approx(k * 1e-3, abs=1e-12)
        assert 0.0 <= t - d < 2e-6  # spun up to the deadline (fake spin step 1 us)
        assert m == 0
        ft.work(3e-4)  # the tick's work
    assert c.missed_total == 0
    # Hybrid: slept until spin_s before the deadline (0.7 ms work-free remainder - 0.2 ms).
    assert ft.sleeps[-1] == pytest.approx(1e-3 - 3e-4 - 2e-4 - 2e-6, abs=3e-6)


def test_sleep_mode_never_spins_and_reports_wake_up_lateness():
    c, ft = make(1e-3, "sleep", wake_late_ns=50_000)
    c.wait_next()
    reads_before = ft.reads
    t, d, m = c.wait_next()
    assert ft.reads - reads_before == 2  # one read before sleeping, one after: no spinning
    assert t - d == pytest.approx(50e-6, abs=2e-6)
    assert m == 0


def test_spin_mode_never_sleeps():
    c, ft = make(1e-3, "spin", spin_step_ns=10_000)
    for _ in range(5):
        t, d, m = c.wait_next()
        assert 0 <= t - d <= 10e-6 + 1e-12  # one fake spin step at most
    assert ft.sleeps == []


def test_late_within_period_runs_immediately_as_late_tick():
    c, ft = make(1e-3, "hybrid")
    c.wait_next()  # tick 0 at 0
    ft.work(1.3e-3)  # overran by 0.3 ms
    t, d, m = c.wait_next()
    assert d == pytest.approx(1e-3)
    assert t - d == pytest.approx(0.3e-3, abs=2e-6)
    assert m == 0 and c.missed_total == 0
    # The grid is kept: the next tick is at 2 ms, not 1.3 + 1 ms.
    t, d, m = c.wait_next()
    assert d == pytest.approx(2e-3)
    assert t == pytest.approx(2e-3, abs=2e-6)


def test_overrun_skips_forward_no_catch_up_burst():
    c, ft = make(1e-3, "hybrid")
    c.wait_next()  # tick 0
    ft.work(3.4e-3)  # a 3.4 ms stall: deadlines 1, 2 ms are gone; 3 ms is 0.4 ms ago
    t, d, m = c.wait_next()
    assert m == 2 and c.missed_total == 2
    assert d == pytest.approx(3e-3)
    assert t - d == pytest.approx(0.4e-3, abs=2e-6)
    # Then one tick per slot again.
    starts = []
    for _ in range(3):
        t, d, m = c.wait_next()
        starts.append(t)
        assert m == 0
    assert starts == pytest.approx([4e-3, 5e-3, 6e-3], abs=2e-6)
    assert c.ticks == 7


@pytest.mark.parametrize("wait", ["sleep", "hybrid"])
def test_a_wait_that_wakes_beyond_its_slot_counts_the_slots_it_missed(wait):
    # The process stopped 5 ms while it waited (SIGSTOP, a machine that gave it no CPU): the
    # tick starts in the slot it woke in, and the ones in between are missed, so that the
    # tick knows how many periods passed since the last (the observer law predicts them).
    c, ft = make(1e-3, wait, spin_s=2e-4, wake_late_ns=5_000_000)
    c.wait_next()
    ft.work(1e-4)
    t, d, m = c.wait_next()  # asleep from 0.1 ms to 5 ms past its deadline (hybrid: 0.8 ms; sleep: 1 ms)
    assert t > 5.5e-3 and 0.0 <= t - d <= c.max_lateness_s  # started in the slot it woke in ...
    assert m == round(d / 1e-3) - 1 == c.missed_total >= 4  # ... the slots since it slept missed


def test_strict_skip_waits_for_next_future_deadline():
    c, ft = make(1e-3, "hybrid", max_lateness_s=0.0)
    c.wait_next()
    ft.work(1.2e-3)
    t, d, m = c.wait_next()
    assert m == 1
    assert d == pytest.approx(2e-3)
    assert t >= d and t - d < 2e-6
    ft.work(3.5e-3)  # now 5.5 ms: 3, 4, 5 ms are past -> wait for 6 ms
    t, d, m = c.wait_next()
    assert m == 3 and c.missed_total == 4
    assert d == pytest.approx(6e-3)


def test_max_lateness_between():
    c, ft = make(1e-3, "hybrid", max_lateness_s=0.25e-3)
    c.wait_next()
    ft.work(1.2e-3)  # 0.2 ms late: within 0.25 ms -> late tick
    assert c.wait_next()[2] == 0
    ft.work(1.3e-3)  # at 2.3 ms: deadline 2 ms is 0.3 ms ago -> missed, wait for 3 ms
    t, d, m = c.wait_next()
    assert m == 1 and d == pytest.approx(3e-3)


def test_now_is_time_since_start():
    c, ft = make(1e-3)
    ft.work(0.5)
    assert c.now() == pytest.approx(0.5, abs=1e-5)


@pytest.mark.parametrize("kwargs, word", [
    ({"period_s": 0}, "period_s"),
    ({"period_s": 1e-3, "wait": "busy"}, "wait"),
    ({"period_s": 1e-3, "spin_s": -1}, "spin_s"),
    ({"period_s": 1e-3, "max_lateness_s": 2e-3}, "max_lateness_s"),
])
def test_bad_parameters(kwargs, word):
    with pytest.raises(ValueError, match=word):
        RealClock(**kwargs)


def test_bad_virtual_period():
    with pytest.raises(ValueError, match="period_s"):
        VirtualClock(-1.0)


def _first_run_of_another_thread(wait_for_deadline, now) -> tuple[float, float]:
    """``(when another Python thread first ran, the deadline)``, both by ``now()`` (s),
    while ``wait_for_deadline()`` waits for that deadline and returns it. The interpreter's
    forced GIL switches are set 10 s apart, so the other thread can run before the
    deadline only if the wait releases the GIL."""
    first: list[float] = []
    go, stop = threading.Event(), threading.Event()

    def other() -> None:
        go.wait()
        first.append(now())
        stop.wait()  # gives the GIL back at once

    old = sys.getswitchinterval()
    sys.setswitchinterval(10.0)
    worker = threading.Thread(target=other, daemon=True)
    try:
        worker.start()
        time.sleep(0.05)  # the other thread waits for go
        go.set()  # now it waits for the GIL
        deadline = wait_for_deadline()
    finally:
        go.set()
        stop.set()  # also when the wait failed: no thread left waiting
        worker.join(timeout=10.0)
        sys.setswitchinterval(old)
    return first[0], deadline


@pytest.mark.skipif(not spin.AVAILABLE, reason="no clock_gettime to spin on without the GIL")
def test_spin_until_reaches_its_deadline_without_holding_the_gil():
    def wait() -> float:
        deadline_ns = time.perf_counter_ns() + 200_000_000
        assert spin.spin_until(deadline_ns) >= deadline_ns
        assert time.perf_counter_ns() >= deadline_ns
        return deadline_ns * 1e-9

    ran, deadline = _first_run_of_another_thread(wait, time.perf_counter)
    assert ran < deadline  # a spin holding the GIL keeps the other thread out until it ends


@pytest.mark.skipif(not spin.AVAILABLE, reason="no clock_gettime to spin on without the GIL")
@pytest.mark.parametrize("wait", ["spin", "hybrid"])
def test_the_real_clock_spins_without_holding_the_gil(wait):
    # What keeps the recorder's writer going at 5 kHz, where the spin fills the period.
    clock = RealClock(0.3, wait=wait, spin_s=0.3)
    clock.start()
    clock.wait_next()  # tick 0: time zero

    def next_tick() -> float:
        start, deadline, missed = clock.wait_next()
        assert missed == 0 and start >= deadline == pytest.approx(0.3)
        return deadline

    ran, deadline = _first_run_of_another_thread(next_tick, clock.now)
    clock.finish()
    assert ran < deadline


def test_a_spin_that_cannot_compile_falls_back_to_python(monkeypatch):
    def broken(deadline_ns, ts):
        raise RuntimeError("numba could not compile the call into libc")

    monkeypatch.setattr(spin, "AVAILABLE", True)
    monkeypatch.setattr(spin, "_spin", broken, raising=False)
    clock = RealClock(2e-3, wait="spin")
    assert spin.AVAILABLE is False
    clock.start()
    ticks = [clock.wait_next() for _ in range(5)]
    assert all(start >= deadline for start, deadline, _ in ticks)  # spun to each deadline
