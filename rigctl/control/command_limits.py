"""What an operator command may ask for, from every source: set points inside the gap limits,
a manual valve voltage whose supply pressure stays under the pressure limit, PID gains only
under the PID.

The loop checks every command against one :class:`CommandLimits` in the caller's thread
(:mod:`rigctl.control.operator_queue`), so the console, the control socket, a plan, a replay
and Python meet the same limits; a session plan is checked against the same object when it
is loaded, before anything is driven (:func:`rigctl.session.run.command_limits`).

The manual valve voltage's ceiling is the voltage whose steady supply pressure, by the
servovalve's equation (4) ``p = K_sv u``, is ``safety.max_supply_pressure_Pa``: with the
default 100 kPa/V valve and the 90 kPa limit, 0.9 V. It needs the valve's gain; a rig that
does not know it (hardware without ``control.observer.valve_gain_Pa_per_V``) has only the
valve's own range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from rigctl.control.checks import number
from rigctl.control.states import CommandRefused


@dataclass(frozen=True)
class CommandLimits:
    """The limits of the operator's commands (SI).

    Attributes:
        min_gap_m, max_gap_m: a set point must lie strictly between them, m (the interlocks'
            ``safety.min_gap_m`` and ``safety.max_gap_m``: a set point at or beyond one would
            ask the rotor to trip).
        valve_min_V, valve_max_V: the valve command's range, V.
        manual_max_V: highest manual (and passive) valve voltage, V: the pressure limit's
            (inf when the valve gain is not known).
        max_supply_pressure_Pa: the pressure limit, Pa; valve_gain_Pa_per_V: the valve's
            gain it was divided by, Pa/V (None: not known).
        law: the control law of active mode (``"pid"`` or ``"observer"``).
    """

    min_gap_m: float
    max_gap_m: float
    valve_min_V: float
    valve_max_V: float
    law: str = "pid"
    max_supply_pressure_Pa: float = math.inf
    valve_gain_Pa_per_V: float | None = None

    @property
    def manual_max_V(self) -> float:
        """The highest manual valve voltage, V: the valve's range, and the pressure limit's
        voltage when the valve gain is known."""
        if self.valve_gain_Pa_per_V is None or not math.isfinite(self.max_supply_pressure_Pa):
            return self.valve_max_V
        return min(self.valve_max_V, self.max_supply_pressure_Pa / self.valve_gain_Pa_per_V)

    def with_valve_gain(self, valve_gain_Pa_per_V: float | None, max_supply_pressure_Pa: float) -> "CommandLimits":
        """These limits with the pressure limit's ceiling on the manual voltage."""
        if valve_gain_Pa_per_V is not None:
            valve_gain_Pa_per_V = number("valve_gain_Pa_per_V", valve_gain_Pa_per_V, "a finite number > 0 Pa/V",
                                         positive=True)
        return replace(self, valve_gain_Pa_per_V=valve_gain_Pa_per_V,
                       max_supply_pressure_Pa=float(max_supply_pressure_Pa))

    # ------------------------------------------------------------------ checks
    def set_point(self, v: float, name: str = "set_point_m") -> float:
        """A set point, m, strictly inside the gap limits; ValueError naming the limits."""
        v = number(name, v, "a finite number of m")
        if not self.min_gap_m < v < self.max_gap_m:
            raise ValueError(f"{name}={v:g} m; allowed: between safety.min_gap_m = {self.min_gap_m:g} m and "
                             f"safety.max_gap_m = {self.max_gap_m:g} m")
        return v

    def valve_voltage(self, v: float, name: str) -> float:
        """A valve voltage inside the valve's range, V."""
        v = number(name, v, "a finite number of V")
        if not self.valve_min_V <= v <= self.valve_max_V:
            raise ValueError(f"{name}={v!r} V; allowed: {self.valve_min_V} .. {self.valve_max_V} V (valve_limits_V)")
        return v

    def manual_voltage(self, v: float, name: str = "valve_voltage_V") -> float:
        """A manual (or passive) valve voltage, V: inside the valve's range and, when the
        valve gain is known, no higher than the pressure limit allows."""
        v = self.valve_voltage(v, name)
        top = self.manual_max_V
        if v > top:
            raise ValueError(f"{name}={v!r} V; allowed: {self.valve_min_V} .. {top:.4g} V "
                             f"({top:.4g} V x {self.valve_gain_Pa_per_V:g} Pa/V = safety.max_supply_pressure_Pa "
                             f"{self.max_supply_pressure_Pa:g} Pa)")
        return v

    def gains(self) -> None:
        """CommandRefused unless the PID is the law: gains change nothing else."""
        if self.law != "pid":
            raise CommandRefused(f'gains refused: the control law is {self.law} (control.law = "{self.law}"), '
                                 'which has no PID gains; its weights are control.observer.* of the configuration')
