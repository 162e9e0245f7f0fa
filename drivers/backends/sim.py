"""The simulated rig (backend ``sim``): rotor on the film, servovalve, pump, sensors.

Plant (SI; y = h the land film thickness, positive h opens the gap):

* rotor, equation (3) of the paper in its nonlinear form::

      m h'' = F_film(h, h', p_s) + F_contact(h, h') - m g + F(t)

  with the film force from the :mod:`model.film_table` (built from the full solver),
  the external load F(t) from :mod:`drivers.loads` (the film force is pads + central chamber
  pi R_in^2 p_s; ``chamber_force = false`` takes the chamber's share off, also in the
  initial equilibrium);
* servovalve, equation (4): ``T_sv p_s' + p_s = K_sv u`` with u the valve voltage
  clamped to ``[valve_min_V, valve_max_V]``; with the pump off the valve's target
  pressure is 0 and p_s decays with T_sv;
* contact below ``contact_gap_m``: ``F_contact = k_c (h_c - h) - c_c h'``, never
  pulling (clamped at 0); the ``contact`` flag of :class:`Truth` says when it acts.

Integration: classical RK4 on (h, h', p_s) with a fixed step of at most
``integration_step_s`` (each tick is cut into equal substeps), refined where the
film gets stiff: where the squeeze film's damping rate B/m plus the natural
frequency sqrt(K/m) (from the table's slopes) would put RK4 near its stability
limit, the substep shrinks to 1/(B/m + sqrt(K/m)). See docs/sim.md.

Time: ``read()`` advances the plant to ``clock.now()`` (whatever clock the loop
uses: real or virtual) and samples the sensors; ``write()`` holds the valve voltage
and pump output until the next write (zero-order hold), or until the device's
watchdog (``watchdog_s``) drives the safe outputs because no command came for that
long (a frozen host), as the serial and CAN devices do.

Sensors: four gap probes (angle, radius) see the gap plus static tilt plus
once-per-revolution runout, with Gaussian noise, emitted through the inverse of each
channel's calibration and quantised by an ADC of ``adc_bits`` over each channel's raw
range; supply pressure and inflow temperature likewise. Deterministic for a given
``seed``. Faults can be injected (``[[sim.faults]]``, :meth:`SimRig.inject`;
:mod:`drivers.backends.sim_faults`).

The hot path is compiled (:mod:`drivers.backends.sim_kernel`: one call per read and
per write); :meth:`SimRig.compiled_plant` hands it to the loop's compiled batch on the
virtual clock, so both clocks run the same arithmetic and the same noise.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
from pydantic import ConfigDict, Field, field_validator, model_validator

from drivers.backends import sim_kernel as K
from drivers.backends.sim_faults import FaultConfig, add_fault, fault_from_keys, fault_keys, fault_table
from drivers.backends.sim_truth import TruthConfig, resolve
from drivers.base import (Clock, Command, CompiledPlant, PlantFacts, RawSample, Rig, RigContext, SafeStateConfig,
                          Truth, as_config, entry_point)
from drivers.channels import ChannelMap
from drivers.errors import DeviceTimeoutError, DriverError
from drivers.film_cache import load_or_build
from drivers.loads import LoadConfig, LoadProfile, PaperLoad
from model import ModelConfig
from model.film_table import FilmTable, FilmTableSpec


class SimConfig(SafeStateConfig):
    """Configuration of the simulated rig (section ``[sim]``; keys carry their unit)."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    rotor_mass_kg: float = Field(5.5, gt=0, le=1e4, description="rotor mass m, kg")
    gravity_m_s2: float = Field(9.81, ge=0, le=100, description="gravity, m/s^2 (the rotor hangs on the film)")
    valve_time_constant_s: float = Field(0.005, gt=0, le=10, description="servovalve T_sv, s")
    valve_gain_Pa_per_V: float = Field(
        100e3, gt=0, le=1e7, description="servovalve K_sv, Pa/V (100 kPa/V: 0..10 V for 0..1 MPa; docs/control.md)"
    )
    valve_min_V: float = Field(0.0, ge=-100, le=100, description="lowest valve input voltage, V")
    valve_max_V: float = Field(10.0, ge=-100, le=100, description="highest valve input voltage, V")
    initial_valve_voltage_V: float = Field(0.0299, description="valve voltage before the first write, V (0.0299 V = 2.99 kPa: the unloaded 5.5 kg rotor floats at 99 um)")
    initial_pump_on: bool = Field(True, description="pump running before the first write")
    integration_step_s: float = Field(
        250e-6, gt=0, le=1e-3,
        description="largest RK4 substep, s (refined automatically when stiff; docs/sim.md: 250 us moves the "
                    "default session's gap by at most 0.013 um against 25 us)"
    )
    contact_gap_m: float = Field(2e-6, ge=0, le=1e-4, description="gap below which the surfaces touch, m")
    contact_stiffness_N_per_m: float = Field(1e10, ge=0, le=1e14, description="contact penalty stiffness, N/m")
    contact_damping_Ns_per_m: float = Field(1e5, ge=0, le=1e10, description="contact damping, N s/m")
    probe_angles_deg: tuple[float, float, float, float] = Field(
        (0.0, 90.0, 180.0, 270.0), description="angles of gap probes 1..4 from x towards y, deg"
    )
    probe_radius_m: float = Field(0.05, gt=0, le=1.0, description="radius of the probes' circle, m")
    tilt_x_rad: float = Field(0.0, ge=-0.01, le=0.01, description="static disk tilt about x, rad")
    tilt_y_rad: float = Field(0.0, ge=-0.01, le=0.01, description="static disk tilt about y, rad")
    runout_m: float = Field(1e-6, ge=0, le=1e-3, description="once-per-revolution face runout amplitude, m")
    runout_phase_rad: float = Field(0.0, description="phase of the runout at t = 0, rad")
    gap_noise_m: float = Field(0.1e-6, ge=0, le=1e-4, description="gap probe noise, m rms")
    pressure_noise_Pa: float = Field(20.0, ge=0, le=1e6, description="supply pressure sensor noise, Pa rms")
    temperature_noise_K: float = Field(0.02, ge=0, le=10, description="inflow temperature sensor noise, K rms")
    adc_bits: int | None = Field(
        16, ge=0, le=32, description="ADC resolution over each channel's raw range (0 or none: ideal, no quantisation)")
    seed: int = Field(0, ge=0, description="seed of the sensor noise")
    load: LoadConfig = Field(default_factory=PaperLoad, description="external load profile")
    table: FilmTableSpec = Field(default_factory=FilmTableSpec, description="film table axes")
    table_cache_dir: str | None = Field(None, description="film table cache (default $RIGCTL_CACHE_DIR or ~/.cache/rigctl/film-tables)")
    model: ModelConfig | None = Field(None, description="film model (bearing, fluid, operating, solver)")
    faults: list[FaultConfig] = Field(default_factory=list, description="injected faults ([[sim.faults]] tables)")
    # 20 ms: twice the host's own stall trip (safety.max_stall_s, 10 ms), so that a host that
    # wakes up trips first and says why, and short against the film's response to a held command.
    watchdog_s: float | None = Field(
        0.02, gt=0, le=10,
        description="the device's watchdog: with no command (or safe state) from the host for this long, the "
                    "valve and pump go to their safe state until the next command, s (none: no watchdog)")
    chamber_force: bool = Field(
        True,
        description="include the central feeding chamber's force pi R_in^2 p_s in the film force "
        "(false: pads only, for studies of what the paper's load capacity R_Y integrates)",
    )
    truth: TruthConfig = Field(
        default_factory=TruthConfig,
        description="what the plant really is where it differs from the nominal configuration ([sim.truth]; "
                    "drivers.backends.sim_truth): only the simulated plant reads it")

    @model_validator(mode="after")
    def _check(self) -> "SimConfig":
        lo, hi = self.valve_min_V, self.valve_max_V
        if not lo < hi:
            raise ValueError(f"valve_min_V = {lo} V must be below valve_max_V = {hi} V")
        for key in ("initial_valve_voltage_V", "safe_valve_voltage_V"):
            v = getattr(self, key)
            if not lo <= v <= hi:
                raise ValueError(f"{key} = {v} V is outside the allowed range [valve_min_V, valve_max_V] = [{lo}, {hi}] V")
        return self

    @field_validator("probe_angles_deg")
    @classmethod
    def _angles(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len({round(a % 360.0, 9) for a in v}) != 4:
            raise ValueError(f"probe_angles_deg = {list(v)}: the four probes need four different angles")
        return v


class SimRig(Rig):
    """The simulated rig.

    Args:
        config: :class:`SimConfig`, a mapping of its keys, or None (defaults).
        channel_map: calibration used to emit volts (default :meth:`ChannelMap.default`).
        model_config: the film model (overrides the config's ``model`` key; default
            :class:`model.ModelConfig` defaults, the paper's case).
        table: a prebuilt :class:`FilmTable` (skips the cache lookup; tests, studies).
        progress: film table build progress (see :func:`drivers.film_cache.load_or_build`).
    """

    name = "sim"
    Config = SimConfig

    @classmethod
    def from_config(cls, section: SimConfig | dict | None, context: RigContext) -> "SimRig":
        """The simulated rig of a rig configuration: its ``[sim]`` section, the channel map
        and film model of the configuration, and the context's seed if it has one."""
        config = as_config(SimConfig, section)
        if context.seed is not None:
            config = config.model_copy(update={"seed": int(context.seed)})
        return cls(config, context.channel_map, model_config=context.model_config)

    def __init__(self, config: SimConfig | dict | None = None, channel_map: ChannelMap | None = None, *,
                 model_config: ModelConfig | dict | None = None, table: FilmTable | None = None,
                 progress: Any = True) -> None:
        config = as_config(SimConfig, config)
        self.config = config
        if model_config is not None and not isinstance(model_config, ModelConfig):
            model_config = ModelConfig.model_validate(model_config)
        self.model_config: ModelConfig = model_config or config.model or ModelConfig()
        self.channel_map = channel_map or ChannelMap.default()
        op = self.model_config.operating
        self.speed_rad_s = op.speed_rad_s
        try:
            truth = resolve(config.truth, config, self.model_config)
        except ValueError as e:
            raise DriverError(str(e)) from None
        #: What the plant really is (drivers.backends.sim_truth); the rig's configuration
        #: records it in full.
        self.true = truth
        self.config = config = config.model_copy(update={"truth": truth.config()})
        #: The film table of the nominal bearing (what the rig says of itself) and the one
        #: the plant integrates (the same unless [sim.truth] changes the film).
        self.nominal_table = table or load_or_build(
            self.model_config, config.table, cache_dir=config.table_cache_dir, progress=progress
        )
        self.table = self.nominal_table if not truth.film_differs else load_or_build(
            truth.model, config.table, cache_dir=config.table_cache_dir, progress=progress)
        self.load = LoadProfile(config.load, speed_rad_s=self.speed_rad_s)
        c = config
        tv = truth.values
        cm = self.channel_map
        # The table's force includes the chamber (pads + pi R_in^2 p_s); without it the
        # same area times p_s comes off everywhere the film force is used.
        self._chamber_off_m2 = 0.0 if config.chamber_force else self.model_config.bearing.chamber_area_m2
        pp = np.zeros(K.N_PP)
        pp[K.MASS], pp[K.GRAVITY], pp[K.T_SV], pp[K.K_SV] = (tv["rotor_mass_kg"], c.gravity_m_s2,
                                                             tv["valve_time_constant_s"], tv["valve_gain_Pa_per_V"])
        pp[K.DEAD_TIME] = tv["valve_dead_time_s"]
        pp[K.TRUE_OFFSET:K.TRUE_OFFSET + 4] = tv["probe_offsets_m"]
        pp[K.DT_MAX] = c.integration_step_s
        pp[K.H_C], pp[K.K_C], pp[K.C_C] = c.contact_gap_m, c.contact_stiffness_N_per_m, c.contact_damping_Ns_per_m
        pp[K.A_OFF] = self._chamber_off_m2
        pp[K.OMEGA] = self.speed_rad_s
        pp[K.RADIUS] = c.probe_radius_m
        pp[K.TAN_TX], pp[K.TAN_TY] = math.tan(c.tilt_x_rad), math.tan(c.tilt_y_rad)
        pp[K.RUNOUT], pp[K.RUNOUT_PHASE] = c.runout_m, c.runout_phase_rad
        pp[K.GAP_NOISE], pp[K.P_NOISE], pp[K.T_NOISE] = c.gap_noise_m, c.pressure_noise_Pa, c.temperature_noise_K
        pp[K.T_SUPPLY] = self.model_config.fluid.supply_temperature_C
        pp[K.LEVELS] = float(2 ** c.adc_bits - 1) if c.adc_bits else 0.0
        pp[K.VMIN], pp[K.VMAX] = c.valve_min_V, c.valve_max_V
        pp[K.SAFE_V], pp[K.SAFE_PUMP] = c.safe_valve_voltage_V, 1.0 if c.safe_pump_on else 0.0
        pp[K.WATCHDOG_S] = c.watchdog_s or 0.0
        self._pp = pp
        self._ps = np.zeros(K.N_PS)
        self._faults = fault_table(list(c.faults))
        self._rng = K.seed_state(c.seed)
        self._volts = np.zeros(6)
        self._truth = np.zeros(5)
        self._truth_read = self._truth
        lim = np.column_stack((cm.min_V, cm.max_V))
        self._lim = lim
        self._vcal = np.ascontiguousarray(cm.valve_coefficients, dtype=float)
        self._data = self._pack()
        self._facts: PlantFacts | None = None
        self._read = K.plant_read
        self._command = K.plant_command
        self._hold_safe = K.plant_hold_safe
        self._clock: Clock | None = None
        self._anchor = False  # True from open to the first read (see open)
        self._reset()

    def _pack(self) -> tuple:
        """The compiled plant's data (:func:`drivers.backends.sim_kernel.pack`); the rig's
        arrays become views into it (a new pack carries their values over)."""
        tab, lp, cm = self.table, self.load, self.channel_map
        self._pp[K.LOAD_CODE] = lp.code
        data, v = K.pack({
            "ps": self._ps, "pp": self._pp, "phi": np.radians(np.asarray(self.config.probe_angles_deg, dtype=float)),
            "force_coef": tab.force_coef, "force_par": tab.force_par, "power_coef": tab.power_coef,
            "power_par": tab.power_par, "load_par": lp.params, "load_t": lp.table_t, "load_f": lp.table_f,
            "cal": np.asarray(cm.coefficients, dtype=float), "lim": self._lim, "valve_cal": self._vcal,
            "faults": self._faults, "rng": self._rng})
        self._ps, self._pp, self._lim, self._vcal, self._faults = v["ps"], v["pp"], v["lim"], v["valve_cal"], v["faults"]
        return data

    # --- state --------------------------------------------------------------
    def _reset(self) -> None:
        c = self.config
        self._rng[:] = K.seed_state(c.seed)
        ps = self._ps
        ps[:] = 0.0
        ps[K.LAST_CMD] = math.nan  # the watchdog is armed by the host's first command
        ps[K.VALVE] = float(c.initial_valve_voltage_V)
        ps[K.PUMP] = 1.0 if c.initial_pump_on else 0.0
        self._faults[:, K.F_HELD] = math.nan
        p0 = self._target_pressure()
        load0 = self._pp[K.MASS] * c.gravity_m_s2 - self.load(0.0)
        try:
            # The equilibrium of the force the plant integrates: with the chamber off the
            # tabulated force must also carry the chamber's share it no longer gives.
            h0 = self.table.equilibrium_gap(load0 + self._chamber_off_m2 * p0, p0)
        except ValueError as exc:
            raise DriverError(
                f"sim: no initial equilibrium at initial_valve_voltage_V = {c.initial_valve_voltage_V} V "
                f"(supply pressure {p0:.6g} Pa, load {load0:.4g} N"
                + (", on the valve and rotor of [sim.truth]" if self.truth_differences() else "")
                + f"): {exc}") from None
        ps[K.H], ps[K.V], ps[K.PS] = h0, 0.0, p0

    def _target_pressure(self) -> float:
        """The valve's target pressure K_sv u (0 with the pump off; the true valve's), Pa."""
        ps = self._ps
        return self._pp[K.K_SV] * ps[K.VALVE] if ps[K.PUMP] else 0.0

    @property
    def _t(self) -> float:
        """Plant time since open, s."""
        return float(self._ps[K.T])

    def advance_to(self, t_s: float) -> None:
        """Integrate the plant up to ``t_s`` (s since open) and sample the sensors; earlier times are ignored."""
        K.plant_read(self._data, float(t_s) + self._pp[K.T0], self._volts, self._truth)
        self._truth_read = self._truth

    # --- Rig interface ---------------------------------------------------------
    def open(self, clock: Clock) -> None:
        """Start the simulation at ``clock.now()`` from the initial equilibrium.

        If the clock is started after open (its time zero moved back: a loop starts its
        clock after opening the rig, whose kernels compile here, seconds on a fresh
        install, on the clock's time since it was made), the first read finds the clock's
        time before the plant's start and starts the plant there instead; else the plant
        would stand frozen until the clock caught up with it (on a fresh install, the
        whole of the quick start's 5 s session).
        """
        self._warm_up()
        self._clock = clock
        self._reset()
        self._pp[K.T0] = float(clock.now())
        self._anchor = True

    def _warm_up(self) -> None:
        """One throwaway read and write: numba compiles (or loads from its cache) the hot
        path here, not inside the first tick of a real-clock loop, where a fresh
        install's compile would cost a second of missed deadlines."""
        self._reset()
        self._pp[K.T0] = 0.0
        K.plant_read(self._data, 1e-6, self._volts, self._truth)
        K.plant_advance(self._data, 2e-6)
        K.plant_write(self._data, float("nan"), False)
        K.plant_safe(self._data)
        K.plant_command(self._ps, self._pp, self._vcal, self._faults, float("nan"), False)
        K.plant_hold_safe(self._ps, self._pp, self._faults)
        self._read = entry_point(K.plant_read)
        self._advance = entry_point(K.plant_advance)
        self._command = entry_point(K.plant_command)
        self._hold_safe = entry_point(K.plant_hold_safe)

    def _restart_at(self, t: float) -> None:
        """At the first read after open: a clock time before the plant's start means the
        clock was started (its time zero moved) after open; the plant starts at ``t``."""
        self._anchor = False
        if t < self._pp[K.T0]:
            self._pp[K.T0] = t

    def compiled_plant(self) -> CompiledPlant:
        """The compiled read and write for the loop's batch on the virtual clock (its
        first call starts the plant's time, as a first read does)."""
        if self._anchor and self._clock is not None:
            self._restart_at(float(self._clock.now()))
        return CompiledPlant(K.plant_read, K.plant_write, K.plant_safe, self._data)

    def read(self) -> RawSample:
        """Advance the plant to ``clock.now()`` and sample every input channel (volts).

        Raises:
            DeviceTimeoutError: an injected read timeout is active.
        """
        t = self.read_into(self._volts, self._truth)
        return RawSample(float(t), self._volts.copy())

    def read_into(self, volts: np.ndarray, truth: np.ndarray) -> float:
        """:meth:`read` into ``volts`` and the truth into ``truth`` (float64 arrays of 6 and 5,
        C-contiguous), allocating nothing; returns the acquisition time, s."""
        clock = self._clock
        if clock is None:
            raise DriverError("sim: read() before open()")
        t = clock.now()
        if self._anchor:
            self._restart_at(t)
        self._truth_read = truth  # what fill_truth copies until the next read
        if not self._read(self._data, t, volts, truth):
            raise DeviceTimeoutError(f"sim: injected read timeout at {self._t:.4f} s")
        return t

    def idle_until(self, t_s: float) -> None:
        """Integrate the plant ahead to clock time ``t_s`` (s) under the command just written.

        The real-clock loop calls this after its write, in the wait for the next deadline
        ``t_s``: the film's physics then runs between the samples, as the real rig's does,
        and the next read only integrates the little time since that deadline before it
        samples. The trajectory is the same (the step is only cut in two); nothing is drawn.
        """
        if self._clock is not None and not self._anchor:
            self._advance(self._data, t_s)

    def set_load(self, config: Any) -> None:
        """Replace the external load profile (a load configuration, see :mod:`drivers.loads`)
        from the next read on; its time is still the time since open."""
        self.load = LoadProfile(config, speed_rad_s=self.speed_rad_s)
        self._data = self._pack()
        self._facts = None

    def fault(self, keys: Mapping[str, Any]) -> FaultConfig:
        """A fault given by command (the keys of ``[[sim.faults]]``), checked against the
        plant's time: without ``start_s`` it starts with the next read
        (:func:`~drivers.backends.sim_faults.fault_from_keys`)."""
        return fault_from_keys(keys, self._t)

    def inject(self, fault: FaultConfig | Mapping[str, Any]) -> dict[str, Any]:
        """Add a fault (a :class:`FaultConfig` or its keys; times are plant time since open, s).

        Returns the fault's keys as added. Raises ValueError for a bad fault or a full table.
        """
        f = fault if isinstance(fault, FaultConfig) else self.fault(fault)
        add_fault(self._faults, f)
        return fault_keys(f)

    def write(self, command: Command) -> None:
        """Hold the valve voltage (clamped; NaN -> safe voltage) and pump output until the next write.

        ``command.valve_voltage_V`` is the DAQ output; the valve sees it through the valve
        channel's calibration (an amplifier's gain), as on the rig.
        """
        self._command(self._ps, self._pp, self._vcal, self._faults, float(command.valve_voltage_V),
                      bool(command.pump_on))

    def write_output(self, valve_voltage_V: float, pump_on: bool) -> None:
        """:meth:`write` of ``(valve_voltage_V, pump_on)`` without the :class:`Command`."""
        self._command(self._ps, self._pp, self._vcal, self._faults, valve_voltage_V, pump_on)

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Valve to ``safe_valve_voltage_V``, pump to ``safe_pump_on``."""
        self._hold_safe(self._ps, self._pp, self._faults)

    def close(self) -> None:
        """Safe state; the simulation can be reopened."""
        if self._clock is not None:
            self.safe_state()
        self._clock = None

    def plant_facts(self) -> PlantFacts:
        """The simulated rig's nominal mass, valve, mean load and film table: what its
        configuration says, not its truth (``[sim.truth]``), as a hardware rig's drawings would."""
        if self._facts is None:
            c = self.config
            # The long-run mean of the load: 200 periods of the paper load's slowest
            # component (its mean is exact over whole periods).
            t = np.linspace(0.0, 200.0 * 2.0 * math.pi * 10.0 / self.speed_rad_s, 20_001)
            mean_load = c.rotor_mass_kg * c.gravity_m_s2 - float(np.mean(self.load.evaluate(t)))
            self._facts = PlantFacts(rotor_mass_kg=c.rotor_mass_kg, valve_gain_Pa_per_V=c.valve_gain_Pa_per_V,
                                     valve_time_constant_s=c.valve_time_constant_s, mean_load_N=mean_load,
                                     film=self.nominal_table, chamber_off_m2=self._chamber_off_m2)
        return self._facts

    def truth_differences(self) -> dict[str, dict[str, Any]]:
        """Where the plant's truth differs from the nominal configuration (``[sim.truth]``)."""
        return self.true.differences

    def fill_truth(self, out: np.ndarray) -> None:
        """True gap (m), external force (N), film force (N), power loss (W), contact of the last read."""
        out[:] = self._truth_read

    def truth(self) -> Truth:
        """The plant's state at the last advance (SI)."""
        ps = self._ps
        h, v, p = float(ps[K.H]), float(ps[K.V]), float(ps[K.PS])
        f_film = self.table.force(h, p, v) - self._chamber_off_m2 * p
        c = self.config
        contact = h < c.contact_gap_m
        f_con = max(c.contact_stiffness_N_per_m * (c.contact_gap_m - h) - c.contact_damping_Ns_per_m * v, 0.0) if contact else 0.0
        return Truth(
            gap_m=h, gap_rate_m_s=v, external_force_N=self.load(self._t), film_force_N=f_film,
            supply_pressure_Pa=p, power_loss_W=self.table.power_loss(h, p, v), contact=contact,
            extra={"contact_force_N": f_con, "valve_voltage_V": float(ps[K.VALVE]), "pump_on": bool(ps[K.PUMP]),
                   "target_pressure_Pa": self._target_pressure(), "substeps": int(ps[K.SUBSTEPS]),
                   "sim_time_s": self._t, "watchdog_trips": int(ps[K.WATCHDOG_TRIPS])},
        )
