"""The one rig interface every backend implements.

A backend reads raw signals (volts) of every input channel with the acquisition
timestamp and writes the servovalve voltage and the pump's on/off output. It
never converts to SI itself: that is the channel map's job
(:mod:`drivers.channels`), shared by every backend.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple, Protocol, TypeVar, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

_C = TypeVar("_C", bound=BaseModel)


def as_config(model: type[_C], config: _C | dict[str, Any] | None) -> _C:
    """A backend's configuration from its pydantic model, a mapping, or None (the defaults).

    Raises pydantic.ValidationError naming the key for a bad mapping.
    """
    if config is None:
        return model()
    if isinstance(config, model):
        return config
    return model.model_validate(config)

#: Input channels, in the order of :attr:`RawSample.volts`.
INPUT_CHANNELS: tuple[str, ...] = (
    "gap_1",
    "gap_2",
    "gap_3",
    "gap_4",
    "supply_pressure",
    "inflow_temperature",
)
#: Output channels.
OUTPUT_CHANNELS: tuple[str, ...] = ("valve", "pump")

N_GAP_SENSORS = 4


class Clock(Protocol):
    """What a backend may ask of the loop's clock."""

    def now(self) -> float:
        """Current time of the loop's clock, s."""
        ...


class SampleClock(Protocol):
    """A device's own sample clock, which paces the loop instead of the host's timer (a DAQ's
    hardware-timed single point): :meth:`Rig.sample_clock` offers one."""

    #: The clock's period, s.
    period_s: float

    def wait(self, timeout_s: float) -> bool:
        """Return at the next edge of the sample clock; True when it came late (an edge
        passed before the wait began: a sample missed). Raises DeviceTimeoutError when no
        edge comes within ``timeout_s``."""
        ...


@runtime_checkable
class DeviceDiscovery(Protocol):
    """A backend that can list what it could open on this machine (``rigctl devices``): a
    hardware backend's capability, as class methods of its :class:`Rig` class."""

    #: The heading of its part of the report.
    device_heading: str

    @classmethod
    def discover_devices(cls) -> dict[str, Any]:
        """What this machine offers the backend, with a ``note`` saying why there is
        nothing (empty when something was found); never raises."""

    @classmethod
    def device_lines(cls, found: dict[str, Any]) -> list[str]:
        """One line per device of ``found`` (:meth:`discover_devices`'s), without the note."""


class RawSample(NamedTuple):
    """One acquisition of every input channel (a named tuple: one is made every tick).

    Attributes:
        t: acquisition timestamp on the loop's clock, s.
        volts: raw signal of each channel in :data:`INPUT_CHANNELS` order, V.
    """

    t: float
    volts: np.ndarray


class Command(NamedTuple):
    """What the loop writes to the rig each tick (a named tuple: one is made every tick).

    Attributes:
        valve_voltage_V: the valve channel's output, V: the DAQ voltage that, through the
            valve channel's calibration (an amplifier's gain), commands the servovalve.
        pump_on: pump's discrete output.
    """

    valve_voltage_V: float
    pump_on: bool


@dataclass
class Truth:
    """Quantities only a simulated rig knows (for the live view and studies).

    All SI: gap m, gap rate m/s, force N, power W, pressure Pa.
    """

    gap_m: float
    gap_rate_m_s: float
    external_force_N: float
    film_force_N: float
    supply_pressure_Pa: float
    power_loss_W: float
    contact: bool
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PlantFacts:
    """What a rig knows of its own mechanics (SI): a simulated rig knows all of it, a
    hardware backend nothing (the configuration then says it). A model-based control
    law is designed from these.

    Attributes:
        rotor_mass_kg: rotor mass, kg.
        valve_gain_Pa_per_V: servovalve gain K_sv, Pa per valve volt.
        valve_time_constant_s: servovalve time constant T_sv, s.
        mean_load_N: the force the film carries on average (weight minus the mean
            external load), N.
        film: the film-force table the rig integrates (``force``, ``force_and_slopes``,
            ``supply_pressure``; :class:`model.film_table.FilmTable`).
        chamber_off_m2: area whose force ``area * p_s`` comes off the table's force, m^2.
    """

    rotor_mass_kg: float
    valve_gain_Pa_per_V: float
    valve_time_constant_s: float
    mean_load_N: float
    film: Any
    chamber_off_m2: float = 0.0


@dataclass(frozen=True)
class CompiledPlant:
    """A rig whose read and write are compiled (numba) functions, for the loop's compiled
    batch on the virtual clock: ``read(data, t_s, volts, truth) -> bool`` (False: the read
    failed), ``write(data, valve_V, pump_on)``, ``safe(data)``, over the tuple ``data``."""

    read: Any
    write: Any
    safe: Any
    data: tuple


def entry_point(dispatcher: Any) -> Any:
    """The compiled function behind a numba dispatcher that has been called once.

    Calling it skips the dispatcher's type resolution of every argument, which for the
    simulated plant's tuple of arrays costs more than the plant itself; the arguments must
    have the types of that first call. Falls back to the dispatcher when there is not
    exactly one compiled version.
    """
    overloads = getattr(dispatcher, "overloads", {})
    if len(overloads) == 1:
        return next(iter(overloads.values())).entry_point
    return dispatcher


#: The safe state of a rig that does not configure its own: valve at 0 V, pump off.
DEFAULT_SAFE_COMMAND = Command(0.0, False)


class SafeStateConfig(BaseModel):
    """The safe-state keys of a backend's configuration (one definition for every backend).

    Keys: ``safe_valve_voltage_V`` (valve voltage of the safe state, V) and
    ``safe_pump_on`` (pump output in the safe state). Each backend checks the voltage
    against its own valve range.
    """

    model_config = ConfigDict(extra="forbid")

    safe_valve_voltage_V: float = Field(DEFAULT_SAFE_COMMAND.valve_voltage_V,
                                        description="valve voltage of the safe state, V")
    safe_pump_on: bool = Field(DEFAULT_SAFE_COMMAND.pump_on, description="pump in the safe state")

    @property
    def safe_command(self) -> Command:
        """What the rig's safe state drives."""
        return Command(self.safe_valve_voltage_V, self.safe_pump_on)


@dataclass(frozen=True)
class RigContext:
    """What the application knows of a rig beyond its backend's own section.

    Attributes:
        channel_map: the rig configuration's channel map (a simulated rig emits its
            volts through it), or None.
        model_config: the film model of the rig's bearing (a ``model.ModelConfig``),
            for a simulated rig, or None.
        seed: a noise seed that overrides the section's, for a deterministic run, or None.
    """

    channel_map: Any = None
    model_config: Any = None
    seed: int | None = None


class Rig(ABC):
    """A test rig, real or simulated.

    Lifecycle: ``open(clock)`` -> (``read`` / ``write``)* -> ``close``. ``safe_state``
    may be called at any time after ``open`` and must never raise for a rig
    that is still reachable. Rigs are context managers (``close`` on exit).
    """

    #: Name in the backend registry.
    name: str = "base"
    #: The backend's validated configuration (its section with the defaults filled in:
    #: what a run records as the rig's), or None for a rig without one.
    config: BaseModel | None = None

    @classmethod
    def from_config(cls, section: Mapping[str, Any] | BaseModel | None, context: RigContext) -> "Rig":
        """The rig of a rig configuration: its backend ``section`` and the application's
        ``context``. The default passes the section alone; a backend that needs more of
        the configuration (a simulated rig: the channel map, the film model, the seed)
        overrides this and takes it from ``context``."""
        return cls(section)  # type: ignore[call-arg]

    @abstractmethod
    def open(self, clock: Clock) -> None:
        """Connect to the rig; the clock timestamps acquisitions (and drives a simulation)."""

    @abstractmethod
    def read(self) -> RawSample:
        """Acquire every input channel once."""

    @abstractmethod
    def write(self, command: Command) -> None:
        """Drive the servovalve voltage and the pump output."""

    def read_into(self, volts: np.ndarray, truth: np.ndarray) -> float:
        """Acquire every input channel once into ``volts`` (:data:`INPUT_CHANNELS` order, V)
        and the truth into ``truth`` (:meth:`fill_truth`, also when the read fails); return
        the acquisition time, s. Raises what :meth:`read` raises.

        What the loop calls every tick: the default copies :meth:`read`'s sample; a backend
        overrides it to read without allocating (the simulated rig).
        """
        try:
            sample = self.read()
        finally:
            self.fill_truth(truth)
        volts[:] = sample.volts
        return sample.t

    def write_output(self, valve_voltage_V: float, pump_on: bool) -> None:
        """:meth:`write` of the command ``(valve_voltage_V, pump_on)``: what the loop calls
        every tick; a backend overrides it to write without building the :class:`Command`."""
        self.write(Command(valve_voltage_V, pump_on))

    def idle_until(self, t_s: float) -> None:
        """The loop has written its command and waits for its next deadline, ``t_s`` (s, on
        the rig's clock). Hardware has nothing to do; a simulated rig integrates its plant
        ahead here, off the tick's time. The default does nothing."""

    @abstractmethod
    def safe_state(self) -> None:
        """Valve to its safe voltage, pump as configured for the safe state."""

    @abstractmethod
    def close(self) -> None:
        """Release the hardware (after going to the safe state)."""

    def line_budget(self) -> Any:
        """The bits one tick puts on the rig's line (a :class:`drivers.line_budget.LineBudget`),
        or None for a rig without a line to fill (a simulated or replayed rig, a DAQ). A session
        refuses a loop rate the line cannot carry before the rig opens."""
        return None

    def sample_clock(self, period_s: float) -> SampleClock | None:
        """The device's own sample clock at ``period_s`` (s) to pace the loop, or None (the
        host's clock paces it: the default). Called before :meth:`open`, which then sets the
        device's clock to that period."""
        return None

    @property
    def reads_left(self) -> int | None:
        """How many more reads the rig can serve: a count for a recording played back in
        order (a session stops there instead of failing), None for a rig without an end."""
        return None

    @property
    def safe_command(self) -> Command:
        """What :meth:`safe_state` drives (the loop records it while tripped).

        Backends whose configuration has the :class:`SafeStateConfig` keys return
        theirs; the default is :data:`DEFAULT_SAFE_COMMAND`.
        """
        return DEFAULT_SAFE_COMMAND

    def compiled_plant(self) -> CompiledPlant | None:
        """The rig's compiled read and write, or None (the loop then calls read and write)."""
        return None

    def fault(self, keys: Mapping[str, Any]) -> Any:
        """A fault to inject, checked: ``keys`` as the backend's fault schema names them (the
        simulated rig: a ``[[sim.faults]]`` table). Raises ValueError naming the key, or
        for a rig that cannot inject faults (hardware: the default)."""
        raise ValueError(f"rig.backend = {self.name!r} cannot inject faults (the simulated rig can)")

    def inject(self, fault: Any) -> dict[str, Any]:
        """Inject a fault :meth:`fault` checked, from the next read on (called between
        ticks); the fault's keys as applied (its start filled in), for the event log."""
        raise ValueError(f"rig.backend = {self.name!r} cannot inject faults (the simulated rig can)")

    def plant_facts(self) -> PlantFacts | None:
        """What this rig knows of its mechanics, or None (hardware: the configuration says it)."""
        return None

    def truth_differences(self) -> dict[str, dict[str, Any]]:
        """Where a simulated rig's truth differs from its nominal configuration:
        ``{key: {"nominal": value, "truth": value}}`` (empty: no difference, or hardware)."""
        return {}

    def fill_truth(self, out: np.ndarray) -> None:
        """Write the truth of the last read into ``out``: true gap (m), external force (N),
        film force (N), power loss (W), contact (1/0); NaN (contact 0) on hardware.

        Called every tick; a simulated rig overrides it to copy without allocating.
        """
        t = self.truth()
        if t is None:
            out[:4] = np.nan
            out[4] = 0.0
        else:
            out[0], out[1], out[2], out[3] = t.gap_m, t.external_force_N, t.film_force_N, t.power_loss_W
            out[4] = 1.0 if t.contact else 0.0

    def truth(self) -> Truth | None:
        """Ground truth of a simulated rig; ``None`` on hardware."""
        return None

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
