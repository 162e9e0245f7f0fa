"""The rig configuration: every layer's sections composed into one file.

``model`` owns ``[bearing] [fluid] [operating] [solver]`` (the simulated rig's film),
``drivers`` owns ``[channels]`` and each backend's section (``[sim]``, ``[nidaqmx]``,
``[serial]``, ``[can]``, ``[replay]``); this module owns the application's:
``[rig]``, ``[control]``, ``[estimator]``, ``[safety]``, ``[loop]``, ``[recording]``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.base import SafeStateConfig
from drivers.channels import ChannelMapConfig
from model.config import BearingConfig, FluidConfig, OperatingConfig, SolverConfig, ModelConfig
from rigctl.config.calibration import apply_calibration_files
from rigctl.config.loading import apply_overrides, check_sections, parse_value, read_config, validate
from rigctl.control.loop import DEFAULT_RATE_HZ, SET_POINT_MAX_M
from rigctl.control.excitation import EXC_LINES, EXC_REALIZATIONS, Multisine, multisine
from rigctl.control.observer_design import ObserverWeights
from rigctl.control.realtime import DEFAULT_PRIORITY
from rigctl.control.settings import EstimatorSettings, SafetySettings
from rigctl.data.run_folder import run_name_slug

OBSERVER = ObserverWeights()

BACKEND_SECTIONS = ("sim", "nidaqmx", "serial", "can", "replay")
#: The safe state's keys: in the backend's section, since the rig drives it.
SAFE_STATE_KEYS = tuple(SafeStateConfig.model_fields)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RigSection(_Section):
    backend: str = Field("sim", description="backend name in the registry: sim, nidaqmx, serial, can, replay, or a plug-in")


class ObserverSection(_Section):
    """The observer law (``control.law = "observer"``; docs/control.md).

    Tuning (defaults: :class:`rigctl.control.observer_design.ObserverWeights`) and the
    model it is designed from (:mod:`rigctl.session.law`: unset keys come from what the
    rig knows of itself, the simulated rig's own values; a hardware rig sets them).
    """

    effort_Pa_per_um: float = Field(OBSERVER.effort_Pa_per_um, gt=0,
                                    description="supply pressure that costs as much as 1 um of gap error, Pa (LQR weight)")
    load_change_N_per_sqrt_s: float = Field(OBSERVER.load_change_N_per_sqrt_s, gt=0,
                                            description="random-walk intensity of the load the observer follows, N/sqrt(s)")
    pressure_change_Pa_per_sqrt_s: float = Field(
        OBSERVER.pressure_change_Pa_per_sqrt_s, gt=0,
        description="random-walk intensity of the supply pressure's departure from the valve model, Pa/sqrt(s) "
                    "(larger: the estimate follows the pressure transducer more than the valve model)")
    gap_noise_m: float = Field(OBSERVER.gap_noise_m, gt=0, description="noise of the gap estimate the filter assumes, m rms")
    pressure_noise_Pa: float = Field(OBSERVER.pressure_noise_Pa, gt=0,
                                     description="noise of the pressure reading the filter assumes, Pa rms")
    output_delay_ticks: int = Field(OBSERVER.output_delay_ticks, ge=0, le=1,
                                    description="ticks between a read and its command reaching the valve (0 or 1)")
    max_gap_error_m: float = Field(OBSERVER.max_gap_error_m, gt=0, le=1e-3,
                                   description="gap error beyond which the law's gap feedback saturates, m")
    integral_time_s: float = Field(OBSERVER.integral_time_s, ge=0, le=1e3,
                                   description="integral time of the gap error's slow integral, s (0: none); it "
                                               "removes the steady error a plant unlike the model leaves")
    handover_s: float = Field(0.02, gt=0, le=10, description="time constant of the bumpless handover into active mode, s")
    load_trend_s: float = Field(OBSERVER.load_trend_s, ge=0, le=0.1,
                                description="through ticks without a reading the load goes on at its rate, low-passed "
                                            "over this, s (0: off, the load held)")
    design_gap_m: float | None = Field(None, gt=0, description="gap the law is linearised at, m (default: the set point)")
    design_load_N: float | None = Field(None, description="load the film carries at the design point, N (default: the rig's mean load)")
    rotor_mass_kg: float | None = Field(None, gt=0, description="rotor mass, kg (default: the rig's)")
    valve_gain_Pa_per_V: float | None = Field(None, gt=0, description="servovalve gain, Pa/V (default: the rig's)")
    valve_time_constant_s: float | None = Field(None, gt=0, description="servovalve time constant, s (default: the rig's)")
    plant_file: str | None = Field(None, description="a plant identified on the rig (rigctl identify's plant.toml; "
                                                     "beside the configuration file first): the law's whole model")
    accept_low_margins: bool = Field(False, description="run a law whose margins around its model fall short of "
                                                        "the thresholds (docs/commissioning.md)")


class ExcitationSection(_Section):
    """An excitation added to the valve command: a random-phase multisine
    (:mod:`rigctl.control.excitation`; docs/commissioning.md). Off unless ``rms_V`` > 0."""

    rms_V: float = Field(0.0, ge=0, le=10, description="rms of the excitation, V (0: none)")
    f_min_Hz: float = Field(1.0, gt=0, description="lowest excited frequency, Hz")
    f_max_Hz: float | None = Field(None, gt=0, description="highest excited frequency, Hz (default: a fifth of "
                                                           "the loop rate, at most 500 Hz)")
    lines: int = Field(40, ge=1, le=EXC_LINES, description="excited lines, log-spaced")
    period_s: float | None = Field(None, gt=0, le=100, description="period of the multisine, s (default: 8 periods "
                                                                  "of the shaft's tenth order, so that the paper's "
                                                                  "load falls on bins 8 and 24)")
    skip_every_bin: int = Field(8, ge=0, description="no line on a multiple of this bin (the load's; 0: none)")
    periods: int = Field(3, ge=2, le=100, description="periods in each realization (the first is the transient)")
    realizations: int = Field(4, ge=1, le=EXC_REALIZATIONS, description="realizations, each with its own phases")
    start_s: float = Field(1.0, ge=0, description="when the excitation starts, s of loop time")
    seed: int = Field(0, ge=0, description="seed of the phases")

    def multisine(self, rate_hz: float, speed_rad_s: float) -> Multisine | None:
        """The excitation at loop rate ``rate_hz`` on a shaft at ``speed_rad_s`` (None: off)."""
        if self.rms_V == 0.0:
            return None
        period = self.period_s or 8.0 * 20.0 * math.pi / speed_rad_s
        f_max = self.f_max_Hz or min(0.2 * rate_hz, 500.0)
        if not f_max < 0.5 * rate_hz:
            raise ValueError(f"control.excitation.f_max_Hz = {f_max:g}: allowed below half the loop rate "
                             f"({0.5 * rate_hz:g} Hz)")
        return multisine(self.rms_V, self.f_min_Hz, f_max, self.lines, period, self.periods, self.realizations,
                         self.start_s, self.seed, self.skip_every_bin)


class ControlSection(_Section):
    """Active mode's control law and the valve's command limits (docs/control.md).

    ``law = "observer"`` (the default): state feedback on a Kalman estimate of gap, gap
    rate, supply pressure and load ([control.observer]). ``law = "pid"``: the paper's
    PID on the gap error; it gives Kp 7.5, Ki 15, Kd 0.05 without units, read here per
    millimetre of gap error.
    """

    mode: Literal["active", "passive", "manual"] = Field("active", description="active = the control law (the ATHB); passive = fixed valve voltage (the THB)")
    law: Literal["observer", "pid"] = Field("observer", description="control law of active mode")
    observer: ObserverSection = Field(default_factory=ObserverSection)
    excitation: ExcitationSection = Field(default_factory=ExcitationSection)
    set_point_m: float = Field(99e-6, gt=0, le=SET_POINT_MAX_M, description="gap set point, m")
    ramp_rate_m_s: float | None = Field(None, gt=0, description="set point ramp, m/s (none = steps)")
    kp_V_per_mm: float = Field(7.5, ge=0, description="proportional gain, V per mm of gap error")
    ki_V_per_mm_s: float = Field(15.0, ge=0, description="integral gain, V per (mm s)")
    kd_V_s_per_mm: float = Field(0.05, ge=0, description="derivative gain, V s per mm")
    derivative_filter_s: float = Field(1e-3, ge=0, le=1, description="derivative low-pass time constant, s")
    anti_windup: Literal["clamp", "back_calculation"] = "clamp"
    passive_valve_voltage_V: float = Field(
        0.0299, description="valve voltage in passive mode, V (0.0299 V = 2.99 kPa with the sim's 100 kPa/V: the "
        "unloaded rotor floats at 99 um)"
    )
    manual_valve_voltage_V: float | None = Field(None, description="initial manual voltage, V (default: passive)")
    valve_min_V: float = Field(0.0, description="lowest valve command, V")
    valve_max_V: float = Field(10.0, description="highest valve command, V")
    slew_V_per_s: float | None = Field(None, gt=0, description="valve command slew limit, V/s")
    pump_on: bool = True

    @model_validator(mode="before")
    @classmethod
    def _safe_state_moved(cls, data: Any) -> Any:
        # The rig drives its safe state, so its backend's section holds it (e.g. sim.safe_valve_voltage_V).
        for key in SAFE_STATE_KEYS:
            if isinstance(data, dict) and key in data:
                raise ValueError(f"control.{key} = {data[key]!r}: the safe state is the rig's; set it in the "
                                 f"backend's section instead (e.g. sim.{key})")
        return data

    @model_validator(mode="after")
    def _limits(self) -> "ControlSection":
        lo, hi = self.valve_min_V, self.valve_max_V
        if not lo < hi:
            raise ValueError(f"control.valve_min_V = {lo} must be below control.valve_max_V = {hi}")
        for key in ("passive_valve_voltage_V", "manual_valve_voltage_V"):
            v = getattr(self, key)
            if v is not None and not lo <= v <= hi:
                raise ValueError(f"control.{key} = {v}: must be within control.valve_min_V..valve_max_V = {lo}..{hi} V")
        return self


class EstimatorSection(EstimatorSettings):
    """The gap estimator: :class:`rigctl.control.settings.EstimatorSettings`, one source
    for the section and :class:`~rigctl.control.estimate.GapEstimator` alike."""

    model_config = ConfigDict(extra="forbid", frozen=False)


class SafetySection(SafetySettings):
    """The interlocks' limits: :class:`rigctl.control.settings.SafetySettings`, one source
    for the section and :class:`~rigctl.control.safety.SafetyMonitor` alike."""

    model_config = ConfigDict(extra="forbid", frozen=False)


class LoopSection(_Section):
    rate_hz: float = Field(DEFAULT_RATE_HZ, ge=10, le=20000, description="loop rate, Hz")
    clock: Literal["real", "virtual"] = Field("real", description="real: wall-clock deadlines; virtual: as fast as possible")
    duration_s: float = Field(5.0, gt=0, le=7 * 86400, description="run length, s")
    realtime: Literal["auto", "off", "required"] = Field(
        "auto", description="real clock: auto runs the loop at SCHED_FIFO (loop.rt_priority) on a CPU of its own where "
                            "the machine permits it, else says so in one line and runs it as an ordinary thread; off: "
                            "an ordinary thread; required: no session without it (docs/control.md)")
    wait: Literal["auto", "hybrid", "sleep", "spin"] = Field(
        "auto", description="real clock: auto is hybrid at SCHED_FIFO and spin otherwise; hybrid sleeps then spins "
                            "the last spin_s; spin keeps the CPU (warm caches); sleep only (docs/control.md)")
    # 0.4 ms: the oversleep of a shared VM's timer reaches a few hundred microseconds at
    # p99; spinning through it halves the 2 kHz loop's p99 lateness (docs/benchmarks.md).
    spin_s: float = Field(4e-4, ge=0, le=0.01, description="hybrid wait: spin this long before each deadline, s")
    rt_priority: int = Field(DEFAULT_PRIORITY, ge=1, le=99, description="the loop's SCHED_FIFO priority (loop.realtime)")
    cpu_affinity: list[int] | None = Field(
        None, description="CPUs to pin the loop to (default: at SCHED_FIFO, the last CPU when there are two or more; "
                          "[]: not pinned); the process's other threads and the writer get the others")
    timer_slack_ns: int | None = Field(None, ge=1, description="timer slack for the loop thread, ns; off by default")
    settle_s: float = Field(0.5, ge=0, description="start of the steady-state summary figures, s")

    @field_validator("cpu_affinity")
    @classmethod
    def _cpus(cls, v: list[int] | None) -> list[int] | None:
        if v and min(v) < 0:
            raise ValueError(f"loop.cpu_affinity = {v}: CPU numbers are >= 0")
        return v


class RecordingSection(_Section):
    root: str = Field("runs", description="folder that holds the run folders")
    name: str | None = Field(None, description="appended to the run folder's name (letters, digits, _ . -)")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        if v is not None:
            run_name_slug(v)  # ValueError naming what is allowed
        return v

    @field_validator("root")
    @classmethod
    def _root(cls, v: str) -> str:
        if not v.strip() or any(c in v for c in "\x00\n\r"):
            raise ValueError(f"{v!r}: a folder name without newlines or NUL")
        return v

    batch_interval_s: float = Field(0.05, gt=0, le=0.1, description="a batch reaches the disk at least this often, s")
    fsync_interval_s: float | None = Field(0.0, ge=0, description="fsync at most this often, s (0 = every batch)")
    writer: Literal["auto", "thread", "process"] = Field(
        "auto", description="where the recording is written: a process of its own fed through shared memory "
                            "(keeps the loop's GIL free; Linux x86-64), a thread of the loop's process, or auto: "
                            "the process on the real clock where it can run, else the thread")


class SessionSection(_Section):
    """The operator's side of a session: its start, who runs it, the control socket, the verdict."""

    start: Literal["running", "armed"] = Field(
        "running", description="running: control from the first tick; armed: outputs held safe until a mode command")
    operator: str = Field("", description="who runs the session (recorded in the run folder)")
    rig: str = Field("", description="which rig (recorded in the run folder)")
    notes: str = Field("", description="free text recorded in the run folder")
    control_socket: bool = Field(True, description="serve control.sock (mode 0600) in the run folder")
    control_listen: str | None = Field(
        None, description="HOST:PORT: also listen for control commands on TCP, each request with the token of "
                          "control_token_file (off by default)")
    control_token_file: str | None = Field(
        None, description="the TCP listener's token: a file of its owner's only (mode 0600), made with a new "
                          "token when it does not exist; required by control_listen")
    gap_tolerance_m: float = Field(
        5e-6, gt=0, description="the gap is held when its mean is within this of the set point, m")
    gap_peak_to_peak_max_m: float = Field(
        20e-6, gt=0, description="... and its steady peak-to-peak oscillation is at most this, m")
    missed_ticks_warn_fraction: float = Field(
        1e-3, ge=0, le=1, description="warn when more than this fraction of the deadlines were missed")

    @field_validator("operator", "rig")
    @classmethod
    def _one_line(cls, v: str) -> str:
        bad = next((c for c in v if ord(c) < 32 or ord(c) == 127), None)
        if bad is not None:
            raise ValueError(f"{v!r}: one line of text (no {bad!r}); notes may hold several")
        return v

    @field_validator("control_listen")
    @classmethod
    def _listen(cls, v: str | None) -> str | None:
        if v is None:
            return v
        host, sep, port = v.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"control_listen = {v!r}: must be HOST:PORT, e.g. 127.0.0.1:7600")
        return v

    @model_validator(mode="after")
    def _token(self) -> "SessionSection":
        # A TCP listener only with a token, or not at all.
        if self.control_listen and not self.control_token_file:
            raise ValueError(f"control_listen = {self.control_listen!r} needs control_token_file (a file of mode "
                             "0600 holding the token every TCP request carries; made when it does not exist)")
        return self


class CalibrationSection(_Section):
    """Calibration files, one per sensor (rigctl.config.calibration), applied to ``[channels]``."""

    files: list[str] = Field(default_factory=list, description="calibration files (beside the configuration file first)")


class RigConfig(_Section):
    """The whole configuration of a session.

    Besides the sections below, one more is allowed: the one named by ``rig.backend`` when
    that backend has no section here (a plug-in's, e.g. ``[mydaq]``); like every backend's
    section it is validated by the backend's own schema when the rig is built.
    """

    model_config = ConfigDict(extra="allow")

    rig: RigSection = Field(default_factory=RigSection)
    control: ControlSection = Field(default_factory=ControlSection)
    estimator: EstimatorSection = Field(default_factory=EstimatorSection)
    safety: SafetySection = Field(default_factory=SafetySection)
    loop: LoopSection = Field(default_factory=LoopSection)
    recording: RecordingSection = Field(default_factory=RecordingSection)
    session: SessionSection = Field(default_factory=SessionSection)
    calibration: CalibrationSection = Field(default_factory=CalibrationSection)
    channels: ChannelMapConfig = Field(default_factory=ChannelMapConfig)
    bearing: BearingConfig = Field(default_factory=BearingConfig)
    fluid: FluidConfig = Field(default_factory=FluidConfig)
    operating: OperatingConfig = Field(default_factory=OperatingConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    # Backend sections are validated by their backend.
    sim: dict[str, Any] = Field(default_factory=dict)
    nidaqmx: dict[str, Any] = Field(default_factory=dict)
    serial: dict[str, Any] = Field(default_factory=dict)
    can: dict[str, Any] = Field(default_factory=dict)
    replay: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _plug_in_section(cls, data: Any) -> Any:
        # The one section beyond the fields: that of the backend rig.backend names.
        if not isinstance(data, dict):
            return data
        plug_in = plug_in_backend(data)
        for key, value in data.items():
            if key in cls.model_fields:
                continue
            if key not in plug_in:
                raise ValueError(f"unknown key {key} (value {value!r})")
            if not isinstance(value, dict):
                raise ValueError(f"{key} = {value!r}: [{key}] is a section (a table of keys), not a value")
        return data

    @model_validator(mode="after")
    def _limits_within_the_sensors(self) -> "RigConfig":
        # A limit a sensor cannot measure can never trip: refuse it, naming both.
        sf, ch = self.safety, self.channels
        lo_gap = max(ch_lo for ch_lo, _ in (full_scale(getattr(ch, f"gap_{i}")) for i in range(1, 5)))
        hi_gap = min(ch_hi for _, ch_hi in (full_scale(getattr(ch, f"gap_{i}")) for i in range(1, 5)))
        checks = (
            ("safety.max_gap_m", sf.max_gap_m, "channels.gap_N", hi_gap, "m"),
            ("safety.max_supply_pressure_Pa", sf.max_supply_pressure_Pa, "channels.supply_pressure",
             full_scale(ch.supply_pressure)[1], "Pa"),
            ("safety.max_inflow_temperature_C", sf.max_inflow_temperature_C, "channels.inflow_temperature",
             full_scale(ch.inflow_temperature)[1], "degC"),
        )
        for key, limit, chan, top, unit in checks:
            if not limit < top:
                raise ValueError(f"{key} = {limit:g} {unit} is not below the full scale of {chan} ({top:g} {unit} at "
                                 f"its max_V): the sensor could never see it; lower the limit or re-range the channel")
        if not sf.min_gap_m > lo_gap:
            raise ValueError(f"safety.min_gap_m = {sf.min_gap_m:g} m is not above the bottom of channels.gap_N's range "
                             f"({lo_gap:g} m at min_V): the probes could never see it")
        sp = self.control.set_point_m
        if not sf.min_gap_m < sp < sf.max_gap_m:
            raise ValueError(f"control.set_point_m = {sp:g} m: allowed between safety.min_gap_m = {sf.min_gap_m:g} m "
                             f"and safety.max_gap_m = {sf.max_gap_m:g} m")
        return self

    def model_part(self) -> ModelConfig:
        """The film model's configuration (for the simulated rig)."""
        return ModelConfig(bearing=self.bearing, fluid=self.fluid, operating=self.operating, solver=self.solver)

    def backend_section(self) -> dict[str, Any]:
        """The section of the backend ``rig.backend`` names (built-in or plug-in; empty if absent)."""
        return dict(getattr(self, self.rig.backend, None) or {})


SECTIONS = tuple(RigConfig.model_fields)


def plug_in_backend(data: dict[str, Any], overrides: Iterable[str] = ()) -> tuple[str, ...]:
    """The name of the backend ``rig.backend`` selects in ``data`` (after ``overrides``) when
    it has no section of :class:`RigConfig`'s own (a plug-in), as a 1-tuple; else ``()``."""
    rig = data.get("rig")
    name = rig.get("backend") if isinstance(rig, dict) else None
    for item in overrides:
        key, sep, value = item.partition("=")
        if sep and key.strip() == "rig.backend":
            name = parse_value(value.strip())
    if isinstance(name, str) and name and name not in RigConfig.model_fields:
        return (name,)
    return ()


def full_scale(channel: Any) -> tuple[float, float]:
    """The SI range a channel can measure: its calibration at ``min_V`` and ``max_V`` (low, high)."""
    c = channel.as_coefficients()
    a, b = (sum(ck * v ** k for k, ck in enumerate(c)) for v in (channel.min_V, channel.max_V))
    return (min(a, b), max(a, b))


def load_rig_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> tuple[RigConfig, dict[str, Any]]:
    """The rig configuration (default: the packaged ``sim.toml``) with ``--set`` overrides.

    Returns the validated configuration and the plain dict it came from (what the run
    folder records as the exact configuration used).
    """
    data = read_config(path, "sim.toml")
    overrides = list(overrides)
    sections = SECTIONS + plug_in_backend(data, overrides)
    check_sections(data, sections, f"configuration file {path}" if path else "the default configuration")
    data = apply_overrides(data, overrides, sections)
    data = apply_calibration_files(data, Path(path).resolve().parent if path else None)
    data = _resolve_plant_file(data, Path(path).resolve().parent if path else None)
    cfg = validate(RigConfig, data)
    return cfg, cfg.model_dump(mode="json", exclude_none=True)  # type: ignore[return-value]


def _resolve_plant_file(data: dict[str, Any], base: Path | None) -> dict[str, Any]:
    """``control.observer.plant_file`` beside the configuration file if it is there (else as
    given), made absolute: the recorded configuration then says which file."""
    name = data.get("control", {}).get("observer", {}).get("plant_file")
    if not isinstance(name, str):
        return data
    p = Path(name).expanduser()
    if not p.is_absolute() and base is not None and (base / p).is_file():
        p = base / p
    out = dict(data)
    out["control"] = dict(out["control"])
    out["control"]["observer"] = {**out["control"]["observer"], "plant_file": str(p.resolve())}
    return out
