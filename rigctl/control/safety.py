"""Limits and watchdog: ok / warning / tripped, latched until reset.

The interlocks are compiled (:mod:`rigctl.control.interlocks`, which lists every trip
cause and its order) and run inside the tick; :class:`SafetyMonitor` is their Python
view with the same numbers, and :func:`describe` turns a cause, its value and its
limit into the sentence events and summaries carry. A trip latches: the state stays
tripped, whatever the signals do, until :meth:`SafetyMonitor.reset`. While tripped the
loop commands the rig's safe state. docs/safety.md is the safety model.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from rigctl.control import layout as L
from rigctl.control.checks import number
from rigctl.control.estimate_kernel import new_event_buffer
from rigctl.control.frame import INDEX, SafetyState, TripCause, WarningFlag
from rigctl.control.interlocks import clear_trip, interlocks
from rigctl.control.oscillation import ACTIONS as OSC_ACTIONS
from rigctl.control.settings import SafetySettings

_TRIPPED = SafetyState.TRIPPED


#: The default limits, of :class:`SafetyMonitor` and of the rig configuration's ``[safety]`` alike.
DEFAULTS = SafetySettings()


def describe(cause: TripCause | int, value: float, limit: float, operator_reason: str = "") -> str:
    """The sentence for a trip: what crossed which limit, in the rig's units."""
    c = TripCause(int(cause))
    if c == TripCause.GAP_LOW:
        return f"gap {value * 1e6:.2f} um beyond min_gap_m {limit * 1e6:.2f} um"
    if c == TripCause.GAP_HIGH:
        return f"gap {value * 1e6:.2f} um beyond max_gap_m {limit * 1e6:.2f} um"
    if c == TripCause.NO_GAP:
        return "no gap estimate (no healthy sensor)"
    if c == TripCause.FEW_PROBES:
        return f"{value:.0f} healthy gap sensors < min_healthy_sensors {limit:.0f}"
    if c == TripCause.PRESSURE_HIGH:
        return f"supply pressure {value:.0f} Pa above max_supply_pressure_Pa {limit:.0f} Pa"
    if c == TripCause.PRESSURE_SENSOR:
        return f"supply pressure sensor at a rail or out of range (reads {value:.0f} Pa)"
    if c == TripCause.TEMPERATURE_HIGH:
        return f"inflow temperature {value:.1f} degC above max_inflow_temperature_C {limit:.1f} degC"
    if c == TripCause.TEMPERATURE_SENSOR:
        return f"inflow temperature sensor at a rail or out of range (reads {value:.1f} degC)"
    if c == TripCause.READ_FAILED:
        return f"{value:.0f} failed reads in a row (max_failed_reads {limit:.0f})"
    if c == TripCause.LATE:
        return f"{value:.0f} deadlines missed or late in a row (max_consecutive_late {limit:.0f})"
    if c == TripCause.STALL:
        return f"the loop stood still {value * 1e3:.1f} ms beyond its period (max_stall_s {limit * 1e3:.1f} ms)"
    if c == TripCause.PUMP_LOST:
        return (f"supply pressure {value:.0f} Pa below min_running_pressure_Pa {limit:.0f} Pa with the pump on "
                "and the valve open (pump stopped?)")
    if c == TripCause.OSCILLATION:
        if limit >= 1e-2:  # the limit-cycle criterion: a fraction of the time
            return (f"oscillation: the valve command at a limit {value * 100:.0f} % of the time, in and out of it "
                    f"(a limit cycle; oscillation_limit_fraction {limit * 100:.0f} %)")
        return (f"oscillation: the gap's band above the load's lines at {value * 1e6:.2f} um rms "
                f"(oscillation_gap_rms_m {limit * 1e6:.2f} um)")
    if c == TripCause.RECORDING:
        return operator_reason or "the recording failed"
    if c == TripCause.OPERATOR:
        return operator_reason or "operator trip"
    return ""


def probes_out_of_range(row: np.ndarray, lim: np.ndarray, cal: np.ndarray, rail_V: float) -> str:
    """When every gap probe that is not healthy reads at a rail of its span: the rotor is
    past the probes' range, said as such (``""`` otherwise, and for probes that failed in
    other ways). ``row`` is the tick's frame, ``lim`` the raw range (min_V, max_V) and
    ``cal`` the calibration polynomial (ascending powers) of each input, ``rail_V`` how
    close to a rail counts as at it."""
    far, near = [], []
    top = bottom = math.nan
    for i in range(4):
        v = float(row[INDEX[f"raw_gap_{i + 1}_V"]])
        lo, hi = float(lim[i, 0]), float(lim[i, 1])
        at_lo, at_hi = v == v and v <= lo + rail_V, v == v and v >= hi - rail_V
        if not (at_lo or at_hi):
            continue
        g_lo, g_hi = (float(np.polynomial.polynomial.polyval(x, cal[i])) for x in (lo, hi))
        # The rail whose gap is the larger end of the span: the rotor beyond it, farther away.
        beyond_far = (at_hi and g_hi >= g_lo) or (at_lo and g_lo > g_hi)
        (far if beyond_far else near).append(i + 1)
        top, bottom = max(g_lo, g_hi), min(g_lo, g_hi)
    if far and not near:
        return (f"the rotor is past the probes' range: probe{'s' if len(far) > 1 else ''} "
                f"{', '.join(map(str, far))} at the far end of their span (gap above {top * 1e6:.0f} um)")
    if near and not far:
        return (f"the rotor is closer than the probes' range: probe{'s' if len(near) > 1 else ''} "
                f"{', '.join(map(str, near))} at the near end of their span (gap below {bottom * 1e6:.0f} um)")
    return ""


def describe_warnings(bits: int, gap_m: float, p: float, n_healthy: int) -> str:
    """The sentence for a warning state's bits."""
    w = WarningFlag(int(bits))
    out = []
    if w & WarningFlag.GAP:
        out.append(f"gap {gap_m * 1e6:.2f} um near its limits")
    if w & WarningFlag.PRESSURE:
        out.append(f"supply pressure {p:.0f} Pa near max")
    if w & WarningFlag.TEMPERATURE:
        out.append("inflow temperature fault pending")
    if w & WarningFlag.PROBES:
        out.append(f"{n_healthy}/4 gap sensors healthy")
    if w & WarningFlag.LATE:
        out.append("late tick")
    return "; ".join(out)


def configure(P: np.ndarray, *, min_gap_m: float, max_gap_m: float, max_supply_pressure_Pa: float,
              max_inflow_temperature_C: float, min_healthy_sensors: int, max_consecutive_late: int,
              late_threshold_s: float | None, limit_ticks: int, max_failed_reads: int, max_stall_s: float,
              min_running_pressure_Pa: float, pump_grace_s: float, warn_gap_margin_m: float,
              warn_pressure_fraction: float, valve_gain_Pa_per_V: float, oscillation: str = DEFAULTS.oscillation,
              oscillation_window_s: float = DEFAULTS.oscillation_window_s,
              oscillation_limit_fraction: float = DEFAULTS.oscillation_limit_fraction,
              oscillation_limit_entries_per_s: float = DEFAULTS.oscillation_limit_entries_per_s,
              oscillation_gap_rms_m: float = DEFAULTS.oscillation_gap_rms_m,
              oscillation_band_Hz: float = DEFAULTS.oscillation_band_Hz) -> None:
    """Write the interlocks' limits into a tick parameter array ``P`` (SI); the oscillation
    interlock's band filter is set for the loop period by
    :func:`rigctl.control.oscillation.configure_band`."""
    P[L.P_MIN_GAP] = min_gap_m
    P[L.P_MAX_GAP] = max_gap_m
    P[L.P_MAX_P] = max_supply_pressure_Pa
    P[L.P_MAX_TEMP] = max_inflow_temperature_C
    P[L.P_MIN_HEALTHY] = min_healthy_sensors
    P[L.P_MAX_LATE] = max_consecutive_late
    P[L.P_LATE_THR] = late_threshold_s or 0.0
    P[L.P_LIMIT_TICKS] = limit_ticks
    P[L.P_MAX_FAILED_READS] = max_failed_reads
    P[L.P_MAX_STALL_S] = max_stall_s
    P[L.P_MIN_P_RUN] = min_running_pressure_Pa
    P[L.P_PUMP_GRACE_S] = pump_grace_s
    P[L.P_WARN_GAP] = warn_gap_margin_m
    P[L.P_WARN_P_FRAC] = warn_pressure_fraction
    P[L.P_OBS_KSV] = valve_gain_Pa_per_V
    P[L.P_OSC_ACTION] = OSC_ACTIONS[oscillation]
    P[L.P_OSC_TAU] = oscillation_window_s
    P[L.P_OSC_FRACTION] = oscillation_limit_fraction
    P[L.P_OSC_ENTRIES] = oscillation_limit_entries_per_s
    P[L.P_OSC_RMS] = oscillation_gap_rms_m
    P[L.P_OSC_BAND] = oscillation_band_Hz


def init_state(S: np.ndarray) -> None:
    """The interlocks' part of a fresh tick state: ok, nothing pending."""
    clear_trip(S)
    S[L.S_PUMP_ON_T] = math.nan


class SafetyMonitor:
    """Limits and watchdog (defaults: :data:`DEFAULTS`).

    Args:
        settings: the limits (:class:`~rigctl.control.settings.SafetySettings`, the rig
            configuration's ``[safety]``, which documents each one); without them,
            ``**values`` are its fields (``min_gap_m``, ``max_gap_m``,
            ``max_supply_pressure_Pa``, ``max_consecutive_late``, ...; units in their
            names) and the rest its defaults.
        valve_gain_Pa_per_V: the valve's gain, for the pump check's target pressure, Pa/V.

    Raises:
        ValueError: a value out of its range (``pydantic.ValidationError`` names the key).
    """

    def __init__(self, settings: SafetySettings | None = None, *, valve_gain_Pa_per_V: float = 1e5,
                 **values: Any) -> None:
        if settings is None:
            settings = SafetySettings(**values)
        elif values:
            raise TypeError(f"SafetyMonitor: settings or values ({', '.join(values)}), not both")
        self.settings = settings
        self.valve_gain_Pa_per_V = number("valve_gain_Pa_per_V", valve_gain_Pa_per_V,
                                          "a finite number > 0 Pa/V", positive=True)
        self.P = np.zeros(L.N_P)
        self.configure(self.P)
        self.S = np.zeros(L.N_S)
        init_state(self.S)
        self._ev = new_event_buffer(L.EV_CAPACITY)
        #: Why the state is what it is ("" when ok).
        self.reason = ""
        self._operator_reason = ""
        self._t = 0.0

    def configure(self, P: np.ndarray) -> None:
        """Write these limits into a tick parameter array ``P``."""
        configure(P, **self.settings.model_dump(), valve_gain_Pa_per_V=self.valve_gain_Pa_per_V)

    @property
    def state(self) -> SafetyState:
        """The current state."""
        return SafetyState(int(self.S[L.S_STATE]))

    @property
    def cause(self) -> TripCause:
        """Why the latched trip happened (NONE while not tripped)."""
        return TripCause(int(self.S[L.S_CAUSE]))

    @property
    def late_count(self) -> int:
        """Deadlines missed (or ticks late) in a row."""
        return int(self.S[L.S_LATE_COUNT])

    @property
    def tripped(self) -> bool:
        """True while latched tripped."""
        return self.state == _TRIPPED

    def trip(self, reason: str, cause: TripCause = TripCause.OPERATOR) -> None:
        """Trip from outside (operator stop, rig fault, the recording); latches at the next update."""
        if not self.tripped:
            self._operator_reason = reason
            self.S[L.S_EXT_CAUSE] = int(cause)
            self.S[L.S_STATE] = _TRIPPED
            self.S[L.S_CAUSE] = int(cause)
            self.reason = reason

    def reset(self) -> None:
        """Clear a trip (the next update re-evaluates every condition)."""
        clear_trip(self.S)
        self.reason = ""

    def update(self, gap_m: float, supply_pressure_Pa: float, n_healthy: int,
               lateness_s: float = 0.0, missed: int = 0, *, inflow_temperature_C: float = 20.0,
               pressure_ok: bool = True, temperature_ok: bool = True, read_ok: bool = True,
               pump_on: bool = False, valve_voltage_V: float = 0.0, t_s: float | None = None,
               elapsed_s: float | None = None) -> SafetyState:
        """Evaluate one tick; return the state.

        Args:
            gap_m: estimated gap, m (NaN when no sensor is healthy).
            supply_pressure_Pa: measured supply pressure, Pa.
            n_healthy: number of healthy gap sensors.
            lateness_s: this tick's start minus its deadline, s.
            missed: deadlines missed just before this tick.
            inflow_temperature_C: measured inflow temperature, degC.
            pressure_ok, temperature_ok: those channels' raw signals in range and off their rails.
            read_ok: this tick's read succeeded.
            pump_on: the pump output applied; valve_voltage_V: the valve voltage applied, V.
            t_s: tick start, s (default: 1 ms after the previous update).
            elapsed_s: time since the previous tick's start, s, for the stall check (None: not checked).
        """
        self._t = (self._t + 1e-3) if t_s is None else float(t_s)
        elapsed = 0.0 if elapsed_s is None else float(elapsed_s)
        S = self.S
        S[L.S_NEV] = 0.0
        st = interlocks(self.P, S, self._t, float(gap_m), float(n_healthy), float(supply_pressure_Pa),
                        bool(pressure_ok), float(inflow_temperature_C), bool(temperature_ok), float(lateness_s),
                        float(missed), bool(read_ok), bool(pump_on), float(valve_voltage_V), self._ev, True,
                        elapsed)
        state = SafetyState(st)
        if state == _TRIPPED:
            if int(S[L.S_NEV]):  # tripped on this update
                self.reason = describe(self.cause, S[L.S_CAUSE_VALUE], S[L.S_CAUSE_LIMIT], self._operator_reason)
        elif state == SafetyState.WARNING:
            self.reason = describe_warnings(int(S[L.S_WARN]), gap_m, supply_pressure_Pa, n_healthy)
        else:
            self.reason = ""
        return state
