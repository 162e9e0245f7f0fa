"""Gap profiles h(r, theta, t) = h0(t) + depth(r, theta).

Conventions (see docs/model.md): the runner (thrust disk) turns in +theta. Each pad
starts (theta = 0, its leading edge) with the taper, whose depth falls linearly with
arc length to zero at ``theta_t = taper_fraction * pad_angle``; the flat land at h0
follows up to the trailing edge. The depth at the leading edge is
``r * tan(alpha) * theta_t``: the surface is inclined by alpha along the arc, so the
depth grows with radius. At the pad boundary the gap steps from h0 back up to the
full taper depth.

The Bezier profile scales the same maximum depth by a Bezier curve through control
points (pad fraction, depth fraction), as the paper models the measured profile.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def taper_depth(r: np.ndarray, theta: np.ndarray, taper_angle_deg: float, theta_taper: float) -> np.ndarray:
    """Depth of the tapered land below the land plane, m.

    Args:
        r: radii, m (broadcast against ``theta``).
        theta: angle from the pad's leading edge, rad.
        taper_angle_deg: inclination alpha of the taper, deg.
        theta_taper: angular extent of the taper, rad.
    """
    t = math.tan(math.radians(taper_angle_deg))
    return np.where(theta < theta_taper, r * t * (theta_taper - theta), 0.0)


def bezier_curve(points: Sequence[tuple[float, float]], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Point of the Bezier curve with the given control points at parameters ``t`` (0..1)."""
    pts = np.asarray(points, dtype=float)
    n = len(pts) - 1
    t = np.asarray(t, dtype=float)[..., None]
    k = np.arange(n + 1)
    binom = np.array([math.comb(n, int(i)) for i in k], dtype=float)
    basis = binom * t**k * (1.0 - t) ** (n - k)
    xy = basis @ pts
    return xy[..., 0], xy[..., 1]


def bezier_depth_fraction(points: Sequence[tuple[float, float]], x: np.ndarray) -> np.ndarray:
    """Depth fraction of the Bezier profile at pad fractions ``x`` (0..1).

    The curve is parametric; x(t) is monotonic for non-decreasing control abscissae,
    so it is inverted by bisection (60 halvings: exact to double precision).
    """
    x = np.asarray(x, dtype=float)
    lo = np.zeros_like(x)
    hi = np.ones_like(x)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        xm, _ = bezier_curve(points, mid)
        below = xm < x
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    _, y = bezier_curve(points, 0.5 * (lo + hi))
    return y


def bezier_depth(
    r: np.ndarray,
    theta: np.ndarray,
    pad_angle: float,
    taper_angle_deg: float,
    taper_fraction: float,
    points: Sequence[tuple[float, float]],
) -> np.ndarray:
    """Depth of a Bezier profile, m: the curve's depth fraction times the taper's leading-edge depth."""
    full = r * math.tan(math.radians(taper_angle_deg)) * taper_fraction * pad_angle
    return full * bezier_depth_fraction(points, theta / pad_angle)
