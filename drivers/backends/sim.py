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
and pump output until the next write (zero-order hold).

Sensors: four gap probes (angle, radius) see the gap plus static tilt plus
once-per-revolution runout, with Gaussian noise, emitted through
``channel_map.to_volts`` and quantised by an ADC of ``adc_bits`` over each
channel's raw range; supply pressure and inflow temperature likewise.
Deterministic for a given ``seed``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from pydantic import ConfigDict, Field, field_validator, model_validator

from drivers.base import Clock, Command, PlantFacts, RawSample, Rig, RigContext, SafeStateConfig, Truth, as_config
from drivers.channels import ChannelMap
from drivers.errors import DriverError
from drivers.film_cache import load_or_build
from model.film_table import FilmTable, FilmTableSpec, film_eval, film_value
from drivers.loads import LoadConfig, LoadProfile, PaperLoad, load_at
from model import ModelConfig

#: RK4 substep limit relative to the fastest rate of the linearised plant: 1/rate
#: keeps |lambda dt| <= 1, well inside RK4's stability region (|lambda dt| < 2.78
#: on the real axis, 2.83 on the imaginary axis) and accurate to ~1e-3 per step.
_STABILITY = 1.0
#: Smallest substep, s (a floor so that a pathological state cannot hang a tick).
_MIN_STEP_S = 1e-8
#: Standard normal draws are taken from the Generator in blocks of this many ticks.
_NOISE_BLOCK = 1024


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
        50e-6, gt=0, le=1e-3, description="largest RK4 substep, s (refined automatically when stiff)"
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
    adc_bits: int | None = Field(16, ge=1, le=32, description="ADC resolution over each channel's raw range (none: ideal)")
    seed: int = Field(0, ge=0, description="seed of the sensor noise")
    load: LoadConfig = Field(default_factory=PaperLoad, description="external load profile")
    table: FilmTableSpec = Field(default_factory=FilmTableSpec, description="film table axes")
    table_cache_dir: str | None = Field(None, description="film table cache (default $RIGCTL_CACHE_DIR or ~/.cache/rigctl/film-tables)")
    model: ModelConfig | None = Field(None, description="film model (bearing, fluid, operating, solver)")
    chamber_force: bool = Field(
        True,
        description="include the central feeding chamber's force pi R_in^2 p_s in the film force "
        "(false: pads only, for studies of what the paper's load capacity R_Y integrates)",
    )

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


# --- the plant kernel -----------------------------------------------------------

@njit(cache=True, inline="always")
def _accel(f_film: float, f_load: float, h: float, v: float, m: float, g: float, h_c: float, k_c: float,
           c_c: float) -> float:
    """Rotor acceleration, m/s^2, from the film force and the load (N) and the contact."""
    f = f_film + f_load
    if h < h_c:
        fcon = k_c * (h_c - h) - c_c * v
        if fcon > 0.0:
            f += fcon
    return (f - m * g) / m


@njit(cache=True)
def advance(state: np.ndarray, t0: float, t1: float, p_target: float, dt_max: float, m: float, g: float,
            t_sv: float, h_c: float, k_c: float, c_c: float, fc: np.ndarray, fpar: np.ndarray, lcode: int,
            lpar: np.ndarray, lt: np.ndarray, lf: np.ndarray, a_off: float = 0.0) -> int:
    """Integrate the plant ``state = [h m, h' m/s, p_s Pa]`` from t0 to t1 (s) in place by RK4.

    The valve's target pressure ``p_target`` (Pa) is held over the interval. ``a_off``
    (m^2) is an area whose force ``a_off * p_s`` is taken off the tabulated film force
    (the central chamber's pi R_in^2 when ``chamber_force`` is off; 0 otherwise). Returns
    the number of substeps taken.
    """
    h = state[0]
    v = state[1]
    p = state[2]
    t = t0
    n = 0
    f_load_t = load_at(lcode, lpar, lt, lf, t)
    while t1 - t > 1e-13:
        remaining = t1 - t
        # Stage 1 also gives the stiffness of the linearised plant: squeeze damping
        # rate B/m and film natural frequency sqrt(K/m) (+ contact); they set the step.
        f1, f_h, f_v = film_eval(fc, fpar, h, p, v)
        f1 -= a_off * p
        rate = math.sqrt(max(-f_h, 0.0) / m) + max(-f_v, 0.0) / m
        if h < h_c:
            rate += math.sqrt(k_c / m) + c_c / m
        lim = dt_max
        if rate * lim > _STABILITY:
            lim = max(_STABILITY / rate, _MIN_STEP_S)
        k = math.ceil(remaining / lim - 1e-9)
        dt = remaining / max(k, 1)
        hd = 0.5 * dt
        f_load_mid = load_at(lcode, lpar, lt, lf, t + hd)
        f_load_end = load_at(lcode, lpar, lt, lf, t + dt)
        a1 = _accel(f1, f_load_t, h, v, m, g, h_c, k_c, c_c)
        q1 = (p_target - p) / t_sv
        h2 = h + hd * v
        v2 = v + hd * a1
        p2 = p + hd * q1
        a2 = _accel(film_value(fc, fpar, h2, p2, v2) - a_off * p2, f_load_mid, h2, v2, m, g, h_c, k_c, c_c)
        q2 = (p_target - p2) / t_sv
        h3 = h + hd * v2
        v3 = v + hd * a2
        p3 = p + hd * q2
        a3 = _accel(film_value(fc, fpar, h3, p3, v3) - a_off * p3, f_load_mid, h3, v3, m, g, h_c, k_c, c_c)
        q3 = (p_target - p3) / t_sv
        h4 = h + dt * v3
        v4 = v + dt * a3
        p4 = p + dt * q3
        a4 = _accel(film_value(fc, fpar, h4, p4, v4) - a_off * p4, f_load_end, h4, v4, m, g, h_c, k_c, c_c)
        q4 = (p_target - p4) / t_sv
        h += dt / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        p += dt / 6.0 * (q1 + 2.0 * q2 + 2.0 * q3 + q4)
        t = t1 if k <= 1 else t + dt
        f_load_t = f_load_end
        n += 1
    state[0] = h
    state[1] = v
    state[2] = p
    return n


@njit(cache=True)
def _sensors(out: np.ndarray, h: float, p: float, t: float, omega: float, phi: np.ndarray, radius: float,
             tan_tx: float, tan_ty: float, runout: float, runout_phase: float, z: np.ndarray,
             gap_noise: float, p_noise: float, temp_supply: float, temp_noise: float) -> None:
    """SI readings of the six input channels (m, m, m, m, Pa, degC) into ``out``."""
    for k in range(4):
        x = radius * math.cos(phi[k])
        y = radius * math.sin(phi[k])
        # Plane of the disk face: h0 + a x + b y with a = -tan(tilt_y), b = tan(tilt_x)
        # (the convention of rigctl's estimator), plus the once-per-revolution wobble.
        out[k] = (h - tan_ty * x + tan_tx * y + runout * math.cos(omega * t - phi[k] - runout_phase)
                  + gap_noise * z[k])
    out[4] = p + p_noise * z[4]
    out[5] = temp_supply + temp_noise * z[5]


@njit(cache=True)
def _quantise(v: np.ndarray, lo: np.ndarray, hi: np.ndarray, levels: float) -> None:
    """ADC: clip to [lo, hi] and round to ``levels`` equal steps, in place."""
    for i in range(v.size):
        q = (hi[i] - lo[i]) / levels
        c = math.floor((v[i] - lo[i]) / q + 0.5)
        if c < 0.0:
            c = 0.0
        elif c > levels:
            c = levels
        v[i] = lo[i] + c * q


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
        self.table = table or load_or_build(
            self.model_config, config.table, cache_dir=config.table_cache_dir, progress=progress
        )
        self.load = LoadProfile(config.load, speed_rad_s=self.speed_rad_s)
        c = config
        self._phi = np.radians(np.asarray(c.probe_angles_deg, dtype=float))
        self._levels = float(2 ** c.adc_bits - 1) if c.adc_bits else 0.0
        self._temp_supply = self.model_config.fluid.supply_temperature_C
        # The table's force includes the chamber (pads + pi R_in^2 p_s); without it the
        # same area times p_s comes off everywhere the film force is used.
        self._chamber_off_m2 = 0.0 if config.chamber_force else self.model_config.bearing.chamber_area_m2
        self._state = np.zeros(3)
        self._si = np.zeros(6)
        self._clock: Clock | None = None
        self._t = 0.0  # plant time since open, s
        self._t0 = 0.0  # clock time at open, s
        self._substeps = 0
        # Probe faults for session plans (set_probe_fault): probe index -> (kind, offset m, held m).
        self._faults: dict[int, tuple[str, float, float]] = {}
        self._reset()

    # --- state --------------------------------------------------------------
    def _reset(self) -> None:
        c = self.config
        self._rng = np.random.default_rng(c.seed)
        self._noise = self._rng.standard_normal((_NOISE_BLOCK, 6))
        self._noise_i = 0
        self._valve_V = float(c.initial_valve_voltage_V)
        self._pump_on = bool(c.initial_pump_on)
        p0 = self._target_pressure()
        load0 = c.rotor_mass_kg * c.gravity_m_s2 - self.load(0.0)
        try:
            # The equilibrium of the force the plant integrates: with the chamber off the
            # tabulated force must also carry the chamber's share it no longer gives.
            h0 = self.table.equilibrium_gap(load0 + self._chamber_off_m2 * p0, p0)
        except ValueError as exc:
            raise DriverError(
                f"sim: no initial equilibrium at initial_valve_voltage_V = {c.initial_valve_voltage_V} V "
                f"(supply pressure {p0:.6g} Pa, load {load0:.4g} N): {exc}"
            ) from None
        self._state[:] = (h0, 0.0, p0)

    def _target_pressure(self) -> float:
        """The valve's target pressure K_sv u (0 with the pump off), Pa."""
        return self.config.valve_gain_Pa_per_V * self._valve_V if self._pump_on else 0.0

    def advance_to(self, t_s: float) -> None:
        """Integrate the plant up to ``t_s`` (s since open); earlier times are ignored."""
        if not t_s > self._t:
            return
        c = self.config
        tab = self.table
        lp = self.load
        self._substeps = advance(
            self._state, self._t, float(t_s), self._target_pressure(), c.integration_step_s, c.rotor_mass_kg,
            c.gravity_m_s2, c.valve_time_constant_s, c.contact_gap_m, c.contact_stiffness_N_per_m,
            c.contact_damping_Ns_per_m, tab.force_coef, tab.force_par, lp.code, lp.params, lp.table_t,
            lp.table_f, self._chamber_off_m2,
        )
        self._t = float(t_s)

    # --- Rig interface ---------------------------------------------------------
    def open(self, clock: Clock) -> None:
        """Start the simulation at ``clock.now()`` from the initial equilibrium."""
        self._warm_up()
        self._clock = clock
        self._reset()
        self._t0 = float(clock.now())
        self._t = 0.0

    def _warm_up(self) -> None:
        """One throwaway read on a private clock: numba compiles (or loads from its cache)
        every kernel of the hot path here, not inside the first tick of a real-clock loop,
        where a fresh install's compile would cost a second of missed deadlines."""

        class _At:
            t = 0.0

            def now(self) -> float:
                return self.t

        at = _At()
        self._clock = at
        self._reset()
        self._t0 = 0.0
        self._t = 0.0
        at.t = 1e-6
        self.read()
        self._clock = None

    def read(self) -> RawSample:
        """Advance the plant to ``clock.now()`` and sample every input channel (volts)."""
        if self._clock is None:
            raise DriverError("sim: read() before open()")
        t = float(self._clock.now())
        self.advance_to(t - self._t0)
        c = self.config
        if self._noise_i >= _NOISE_BLOCK:
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, 6))
            self._noise_i = 0
        z = self._noise[self._noise_i]
        self._noise_i += 1
        _sensors(self._si, self._state[0], self._state[2], self._t, self.speed_rad_s, self._phi,
                 c.probe_radius_m, math.tan(c.tilt_x_rad), math.tan(c.tilt_y_rad), c.runout_m,
                 c.runout_phase_rad, z, c.gap_noise_m, c.pressure_noise_Pa, self._temp_supply,
                 c.temperature_noise_K)
        faults = self._faults
        for k, (kind, offset, held) in faults.items():
            if kind == "offset":
                self._si[k] += offset
            elif kind == "stuck":
                if held != held:
                    faults[k] = (kind, offset, float(self._si[k]))
                else:
                    self._si[k] = held
        volts = self.channel_map.to_volts(self._si)
        if self._levels:
            _quantise(volts, self.channel_map.min_V, self.channel_map.max_V, self._levels)
        for k, (kind, _, _) in faults.items():
            if kind == "dead":
                volts[k] = self.channel_map.min_V[k] - 1.0  # below the probe's span: out of range
        return RawSample(t, volts)

    def set_load(self, config: Any) -> None:
        """Replace the external load profile (a load configuration, see :mod:`drivers.loads`)
        from the next read on; its time is still the time since open."""
        self.load = LoadProfile(config, speed_rad_s=self.speed_rad_s)

    def set_probe_fault(self, probe: int, kind: str, offset_m: float = 0.0) -> None:
        """A fault on gap probe ``probe`` (1..4) from the next read on: ``stuck`` (holds its
        reading), ``offset`` (reads ``offset_m`` more, m), ``dead`` (out of its raw range)
        or ``none`` (healthy again)."""
        if probe not in (1, 2, 3, 4):
            raise ValueError(f"probe={probe!r}; allowed: 1, 2, 3, 4")
        if kind not in ("stuck", "offset", "dead", "none"):
            raise ValueError(f"kind={kind!r}; allowed: stuck, offset, dead, none")
        if kind == "none":
            self._faults.pop(probe - 1, None)
        else:
            self._faults[probe - 1] = (kind, float(offset_m), math.nan)

    def write(self, command: Command) -> None:
        """Hold the valve voltage (clamped; NaN -> safe voltage) and pump output until the next write.

        ``command.valve_voltage_V`` is the DAQ output; the valve sees it through the valve
        channel's calibration (an amplifier's gain), as on the rig.
        """
        c = self.config
        u = float(command.valve_voltage_V)
        if u != u:
            u = c.safe_valve_voltage_V
        else:
            u = self.channel_map.valve_from_volts(u)
        self._valve_V = min(max(u, c.valve_min_V), c.valve_max_V)
        self._pump_on = bool(command.pump_on)

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Valve to ``safe_valve_voltage_V``, pump to ``safe_pump_on``."""
        self._valve_V = self.config.safe_valve_voltage_V
        self._pump_on = self.config.safe_pump_on

    def close(self) -> None:
        """Safe state; the simulation can be reopened."""
        if self._clock is not None:
            self.safe_state()
        self._clock = None

    def plant_facts(self) -> PlantFacts:
        """The simulated rig's mass, valve, mean load and film table."""
        c = self.config
        # The long-run mean of the load: 200 periods of the paper load's slowest component.
        t = np.linspace(0.0, 200.0 * 2.0 * math.pi * 10.0 / self.speed_rad_s, 200_001)
        mean_load = c.rotor_mass_kg * c.gravity_m_s2 - float(np.mean(self.load.evaluate(t)))
        return PlantFacts(rotor_mass_kg=c.rotor_mass_kg, valve_gain_Pa_per_V=c.valve_gain_Pa_per_V,
                          valve_time_constant_s=c.valve_time_constant_s, mean_load_N=mean_load,
                          film=self.table, chamber_off_m2=self._chamber_off_m2)

    def fill_truth(self, out: np.ndarray) -> None:
        """True gap (m), external force (N), film force (N), power loss (W), contact of the last read."""
        h, v, p = self._state[0], self._state[1], self._state[2]
        out[0] = h
        out[1] = self.load(self._t)
        out[2] = self.table.force(h, p, v) - self._chamber_off_m2 * p
        out[3] = self.table.power_loss(h, p, v)
        out[4] = 1.0 if h < self.config.contact_gap_m else 0.0

    def truth(self) -> Truth:
        """The plant's state at the last advance (SI)."""
        h, v, p = (float(x) for x in self._state)
        t = self._t
        f_film = self.table.force(h, p, v) - self._chamber_off_m2 * p
        c = self.config
        contact = h < c.contact_gap_m
        f_con = max(c.contact_stiffness_N_per_m * (c.contact_gap_m - h) - c.contact_damping_Ns_per_m * v, 0.0) if contact else 0.0
        return Truth(
            gap_m=h, gap_rate_m_s=v, external_force_N=self.load(t), film_force_N=f_film,
            supply_pressure_Pa=p, power_loss_W=self.table.power_loss(h, p, v), contact=contact,
            extra={"contact_force_N": f_con, "valve_voltage_V": self._valve_V, "pump_on": self._pump_on,
                   "target_pressure_Pa": self._target_pressure(), "substeps": self._substeps, "sim_time_s": self._t},
        )
