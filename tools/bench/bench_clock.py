"""Real-clock floor: lateness and missed ticks of a bare loop doing nothing.

For each rate (default 1 kHz and the loop's default rate) it runs a loop on
:class:`rigctl.control.clock.RealClock` for ``--seconds`` (default 60) with the chosen wait
strategy and prints tick lateness p50/p99/p99.9/max (microseconds) and missed
ticks. With no loop body this is the machine's floor: what any loop on this
clock and wait strategy can do at best. :func:`measure` is reusable: pass a
``loop_body`` (called once per tick) to measure a real workload the same way.

    .venv/bin/python tools/bench/bench_clock.py [--seconds 60] [--rates 1000,2000]
        [--wait hybrid|sleep|spin] [--spin-us 200] [--rt-priority N] [--cpus 1]
        [--timer-slack-ns 1000]

No assertions: the figures depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from rigctl.control.clock import RealClock
from rigctl.control.loop import DEFAULT_RATE_HZ


def measure(
    loop_body: Callable[[], object] | None,
    rate_hz: float,
    seconds: float,
    wait: str = "hybrid",
    spin_s: float = 2e-4,
    keep: bool = False,
    **rt: object,
) -> dict:
    """Run ``loop_body`` once per tick on a real clock; return timing statistics.

    Args:
        loop_body: called once per tick (None = bare loop, the floor).
        rate_hz: tick rate, Hz.
        seconds: duration, s.
        wait: wait strategy of :class:`rigctl.control.clock.RealClock`.
        spin_s: hybrid spin window, s.
        keep: also return every tick's lateness (``lateness_s``, an array, s).
        **rt: real-time knobs passed to :class:`RealClock` (``rt_priority``,
            ``cpu_affinity``, ``timer_slack_ns``).

    Returns:
        dict with ``rate_hz``, ``seconds``, ``wait``, ``ticks`` (ticks run),
        ``missed`` (deadlines skipped), ``missed_pct`` (of all deadlines),
        ``lateness_us`` {p50, p99, p99.9, max, mean}, ``body_us`` {p50, p99, max}
        and ``rt_messages``.
    """
    period = 1.0 / rate_hz
    n_max = int(seconds * rate_hz) + 2
    late = np.empty(n_max, dtype=np.float64)
    body = np.empty(n_max, dtype=np.float64)
    clock = RealClock(period, wait=wait, spin_s=spin_s, **rt)  # type: ignore[arg-type]
    clock.start()
    perf = time.perf_counter_ns
    wait_next = clock.wait_next
    n = 0
    end = seconds - 0.5 * period
    while True:
        t, d, _ = wait_next()
        if d >= end or n >= n_max:
            break
        c0 = perf()
        if loop_body is not None:
            loop_body()
        body[n] = perf() - c0
        late[n] = t - d
        n += 1
    late_us = late[:n] * 1e6
    body_us = body[:n] * 1e-3
    deadlines = clock.ticks
    out = {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "wait": wait,
        "ticks": n,
        "missed": clock.missed_total,
        "missed_pct": 100.0 * clock.missed_total / max(1, deadlines),
        "lateness_us": {
            "p50": float(np.percentile(late_us, 50)),
            "p99": float(np.percentile(late_us, 99)),
            "p99.9": float(np.percentile(late_us, 99.9)),
            "max": float(late_us.max()),
            "mean": float(late_us.mean()),
        },
        "body_us": {
            "p50": float(np.percentile(body_us, 50)),
            "p99": float(np.percentile(body_us, 99)),
            "max": float(body_us.max()),
        },
        "rt_messages": list(clock.rt_messages),
    }
    if keep:
        out["lateness_s"] = late[:n].copy()
    return out


def format_row(label: str, s: dict) -> str:
    """One table row of a :func:`measure` result."""
    lu = s["lateness_us"]
    return (f"{label:<14} {s['rate_hz']:>7.0f} {s['wait']:>7} {s['ticks']:>8d} {s['missed']:>7d} "
            f"{s['missed_pct']:>7.3f} {lu['p50']:>8.1f} {lu['p99']:>8.1f} {lu['p99.9']:>8.1f} {lu['max']:>9.1f}")


HEADER = (f"{'loop':<14} {'rate Hz':>7} {'wait':>7} {'ticks':>8} {'missed':>7} {'miss %':>7} "
          f"{'p50 us':>8} {'p99 us':>8} {'p99.9 us':>8} {'max us':>9}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="duration per rate, s")
    ap.add_argument("--rates", default=f"1000,{DEFAULT_RATE_HZ:.0f}", help="comma-separated rates, Hz")
    ap.add_argument("--wait", default="hybrid", choices=("hybrid", "sleep", "spin"))
    ap.add_argument("--spin-us", type=float, default=200.0, help="hybrid spin window, us")
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority 1..99")
    ap.add_argument("--cpus", default=None, help="CPU affinity, comma-separated indices")
    ap.add_argument("--timer-slack-ns", type=int, default=None, help="timer slack, ns")
    a = ap.parse_args(argv)
    rt: dict = {}
    if a.rt_priority is not None:
        rt["rt_priority"] = a.rt_priority
    if a.cpus:
        rt["cpu_affinity"] = [int(c) for c in a.cpus.split(",")]
    if a.timer_slack_ns is not None:
        rt["timer_slack_ns"] = a.timer_slack_ns
    print(HEADER)
    for rate in (float(r) for r in a.rates.split(",")):
        s = measure(None, rate, a.seconds, a.wait, a.spin_us * 1e-6, **rt)
        for m in s["rt_messages"]:
            print("  rt:", m)
        print(format_row("bare (floor)", s), flush=True)


if __name__ == "__main__":
    main()
