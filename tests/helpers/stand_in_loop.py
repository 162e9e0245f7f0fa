"""A loop on a stand-in rig: a first-order plant behind a channel map of plain gains, on the
virtual clock, and what the loop, state, console and socket tests build from it."""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from drivers.base import Command, RawSample, Rig, Truth
from rigctl.control.clock import VirtualClock
from rigctl.control.estimate import GapEstimator
from rigctl.control.loop import ControlLoop
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor

UM = 1e-6
M_PER_V = 20e-6  # gap sensors: 0..10 V -> 0..200 um
PA_PER_V = 1e5
C_PER_V = 10.0


class StandInChannels:
    """What the loop needs of drivers.channels: a gain per channel, 0..10 V range, identity valve."""

    def __init__(self):
        self.gain = np.array([M_PER_V] * 4 + [PA_PER_V, C_PER_V])
        self.coefficients = np.column_stack((np.zeros(6), self.gain))
        self.min_V = np.zeros(6)
        self.max_V = np.full(6, 10.0)
        self.valve_coefficients = np.array([0.0, 1.0])
        self.valve_range_V = (-10.0, 10.0)

    def to_si(self, volts: np.ndarray) -> np.ndarray:
        return volts * self.gain

    def in_range(self, volts: np.ndarray) -> np.ndarray:
        return (volts >= 0.0) & (volts <= 10.0)


class FirstOrderRig(Rig):
    """Gap h relaxes to h_base + k V with time constant tau; one plant step per write."""

    name = "fake"

    def __init__(self, h0=40 * UM, h_base=20 * UM, k_m_per_V=4 * UM, tau_s=5e-3, tilt=(0.0, 0.0),
                 with_truth=False, fail_at_read=None, fail_exc=RuntimeError):
        self.h = h0
        self.h_base, self.k, self.tau = h_base, k_m_per_V, tau_s
        self.tilt = tilt
        self.with_truth = with_truth
        self.fail_at_read = fail_at_read
        self.fail_exc = fail_exc
        self.reads = 0
        self.writes: list[Command] = []
        self.safe_calls = 0
        self.opened = False
        self.closed = False
        self.in_safe_state = False
        self.force = 0.0  # extra gap offset, m (a disturbance)

    def open(self, clock):
        self.clock = clock
        self.opened = True

    def read(self) -> RawSample:
        self.reads += 1
        if self.fail_at_read is not None and self.reads >= self.fail_at_read:
            raise self.fail_exc("sensor bus fault")
        r = 0.05
        tx, ty = self.tilt
        gaps = [self.h + math.tan(tx) * r * math.sin(math.radians(a)) - math.tan(ty) * r * math.cos(math.radians(a))
                for a in (0, 90, 180, 270)]
        # A little deterministic dither so no sensor looks stale.
        d = 1e-4 * (self.reads % 3)
        volts = np.array([g / M_PER_V + d for g in gaps] + [3.0 + d, 2.3])
        return RawSample(self.clock.now(), volts)

    def write(self, command: Command) -> None:
        self.writes.append(command)
        self.in_safe_state = False
        self._advance(command.valve_voltage_V)

    def _advance(self, v):
        dt = self.clock.period_s
        h_eq = self.h_base + self.k * v + self.force
        self.h += (h_eq - self.h) * (1.0 - math.exp(-dt / self.tau))

    def safe_state(self) -> None:
        self.safe_calls += 1
        self.in_safe_state = True
        self._advance(0.0)

    def close(self) -> None:
        self.closed = True

    def truth(self):
        if not self.with_truth:
            return None
        return Truth(gap_m=self.h, gap_rate_m_s=0.0, external_force_N=-1.0, film_force_N=2.0,
                     supply_pressure_Pa=3e5, power_loss_W=4.0, contact=False)


def make_loop(rig=None, mode="active", period_s=5e-4, pid=None, safety=None, events=None, **kw):
    rig = rig or FirstOrderRig()
    frames: deque = deque()
    pid = pid or PID(kp=0.05, ki=20.0, kd=0.0, output_limits=(0.0, 10.0), derivative_filter_s=1e-3,
                     error_scale=1e6)
    safety = safety or SafetyMonitor(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6)
    ev = events if events is not None else []
    loop = ControlLoop(rig, StandInChannels(), GapEstimator(mode="sensor", disagreement_m=20 * UM), pid, safety,
                       VirtualClock(period_s), publish=frames.append, mode=mode,
                       passive_valve_voltage_V=kw.pop("passive_valve_voltage_V", 5.0),
                       set_point_m=kw.pop("set_point_m", 40 * UM),
                       on_event=lambda t, kind, d: ev.append((t, kind, d)), **kw)
    return loop, rig, frames, ev
