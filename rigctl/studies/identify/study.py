"""``rigctl study identify``: the paper's open parameters estimated from its own claims.

The unknowns (:mod:`rigctl.studies.identify.space`): the valve gain K_sv, the loop rate
the paper's PID was sampled at, the set point, the passive bearing's supply pressure
and the taper fraction. The claims and the weighted least-squares objective J over
them: :mod:`rigctl.studies.paper.claims`. The response surface, the fit, the profiles:
:mod:`rigctl.studies.identify.fit`.

What runs, each case an ordinary recorded session on the virtual clock
(:func:`rigctl.studies.sweep.run_sweep`: local processes or Dask, one run folder per case
under ``OUT/runs/<case>/``, a stopped study resumes), at every A_D = 25, 35, 50, 75 N of
the paper's load, from the base configuration (default ``config/paper-sim.toml``):

1. *grid*: the ATHB at every valve gain x loop rate (at the nominal set point and
   taper), at every set point (nominal valve gain and rate), and the THB at every
   passive supply pressure. The nominal point is the base configuration's values, each
   moved to the nearest grid value. The THB's valve voltage is constant, so its cases
   run at 2 kHz: the loop rate only sets where the plant's substeps end (docs/study.md).
2. *taper* (when more than one taper fraction is tried): both bearings at every taper
   fraction at the first estimate (each fraction needs a film table of its own).
3. *check*: both bearings at the estimate; its residuals are the ones reported.

Every ATHB starts at rest in equilibrium at its set point under the rotor's weight
(F(0) = 0); every THB in equilibrium at its own pressure.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rigctl.config.loading import ConfigError, default_path
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.studies.paper.claims import PAPER_CLAIMS, Claim, measured, objective, residuals
from rigctl.studies.identify.fit import Design, Surface, fit, sensitivity
from rigctl.studies.identify.space import Grid, Point
from rigctl.studies.identify.report import write_outputs
from rigctl.studies.paper.physics import float_pressure, run_figures
from rigctl.studies.paper.plan import AMPLITUDES_N, PAPER_PID
from rigctl.studies.simulated import sim_config
from rigctl.studies.sweep import QUICK_SETS, Case, close_executor, make_executor, run_sweep

#: The base configuration: the paper's simulation as the paper ran it.
PAPER_SIM_CONFIG = default_path("paper-sim.toml")
#: Loop rate of the passive bearing's cases, Hz (its valve voltage is constant).
THB_RATE_HZ = 2000.0


@dataclass(frozen=True)
class Plan:
    """Run length and analysis window, s, and the grid of a study size.

    The ATHB's mean gap settles with the PID's zero at Ki/Kp = 2 1/s (a 0.5 s time
    constant once the loop gain is high); the load's pattern repeats every 0.126 s, so
    a 3 s window holds 24 of them, a 1 s window 8.
    """

    duration_s: float
    window_s: float
    quick: bool
    grid: Grid


FULL = Plan(6.0, 3.0, False, Grid(
    valve_gain_Pa_per_V=(5e4, 1e5, 2e5, 3e5, 4e5, 5e5, 7e5, 1e6, 2e6),
    rate_hz=(2000.0, 5000.0, 10000.0, 20000.0),
    set_point_m=(90e-6, 99e-6, 110e-6, 120e-6, 130e-6, 140e-6, 160e-6),
    passive_supply_pressure_Pa=(0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0),
    taper_fraction=(0.3, 0.5, 0.7)))
QUICK = Plan(3.0, 1.0, True, Grid(
    valve_gain_Pa_per_V=(1e5, 2e5, 3e5, 5e5),
    rate_hz=(2000.0, 10000.0),
    set_point_m=(99e-6, 120e-6, 140e-6),
    passive_supply_pressure_Pa=(1000.0, 3000.0, 5000.0),
    taper_fraction=(0.5,)))


def _num(v: float) -> str:
    return f"{v:.4g}"


def _rate(v: float) -> str:
    return f"{v:.6g}"


class _Cases:
    """Builds the cases of the study from the base configuration (each name says its values)."""

    def __init__(self, config_path: str | None, common: tuple[str, ...], plan: Plan) -> None:
        self.config_path = config_path
        self.common = common
        self.plan = plan
        self.base, _ = load_rig_config(config_path, common)
        self.base_ksv = sim_config(self.base, needs="the identification runs the simulated rig").valve_gain_Pa_per_V
        self.limits = (self.base.control.valve_min_V, self.base.control.valve_max_V)
        self._float: dict[tuple[float, float], float] = {}

    def start_pressure(self, sp: float, taper: float) -> float:
        """The pressure that floats the rotor at rest at ``sp`` (0 if the film alone lifts it there)."""
        key = (sp, taper)
        if key not in self._float:
            cfg, _ = load_rig_config(self.config_path, self.common + (
                f"control.set_point_m={sp!r}", f"bearing.taper_fraction={taper!r}"))
            try:
                self._float[key] = float_pressure(cfg)
            except ConfigError:
                self._float[key] = 0.0
        return self._float[key]

    def athb(self, K: float, rate: float, sp: float, taper: float, a: float) -> Case:
        v = self.start_pressure(sp, taper) / K
        name = f"athb_K{_num(K)}_f{_rate(rate)}_sp{_num(sp * 1e6)}_t{_num(taper)}_A{a:g}"
        sets = self.common + PAPER_PID + (
            'control.mode="active"', f"sim.load.amplitude_N={a!r}", f"sim.valve_gain_Pa_per_V={K!r}",
            f"loop.rate_hz={rate!r}", f"control.set_point_m={sp!r}", f"bearing.taper_fraction={taper!r}",
            f"control.passive_valve_voltage_V={v!r}", f"sim.initial_valve_voltage_V={v!r}")
        return Case(name, sets, tags={"mode": "active", "set_point_m": sp, "rate_hz": rate})

    def thb(self, p: float, taper: float, a: float) -> Case:
        v = p / self.base_ksv
        lo, hi = self.limits
        if not lo <= v <= hi:
            raise ConfigError(f"--passive-pressures-kPa {p / 1e3:g}: needs {v:g} V at the base configuration's "
                              f"valve gain; allowed: {lo * self.base_ksv / 1e3:g}..{hi * self.base_ksv / 1e3:g} kPa")
        name = f"thb_p{_num(p)}_t{_num(taper)}_A{a:g}"
        sets = self.common + (
            'control.mode="passive"', f"sim.load.amplitude_N={a!r}", f"loop.rate_hz={THB_RATE_HZ!r}",
            f"bearing.taper_fraction={taper!r}", f"control.passive_valve_voltage_V={v!r}",
            f"sim.initial_valve_voltage_V={v!r}")
        return Case(name, sets, tags={"mode": "passive", "set_point_m": self.base.control.set_point_m,
                                      "rate_hz": THB_RATE_HZ})

    def pair(self, pt: Point) -> tuple[list[Case], list[Case]]:
        """The THB and ATHB cases at one point, per A_D."""
        return ([self.thb(pt.passive_supply_pressure_Pa, pt.taper_fraction, a) for a in AMPLITUDES_N],
                [self.athb(pt.valve_gain_Pa_per_V, pt.rate_hz, pt.set_point_m, pt.taper_fraction, a)
                 for a in AMPLITUDES_N])


def _nominal(cases: _Cases, grid: Grid) -> Point:
    """The base configuration's values, each moved to the nearest grid value."""
    cfg = cases.base
    ksv = cases.base_ksv
    return Point(grid.nearest("valve_gain_Pa_per_V", ksv), grid.nearest("rate_hz", cfg.loop.rate_hz),
                 grid.nearest("set_point_m", cfg.control.set_point_m),
                 grid.nearest("passive_supply_pressure_Pa", cfg.control.passive_valve_voltage_V * ksv),
                 grid.nearest("taper_fraction", cfg.bearing.taper_fraction))


def _check_out(out: Path, stamp: dict[str, Any]) -> None:
    """Refuse to resume a folder that holds an identification with other settings."""
    p = out / "study.json"
    if p.is_file():
        old = json.loads(p.read_text())
        if old != stamp:
            raise ConfigError(f"--out {out}: holds an identification with other settings; allowed: the same "
                              "settings (to resume it), another --out, or delete the folder")
    out.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(stamp, indent=2) + "\n")


class _Runner:
    """Runs lists of cases into one folder and keeps every case's figures."""

    def __init__(self, out: Path, cases: _Cases, executor: str | None, progress: bool) -> None:
        self.out, self.cases, self.spec, self.progress = out, cases, executor, progress
        self.executor: Any = None
        self.figures: dict[str, dict[str, Any]] = {}
        self.resumed = 0

    def run(self, todo: Sequence[Case], desc: str) -> None:
        unique = {c.name: c for c in todo if c.name not in self.figures}
        if not unique:
            return
        if self.executor is None:
            # One pool for every stage: its workers start (and import the rig) once.
            self.executor = make_executor(self.spec)
        results = run_sweep(list(unique.values()), self.out / "runs", config_path=self.cases.config_path,
                            executor=self.executor, progress=self.progress, desc=desc)
        for r in results:
            tags = r.case.tags
            f = run_figures(open_run(r.run_dir).session_frames, tags["set_point_m"], self.cases.plan.window_s,
                            tags["rate_hz"], self.cases.limits)
            f["run_dir"] = str(r.run_dir)
            self.figures[r.case.name] = f
            self.resumed += int(r.resumed)

    def arrays(self, cs: Sequence[Case]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Peak-to-peak (m), power (W) and the fraction of the window with the valve at a
        limit, of cases; NaN where a run tripped."""
        def col(key: str) -> np.ndarray:
            return np.array([math.nan if self.figures[c.name]["tripped"] else self.figures[c.name][key] for c in cs])

        return col("pp_m"), col("power_mean_W"), col("valve_saturated_fraction")


def run_identify(out: str | Path, *, quick: bool = False, executor: str | None = None,
                 config_path: str | None = None, overrides: Sequence[str] = (), grid: Grid | None = None,
                 claims: Sequence[Claim] = PAPER_CLAIMS, progress: bool = True) -> dict[str, Any]:
    """Identify the paper's open parameters from its claims; outputs into ``out``.

    Args:
        out: output folder (run folders under ``out/runs/``; the same call resumes).
        quick: short runs (3 s, last 1 s), the coarse film grid and small table, a small grid.
        executor: ``local``, ``local:N`` or ``dask://HOST:PORT`` (see :mod:`rigctl.studies.sweep`).
        config_path: base configuration (default ``config/paper-sim.toml``).
        overrides: ``section.key=value`` overrides applied to every case first.
        grid: the values tried (default by ``quick``); a one-value axis is held fixed.
        claims: the claims and their targets (default the paper's).
        progress: progress bars on stderr.

    Returns:
        dict with ``estimate``, ``intervals``, ``held``, ``claims`` (with the surface's and the
        check runs' values and residuals), ``check``, ``design``, ``files``, ``elapsed_s``.
    """
    t0 = time.perf_counter()
    plan = QUICK if quick else FULL
    grid = grid or plan.grid
    out = Path(out)
    config = str(config_path) if config_path else str(PAPER_SIM_CONFIG)
    common = tuple(overrides) + (QUICK_SETS if quick else ()) + (
        f"loop.duration_s={plan.duration_s!r}", f"loop.settle_s={plan.duration_s - plan.window_s!r}",
        'sim.load.kind="paper"')
    _check_out(out, {"quick": quick, "config": config, "overrides": list(overrides), "grid": grid.as_dict(),
                     "claims": {c.key: c.target for c in claims}})
    cases = _Cases(config, common, plan)
    nominal = _nominal(cases, grid)
    runner = _Runner(out, cases, executor, progress)
    try:
        return _identify(out, plan, grid, config, overrides, claims, cases, nominal, runner, t0)
    finally:
        if runner.executor is not None:
            close_executor(runner.executor)


def _identify(out: Path, plan: Plan, grid: Grid, config: str, overrides: Sequence[str], claims: Sequence[Claim],
              cases: _Cases, nominal: Point, runner: _Runner, t0: float) -> dict[str, Any]:
    """The stages of :func:`run_identify` (grid, taper, check) and the result."""
    g = grid
    control = [[[cases.athb(K, f, nominal.set_point_m, nominal.taper_fraction, a) for a in AMPLITUDES_N]
                for f in g.rate_hz] for K in g.valve_gain_Pa_per_V]
    sp_line = [[cases.athb(nominal.valve_gain_Pa_per_V, nominal.rate_hz, sp, nominal.taper_fraction, a)
                for a in AMPLITUDES_N] for sp in g.set_point_m]
    p_line = [[cases.thb(p, nominal.taper_fraction, a) for a in AMPLITUDES_N] for p in g.passive_supply_pressure_Pa]
    flat = [c for row in control for rc in row for c in rc] + [c for r in sp_line for c in r] + [c for r in p_line for c in r]
    runner.run(flat, "identify: grid")

    def block(rows: Sequence[Sequence[Case]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pp, W, sat = zip(*(runner.arrays(r) for r in rows))
        return np.array(pp), np.array(W), np.array(sat)

    cpp, cW, csat = zip(*(block(row) for row in control))
    spp, spW, spsat = block(sp_line)
    tpp, tW, _ = block(p_line)
    design = Design(g, nominal, np.array(cpp), np.array(cW), spp, spW, tpp, tW, control_sat=np.array(csat),
                    sp_sat=spsat)
    first = fit(design, claims)
    estimate = first.estimate
    if len(g.taper_fraction) > 1:
        at = first.estimate.rounded()
        pairs = [cases.pair(Point(at.valve_gain_Pa_per_V, at.rate_hz, at.set_point_m, at.passive_supply_pressure_Pa, t))
                 for t in g.taper_fraction]
        runner.run([c for th, ah in pairs for c in th + ah], "identify: taper")
        design.taper_at = at
        design.taper_thb_pp, design.taper_thb_W, _ = block([th for th, _ in pairs])
        design.taper_athb_pp, design.taper_athb_W, design.taper_athb_sat = block([ah for _, ah in pairs])
        final = fit(design, claims)
    else:
        final = first
    estimate = final.estimate.rounded()
    thb_cases, athb_cases = cases.pair(estimate)
    runner.run(thb_cases + athb_cases, "identify: check")
    tpp_c, tW_c, _ = runner.arrays(thb_cases)
    app_c, aW_c, asat_c = runner.arrays(athb_cases)
    check_vals = measured(tpp_c, tW_c, app_c, aW_c, asat_c)
    check_res = residuals(check_vals, claims)
    surface = Surface(design)
    at_est = surface.at(estimate)
    kp = cases.base.control.kp_V_per_mm
    result: dict[str, Any] = {
        "plan": {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s, "config": config,
                 "overrides": list(overrides), "amplitudes_N": list(AMPLITUDES_N)},
        "grid": g.as_dict(), "nominal": nominal.as_dict(), "free": list(g.free()),
        "first_estimate": first.estimate.as_dict(), "estimate": estimate.as_dict(),
        "loop_gain_Pa_per_mm": estimate.valve_gain_Pa_per_V * kp, "kp_V_per_mm": kp,
        "J_min": final.J_min, "J_global": final.J_global, "held": list(final.held),
        "intervals": final.intervals,
        "claims": [{"key": c.key, "words": c.words, "where": c.where, "measured": c.measured, "kind": c.kind,
                    "target": c.target, "tolerance": c.tolerance,
                    "surface_value": final.values[c.key], "surface_residual": final.residuals[c.key],
                    "value": float(check_vals[c.key]), "residual": float(check_res[c.key])} for c in claims],
        "J_check": float(objective(check_res)),
        "check": {"thb_pp_m": tpp_c.tolist(), "thb_W": tW_c.tolist(), "athb_pp_m": app_c.tolist(),
                  "athb_W": aW_c.tolist(), "athb_saturated": asat_c.tolist(),
                  "surface": {k: v.tolist() for k, v in at_est.items()},
                  "tripped": [runner.figures[c.name]["tripped"] for c in thb_cases + athb_cases],
                  "athb_gap_mean_m": [runner.figures[c.name]["gap_mean_m"] for c in athb_cases],
                  "thb_gap_mean_m": [runner.figures[c.name]["gap_mean_m"] for c in thb_cases]},
        "design": {"control_pp_m": design.control_pp.tolist(), "control_W": design.control_W.tolist(),
                   "control_sat": design.control_sat.tolist(), "sp_pp_m": spp.tolist(), "sp_W": spW.tolist(),
                   "sp_sat": spsat.tolist(), "thb_pp_m": tpp.tolist(), "thb_W": tW.tolist(),
                   "taper_at": design.taper_at.as_dict() if design.taper_at else None},
        "sensitivity": sensitivity(surface, estimate, claims),
        "float_pressure": {"set_point_m": list(g.set_point_m),
                           "pressure_Pa": [cases.start_pressure(sp, estimate.taper_fraction) for sp in g.set_point_m]},
        "cases": len(runner.figures), "resumed_cases": runner.resumed,
    }
    result["elapsed_s"] = time.perf_counter() - t0
    files = write_outputs(result, final, surface, out)
    result["files"] = [str(p) for p in files] + [str(out / "results.json")]
    (out / "results.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    return result
