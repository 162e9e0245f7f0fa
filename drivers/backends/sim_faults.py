"""Faults injected into the simulated rig: their configuration (``[[sim.faults]]``) and their table.

Each fault acts from ``start_s`` (plant time since open) until ``end_s`` (default: the
end of the run), on a channel where it applies:

=================  ==========================================  =========================
kind               what the rig does                           keys
=================  ==========================================  =========================
``probe_fail``     the channel reads a fixed voltage            ``channel``, ``value_V`` (0)
``probe_stuck``    the channel holds its last reading           ``channel``
``probe_drift``    the reading drifts at a rate                 ``channel``, ``rate_per_s`` (SI/s)
``probe_noise``    extra Gaussian noise on the reading          ``channel``, ``std`` (SI)
``probe_offset``   the reading is offset                        ``channel``, ``offset`` (SI)
``probe_dead``     the channel reads below its span             ``channel``
``pressure_drift`` ``probe_drift`` on the supply pressure       ``rate_per_s`` (Pa/s)
``valve_stuck``    the valve keeps its voltage                  —
``pump_stop``      the pump delivers nothing                    —
``load_spike``     an extra axial force                         ``force_N``, ``duration_s``
``read_timeout``   reads fail (the backend raises a timeout)    ``duration_s``
=================  ==========================================  =========================

``channel`` is one of ``gap_1`` .. ``gap_4``, ``supply_pressure``, ``inflow_temperature``.
The compiled plant (:mod:`drivers.backends.sim_kernel`) applies the table. A fault given
by command while running (a session plan's ``fault`` step, ``rigctl ctl fault``, a Python
caller: :meth:`SimRig.fault` then :meth:`SimRig.inject`) has the same kinds and keys
(:func:`fault_from_keys`); without ``start_s`` it starts when the command is applied.
"""
from __future__ import annotations

import math
from typing import Any, Literal, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from drivers.backends import sim_kernel as K
from drivers.base import INPUT_CHANNELS

FAULT_KINDS: dict[str, int] = {
    "probe_fail": K.PROBE_FAIL, "probe_stuck": K.PROBE_STUCK, "probe_drift": K.PROBE_DRIFT,
    "probe_noise": K.PROBE_NOISE, "probe_offset": K.PROBE_OFFSET, "probe_dead": K.PROBE_DEAD,
    "pressure_drift": K.PROBE_DRIFT, "valve_stuck": K.VALVE_STUCK, "pump_stop": K.PUMP_STOP,
    "load_spike": K.LOAD_SPIKE, "read_timeout": K.READ_TIMEOUT,
}
_ON_A_CHANNEL = ("probe_fail", "probe_stuck", "probe_drift", "probe_noise", "probe_offset", "probe_dead")


class FaultConfig(BaseModel):
    """One injected fault (a ``[[sim.faults]]`` table); SI units in the key names."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["probe_fail", "probe_stuck", "probe_drift", "probe_noise", "probe_offset", "probe_dead",
                  "pressure_drift", "valve_stuck", "pump_stop", "load_spike", "read_timeout"]
    channel: Literal["gap_1", "gap_2", "gap_3", "gap_4", "supply_pressure", "inflow_temperature"] | None = None
    start_s: float = Field(0.0, ge=0, le=1e7, description="when the fault starts, s of plant time")
    end_s: float | None = Field(None, gt=0, le=1e7, description="when it ends, s (none: never)")
    value_V: float = Field(0.0, ge=-100, le=100, description="probe_fail: the voltage the channel reads, V")
    rate_per_s: float = Field(0.0, ge=-1e9, le=1e9, description="probe_drift, pressure_drift: drift, SI units per s")
    std: float = Field(0.0, ge=0, le=1e9, description="probe_noise: extra noise, SI units rms")
    offset: float = Field(0.0, ge=-1e9, le=1e9, description="probe_offset: offset, SI units")
    force_N: float = Field(0.0, ge=-1e6, le=1e6, description="load_spike: the extra axial force, N (positive opens the gap)")
    duration_s: float | None = Field(None, gt=0, le=1e7, description="load_spike, read_timeout: how long, s")

    @model_validator(mode="after")
    def _check(self) -> "FaultConfig":
        if self.kind in _ON_A_CHANNEL and self.channel is None:
            raise ValueError(f"kind = {self.kind!r} needs a channel ({', '.join(INPUT_CHANNELS)})")
        if self.kind not in _ON_A_CHANNEL and self.kind != "pressure_drift" and self.channel is not None:
            raise ValueError(f"kind = {self.kind!r} takes no channel (got {self.channel!r})")
        if self.end_s is not None and self.duration_s is not None:
            raise ValueError("give end_s or duration_s, not both")
        if self.kind in ("load_spike", "read_timeout") and self.end_s is None and self.duration_s is None:
            raise ValueError(f"kind = {self.kind!r} needs duration_s (or end_s)")
        end = self.end
        if not end > self.start_s:
            raise ValueError(f"end_s = {end} must be after start_s = {self.start_s}")
        return self

    @property
    def end(self) -> float:
        """When the fault ends, s (inf: never)."""
        if self.duration_s is not None:
            return self.start_s + self.duration_s
        return math.inf if self.end_s is None else self.end_s

    def row(self) -> np.ndarray:
        """This fault as a row of the plant's fault table."""
        r = np.zeros(K.N_FCOLS)
        r[K.F_KIND] = FAULT_KINDS[self.kind]
        ch = "supply_pressure" if self.kind == "pressure_drift" else self.channel
        r[K.F_CHANNEL] = INPUT_CHANNELS.index(ch) if ch is not None else -1
        r[K.F_START] = self.start_s
        r[K.F_END] = self.end
        r[K.F_A] = {"probe_fail": self.value_V, "probe_drift": self.rate_per_s, "pressure_drift": self.rate_per_s,
                    "probe_noise": self.std, "probe_offset": self.offset, "load_spike": self.force_N}.get(self.kind, 0.0)
        r[K.F_HELD] = math.nan
        return r


#: The keys of a fault, in ``[[sim.faults]]`` and in a command alike.
FAULT_KEYS: tuple[str, ...] = tuple(FaultConfig.model_fields)


def fault_from_keys(keys: Mapping[str, Any], now_s: float = 0.0) -> FaultConfig:
    """A fault given by command: the keys of a ``[[sim.faults]]`` table, starting at
    ``start_s`` (plant time since open, s; not before ``now_s``) or, without it, at ``now_s``.

    Raises:
        ValueError: one line naming the key, the value and what is allowed (a missing or
            unknown kind, an unknown key, a start in the past, a value the schema refuses).
    """
    kind = keys.get("kind")
    if kind not in FAULT_KINDS:
        raise ValueError(f"kind = {kind!r}; allowed: {', '.join(FAULT_KINDS)}")
    unknown = [k for k in keys if k not in FAULT_KEYS]
    if unknown:
        raise ValueError(f"unknown key {unknown[0]} (value {keys[unknown[0]]!r}); allowed keys: {', '.join(FAULT_KEYS)}")
    start = keys.get("start_s")
    if isinstance(start, (int, float)) and not isinstance(start, bool) and start < now_s:
        raise ValueError(f"start_s = {start}: allowed from now ({now_s:.4f} s of plant time) on")
    try:
        return FaultConfig.model_validate({"start_s": now_s, **keys})
    except ValidationError as e:
        err = e.errors()[0]
        msg = err["msg"].removeprefix("Value error, ").replace("Input should be", "must be")
        if not err["loc"]:
            raise ValueError(msg) from None
        raise ValueError(f"{'.'.join(map(str, err['loc']))} = {err['input']!r}: {msg}") from None


def fault_keys(fault: FaultConfig) -> dict[str, Any]:
    """The keys that say what ``fault`` is (those not at their defaults, and ``start_s``)."""
    return {"kind": fault.kind, "start_s": fault.start_s, **fault.model_dump(exclude_defaults=True)}


def fault_table(faults: list[FaultConfig]) -> np.ndarray:
    """The plant's fault table: one row per fault, room for faults added while running."""
    if len(faults) > K.MAX_FAULTS // 2:
        raise ValueError(f"sim.faults: {len(faults)} faults; allowed: at most {K.MAX_FAULTS // 2}")
    table = np.zeros((K.MAX_FAULTS, K.N_FCOLS))
    table[:, K.F_HELD] = math.nan
    for i, f in enumerate(faults):
        table[i] = f.row()
    return table


def add_fault(table: np.ndarray, fault: FaultConfig) -> int:
    """Put ``fault`` in the first free row of ``table``; its row index.

    Raises:
        ValueError: the table is full.
    """
    free = np.flatnonzero(table[:, K.F_KIND] == K.NO_FAULT)
    if free.size == 0:
        raise ValueError(f"sim: at most {K.MAX_FAULTS} faults at a time")
    i = int(free[0])
    table[i] = fault.row()
    return i
