"""The loop's clock paced by a device's sample clock (a DAQ in hardware-timed single point)."""
from __future__ import annotations

import numpy as np
import pytest

import daqmx
from drivers.errors import DeviceTimeoutError
from rigctl.control.device_clock import DeviceClock
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.session.run import loop_clock, run_session
from rigctl.config.loading import ConfigError
from rigctl.session.run import build_rig
from drivers.channels import ChannelMap

PERIOD_NS = 1_000_000  # 1 kHz


class FakeEdges:
    """A sample clock on a fake time: edges every millisecond; the host's tick takes ``work``."""

    period_s = 1e-3

    def __init__(self) -> None:
        self.t_ns = 5 * PERIOD_NS  # the clock ran during the set-up: edge 5 is now
        self.edge = 4
        self.stalled = False

    def wait(self) -> bool:
        if self.stalled:
            self.t_ns += 100 * PERIOD_NS  # the rig's timeout: no edge came
            raise DeviceTimeoutError("no sample clock edge")
        passed = self.t_ns // PERIOD_NS
        if passed > self.edge:  # an edge went by before the wait: late, the latest is served
            self.edge = passed
            return True
        self.edge += 1
        self.t_ns = self.edge * PERIOD_NS
        return False


def test_ticks_are_the_device_edges_and_a_late_sample_is_a_missed_deadline():
    src = FakeEdges()
    clock = DeviceClock(src, time_ns=lambda: src.t_ns)
    clock.start()
    assert clock.kind == "real" and clock.period_s == 1e-3
    t, deadline, missed = clock.wait_next()
    assert (t, deadline, missed) == (0.0, 0.0, 0)  # the first edge is time zero
    for k in range(1, 4):  # ticks that end in time: one per edge, on it
        src.t_ns += 200_000
        t, deadline, missed = clock.wait_next()
        assert missed == 0 and t == pytest.approx(k * 1e-3) and deadline == t
    src.t_ns += 1_300_000  # a tick that overran by 0.3 ms: the next edge had passed
    t, deadline, missed = clock.wait_next()
    assert missed == 1 and t == pytest.approx(4.3e-3) and deadline == pytest.approx(4e-3)
    src.t_ns += 2_500_000  # one that overran 2.5 periods: an edge skipped, the next one served late
    t, deadline, missed = clock.wait_next()
    assert missed == 2 and deadline == pytest.approx(6e-3) and t - deadline == pytest.approx(0.8e-3)
    t, _, missed = clock.wait_next()  # back on the device's edges
    assert missed == 0 and t == pytest.approx(7e-3)
    assert clock.missed_total == 3 and clock.ticks == 8  # every edge since the first: ran or missed


def test_a_device_clock_that_stops_still_gives_ticks_late_by_the_time_waited():
    src = FakeEdges()
    clock = DeviceClock(src, time_ns=lambda: src.t_ns)
    clock.start()
    clock.wait_next()
    src.stalled = True
    t, deadline, missed = clock.wait_next()
    assert missed == 100 and clock.stalls == 1 and t == pytest.approx(0.1)


def _nidaqmx(tmp_path, *sets):
    # 100 Hz: a DAQ clock slow enough that a loaded test machine keeps its edges
    return load_rig_config("config/nidaqmx.toml", [f'recording.root="{tmp_path}"', 'control.law="pid"',
                                                   "loop.rate_hz=100", "loop.duration_s=0.5",
                                                   "control.passive_valve_voltage_V=0.3", *sets])


def test_a_session_on_hardware_timed_single_point_is_paced_by_the_daq(tmp_path, monkeypatch):
    # The emulated DAQ's sample clock at the loop's 100 Hz paces a real-clock session; one
    # write that stalls 35 ms (3.5 periods) makes the next samples late: missed deadlines in
    # the loop's statistics and in the frames, and the valve still goes out on the DAQ's clock.
    state = daqmx.emulate(monkeypatch)
    state["slow_write"] = (20, 3.5e-2)
    cfg, raw = _nidaqmx(tmp_path)
    res = run_session(cfg, raw, progress=False)
    s = res.summary
    assert s["ended"] == "completed", s
    assert 3 <= s["loop_missed_ticks"] <= 5
    assert state["edges_late"] >= 1
    f = open_run(res.run_dir).session_frames
    assert f["missed_ticks"][-1] == s["loop_missed_ticks"]
    steps = np.diff(f["missed_ticks"])
    assert steps.max() >= 3  # the stall: one tick skipped three or four edges
    # The valve written once a tick, each on a later edge of the DAQ's clock (after the safe
    # state of the open, before those of the end and the close).
    edges = np.array(state["ao_writes_at_edge"])[1:1 + len(f)]
    assert len(edges) == len(f) and (np.diff(edges) >= 1).all()


def test_hardware_timed_single_point_needs_the_real_clock(tmp_path, monkeypatch):
    daqmx.emulate(monkeypatch)
    cfg, _ = _nidaqmx(tmp_path, 'loop.clock="virtual"')
    rig = build_rig(cfg, ChannelMap(cfg.channels))
    with pytest.raises(ConfigError, match=r'loop.clock = "virtual": the nidaqmx rig paces the loop by its own '
                                          r'sample clock \(nidaqmx.timing\); allowed: loop.clock = "real"'):
        loop_clock(cfg, rig)
