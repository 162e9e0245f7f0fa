"""The paper study itself: the cases of both configurations, every amplitude and variant, run
as one resumable sweep, then the figures, the results and the report.

Two configurations side by side: the **paper profile** (default ``config/paper-sim.toml``:
the paper's simulation as the paper ran it, its open values identified by ``rigctl study
identify``) and the **realizable rig** (default ``config/sim.toml``). Per configuration and
A_D: the THB at the configured passive supply pressure (at rest in equilibrium at it), the
ATHB (at rest at its set point), a THB sized for the mean load; then the paper profile's
sensitivity variants at A_D = 50 N.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rigctl.config.loading import ConfigError, default_path
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.studies.paper.figures import fig4, fig7, fig8, write_sensitivity_csv
from rigctl.studies.paper.physics import FIGURE_FIELDS, float_pressure, run_figures
from rigctl.studies.paper.plan import (AMPLITUDES_N, FULL, NEARLY_CONSTANT, PAPER_PID, QUICK, REPRODUCED_WITHIN,
                                       SENSITIVITY_AMPLITUDE_N, THB_RATE_HZ, variants)
from rigctl.studies.paper.report import write_report
from rigctl.studies.paper.results import claim_objective, claims, headline, sensitivity
from rigctl.studies.simulated import sim_config
from rigctl.studies.sweep import QUICK_SETS, Case, run_sweep

#: The default configurations: the paper profile and the realizable rig beside it.
PAPER_SIM_CONFIG = default_path("paper-sim.toml")
RIG_CONFIG = default_path("sim.toml")


@dataclass
class _CaseSpec:
    name: str
    profile: str
    variant: str
    mode: str
    amplitude_N: float
    sets: tuple[str, ...]
    set_point_m: float
    rate_hz: float
    passive_pressure_Pa: float
    window_s: float


class _Profile:
    """One configuration of the study: its base, valve gain, passive and start pressures."""

    def __init__(self, name: str, config: str, common: tuple[str, ...], duration_s: float, window_s: float,
                 progress: bool) -> None:
        self.name, self.config, self.window_s = name, config, window_s
        self.common = common + (f"loop.duration_s={duration_s!r}", f"loop.settle_s={duration_s - window_s!r}")
        self.cfg, _ = load_rig_config(config, self.common)
        self.progress = progress
        sim = sim_config(self.cfg, needs="the paper study runs the simulated rig")
        self.ksv = sim.valve_gain_Pa_per_V
        self.gap_noise_m = sim.gap_noise_m
        c = self.cfg.control
        self.set_point_m = c.set_point_m
        self.rate_hz = self.cfg.loop.rate_hz
        self.passive_Pa = c.passive_valve_voltage_V * self.ksv
        self.start_Pa = self.float_or_zero(self.cfg)

    def float_or_zero(self, cfg: Any, extra_load_N: float = 0.0) -> float:
        """The pressure that floats the rotor at rest at the set point (0 if the film alone does)."""
        try:
            return float_pressure(cfg, extra_load_N, progress=self.progress)
        except ConfigError:
            if extra_load_N:
                raise
            return 0.0

    def sets(self, mode: str, a: float, passive_Pa: float, start_Pa: float, extra: Sequence[str] = ()) -> tuple[str, ...]:
        v, v0 = passive_Pa / self.ksv, start_Pa / self.ksv
        rate = () if mode == "active" else (f"loop.rate_hz={min(self.rate_hz, THB_RATE_HZ)!r}",)
        return self.common + tuple(extra) + rate + (
            f'control.mode="{mode}"', f"sim.load.amplitude_N={a!r}", f"control.passive_valve_voltage_V={v!r}",
            # At rest in equilibrium at that voltage: no start-up transient from another pressure.
            f"sim.initial_valve_voltage_V={v0!r}")

    def spec(self, name: str, variant: str, mode: str, a: float, passive_Pa: float, start_Pa: float,
             extra: Sequence[str] = (), set_point_m: float | None = None) -> _CaseSpec:
        prefix = "" if self.name == "paper" else f"{self.name}_"
        rate = self.rate_hz if mode == "active" else min(self.rate_hz, THB_RATE_HZ)
        return _CaseSpec(prefix + name, self.name, variant, mode, a, self.sets(mode, a, passive_Pa, start_Pa, extra),
                         self.set_point_m if set_point_m is None else set_point_m, rate, passive_Pa, self.window_s)

    def main_specs(self) -> list[_CaseSpec]:
        """THB and ATHB at every A_D, and the THB sized for the mean load."""
        out = []
        for a in AMPLITUDES_N:
            out.append(self.spec(f"passive_A{a:g}", "baseline", "passive", a, self.passive_Pa, self.passive_Pa))
            out.append(self.spec(f"active_A{a:g}", "baseline", "active", a, self.start_Pa, self.start_Pa))
        for a in AMPLITUDES_N:
            # It rests at the set point under m g + A_D; it starts from the ATHB's rest (with
            # F(0) = 0 the larger hydrostatic force alone could lift the rotor), the valve
            # steps at t = 0.
            p = self.float_or_zero(self.cfg, extra_load_N=a)
            out.append(self.spec(f"meanload_passive_A{a:g}", "mean_load", "passive", a, p, self.start_Pa))
        return out


def _check_out(out: Path, stamp: dict[str, Any]) -> None:
    """Refuse to resume a folder that holds a study with other settings."""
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
                    config_path: str | None = None, rig_path: str | None = None, overrides: Sequence[str] = (),
                    progress: bool = True) -> dict[str, Any]:
    """Run the paper study into ``out`` and return its figures (also in ``results.json``).

    Args:
        out: output folder (the run folders go under ``out/runs/``; rerunning with the
            same settings resumes: finished cases are not run again).
        quick: short runs, a coarse film grid and a small table, and no sensitivity
            variants that need a film table of their own (taper, cavitation).
        executor: ``local``, ``local:N`` or ``dask://HOST:PORT`` (see :mod:`rigctl.studies.sweep`).
        config_path: the paper profile (default ``config/paper-sim.toml``).
        rig_path: the realizable rig put beside it (default ``config/sim.toml``).
        overrides: ``section.key=value`` overrides applied to every case of both.
        progress: progress bars (film tables, cases) on stderr.

    Returns:
        dict with ``plan``, ``cases`` (figures per case name), ``main`` (paper profile, per
        bearing and A_D), ``headline``, ``claims``, ``objective``, ``sensitivity``, ``rig``
        (its ``main``, ``headline``, ``claims``, ``objective``), ``files``, ``elapsed_s``.
    """
    t_start = time.perf_counter()
    plan = QUICK if quick else FULL
    out = Path(out)
    config = str(config_path) if config_path else str(PAPER_SIM_CONFIG)
    rig_config = str(rig_path) if rig_path else str(RIG_CONFIG)
    _check_out(out, {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s,
                     "rig_duration_s": plan.rig_duration_s, "config": config, "rig": rig_config,
                     "overrides": list(overrides)})
    common = tuple(overrides) + (QUICK_SETS if quick else ()) + ('sim.load.kind="paper"',)
    # The paper profile is the paper's loop: its PID on one probe, whatever a given file says.
    paper = _Profile("paper", config, PAPER_PID + common, plan.duration_s, plan.window_s, progress)
    rig = _Profile("rig", rig_config, common, plan.rig_duration_s, plan.rig_window_s, progress)
    specs = paper.main_specs() + rig.main_specs()
    c = paper.cfg.control
    skipped, run_variants = [], []
    for var in variants((c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm), paper.set_point_m):
        if quick and not var.quick:
            skipped.append(var)
            continue
        run_variants.append(var)
        vcfg, _ = load_rig_config(config, paper.common + var.sets)
        start = paper.float_or_zero(vcfg)
        for mode in var.modes:
            a = SENSITIVITY_AMPLITUDE_N
            if mode == "passive":
                p = paper.passive_Pa * var.passive_scale
                specs.append(paper.spec(f"{var.key}_passive_A{a:g}", var.key, mode, a, p, p, var.sets))
            else:
                specs.append(paper.spec(f"{var.key}_active_A{a:g}", var.key, mode, a, start, start, var.sets,
                                        set_point_m=vcfg.control.set_point_m))
    configs = {"paper": config, "rig": rig_config}
    cases = [Case(s.name, s.sets, tags={"profile": s.profile, "variant": s.variant, "mode": s.mode,
                                        "amplitude_N": s.amplitude_N}, config=configs[s.profile]) for s in specs]
    results = run_sweep(cases, out / "runs", executor=executor, progress=progress, desc="paper study")
    t_sweep = time.perf_counter() - t_start

    figures: dict[str, dict[str, Any]] = {}
    traj: dict[str, dict[str, np.ndarray]] = {"paper": {}, "rig": {}}
    limits = (c.valve_min_V, c.valve_max_V)
    for s, r in zip(specs, results):
        fr = open_run(r.run_dir).columns(FIGURE_FIELDS, end_frame=False)
        f = run_figures(fr, s.set_point_m, s.window_s, s.rate_hz, limits)
        f.update(profile=s.profile, variant=s.variant, mode=s.mode, amplitude_N=s.amplitude_N,
                 run_dir=str(r.run_dir), resumed=r.resumed, passive_pressure_Pa=s.passive_pressure_Pa)
        figures[s.name] = f
        if s.variant == "baseline":
            traj[s.profile][f"{s.mode}_A{s.amplitude_N:g}"] = np.column_stack([fr["t_s"], fr["true_gap_m"]])

    def main_of(prefix: str) -> dict[str, list[dict[str, Any]]]:
        m = {mode: [figures[f"{prefix}{mode}_A{a:g}"] for a in AMPLITUDES_N] for mode in ("passive", "active")}
        m["passive_mean_load"] = [figures[f"{prefix}meanload_passive_A{a:g}"] for a in AMPLITUDES_N]
        return m

    main, rig_main = main_of(""), main_of("rig_")
    result: dict[str, Any] = {
        "plan": {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s,
                 "rig_duration_s": plan.rig_duration_s, "rig_window_s": plan.rig_window_s,
                 "skipped": [v.key for v in skipped], "skipped_labels": [v.label for v in skipped],
                 "overrides": list(overrides), "config": config, "rig": rig_config,
                 "reproduced_within": REPRODUCED_WITHIN, "nearly_constant": NEARLY_CONSTANT,
                 "sensitivity_amplitude_N": SENSITIVITY_AMPLITUDE_N},
        "operating_point": _operating_point(paper), "rig_operating_point": _operating_point(rig),
        "cases": figures, "main": main, "headline": headline(main), "sensitivity": sensitivity(figures, run_variants),
        "rig": {"main": rig_main, "headline": headline(rig_main)},
        "resumed_cases": sum(r.resumed for r in results), "sweep_s": t_sweep,
    }
    for part, m in ((result, main), (result["rig"], rig_main)):
        part["claims"] = claims(m, part["headline"], (paper if m is main else rig).set_point_m)
        part["objective"] = claim_objective(m)
    files = fig4(paper.cfg, paper.set_point_m, paper.passive_Pa, out)
    files += fig7(traj["paper"], paper.set_point_m, plan.duration_s, plan.window_s, out, "fig7_trajectories",
                  "paper profile")
    files += fig7(traj["rig"], rig.set_point_m, plan.rig_duration_s, plan.rig_window_s, out,
                  "fig7_trajectories_rig", "realizable rig")
    files += fig8(main, rig_main, out)
    files.append(write_sensitivity_csv(result["sensitivity"], out))
    result["elapsed_s"] = time.perf_counter() - t_start
    files.append(write_report(result, out))
    result["files"] = [str(p) for p in files] + [str(out / "results.json")]
    (out / "results.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    return result


def _operating_point(p: _Profile) -> dict[str, Any]:
    c = p.cfg.control
    return {"config": p.config, "set_point_m": p.set_point_m, "passive_supply_pressure_Pa": p.passive_Pa,
            "start_supply_pressure_Pa": p.start_Pa, "passive_valve_voltage_V": c.passive_valve_voltage_V,
            "valve_gain_Pa_per_V": p.ksv, "rate_hz": p.rate_hz, "derivative_filter_s": c.derivative_filter_s,
            "gains": [c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm], "law": c.law,
            "estimator": p.cfg.estimator.mode, "gap_noise_m": p.gap_noise_m}
