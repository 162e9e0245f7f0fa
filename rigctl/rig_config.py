"""The rig configuration: every layer's sections composed into one file.

``model`` owns ``[bearing] [fluid] [operating] [solver]`` (the simulated rig's film),
``drivers`` owns ``[channels]`` and each backend's section (``[sim]``, ``[nidaqmx]``,
``[serial]``, ``[can]``, ``[replay]``); this module owns the application's:
``[rig]``, ``[control]``, ``[estimator]``, ``[safety]``, ``[loop]``, ``[recording]``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.base import SafeStateConfig
from drivers.channels import ChannelMapConfig
from model.config import BearingConfig, FluidConfig, OperatingConfig, SolverConfig, ModelConfig
from rigctl.calibration import apply_calibration_files
from rigctl.config import apply_overrides, read_config, validate
from rigctl.control.loop import DEFAULT_RATE_HZ, SET_POINT_MAX_M
from rigctl.control.safety import DEFAULTS as SAFETY

BACKEND_SECTIONS = ("sim", "nidaqmx", "serial", "can", "replay")
#: The safe state's keys: in the backend's section, since the rig drives it.
SAFE_STATE_KEYS = tuple(SafeStateConfig.model_fields)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RigSection(_Section):
    backend: str = Field("sim", description="backend name in the registry: sim, nidaqmx, serial, can, replay, or a plug-in")


class ControlSection(_Section):
    """PID on the gap error in millimetres, output the valve voltage (docs/control.md).

    The paper gives Kp 7.5, Ki 15, Kd 0.05 without units. Read per millimetre of gap
    error, with the servovalve's 10 kPa/V, they give a stable, well-damped loop on the
    paper's bearing (gain margin 13 dB, phase margin 112 deg at 99 um; docs/control.md);
    read per micrometre no valve gain that can supply the bearing is stable.
    """

    mode: Literal["active", "passive", "manual"] = Field("active", description="active = PID (the ATHB); passive = fixed valve voltage (the THB)")
    set_point_m: float = Field(99e-6, gt=0, le=SET_POINT_MAX_M, description="gap set point, m")
    ramp_rate_m_s: float | None = Field(None, gt=0, description="set point ramp, m/s (none = steps)")
    kp_V_per_mm: float = Field(7.5, ge=0, description="proportional gain, V per mm of gap error")
    ki_V_per_mm_s: float = Field(15.0, ge=0, description="integral gain, V per (mm s)")
    kd_V_s_per_mm: float = Field(0.05, ge=0, description="derivative gain, V s per mm")
    derivative_filter_s: float = Field(1e-3, ge=0, le=1, description="derivative low-pass time constant, s")
    anti_windup: Literal["clamp", "back_calculation"] = "clamp"
    passive_valve_voltage_V: float = Field(
        0.3, description="valve voltage in passive mode, V (0.3 V = 3 kPa with the sim's 10 kPa/V: the rotor floats at 99 um)"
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


class EstimatorSection(_Section):
    mode: Literal["sensor", "mean"] = Field("sensor", description="one chosen sensor (as on the paper's rig) or the plane-fit mean")
    sensor: int = Field(1, ge=1, le=4, description="the chosen gap sensor")
    probe_angles_deg: tuple[float, float, float, float] = (0.0, 90.0, 180.0, 270.0)
    probe_radius_m: float = Field(0.05, gt=0)
    stale_ticks: int = Field(200, ge=2, description="identical readings in a row that mark a sensor stale")
    disagreement_m: float = Field(50e-6, gt=0, description="distance from the others' median that marks a sensor unhealthy, m")


class SafetySection(_Section):
    """The safety monitor's limits (defaults: :data:`rigctl.control.safety.DEFAULTS`)."""

    min_gap_m: float = Field(SAFETY.min_gap_m, ge=0, description="trip below this gap, m")
    max_gap_m: float = Field(SAFETY.max_gap_m, gt=0, description="trip above this gap, m")
    max_supply_pressure_Pa: float = Field(SAFETY.max_supply_pressure_Pa, gt=0,
                                          description="trip above this supply pressure, Pa")
    min_healthy_sensors: int = Field(SAFETY.min_healthy_sensors, ge=1, le=4)
    max_consecutive_late: int = Field(SAFETY.max_consecutive_late, ge=1,
                                      description="late ticks in a row that trip the watchdog")
    limit_ticks: int = Field(SAFETY.limit_ticks, ge=1,
                             description="ticks a limit must be exceeded before it trips (debounce)")

    @model_validator(mode="after")
    def _order(self) -> "SafetySection":
        if not self.min_gap_m < self.max_gap_m:
            raise ValueError(f"safety.min_gap_m = {self.min_gap_m} must be below safety.max_gap_m = {self.max_gap_m}")
        return self


class LoopSection(_Section):
    rate_hz: float = Field(DEFAULT_RATE_HZ, ge=10, le=20000, description="loop rate, Hz")
    clock: Literal["real", "virtual"] = Field("real", description="real: wall-clock deadlines; virtual: as fast as possible")
    duration_s: float = Field(5.0, gt=0, le=7 * 86400, description="run length, s")
    wait: Literal["hybrid", "sleep", "spin"] = Field("hybrid", description="real clock: sleep then spin, sleep only, spin only")
    # 0.4 ms: the oversleep of a shared VM's timer reaches a few hundred microseconds at
    # p99; spinning through it halves the 2 kHz loop's p99 lateness (docs/benchmarks.md).
    spin_s: float = Field(4e-4, ge=0, le=0.01, description="hybrid wait: spin this long before each deadline, s")
    rt_priority: int | None = Field(None, ge=1, le=99, description="SCHED_FIFO priority (needs CAP_SYS_NICE); off by default")
    cpu_affinity: list[int] | None = Field(None, description="CPUs to pin the loop to; off by default")
    timer_slack_ns: int | None = Field(None, ge=1, description="timer slack for the loop thread, ns; off by default")
    settle_s: float = Field(0.5, ge=0, description="start of the steady-state summary figures, s")


class RecordingSection(_Section):
    root: str = Field("runs", description="folder that holds the run folders")
    name: str | None = Field(None, description="appended to the run folder's name")
    batch_interval_s: float = Field(0.05, gt=0, le=0.1, description="a batch reaches the disk at least this often, s")
    fsync_interval_s: float | None = Field(0.0, ge=0, description="fsync at most this often, s (0 = every batch)")


class SessionSection(_Section):
    """The operator's side of a session: its start, who runs it, the control socket, the verdict."""

    start: Literal["running", "armed"] = Field(
        "running", description="running: control from the first tick; armed: outputs held safe until a mode command")
    operator: str = Field("", description="who runs the session (recorded in the run folder)")
    rig: str = Field("", description="which rig (recorded in the run folder)")
    notes: str = Field("", description="free text recorded in the run folder")
    control_socket: bool = Field(True, description="serve control.sock (mode 0600) in the run folder")
    control_listen: str | None = Field(
        None, description="HOST:PORT: also listen for control commands on TCP (unauthenticated; off by default)")
    gap_tolerance_m: float = Field(
        5e-6, gt=0, description="the gap is held when its mean is within this of the set point, m")
    gap_peak_to_peak_max_m: float = Field(
        20e-6, gt=0, description="... and its steady peak-to-peak oscillation is at most this, m")
    missed_ticks_warn_fraction: float = Field(
        1e-3, ge=0, le=1, description="warn when more than this fraction of the deadlines were missed")

    @field_validator("control_listen")
    @classmethod
    def _listen(cls, v: str | None) -> str | None:
        if v is None:
            return v
        host, sep, port = v.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"control_listen = {v!r}: must be HOST:PORT, e.g. 127.0.0.1:7600")
        return v


class CalibrationSection(_Section):
    """Calibration files, one per sensor (rigctl.calibration), applied to ``[channels]``."""

    files: list[str] = Field(default_factory=list, description="calibration files (beside the configuration file first)")


class RigConfig(_Section):
    """The whole configuration of a session."""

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

    def model_part(self) -> ModelConfig:
        """The film model's configuration (for the simulated rig)."""
        return ModelConfig(bearing=self.bearing, fluid=self.fluid, operating=self.operating, solver=self.solver)

    def backend_section(self) -> dict[str, Any]:
        return dict(getattr(self, self.rig.backend, None) or {})


SECTIONS = tuple(RigConfig.model_fields)


def load_rig_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> tuple[RigConfig, dict[str, Any]]:
    """The rig configuration (default: the packaged ``sim.toml``) with ``--set`` overrides.

    Returns the validated configuration and the plain dict it came from (what the run
    folder records as the exact configuration used).
    """
    data = read_config(path, "sim.toml")
    data = apply_overrides(data, overrides, SECTIONS)
    data = apply_calibration_files(data, Path(path).resolve().parent if path else None)
    cfg = validate(RigConfig, data)
    return cfg, cfg.model_dump(mode="json", exclude_none=True)  # type: ignore[return-value]
