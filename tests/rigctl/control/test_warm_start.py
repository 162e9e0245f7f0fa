"""No frozen start: everything the loop thread calls is compiled before the first deadline.

In a fresh process (numba has loaded nothing yet; this one has run every kernel already) a
real-clock session of the simulated rig runs with every command that reaches a compiled
kernel under its law (trip, reset, mode changes; gains are refused under the default observer
law); every call numba's dispatcher makes to load or
compile a function is noted, and none may come between the clock's start and the loop's end.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

from rigctl.studies.sweep import QUICK_SETS

SCRIPT = textwrap.dedent("""
    import math, sys, time
    from numba.core import dispatcher
    from drivers.channels import ChannelMap
    from rigctl.control import clock
    from rigctl.config.rig import load_rig_config
    from rigctl.session.run import build_loop, build_rig

    window = {"open": False}
    late = []
    compile_ = dispatcher.Dispatcher.compile

    def noted(self, sig):
        if window["open"]:
            late.append(self.py_func.__qualname__)
        return compile_(self, sig)

    dispatcher.Dispatcher.compile = noted
    start = clock.RealClock.start

    def starts(self):
        window["open"] = True
        return start(self)

    clock.RealClock.start = starts
    cfg, _ = load_rig_config(None, sys.argv[1:] + ['loop.clock="real"', "safety.max_consecutive_late=1000000",
                                                       "safety.max_stall_s=0"])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 1)
    loop = build_loop(cfg, rig, cm, lambda frame: None, None)
    steps = [(0.02, lambda: loop.set_set_point(98e-6)), (0.04, lambda: loop.set_mode("passive")),
             (0.06, lambda: loop.set_mode("active")), (0.08, lambda: loop.trip("test")),
             (0.10, lambda: loop.reset_safety())]

    def due(t):
        while steps and steps[0][0] <= t:
            steps.pop(0)[1]()
        return steps[0][0] if steps else math.inf

    loop.on_due, loop.due_s = due, steps[0][0]
    try:
        loop.run(0.15)
    finally:
        window["open"] = False
        rig.close()
    assert not steps, steps
    print("compiled inside the loop:", sorted(set(late)))
""")


def test_nothing_compiles_between_the_first_deadline_and_the_end():
    r = subprocess.run([sys.executable, "-c", SCRIPT, *QUICK_SETS],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "compiled inside the loop: []" in r.stdout, r.stdout
