"""The response surface of ``rigctl study identify`` and the fit of the claims on it.

The runs (:mod:`rigctl.studies.identify.study`) give, per A_D, the peak-to-peak of the gap and
the mean friction power loss of

* the ATHB on the *control grid*: every valve gain x loop rate, at the nominal set point
  and taper fraction;
* the ATHB on the *set point line*: every set point at the nominal valve gain and rate;
* the THB on the *pressure line*: every passive supply pressure (its figures depend on
  nothing else but the film: its valve voltage is constant);
* both on the *taper line* (when taper fractions are tried): every taper fraction at the
  estimate of the first fit.

The surface combines them as products, each factor relative to the nominal point::

    ATHB(K, f, sp, t) = control(K, f) x line_sp(sp) / line_sp(sp0) x line_t(t) / line_t(t0)
    THB(p, t)         = line_p(p) x line_t(t) / line_t(t0)

(the set point moves the ATHB's power loss, about as 1/h, and its oscillation by a few
per cent; the valve gain and the rate move its oscillation and not its power: measured,
docs/study.md). Between nodes: linear in log K for the ATHB's log figures, in log sp for
its log power, linear otherwise; a tripped run is a hole (NaN) the surface does not
bridge. The objective J of :mod:`rigctl.studies.paper.claims` is evaluated on a fine mesh of
every parameter; the estimate is its minimum, the profile of a parameter the minimum of
J over all the others at each of its values, and its interval the values whose profile
stays within ``DELTA_J`` of the minimum. Runs at the estimate then check the surface.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from rigctl.studies.paper.claims import PAPER_CLAIMS, Claim, measured, objective, residuals
from rigctl.studies.identify.space import PARAMETERS, Grid, Point

#: Interval tolerance: the values whose profile of J stays within this of its minimum
#: (one standard deviation of one parameter, if each tolerance were its claim's).
DELTA_J = 1.0
#: Mesh points per continuous parameter between its smallest and largest grid value.
MESH = {"valve_gain_Pa_per_V": 61, "set_point_m": 41, "passive_supply_pressure_Pa": 41, "taper_fraction": 9}


@dataclass
class Design:
    """The figures of the runs, per A_D on the last axis (SI; NaN where a run tripped).

    Attributes:
        grid: the values tried.
        nominal: the point the lines are cut through (each value a grid value).
        control_pp, control_W, control_sat: ATHB, shape (n_K, n_rate, n_A); ``sat`` the
            fraction of the window with the valve at a limit.
        sp_pp, sp_W, sp_sat: ATHB on the set point line, (n_sp, n_A).
        thb_pp, thb_W: THB on the pressure line, (n_p, n_A).
        taper_at: the point of the taper line (None: no taper line).
        taper_thb_pp, taper_thb_W, taper_athb_pp, taper_athb_W, taper_athb_sat: (n_t, n_A).
    """

    grid: Grid
    nominal: Point
    control_pp: np.ndarray
    control_W: np.ndarray
    sp_pp: np.ndarray
    sp_W: np.ndarray
    thb_pp: np.ndarray
    thb_W: np.ndarray
    control_sat: np.ndarray | None = None
    sp_sat: np.ndarray | None = None
    taper_at: Point | None = None
    taper_thb_pp: np.ndarray | None = None
    taper_thb_W: np.ndarray | None = None
    taper_athb_pp: np.ndarray | None = None
    taper_athb_W: np.ndarray | None = None
    taper_athb_sat: np.ndarray | None = None


def interp(x: np.ndarray, xp: Sequence[float], fp: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation of ``fp`` (nodes on axis 0) at ``x`` (clipped to the
    nodes' range). At a node the node's value is returned even if its neighbour is NaN."""
    xp = np.asarray(xp, float)
    fp = np.asarray(fp, float)
    x = np.atleast_1d(np.asarray(x, float))
    if xp.size == 1:
        return np.repeat(fp[:1], x.size, axis=0)
    x = np.clip(x, xp[0], xp[-1])
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 2)
    w = ((x - xp[i]) / (xp[i + 1] - xp[i])).reshape((-1,) + (1,) * (fp.ndim - 1))
    a, b = fp[i], fp[i + 1]
    with np.errstate(invalid="ignore"):
        out = (1.0 - w) * a + w * b
    out = np.where(w == 0.0, a, out)
    return np.where(w == 1.0, b, out)


def _idx(values: Sequence[float], v: float) -> int:
    return int(np.argmin(np.abs(np.asarray(values) - v)))


class Surface:
    """The figures of both bearings at any point inside the grid (see the module docstring)."""

    def __init__(self, d: Design) -> None:
        self.d = d
        g, n = d.grid, d.nominal
        self.K = np.asarray(g.valve_gain_Pa_per_V)
        self.sp = np.asarray(g.set_point_m)
        self.p = np.asarray(g.passive_supply_pressure_Pa)
        self.i_sp0 = _idx(self.sp, n.set_point_m)
        self.i_K0 = _idx(self.K, n.valve_gain_Pa_per_V)
        self.i_r0 = _idx(g.rate_hz, n.rate_hz)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.log_cpp, self.log_cW = np.log(d.control_pp), np.log(d.control_W)
            self.log_spW = np.log(d.sp_W)

    def _taper(self, t: float, line: np.ndarray | None) -> np.ndarray:
        """The taper factor line(t) / line(t0) per A_D (1 without a taper line)."""
        d = self.d
        if line is None or d.taper_at is None:
            return np.ones(d.sp_pp.shape[-1])
        tg = d.grid.taper_fraction
        return interp([t], tg, line)[0] / line[_idx(tg, d.nominal.taper_fraction)]

    def athb(self, K: np.ndarray, rate_index: int, sp: np.ndarray,
             t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ATHB peak-to-peak (m), power (W) and fraction of the window with the valve at a
        limit (the largest of the lines' own, interpolated), shape (len(K), len(sp), n_A)."""
        d = self.d
        lk = np.log(np.atleast_1d(K))
        G = np.exp(interp(lk, np.log(self.K), self.log_cpp[:, rate_index, :]))
        S = interp(sp, self.sp, d.sp_pp) / d.sp_pp[self.i_sp0]
        Wk = np.exp(interp(lk, np.log(self.K), self.log_cW[:, rate_index, :])) / d.control_W[self.i_K0, self.i_r0]
        Ws = np.exp(interp(np.log(np.atleast_1d(sp)), np.log(self.sp), self.log_spW))
        pp = G[:, None, :] * S[None, :, :] * self._taper(t, d.taper_athb_pp)
        W = Wk[:, None, :] * Ws[None, :, :] * self._taper(t, d.taper_athb_W)
        sat = np.zeros_like(pp)
        if d.control_sat is not None:
            sat = np.maximum(sat, interp(lk, np.log(self.K), d.control_sat[:, rate_index, :])[:, None, :])
        if d.sp_sat is not None:
            sat = np.maximum(sat, interp(sp, self.sp, d.sp_sat)[None, :, :])
        if d.taper_athb_sat is not None and d.taper_at is not None:
            sat = np.maximum(sat, interp([t], d.grid.taper_fraction, d.taper_athb_sat)[0])
        return pp, W, sat

    def thb(self, p: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """THB peak-to-peak (m) and power (W), shape (len(p), n_A)."""
        d = self.d
        pp = interp(p, self.p, d.thb_pp) * self._taper(t, d.taper_thb_pp)
        W = interp(p, self.p, d.thb_W) * self._taper(t, d.taper_thb_W)
        return pp, W

    def at(self, pt: Point) -> dict[str, np.ndarray]:
        """Both bearings' figures per A_D at one point (its rate: the nearest grid rate)."""
        ri = _idx(self.d.grid.rate_hz, pt.rate_hz)
        ap, aw, sat = self.athb(np.array([pt.valve_gain_Pa_per_V]), ri, np.array([pt.set_point_m]),
                                pt.taper_fraction)
        tp, tw = self.thb(np.array([pt.passive_supply_pressure_Pa]), pt.taper_fraction)
        return {"athb_pp_m": ap[0, 0], "athb_W": aw[0, 0], "athb_saturated": sat[0, 0], "thb_pp_m": tp[0],
                "thb_W": tw[0]}


def mesh(grid: Grid, nominal: Point, with_taper: bool) -> dict[str, np.ndarray]:
    """The fine mesh of every parameter (grid nodes included); rates: the grid's own;
    without a taper line the taper fraction is the nominal one."""
    out: dict[str, np.ndarray] = {"rate_hz": np.asarray(grid.rate_hz)}
    for name, n in MESH.items():
        v = np.asarray(grid.values(name))
        if name == "taper_fraction" and not with_taper:
            v = np.array([nominal.taper_fraction])
        if v.size > 1:
            fine = np.geomspace(v[0], v[-1], n) if name == "valve_gain_Pa_per_V" else np.linspace(v[0], v[-1], n)
            v = np.unique(np.concatenate([fine, v]))
        out[name] = v
    return out


@dataclass
class Fit:
    """The objective on the mesh and what follows from it.

    Attributes:
        mesh: parameter name -> mesh values.
        J: objective, shape (n_rate, n_taper, n_K, n_sp, n_p) (inf where not evaluable).
        estimate: the minimising point.
        J_min: J at the estimate.
        profiles: parameter -> (mesh values, profile of J).
        intervals: parameter -> dict(lo, hi, open_low, open_high, verdict, consistent).
        values, residuals: each claim's measured value and residual at the estimate (surface).
        held: the parameters kept at their nominal value (the claims do not decide them).
        J_global: the smallest J anywhere on the mesh (J_min is the estimate's).
    """

    mesh: dict[str, np.ndarray]
    J: np.ndarray
    estimate: Point
    J_min: float
    profiles: dict[str, tuple[np.ndarray, np.ndarray]]
    intervals: dict[str, dict[str, Any]]
    values: dict[str, float] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)
    held: tuple[str, ...] = ()
    J_global: float = math.nan


_AXES = {"rate_hz": 0, "taper_fraction": 1, "valve_gain_Pa_per_V": 2, "set_point_m": 3, "passive_supply_pressure_Pa": 4}


def fit(d: Design, claims: Sequence[Claim] = PAPER_CLAIMS, with_taper: bool | None = None) -> Fit:
    """Evaluate J over the mesh; the estimate, the profiles and the intervals."""
    if with_taper is None:
        with_taper = d.taper_at is not None
    s = Surface(d)
    m = mesh(d.grid, d.nominal, with_taper)
    nr, nt = m["rate_hz"].size, m["taper_fraction"].size
    J = np.full((nr, nt, m["valve_gain_Pa_per_V"].size, m["set_point_m"].size,
                 m["passive_supply_pressure_Pa"].size), np.inf)
    for ri in range(nr):
        for ti, t in enumerate(m["taper_fraction"]):
            ap, aw, sat = s.athb(m["valve_gain_Pa_per_V"], ri, m["set_point_m"], float(t))
            tp, tw = s.thb(m["passive_supply_pressure_Pa"], float(t))
            vals = measured(tp[None, None], tw[None, None], ap[:, :, None], aw[:, :, None], sat[:, :, None])
            j = objective(residuals(vals, claims))
            J[ri, ti] = np.where(np.isfinite(j), j, np.inf)
    j_min = float(J.min())
    if not math.isfinite(j_min):
        raise ValueError("no point of the grid gives figures for every claim (every active run tripped?)")
    profiles = {n: (m[n], J.min(axis=tuple(a for a in range(5) if a != ax))) for n, ax in _AXES.items()}
    intervals = {n: interval(n, *profiles[n], j_min, d.grid) for n in PARAMETERS}
    held = held_parameters(intervals, d.nominal)
    # Where the claims do not decide (the profile stays within DELTA_J up to an end of the
    # range tried, and the nominal value is inside), the nominal value is kept rather than
    # whatever value the flat profile happens to favour; the rest are fitted with it held.
    sub = J
    for n in ("rate_hz", "taper_fraction", "valve_gain_Pa_per_V", "set_point_m", "passive_supply_pressure_Pa"):
        ax = _AXES[n]
        keep = np.zeros(m[n].size, bool)
        if n in held:
            keep[_idx(m[n], getattr(d.nominal, n))] = True
        elif n == "rate_hz":
            # Not held: the highest of the rates that meet the claims (the closest to the
            # paper's continuous equations).
            keep[int(np.flatnonzero(profiles[n][1] <= j_min + DELTA_J).max())] = True
        else:
            keep[:] = True
        shape = [1] * 5
        shape[ax] = -1
        sub = np.where(keep.reshape(shape), sub, np.inf)
    k = np.unravel_index(int(np.argmin(sub)), sub.shape)
    est = Point(float(m["valve_gain_Pa_per_V"][k[2]]), float(m["rate_hz"][k[0]]), float(m["set_point_m"][k[3]]),
                float(m["passive_supply_pressure_Pa"][k[4]]), float(m["taper_fraction"][k[1]]))
    f = Fit(m, J, est, float(J[k]), profiles, intervals, held=held, J_global=j_min)
    at = s.at(est)
    vals = measured(**_args(at))
    f.values = {c: float(v) for c, v in vals.items()}
    f.residuals = {c: float(v) for c, v in residuals(vals, claims).items()}
    return f


def interval(name: str, x: np.ndarray, prof: np.ndarray, j_min: float, grid: Grid) -> dict[str, Any]:
    """Where the profile of J stays within DELTA_J of its minimum, and what that says."""
    ok = prof <= j_min + DELTA_J
    idx = np.flatnonzero(ok)
    lo, hi = float(x[idx[0]]), float(x[idx[-1]])
    out: dict[str, Any] = {"lo": lo, "hi": hi, "contiguous": bool(idx.size == idx[-1] - idx[0] + 1),
                           "open_low": bool(idx[0] == 0), "open_high": bool(idx[-1] == x.size - 1),
                           "consistent": [float(v) for v in x[idx]] if name == "rate_hz" else None}
    if len(grid.values(name)) == 1:
        out["verdict"] = "held fixed (not identified)"
    elif out["open_low"] and out["open_high"]:
        out["verdict"] = "not pinned down: the claims hold as well over the whole range tried"
    elif out["open_low"]:
        out["verdict"] = "bounded above only"
    elif out["open_high"]:
        out["verdict"] = "bounded below only"
    else:
        log = name == "valve_gain_Pa_per_V"
        span = math.log(x[-1] / x[0]) if log else x[-1] - x[0]
        width = math.log(hi / lo) if log else hi - lo
        out["verdict"] = "pinned down" if width <= 0.5 * span else "loosely pinned down (over half the range tried)"
    return out


def held_parameters(intervals: dict[str, dict[str, Any]], nominal: Point) -> tuple[str, ...]:
    """The parameters the claims leave open at an end of the range tried, with the nominal
    value inside their interval (held fixed ones included)."""
    out = []
    for n, iv in intervals.items():
        v = getattr(nominal, n)
        open_end = iv["open_low"] or iv["open_high"]
        if open_end and iv["lo"] * (1 - 1e-9) <= v <= iv["hi"] * (1 + 1e-9):
            out.append(n)
    return tuple(out)


#: The steps of :func:`sensitivity`: a factor for the valve gain, a difference otherwise
#: (the rate steps to the next lower grid rate).
STEPS: dict[str, float] = {"valve_gain_Pa_per_V": 1.25, "set_point_m": 5e-6, "passive_supply_pressure_Pa": 1000.0,
                           "taper_fraction": 0.1}


def sensitivity(surface: Surface, est: Point, claims: Sequence[Claim] = PAPER_CLAIMS) -> dict[str, dict[str, float]]:
    """Which claim constrains which parameter: the change of each residual when one
    parameter takes one step (``STEPS``; down where up would leave the grid; the rate to
    the next lower grid rate) from the estimate, the others held, on the surface.

    Returns parameter -> {"step_to": the value stepped to, claim key: change}; NaN where
    the step reaches an unstable (tripped) region. A fixed parameter is left out.
    """
    g = surface.d.grid
    base = residuals(measured(**_args(surface.at(est))), claims)
    out: dict[str, dict[str, float]] = {}
    for name in PARAMETERS:
        values = g.values(name)
        if len(values) < 2 or (name == "taper_fraction" and surface.d.taper_at is None):
            continue
        v = getattr(est, name)
        if name == "rate_hz":
            lower = [r for r in values if r < v]
            new = max(lower) if lower else min(r for r in values if r > v)
        else:
            # One step up, or down where that would leave the grid.
            up = v * STEPS[name] if name == "valve_gain_Pa_per_V" else v + STEPS[name]
            down = v / STEPS[name] if name == "valve_gain_Pa_per_V" else v - STEPS[name]
            new = up if up <= values[-1] else down
            if not values[0] <= new <= values[-1]:
                continue
        pt = Point(**{**est.as_dict(), name: new})
        r = residuals(measured(**_args(surface.at(pt))), claims)
        out[name] = {"step_to": float(new), **{c: float(r[c] - base[c]) for c in base}}
    return out


def _args(at: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {"thb_pp_m": at["thb_pp_m"], "thb_power_W": at["thb_W"], "athb_pp_m": at["athb_pp_m"],
            "athb_power_W": at["athb_W"], "athb_saturated": at["athb_saturated"]}
