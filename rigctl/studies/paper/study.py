"""The paper study itself: the cases of every amplitude and variant, run as one resumable
sweep, then the figures, the results and the report."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rigctl.config import ConfigError
from rigctl.data.runs import open_run
from rigctl.rig_config import load_rig_config
from rigctl.studies.paper.figures import fig4, fig7, fig8, write_sensitivity_csv
from rigctl.studies.paper.physics import float_pressure, run_figures
from rigctl.studies.paper.plan import (AMPLITUDES_N, FULL, QUICK, SENSITIVITY_AMPLITUDE_N, TRAJECTORY_CSV_HZ, Plan,
                                       variants)
from rigctl.studies.paper.report import write_report
from rigctl.studies.paper.results import claims, headline, sensitivity
from rigctl.studies.simulated import sim_config
from rigctl.studies.sweep import PAPER_LOOP, QUICK_SETS, Case, run_sweep


@dataclass
class _CaseSpec:
    name: str
    variant: str
    mode: str
    amplitude_N: float
    sets: tuple[str, ...]
    set_point_m: float
    passive_pressure_Pa: float
    meta: dict[str, Any] = field(default_factory=dict)


def _case_sets(mode: str, amplitude_N: float, voltage_V: float, extra: Sequence[str]) -> tuple[str, ...]:
    return tuple(extra) + (
        f'control.mode="{mode}"',
        f"sim.load.amplitude_N={amplitude_N!r}",
        f"control.passive_valve_voltage_V={voltage_V!r}",
        # Start in equilibrium at that voltage: no start-up transient from another pressure.
        f"sim.initial_valve_voltage_V={voltage_V!r}",
    )


def _check_out(out: Path, plan: Plan, config_path: str | None, overrides: Sequence[str]) -> None:
    """Refuse to resume a folder that holds a study with other settings."""
    stamp = {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s,
             "config": str(config_path) if config_path else None, "overrides": list(overrides)}
    p = out / "study.json"
    if p.is_file():
        old = json.loads(p.read_text())
        if old != stamp:
            raise ConfigError(
                f"--out {out}: holds a paper study with other settings ({old}); allowed: the same settings "
                f"(to resume it), another --out, or delete the folder")
    out.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(stamp, indent=2) + "\n")


def run_paper_study(out: str | Path, quick: bool = False, executor: str | None = None,
                    config_path: str | None = None, overrides: Sequence[str] = (),
                    progress: bool = True) -> dict[str, Any]:
    """Run the paper study into ``out`` and return its figures (also in ``results.json``).

    Args:
        out: output folder (created; the run folders go under ``out/runs/``; rerunning
            with the same settings resumes: finished cases are not run again).
        quick: short runs, a coarse film grid and a small table, and no sensitivity
            variants that need a film table of their own (taper, cavitation).
        executor: ``local``, ``local:N`` or ``dask://HOST:PORT`` (see :mod:`rigctl.studies.sweep`).
        config_path: base configuration (default ``config/sim.toml``).
        overrides: ``section.key=value`` overrides applied to every case first.
        progress: progress bars (film tables, cases) on stderr.

    Returns:
        dict with ``plan``, ``cases`` (figures per case name), ``main`` (per mode and
        A_D), ``headline``, ``claims``, ``sensitivity``, ``files``, ``elapsed_s``.
    """
    t_start = time.perf_counter()
    plan = QUICK if quick else FULL
    out = Path(out)
    _check_out(out, plan, config_path, overrides)
    common = PAPER_LOOP + tuple(overrides) + (QUICK_SETS if quick else ()) + (
        f"loop.duration_s={plan.duration_s!r}",
        # The run summaries' steady-state figures then cover the analysis window too.
        f"loop.settle_s={plan.duration_s - plan.window_s!r}",
        'sim.load.kind="paper"',
    )
    base_cfg, _ = load_rig_config(config_path, common)
    c = base_cfg.control
    sp0 = c.set_point_m
    sim0 = sim_config(base_cfg)
    ksv = sim0.valve_gain_Pa_per_V

    def voltage(p_Pa: float) -> float:
        return p_Pa / ksv

    specs: list[_CaseSpec] = []
    p_float0 = float_pressure(base_cfg, progress=progress)
    # The main study: the passive bearing rests at the set point under the rotor's weight
    # (F(0) = 0: both bearings start at the same operating point).
    for a in AMPLITUDES_N:
        for mode in ("passive", "active"):
            specs.append(_CaseSpec(f"{mode}_A{a:g}", "baseline", mode, a,
                                   _case_sets(mode, a, voltage(p_float0), common), sp0, p_float0))
    # The passive bearing sized for the mean load instead: it rests at the set point under
    # m g + A_D; it starts from the weight-only equilibrium (with F(0) = 0 the larger
    # hydrostatic force alone could lift the rotor) and the valve steps at t = 0.
    for a in AMPLITUDES_N:
        p = float_pressure(base_cfg, extra_load_N=a, progress=progress)
        sets = _case_sets("passive", a, voltage(p_float0), common) + (f"control.passive_valve_voltage_V={voltage(p)!r}",)
        specs.append(_CaseSpec(f"meanload_passive_A{a:g}", "mean_load", "passive", a, sets, sp0, p))
    skipped = []
    all_variants = variants((c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm), sp0)
    run_variants = []
    for var in all_variants:
        if quick and var.new_table:
            skipped.append(var)
            continue
        run_variants.append(var)
        vcfg, _ = load_rig_config(config_path, common + var.sets)
        p = float_pressure(vcfg, progress=progress)
        for mode in var.modes:
            pv = p * var.passive_scale if mode == "passive" else p
            # The active bearing starts from the same rest (its own float pressure).
            sets = _case_sets(mode, SENSITIVITY_AMPLITUDE_N, voltage(p), common + var.sets)
            if mode == "passive" and var.passive_scale != 1.0:
                sets = sets + (f"control.passive_valve_voltage_V={voltage(pv)!r}",
                               f"sim.initial_valve_voltage_V={voltage(pv)!r}")
            specs.append(_CaseSpec(f"{var.key}_{mode}_A{SENSITIVITY_AMPLITUDE_N:g}", var.key, mode,
                                   SENSITIVITY_AMPLITUDE_N, sets, vcfg.control.set_point_m, pv))

    cases = [Case(s.name, s.sets, tags={"variant": s.variant, "mode": s.mode, "amplitude_N": s.amplitude_N})
             for s in specs]
    results = run_sweep(cases, out / "runs", config_path=config_path, executor=executor,
                        progress=progress, desc="paper study")
    t_sweep = time.perf_counter() - t_start

    figures: dict[str, dict[str, Any]] = {}
    traj: dict[str, np.ndarray] = {}
    t_traj = None
    rate = base_cfg.loop.rate_hz
    step = max(1, int(round(rate / TRAJECTORY_CSV_HZ)))
    for s, r in zip(specs, results):
        fr = open_run(r.run_dir).frames
        f = run_figures(fr, s.set_point_m, plan.window_s, rate, (c.valve_min_V, c.valve_max_V))
        f.update(variant=s.variant, mode=s.mode, amplitude_N=s.amplitude_N, run_dir=str(r.run_dir),
                 resumed=r.resumed, passive_pressure_Pa=s.passive_pressure_Pa)
        figures[s.name] = f
        if s.variant == "baseline":
            traj[s.name] = fr["true_gap_m"][::step].copy()
            if t_traj is None:
                t_traj = fr["t_s"][::step].copy()

    main = {mode: [figures[f"{mode}_A{a:g}"] for a in AMPLITUDES_N] for mode in ("passive", "active")}
    main["passive_mean_load"] = [figures[f"meanload_passive_A{a:g}"] for a in AMPLITUDES_N]
    headline_ = headline(main)
    claims_ = claims(main, headline_, sp0)
    sens = sensitivity(figures, run_variants)

    files = []
    files += fig4(base_cfg, sp0, p_float0, out)
    files += fig7(t_traj, traj, sp0, plan, out)
    files += fig8(main, out)
    files.append(write_sensitivity_csv(sens, out))
    result = {
        "plan": {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s,
                 "skipped": [v.key for v in skipped], "overrides": list(overrides),
                 "config": str(config_path) if config_path else "config/sim.toml"},
        "operating_point": {"set_point_m": sp0, "passive_supply_pressure_Pa": p_float0,
                            "passive_valve_voltage_V": voltage(p_float0), "valve_gain_Pa_per_V": ksv,
                            "gains": [c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm]},
        "cases": figures,
        "main": main,
        "headline": headline_,
        "claims": claims_,
        "sensitivity": sens,
        "resumed_cases": sum(r.resumed for r in results),
        "sweep_s": t_sweep,
    }
    result["elapsed_s"] = time.perf_counter() - t_start
    files.append(write_report(result, skipped, out))
    result["files"] = [str(p) for p in files] + [str(out / "results.json")]
    (out / "results.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    return result
