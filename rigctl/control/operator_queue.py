"""The operator's commands to a running loop: checked, queued, applied at the start of a tick.

Every command (console, control socket, plan, Python, replay) is validated in the
caller's thread, refused at once if the session state already forbids it
(:mod:`rigctl.control.states`), queued with a ticket (:mod:`rigctl.control.commands`) and
applied by the loop thread at the start of the next tick (:meth:`CommandQueue._drain`),
where the state is checked again; each becomes an event with its source. Applying a
command writes the tick's parameters (:mod:`rigctl.control.layout`), never its
arithmetic.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Callable, Mapping

import numpy as np

from rigctl.control import layout as L
from rigctl.control.checks import number
from rigctl.control.command_limits import CommandLimits
from rigctl.control.commands import Ticket
from rigctl.control.estimate_kernel import reset_votes
from rigctl.control.frame import EventKind, Mode, SafetyState, TripCause
from rigctl.control.interlocks import clear_trip
from rigctl.control.pid_kernel import pid_retune
from rigctl.control.states import ARMED, IDLE, RUNNING, STOPPED, TRIPPED, CommandRefused, SessionState, after, refusal
from rigctl.control.tick import TickArrays

#: Largest gap set point the configuration's schema takes, m; a command's set point must
#: also lie inside the interlocks' gap limits (:class:`CommandLimits`).
SET_POINT_MAX_M = 5e-3
#: Commands a tripped session takes as the choice its reset applies (nothing is driven meanwhile).
FOR_RESET = ("mode", "manual_voltage", "pump")

MODES = {m.label: m for m in Mode}
_E = EventKind
_TRIPPED = float(SafetyState.TRIPPED)
EventCallback = Callable[[float, str, dict], None]


def _finite(name: str, value: float, unit: str) -> float:
    return number(name, value, f"a finite number of {unit}")


class CommandQueue:
    """The command half of :class:`rigctl.control.loop.ControlLoop` (its state lives there)."""

    rig: Any
    arrays: TickArrays
    safety: Any
    on_event: EventCallback | None
    valve_limits_V: tuple[float, float]
    safe_valve_voltage_V: float
    safe_pump_on: bool
    _cmds: deque
    _state: SessionState
    _resume: SessionState
    _stop: bool
    _trip_reason: str
    law: Any
    _limits: CommandLimits | None = None
    _ended = False
    #: What the operator chose while tripped (kinds of :data:`FOR_RESET`): reset applies it.
    _chosen_for_reset: frozenset = frozenset()

    @property
    def limits(self) -> CommandLimits:
        """What a command may ask for (:class:`~rigctl.control.command_limits.CommandLimits`):
        the interlocks' gap limits and the valve's range, and once
        :meth:`limit_manual_pressure` knows the valve's gain, the pressure limit's voltage."""
        if self._limits is None:
            s = self.safety.settings
            lo, hi = self.valve_limits_V
            self._limits = CommandLimits(s.min_gap_m, s.max_gap_m, lo, hi, law=self.law.label)
        return self._limits

    def limit_manual_pressure(self, valve_gain_Pa_per_V: float | None) -> None:
        """Cap the manual and passive valve voltage at what ``safety.max_supply_pressure_Pa``
        allows through a valve of this gain (Pa/V; None: not known, the valve's range only).

        ValueError naming the key when the configured passive or manual voltage is above it."""
        limits = self.limits.with_valve_gain(valve_gain_Pa_per_V, self.safety.settings.max_supply_pressure_Pa)
        limits.manual_voltage(self.passive_valve_voltage_V, "control.passive_valve_voltage_V")
        limits.manual_voltage(float(self.arrays.P[L.P_MANUAL_V]), "control.manual_valve_voltage_V")
        self._limits = limits

    # ---------------------------------------------------------------- checks
    @staticmethod
    def _check_mode(mode: str) -> Mode:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r}; allowed: {', '.join(MODES)}")
        return MODES[mode]

    def _check_voltage(self, name: str, v: float) -> float:
        return self.limits.valve_voltage(v, name)

    def _check_set_point(self, v: float) -> float:
        return self.limits.set_point(v)

    @staticmethod
    def _warm_up_commands(P: np.ndarray, S: np.ndarray) -> None:
        """Call the commands' compiled kernels once, on copies of the tick's ``P`` and ``S``:
        numba loads (or compiles) them before the clock starts, not in a tick's slot."""
        pid_retune(P, S, 0.0, 0.0, 0.0)
        clear_trip(S)
        reset_votes(S)

    # ------------------------------------------------- operator commands (any thread)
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
        """Request a new gap set point, m (strictly inside the gap limits); optionally a new
        ramp rate, m/s (None = step)."""
        sp = self._check_set_point(set_point_m)
        if ramp_rate_m_s != "keep" and ramp_rate_m_s is not None:
            ramp_rate_m_s = _finite("ramp_rate_m_s", ramp_rate_m_s, "m/s")
            if ramp_rate_m_s <= 0:
                raise ValueError(f"ramp_rate_m_s={ramp_rate_m_s!r} m/s; allowed: > 0 m/s or None")
        return self._queue(_E.SET_POINT, {"set_point_m": sp, "ramp_rate_m_s": ramp_rate_m_s}, source)

    def set_mode(self, mode: str, manual_valve_voltage_V: float | None = None, source: str = "python") -> Ticket:
        """Switch to ``"active"``, ``"passive"`` or ``"manual"`` (bumpless into active and manual;
        into manual without a voltage, the one applied, capped at the pressure limit's).
        While tripped: the mode the reset will resume in."""
        self._check_mode(mode)
        v = None if manual_valve_voltage_V is None else self.limits.manual_voltage(
            manual_valve_voltage_V, "manual_valve_voltage_V")
        return self._queue(_E.MODE, {"mode": mode, "manual_valve_voltage_V": v}, source)

    def set_manual_voltage(self, valve_voltage_V: float, source: str = "python") -> Ticket:
        """Set the manual-mode valve voltage, V (at most what the pressure limit allows). While
        tripped: the voltage the reset will apply in manual mode."""
        v = self.limits.manual_voltage(valve_voltage_V, "valve_voltage_V")
        return self._queue(_E.MANUAL_VOLTAGE, {"valve_voltage_V": v}, source)

    def set_gains(self, kp: float | None = None, ki: float | None = None, kd: float | None = None,
                  source: str = "python") -> Ticket:
        """Change the PID's gains (V/mm, V/(mm s), V s/mm) without a bump; refused
        (:class:`CommandRefused`) under any other law."""
        self.limits.gains()
        for name, g in (("kp", kp), ("ki", ki), ("kd", kd)):
            if g is not None and not (_finite(name, g, "") >= 0.0):
                raise ValueError(f"{name}={g!r}; allowed: >= 0")
        return self._queue(_E.GAINS, {"kp": kp, "ki": ki, "kd": kd}, source)

    def set_pump(self, on: bool, source: str = "python") -> Ticket:
        """Pump output on or off (running; while tripped, what the reset will apply)."""
        return self._queue(_E.PUMP, {"pump_on": bool(on)}, source)

    def reset_safety(self, source: str = "python") -> Ticket:
        """Clear a latched trip and the probes' drift votes: back to the state the trip
        interrupted, from the safe command, never the one that tripped (active mode takes over
        bumplessly from the safe voltage, manual mode holds it), unless the operator chose the
        mode, the manual voltage or the pump while tripped: then those."""
        return self._queue(_E.RESET, {}, source)

    def trip(self, reason: str = "operator trip", source: str = "python",
             cause: TripCause = TripCause.OPERATOR) -> Ticket:
        """Trip the interlocks (latched; the rig goes to its safe state)."""
        return self._queue(_E.TRIP, {"reason": str(reason), "cause": TripCause(cause)}, source)

    def mark(self, text: str, source: str = "python") -> Ticket:
        """Put a mark in the event log."""
        return self._queue(_E.MARK, {"text": str(text)}, source)

    def inject_fault(self, keys: Mapping[str, Any], source: str = "python") -> Ticket:
        """Inject a fault into the rig (the simulated rig: the keys of a ``[[sim.faults]]``
        table; without ``start_s`` it starts at the tick that applies the command). Checked
        now and again when applied; ValueError names the key, the value and what is allowed."""
        keys = dict(keys)
        self.rig.fault(keys)
        return self._queue(_E.INJECT, {"fault": keys}, source)

    def disarm(self, source: str = "python") -> Ticket:
        """Running -> armed: the outputs go back to the safe state, the probes are still read."""
        return self._queue(_E.DISARM, {}, source)

    def stop(self, source: str = "python") -> Ticket:
        """Stop ``run`` after the current tick; the session state becomes stopped."""
        return self._queue(_E.STOP, {}, source)

    def end(self, t_s: float, reason: str) -> None:
        """The session is over (its duration reached, a stop, an error): the state becomes
        stopped, and one more tick records the safe state the rig is left in (a frame and a
        ``safe_state`` event: :mod:`rigctl.control.loop_end`). Once only."""
        if self._state != STOPPED:
            self._transition(t_s, STOPPED, "loop", reason)
        if not self._ended:
            self._ended = True
            self._safe_end(reason)

    # ---------------------------------------------------------------- internals
    def _event(self, t: float, kind: EventKind, detail: dict) -> None:
        cb = self.on_event
        if cb is not None:
            cb(t, kind.label, detail)

    def _transition(self, t: float, new: SessionState, source: str, reason: str = "") -> None:
        old = self._state
        self._state = new
        # The tick drives the outputs (and watches them) only while running.
        self.arrays.P[L.P_OUTPUTS] = 1.0 if new == RUNNING else 0.0
        self._event(t, _E.STATE, {"from": old.label, "to": new.label, "source": source, "reason": reason})

    def _drain(self, t: float) -> None:
        P, S = self.arrays.P, self.arrays.S
        cmds = self._cmds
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
            if kind == _E.INJECT:
                try:
                    # Checked again here: its start is now, unless it names one.
                    applied = self.rig.inject(self.rig.fault(d["fault"]))
                except ValueError as e:
                    why = str(e).splitlines()[0]
                    ticket.settle(False, t, why)
                    self._event(t, _E.REFUSED, {"command": kind.label, "source": ticket.source,
                                                "state": state.label, "reason": why})
                    continue
                d = {"fault": applied}
            elif kind == _E.SET_POINT:
                P[L.P_SP_TARGET] = d["set_point_m"]
                if d["ramp_rate_m_s"] != "keep":
                    P[L.P_RAMP] = d["ramp_rate_m_s"] or 0.0
                rate = float(P[L.P_RAMP])
                d = {"set_point_m": d["set_point_m"], "ramp_rate_m_s": rate if rate > 0 else None}
            elif kind == _E.MODE:
                new = MODES[d["mode"]]
                old = Mode(int(P[L.P_MODE]))
                requested = d["manual_valve_voltage_V"]
                last = float(S[L.S_LAST_V])
                extra: dict = {}
                if new == Mode.MANUAL:
                    # Bumpless into manual: hold the command being applied, but never above
                    # what the pressure limit allows (a law's transient may be).
                    held = requested
                    if held is None:
                        lim = self.limits
                        held = min(max(last, lim.valve_min_V), lim.manual_max_V)
                        if held != last:
                            extra["limited_to_V"] = held
                    P[L.P_MANUAL_V] = held
                P[L.P_MODE] = new
                S[L.S_HANDOVER] = 1.0  # into active: the law takes over from the applied voltage
                # The requested manual voltage too (None: hold), so a replay re-applies it
                # exactly even behind a slew limit.
                d = {"from": old.label, "to": new.label, "valve_voltage_V": last,
                     "manual_valve_voltage_V": requested, **extra}
            elif kind == _E.MANUAL_VOLTAGE:
                P[L.P_MANUAL_V] = d["valve_voltage_V"]
            elif kind == _E.GAINS:
                kp, ki, kd = (float(P[s]) if d[k] is None else float(d[k])
                              for k, s in (("kp", L.P_KP), ("ki", L.P_KI), ("kd", L.P_KD)))
                pid_retune(P, S, kp, ki, kd)
                d = {"kp": kp, "ki": ki, "kd": kd}
            elif kind == _E.PUMP:
                P[L.P_PUMP] = 1.0 if d["pump_on"] else 0.0
            elif kind == _E.RESET:
                chosen = self._chosen_for_reset
                d = {"was": self.safety.reason, "mode": Mode(int(P[L.P_MODE])).label}
                clear_trip(S)
                reset_votes(S)
                self.safety.reason = ""
                # From the safe command: active mode takes over from the safe voltage, manual
                # mode holds it, unless the operator chose the manual voltage meanwhile.
                S[L.S_LAST_V] = self.safe_valve_voltage_V
                S[L.S_HANDOVER] = 1.0
                if "manual_voltage" not in chosen:
                    P[L.P_MANUAL_V] = self.safe_valve_voltage_V
                if Mode(int(P[L.P_MODE])) == Mode.MANUAL:
                    d["valve_voltage_V"] = float(P[L.P_MANUAL_V])
                d["pump_on"] = bool(P[L.P_PUMP])
                if chosen:
                    d["chosen_while_tripped"] = sorted(chosen)
                self._chosen_for_reset = frozenset()
            elif kind == _E.TRIP:
                if S[L.S_STATE] != _TRIPPED:
                    self._trip_reason = d["reason"]
                    S[L.S_EXT_CAUSE] = d["cause"]
                d = {"reason": d["reason"]}
                self.safety.reason = d["reason"]
            elif kind == _E.STOP:
                self._stop = True
            elif kind == _E.DISARM:
                S[L.S_HANDOVER] = 1.0
            if state == TRIPPED and kind.label in FOR_RESET:
                # Nothing is driven while tripped: this is the choice the reset applies.
                chose = {kind.label}
                if kind == _E.MODE and d["manual_valve_voltage_V"] is not None:
                    chose.add("manual_voltage")
                self._chosen_for_reset = self._chosen_for_reset | chose
                d = dict(d, applies_at="reset")
            d = dict(d, source=ticket.source)
            self._event(t, kind, d)
            new = after(state, kind.label, self._resume)
            if new != state:
                if new == TRIPPED:
                    self._resume = state
                elif state == ARMED and new == RUNNING:
                    # Out of armed nothing changes but the valve's mode: the pump stays as
                    # the safe state left it until a pump command; the interlocks start
                    # afresh, and the law takes over bumplessly from the safe voltage.
                    P[L.P_PUMP] = 1.0 if self.safe_pump_on else 0.0
                    S[L.S_LAST_V] = self.safe_valve_voltage_V
                    S[L.S_LAST_PUMP] = P[L.P_PUMP]
                    S[L.S_HANDOVER] = 1.0
                    if S[L.S_STATE] != _TRIPPED:
                        clear_trip(S)
                self._transition(t, new, ticket.source, d.get("reason", "") if kind == _E.TRIP else "")
            ticket.settle(True, t)

