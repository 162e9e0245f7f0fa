"""Figures: the film's pressure and temperature maps over the whole bearing (the paper's Fig. 4).

Drawn on :class:`matplotlib.figure.Figure` directly: no pyplot state, no GUI backend.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from model import Problem, SolveResult


def film_maps(problem: Problem, result: SolveResult, out_dir: str | Path) -> list[Path]:
    """Write ``pressure.png`` and ``temperature.png`` (all pads, polar) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    b = problem.config.bearing
    z = b.pads
    pad = b.pad_angle_rad
    n_t = problem.theta.size
    r_edges = b.r_in_m + np.arange(problem.r.size + 1) * problem.dr
    paths = []
    for field, label, name, cmap in (
        (result.pressure_Pa / 1e3, "pressure, kPa (gauge)", "pressure.png", "viridis"),
        (result.temperature_C, "temperature, deg C", "temperature.png", "inferno"),
    ):
        fig = Figure(figsize=(6, 5.2))
        ax = fig.add_subplot(projection="polar")
        vmin, vmax = float(field.min()), float(field.max())
        for k in range(z):
            th = np.arange(n_t + 1) * problem.dtheta + k * pad
            mesh = ax.pcolormesh(th, r_edges, field, cmap=cmap, vmin=vmin, vmax=vmax, shading="flat")
        ax.set_ylim(0, b.r_out_m)
        ax.set_yticklabels([])
        ax.set_title(
            f"{label}\nh0 = {result.film_thickness_m * 1e6:.1f} um, p_s = {result.supply_pressure_Pa / 1e3:.2f} kPa, "
            f"{result.speed_rad_s:.0f} rad/s (runner turns counter-clockwise)",
            fontsize=9,
        )
        fig.colorbar(mesh, ax=ax, label=label, shrink=0.8)
        path = out / name
        fig.savefig(path, dpi=120, bbox_inches="tight")
        paths.append(path)
    return paths
