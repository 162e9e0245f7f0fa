"""``rigctl study paper``: the paper's section III on the simulated rig (Figs. 4, 7, 8).

For each load amplitude A_D (25, 35, 50, 75 N) of the paper's axial load
``F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D`` two recorded sessions run
on the virtual clock through the same loop and simulated rig as ``rigctl run``
(:func:`rigctl.studies.sweep.run_sweep`, cases in parallel, resumable run folders under
``OUT/runs/<case>/``):

* the passive bearing (THB): ``control.mode = "passive"``, a constant valve voltage,
  i.e. a constant supply pressure;
* the active bearing (ATHB): the PID with the paper's gains 7.5 / 15 / 0.05.

Then small one-at-a-time sensitivity sweeps at A_D = 50 N over every assumption the
paper leaves open (gains, taper fraction, cavitation, set point, passive supply
pressure, the chamber's force). The figures are computed over the analysis window,
the last ``window_s`` of each run, from the simulated rig's true gap (``true_gap_m``:
no probe noise or runout) and the friction power loss sampled at 100 Hz.

Definitions (the paper does not define its "magnitude of oscillation"):

* ``pp``: peak-to-peak of the gap over the analysis window, max(h) - min(h). The
  headline uses it: it measures the motion alone, whatever the mean gap.
* ``maxdev``: the largest deviation from the set point, max |h - h_sp|, which also
  counts a mean gap off the set point (the paper's "as close to the set point as
  possible").

Outputs in OUT: ``pressure.png``, ``temperature.png`` (Fig. 4), ``fig7_trajectories.png``
and ``.csv``, ``fig8_comparison.png`` and ``.csv``, ``sensitivity.csv``,
``results.json`` and ``report.md``.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rigctl.config import ConfigError
from rigctl.control.frame import SafetyState
from rigctl.studies.sweep import QUICK_SETS

#: The paper's load amplitudes A_D, N.
AMPLITUDES_N: tuple[float, ...] = (25.0, 35.0, 50.0, 75.0)
#: The amplitude of the sensitivity sweeps, N.
SENSITIVITY_AMPLITUDE_N = 50.0
#: The paper's headline figures: up to 85 % less oscillation, 42 % less friction power loss.
PAPER_OSCILLATION_REDUCTION = 0.85
PAPER_POWER_REDUCTION = 0.42
#: Power loss sampling rate, Hz (the paper's 100 Hz).
POWER_SAMPLE_HZ = 100.0
#: Trajectories written to the Fig. 7 CSV at this rate, Hz (the loop runs at 2 kHz).
TRAJECTORY_CSV_HZ = 1000.0
#: "Nearly constant over A_D": spread (max - min) / mean below this.
NEARLY_CONSTANT = 0.15
#: A reduction is "reproduced" within this many percentage points of the paper's.
REPRODUCED_WITHIN = 0.10



@dataclass(frozen=True)
class Plan:
    """Durations of a study, s.

    The PID's integral (Ki/Kp = 2 1/s) settles the mean gap in a few seconds; the
    load's slowest component is 8 Hz (its pattern repeats every 2 pi / (w/10) = 0.126 s
    at 500 rad/s), so a 4 s window holds about 32 periods.
    """

    duration_s: float
    window_s: float
    quick: bool
    skipped: tuple[str, ...] = ()


FULL = Plan(duration_s=12.0, window_s=4.0, quick=False)
QUICK = Plan(duration_s=8.0, window_s=2.0, quick=True, skipped=("taper", "cavitation"))


@dataclass(frozen=True)
class Variant:
    """One assumption changed (or the baseline) at the sensitivity amplitude.

    Attributes:
        key: short name (case folder prefix).
        group: the assumption it probes (``gains``, ``taper``, ``cavitation``,
            ``set_point``, ``passive_pressure``, ``chamber``), or ``baseline``.
        label: what changed, for the report.
        sets: ``--set`` overrides (besides the passive voltage, computed per variant).
        modes: which bearings it changes (the other is the baseline's).
        passive_scale: the passive supply pressure relative to the one that floats the
            unloaded rotor at the set point.
        mean_load: size the passive pressure to float the rotor at the set point under
            its weight plus the mean load A_D (instead of its weight alone).
        new_table: needs its own film table (skipped by --quick).
    """

    key: str
    group: str
    label: str
    sets: tuple[str, ...] = ()
    modes: tuple[str, ...] = ("passive", "active")
    passive_scale: float = 1.0
    mean_load: bool = False
    new_table: bool = False


def variants(gains: tuple[float, float, float], set_point_m: float) -> list[Variant]:
    """The one-at-a-time sensitivity variants around the base configuration."""
    kp, ki, kd = gains

    def g(f: float) -> tuple[str, ...]:
        return (f"control.kp_V_per_mm={kp * f!r}", f"control.ki_V_per_mm_s={ki * f!r}",
                f"control.kd_V_s_per_mm={kd * f!r}")

    def sp(d: float) -> tuple[str, ...]:
        return (f"control.set_point_m={set_point_m + d!r}",)

    return [
        Variant("gains_x0.5", "gains", "gains x 0.5 (= valve gain x 0.5)", g(0.5), ("active",)),
        Variant("gains_x2", "gains", "gains x 2 (= valve gain x 2)", g(2.0), ("active",)),
        Variant("taper_0.3", "taper", "taper fraction 0.3", ("bearing.taper_fraction=0.3",), new_table=True),
        Variant("taper_0.7", "taper", "taper fraction 0.7", ("bearing.taper_fraction=0.7",), new_table=True),
        Variant("full_film", "cavitation", "cavitation: full film (negative pressures kept)",
                ('solver.cavitation="full_film"',), new_table=True),
        Variant("sp_-10um", "set_point", "set point - 10 um", sp(-10e-6)),
        Variant("sp_+10um", "set_point", "set point + 10 um", sp(+10e-6)),
        Variant("ps_-30pct", "passive_pressure", "passive supply pressure - 30 %", (), ("passive",), 0.7),
        Variant("ps_+30pct", "passive_pressure", "passive supply pressure + 30 %", (), ("passive",), 1.3),
        Variant("no_chamber", "chamber", "load capacity without the chamber's pi R_in^2 p_s",
                ("sim.chamber_force=false",)),
    ]


# ------------------------------------------------------------------ operating point
def _table_and_sim(cfg: Any, progress: bool = True):
    """The film table and SimConfig of a configuration (built and cached if missing)."""
    from drivers.film_cache import load_or_build
    from drivers.backends.sim import SimConfig

    sim = SimConfig.model_validate(cfg.sim)
    return load_or_build(cfg.model_part(), sim.table, cache_dir=sim.table_cache_dir, progress=progress), sim


def float_pressure(cfg: Any, extra_load_N: float = 0.0, progress: bool = True) -> float:
    """The supply pressure (gauge, Pa) at which the rotor rests at ``control.set_point_m``.

    The film (with or without the chamber, as ``sim.chamber_force`` says) carries the
    rotor's weight plus ``extra_load_N`` at the set point with hdot = 0; bisection on
    the film table, whose force rises monotonically with p_s.
    """
    table, sim = _table_and_sim(cfg, progress)
    h = cfg.control.set_point_m
    area = 0.0 if sim.chamber_force else math.pi * cfg.bearing.r_in_m ** 2
    need = sim.rotor_mass_kg * sim.gravity_m_s2 + extra_load_N

    def f(p: float) -> float:
        return table.force(h, p, 0.0) - area * p - need

    lo, hi = 0.0, sim.valve_gain_Pa_per_V * sim.valve_max_V
    if f(lo) > 0:
        raise ConfigError(
            f"control.set_point_m = {h:g}: the film alone carries {need:.4g} N there at 0 Pa supply pressure; "
            "allowed: a set point the rotor sinks below without supply pressure (a larger gap)")
    if f(hi) < 0:
        raise ConfigError(
            f"control.set_point_m = {h:g}: even {hi:g} Pa (sim.valve_max_V x sim.valve_gain_Pa_per_V) "
            f"does not carry {need:.4g} N there; allowed: a smaller set point or a larger valve gain")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


# ------------------------------------------------------------------ figures of a run
def run_figures(frames: np.ndarray, set_point_m: float, window_s: float, rate_hz: float,
                valve_limits_V: tuple[float, float]) -> dict[str, float]:
    """The study's figures of one run over its last ``window_s`` (SI, plus um/kPa copies).

    ``pp_m`` peak-to-peak of the true gap, ``maxdev_m`` largest |h - h_sp|, ``std_m``,
    ``gap_mean_m``, ``gap_min_m``, ``power_mean_W`` (sampled at 100 Hz), the supply
    pressure mean and range (Pa), the valve's time at a limit (fraction) and in contact.
    """
    t_end = float(frames["t_s"][-1])
    # A safety trip (e.g. the rotor lifting past safety.max_gap_m) puts the rig in its
    # safe state: what follows is not the bearing's behaviour under the load.
    tripped = bool(np.any(frames["safety"] == SafetyState.TRIPPED))
    w = frames[frames["t_s"] >= t_end - window_s + 0.5 / rate_hz]
    if len(w) < 10:
        raise ValueError(f"analysis window of {window_s} s holds only {len(w)} frames")
    h = w["true_gap_m"]
    decim = max(1, int(round(rate_hz / POWER_SAMPLE_HZ)))
    power = w["power_loss_W"][w["tick"] % decim == 0]
    ps = w["supply_pressure_Pa"]
    v = w["valve_voltage_V"]
    lo, hi = valve_limits_V
    return {
        "gap_mean_m": float(h.mean()),
        "gap_min_m": float(h.min()),
        "gap_max_m": float(h.max()),
        "pp_m": float(h.max() - h.min()),
        "maxdev_m": float(np.abs(h - set_point_m).max()),
        "std_m": float(h.std()),
        "power_mean_W": float(np.nanmean(power)),
        "supply_pressure_mean_Pa": float(ps.mean()),
        "supply_pressure_min_Pa": float(ps.min()),
        "supply_pressure_max_Pa": float(ps.max()),
        "valve_saturated_fraction": float(np.mean((v <= lo + 1e-9) | (v >= hi - 1e-9))),
        "contact_fraction": float(np.mean(w["contact"] != 0)),
        "tripped": tripped,
        "window_s": float(window_s),
        "set_point_m": float(set_point_m),
    }


def _reduction(passive: float, active: float) -> float:
    """1 - active / passive (positive: the active bearing has less)."""
    return 1.0 - active / passive if passive else math.nan


def _red(p: dict[str, Any], a: dict[str, Any], key: str) -> float:
    """The reduction of figure ``key`` of run ``a`` against ``p``; NaN if either tripped."""
    if p.get("tripped") or a.get("tripped"):
        return math.nan
    return _reduction(p[key], a[key])


def _spread(values: Sequence[float]) -> float:
    """(max - min) / mean."""
    a = np.asarray(values, float)
    return float((a.max() - a.min()) / a.mean())


def _increasing(values: Sequence[float]) -> bool:
    return all(b > a for a, b in zip(values, values[1:]))


# ------------------------------------------------------------------ the study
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
    from rigctl.rig_config import load_rig_config
    from rigctl.studies.sweep import Case, run_sweep

    t_start = time.perf_counter()
    plan = QUICK if quick else FULL
    out = Path(out)
    _check_out(out, plan, config_path, overrides)
    common = tuple(overrides) + (QUICK_SETS if quick else ()) + (
        f"loop.duration_s={plan.duration_s!r}",
        # The run summaries' steady-state figures then cover the analysis window too.
        f"loop.settle_s={plan.duration_s - plan.window_s!r}",
        'sim.load.kind="paper"',
    )
    base_cfg, _ = load_rig_config(config_path, common)
    c = base_cfg.control
    sp0 = c.set_point_m
    from drivers.backends.sim import SimConfig

    sim0 = SimConfig.model_validate(base_cfg.sim)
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

    from rigctl.data.runs import open_run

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
    headline = _headline(main)
    claims = _claims(main, headline, sp0)
    sens = _sensitivity(figures, run_variants)

    files = []
    files += _fig4(base_cfg, sp0, p_float0, out)
    files += _fig7(t_traj, traj, sp0, plan, out)
    files += _fig8(main, out)
    files.append(_write_sensitivity_csv(sens, out))
    result = {
        "plan": {"quick": plan.quick, "duration_s": plan.duration_s, "window_s": plan.window_s,
                 "skipped": [v.key for v in skipped], "overrides": list(overrides),
                 "config": str(config_path) if config_path else "config/sim.toml"},
        "operating_point": {"set_point_m": sp0, "passive_supply_pressure_Pa": p_float0,
                            "passive_valve_voltage_V": voltage(p_float0), "valve_gain_Pa_per_V": ksv,
                            "gains": [c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm]},
        "cases": figures,
        "main": main,
        "headline": headline,
        "claims": claims,
        "sensitivity": sens,
        "resumed_cases": sum(r.resumed for r in results),
        "sweep_s": t_sweep,
    }
    result["elapsed_s"] = time.perf_counter() - t_start
    files.append(_write_report(result, skipped, out))
    result["files"] = [str(p) for p in files] + [str(out / "results.json")]
    (out / "results.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    return result


def _headline(main: dict[str, list[dict]]) -> dict[str, Any]:
    """Reductions per A_D (pp, maxdev, power) and the headline figures."""
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    red_pp = [_red(p, a, "pp_m") for p, a in zip(P, A)]
    red_dev = [_red(p, a, "maxdev_m") for p, a in zip(P, A)]
    red_pw = [_red(p, a, "power_mean_W") for p, a in zip(P, A)]
    red_pp_m = [_red(p, a, "pp_m") for p, a in zip(M, A)]
    red_pw_m = [_red(p, a, "power_mean_W") for p, a in zip(M, A)]
    return {
        "amplitudes_N": list(AMPLITUDES_N),
        "oscillation_reduction_pp": red_pp,
        "oscillation_reduction_maxdev": red_dev,
        "power_reduction": red_pw,
        "oscillation_reduction_pp_vs_mean_load_passive": red_pp_m,
        "power_reduction_vs_mean_load_passive": red_pw_m,
        # "up to": the best over A_D, as the paper words it.
        "oscillation_reduction_max": float(np.nanmax(red_pp)),
        "oscillation_reduction_maxdev_max": float(np.nanmax(red_dev)),
        "power_reduction_mean": float(np.nanmean(red_pw)),
        "power_reduction_max": float(np.nanmax(red_pw)),
        "mean_load_passive_tripped": [bool(m["tripped"]) for m in M],
        "paper_oscillation_reduction": PAPER_OSCILLATION_REDUCTION,
        "paper_power_reduction": PAPER_POWER_REDUCTION,
        "spread_active_pp": _spread([a["pp_m"] for a in A]),
        "spread_passive_pp": _spread([p["pp_m"] for p in P]),
        "spread_active_power": _spread([a["power_mean_W"] for a in A]),
        "spread_passive_power": _spread([p["power_mean_W"] for p in P]),
    }


def _verdict(measured: float, paper: float) -> str:
    if abs(measured - paper) <= REPRODUCED_WITHIN:
        return "reproduced"
    if measured > 0 and paper > 0:
        return "partly (same direction, other size)"
    return "not reproduced"


def _claims(main: dict[str, list[dict]], h: dict[str, Any], sp: float) -> list[dict[str, str]]:
    """Each claim of the paper's section III with what the model gives and a verdict."""
    P, A = main["passive"], main["active"]
    pp = lambda rows: [r["pp_m"] * 1e6 for r in rows]  # noqa: E731
    pw = lambda rows: [r["power_mean_W"] for r in rows]  # noqa: E731
    mean_dev = max(abs(a["gap_mean_m"] - sp) for a in A) * 1e6
    out = []

    def add(claim: str, measured: str, verdict: str) -> None:
        out.append({"claim": claim, "measured": measured, "verdict": verdict})

    def nums(v: Sequence[float], fmt: str = ".1f") -> str:
        return ", ".join(format(x, fmt) for x in v)

    add("up to 85 % less oscillation (ATHB vs THB)",
        f"peak-to-peak reduction {nums([100 * x for x in h['oscillation_reduction_pp']], '.0f')} % "
        f"at A_D = 25/35/50/75 N (best {100 * h['oscillation_reduction_max']:.0f} %); largest deviation "
        f"from the set point {nums([100 * x for x in h['oscillation_reduction_maxdev']], '.0f')} %",
        _verdict(h["oscillation_reduction_max"], PAPER_OSCILLATION_REDUCTION))
    add("the ATHB's oscillation is nearly constant over A_D",
        f"ATHB peak-to-peak {nums(pp(A))} um (spread {100 * h['spread_active_pp']:.0f} %)",
        "reproduced" if h["spread_active_pp"] < NEARLY_CONSTANT else "not reproduced")
    add("the THB's oscillation grows with A_D",
        f"THB peak-to-peak {nums(pp(P))} um", "reproduced" if _increasing(pp(P)) else "not reproduced")
    add("42 % less friction power loss",
        f"reduction {nums([100 * x for x in h['power_reduction']], '.0f')} % (mean {100 * h['power_reduction_mean']:.0f} %)",
        _verdict(h["power_reduction_mean"], PAPER_POWER_REDUCTION))
    add("the ATHB's power loss is constant over A_D",
        f"ATHB {nums(pw(A), '.2f')} W (spread {100 * h['spread_active_power']:.0f} %)",
        "reproduced" if h["spread_active_power"] < NEARLY_CONSTANT else "not reproduced")
    add("the THB's power loss grows with A_D",
        f"THB {nums(pw(P), '.2f')} W", "reproduced" if _increasing(pw(P)) else "not reproduced")
    add("the ATHB's position only slightly deviates from the set point",
        f"ATHB mean gap within {mean_dev:.2f} um of the set point; THB mean gap "
        f"{nums([p['gap_mean_m'] * 1e6 for p in P])} um",
        "reproduced (mean gap)" if mean_dev < 3.0 else "not reproduced")
    return out


def _sensitivity(figures: dict[str, dict], run_variants: Sequence[Variant]) -> list[dict[str, Any]]:
    """Figures at the sensitivity amplitude per variant (a bearing the variant leaves
    alone is the baseline's)."""
    a = f"A{SENSITIVITY_AMPLITUDE_N:g}"
    rows = []
    for key, group, label, modes in [("baseline", "baseline", "baseline", ())] + [
            (v.key, v.group, v.label, v.modes) for v in run_variants]:
        p = figures[f"{key}_passive_{a}"] if "passive" in modes else figures[f"passive_{a}"]
        ac = figures[f"{key}_active_{a}"] if "active" in modes else figures[f"active_{a}"]
        rows.append({
            "variant": key, "group": group, "label": label,
            "passive_gap_mean_um": p["gap_mean_m"] * 1e6, "active_gap_mean_um": ac["gap_mean_m"] * 1e6,
            "passive_pp_um": p["pp_m"] * 1e6, "active_pp_um": ac["pp_m"] * 1e6,
            "passive_maxdev_um": p["maxdev_m"] * 1e6, "active_maxdev_um": ac["maxdev_m"] * 1e6,
            "passive_power_W": p["power_mean_W"], "active_power_W": ac["power_mean_W"],
            "passive_pressure_kPa": p["supply_pressure_mean_Pa"] / 1e3,
            "active_pressure_kPa": ac["supply_pressure_mean_Pa"] / 1e3,
            "oscillation_reduction_pp": _red(p, ac, "pp_m"),
            "oscillation_reduction_maxdev": _red(p, ac, "maxdev_m"),
            "power_reduction": _red(p, ac, "power_mean_W"),
            "tripped": bool(p["tripped"] or ac["tripped"]),
            "active_valve_saturated_fraction": ac["valve_saturated_fraction"],
        })
    return rows


# ------------------------------------------------------------------ outputs
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig4(cfg: Any, set_point_m: float, p_s: float, out: Path) -> list[Path]:
    """Fig. 4: pressure and temperature maps at the set point gap and its supply pressure."""
    from model import Problem, solve
    from rigctl.studies.plots import film_maps

    pr = Problem.from_config(cfg.model_part())
    res = solve(pr, film_thickness_m=set_point_m, supply_pressure_Pa=p_s, thermal=True)
    return film_maps(pr, res, out)


def _fig7(t: np.ndarray | None, traj: dict[str, np.ndarray], sp: float, plan: Plan, out: Path) -> list[Path]:
    """Fig. 7: the rotor's trajectories (true gap vs time) per A_D, passive and active."""
    assert t is not None
    csv = out / "fig7_trajectories.csv"
    names = [f"{m}_A{a:g}" for a in AMPLITUDES_N for m in ("passive", "active")]
    n = min(len(t), *(len(traj[k]) for k in names))
    cols = [t[:n]] + [traj[k][:n] * 1e6 for k in names]
    header = "t_s," + ",".join(f"{k}_gap_um" for k in names)
    np.savetxt(csv, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.6g")
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, sharey=True)
    for ax, a, letter in zip(axes.flat, AMPLITUDES_N, "abcd"):
        ax.plot(t[:n], traj[f"passive_A{a:g}"][:n] * 1e6, lw=0.6, color="tab:red", label="THB (passive)")
        ax.plot(t[:n], traj[f"active_A{a:g}"][:n] * 1e6, lw=0.6, color="tab:blue", label="ATHB (active, PID)")
        ax.axhline(sp * 1e6, color="k", ls="--", lw=0.8, label="set point")
        ax.axvspan(plan.duration_s - plan.window_s, plan.duration_s, color="0.9", zorder=-1)
        ax.set_title(f"{letter}) A_D = {a:g} N", fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time, s")
    for ax in axes[:, 0]:
        ax.set_ylabel("axial gap h, um")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Rotor trajectories under F(t) (grey: analysis window)", fontsize=11)
    fig.tight_layout()
    png = out / "fig7_trajectories.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [png, csv]


_FIG8_COLS = ("amplitude_N", "bearing", "gap_mean_um", "pp_um", "maxdev_um", "std_um", "power_mean_W",
              "supply_pressure_mean_kPa", "valve_saturated_fraction", "tripped")


def _fig8(main: dict[str, list[dict]], out: Path) -> list[Path]:
    """Fig. 8: magnitude of oscillation and mean power loss vs A_D, passive and active."""
    csv = out / "fig8_comparison.csv"
    lines = [",".join(_FIG8_COLS)]
    labels = {"passive": "THB", "active": "ATHB", "passive_mean_load": "THB_mean_load"}
    for key, rows in main.items():
        for r in rows:
            lines.append(",".join(str(x) for x in (
                f"{r['amplitude_N']:g}", labels[key], f"{r['gap_mean_m'] * 1e6:.3f}", f"{r['pp_m'] * 1e6:.3f}",
                f"{r['maxdev_m'] * 1e6:.3f}", f"{r['std_m'] * 1e6:.3f}", f"{r['power_mean_W']:.4f}",
                f"{r['supply_pressure_mean_Pa'] / 1e3:.4f}", f"{r['valve_saturated_fraction']:.4f}",
                int(r["tripped"]))))
    csv.write_text("\n".join(lines) + "\n")
    plt = _pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    ad = list(AMPLITUDES_N)
    style = {"passive": ("tab:red", "o", "THB (passive)"), "active": ("tab:blue", "s", "ATHB (active)"),
             "passive_mean_load": ("tab:orange", "^", "THB sized for the mean load")}
    for key, rows in main.items():
        col, mk, lab = style[key]
        # A tripped run's figures are those of the safe state, not of the bearing.
        rows = [r if not r["tripped"] else dict(r, pp_m=math.nan, maxdev_m=math.nan, power_mean_W=math.nan)
                for r in rows]
        ls = ":" if key == "passive_mean_load" else "-"
        a1.plot(ad, [r["pp_m"] * 1e6 for r in rows], ls, color=col, marker=mk, label=f"{lab}: peak-to-peak")
        a1.plot(ad, [r["maxdev_m"] * 1e6 for r in rows], "--", color=col, marker=mk, mfc="none", alpha=0.6,
                label=f"{lab}: max |h - h_sp|")
        a2.plot(ad, [r["power_mean_W"] for r in rows], ls, color=col, marker=mk, label=lab)
    a1.set_title("a) magnitude of oscillation (analysis window)", fontsize=10)
    a1.set_xlabel("A_D, N")
    a1.set_ylabel("um")
    a1.legend(fontsize=7)
    a2.set_title("b) mean friction power loss (sampled at 100 Hz)", fontsize=10)
    a2.set_xlabel("A_D, N")
    a2.set_ylabel("W")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.set_xticks(ad)
    fig.tight_layout()
    png = out / "fig8_comparison.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [png, csv]


_SENS_COLS = ("variant", "group", "passive_gap_mean_um", "active_gap_mean_um", "passive_pp_um", "active_pp_um",
              "passive_maxdev_um", "active_maxdev_um", "passive_power_W", "active_power_W", "passive_pressure_kPa",
              "active_pressure_kPa", "oscillation_reduction_pp", "oscillation_reduction_maxdev", "power_reduction",
              "active_valve_saturated_fraction")


def _write_sensitivity_csv(rows: list[dict], out: Path) -> Path:
    p = out / "sensitivity.csv"
    lines = [",".join(_SENS_COLS)]
    for r in rows:
        lines.append(",".join(r[k] if isinstance(r[k], str) else f"{r[k]:.6g}" for k in _SENS_COLS))
    p.write_text("\n".join(lines) + "\n")
    return p


def pct(x: float) -> str:
    """A reduction (fraction) as signed percent, or n/a."""
    return f"{100 * x:+.0f} %" if math.isfinite(x) else "n/a"


def _write_report(res: dict[str, Any], skipped: Sequence[Variant], out: Path) -> Path:
    """report.md: headline next to the paper's, definitions, claims, assumptions, sensitivity."""
    h, main, op, plan = res["headline"], res["main"], res["operating_point"], res["plan"]
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    L: list[str] = []
    w = L.append
    w("# The paper study: THB vs ATHB on the simulated rig\n")
    w(f"{'Quick run (coarse film grid, small table, short runs: figures indicative only)' if plan['quick'] else 'Full run'}: "
      f"{plan['duration_s']:g} s per case on the virtual clock, analysis window the last {plan['window_s']:g} s; "
      f"configuration `{plan['config']}`" + (f" with `{' '.join(plan['overrides'])}`" if plan["overrides"] else "")
      + f"; {len(res['cases'])} cases ({res['resumed_cases']} resumed); {res['elapsed_s']:.0f} s in all.\n")
    w("## Headline\n")
    w("Reductions are 1 - ATHB / THB at each A_D (positive: the active bearing has less).\n")
    w("| figure | paper | this model | per A_D = 25 / 35 / 50 / 75 N |")
    w("|---|---|---|---|")
    w(f"| oscillation (peak-to-peak), best over A_D | up to 85 % | {pct(h['oscillation_reduction_max'])} | "
      + " / ".join(pct(x) for x in h["oscillation_reduction_pp"]) + " |")
    w(f"| oscillation (largest deviation from the set point), best | up to 85 % | "
      f"{pct(h['oscillation_reduction_maxdev_max'])} | " + " / ".join(pct(x) for x in h["oscillation_reduction_maxdev"]) + " |")
    w(f"| friction power loss, mean over A_D | 42 % | {pct(h['power_reduction_mean'])} | "
      + " / ".join(pct(x) for x in h["power_reduction"]) + " |")
    w("| oscillation vs a THB sized for the mean load | - | | "
      + " / ".join(pct(x) for x in h["oscillation_reduction_pp_vs_mean_load_passive"]) + " |")
    w("| power loss vs a THB sized for the mean load | - | | "
      + " / ".join(pct(x) for x in h["power_reduction_vs_mean_load_passive"]) + " |")
    w("")
    w("Per bearing (analysis window; true gap of the simulated rig):\n")
    w("| A_D, N | bearing | mean gap, um | peak-to-peak, um | max \\|h - h_sp\\|, um | power loss, W | mean p_s, kPa | safety trip |")
    w("|---|---|---|---|---|---|---|---|")
    for rows, name in ((P, "THB"), (A, "ATHB"), (M, "THB, mean load")):
        for r in rows:
            w(f"| {r['amplitude_N']:g} | {name} | {r['gap_mean_m'] * 1e6:.1f} | {r['pp_m'] * 1e6:.1f} | "
              f"{r['maxdev_m'] * 1e6:.1f} | {r['power_mean_W']:.2f} | {r['supply_pressure_mean_Pa'] / 1e3:.2f} | "
              f"{'yes' if r['tripped'] else 'no'} |")
    w("")
    w("## The paper's claims\n")
    w("| claim | this model | verdict |")
    w("|---|---|---|")
    for c in res["claims"]:
        w(f"| {c['claim']} | {c['measured']} | {c['verdict']} |")
    w("")
    w(f"Verdicts: a reduction is *reproduced* within {100 * REPRODUCED_WITHIN:.0f} percentage points of the "
      f"paper's; *nearly constant* means a spread (max - min) / mean below {100 * NEARLY_CONSTANT:.0f} %; "
      "*grows* means strictly increasing over the four amplitudes.\n")
    w("### Why\n")
    w(_why(res))
    w("## Definitions\n")
    w(f"- **Magnitude of oscillation** (the paper does not define it). Two measures over the analysis window "
      f"(the last {plan['window_s']:g} s, after the mean gap has settled), on the simulated rig's true gap "
      "(`true_gap_m`, without the probes' noise and the 1 um runout):\n"
      "  - *peak-to-peak*: max(h) - min(h). **The headline uses this one**: it measures the motion alone, "
      "whatever the mean gap, which is what \"stability of motion\" asks; a bearing whose mean gap sinks is "
      "not counted as oscillating more for that.\n"
      "  - *largest deviation from the set point*: max |h - h_sp|. It also counts the mean gap's offset, the "
      "paper's \"as close to the set point as possible\"; the passive bearing's sinking mean shows up here.\n"
      "- **Mean friction power loss**: N_FR = M_FR w from the film (`power_loss_W`), sampled at 100 Hz "
      "(every 20th tick of the 2 kHz loop) over the analysis window and averaged, as the paper does.\n"
      "- **THB** (passive): `control.mode = \"passive\"`, a constant valve voltage, i.e. a constant supply "
      "pressure. **ATHB**: the PID on the gap error with the paper's gains.\n"
      "- **Load**: F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D with w = 500 rad/s: 8 Hz and 24 Hz "
      "components of A_D/2 each on a mean of -A_D (towards the bearing, like the weight), between -2 A_D and 0.\n")
    w("## Assumptions the paper leaves open, and their effect\n")
    w(f"Each is varied one at a time at A_D = {SENSITIVITY_AMPLITUDE_N:g} N; the table below gives the figures.\n")
    w(f"1. **Gain units and valve gain.** The gains 7.5 / 15 / 0.05 are read per millimetre of gap error "
      f"(V/mm, V/(mm s), V s/mm) with a servovalve of {op['valve_gain_Pa_per_V'] / 1e3:g} kPa/V "
      "(docs/control.md: stable with 13 dB gain margin; per micrometre no valve gain that carries the load is "
      "stable). Only the product of gain and valve gain matters to the loop, so gains x 0.5 / x 2 are also "
      "valve gain x 0.5 / x 2 (the passive bearing is unchanged: its pressure is set directly).")
    w("2. **Taper fraction.** The paper gives the taper angle (0.25 deg) but not how much of each pad it "
      "covers: 0.5 here; 0.3 and 0.7 probed.")
    w("3. **Cavitation model.** Reynolds (negative gauge pressures clipped at 0) here; full film probed.")
    w(f"4. **Set point.** {op['set_point_m'] * 1e6:g} um, where the unloaded rotor floats at the passive "
      "supply pressure; +-10 um probed (the passive pressure follows: it floats the rotor at the new set point).")
    w(f"5. **Passive supply pressure.** {op['passive_supply_pressure_Pa'] / 1e3:.2f} kPa "
      f"({op['passive_valve_voltage_V']:.3f} V): the pressure at which the rotor rests at the set point under "
      "its weight (F(0) = 0), so both bearings start at the same operating point and the THB sinks under the "
      "mean load. Probed: -30 % / +30 %, and a THB sized for the mean load (resting at the set point under "
      "m g + A_D, at every A_D: the table above).")
    w("6. **Chamber force.** The paper's load capacity R_Y integrates the pressure over the pads; the central "
      "feeding chamber's pi R_in^2 p_s also pushes on the disk. Included here (`sim.chamber_force = true`); "
      "excluded probed (the passive pressure then rises to float the rotor at the set point).")
    w("7. Not from the paper, fixed here: 2 kHz loop, 1 ms derivative filter, clamping anti-windup, valve "
      "0..10 V, sensor 1 as the gap signal, 0.1 um probe noise and 1 um runout, 16-bit ADC, seed 0.\n")
    if skipped:
        w("**Skipped in this run** (each needs a film table of its own; run without `--quick`): "
          + ", ".join(v.label for v in skipped) + ".\n")
    w(f"### Sensitivity at A_D = {SENSITIVITY_AMPLITUDE_N:g} N\n")
    w("| variant | THB mean gap, um | ATHB mean gap, um | THB p-p, um | ATHB p-p, um | osc. reduction (p-p) | "
      "osc. reduction (max dev) | THB power, W | ATHB power, W | power reduction | ATHB valve at a limit |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in res["sensitivity"]:
        w(f"| {r['label']} | {r['passive_gap_mean_um']:.1f} | {r['active_gap_mean_um']:.1f} | {r['passive_pp_um']:.1f} | "
          f"{r['active_pp_um']:.1f} | {pct(r['oscillation_reduction_pp'])} | {pct(r['oscillation_reduction_maxdev'])} | "
          f"{r['passive_power_W']:.2f} | {r['active_power_W']:.2f} | {pct(r['power_reduction'])} | "
          f"{100 * r['active_valve_saturated_fraction']:.0f} % |")
    w("")
    w(_sensitivity_text(res["sensitivity"]))
    w("## Files\n")
    w("- `pressure.png`, `temperature.png`: Fig. 4, the film at the set point gap and the passive supply pressure.\n"
      "- `fig7_trajectories.png` / `.csv`: Fig. 7, true gap vs time per A_D, THB and ATHB (CSV at 1 kHz, um).\n"
      "- `fig8_comparison.png` / `.csv`: Fig. 8, magnitude of oscillation (both measures) and mean power loss vs A_D.\n"
      "- `sensitivity.csv`, `results.json` (every figure of every case), `runs/<case>/`: the recorded runs "
      "(`rigctl replay`, `rigctl.data.runs.open_run`).\n")
    p = out / "report.md"
    p.write_text("\n".join(L) + "\n")
    return p


def _why(res: dict[str, Any]) -> str:
    """The physics behind the verdicts, with this run's numbers."""
    h, main = res["headline"], res["main"]
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    i = AMPLITUDES_N.index(SENSITIVITY_AMPLITUDE_N)
    sens = {r["variant"]: r for r in res["sensitivity"]}
    # The headings follow this run's verdicts (claims 0: oscillation, 3: power loss).
    v_osc, v_pow = res["claims"][0]["verdict"], res["claims"][3]["verdict"]
    lines = [
        f"- **The active bearing holds its set point; the passive one sinks.** The ATHB's mean gap stays at "
        f"{A[i]['gap_mean_m'] * 1e6:.1f} um at A_D = 50 N by raising the mean supply pressure to "
        f"{A[i]['supply_pressure_mean_Pa'] / 1e3:.1f} kPa; the THB at constant "
        f"{P[i]['supply_pressure_mean_Pa'] / 1e3:.1f} kPa sinks to {P[i]['gap_mean_m'] * 1e6:.1f} um under the mean "
        f"load -A_D (from {P[0]['gap_mean_m'] * 1e6:.1f} um at 25 N to {P[-1]['gap_mean_m'] * 1e6:.1f} um at 75 N).",
        f"- **Power loss: {v_pow}.** Friction goes as 1/h: the ATHB's larger gap costs less "
        f"({A[0]['power_mean_W']:.1f}..{A[-1]['power_mean_W']:.1f} W against the THB's "
        f"{P[0]['power_mean_W']:.1f}..{P[-1]['power_mean_W']:.1f} W), nearly constant because its gap is. The "
        f"reduction ({pct(h['power_reduction'][0])} at 25 N to {pct(h['power_reduction'][-1])} at 75 N) is set by "
        "how far the THB sinks, i.e. by the passive supply pressure assumed; against a THB sized for the mean load "
        f"(about the same mean gap) the power reduction is {_by_ad(h['power_reduction_vs_mean_load_passive'], M)}.",
        f"- **Oscillation: {v_osc}.** The film is much softer at the ATHB's gap than at the sunk THB's "
        "(K grows roughly as 1/h^3, and the squeeze damping likewise), and the loop cannot make up for it at the "
        "load's frequencies: with the valve's 32 Hz corner (T_sv = 5 ms) the PID rejects only about 30 % of the "
        "8 Hz and 24 Hz components (sensitivity 0.72 / 0.70, docs/control.md). So the ATHB oscillates "
        f"{'more' if A[i]['pp_m'] > P[i]['pp_m'] else 'less'} than the THB ({A[i]['pp_m'] * 1e6:.0f} against "
        f"{P[i]['pp_m'] * 1e6:.0f} um peak-to-peak at 50 N), and grows with A_D "
        f"({A[0]['pp_m'] * 1e6:.0f} to {A[-1]['pp_m'] * 1e6:.0f} um). Where the load lifts off (F -> 0) the "
        "larger supply pressure the ATHB needs for the mean load pushes the rotor far up.",
        f"- **Against a THB sized for the mean load** (resting at the set point under m g + A_D, so at about the "
        f"ATHB's mean gap) the reduction of the peak-to-peak is {_by_ad(h['oscillation_reduction_pp_vs_mean_load_passive'], M)}: "
        "there the loop's rejection of the load shows, and the THB's larger constant pressure makes it "
        "float high and loose whenever the load releases.",
    ]
    if any(m["tripped"] for m in M):
        lines.append(
            "- A THB sized for the mean load does not survive the larger amplitudes: when F(t) returns to 0 its "
            "hydrostatic force alone exceeds the rotor's weight, the rotor lifts past the gap limit "
            "(`safety.max_gap_m`) and the rig trips to its safe state (marked n/a). The ATHB avoids this by "
            "lowering the pressure as the gap opens.")
    g2 = sens.get("gains_x2")
    if g2:
        lines.append(f"- Doubling the gains (or the valve gain) gives {pct(g2['oscillation_reduction_pp'])} "
                     f"(p-p) at 50 N: more gain helps a little; the valve's lag, not the gains, bounds it.")
    lines.append("- 85 % less oscillation would need the loop to cancel most of the 8 and 24 Hz load, i.e. far "
                 "more servo bandwidth than a first-order valve with T_sv = 5 ms gives; and the comparison "
                 "depends on the THB's pressure, which the paper does not give (docs/study.md has what a faster "
                 "valve does: `--set sim.valve_time_constant_s=...`).\n")
    return "\n".join(lines) + "\n"


def _by_ad(values: Sequence[float], rows: Sequence[dict]) -> str:
    """'x at 25 N, y at 35 N, ...' with tripped runs as n/a."""
    return ", ".join(f"{'n/a (tripped)' if r['tripped'] else pct(v)} at {a:g} N"
                     for v, r, a in zip(values, rows, AMPLITUDES_N))


def _sensitivity_text(rows: list[dict]) -> str:
    """One line per assumption: how far it moves the headline reductions at 50 N."""
    base = rows[0]
    groups: dict[str, list[dict]] = {}
    for r in rows[1:]:
        groups.setdefault(r["group"], []).append(r)
    out = [f"Baseline at 50 N: oscillation reduction {pct(base['oscillation_reduction_pp'])} (p-p), "
           f"power reduction {pct(base['power_reduction'])}. Change under each assumption "
           "(percentage points of the reduction):\n"]
    for g, rs in groups.items():
        parts = [f"{r['label']}: oscillation {100 * (r['oscillation_reduction_pp'] - base['oscillation_reduction_pp']):+.0f}, "
                 f"power {100 * (r['power_reduction'] - base['power_reduction']):+.0f}" for r in rs]
        out.append(f"- **{g}**: " + "; ".join(parts))
    return "\n".join(out) + "\n"
