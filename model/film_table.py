"""The film force at loop speed: a table built from the full film solver.

The simulated rig's RK4 integrator needs the axial film force several times per
substep, thousands of times per simulated second; one solve of :mod:`model` takes
milliseconds. So the force (and the friction power loss) is tabulated once over the
operating envelope and interpolated by a tricubic spline in a numba kernel.

Axes (all uniform in their own coordinate):

* ``x = ln h``: land film thickness h, log-spaced over ``[h_min_m, h_max_m]``;
* ``y = asinh(p_s / p0)``: supply (chamber) pressure, gauge, over
  ``[0, supply_pressure_max_Pa]``, nodes crowded below ``p0 = pressure_scale_Pa``
  where the film's cavitated zone closes as p_s rises (a sharp bend of F(p_s) on
  thick films);
* ``z = asinh(hdot / v0(h))``: squeeze velocity hdot (positive opens the gap),
  with the squeeze scale ``v0(h) = kappa * h * omega_s`` (``kappa =
  squeeze_scale_fraction``) (``omega_s`` the shaft speed, at
  least ``min_squeeze_scale_rad_s``). The film's response to squeezing depends on
  hdot relative to the Couette velocity scale h*omega (cavitation sets in at
  opening speeds of order h*omega/4), so scaling by it puts the nonlinearity at the
  same z at every h and the same number of points resolves it everywhere. The z
  range covers ``|hdot| <= squeeze_velocity_max_m_s`` at h_min and more at larger h.

Values (built by :func:`model.table_build.build_table`): at each (h, p_s) one THD
solve at hdot = 0 (warm-started from the previous h), then one frozen-viscosity
solve per hdot node: the film's temperature cannot follow the rotor's vibration,
the same convention as :func:`model.stiffness_damping`.

Interpolation: a uniform cubic B-spline per axis with not-a-knot ends (C2, fourth
order), tensor product over the three axes, 64 coefficients per evaluation.
Outside the table:

* ``p_s < 0``: clamped to 0; ``p_s > max``: linear extrapolation (the force is
  nearly linear in p_s: hydrostatic part exactly);
* ``hdot`` closing faster than the table: linear in hdot with the end slope (a
  fully flooded squeeze film is linear in hdot); opening faster: clamped (the
  film cavitates and the force saturates);
* ``h < h_min``: linear in h with the end slope (C1); the simulated rig's contact
  model takes over below its contact gap;
* ``h > h_max``: the excess over the hydrostatic force ``F_hs(p_s)`` decays like
  ``(h_max/h)^2`` (the hydrodynamic force of a film scales as 1/h^2), power loss
  like ``h_max/h`` (Couette shear).

A table is named by :func:`table_key`, a hash of everything that changes the force
(bearing, fluid, solver sections, ambient pressure, speed, the table's spec and
:data:`FORMAT_VERSION`); :mod:`drivers.film_cache` keeps built tables on disk by it.
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.optimize import brentq

from model.config import ModelConfig
from model.spline import (KIND_POWER, N_PARAMS, P_DX, P_DY, P_DZ, P_HMAX, P_HMIN, P_HS0, P_HS1, P_KIND, P_OMEGA_S,
                          P_P0, P_PMAX, P_X0, P_Y0, P_Z0, spline3, spline3_value, spline_coefficients)

#: Bump when the table's layout or the way it is built changes (invalidates caches).
FORMAT_VERSION = 3

ProgressCallback = Callable[[int, int], None]


class FilmTableSpec(BaseModel):
    """Axes of the film table (keys carry their unit).

    Build cost is about ``n_h * n_p`` THD solves plus ``n_h * n_p * (n_v - 1)``
    frozen-viscosity solves.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    h_min_m: float = Field(5e-6, gt=0, le=1e-3, description="thinnest film of the table, m")
    h_max_m: float = Field(1e-3, gt=0, le=1e-2, description="thickest film of the table, m")
    n_h: int = Field(21, ge=4, le=400, description="film thickness nodes (log-spaced)")
    supply_pressure_max_Pa: float = Field(
        100e3, gt=0, le=1e8, description="largest supply pressure of the table, gauge, Pa (the valve's 10 V)"
    )
    n_p: int = Field(15, ge=4, le=200, description="supply pressure nodes (uniform in asinh(p_s/pressure_scale_Pa))")
    pressure_scale_Pa: float = Field(
        5000.0, gt=0, description="p0 of the pressure axis y = asinh(p_s/p0): nodes crowd below p0, Pa"
    )
    squeeze_velocity_max_m_s: float = Field(
        0.05, gt=0, le=10, description="|hdot| covered at h_min (more at larger h), m/s"
    )
    n_v: int = Field(33, ge=5, le=201, description="squeeze velocity nodes (odd: includes 0)")
    squeeze_scale_fraction: float = Field(
        0.1, gt=0, le=10, description="kappa in the squeeze scale v0 = kappa * h * omega_s (dimensionless)"
    )
    min_squeeze_scale_rad_s: float = Field(
        50.0, gt=0, description="floor of omega_s in the squeeze scale v0 = h * omega_s, rad/s"
    )
    thermal: bool = Field(True, description="THD solves at hdot = 0 (false: isoviscous)")
    squeeze_pressure_tolerance: float = Field(
        1e-6, gt=0, le=1e-3,
        description="Reynolds tolerance of the frozen-viscosity squeeze solves: largest pressure change in a "
                    "sweep, relative (the default table's values then lie within 5e-5 of solves at the solver's "
                    "1e-8, inside the THD solve's own 1e-5 and far inside the interpolation error; docs/sim.md)",
    )

    @model_validator(mode="after")
    def _check(self) -> "FilmTableSpec":
        if not self.h_min_m < self.h_max_m:
            raise ValueError(
                f"table.h_min_m = {self.h_min_m} m must be below table.h_max_m = {self.h_max_m} m"
            )
        if self.n_v % 2 == 0:
            raise ValueError(f"table.n_v = {self.n_v} must be odd (the table includes hdot = 0)")
        return self

    @classmethod
    def quick(cls, **overrides: Any) -> "FilmTableSpec":
        """A coarse spec for tests: seconds to build on a coarse model grid."""
        base: dict[str, Any] = dict(n_h=12, n_p=5, n_v=15, h_min_m=8e-6, h_max_m=1e-3)
        base.update(overrides)
        return cls(**base)


def table_key(model_config: ModelConfig, spec: FilmTableSpec, speed_rad_s: float | None = None) -> str:
    """Hash (hex) of everything that changes the tabulated force: a table's identity
    (the file cache in :mod:`drivers.film_cache` names and checks its files by it)."""
    speed = model_config.operating.speed_rad_s if speed_rad_s is None else float(speed_rad_s)
    payload = {
        "format": FORMAT_VERSION,
        # Roughness only sets the film parameter (no flow factors are applied): it does
        # not change the force, so a roughness sweep shares one table.
        "bearing": model_config.bearing.model_dump(mode="json", exclude={"roughness_m"}),
        "fluid": model_config.fluid.model_dump(mode="json"),
        "solver": model_config.solver.model_dump(mode="json"),
        "ambient_pressure_Pa": model_config.operating.ambient_pressure_Pa,
        "speed_rad_s": speed,
        "spec": spec.model_dump(mode="json"),
    }
    text = json.dumps(payload, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


@njit(cache=True)
def film_value(c: np.ndarray, par: np.ndarray, h: float, p: float, hdot: float) -> float:
    """Tabulated quantity at (h m, p_s Pa, hdot m/s): :func:`film_eval` without the slopes.

    Inside the table it takes the cheap value-only path; outside it falls back to
    :func:`film_eval` (the extrapolations need the slopes).
    """
    if h < par[P_HMIN] or h > par[P_HMAX] or p < 0.0 or p > par[P_PMAX]:
        return film_eval(c, par, h, p, hdot)[0]
    z = math.asinh(hdot / (h * par[P_OMEGA_S]))
    if z < par[P_Z0] or z > -par[P_Z0]:
        return film_eval(c, par, h, p, hdot)[0]
    return spline3_value(c, par, math.log(h), math.asinh(p / par[P_P0]), z)


@njit(cache=True)
def film_eval(c: np.ndarray, par: np.ndarray, h: float, p: float, hdot: float) -> tuple[float, float, float]:
    """Tabulated quantity at (h m, p_s Pa, hdot m/s) with its slopes dQ/dh and dQ/dhdot.

    Applies the extrapolation rules of the module docstring; for the force table
    (``par[P_HS0..1]`` the hydrostatic line) ``Q`` is in N, slopes in N/m and N s/m.
    """
    h_min = par[P_HMIN]
    h_max = par[P_HMAX]
    hq = h
    if hq < h_min:
        hq = h_min
    elif hq > h_max:
        hq = h_max
    x = math.log(hq)
    pq = p
    if pq < 0.0:
        pq = 0.0
    elif pq > par[P_PMAX]:
        pq = par[P_PMAX]
    v0 = hq * par[P_OMEGA_S]
    z = math.asinh(hdot / v0)
    z_max = -par[P_Z0]
    zq = z
    if zq > z_max:
        zq = z_max
    elif zq < -z_max:
        zq = -z_max
    p0 = par[P_P0]
    f, fx, fy, fz = spline3(c, par, x, math.asinh(pq / p0), zq)
    fy = fy / math.sqrt(p0 * p0 + pq * pq)  # dF/dp_s
    # dz/dhdot at the evaluated point.
    hdot_q = v0 * math.sinh(zq)
    dz_dv = 1.0 / math.sqrt(v0 * v0 + hdot_q * hdot_q)
    f_v = fz * dz_dv
    if z < -z_max:  # closing faster than tabulated: linear in hdot (flooded squeeze film)
        f += f_v * (hdot - hdot_q)
    elif z > z_max:  # opening faster: the film has cavitated, the force saturates
        f_v = 0.0
    if p > par[P_PMAX]:
        f += fy * (p - par[P_PMAX])
    # dQ/dh at fixed hdot: through x = ln h and through z (v0 depends on h).
    f_h = (fx - fz * (hdot_q * dz_dv)) / hq
    if h < h_min:
        f_h = fx / h_min  # v0 is frozen at h_min below the table
        f += f_h * (h - h_min)
    elif h > h_max:
        f_hs = par[P_HS0] + par[P_HS1] * p
        r = h_max / h
        if par[P_KIND] == KIND_POWER:
            # Power loss table (no hydrostatic part): Couette shear ~ 1/h.
            f_h = -f * r / h
            f = f * r
        else:
            f_h = -2.0 * (f - f_hs) * r * r / h
            f = f_hs + (f - f_hs) * r * r
            f_v = f_v * r * r
    return f, f_h, f_v


# --- the table ----------------------------------------------------------------

class NoSupplyPressure(ValueError):
    """No supply pressure in ``[0, p_max_Pa]`` carries ``load_N`` at gap ``h_m``.

    ``force_at_zero_N`` above the load: the film alone carries more at 0 Pa (the gap
    is too small for the load); ``force_at_max_N`` below it: even ``p_max_Pa`` is not
    enough (the gap is too large).
    """

    def __init__(self, load_N: float, h_m: float, p_max_Pa: float, force_at_zero_N: float,
                 force_at_max_N: float) -> None:
        self.load_N, self.h_m, self.p_max_Pa = load_N, h_m, p_max_Pa
        self.force_at_zero_N, self.force_at_max_N = force_at_zero_N, force_at_max_N
        self.too_much_at_zero = force_at_zero_N > load_N
        super().__init__(f"no supply pressure in 0 .. {p_max_Pa:g} Pa carries {load_N:.4g} N at {h_m * 1e6:g} um "
                         f"(the film carries {force_at_zero_N:.4g} .. {force_at_max_N:.4g} N there)")


@dataclass
class FilmTable:
    """Tabulated film force and friction power loss over (h, p_s, hdot).

    Attributes:
        spec: the axes.
        key: the cache key (hex).
        h_m, supply_pressure_Pa, z: the nodes of the three axes (z = asinh(hdot/v0(h))).
        force_N, power_loss_W: the tabulated values, shape (n_h, n_p, n_v).
        max_temperature_C: THD peak temperature at hdot = 0, shape (n_h, n_p).
        force_coef, power_coef: spline coefficients, shape (n_h+2, n_p+2, n_v+2).
        force_par, power_par: parameter vectors of the kernels.
        built: True when this object was built (not loaded from the cache).
        build_time_s: wall time of the build (as recorded in the cache).
        path: the cache file, or None.
    """

    spec: FilmTableSpec
    key: str
    speed_rad_s: float
    h_m: np.ndarray
    supply_pressure_Pa: np.ndarray
    z: np.ndarray
    force_N: np.ndarray
    power_loss_W: np.ndarray
    max_temperature_C: np.ndarray
    hydrostatic_N: tuple[float, float]
    omega_s: float
    built: bool = False
    build_time_s: float = 0.0
    not_converged: int = 0
    path: Path | None = None

    def __post_init__(self) -> None:
        self.force_coef = spline_coefficients(self.force_N)
        self.power_coef = spline_coefficients(self.power_loss_W)
        x = np.log(self.h_m)
        base = np.zeros(N_PARAMS)
        base[P_X0] = x[0]
        base[P_DX] = (x[-1] - x[0]) / (x.size - 1)
        y = np.arcsinh(self.supply_pressure_Pa / self.spec.pressure_scale_Pa)
        base[P_Y0] = y[0]
        base[P_DY] = (y[-1] - y[0]) / (y.size - 1)
        base[P_P0] = self.spec.pressure_scale_Pa
        base[P_Z0] = self.z[0]
        base[P_DZ] = (self.z[-1] - self.z[0]) / (self.z.size - 1)
        base[P_HMIN] = self.h_m[0]
        base[P_HMAX] = self.h_m[-1]
        base[P_PMAX] = self.supply_pressure_Pa[-1]
        base[P_OMEGA_S] = self.omega_s
        self.power_par = base.copy()
        self.power_par[P_KIND] = KIND_POWER
        base[P_HS0], base[P_HS1] = self.hydrostatic_N
        self.force_par = base

    # Scalar evaluation (Python callers; the rig calls film_eval from numba directly).
    def force(self, h_m: float, supply_pressure_Pa: float, squeeze_velocity_m_s: float = 0.0) -> float:
        """Axial film force on the rotor (pads + chamber), N."""
        return film_eval(self.force_coef, self.force_par, float(h_m), float(supply_pressure_Pa),
                         float(squeeze_velocity_m_s))[0]

    def force_and_slopes(self, h_m: float, supply_pressure_Pa: float, squeeze_velocity_m_s: float = 0.0
                         ) -> tuple[float, float, float]:
        """Force N, dF/dh N/m and dF/dhdot N s/m (stiffness K = -dF/dh, damping B = -dF/dhdot)."""
        return film_eval(self.force_coef, self.force_par, float(h_m), float(supply_pressure_Pa),
                         float(squeeze_velocity_m_s))

    def power_loss(self, h_m: float, supply_pressure_Pa: float, squeeze_velocity_m_s: float = 0.0) -> float:
        """Friction power loss, W."""
        return film_eval(self.power_coef, self.power_par, float(h_m), float(supply_pressure_Pa),
                         float(squeeze_velocity_m_s))[0]

    def force_array(self, h_m: np.ndarray, supply_pressure_Pa: np.ndarray, squeeze_velocity_m_s: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`force` (broadcasting), N."""
        h, p, v = np.broadcast_arrays(np.asarray(h_m, float), np.asarray(supply_pressure_Pa, float),
                                      np.asarray(squeeze_velocity_m_s, float))
        return _eval_many(self.force_coef, self.force_par, h.ravel(), p.ravel(), v.ravel()).reshape(h.shape)

    def supply_pressure(self, load_N: float, h_m: float, p_max_Pa: float, chamber_off_m2: float = 0.0) -> float:
        """The supply pressure (gauge, Pa) at which the film carries ``load_N`` at gap ``h_m`` at rest.

        ``chamber_off_m2``: a chamber area whose force ``chamber_off_m2 * p_s`` does not act
        (the simulated rig's ``chamber_force = false``), m^2. The force rises with p_s, so
        Brent's method on ``[0, p_max_Pa]`` finds the one root. Raises
        :class:`NoSupplyPressure` when none in that range carries the load.
        """
        def force(p: float) -> float:
            return self.force(h_m, p) - chamber_off_m2 * p

        f0, f1 = force(0.0), force(p_max_Pa)
        if f0 > load_N or f1 < load_N:
            raise NoSupplyPressure(load_N, h_m, p_max_Pa, f0, f1)
        return float(brentq(lambda p: force(p) - load_N, 0.0, p_max_Pa, xtol=1e-6, rtol=1e-12))

    def equilibrium_gap(self, load_N: float, supply_pressure_Pa: float) -> float:
        """The film thickness at rest (hdot = 0) whose film force equals ``load_N``, m.

        Bisection in ln h over [h_min/10, 100 h_max]. Raises ValueError when the
        hydrostatic force alone exceeds the load (the rotor would lift off).
        """
        lo, hi = math.log(self.h_m[0] / 10), math.log(self.h_m[-1] * 100)
        g = lambda x: self.force(math.exp(x), supply_pressure_Pa) - load_N  # noqa: E731
        if g(hi) > 0:
            raise ValueError(
                f"no equilibrium: at supply pressure {supply_pressure_Pa:.6g} Pa the hydrostatic force "
                f"({self.force(math.exp(hi), supply_pressure_Pa):.4g} N) exceeds the load {load_N:.4g} N"
            )
        if g(lo) < 0:
            raise ValueError(f"no equilibrium: the film carries less than {load_N:.4g} N even at "
                             f"{math.exp(lo):.3g} m")
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if g(mid) > 0:
                lo = mid
            else:
                hi = mid
            if hi - lo < 1e-12:
                break
        return math.exp(0.5 * (lo + hi))


@njit(cache=True)
def _eval_many(c: np.ndarray, par: np.ndarray, h: np.ndarray, p: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(h.size)
    for i in range(h.size):
        out[i] = film_eval(c, par, h[i], p[i], v[i])[0]
    return out


def squeeze_scale_rad_s(spec: FilmTableSpec, speed_rad_s: float) -> float:
    """kappa * omega_s of the squeeze scale v0 = kappa * h * omega_s, 1/s."""
    return spec.squeeze_scale_fraction * max(abs(speed_rad_s), spec.min_squeeze_scale_rad_s)


def table_axes(spec: FilmTableSpec, omega_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nodes of the three axes: h (m), p_s (Pa, gauge), z = asinh(hdot / v0(h)).

    ``omega_s`` is :func:`squeeze_scale_rad_s`; z spans +-asinh(squeeze_velocity_max_m_s /
    (h_min omega_s)) with z = 0 exactly at the middle node.
    """
    h = np.exp(np.linspace(math.log(spec.h_min_m), math.log(spec.h_max_m), spec.n_h))
    ps = spec.pressure_scale_Pa * np.sinh(
        np.linspace(0.0, math.asinh(spec.supply_pressure_max_Pa / spec.pressure_scale_Pa), spec.n_p))
    ps[-1] = spec.supply_pressure_max_Pa
    z_max = math.asinh(spec.squeeze_velocity_max_m_s / (spec.h_min_m * omega_s))
    z = np.linspace(-z_max, z_max, spec.n_v)
    z[spec.n_v // 2] = 0.0
    return h, ps, z
