"""Interlocks that can fire: rails, stuck and drifting probes, pressure and temperature, reads, the pump.

A small fake rig behind a 0..10 V channel map (gap 20 um/V, pressure 10 kPa/V, temperature
10 degC/V): the gap follows the valve with a first-order lag, the supply pressure follows
K_sv u (0 with the pump off), and faults are injected per probe or channel.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import Command, RawSample, Rig
from drivers.errors import DeviceTimeoutError
from rigctl.control.clock import VirtualClock
from rigctl.control.estimate import GapEstimator
from rigctl.control.frame import INDEX, ProbeFault, SafetyState, TripCause, to_columns
from rigctl.control.loop import ControlLoop
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor

UM = 1e-6
GAIN = np.array([20 * UM] * 4 + [1e4, 10.0])
KSV = 1e4  # Pa/V
DT = 5e-4


class Channels:
    def __init__(self):
        self.coefficients = np.column_stack((np.zeros(6), GAIN))
        self.min_V = np.zeros(6)
        self.max_V = np.full(6, 10.0)
        self.valve_coefficients = np.array([0.0, 1.0])
        self.valve_range_V = (-10.0, 10.0)


class FaultyRig(Rig):
    name = "faulty"

    def __init__(self):
        self.h = 40 * UM
        self.p = 3e4
        self.u, self.pump = 3.0, True
        self.reads = 0
        self.rail = {}        # channel -> volts it sticks at from `rail_from`
        self.drift = {}       # probe -> m/s from `drift_from`
        self.fault_from = 0
        self.temperature_C = 25.0
        self.pump_dead = False
        self.timeouts = 0     # reads to fail from `fault_from`

    def open(self, clock):
        self.clock = clock

    def read(self):
        self.reads += 1
        t = self.clock.now()
        faulty = self.reads > self.fault_from
        if faulty and self.timeouts:
            self.timeouts -= 1
            raise DeviceTimeoutError("no answer")
        dither = 1e-3 * (self.reads % 5)
        si = np.array([self.h] * 4 + [self.p, self.temperature_C], dtype=float)
        for i, rate in self.drift.items():
            if faulty:
                si[i] += rate * (self.reads - self.fault_from) * DT
        v = si / GAIN + dither
        for ch, volts in self.rail.items():
            if faulty:
                v[ch] = volts
        return RawSample(t, v)

    def write(self, c: Command):
        self.u, self.pump = c.valve_voltage_V, c.pump_on
        self._advance()

    def _advance(self):
        target = KSV * self.u if (self.pump and not self.pump_dead) else 0.0
        self.p += (target - self.p) * (1 - math.exp(-DT / 5e-3))
        h_eq = 10 * UM + 30 * UM * self.p / 3e4  # 3 V: 30 kPa: 40 um
        self.h += (h_eq - self.h) * (1 - math.exp(-DT / 5e-3))

    def safe_state(self):
        self.u, self.pump = 0.0, False
        self._advance()

    def close(self):
        pass


def make(rig=None, **safety):
    rig = rig or FaultyRig()
    frames, events = [], []
    s = dict(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=9e4, valve_gain_Pa_per_V=KSV)
    s.update(safety)
    loop = ControlLoop(rig, Channels(), GapEstimator(mode="mean", disagreement_m=30 * UM, drift_m=5 * UM,
                                                     drift_tau_s=0.05, period_s=DT),
                       PID(kp=0.02, ki=20.0, kd=0.0, output_limits=(0.0, 10.0), error_scale=1e6),
                       SafetyMonitor(**s), VirtualClock(DT), publish=frames.append, mode="active",
                       passive_valve_voltage_V=3.0, set_point_m=40 * UM,
                       on_event=lambda t, k, d: events.append((t, k, d)))
    return loop, rig, frames, events


def trips(events):
    return [d for _, k, d in events if k == "safety" and d["to"] == "tripped"]


def test_a_railed_probe_is_not_used_and_the_gap_holds():
    loop, rig, frames, ev = make()
    rig.fault_from = 400
    rig.rail = {1: 10.0}  # probe 2 saturated at full scale
    loop.run(n_ticks=800)
    c = to_columns(frames)
    assert c["sensor_ok"][399] == 0b1111
    assert np.all(c["sensor_ok"][401:] == 0b1101)  # out from the first railed reading
    assert np.all(c["safety"][401:] != SafetyState.TRIPPED)
    assert c["gap_m"][-1] == pytest.approx(40 * UM, abs=0.2 * UM)  # the others hold it
    probe = [d for _, k, d in ev if k == "probe"]
    assert probe[0] == {"probe": 2, "healthy": False, "fault": "railed", "gap_m": pytest.approx(200 * UM)}


def test_a_drifting_probe_is_voted_out_within_the_stated_time():
    # 20 um/s on probe 3: its deviation from the mean of the four moves at 15 um/s, so a
    # 5 um threshold behind a 50 ms filter votes it out after ~0.38 s (760 ticks).
    loop, rig, frames, ev = make()
    rig.fault_from = 1000
    rig.drift = {2: 20e-6}
    loop.run(n_ticks=3000)
    c = to_columns(frames)
    out = int(np.argmax((c["sensor_ok"] & 0b0100) == 0))
    assert 1000 + 500 < out < 1000 + 1000
    assert np.all(c["sensor_ok"][out:] == 0b1011)  # latched until reset
    d = [d for _, k, d in ev if k == "probe" and d["probe"] == 3][0]
    assert d["fault"] == ProbeFault.DRIFT.label and not d["healthy"]
    # The error it let through before the vote: a quarter of its drift, under 2 um.
    assert np.max(np.abs(c["gap_m"][1000:] - 40 * UM)) < 2 * UM
    assert np.all(c["safety"] != SafetyState.TRIPPED)
    loop.trip("check probe 3")  # a reset (of a trip) forgives it, and the detector re-baselines
    loop.run(n_ticks=2)
    loop.reset_safety()
    loop.run(n_ticks=2)
    assert frames[-1][INDEX["sensor_ok"]] & 0b0100


def test_too_few_probes_trip():
    loop, rig, frames, ev = make()
    rig.fault_from = 100
    rig.rail = {0: 0.0, 1: 10.0, 2: 10.0}
    loop.run(n_ticks=200)
    t = trips(ev)
    assert t and t[0]["cause"] == "few_probes" and "min_healthy_sensors" in t[0]["reason"]
    assert frames[101][INDEX["safety"]] == SafetyState.TRIPPED  # on the first tick with one probe left
    assert frames[-1][INDEX["trip_cause"]] == TripCause.FEW_PROBES


def test_a_railed_pressure_transducer_trips():
    loop, rig, frames, ev = make()
    rig.fault_from = 100
    rig.rail = {4: 10.0}  # the transducer at its full scale: the pressure is unknown above it
    loop.run(n_ticks=200)
    t = trips(ev)
    assert t and t[0]["cause"] == "pressure_sensor"
    k = int(np.argmax(to_columns(frames)["safety"] == SafetyState.TRIPPED))
    assert k == 100 + 3 - 1  # limit_ticks = 3 readings in a row


def test_inflow_temperature_trips_above_its_limit():
    loop, rig, frames, ev = make(max_inflow_temperature_C=60.0)
    loop.run(n_ticks=50)
    rig.temperature_C = 61.0
    loop.run(n_ticks=10)
    t = trips(ev)
    assert t and t[0]["cause"] == "temperature_high" and t[0]["value"] == pytest.approx(61.0, abs=0.1)


def test_reads_that_time_out_trip_after_max_failed_reads():
    loop, rig, frames, ev = make(max_failed_reads=3)
    rig.fault_from = 100
    rig.timeouts = 2
    loop.run(n_ticks=150)
    assert not trips(ev)  # two in a row: held, recorded with NaN readings
    c = to_columns(frames)
    assert np.isnan(c["raw_gap_1_V"][100]) and np.isnan(c["raw_gap_1_V"][101])
    rig.fault_from = rig.reads
    rig.timeouts = 5
    loop.run(n_ticks=10)
    t = trips(ev)
    assert t and t[0]["cause"] == "read_failed"


def test_a_stopped_pump_trips_after_the_grace_time():
    loop, rig, frames, ev = make(min_running_pressure_Pa=2000.0, pump_grace_s=0.05)
    loop.run(n_ticks=400)
    rig.pump_dead = True  # the valve still asks for ~30 kPa; the supply decays with T_sv
    loop.run(n_ticks=400)
    t = trips(ev)
    assert t and t[0]["cause"] == "pump_lost"
    c = to_columns(frames)
    k = int(np.argmax(c["safety"] == SafetyState.TRIPPED))
    below = int(np.argmax(c["supply_pressure_Pa"][400:] < 2000.0)) + 400
    assert k - below == pytest.approx(0.05 / DT, abs=2)


def test_a_late_loop_trips_with_its_cause():
    loop, rig, frames, ev = make(max_consecutive_late=3)
    loop.run(n_ticks=10)
    loop.clock.missed_total = 0

    class Late(VirtualClock):
        def wait_next(self):
            t, d, _ = super().wait_next()
            return t, d, 1  # every tick missed a deadline

    loop.clock = Late(DT)
    loop.run(n_ticks=5)
    t = trips(ev)
    assert t and t[0]["cause"] == "late" and "max_consecutive_late 3" in t[0]["reason"]
