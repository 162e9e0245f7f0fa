"""The film's pressure and temperature fields of one pad drawn at their physical size.

Each field is a sector of points at the cell centres, in millimetres (x = r cos theta,
y = r sin theta, so the pad has its real shape and size), coloured by value, with a
colour scale beside it (its ends labelled with the values and unit) and a 10 mm scale
bar. The raw field also goes out as a tensor (``film/pressure_kPa``, ``film/temperature_C``)
for anyone who wants the numbers.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
import rerun as rr
from matplotlib import colormaps

from model import Problem

#: (entity root, display name, unit) of the two fields.
PRESSURE_MAP = "film/pressure_map"
TEMPERATURE_MAP = "film/temperature_map"
_SCALE_POINTS = 48


class PadGeometry:
    """Cell centres of one pad (m, rad) from the film model's configuration."""

    def __init__(self, model_config: Any) -> None:
        problem = Problem.from_config(model_config)
        self.r_m = np.asarray(problem.r)
        self.theta_rad = np.asarray(problem.theta)
        rr_, tt = np.meshgrid(self.r_m, self.theta_rad, indexing="ij")
        # y negated: the viewer's 2D y axis points down, the pad is drawn as seen from above.
        self.xy_mm = np.column_stack([(rr_ * np.cos(tt)).ravel(), -(rr_ * np.sin(tt)).ravel()]) * 1e3
        dr = float(self.r_m[1] - self.r_m[0]) if len(self.r_m) > 1 else 1e-3
        dth = float(self.theta_rad[1] - self.theta_rad[0]) if len(self.theta_rad) > 1 else 0.01
        self.radius_mm = 0.6 * min(dr, float(self.r_m.max()) * dth) * 1e3
        self.x_max_mm = float(self.xy_mm[:, 0].max())
        self.y_min_mm = float(self.xy_mm[:, 1].min())

    def bounds_mm(self) -> tuple[list[float], list[float]]:
        """x and y ranges that hold the pad, its colour scale and its scale bar, mm."""
        r_in = float(self.r_m.min()) * 1e3
        x0 = min(float(self.xy_mm[:, 0].min()), r_in * float(np.cos(self.theta_rad.max()))) - 5.0
        return [x0, self.x_max_mm + 24.0], [self.y_min_mm - 5.0, 8.0]


def _colours(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    span = hi - lo if hi > lo else 1.0
    rgba = colormaps["viridis"](np.clip((values - lo) / span, 0.0, 1.0))
    return (rgba[:, :3] * 255).astype(np.uint8)


def prepare_maps(geometry: PadGeometry) -> None:
    """Build each kind of thing :func:`send_map` and the film tensors log, once, logging
    nothing: their first use loads the colour map and rerun's archetype code, tens of
    milliseconds holding the GIL, which a real-clock loop waiting for it at a deadline would
    lose (at 2 kHz that alone destabilised the gap). The live view calls this before the
    session's clock starts."""
    field = np.linspace(0.0, 1.0, geometry.xy_mm.shape[0])
    rr.Points2D(geometry.xy_mm, colors=_colours(field, 0.0, 1.0), radii=geometry.radius_mm)
    rr.Points2D([[0.0, 0.0], [1.0, 1.0]], colors=[220, 220, 220], radii=0.05, labels=["a", "b"], show_labels=True)
    rr.LineStrips2D([[[0.0, 4.0], [10.0, 4.0]]], labels=["10 mm"], radii=0.3, colors=[200, 200, 200],
                    show_labels=True)
    rr.Tensor(np.zeros((2, 2), dtype=np.float32), dim_names=["radius", "angle"])


def send_map(rec: Any, root: str, geometry: PadGeometry, field: np.ndarray, unit: str) -> None:
    """Log one field (n_r x n_theta, in ``unit``) under ``root``: the pad, its scale, a 10 mm bar."""
    values = np.asarray(field, dtype=np.float64).ravel()
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    rec.log(f"{root}/pad", rr.Points2D(geometry.xy_mm, colors=_colours(values, lo, hi), radii=geometry.radius_mm))
    time.sleep(0)  # the GIL to a real-clock loop between entities
    x = geometry.x_max_mm + 6.0
    y = np.linspace(0.0, geometry.y_min_mm, _SCALE_POINTS)  # low values at the bottom (y = 0)
    rec.log(f"{root}/scale", rr.Points2D(np.column_stack([np.full(_SCALE_POINTS, x), y]),
                                         colors=_colours(np.linspace(lo, hi, _SCALE_POINTS), lo, hi), radii=1.2))
    time.sleep(0)  # the GIL to a real-clock loop between entities
    # The scale's ends labelled in light grey (a label takes its point's colour: the dark
    # end of the colour map would hide its own value).
    rec.log(f"{root}/scale_ends", rr.Points2D([[x + 3.0, y[0]], [x + 3.0, y[-1]]], colors=[220, 220, 220],
                                              radii=0.05, labels=[f"{lo:.3g} {unit}", f"{hi:.3g} {unit}"],
                                              show_labels=True))
    time.sleep(0)  # the GIL to a real-clock loop between entities
    x0 = float(geometry.xy_mm[:, 0].min())
    rec.log(f"{root}/size", rr.LineStrips2D([[[x0, 4.0], [x0 + 10.0, 4.0]]], labels=["10 mm"], radii=0.3,
                                            colors=[200, 200, 200], show_labels=True))
