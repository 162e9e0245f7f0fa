"""Session plans: a TOML list of ``[[step]]`` tables run on the loop's own time.

Each step has ``do`` and at most one of ``at_s`` (session time, s) or ``after_s`` (s after
the previous step finished; the default is 0), and its values in SI with the unit in the
key's name::

    [[step]]
    do = "pump"          # pump, wait, mode, set_point, ramp, valve, gains, load, fault, mark, steady, stop
    on = true
    at_s = 0.5

=============  ===========================================================================
``do``         keys
=============  ===========================================================================
``mode``       ``mode`` (active, passive, manual), ``value_V`` (manual only: voltage to enter with)
``pump``       ``on``
``valve``      ``value_V`` (the manual valve voltage)
``set_point``  ``value_m``
``ramp``       ``to_m``, ``rate_m_per_s``
``gains``      ``kp_V_per_mm``, ``ki_V_per_mm_s``, ``kd_V_s_per_mm`` (any of them)
``wait``       a delay (``after_s``) and/or a condition with ``timeout_s``:
               ``supply_pressure_above_Pa``, ``gap_above_m``, ``gap_within_m`` (of the set point)
``load``       simulated rig: a load profile (``kind`` and its keys, as ``[sim.load]``)
``fault``      simulated rig: a fault (``kind`` and its keys, as ``[[sim.faults]]``; without
               ``start_s`` it starts at the step)
``mark``       ``note``
``steady``     ``on`` (true: the steady part the summary judges begins here; false: it ends;
               rigctl.data.judgement): a plan's lift-off and shut-down are not judged
``stop``       (none)
=============  ===========================================================================

The plan runs on the loop thread at the start of the ticks its steps fall on (the loop's
``on_due`` timer), so on the virtual clock two sessions with one plan and one seed record
the same frames. Commands go through the state checks with the source ``plan``; a refused
command or a condition that times out aborts the rest of the plan (an event says why) and
leaves the session in its state. A plan is validated whole before anything is driven.
"""
from __future__ import annotations

import math
import tomllib
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from drivers.backends.sim_faults import fault_from_keys
from drivers.loads import parse_load
from rigctl.config.loading import ConfigError, format_validation_error
from rigctl.control.command_limits import CommandLimits
from rigctl.control.frame import INDEX

#: Largest set point a plan may ask for, m (the loop's own bound).
_SET_POINT_MAX_M = 5e-3


class _Step(BaseModel):
    model_config = ConfigDict(extra="forbid")
    at_s: float | None = Field(None, ge=0, description="session time of the step, s")
    after_s: float | None = Field(None, ge=0, description="delay after the previous step, s")

    def own_keys(self) -> dict[str, Any]:
        """The step's keys but ``do`` and its time (a load profile's or a fault's own keys)."""
        return {k: v for k, v in self.model_dump().items() if k not in ("do", "at_s", "after_s")}

    @model_validator(mode="after")
    def _one_time(self) -> "_Step":
        if self.at_s is not None and self.after_s is not None:
            raise ValueError("give at_s or after_s, not both")
        return self


class ModeStep(_Step):
    do: Literal["mode"]
    mode: Literal["active", "passive", "manual"]
    value_V: float | None = Field(None, description="manual mode: the voltage to enter with, V")


class PumpStep(_Step):
    do: Literal["pump"]
    on: bool


class ValveStep(_Step):
    do: Literal["valve"]
    value_V: float


class SetPointStep(_Step):
    do: Literal["set_point"]
    value_m: float = Field(gt=0, le=_SET_POINT_MAX_M)


class RampStep(_Step):
    do: Literal["ramp"]
    to_m: float = Field(gt=0, le=_SET_POINT_MAX_M)
    rate_m_per_s: float = Field(gt=0)


class GainsStep(_Step):
    do: Literal["gains"]
    kp_V_per_mm: float | None = Field(None, ge=0)
    ki_V_per_mm_s: float | None = Field(None, ge=0)
    kd_V_s_per_mm: float | None = Field(None, ge=0)


class WaitStep(_Step):
    do: Literal["wait"]
    supply_pressure_above_Pa: float | None = None
    gap_above_m: float | None = Field(None, gt=0)
    gap_within_m: float | None = Field(None, gt=0)
    timeout_s: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _condition(self) -> "WaitStep":
        conditions = [k for k in ("supply_pressure_above_Pa", "gap_above_m", "gap_within_m")
                      if getattr(self, k) is not None]
        if len(conditions) > 1:
            raise ValueError(f"one condition per wait step, got {', '.join(conditions)}")
        if conditions and self.timeout_s is None:
            raise ValueError(f"{conditions[0]} needs timeout_s (how long to wait before giving up, s)")
        if not conditions and self.timeout_s is not None:
            raise ValueError("timeout_s without a condition (supply_pressure_above_Pa, gap_above_m, gap_within_m)")
        return self


class LoadStep(_Step):
    model_config = ConfigDict(extra="allow")  # the load profile's own keys, checked by parse_load
    do: Literal["load"]
    kind: str


class FaultStep(_Step):
    model_config = ConfigDict(extra="allow")  # the fault's own keys, checked by fault_from_keys
    do: Literal["fault"]
    kind: str


class MarkStep(_Step):
    do: Literal["mark"]
    note: str


class StopStep(_Step):
    do: Literal["stop"]


class SteadyStep(_Step):
    do: Literal["steady"]
    on: bool = Field(True, description="true: the steady part the summary judges starts; false: it ends")


STEPS: dict[str, type[_Step]] = {
    "mode": ModeStep, "pump": PumpStep, "valve": ValveStep, "set_point": SetPointStep, "ramp": RampStep,
    "gains": GainsStep, "wait": WaitStep, "load": LoadStep, "fault": FaultStep, "mark": MarkStep,
    "stop": StopStep, "steady": SteadyStep,
}
#: Steps that act on the simulated rig itself.
SIM_ONLY = ("load", "fault")


class Plan:
    """A validated plan: its steps, the file's name and bytes (copied into the run folder)."""

    def __init__(self, name: str, content: bytes, steps: list[_Step]) -> None:
        self.name = name
        self.content = content
        self.steps = steps


def load_plan(path: str | Path, *, backend: str, limits: CommandLimits, first_step: int = 1) -> Plan:
    """Read and check a plan; :class:`ConfigError` naming the file, the step and the key.

    ``limits`` are the session's command limits (:func:`rigctl.session.run.command_limits`): a
    set point outside the gap limits, a valve voltage above what the pressure limit allows
    or gains under a law that has none are refused here, before anything is driven, as the
    loop would refuse them when the step comes."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--plan {str(p)!r}: no such file")
    content = p.read_bytes()
    try:
        data = tomllib.loads(content.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"plan {p}: not valid TOML: {e}") from None
    extra = sorted(set(data) - {"step"})
    if extra:
        raise ConfigError(f"plan {p}: unknown table or key {extra[0]!r}; a plan holds [[step]] tables only")
    raw = data.get("step")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"plan {p}: no [[step]] tables")
    steps: list[_Step] = []
    last_at = 0.0
    for n, item in enumerate(raw, start=first_step):
        where = f"plan {p}: step {n}"
        do = item.get("do") if isinstance(item, dict) else None
        if do not in STEPS:
            raise ConfigError(f"{where}: do = {do!r}; allowed: {', '.join(STEPS)}")
        where += f' (do = "{do}")'
        try:
            step = STEPS[do].model_validate(item)
        except ValidationError as e:
            raise ConfigError(f"{where}: " + format_validation_error(e).replace("\n", f"\n{where}: ")) from None
        if do in SIM_ONLY and backend != "sim":
            raise ConfigError(f"{where}: acts on the simulated rig only (rig.backend = {backend!r})")
        try:
            _check_limits(step, limits)
        except ValueError as e:
            raise ConfigError(f"{where}: {e}") from None
        if isinstance(step, LoadStep):
            try:
                parse_load(step.own_keys())
            except (ValidationError, ValueError) as e:
                msg = format_validation_error(e) if isinstance(e, ValidationError) else str(e)
                # The load profiles are a union told apart by kind: drop its "<kind>." prefix.
                raise ConfigError(f"{where}: {msg.splitlines()[0].replace(f'{step.kind}.', '', 1)}") from None
        if isinstance(step, FaultStep):
            try:
                fault_from_keys(step.own_keys())
            except ValueError as e:
                raise ConfigError(f"{where}: {e}") from None
        if step.at_s is not None:
            if step.at_s < last_at:
                raise ConfigError(f"{where}: at_s = {step.at_s} is before an earlier step's at_s = {last_at}")
            last_at = step.at_s
        steps.append(step)
    return Plan(p.name, content, steps)


def _check_limits(step: _Step, limits: CommandLimits) -> None:
    """ValueError (or CommandRefused) when the step asks what the loop would refuse."""
    if isinstance(step, (ModeStep, ValveStep)) and step.value_V is not None:
        limits.manual_voltage(step.value_V, "value_V")
    if isinstance(step, SetPointStep):
        limits.set_point(step.value_m, "value_m")
    elif isinstance(step, RampStep):
        limits.set_point(step.to_m, "to_m")
    elif isinstance(step, GainsStep):
        limits.gains()


class PlanRunner:
    """Runs a plan on the loop thread through the loop's ``on_due`` timer.

    ``run(t_s) -> next due time`` is the timer: it starts the steps that are due, polls a
    waiting condition every tick, and returns when it next needs the loop (inf when done).
    """

    def __init__(self, loop: Any, plan: Plan) -> None:
        self.loop = loop
        self.plan = plan
        self.i = 0
        self.t_prev_done = 0.0
        self.t_started: float | None = None
        self.status = "pending"
        self._tickets: list[tuple[int, Any]] = []  # (step index, ticket) not yet drained
        self._period = float(loop.clock.period_s)

    def _event(self, t: float, i: int, status: str, **detail: Any) -> None:
        cb = self.loop.on_event
        if cb is not None:
            cb(t, "plan", {"plan": self.plan.name, "step": i + 1, "do": self.plan.steps[i].do,
                           "status": status, **detail})

    def _abort(self, t: float, i: int, reason: str) -> float:
        self._event(t, i, "aborted", reason=reason)
        self.status = "aborted"
        return math.inf

    def run(self, t: float) -> float:
        """The loop's timer: do what is due at ``t`` (s); return the next due time, s."""
        for i, ticket in self._tickets:
            if ticket.accepted is False:  # refused when the loop drained it
                return self._abort(t, i, ticket.reason)
        self._tickets = [(i, tk) for i, tk in self._tickets if tk.accepted is None]
        steps = self.plan.steps
        eps = 1e-9 * self._period
        while self.i < len(steps):
            step = steps[self.i]
            if self.t_started is None:
                due = step.at_s if step.at_s is not None else self.t_prev_done + (step.after_s or 0.0)
                if t < due - eps:
                    return due
                self.t_started = t
            if isinstance(step, WaitStep) and step.timeout_s is not None:
                if not self._condition(step):
                    if t - self.t_started > step.timeout_s + eps:
                        return self._abort(t, self.i, f"condition not met within timeout_s = {step.timeout_s} s")
                    return t + self._period  # poll on the next tick
            else:
                try:
                    self._do(step)
                except ValueError as e:  # refused by the state (CommandRefused), or by the rig
                    return self._abort(t, self.i, str(e))
            self._event(t, self.i, "done", **({"on": step.on} if isinstance(step, SteadyStep) else {}))
            self.t_prev_done = t
            self.t_started = None
            self.i += 1
        self.status = "finished"
        return math.inf

    def _condition(self, step: WaitStep) -> bool:
        f = self.loop.last_frame
        if f is None:
            return False
        gap = f[INDEX["gap_m"]]
        if step.supply_pressure_above_Pa is not None:
            return f[INDEX["supply_pressure_Pa"]] > step.supply_pressure_above_Pa
        if step.gap_above_m is not None:
            return gap > step.gap_above_m
        return abs(gap - f[INDEX["set_point_m"]]) <= step.gap_within_m  # type: ignore[operator]

    def _do(self, step: _Step) -> None:
        loop, src = self.loop, "plan"

        def send(ticket: Any) -> None:
            self._tickets.append((self.i, ticket))

        if isinstance(step, ModeStep):
            send(loop.set_mode(step.mode, step.value_V, source=src))
        elif isinstance(step, PumpStep):
            send(loop.set_pump(step.on, source=src))
        elif isinstance(step, ValveStep):
            send(loop.set_manual_voltage(step.value_V, source=src))
        elif isinstance(step, SetPointStep):
            send(loop.set_set_point(step.value_m, source=src))
        elif isinstance(step, RampStep):
            send(loop.set_set_point(step.to_m, step.rate_m_per_s, source=src))
        elif isinstance(step, GainsStep):
            send(loop.set_gains(step.kp_V_per_mm, step.ki_V_per_mm_s, step.kd_V_s_per_mm, source=src))
        elif isinstance(step, MarkStep):
            send(loop.mark(step.note, source=src))
        elif isinstance(step, StopStep):
            send(loop.stop(source=src))
        elif isinstance(step, LoadStep):
            loop.rig.set_load(parse_load(step.own_keys()))
        elif isinstance(step, FaultStep):
            send(loop.inject_fault(step.own_keys(), source=src))


def join_plans(plans: list[Plan]) -> Plan:
    """Several plans run one after another, as one (named after them all)."""
    steps = [s for p in plans for s in p.steps]
    return Plan("+".join(p.name for p in plans), b"", steps)


@contextmanager
def run_plan(plan: Plan, loop: Any, run: Any) -> Iterator[PlanRunner]:
    """A session attachment: the plan on the loop's timer from the first tick."""
    runner = PlanRunner(loop, plan)
    loop.on_due = runner.run
    loop.due_s = 0.0
    try:
        yield runner
    finally:
        loop.on_due = None
        loop.due_s = math.inf
