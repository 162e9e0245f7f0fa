"""The fixed-rate control loop: one code path for the real and the virtual clock.

One tick (see ``ARCHITECTURE.md``)::

    clock.wait_next()                  # absolute deadline (real) or +1 period (virtual)
    drain operator commands            # thread-safe queue -> events
    rig.read()                         # raw volts, acquisition time
    channel_map.to_si / in_range       # volts -> m, Pa, deg C; raw range check
    estimator.update                   # gap, tilt, runout, sensor health
    safety.update                      # ok / warning / tripped (latched)
    control                            # PID (active) | fixed voltage (passive) | manual
    limit                              # clamp to valve limits, optional slew
    rig.write(Command) | rig.safe_state()
    frame -> publish(frame)            # plain tuple in rigctl.control.frame.FIELD_NAMES order

Default rate: 2 kHz
-------------------
* The closed loop has modes of a few hundred hertz (rotor mass on the film
  stiffness) and the servovalve corner is 1/(2 pi T_sv) = 32 Hz for
  T_sv = 5 ms, so the useful control bandwidth is some tens of hertz while the
  loop must not alias or destabilise the few-hundred-hertz modes.
* A sampled loop adds about 1.5 periods of delay (zero-order hold plus one tick
  of computation). At 2 kHz that is 0.75 ms: 27 deg of phase at a 100 Hz
  crossover, 8 deg at 30 Hz, acceptable; at 1 kHz it doubles (54 deg at 100 Hz),
  which eats most of a PID's phase margin once the valve lag is added.
* A 300-500 Hz mode gets 4-7 samples per cycle at 2 kHz (Nyquist 1 kHz), enough
  for the derivative term (filtered at 1 ms, 160 Hz) to see and damp it.
* Upward, 5 kHz (200 us period) leaves too little room for the jitter of a
  shared, non-RT machine (its bare-loop p99 lateness is tens of microseconds,
  its worst case hundreds) and for the Python tick itself; and the virtual-clock
  target of 20 000 ticks/s would be only 4x real time.
So 2 kHz: delay small against the valve and the closed-loop modes, timing
feasible on ordinary hardware, 10x real time on the virtual clock.

Operator commands (set point, mode, gains, manual voltage, pump, safety reset,
trip, mark, stop) may be called from any thread: they are validated in the
caller's thread, queued on a ``collections.deque`` (atomic append/popleft) and
applied at the start of the next tick, each producing an event
``on_event(t_s, kind, detail)`` on the loop thread (keep it quick); ``kind`` is the
:class:`~rigctl.control.frame.EventKind` label the event log writes.

Safe state: while the safety monitor is tripped the loop calls
``rig.safe_state()`` instead of ``rig.write`` (its frames record ``rig.safe_command``); on any exception or
KeyboardInterrupt the loop calls ``rig.safe_state()`` then re-raises; ``run``
always ends with the rig in its safe state.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Any, Callable, Protocol

import numpy as np

from drivers.base import INPUT_CHANNELS, Command, Rig
from rigctl.control.estimate import GapEstimator
from rigctl.control.checks import number
from rigctl.control.frame import FIELD_NAMES, EventKind, Mode, SafetyState
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor
# Session states and command tickets (operator commands; see rigctl.control.states).
from rigctl.control.commands import Ticket
from rigctl.control.states import ARMED, IDLE, RUNNING, STOPPED, TRIPPED, CommandRefused, SessionState, after, refusal

#: Default loop rate, Hz (see the module docstring).
DEFAULT_RATE_HZ = 2000.0
DEFAULT_PERIOD_S = 1.0 / DEFAULT_RATE_HZ

#: Largest gap set point, m (the rig configuration's ``control.set_point_m`` allows the same).
SET_POINT_MAX_M = 5e-3

MODES = {m.label: m for m in Mode}
# Module-level names: the tick compares against them and a global lookup is the cheapest.
MODE_PASSIVE, MODE_MANUAL, MODE_ACTIVE = Mode.PASSIVE, Mode.MANUAL, Mode.ACTIVE
SAFETY_TRIPPED = SafetyState.TRIPPED
_E = EventKind

# The frame is built positionally for speed; fail at import if the schema moves.
_EXPECTED_FIELDS = (
    ("t_s", "tick", "period_s", "compute_s", "lateness_s", "missed_ticks")
    + tuple(f"raw_{c}_V" for c in INPUT_CHANNELS)
    + ("gap_1_m", "gap_2_m", "gap_3_m", "gap_4_m", "supply_pressure_Pa", "inflow_temperature_C",
       "gap_m", "tilt_x_rad", "tilt_y_rad", "runout_m", "sensor_ok", "set_point_m", "error_m",
       "p_term_V", "i_term_V", "d_term_V", "valve_voltage_V", "pump_on", "mode", "safety",
       "true_gap_m", "external_force_N", "film_force_N", "power_loss_W", "contact")
)
if FIELD_NAMES != _EXPECTED_FIELDS or INPUT_CHANNELS[:4] != ("gap_1", "gap_2", "gap_3", "gap_4"):
    raise ImportError("rigctl.control.loop builds frames positionally and is out of step with "
                      "rigctl.control.frame.FIELD_NAMES / drivers.base.INPUT_CHANNELS; update rigctl/control/loop.py")

_I_P = INPUT_CHANNELS.index("supply_pressure")
_NAN_TRUTH = (math.nan, math.nan, math.nan, math.nan, 0)


class ChannelMap(Protocol):
    """What the loop needs of the channel map (drivers.channels)."""

    def to_si(self, volts: np.ndarray) -> np.ndarray:
        """Raw volts of every input channel -> SI values, same order."""
        ...

    def in_range(self, volts: np.ndarray) -> np.ndarray:
        """Raw volts -> bool per channel, True when inside the sensor's raw range."""
        ...


class WaitClock(Protocol):
    """What the loop needs of a clock (:mod:`rigctl.control.clock`)."""

    period_s: float
    missed_total: int
    ticks: int

    def start(self) -> None: ...
    def now(self) -> float: ...
    def wait_next(self) -> tuple[float, float, int]: ...


EventCallback = Callable[[float, str, dict], None]


def _finite(name: str, value: float, unit: str) -> float:
    return number(name, value, f"a finite number of {unit}")


class ControlLoop:
    """Fixed-rate loop: read, estimate, safety, control, limit, write, publish.

    Args:
        rig: the rig (:class:`drivers.base.Rig`); opened by ``run`` with the clock
            unless ``open_rig=False``; never closed here (use ``with rig:``).
        channel_map: object with ``to_si(volts)`` and ``in_range(volts)``.
        estimator: gap estimator.
        controller: PID, output in V; its output limits should equal
            ``valve_limits_V``.
        safety: safety monitor.
        clock: :class:`rigctl.control.clock.VirtualClock` or :class:`rigctl.control.clock.RealClock`.
        publish: non-blocking sink for each frame tuple (``deque.append``,
            ``queue.put_nowait``), or None.
        mode: ``"active"`` (PID), ``"passive"`` (fixed valve voltage: the THB at
            constant supply pressure) or ``"manual"`` (operator's voltage).
        passive_valve_voltage_V: valve voltage in passive mode, V.
        manual_valve_voltage_V: initial manual voltage, V (default: passive voltage).
        valve_limits_V: ``(lo, hi)`` clamp on the valve command, V.
        slew_V_per_s: maximum rate of the valve command, V/s (None = none).
        set_point_m: gap set point, m.
        pump_on: initial pump output.
        on_event: ``on_event(t_s, kind, detail)`` callback (``kind`` an
            :class:`~rigctl.control.frame.EventKind` label), or None.
        open_rig: call ``rig.open(clock)`` on the first ``run``.
    """

    def __init__(
        self,
        rig: Rig,
        channel_map: ChannelMap,
        estimator: GapEstimator,
        controller: PID,
        safety: SafetyMonitor,
        clock: WaitClock,
        publish: Callable[[tuple], Any] | None = None,
        mode: str = "active",
        passive_valve_voltage_V: float = 5.0,
        manual_valve_voltage_V: float | None = None,
        valve_limits_V: tuple[float, float] = (0.0, 10.0),
        slew_V_per_s: float | None = None,
        set_point_m: float = 50e-6,
        pump_on: bool = True,
        on_event: EventCallback | None = None,
        open_rig: bool = True,
        start: str = "running",
    ) -> None:
        self.rig = rig
        self.channel_map = channel_map
        self.estimator = estimator
        self.pid = controller
        self.safety = safety
        self.clock = clock
        self.publish = publish
        self.on_event = on_event
        self._mode = self._check_mode(mode)
        try:
            lo, hi = (float(v) for v in valve_limits_V)
        except (TypeError, ValueError):
            raise ValueError(f"valve_limits_V={valve_limits_V!r}; allowed: a pair (lo, hi) in V") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"valve_limits_V={valve_limits_V!r} V; allowed: finite lo < hi")
        self.valve_limits_V = (lo, hi)
        self.passive_valve_voltage_V = self._check_voltage("passive_valve_voltage_V", passive_valve_voltage_V)
        self._manual_V = self._check_voltage(
            "manual_valve_voltage_V",
            self.passive_valve_voltage_V if manual_valve_voltage_V is None else manual_valve_voltage_V)
        if slew_V_per_s is not None:
            slew_V_per_s = _finite("slew_V_per_s", slew_V_per_s, "V/s")
            if slew_V_per_s <= 0:
                raise ValueError(f"slew_V_per_s={slew_V_per_s!r} V/s; allowed: > 0 V/s or None")
        self.slew_V_per_s = slew_V_per_s
        self.set_point_m = self._check_set_point(set_point_m)
        self._pump_on = bool(pump_on)
        # What rig.safe_state() drives, for the frames recorded while tripped.
        safe = rig.safe_command
        self.safe_valve_voltage_V = float(safe.valve_voltage_V)
        self.safe_pump_on = bool(safe.pump_on)
        self.open_rig = open_rig
        self._opened = False
        self._cmds: deque = deque()
        self._stop = False
        self.tick = 0
        self.last_frame: tuple | None = None
        self._last_V = self.passive_valve_voltage_V if self._mode != MODE_MANUAL else self._manual_V
        self._prev_start = math.nan
        self._fallback = False
        self._safety_state = -1
        self._period = float(clock.period_s)
        # --- session state (rigctl.control.states): idle until run() opens the rig, then
        # armed, then running straight away unless start="armed".
        if start not in ("armed", "running"):
            raise ValueError(f"start={start!r}; allowed: armed, running")
        self._start = ARMED if start == "armed" else RUNNING
        self._state = IDLE
        self._resume = RUNNING  # where a reset returns: the state a trip interrupted
        # A timer for session plans (rigctl.operator.plan): on_due(t_s) is called on the loop
        # thread at the first tick starting at or after due_s, before the command queue is
        # drained; it may queue commands (applied on that tick) and returns the next due_s.
        self.on_due: Callable[[float], float] | None = None
        self.due_s = math.inf

    # ---------------------------------------------------------------- checks
    @staticmethod
    def _check_mode(mode: str) -> Mode:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}; allowed: {', '.join(MODES)}")
        return MODES[mode]

    def _check_voltage(self, name: str, v: float) -> float:
        v = _finite(name, v, "V")
        lo, hi = self.valve_limits_V
        if not lo <= v <= hi:
            raise ValueError(f"{name}={v!r} V; allowed: {lo} .. {hi} V (valve_limits_V)")
        return v

    @staticmethod
    def _check_set_point(v: float) -> float:
        v = _finite("set_point_m", v, "m")
        if not 0.0 < v <= SET_POINT_MAX_M:
            raise ValueError(f"set_point_m={v!r} m; allowed: 0 < set_point_m <= {SET_POINT_MAX_M} m")
        return v

    # ------------------------------------------------- operator commands (any thread)
    @property
    def mode(self) -> str:
        """Current mode name."""
        return self._mode.label

    @property
    def state(self) -> str:
        """Session state name (:class:`rigctl.control.states.SessionState` label)."""
        return self._state.label

    def _queue(self, kind: EventKind, detail: dict, source: str) -> Ticket:
        """Queue a validated command with its ticket; refuse it now if the state already does.

        Commands queued before the session starts (idle) are checked when it starts."""
        ticket = Ticket(kind.label, source)
        state = self._state
        if state != IDLE:
            why = refusal(state, kind.label, self.safety.reason)
            if why is not None:
                raise CommandRefused(f"{kind.label} refused: {why}")
        self._cmds.append((kind, detail, ticket))
        return ticket

    def set_set_point(self, set_point_m: float, ramp_rate_m_s: float | None | str = "keep",
                      source: str = "python") -> Ticket:
        """Request a new gap set point, m; optionally a new ramp rate, m/s (None = step)."""
        sp = self._check_set_point(set_point_m)
        if ramp_rate_m_s != "keep" and ramp_rate_m_s is not None:
            ramp_rate_m_s = _finite("ramp_rate_m_s", ramp_rate_m_s, "m/s")
            if ramp_rate_m_s <= 0:
                raise ValueError(f"ramp_rate_m_s={ramp_rate_m_s!r} m/s; allowed: > 0 m/s or None")
        return self._queue(_E.SET_POINT, {"set_point_m": sp, "ramp_rate_m_s": ramp_rate_m_s}, source)

    def set_mode(self, mode: str, manual_valve_voltage_V: float | None = None, source: str = "python") -> Ticket:
        """Switch to ``"active"``, ``"passive"`` or ``"manual"`` (bumpless into active and manual)."""
        self._check_mode(mode)
        v = None if manual_valve_voltage_V is None else self._check_voltage(
            "manual_valve_voltage_V", manual_valve_voltage_V)
        return self._queue(_E.MODE, {"mode": mode, "manual_valve_voltage_V": v}, source)

    def set_manual_voltage(self, valve_voltage_V: float, source: str = "python") -> Ticket:
        """Set the manual-mode valve voltage, V."""
        v = self._check_voltage("valve_voltage_V", valve_voltage_V)
        return self._queue(_E.MANUAL_VOLTAGE, {"valve_voltage_V": v}, source)

    def set_gains(self, kp: float | None = None, ki: float | None = None, kd: float | None = None,
                  source: str = "python") -> Ticket:
        """Change PID gains (V/um, V/(um s), V s/um) without a bump."""
        for name, g in (("kp", kp), ("ki", ki), ("kd", kd)):
            if g is not None and not (_finite(name, g, "") >= 0.0):
                raise ValueError(f"{name}={g!r}; allowed: >= 0")
        return self._queue(_E.GAINS, {"kp": kp, "ki": ki, "kd": kd}, source)

    def set_pump(self, on: bool, source: str = "python") -> Ticket:
        """Pump output on or off (running only)."""
        return self._queue(_E.PUMP, {"pump_on": bool(on)}, source)

    def reset_safety(self, source: str = "python") -> Ticket:
        """Clear a latched trip: back to the state the trip interrupted (running resumes
        bumplessly from the safe voltage)."""
        return self._queue(_E.RESET, {}, source)

    def trip(self, reason: str = "operator trip", source: str = "python") -> Ticket:
        """Trip the safety monitor (latched; the rig goes to its safe state)."""
        return self._queue(_E.TRIP, {"reason": str(reason)}, source)

    def mark(self, text: str, source: str = "python") -> Ticket:
        """Put a mark in the event log."""
        return self._queue(_E.MARK, {"text": str(text)}, source)

    def disarm(self, source: str = "python") -> Ticket:
        """Running -> armed: the outputs go back to the safe state, the probes are still read."""
        return self._queue(_E.DISARM, {}, source)

    def stop(self, source: str = "python") -> Ticket:
        """Stop ``run`` after the current tick; the session state becomes stopped."""
        return self._queue(_E.STOP, {}, source)

    def end(self, t_s: float, reason: str) -> None:
        """The session is over (its duration reached, or an error): the state becomes stopped."""
        if self._state != STOPPED:
            self._transition(t_s, STOPPED, "loop", reason)

    # ---------------------------------------------------------------- internals
    def _event(self, t: float, kind: EventKind, detail: dict) -> None:
        cb = self.on_event
        if cb is not None:
            cb(t, kind.label, detail)

    def _transition(self, t: float, new: SessionState, source: str, reason: str = "") -> None:
        old = self._state
        self._state = new
        self._event(t, _E.STATE, {"from": old.label, "to": new.label, "source": source, "reason": reason})

    def _drain(self, t: float) -> None:
        cmds = self._cmds
        pid = self.pid
        while cmds:
            kind, d, ticket = cmds.popleft()
            state = self._state
            # The state check (rigctl.control.states): the state may have changed since
            # the command was queued, so this one is the one that counts.
            why = refusal(state, kind.label, self.safety.reason)
            if why is not None:
                ticket.settle(False, t, why)
                self._event(t, _E.REFUSED, {"command": kind.label, "source": ticket.source,
                                            "state": state.label, "reason": why})
                continue
            if kind == _E.SET_POINT:
                self.set_point_m = d["set_point_m"]
                if d["ramp_rate_m_s"] != "keep":
                    pid.set_ramp_rate(d["ramp_rate_m_s"])
                d = {"set_point_m": self.set_point_m, "ramp_rate_m_s": pid.ramp_rate}
            elif kind == _E.MODE:
                new = MODES[d["mode"]]
                old = self._mode
                requested = d["manual_valve_voltage_V"]
                if new == MODE_MANUAL:
                    # Bumpless into manual: hold the command being applied.
                    self._manual_V = self._last_V if requested is None else requested
                self._mode = new
                # Into active: the PID takes over from the applied voltage on
                # the next control step (see _control).
                pid.set_auto(False)
                # The requested manual voltage too (None: hold), so a replay re-applies it
                # exactly even behind a slew limit.
                d = {"from": old.label, "to": new.label,
                     "valve_voltage_V": self._last_V, "manual_valve_voltage_V": requested}
            elif kind == _E.MANUAL_VOLTAGE:
                self._manual_V = d["valve_voltage_V"]
            elif kind == _E.GAINS:
                pid.set_gains(d["kp"], d["ki"], d["kd"])
                d = {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd}
            elif kind == _E.PUMP:
                self._pump_on = d["pump_on"]
            elif kind == _E.RESET:
                was = self.safety.reason
                self.safety.reset()
                self._last_V = self.safe_valve_voltage_V
                pid.set_auto(False)
                d = {"was": was}
            elif kind == _E.TRIP:
                self.safety.trip(d["reason"])
            elif kind == _E.STOP:
                self._stop = True
            elif kind == _E.DISARM:
                pid.set_auto(False)
            d = dict(d, source=ticket.source)
            self._event(t, kind, d)
            new = after(state, kind.label, self._resume)
            if new != state:
                if new == TRIPPED:
                    self._resume = state
                elif state == ARMED and new == RUNNING:
                    # Out of armed nothing changes but the valve's mode: the pump stays as
                    # the safe state left it until a pump command; the interlocks start
                    # afresh, and the PID takes over bumplessly from the safe voltage.
                    self._pump_on = self.safe_pump_on
                    self._last_V = self.safe_valve_voltage_V
                    if not self.safety.tripped:
                        self.safety.reset()
                self._transition(t, new, ticket.source, d.get("reason", "") if kind == _E.TRIP else "")
            ticket.settle(True, t)

    # ---------------------------------------------------------------- the tick
    def step(self) -> tuple:
        """Run one tick (wait for its deadline first); return its frame."""
        clock = self.clock
        tick_start, deadline, missed = clock.wait_next()
        c0 = time.perf_counter_ns()
        if tick_start >= self.due_s:
            self.due_s = self.on_due(tick_start)
        if self._cmds:
            self._drain(tick_start)
        prev = self._prev_start
        period = tick_start - prev if prev == prev else self._period
        self._prev_start = tick_start
        dt = period if period > 0.0 else self._period
        lateness = tick_start - deadline

        rig = self.rig
        sample = rig.read()
        volts = sample.volts
        cm = self.channel_map
        si = cm.to_si(volts).tolist()
        ok = cm.in_range(volts).tolist()
        est = self.estimator.update(si, ok)
        gap = est.gap_m
        if est.fallback != self._fallback:
            self._fallback = est.fallback
            self._event(tick_start, _E.FALLBACK, {"active": est.fallback, "sensor_ok": est.sensor_ok})

        safety = self.safety
        # Session state: the interlocks watch a running session only (armed drives nothing).
        session = self._state
        if session == RUNNING:
            state = safety.update(gap, si[_I_P], est.n_healthy, lateness, missed)
        else:
            state = safety.state
        if state != self._safety_state:
            self._on_safety(tick_start, state)
        if state == SAFETY_TRIPPED and session == RUNNING:
            self._resume = RUNNING
            self._transition(tick_start, TRIPPED, "interlock", safety.reason)

        # Control.
        pid = self.pid
        mode = self._mode
        sp = self.set_point_m
        if state == SAFETY_TRIPPED or self._state != RUNNING:  # tripped or armed: the safe state
            if gap == gap:
                pid.update(sp, gap, dt)  # keep tracking for a bumpless restart
            u = self.safe_valve_voltage_V
            pump = self.safe_pump_on
            rig.safe_state()
        else:
            if gap == gap:
                if mode == MODE_ACTIVE:
                    if pid.auto:
                        u = pid.update(sp, gap, dt)
                    else:
                        # Handover: track this tick, then start from the applied voltage.
                        pid.update(sp, gap, dt)
                        pid.set_auto(True, self._last_V)
                        u = self._last_V
                else:
                    pid.update(sp, gap, dt)
                    u = self.passive_valve_voltage_V if mode == MODE_PASSIVE else self._manual_V
            else:
                u = self._last_V  # cannot happen untripped (NaN gap trips); hold
            # Limit: clamp, then slew.
            lo, hi = self.valve_limits_V
            if u > hi:
                u = hi
            elif u < lo:
                u = lo
            slew = self.slew_V_per_s
            if slew is not None:
                last = self._last_V
                step = slew * dt
                if u > last + step:
                    u = last + step
                elif u < last - step:
                    u = last - step
            pump = self._pump_on
            rig.write(Command(u, pump))
        self._last_V = u
        compute = (time.perf_counter_ns() - c0) * 1e-9

        truth = rig.truth()
        if truth is None:
            tr = _NAN_TRUTH
        else:
            tr = (truth.gap_m, truth.external_force_N, truth.film_force_N, truth.power_loss_W,
                  1 if truth.contact else 0)
        sp_eff = pid.set_point
        if sp_eff is None:
            sp_eff = sp
        frame = ((sample.t, self.tick, period, compute, lateness, clock.missed_total)
                 + tuple(volts.tolist()) + tuple(si)
                 + (gap, est.tilt_x_rad, est.tilt_y_rad, est.runout_m, est.sensor_ok, sp_eff, sp_eff - gap,
                    pid.p, pid.i, pid.d, u, 1 if pump else 0, mode, state)
                 + tr)
        self.tick += 1
        self.last_frame = frame
        pub = self.publish
        if pub is not None:
            pub(frame)
        return frame

    def _on_safety(self, t: float, state: SafetyState) -> None:
        old = self._safety_state
        self._safety_state = state
        if state == SAFETY_TRIPPED:
            self.pid.set_auto(False)
        if old == -1 and state == SafetyState.OK:
            return  # first tick, ok: nothing to report
        self._event(t, _E.SAFETY, {"from": "start" if old == -1 else SafetyState(old).label,
                                   "to": state.label, "reason": self.safety.reason})

    # ---------------------------------------------------------------- run
    def run(self, duration_s: float | None = None, n_ticks: int | None = None,
            progress: Callable[[int, float], Any] | None = None,
            progress_every_s: float = 0.1) -> dict:
        """Run until ``duration_s`` of loop time, ``n_ticks`` ticks, or ``stop()``.

        Args:
            duration_s: loop time to run, s (ticks whose deadline is before it run).
            n_ticks: ticks to run.
            progress: ``progress(tick, t_s)`` called every ``progress_every_s`` of
                loop time, on the loop thread.
            progress_every_s: progress interval, s.

        Returns:
            Summary: ticks, missed ticks, loop time, final safety state and reason.

        On any exception (KeyboardInterrupt included) the rig is put in its safe
        state and the exception re-raised; on every exit the rig is left in its
        safe state.
        """
        if duration_s is not None:
            duration_s = _finite("duration_s", duration_s, "s")
            if duration_s <= 0:
                raise ValueError(f"duration_s={duration_s!r} s; allowed: > 0 s or None")
        if n_ticks is not None and (not isinstance(n_ticks, int) or n_ticks < 0):
            raise ValueError(f"n_ticks={n_ticks!r}; allowed: an integer >= 0 or None")
        clock = self.clock
        period = self._period = float(clock.period_s)
        every = max(1, round(progress_every_s / period))
        end_deadline = math.inf if duration_s is None else duration_s - 1e-9 * period
        self._stop = False
        done = 0
        try:
            if self.open_rig and not self._opened:
                self.rig.open(clock)
                self._opened = True
            clock.start()
            self._prev_start = math.nan
            if self._mode == MODE_ACTIVE:
                self.pid.set_auto(False)  # start bumplessly from the initial voltage
            self._event(0.0, _E.START, {"mode": self.mode, "set_point_m": self.set_point_m,
                                       "period_s": period})
            if self._state in (IDLE, STOPPED):
                self._stop = False
                self._transition(0.0, ARMED, "loop", "rig open")
                if self._start == RUNNING:
                    self._transition(0.0, RUNNING, "config", f"mode {self.mode}")
            step = self.step
            while not self._stop and (n_ticks is None or done < n_ticks):
                frame = step()
                done += 1
                if progress is not None and done % every == 0:
                    progress(done, frame[0])
                if clock.ticks * period > end_deadline:  # next deadline at/after the end
                    break
        except BaseException as exc:
            detail = {"type": type(exc).__name__, "message": str(exc)}
            try:
                self.rig.safe_state()
            except Exception as safe_exc:  # report it, but re-raise the original cause
                detail["safe_state_error"] = f"{type(safe_exc).__name__}: {safe_exc}"
            try:
                self._event(clock.now(), _E.ERROR, detail)
            except Exception:
                pass
            raise
        self.rig.safe_state()
        summary = {
            "ticks": done,
            "missed_ticks": clock.missed_total,
            "t_end_s": clock.now(),
            "safety": self.safety.state.label,
            "safety_reason": self.safety.reason,
            "mode": self.mode,
        }
        self._event(clock.now(), _E.STOP, summary)
        return summary
