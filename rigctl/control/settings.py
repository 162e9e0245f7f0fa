"""The schemas of the tick's settings: the gap estimator's and the interlocks' (one source).

The rig configuration's ``[estimator]`` and ``[safety]`` sections are these models
(:mod:`rigctl.config.rig`), and :class:`~rigctl.control.estimate.GapEstimator` and
:class:`~rigctl.control.safety.SafetyMonitor` validate their arguments through them, so
a default or an allowed range is written once. A bad value raises
``pydantic.ValidationError`` (a ``ValueError``) naming the key.
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*")
    @classmethod
    def _finite(cls, v: object) -> object:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{v!r}: must be a finite number")
        return v


class EstimatorSettings(_Settings):
    """The gap estimator (section ``[estimator]``; lengths m)."""

    mode: Literal["sensor", "mean"] = Field(
        "mean", description="the plane-fit mean of the healthy probes (runout cancels) or one chosen sensor (the paper's rig)")
    sensor: int = Field(1, ge=1, le=4, description="the chosen gap sensor")
    probe_angles_deg: tuple[float, float, float, float] = Field(
        (0.0, 90.0, 180.0, 270.0), description="angles of probes 1..4 from x towards y, deg")
    probe_radius_m: float = Field(0.05, gt=0, lt=10, description="radius of the probes' circle, m")
    stale_ticks: int = Field(200, ge=0, description="identical readings in a row that mark a probe stuck (0 = off)")
    disagreement_m: float | None = Field(
        50e-6, gt=0, description="distance from the others' median that marks a probe unhealthy, m (none = off)")
    drift_m: float | None = Field(10e-6, gt=0, description="drift against the others that votes a probe out, m (none = off)")
    drift_tau_s: float = Field(0.1, gt=0, le=100, description="low-pass time constant of the drift detector, s")
    blend_s: float = Field(
        0.2, ge=0, le=100, description="a change of the probes the gap comes from (a vote-out, a fallback, a probe back) "
        "is blended in over this time constant instead of stepping the estimate, s (0 = step)")

    @model_validator(mode="after")
    def _stale(self) -> "EstimatorSettings":
        if self.stale_ticks == 1:
            raise ValueError("estimator.stale_ticks = 1: allowed 0 (off) or >= 2")
        return self


class SafetySettings(_Settings):
    """The interlocks' limits (section ``[safety]``; SI)."""

    min_gap_m: float = Field(5e-6, gt=0, description="trip below this gap, m")
    max_gap_m: float = Field(400e-6, gt=0, description="trip above this gap, m")
    # Below the default pressure transducer's 100 kPa full scale: a limit the sensor
    # cannot see could never trip.
    max_supply_pressure_Pa: float = Field(90e3, gt=0, description="trip above this supply pressure, Pa")
    max_inflow_temperature_C: float = Field(60.0, description="trip above this inflow temperature, degC")
    min_healthy_sensors: int = Field(2, ge=1, le=4, description="fewest healthy gap probes")
    max_consecutive_late: int = Field(
        50, ge=0, description="deadlines missed (or ticks late) in a row that trip the watchdog (0 = off)")
    # 10 ms: the control law rides through a 5 ms stall with no loss (the observer predicts
    # through the missed slots); a command held 10 ms at the load's peak rate triples the
    # gap's oscillation (docs/safety.md, "The stall trip").
    max_stall_s: float = Field(
        0.01, ge=0, le=1, description="trip when the loop stands still this long beyond its period between two "
                                      "ticks, s (0 = off)")
    late_threshold_s: float | None = Field(None, gt=0, description="a tick later than this counts as late, s (none: only missed deadlines)")
    limit_ticks: int = Field(3, ge=1, description="ticks a limit must be exceeded before it trips (debounce)")
    max_failed_reads: int = Field(3, ge=1, description="failed reads in a row that trip")
    min_running_pressure_Pa: float = Field(
        500.0, ge=0, description="pump lost: pressure below this while the valve asks for twice it, Pa (0 = off)")
    pump_grace_s: float = Field(0.1, ge=0, le=60, description="how long the pressure may stay low before 'pump lost', s")
    warn_gap_margin_m: float = Field(5e-6, ge=0, description="warning band inside the gap limits, m")
    warn_pressure_fraction: float = Field(0.9, gt=0, le=1, description="warning above this fraction of max_supply_pressure_Pa")
    oscillation: Literal["trip", "passive", "off"] = Field(
        "trip", description="a law that limit-cycles or oscillates: trip, fall back to the passive bearing, or off "
                            "(rigctl.control.oscillation)")
    oscillation_window_s: float = Field(0.1, gt=0, le=10, description="averaging time of the oscillation figures, s")
    oscillation_limit_fraction: float = Field(
        0.3, gt=0, le=1, description="limit cycle: the valve command at a limit at least this fraction of the time ...")
    oscillation_limit_entries_per_s: float = Field(40.0, gt=0, description="... and entering it this often, 1/s")
    oscillation_gap_rms_m: float = Field(2e-6, gt=0, description="gap band oscillation: rms of the gap above "
                                                                  "oscillation_band_Hz, m")
    oscillation_band_Hz: float = Field(100.0, gt=0, description="corner of that band, Hz (above the load's lines)")

    @model_validator(mode="after")
    def _order(self) -> "SafetySettings":
        if not self.min_gap_m < self.max_gap_m:
            raise ValueError(f"safety.min_gap_m = {self.min_gap_m} must be below safety.max_gap_m = {self.max_gap_m}")
        if not self.warn_gap_margin_m < 0.5 * (self.max_gap_m - self.min_gap_m):
            raise ValueError(f"safety.warn_gap_margin_m = {self.warn_gap_margin_m}: allowed below half of "
                             f"max_gap_m - min_gap_m = {self.max_gap_m - self.min_gap_m}")
        return self
