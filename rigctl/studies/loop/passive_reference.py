"""The passive bearing as the rig runs it: the simulated rig's own plant at the passive mode's
constant valve voltage, under its load, for the reductions ``rigctl analyse`` prints.

The passive bearing (the THB) sits where its constant supply pressure carries the load,
not at the active bearing's set point: with the default configuration 2.99 kPa carries
the mean load at about 70 um, where the film is three times stiffer than at 99 um. Its
oscillation is large (tens of micrometres) and the film's force is far from linear over
it, so it is not taken from a linear model: the simulated rig integrates it (the same
plant a ``rigctl run --mode passive`` session drives), noise-free in effect, since
nothing feeds the probes back.
"""
from __future__ import annotations

import numpy as np

from drivers.base import Command, Rig
from drivers.channels import ChannelMap


class _StepClock:
    """A clock the caller moves (s)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def passive_bearing(rig: Rig, channel_map: ChannelMap, valve_voltage_V: float, valve_gain_Pa_per_V: float,
                    period_s: float, duration_s: float, window_s: float) -> dict[str, float | bool]:
    """The true gap of ``rig`` with the valve held at ``valve_voltage_V`` (V), sampled every
    ``period_s`` for ``duration_s`` from the rig's initial state; figures over the last
    ``window_s`` (s): mean gap and peak-to-peak (m), whether the surfaces touched.
    The rig is opened and closed here.
    """
    clock = _StepClock()
    n = int(round(duration_s / period_s))
    first = n - int(round(window_s / period_s))
    truth = np.zeros(5)
    gap = np.empty(n)
    touched = False
    command = Command(valve_voltage_V=channel_map.valve_to_volts(valve_voltage_V), pump_on=True)
    rig.open(clock)
    try:
        rig.write(command)
        for k in range(n):
            clock.t = k * period_s
            rig.read()
            rig.write(command)  # every tick, as the loop does: the device's watchdog sees a host
            rig.fill_truth(truth)
            gap[k] = truth[0]
            touched = touched or (k >= first and truth[4] != 0.0)
    finally:
        rig.close()
    held = gap[first:]
    return {"valve_voltage_V": float(valve_voltage_V),
            "supply_pressure_Pa": float(valve_gain_Pa_per_V * valve_voltage_V),
            "mean_gap_m": float(held.mean()), "peak_to_peak_m": float(np.ptp(held)), "contact": bool(touched),
            "duration_s": float(duration_s), "window_s": float(window_s)}
