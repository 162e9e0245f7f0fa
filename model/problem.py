"""The discretised bearing: grid over one pad and the gap's depth profile."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.config import ModelConfig
from model.gap import bezier_depth, taper_depth
from model.reynolds import optimal_omega


@dataclass(frozen=True)
class Problem:
    """Grid and geometry of one pad, built once per configuration.

    Attributes:
        config: the model configuration.
        r: cell-centre radii, m, shape (n_r,).
        theta: cell-centre angles from the pad's leading edge, rad, shape (n_theta,).
        dr: radial cell size, m. dtheta: angular cell size, rad.
        depth: gap minus h0 at cell centres, m, shape (n_r, n_theta).
        area: cell areas r dr dtheta, m^2, shape (n_r, n_theta).
        omega_sor: SOR factor for this grid.
    """

    config: ModelConfig
    r: np.ndarray
    theta: np.ndarray
    dr: float
    dtheta: float
    depth: np.ndarray
    area: np.ndarray
    omega_sor: float

    @classmethod
    def from_config(cls, config: ModelConfig) -> "Problem":
        b, s = config.bearing, config.solver
        pad = b.pad_angle_rad
        dr = (b.r_out_m - b.r_in_m) / s.n_r
        dth = pad / s.n_theta
        r = b.r_in_m + (np.arange(s.n_r) + 0.5) * dr
        theta = (np.arange(s.n_theta) + 0.5) * dth
        rr, tt = np.meshgrid(r, theta, indexing="ij")
        if b.profile == "tapered_land":
            depth = taper_depth(rr, tt, b.taper_angle_deg, b.taper_fraction * pad)
        else:
            depth = bezier_depth(rr, tt, pad, b.taper_angle_deg, b.taper_fraction, b.bezier_points)
        area = rr * dr * dth
        grooved = b.pad_boundary == "groove"
        omega = s.sor_omega or optimal_omega(r, dr, dth, s.n_r, s.n_theta, grooved)
        for arr in (r, theta, depth, area):
            arr.setflags(write=False)
        return cls(config, r, theta, dr, dth, np.ascontiguousarray(depth), area, omega)

    @property
    def pads(self) -> int:
        return self.config.bearing.pads

    @property
    def chamber_area_m2(self) -> float:
        """Area of the central feeding chamber, pi R_in^2, m^2."""
        return self.config.bearing.chamber_area_m2

    @property
    def pad_area_m2(self) -> float:
        """Area of all pads together (the annulus), m^2."""
        return self.config.bearing.pad_area_m2

    def gap(self, film_thickness_m: float) -> np.ndarray:
        """Gap h at cell centres, m."""
        return film_thickness_m + self.depth
