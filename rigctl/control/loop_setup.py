"""The tick's arrays of a loop: its parameters and a fresh state, from the loop's parts.

:func:`tick_arrays` writes what the configuration's parts (channel map, estimator, PID,
interlocks, observer law) and the loop's own settings say into one
:class:`~rigctl.control.tick.TickArrays`, in the slots of :mod:`rigctl.control.layout`;
:func:`frame_tuple` turns a frame row back into the tuple the per-frame sinks take.
"""
from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from rigctl.control import layout as L
from rigctl.control.estimate import GapEstimator
from rigctl.control.estimate import init_state as init_estimator
from rigctl.control.frame import FIELDS, Law, Mode
from rigctl.control.observer_design import ObserverDesign
from rigctl.control.oscillation import configure_band
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor
from rigctl.control.safety import init_state as init_safety
from rigctl.control.tick import MAX_COEFS, TickArrays


#: Frame fields of an integer type: the frame tuple carries them as ints.
_INT_FIELDS = tuple(i for i, (_, dt, _d) in enumerate(FIELDS) if dt.startswith("i"))


def frame_tuple(row: np.ndarray) -> tuple:
    """A frame row of the tick as a tuple in FIELD_NAMES order, integer fields as ints."""
    vals = row.tolist()
    for i in _INT_FIELDS:
        vals[i] = int(vals[i])
    return tuple(vals)


class ChannelMap(Protocol):
    """What the loop needs of the channel map (:class:`drivers.channels.ChannelMap`)."""

    #: Calibration polynomials of the six inputs, ascending powers, shape (6, K).
    coefficients: np.ndarray
    #: Raw range of each input, V.
    min_V: np.ndarray
    max_V: np.ndarray
    #: Valve channel: DAQ volts -> valve volts polynomial, ascending powers.
    valve_coefficients: np.ndarray
    #: DAQ output range of the valve channel, V.
    valve_range_V: tuple[float, float]


def load_channel_map(arrays: TickArrays, channel_map: ChannelMap) -> None:
    """Copy a channel map's calibration into the tick's arrays."""
    coef = np.asarray(channel_map.coefficients, dtype=float)
    vcoef = np.asarray(channel_map.valve_coefficients, dtype=float).ravel()
    if coef.shape[1] > MAX_COEFS or vcoef.size > MAX_COEFS:
        raise ValueError(f"channel calibration polynomials of degree {max(coef.shape[1], vcoef.size) - 1}; "
                         f"allowed: degree <= {MAX_COEFS - 1}")
    arrays.cal[:] = 0.0
    arrays.cal[:, :coef.shape[1]] = coef
    arrays.lim[:, 0] = channel_map.min_V
    arrays.lim[:, 1] = channel_map.max_V
    arrays.vcal[:] = 0.0
    arrays.vcal[:vcoef.size] = vcoef
    arrays.vlim[:] = channel_map.valve_range_V


def load_observer(arrays: TickArrays, design: ObserverDesign) -> None:
    """Copy an observer law's design into the tick's arrays."""
    P = arrays.P
    pl = design.plant
    arrays.ao[:] = design.a
    arrays.bo[:] = design.b
    arrays.lo[:] = design.l
    arrays.kc[:] = design.k
    has_cov = design.q is not None and design.r is not None and design.p is not None
    if has_cov:
        arrays.qo[:] = design.q
        arrays.ro[:] = design.r
        arrays.pss[:] = design.p
    P[L.P_OBS_COV] = 1.0 if has_cov else 0.0
    P[L.P_OBS_TREND_S] = design.load_trend_s
    P[L.P_OBS_H] = pl.gap_m
    P[L.P_OBS_K] = pl.stiffness_N_per_m
    P[L.P_OBS_G] = pl.force_per_Pa_m2
    P[L.P_OBS_KSV] = pl.valve_gain_Pa_per_V
    P[L.P_OBS_N] = design.n
    P[L.P_OBS_DELAY] = design.delay
    P[L.P_OBS_XMAX] = design.max_gap_error_m


def tick_arrays(channel_map: ChannelMap, estimator: GapEstimator, controller: PID, safety: SafetyMonitor,
                observer: ObserverDesign | None, *, period_s: float, mode: Mode, law: Law, set_point_m: float,
                passive_valve_voltage_V: float, manual_valve_voltage_V: float, valve_limits_V: tuple[float, float],
                slew_V_per_s: float | None, pump_on: bool, safe_valve_voltage_V: float, safe_pump_on: bool,
                handover_s: float) -> TickArrays:
    """A loop's tick arrays (all values checked by the caller; SI, V)."""
    a = TickArrays()
    P, S = a.P, a.S
    lo, hi = valve_limits_V
    load_channel_map(a, channel_map)
    estimator.configure(P, period_s)
    a.pinv[:] = estimator.pinv
    a.valid[:] = estimator.valid
    a.xy[:] = estimator.xy
    safety.configure(P)
    P[L.P_KP], P[L.P_KI], P[L.P_KD] = controller.tunings
    for slot in (L.P_SCALE, L.P_TAU_D, L.P_AW, L.P_TT):
        P[slot] = controller.P[slot]
    if observer is not None:
        load_observer(a, observer)
        P[L.P_OBS_KSV] = observer.plant.valve_gain_Pa_per_V
    P[L.P_DT] = period_s
    configure_band(P, period_s)
    P[L.P_MODE] = mode
    P[L.P_LAW] = law
    P[L.P_OUTPUTS] = 1.0
    P[L.P_SP_TARGET] = set_point_m
    P[L.P_RAMP] = controller.ramp_rate or 0.0
    P[L.P_PASSIVE_V] = passive_valve_voltage_V
    P[L.P_MANUAL_V] = manual_valve_voltage_V
    P[L.P_VMIN], P[L.P_VMAX] = lo, hi
    P[L.P_SLEW] = slew_V_per_s or 0.0
    P[L.P_PUMP] = 1.0 if pump_on else 0.0
    P[L.P_SAFE_V] = safe_valve_voltage_V
    P[L.P_SAFE_PUMP] = 1.0 if safe_pump_on else 0.0
    P[L.P_HANDOVER_S] = handover_s
    # A gap probe within 0.1 % of its span of a rail reads as railed.
    P[L.P_RAIL_V] = 1e-3 * float(np.min(a.lim[:4, 1] - a.lim[:4, 0]))
    S[:] = 0.0
    init_estimator(S)
    init_safety(S)
    S[L.S_SP] = math.nan
    S[L.S_T_PREV] = S[L.S_T_READ] = S[L.S_LOAD_PREV] = math.nan
    S[L.S_LAST_V] = passive_valve_voltage_V if mode != Mode.MANUAL else manual_valve_voltage_V
    S[L.S_LAST_PUMP] = P[L.P_PUMP]
    S[L.S_HANDOVER] = 1.0
    return a
