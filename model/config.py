"""Configuration schema of the film model (SI, units in the key names).

Sections ``[bearing]``, ``[fluid]``, ``[operating]``, ``[solver]``. Pressures are
gauge (relative to ambient). Unknown keys are errors; so are values outside
their physical range, with a message naming the key, the value and what is allowed.
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class BearingConfig(_Section):
    """Geometry of the tapered-land thrust hybrid bearing (one pad repeated ``pads`` times)."""

    r_in_m: float = Field(0.03, gt=0, description="inner radius (edge of the central feeding chamber), m")
    r_out_m: float = Field(0.06, gt=0, description="outer radius, m")
    pads: int = Field(6, ge=1, le=64, description="number of pads z_p")
    taper_angle_deg: float = Field(0.25, ge=0, lt=10, description="inclination of the taper, deg")
    taper_fraction: float = Field(
        0.5, ge=0, le=1, description="fraction of the pad's angular extent that is tapered"
    )
    pad_boundary: Literal["periodic", "groove"] = Field(
        "periodic", description="periodic pads (the paper) or radial grooves held at groove_pressure"
    )
    groove_pressure: Literal["ambient", "supply"] = Field(
        "ambient", description="pressure held in the radial grooves when pad_boundary = 'groove'"
    )
    profile: Literal["tapered_land", "bezier"] = Field("tapered_land", description="gap profile")
    bezier_points: list[tuple[float, float]] = Field(
        default_factory=lambda: [(0.0, 1.0), (0.25, 0.5), (0.5, 0.0), (1.0, 0.0)],
        description=(
            "Bezier control points (pad fraction 0..1, depth as a fraction of the taper depth "
            "r*tan(taper_angle)*taper_fraction*pad_angle) of the circumferential profile"
        ),
    )
    roughness_m: float = Field(0.4e-6, ge=0, description="composite RMS surface roughness, m")

    @property
    def chamber_area_m2(self) -> float:
        """Area of the central feeding chamber, pi R_in^2, m^2 (its pressure p_s pushes on the disk)."""
        return math.pi * self.r_in_m ** 2

    @property
    def pad_area_m2(self) -> float:
        """Area of all pads together (the annulus between R_in and R_out), m^2."""
        return math.pi * (self.r_out_m ** 2 - self.r_in_m ** 2)

    @model_validator(mode="after")
    def _radii(self) -> "BearingConfig":
        if self.r_in_m >= self.r_out_m:
            raise ValueError(
                f"bearing.r_in_m = {self.r_in_m} must be less than bearing.r_out_m = {self.r_out_m}"
            )
        return self

    @field_validator("bezier_points")
    @classmethod
    def _bezier(cls, pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
        if len(pts) < 2:
            raise ValueError(f"bearing.bezier_points needs at least 2 points, got {len(pts)}")
        xs = [p[0] for p in pts]
        if abs(xs[0]) > 1e-12 or abs(xs[-1] - 1.0) > 1e-12:
            raise ValueError(
                f"bearing.bezier_points must start at pad fraction 0 and end at 1, got {xs[0]} .. {xs[-1]}"
            )
        if any(b < a for a, b in zip(xs, xs[1:])):
            raise ValueError(f"bearing.bezier_points pad fractions must be non-decreasing, got {xs}")
        if any(p[1] < 0 for p in pts):
            raise ValueError("bearing.bezier_points depths must be >= 0")
        return pts

    @property
    def pad_angle_rad(self) -> float:
        """Angular extent of one pad, rad."""
        return 2.0 * math.pi / self.pads


class FluidConfig(_Section):
    """Lubricant. Defaults: water at 23 deg C."""

    viscosity_Pa_s: float = Field(0.933e-3, gt=0, le=10.0,
                                  description="viscosity at the supply temperature, Pa s (water 1e-3, heavy oils ~1)")
    density_kg_m3: float = Field(997.5, gt=0, description="density, kg/m^3")
    heat_capacity_J_per_kgK: float = Field(4181.0, gt=0, description="specific heat, J/(kg K)")
    viscosity_temperature_coeff_per_K: float = Field(
        0.022, ge=0, le=1, description="lambda in mu = mu0 exp(-lambda (T - Ts)), 1/K"
    )
    supply_temperature_C: float = Field(23.0, gt=-50, lt=300, description="supply temperature Ts, deg C")


class OperatingConfig(_Section):
    """Operating point. Defaults: the paper's case (a 100 um land film at 5 kPa, 500 rad/s),
    as in ``rigctl/defaults/paper.toml``."""

    speed_rad_s: float = Field(500.0, ge=0, le=1e5, description="shaft angular speed, rad/s")
    film_thickness_m: float = Field(100e-6, gt=0, le=0.01, description="land film thickness h0, m")
    supply_pressure_Pa: float = Field(5000.0, ge=-1e5, le=1e8, description="supply (chamber) pressure, gauge, Pa")
    ambient_pressure_Pa: float = Field(0.0, ge=-1e5, le=1e8, description="pressure at r_out, gauge, Pa")
    squeeze_velocity_m_s: float = Field(0.0, ge=-10, le=10, description="dh0/dt, m/s (positive opens the gap)")


class SolverConfig(_Section):
    """Discretisation and iteration controls."""

    n_r: int = Field(41, ge=11, le=2000, description="radial cells per pad")
    n_theta: int = Field(64, ge=16, le=4000, description="circumferential cells per pad")
    thermal: bool = Field(True, description="solve the energy equation (THD) or isoviscous")
    cavitation: Literal["full_film", "reynolds", "jfo"] = Field(
        "reynolds", description="cavitation model: none, the Reynolds condition, or mass-conserving JFO"
    )
    cavitation_pressure_Pa: float = Field(0.0, ge=-1.1e5, le=1e6, description="cavitation pressure, gauge, Pa")
    tolerance: float = Field(1e-5, gt=0, le=0.1, description="THD convergence: relative change of load")
    pressure_tolerance: float = Field(
        1e-8, gt=0, le=1e-3, description="Reynolds: largest pressure change in a sweep, relative"
    )
    max_iterations: int = Field(100, ge=1, le=10000, description="THD outer iterations")
    max_sweeps: int = Field(50000, ge=10, le=10**7, description="Reynolds sweeps per solve")
    sor_omega: float | None = Field(None, gt=0, lt=2, description="over-relaxation factor (auto if unset)")
    thermal_relaxation: float = Field(0.8, gt=0, le=1, description="under-relaxation of temperature")
    carry_over: float = Field(
        0.9,
        ge=0,
        le=1,
        description=(
            "fraction of the temperature rise carried across a pad boundary; the rest mixes with "
            "supply-temperature fluid (1 = strict periodicity, ill-posed where streamlines close)"
        ),
    )


class ModelConfig(_Section):
    """The whole film-model configuration."""

    bearing: BearingConfig = Field(default_factory=BearingConfig)
    fluid: FluidConfig = Field(default_factory=FluidConfig)
    operating: OperatingConfig = Field(default_factory=OperatingConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)

    @model_validator(mode="after")
    def _grid_resolves_taper(self) -> "ModelConfig":
        b, s = self.bearing, self.solver
        if b.profile == "tapered_land" and 0 < b.taper_fraction < 1:
            cells = b.taper_fraction * s.n_theta
            if cells < 4 or (1 - b.taper_fraction) * s.n_theta < 2:
                raise ValueError(
                    f"solver.n_theta = {s.n_theta} is too coarse for bearing.taper_fraction = "
                    f"{b.taper_fraction}: the taper needs at least 4 cells and the land 2 "
                    f"(n_theta >= {math.ceil(max(4 / b.taper_fraction, 2 / (1 - b.taper_fraction)))})"
                )
        return self
