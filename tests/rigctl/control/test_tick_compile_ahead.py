"""A first session's tick, compiled by another process into numba's cache.

In a fresh interpreter with an empty numba cache: the cache has no tick, ``start``
launches the compiling process (from a folder holding another, broken ``rigctl``: the
child must compile this checkout's), ``finish`` waits for it, and then the tick for the
loop's argument types loads from the cache (a hit, no miss: the child compiled the
overload the loop asks for); once cached, nothing more is started. And the loop starts it
before opening its rig and waits for it before its own warm-up calls the tick.
"""
from __future__ import annotations

from rigctl.control import compile_ahead
from rigctl.control.clock import VirtualClock
from rigctl.control.estimate import GapEstimator
from rigctl.control.loop import ControlLoop
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor
from tests.helpers.fresh_numba import run_fresh
from stand_in_loop import UM, FirstOrderRig, StandInChannels

SCRIPT = """
import numpy as np
from numba import typeof
from drivers.processes import is_cached
from rigctl.control import compile_ahead as ca
from rigctl.control.tick import tick

assert not is_cached(tick)
ca.start()
first = ca._AHEAD.started
assert first is not None
ca.finish()
assert first.returncode == 0
assert is_cached(tick) and tick.overloads == {}
tick.compile(tuple(typeof(a) for a in ca.tick_args(np.zeros(8))))
assert sum(tick.stats.cache_misses.values()) == 0, tick.stats
assert sum(tick.stats.cache_hits.values()) == 1, tick.stats
ca.start()
assert ca._AHEAD.started is None  # cached now: no process
print("ok")
"""


def test_the_tick_loads_from_the_cache_another_process_filled(tmp_path):
    # From a folder holding another (broken) rigctl/: the compiling process must compile
    # this checkout's kernels all the same (python -c would put the current folder first).
    run_fresh(SCRIPT, tmp_path, "rigctl")


class OpenRecordingRig(FirstOrderRig):
    """Notes the order of the loop's compile-ahead calls and its own open."""

    def __init__(self, calls, **kw):
        super().__init__(**kw)
        self.calls = calls

    def open(self, clock):
        self.calls.append("open")
        super().open(clock)


def test_the_loop_starts_the_compile_before_opening_the_rig_and_waits_before_its_warm_up(monkeypatch):
    calls: list[str] = []
    monkeypatch.setattr(compile_ahead, "start", lambda: calls.append("start"))
    monkeypatch.setattr(compile_ahead, "finish", lambda timeout_s=120.0: calls.append("finish"))
    rig = OpenRecordingRig(calls)
    loop = ControlLoop(rig, StandInChannels(), GapEstimator(mode="sensor", disagreement_m=20 * UM),
                       PID(kp=0.05, ki=20.0, kd=0.0, output_limits=(0.0, 10.0), error_scale=1e6),
                       SafetyMonitor(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6),
                       VirtualClock(5e-4), publish=lambda f: None, mode="active", set_point_m=40 * UM)
    loop.run(n_ticks=5)
    assert calls == ["start", "open", "finish"]
