"""The fixed-rate control loop: one code path for the real and the virtual clock.

One tick (see ``ARCHITECTURE.md``)::

    clock.wait_next()                  # absolute deadline (real) or +1 period (virtual)
    drain operator commands            # thread-safe queue -> events
    rig.read_into(volts, truth)        # raw volts, acquisition time
    tick(...)                          # compiled (rigctl.control.tick): calibrate, estimate,
                                       # interlocks, control law, limit, valve calibration, frame
    rig.write_output(u, pump) | rig.safe_state()
    kernel events -> on_event          # safety transitions, probe health, fallback
    frame -> publish(frame)            # plain tuple in rigctl.control.frame.FIELD_NAMES order

The arithmetic of a tick is :func:`rigctl.control.tick.tick`, the same compiled code the
batch loop on the virtual clock runs (:mod:`rigctl.session.sim_batch`); this module is the
Python composition around it: clock, rig, commands, events.

Default rate: 2 kHz, up to 20 kHz (``loop.rate_hz``): docs/control.md ("Default rate: 2 kHz").

Operator commands (set point, mode, gains, manual voltage, pump, safety reset,
trip, mark, stop) may be called from any thread: they are validated in the
caller's thread, queued on a ``collections.deque`` (atomic append/popleft) and
applied at the start of the next tick, each producing an event
``on_event(t_s, kind, detail)`` on the loop thread (keep it quick); ``kind`` is the
:class:`~rigctl.control.frame.EventKind` label the event log writes.

Safe state: while the interlocks are tripped the loop calls ``rig.safe_state()`` instead of
``rig.write`` (its frames record ``rig.safe_command``); on any exception or KeyboardInterrupt
it calls ``rig.safe_state()`` then re-raises; ``run`` always ends with the rig safe.
"""
from __future__ import annotations

import math
import time
from collections import deque
from contextlib import suppress
from typing import Any, Callable, Protocol

import numpy as np

from drivers.base import Rig, entry_point
from drivers.errors import DeviceTimeoutError
from rigctl.control import compile_ahead, layout as L
from rigctl.control.compile_ahead import tick_args
from rigctl.control.estimate import GapEstimator
from rigctl.control.frame import INDEX, EventKind, Law, Mode, ProbeFault, SafetyState, TripCause
from rigctl.control.heap import freeze_heap, thaw_heap
from rigctl.control.loop_batches import BATCH_TICKS as _BATCH_TICKS, BatchRuns
from rigctl.control.loop_end import LoopEnd
from rigctl.control.loop_setup import ChannelMap, frame_tuple, tick_arrays
from rigctl.control.observer_design import ObserverDesign
from rigctl.control.operator_queue import (MODES, SET_POINT_MAX_M, CommandQueue, EventCallback,
                                           _finite)
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor, describe, describe_warnings, probes_out_of_range
from rigctl.control.states import ARMED, IDLE, RUNNING, STOPPED, TRIPPED
from rigctl.control.tick import F_COMPUTE, N_FIELDS, N_TRUTH, O_P, O_S, tick as tick_kernel

__all__ = ["DEFAULT_PERIOD_S", "DEFAULT_RATE_HZ", "SET_POINT_MAX_M", "ChannelMap", "ControlLoop", "frame_tuple"]

#: Default loop rate, Hz (docs/control.md, "Default rate: 2 kHz").
DEFAULT_RATE_HZ = 2000.0
DEFAULT_PERIOD_S = 1.0 / DEFAULT_RATE_HZ

LAWS = {law.label: law for law in Law}
_E = EventKind
_TRIPPED = float(SafetyState.TRIPPED)
_F_GAP = INDEX["gap_m"]
_F_P = INDEX["supply_pressure_Pa"]
# State slots step reads, as offsets into the tick's arena.
_O_LAST_PUMP = O_S + L.S_LAST_PUMP
_O_STATE = O_S + L.S_STATE
_O_NEV = O_S + L.S_NEV
_ns = time.perf_counter_ns


class WaitClock(Protocol):
    """What the loop needs of a clock (:mod:`rigctl.control.clock`)."""

    period_s: float
    missed_total: int
    ticks: int

    def start(self) -> None: ...
    def now(self) -> float: ...
    def wait_next(self) -> tuple[float, float, int]: ...


class ControlLoop(BatchRuns, CommandQueue, LoopEnd):
    """Fixed-rate loop: read, tick (estimate, interlocks, law, limit, frame), write, publish.

    Args:
        rig: the rig (:class:`drivers.base.Rig`); opened by ``run`` with the clock
            unless ``open_rig=False``; never closed here (use ``with rig:``).
        channel_map: the calibration (:class:`ChannelMap`).
        estimator: gap estimator (its settings; it becomes a view of the loop's state).
        controller: PID (its gains; it becomes a view of the loop's state). Its output
            limits are the loop's ``valve_limits_V``; its ramp rate the set point's.
        safety: interlocks (their limits; the monitor becomes a view of the loop's state).
        clock: :class:`rigctl.control.clock.VirtualClock` or :class:`rigctl.control.clock.RealClock`.
        publish: non-blocking sink for each frame tuple (``deque.append``,
            ``queue.put_nowait``), or None.
        publish_block: sink for blocks of frames (a float array, one row per frame in
            FIELD_NAMES order, integer fields as floats; the sink keeps a copy), or None.
        batch: a compiled batch of ticks for this rig (``rigctl.session.sim_batch.batch_for``), called with
            ``rig.compiled_plant().data``; or None. With it, ``publish_block`` and no
            ``publish``, a virtual-clock run goes in compiled batches.
        mode: ``"active"`` (the control law: the ATHB), ``"passive"`` (fixed valve voltage:
            the THB at constant supply pressure) or ``"manual"`` (operator's voltage).
        law: control law of active mode, ``"pid"`` or ``"observer"`` (needs ``observer``).
        observer: the observer law's design (:func:`rigctl.control.observer_design.design_observer_law`).
        handover_s: observer law: time constant of the bumpless handover into active mode, s.
        passive_valve_voltage_V: valve voltage in passive mode, V.
        manual_valve_voltage_V: initial manual voltage, V (default: passive voltage).
        valve_limits_V: ``(lo, hi)`` clamp on the valve command, V.
        slew_V_per_s: maximum rate of the valve command, V/s (None = none).
        set_point_m: gap set point, m.
        pump_on: initial pump output.
        on_event: ``on_event(t_s, kind, detail)`` callback, or None.
        open_rig: call ``rig.open(clock)`` on the first ``run``.
        start: session state once the rig is open: ``"running"`` (drive at once) or
            ``"armed"`` (read and record, outputs safe, until a mode command).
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
        publish_block: Callable[[np.ndarray], Any] | None = None,
        mode: str = "active",
        law: str = "pid",
        observer: ObserverDesign | None = None,
        handover_s: float = 0.02,
        passive_valve_voltage_V: float = 5.0,
        manual_valve_voltage_V: float | None = None,
        valve_limits_V: tuple[float, float] = (0.0, 10.0),
        slew_V_per_s: float | None = None,
        set_point_m: float = 50e-6,
        pump_on: bool = True,
        on_event: EventCallback | None = None,
        open_rig: bool = True,
        start: str = "running",
        batch: Callable[..., int] | None = None,
    ) -> None:
        self.rig = rig
        self.channel_map = channel_map
        self.estimator = estimator
        self.pid = controller
        self.safety = safety
        self.clock = clock
        self.publish = publish
        self.publish_block = publish_block
        self.batch = batch
        self.on_event = on_event
        self._mode = self._check_mode(mode)
        if law not in LAWS:
            raise ValueError(f"law={law!r}; allowed: {', '.join(LAWS)}")
        self.law = LAWS[law]
        if self.law == Law.OBSERVER and observer is None:
            raise ValueError("law='observer' needs its design (observer=design_observer_law(...))")
        try:
            lo, hi = (float(v) for v in valve_limits_V)
        except (TypeError, ValueError):
            raise ValueError(f"valve_limits_V={valve_limits_V!r}; allowed: a pair (lo, hi) in V") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"valve_limits_V={valve_limits_V!r} V; allowed: finite lo < hi")
        self.valve_limits_V = (lo, hi)
        self.passive_valve_voltage_V = self._check_voltage("passive_valve_voltage_V", passive_valve_voltage_V)
        manual = self._check_voltage(
            "manual_valve_voltage_V",
            self.passive_valve_voltage_V if manual_valve_voltage_V is None else manual_valve_voltage_V)
        if slew_V_per_s is not None:
            slew_V_per_s = _finite("slew_V_per_s", slew_V_per_s, "V/s")
            if slew_V_per_s <= 0:
                raise ValueError(f"slew_V_per_s={slew_V_per_s!r} V/s; allowed: > 0 V/s or None")
        handover_s = _finite("handover_s", handover_s, "s")
        if handover_s <= 0:
            raise ValueError(f"handover_s={handover_s!r} s; allowed: > 0 s")
        # What rig.safe_state() drives, for the frames recorded while tripped.
        safe = rig.safe_command
        self.safe_valve_voltage_V = float(safe.valve_voltage_V)
        self.safe_pump_on = bool(safe.pump_on)
        self._period = float(clock.period_s)

        self.arrays = tick_arrays(
            channel_map, estimator, controller, safety, observer, period_s=self._period, mode=self._mode,
            law=self.law, set_point_m=self._check_set_point(set_point_m), passive_valve_voltage_V=self.passive_valve_voltage_V,
            manual_valve_voltage_V=manual, valve_limits_V=(lo, hi), slew_V_per_s=slew_V_per_s, pump_on=pump_on,
            safe_valve_voltage_V=self.safe_valve_voltage_V, safe_pump_on=self.safe_pump_on, handover_s=handover_s)
        P, S = self.arrays.P, self.arrays.S
        self._arena = self.arrays.arena
        self._arena_mv = memoryview(self._arena)
        # The Python objects become views of the tick's numbers: one state, two ways to read it.
        for obj in (estimator, controller, safety):
            obj.P, obj.S = P, S
        self._block = np.zeros((_BATCH_TICKS, N_FIELDS))
        self._filled = 0   # frames in the block not yet handed to publish_block
        self._last = np.zeros(N_FIELDS)  # the latest frame once its block is flushed
        self._row = self._last
        # Tick by tick, frames are handed on every 10 ms of loop time (well inside the
        # recorder's batch interval), not every tick.
        self._flush_every = max(1, min(_BATCH_TICKS, round(0.01 / self._period)))
        self._rows = list(self._block)  # the block's rows as views, made once
        self._volts = np.zeros(6)
        self._no_reading = np.full(6, math.nan)
        self._truth = np.zeros(N_TRUTH)
        self._tick = tick_kernel
        self._bind()
        self._trip_reason = ""
        self.open_rig = open_rig
        self._opened = False
        self._cmds: deque = deque()
        self._stop = False
        self.tick = 0
        self.write_timeouts = 0  # outputs the rig did not confirm in time
        # --- session state (rigctl.control.states): idle until run() opens the rig, then
        # armed, then running straight away unless start="armed".
        if start not in ("armed", "running"):
            raise ValueError(f"start={start!r}; allowed: armed, running")
        self._start_state = ARMED if start == "armed" else RUNNING
        self._state = IDLE
        self._resume = RUNNING  # where a reset returns: the state a trip interrupted
        P[L.P_OUTPUTS] = 0.0    # nothing driven until running
        # A timer for session plans (rigctl.operator.plan): on_due(t_s) is called on the loop
        # thread at the first tick starting at or after due_s, before the command queue is
        # drained; it may queue commands (applied on that tick) and returns the next due_s.
        self.on_due: Callable[[float], float] | None = None
        self.due_s = math.inf

    # ---------------------------------------------------------------- views
    @property
    def mode(self) -> str:
        """Current mode name."""
        return Mode(int(self.arrays.P[L.P_MODE])).label

    @property
    def set_point_m(self) -> float:
        """Requested gap set point, m (the ramp's target)."""
        return float(self.arrays.P[L.P_SP_TARGET])

    @property
    def last_frame(self) -> tuple | None:
        """The latest frame, as a tuple in :data:`~rigctl.control.frame.FIELD_NAMES` order."""
        return frame_tuple(self._row) if self.tick else None

    @property
    def state(self) -> str:
        """Session state name (:class:`rigctl.control.states.SessionState` label)."""
        return self._state.label

    def _kernel_events(self, t: float) -> None:
        """Turn the tick's event rows into events (safety, probe health, fallback)."""
        a = self.arrays
        S = a.S
        n = int(S[L.S_NEV])
        for k in range(n):
            kind, v1, v2, v3, v4, v5 = (float(x) for x in a.ev[k])
            if kind == L.EV_SAFETY:
                to = SafetyState(int(v2))
                if to == SafetyState.TRIPPED:
                    cause = TripCause(int(v3))
                    reason = describe(cause, v4, v5, self._trip_reason)
                    if cause in (TripCause.NO_GAP, TripCause.FEW_PROBES):  # a rotor past the probes: said so
                        reason = probes_out_of_range(self._row, a.lim, a.cal, float(a.P[L.P_RAIL_V])) or reason
                    detail = {"from": SafetyState(int(v1)).label, "to": to.label, "reason": reason,
                              "cause": cause.label, "value": v4, "limit": v5}
                else:
                    f = self._row
                    reason = describe_warnings(int(v4), float(f[_F_GAP]), float(f[_F_P]), int(a.est[5]))
                    detail = {"from": SafetyState(int(v1)).label, "to": to.label, "reason": reason}
                self.safety.reason = reason
                self._event(t, _E.SAFETY, detail)
                if to == SafetyState.TRIPPED and self._state == RUNNING:
                    self._resume = RUNNING
                    self._transition(t, TRIPPED, "interlock", reason)
            elif kind == L.EV_PROBE:
                self._event(t, _E.PROBE, {"probe": int(v1) + 1, "healthy": bool(v2),
                                          "fault": ProbeFault(int(v3)).label, "gap_m": v4})
            elif kind == L.EV_FALLBACK:
                self._event(t, _E.FALLBACK, {"active": bool(v1), "sensor_ok": int(v2)})
            elif kind == L.EV_OSCILLATION:
                # The tick has handed the rig to the passive bearing: the loop's mode follows.
                a.P[L.P_MODE], S[L.S_OSC_FALLBACK], S[L.S_HANDOVER] = Mode.PASSIVE, 0.0, 1.0
                self.safety.reason = reason = describe(TripCause.OSCILLATION, v2, v3)
                self._event(t, _E.OSCILLATION, {"action": "passive", "from": Mode.ACTIVE.label,
                                                 "to": Mode.PASSIVE.label, "reason": reason, "value": v2, "limit": v3})
        S[L.S_NEV] = 0.0

    # ---------------------------------------------------------------- the tick
    def _bind(self) -> None:
        """The bound methods ``step`` calls every tick, looked up once per run (a run may
        follow a change of clock or rig)."""
        clock, rig = self.clock, self.rig
        self._clock = clock
        self._wait_next = clock.wait_next
        self._read_into = rig.read_into
        self._write_output = rig.write_output
        self._safe_state = rig.safe_state
        # On the real clock the simulated rig's physics runs in the wait after the write
        # (Rig.idle_until), not in the next tick's read; the virtual clock's ticks keep the
        # batch's arithmetic (one integration per tick), so their frames stay the batch's.
        self._idle_until = rig.idle_until if getattr(clock, "kind", "") == "real" else None

    def step(self) -> tuple | None:
        """Run one tick (wait for its deadline first); return its frame when ``publish`` is set."""
        tick_start, deadline, missed = self._wait_next()
        c0 = _ns()
        if tick_start >= self.due_s:
            self.due_s = self.on_due(tick_start)
        if self._cmds:
            self._drain(tick_start)
        volts = self._volts
        truth = self._truth
        try:
            t_acq = self._read_into(volts, truth)
            read_ok = True
        except DeviceTimeoutError:
            # A read that timed out is a tick without measurements: the interlocks count
            # them (safety.max_failed_reads) and the outputs hold meanwhile.
            volts, t_acq, read_ok = self._no_reading, tick_start, False
        # The frame goes straight into the block the recorder gets every few ticks.
        filled = self._filled
        row = self._rows[filled]
        arena = self._arena
        u = self._tick(volts, read_ok, tick_start, t_acq, tick_start - deadline, float(missed),
                       float(self._clock.missed_total), truth, arena, row)
        mv = self._arena_mv  # its floats as Python floats, cheaper than numpy scalars
        # S_STATE: the state the interlocks just set, the frame's safety
        try:
            if mv[_O_STATE] == _TRIPPED or self._state is not RUNNING:  # tripped or armed: the safe state
                self._safe_state()
            else:
                self._write_output(u, mv[_O_LAST_PUMP] != 0.0)
        except DeviceTimeoutError:  # a device that does not answer: the interlocks count its
            self.write_timeouts += 1  # failed reads (max_failed_reads); its watchdog holds its outputs
        row[F_COMPUTE] = (_ns() - c0) * 1e-9
        if self._idle_until is not None:
            self._idle_until(deadline + self._period)
        self._row = row
        self.tick += 1
        filled += 1
        self._filled = filled
        if mv[_O_NEV]:
            self._kernel_events(tick_start)
        if filled >= self._flush_every:
            self._flush()
        pub = self.publish
        if pub is not None:
            frame = frame_tuple(row)
            pub(frame)
            return frame
        return None

    def _flush(self) -> None:
        """Hand the frames of the ticks run since the last flush to ``publish_block``."""
        n = self._filled
        if n:
            if self.publish_block is not None:
                self.publish_block(self._block[:n].copy())
            self._last[:] = self._block[n - 1]
            self._row = self._last
            self._filled = 0

    def _warm_up(self) -> None:
        """The tick and the commands' kernels on a copy of the arrays before the clock starts:
        numba loads (or, fresh, compiles) all the loop thread calls here, not in a deadline."""
        arena = self.arrays.arena.copy()
        compile_ahead.finish()  # a first session's tick, compiled meanwhile: it loads from the cache
        tick_kernel(*tick_args(arena))
        self._warm_up_commands(arena[O_P:O_P + L.N_P], arena[O_S:O_S + L.N_S])
        # Called every tick: the compiled tick itself, past the dispatcher's type checks.
        self._tick = entry_point(tick_kernel)

    def _start(self) -> None:
        """Per-run start: the first tick's period is nominal; active mode starts bumplessly."""
        S = self.arrays.S
        S[L.S_T_PREV] = S[L.S_T_READ] = S[L.S_LOAD_PREV] = math.nan
        S[L.S_LOAD_RATE] = 0.0
        if Mode(int(self.arrays.P[L.P_MODE])) == Mode.ACTIVE:
            S[L.S_HANDOVER] = 1.0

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
            Summary: ticks, missed ticks, loop time, final safety state, its reason and
            trip cause, mode.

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
        self.arrays.P[L.P_DT] = period
        every = max(1, round(progress_every_s / period))
        end_deadline = math.inf if duration_s is None else duration_s - 1e-9 * period
        self._stop = False
        done = 0
        frozen = False
        try:
            compile_ahead.start()  # on a fresh install: the tick compiles elsewhere while the rig opens
            if self.open_rig and not self._opened:
                self.rig.open(clock)
                self._opened = True
            self._warm_up()
            self._bind()
            if getattr(clock, "kind", "") == "real":  # a full collection would stall the loop (heap.py)
                freeze_heap()
                frozen = True
            clock.start()
            self._start()
            self._event(0.0, _E.START, {"mode": self.mode, "set_point_m": self.set_point_m,
                                        "period_s": period, "law": self.law.label})
            if self._state in (IDLE, STOPPED):
                self._stop = False
                self._transition(0.0, ARMED, "loop", "rig open")
                if self._start_state == RUNNING:
                    self._transition(0.0, RUNNING, "config", f"mode {self.mode}")
            plant = self._batch_plant()
            if plant is not None:
                done = self._run_batches(plant, n_ticks, end_deadline, progress, every)
            else:
                step = self.step
                while not self._stop and (n_ticks is None or done < n_ticks):
                    step()
                    done += 1
                    if progress is not None and done % every == 0:
                        progress(done, float(self._row[0]))
                    if clock.ticks * period > end_deadline:  # next deadline at/after the end
                        break
        except BaseException as exc:
            self._flush()  # every tick that ran is recorded
            detail = {"type": type(exc).__name__, "message": str(exc)}
            try:
                self.rig.safe_state()
            except Exception as safe_exc:  # report it, but re-raise the original cause
                detail["safe_state_error"] = f"{type(safe_exc).__name__}: {safe_exc}"
            with suppress(Exception):
                self._event(clock.now(), _E.ERROR, detail)
            raise
        finally:
            finish = getattr(clock, "finish", None)
            if finish is not None:  # the real clock gives back the loop thread's real-time scheduling
                finish()
            if frozen:
                thaw_heap()
        self._flush()
        try:
            self.rig.safe_state()
            extra = {}
        except DeviceTimeoutError as exc:  # after a trip on failed reads: its watchdog holds it
            if int(self.arrays.S[L.S_STATE]) != SafetyState.TRIPPED:
                raise
            extra = {"safe_state_error": str(exc)}
        summary = {**self.summary(done), **extra}
        self._event(clock.now(), _E.STOP, summary)
        if self.end_on_return:  # the safe-state tick at once, not when the caller ends (loop_end.py)
            self.end(clock.now(), "duration reached")
        return summary

    def summary(self, ticks: int) -> dict:
        """What a run ends with: ticks, missed ticks, loop time, safety state, reason and cause, mode."""
        S = self.arrays.S
        state = SafetyState(int(S[L.S_STATE]))
        return {
            "ticks": ticks,
            "missed_ticks": self.clock.missed_total,
            "t_end_s": self.clock.now(),
            "safety": state.label,
            "safety_reason": self.safety.reason,
            "trip_cause": TripCause(int(S[L.S_CAUSE])).label if state == SafetyState.TRIPPED else None,
            "mode": self.mode,
            "law": self.law.label,
            "state": self.state,
            "write_timeouts": self.write_timeouts,
        }

