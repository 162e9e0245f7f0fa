"""The frame: one tick's record, defined once for the recorder, live view and replay.

A frame travels as a plain tuple in :data:`FIELD_NAMES` order (cheap to build on the
loop thread); consumers turn batches of them into columns with :func:`to_columns`.
Units are SI and are part of each field's name.
"""
from __future__ import annotations

from enum import IntEnum, IntFlag
from typing import Sequence

import numpy as np

from drivers.base import INPUT_CHANNELS

# (name, numpy dtype, description). Order is the tuple order.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("t_s", "f8", "acquisition time of the rig, s"),
    ("tick", "i8", "tick index since start"),
    ("period_s", "f8", "time since the previous tick's start, s"),
    ("compute_s", "f8", "time from tick start to command written, s"),
    ("lateness_s", "f8", "tick start minus its deadline, s"),
    ("missed_ticks", "i8", "deadlines skipped so far (real clock)"),
    *((f"raw_{c}_V", "f8", f"raw signal of {c}, V") for c in INPUT_CHANNELS),
    ("gap_1_m", "f8", "gap at sensor 1, m"),
    ("gap_2_m", "f8", "gap at sensor 2, m"),
    ("gap_3_m", "f8", "gap at sensor 3, m"),
    ("gap_4_m", "f8", "gap at sensor 4, m"),
    ("supply_pressure_Pa", "f8", "measured supply pressure (gauge), Pa"),
    ("inflow_temperature_C", "f8", "measured inflow temperature, deg C"),
    ("gap_m", "f8", "estimated axial gap, m"),
    ("tilt_x_rad", "f8", "disk tilt about x, rad"),
    ("tilt_y_rad", "f8", "disk tilt about y, rad"),
    ("runout_m", "f8", "synchronous runout estimate, m"),
    ("sensor_ok", "i8", "bit i set when gap sensor i+1 is healthy"),
    ("set_point_m", "f8", "gap set point, m"),
    ("error_m", "f8", "set point minus estimated gap, m"),
    ("p_term_V", "f8", "control law's gap term: PID proportional; observer law gap feedback, V"),
    ("i_term_V", "f8", "control law's offset term: PID integral; observer law load feedforward and pressure feedback, V"),
    ("d_term_V", "f8", "control law's rate term: PID derivative; observer law gap-rate feedback, V"),
    ("gap_rate_m_s", "f8", "estimated gap rate (PID: filtered derivative; observer law: its estimate), m/s"),
    ("load_estimate_N", "f8", "observer law: estimated force on the rotor besides the film's linear response, N (NaN for the PID)"),
    ("valve_voltage_V", "f8", "servovalve voltage commanded, V"),
    ("valve_output_V", "f8", "DAQ output written for it (the valve channel's calibration), V"),
    ("pump_on", "i1", "pump output written (1 on, 0 off)"),
    ("mode", "i1", "0 passive, 1 manual, 2 active"),
    ("safety", "i1", "0 ok, 1 warning, 2 tripped"),
    ("trip_cause", "i1", "why the rig tripped (TripCause code; 0 none)"),
    ("warnings", "i1", "warning bits (WarningFlag: 1 gap, 2 pressure, 4 probes, 8 late, 16 temperature)"),
    ("true_gap_m", "f8", "simulated rig only: true gap, m (NaN on hardware)"),
    ("external_force_N", "f8", "simulated rig only: external axial force, N"),
    ("film_force_N", "f8", "simulated rig only: film force on the rotor, N"),
    ("power_loss_W", "f8", "simulated rig only: friction power loss, W"),
    ("contact", "i1", "simulated rig only: 1 while the gap is closed"),
)

FIELD_NAMES: tuple[str, ...] = tuple(f[0] for f in FIELDS)
INDEX: dict[str, int] = {name: i for i, name in enumerate(FIELD_NAMES)}
DTYPE = np.dtype([(name, dt) for name, dt, _ in FIELDS])



class _Named(IntEnum):
    """An integer code with a lower-case name: the code in frames, the name in text."""

    @property
    def label(self) -> str:
        """The name as configuration, events and the live view write it."""
        return self.name.lower()

    @classmethod
    def parse(cls, value: "str | int | _Named") -> "_Named":
        """The member named (or numbered) ``value``; ValueError listing the allowed names."""
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            member = cls.__members__.get(value.upper())
            if member is not None and member.label == value:
                return member
        elif isinstance(value, int) and not isinstance(value, bool):
            try:
                return cls(value)
            except ValueError:
                pass
        raise ValueError(f"{cls.__name__.lower()} {value!r}; allowed: {', '.join(m.label for m in cls)}")


class Mode(_Named):
    """Control mode (frame field ``mode``)."""

    PASSIVE = 0  # constant valve voltage: the THB at constant supply pressure
    MANUAL = 1   # the operator's valve voltage
    ACTIVE = 2   # PID on the gap: the ATHB


class SafetyState(_Named):
    """Safety monitor state (frame field ``safety``); a trip latches until reset."""

    OK = 0
    WARNING = 1
    TRIPPED = 2


class Law(_Named):
    """Control law of active mode (configuration key ``control.law``)."""

    PID = 0        # the paper's PID on the gap error
    OBSERVER = 1   # state feedback on a Kalman estimate of gap, gap rate, pressure and load


class TripCause(_Named):
    """Why the rig tripped (frame field ``trip_cause``); see docs/safety.md."""

    NONE = 0
    GAP_LOW = 1
    GAP_HIGH = 2
    NO_GAP = 3
    FEW_PROBES = 4
    PRESSURE_HIGH = 5
    PRESSURE_SENSOR = 6
    TEMPERATURE_HIGH = 7
    TEMPERATURE_SENSOR = 8
    READ_FAILED = 9
    LATE = 10
    PUMP_LOST = 11
    OPERATOR = 12
    RECORDING = 13
    OSCILLATION = 14   # the law limit-cycles or oscillates (rigctl.control.oscillation)
    STALL = 15         # the loop stood still longer than safety.max_stall_s between two ticks


class ProbeFault(_Named):
    """Why a gap probe is not used (probe events)."""

    OK = 0
    RAILED = 1     # NaN, out of range or at a rail of its channel
    STUCK = 2      # the same reading for stale_ticks ticks
    DRIFT = 3      # voted out: drifted against the others (latched until reset)
    DISAGREE = 4   # too far from the others' median


class WarningFlag(IntFlag):
    """Warning bits (frame field ``warnings``): not latched."""

    GAP = 1          # near a gap limit, or beyond it pending the debounce
    PRESSURE = 2     # near the pressure limit, or a pressure fault pending
    PROBES = 4       # a probe is not used (enough left)
    LATE = 8         # this tick was late
    TEMPERATURE = 16 # an inflow temperature fault pending


class EventKind(_Named):
    """What an event records; the event log on disk names it by :attr:`label`."""

    START = 0
    STOP = 1
    ERROR = 2           # an exception ended the loop
    FAULT = 3           # the recorder or the run folder failed
    DROPPED = 4         # frames the recorder could not keep up with
    MARK = 5
    SET_POINT = 6
    MODE = 7
    MANUAL_VOLTAGE = 8
    GAINS = 9
    PUMP = 10
    RESET = 11
    TRIP = 12
    SAFETY = 13         # a safety state transition
    FALLBACK = 14       # the estimator fell back from its chosen sensor (or came back)
    STATE = 15          # a session state transition (rigctl.control.states)
    REFUSED = 16        # an operator command the session state did not allow
    DISARM = 17         # running -> armed: outputs back to the safe state
    PLAN = 18           # a session plan's step started, finished or aborted
    SESSION = 19        # session metadata: operator, rig, notes, calibration files
    PROBE = 20          # a gap probe's health changed (ProbeFault)
    INJECT = 21         # a fault injected into the rig by command (the simulated rig's faults)
    CONTROL = 22        # the control socket: a bad request, a client dropped, the socket re-created
    SAFE_STATE = 23     # the session's end: the safe state driven, and the frame that records it
    OSCILLATION = 24    # an oscillation handed the rig to the passive bearing (safety.oscillation = "passive")


#: Events that are operator commands (a controller replay applies them again).
OPERATOR_EVENTS = frozenset({EventKind.SET_POINT, EventKind.MODE, EventKind.MANUAL_VOLTAGE, EventKind.GAINS,
                             EventKind.PUMP, EventKind.RESET, EventKind.TRIP, EventKind.MARK,
                             EventKind.DISARM})


def to_columns(frames: Sequence[tuple]) -> np.ndarray:
    """Batch of frame tuples -> structured array with :data:`DTYPE` (one column per field)."""
    return np.array(frames, dtype=DTYPE)
