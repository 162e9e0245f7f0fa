"""``rigctl study robustness``: the laws on simulated rigs whose truth differs from their nominal.

Per rig (a ``[sim.truth]``, :data:`RIGS`), A_D = 50 N on the 2 kHz loop, the virtual clock,
each a recorded session (``OUT/runs/<rig>/...``, resumed):

* **passive**: the passive bearing on that rig;
* **nominal**: the default observer law on the nominal model (what the rig runs before
  commissioning): held, or stopped by the oscillation interlock, never a silent limit cycle
  (the interlock's figures over the run, :mod:`rigctl.studies.plant.watch`);
* **identified**: ``rigctl identify`` on the rig (its plant file ``OUT/<rig>/identify``),
  then the law designed from it; if the law at the configured effort falls short of the
  margin thresholds, the largest effort that meets them (what a session's refusal proposes);
* **oracle**: the same design from the rig's truth (its linearisation at the set point,
  :func:`rigctl.studies.plant.truth.true_plant`; for studies only), by the same rule.

The targets judged per rig: the identified law's p-p at most 1.5x the oracle's; where the
oracle gives >= 85 % less than the passive bearing, the identified law >= 80 %; its mean gap
within 1 um of the set point; the identified values within 10 % of the truth's linearisation
where the excitation determines them (valve gain and time constant, the film per unit mass)
and the dead time within 20 us. p-p: the true gap over the last half of each session.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from drivers.backends.sim import SimConfig
from drivers.channels import ChannelMap
from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel
from rigctl.data.runs import open_run
from rigctl.session.law import effort_meeting_margins
from rigctl.config.plant_file import PlantFile, read_plant_file, write_plant_file
from rigctl.config.rig import RigConfig, load_rig_config
from rigctl.session.run import build_rig
from rigctl.studies.plant.identify import PLANT_NAME, run_identification
from rigctl.studies.plant.truth import true_plant
from rigctl.studies.plant.watch import oscillation_figures
from rigctl.studies.sweep import QUICK_SETS, Case, close_executor, make_executor, run_sweep

#: The rigs: name and truth (factors of the nominal valve gain, time constant, mass and
#: viscosity; the taper fraction and the cavitation model as values).
RIGS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("nominal", {}),
    ("valve gain x0.5", {"valve_gain": 0.5}),
    ("valve gain x2.5", {"valve_gain": 2.5}),
    ("time constant x0.5", {"time_constant": 0.5}),
    ("time constant x2", {"time_constant": 2.0}),
    ("valve x2.5 stronger, x2 faster", {"valve_gain": 2.5, "time_constant": 0.5}),
    ("valve x0.5 weaker, x2 slower", {"valve_gain": 0.5, "time_constant": 2.0}),
    ("mass x0.8", {"mass": 0.8}),
    ("mass x1.25", {"mass": 1.25}),
    ("taper fraction 0.3", {"taper_fraction": 0.3}),
    ("taper fraction 0.7", {"taper_fraction": 0.7}),
    ("viscosity -20 %", {"viscosity": 0.8}),
    ("viscosity +20 %", {"viscosity": 1.2}),
    ("JFO cavitation", {"cavitation": "jfo"}),
    ("all at once, stiff", {"valve_gain": 2.0, "time_constant": 0.5, "mass": 1.25, "taper_fraction": 0.3,
                            "viscosity": 1.2, "cavitation": "jfo"}),
    ("all at once, soft", {"valve_gain": 0.5, "time_constant": 2.0, "mass": 0.8, "taper_fraction": 0.7,
                           "viscosity": 0.8}),
)
#: --quick: one rig (the strong, fast valve that once ran a limit cycle), shorter sessions.
QUICK_RIGS = ("valve x2.5 stronger, x2 faster",)
SESSION_S, QUICK_SESSION_S = 6.0, 3.0
LAWS = ("passive", "nominal", "identified", "oracle")


@dataclass(frozen=True)
class Targets:
    ratio_to_oracle: float = 1.5
    oracle_reduction: float = 0.85
    identified_reduction: float = 0.80
    mean_error_m: float = 1e-6
    identification_error: float = 0.10
    dead_time_error_s: float = 20e-6


TARGETS = Targets()


def slug(name: str) -> str:
    """A rig's folder name: ``viscosity +20 %`` -> ``viscosity-plus20``, ``valve x2.5`` -> ``valve-x2-5``."""
    text = name.lower().replace("+", " plus").replace(" -", " minus")
    return re.sub(r"-+", "-", "".join(c if c.isalnum() else "-" for c in text)).strip("-")


def truth_sets(cfg: RigConfig, truth: dict[str, Any]) -> list[str]:
    """The ``--set`` overrides of a rig's truth against ``cfg``'s nominal values."""
    sim = SimConfig.model_validate(dict(cfg.sim))
    out = []
    for key, value in truth.items():
        if key == "valve_gain":
            out.append(f"sim.truth.valve_gain_Pa_per_V={sim.valve_gain_Pa_per_V * value!r}")
        elif key == "time_constant":
            out.append(f"sim.truth.valve_time_constant_s={sim.valve_time_constant_s * value!r}")
        elif key == "mass":
            out.append(f"sim.truth.rotor_mass_kg={sim.rotor_mass_kg * value!r}")
        elif key == "viscosity":
            out.append(f"sim.truth.viscosity_Pa_s={cfg.fluid.viscosity_Pa_s * value!r}")
        elif key == "taper_fraction":
            out.append(f"sim.truth.taper_fraction={float(value)!r}")
        elif key == "cavitation":
            out.append(f'sim.truth.cavitation="{value}"')
        else:
            raise ValueError(f"rig truth key {key!r}")
    return out


def _identify_job(config: str | None, sets: list[str], out_dir: str, quick: bool, seed: int) -> str:
    """One rig's identification (in a worker): its plant file, written unless there already."""
    path = Path(out_dir) / PLANT_NAME
    if not path.is_file():
        # The whole excitation even in --quick (the base then holds the coarse grid): the short
        # one leaves the film's stiffness 5-16 % off on the strong, fast valve.
        run_identification(config, sets, out_dir, clock="virtual", seed=seed, progress=False)
    return str(path)


def _law_sets(cfg: RigConfig, plant_path: Path) -> tuple[list[str], float]:
    """The overrides running the law from ``plant_path``, at the configured effort or the
    largest below it that meets the margin thresholds; and that effort."""
    pf = read_plant_file(plant_path)
    effort = effort_meeting_margins(cfg, pf.plant, 1.0 / cfg.loop.rate_hz)
    sets = [f"control.observer.plant_file={json.dumps(str(plant_path))}"]
    if effort is None:
        sets.append("control.observer.accept_low_margins=true")
        effort = cfg.control.observer.effort_Pa_per_um
    elif effort != cfg.control.observer.effort_Pa_per_um:
        sets.append(f"control.observer.effort_Pa_per_um={effort!r}")
    return sets, effort


def _oracle_file(cfg: RigConfig, path: Path) -> tuple[PlantModel, Path]:
    """The rig's truth at the set point as a plant file (the oracle's model)."""
    rig = build_rig(cfg, ChannelMap(cfg.channels))
    try:
        plant = true_plant(cfg, rig)
        truth = dict(rig.true.values)
    finally:
        rig.close()
    write_plant_file(path, PlantFile(plant=plant, identification={"oracle": True}, source={"truth": truth}))
    return plant, path


def _session_figures(run_dir: Path, cfg: RigConfig) -> dict[str, Any]:
    run = open_run(run_dir)
    f = run.session_frames
    s = run.summary or {}
    t = f["t_s"]
    late = t >= t[-1] - 0.5 * cfg.loop.duration_s
    g = f["true_gap_m"][late]
    u = f["valve_voltage_V"][late]
    out = {"run": str(run_dir), "ended": s.get("ended"), "trip_cause": s.get("trip_cause"),
           "trip_t_s": s.get("trip_t_s"), "peak_to_peak_m": float(np.ptp(g)),
           "mean_gap_m": float(np.mean(g)), "power_loss_W": float(np.mean(f["power_loss_W"][late])),
           "valve_at_limit": float(np.mean((u <= cfg.control.valve_min_V) | (u >= cfg.control.valve_max_V)))}
    if s.get("ended") == "tripped":
        out["peak_to_peak_m"] = math.nan
    return out


def _identification_errors(pf: PlantFile, truth: PlantModel) -> dict[str, float]:
    per_kg = pf.identification["per_unit_mass"]
    m = truth.mass_kg
    rel = {"valve_gain": pf.plant.valve_gain_Pa_per_V / truth.valve_gain_Pa_per_V - 1.0,
           "time_constant": pf.plant.valve_time_constant_s / truth.valve_time_constant_s - 1.0,
           "stiffness_per_kg": per_kg["stiffness_per_kg"] / (truth.stiffness_N_per_m / m) - 1.0,
           "damping_per_kg": per_kg["damping_per_kg"] / (truth.damping_Ns_per_m / m) - 1.0,
           "force_per_Pa_per_kg": per_kg["force_per_Pa_per_kg"] / (truth.force_per_Pa_m2 / m) - 1.0}
    return {**rel, "dead_time_s": pf.plant.valve_dead_time_s - truth.valve_dead_time_s,
            "largest": max(abs(v) for v in rel.values())}


def judge(row: dict[str, Any], t: Targets = TARGETS) -> dict[str, Any]:
    """The targets of one rig's row: each True, False, or None where it does not apply."""
    pas, nom, idf, orc = (row["laws"][k] for k in LAWS)

    def red(law: dict[str, Any]) -> float:
        return 1.0 - law["peak_to_peak_m"] / pas["peak_to_peak_m"]

    out: dict[str, Any] = {}
    out["ratio_to_oracle"] = idf["peak_to_peak_m"] / orc["peak_to_peak_m"]
    out["within_ratio"] = bool(out["ratio_to_oracle"] <= t.ratio_to_oracle)
    out["identified_reduction"] = red(idf)
    out["oracle_reduction"] = red(orc)
    out["reduction_ok"] = (bool(out["identified_reduction"] >= t.identified_reduction)
                           if out["oracle_reduction"] >= t.oracle_reduction else None)
    out["mean_error_m"] = idf["mean_gap_m"] - row["set_point_m"]
    out["mean_ok"] = bool(abs(out["mean_error_m"]) <= t.mean_error_m)
    e = row["identification_errors"]
    out["identification_ok"] = bool(e["largest"] <= t.identification_error
                                    and abs(e["dead_time_s"]) <= t.dead_time_error_s)
    out["nominal_detected"] = bool(nom["ended"] == "completed" and row["nominal_watch"]["ratio"] < 1.0
                                   or nom["trip_cause"] == "oscillation")
    out["all"] = all(v is not False for k, v in out.items() if k.endswith(("_ok", "within_ratio", "detected")))
    return out


def run_robustness(out_dir: str | Path, *, quick: bool = False, config: str | None = None,
                   overrides: Sequence[str] = (), rigs: Sequence[str] | None = None, executor: str | None = None,
                   seed: int = 2, progress: bool = True) -> dict[str, Any]:
    """The study (see the module docstring); ``results.json`` and ``report.md`` in ``out_dir``."""
    out = Path(out_dir)
    names = list(rigs) if rigs else (list(QUICK_RIGS) if quick else [n for n, _ in RIGS])
    known = dict(RIGS)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"--rig {unknown[0]!r}; allowed: " + ", ".join(repr(n) for n, _ in RIGS))
    duration = QUICK_SESSION_S if quick else SESSION_S
    base = (list(QUICK_SETS) if quick else []) + list(overrides) + [f"loop.duration_s={duration!r}",
                                                                      "sim.load.amplitude_N=50.0"]
    cfg0, _ = load_rig_config(config, base)
    if cfg0.rig.backend != "sim":
        raise ConfigError(f"rig.backend = {cfg0.rig.backend!r}: the robustness study runs simulated rigs "
                          "(rig.backend = \"sim\")")
    sets_of = {n: base + truth_sets(cfg0, known[n]) for n in names}
    ex = make_executor(executor)
    try:
        first = [c for n in names for c in (
            Case(f"{slug(n)}/passive", (*sets_of[n], 'control.mode="passive"'), seed),
            Case(f"{slug(n)}/nominal", tuple(sets_of[n]), seed))]
        # The identifications run beside the first sessions, in the same workers.
        futures = {n: ex.submit(_identify_job, config, sets_of[n], str(out / slug(n) / "identify"), quick, seed)
                   for n in names}
        run_sweep(first, out / "runs", config_path=config, executor=ex, progress=progress,
                  desc="passive and nominal")
        plants = {n: Path(f.result()) for n, f in futures.items()}
        rows, second, efforts, truths = {}, [], {}, {}
        for n in names:
            cfg, _ = load_rig_config(config, sets_of[n])
            truths[n], oracle_path = _oracle_file(cfg, out / slug(n) / "oracle.toml")
            for law, path in (("identified", plants[n]), ("oracle", oracle_path)):
                law_sets, efforts[(n, law)] = _law_sets(cfg, path)
                second.append(Case(f"{slug(n)}/{law}", (*sets_of[n], *law_sets), seed))
        run_sweep(second, out / "runs", config_path=config, executor=ex, progress=progress,
                  desc="identified and oracle laws")
    finally:
        close_executor(ex)
    for n in names:
        cfg, _ = load_rig_config(config, sets_of[n])
        laws = {}
        for law in LAWS:
            (run_dir,) = sorted((out / "runs" / slug(n) / law).iterdir())[-1:]
            laws[law] = _session_figures(run_dir, cfg)
        nominal_run = open_run(laws["nominal"]["run"])
        pf = read_plant_file(plants[n])
        row = {"rig": n, "truth": known[n], "set_point_m": cfg.control.set_point_m, "laws": laws,
               "efforts": {"identified": efforts[(n, "identified")], "oracle": efforts[(n, "oracle")]},
               "nominal_watch": oscillation_figures(nominal_run.session_frames, cfg),
               "identification_errors": _identification_errors(pf, truths[n]), "plant_file": str(plants[n])}
        row["targets"] = judge(row)
        rows[n] = row
    result = {"quick": quick, "session_s": duration, "load_amplitude_N": 50.0, "rate_hz": cfg0.loop.rate_hz,
              "targets": TARGETS.__dict__, "rigs": [rows[n] for n in names]}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    (out / "report.md").write_text(report_text(result))
    write_figure(result, out)
    return result


def write_figure(result: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """``robustness.png``: the p-p of each law per rig (bars, log scale; a trip drawn as a
    cross at the axis' foot), and ``robustness.csv``: what it draws."""
    rigs = result["rigs"]
    csv_path = out / "robustness.csv"
    with csv_path.open("w") as fh:
        fh.write("rig," + ",".join(f"{law}_pp_um,{law}_ended" for law in LAWS) + "\n")
        for r in rigs:
            fh.write(json.dumps(r["rig"]) + "," + ",".join(
                f"{r['laws'][law]['peak_to_peak_m'] * 1e6:.3f},{r['laws'][law]['ended']}" for law in LAWS) + "\n")
    fig = Figure(figsize=(max(6.0, 0.9 * len(rigs) + 2.0), 4.8), layout="constrained")
    ax = fig.add_subplot()
    width = 0.2
    colours = {"passive": "0.6", "nominal": "tab:orange", "identified": "tab:blue", "oracle": "tab:green"}
    x = np.arange(len(rigs))
    for k, law in enumerate(LAWS):
        pp = np.array([r["laws"][law]["peak_to_peak_m"] * 1e6 for r in rigs])
        xs = x + (k - 1.5) * width
        ok = np.isfinite(pp)
        ax.bar(xs[ok], pp[ok], width, label=law, color=colours[law])
        if (~ok).any():
            ax.plot(xs[~ok], np.full((~ok).sum(), 0.6), "x", color=colours[law], markersize=9, mew=2)
    ax.set_yscale("log")
    ax.set_ylim(bottom=0.5)
    ax.set_xticks(x, [r["rig"] for r in rigs], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("peak-to-peak of the true gap, um (x: tripped)")
    ax.set_title(f"The laws on rigs unlike their model (A_D = {result['load_amplitude_N']:g} N, "
                 f"{result['rate_hz']:g} Hz)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", which="both", alpha=0.3)
    png = out / "robustness.png"
    fig.savefig(png, dpi=110)
    return png, csv_path


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(type(v).__name__)


def _um(v: float) -> str:
    return "trip" if not math.isfinite(v) else f"{v * 1e6:.1f}"


def table_rows(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The study's table: header and one row per rig."""
    head = ["rig", "passive um", "nominal um", "identified um (less)", "oracle um (less)", "id/oracle",
            "id mean err um", "ident. err %", "passive gap um", "power W pas/id", "targets"]
    rows = []
    for r in result["rigs"]:
        L, tg = r["laws"], r["targets"]
        nom = L["nominal"]
        if nom["ended"] == "tripped":
            nominal = f"trip: {nom['trip_cause']}"
        else:
            nominal = f"{_um(nom['peak_to_peak_m'])} (watch {r['nominal_watch']['ratio']:.2f})"
        rows.append([r["rig"], _um(L["passive"]["peak_to_peak_m"]), nominal,
                     f"{_um(L['identified']['peak_to_peak_m'])} ({tg['identified_reduction'] * 100:.0f} %)",
                     f"{_um(L['oracle']['peak_to_peak_m'])} ({tg['oracle_reduction'] * 100:.0f} %)",
                     f"{tg['ratio_to_oracle']:.2f}", f"{tg['mean_error_m'] * 1e6:+.2f}",
                     f"{r['identification_errors']['largest'] * 100:.1f}",
                     f"{L['passive']['mean_gap_m'] * 1e6:.1f}",
                     f"{L['passive']['power_loss_W']:.0f}/{L['identified']['power_loss_W']:.0f}",
                     "met" if tg["all"] else "MISSED"])
    return head, rows


def report_text(result: dict[str, Any]) -> str:
    """``report.md``: the table and what each column means."""
    head, rows = table_rows(result)
    t = result["targets"]
    lines = ["# The laws on rigs unlike their model", "",
             f"A_D = {result['load_amplitude_N']:g} N, {result['rate_hz']:g} Hz, virtual clock, "
             f"{result['session_s']:g} s sessions, p-p of the true gap over the last half"
             + (" (quick: the coarse film grid)" if result["quick"] else "") + ".", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += ["", "nominal: the default law on the nominal model (watch: the oscillation interlock's largest "
                  "figure over the run, as a fraction of its threshold: below 1 it saw no limit cycle); identified: "
                  "the law from rigctl identify's plant file; oracle: the same design from the rig's truth. "
                  f"Targets: identified p-p <= {t['ratio_to_oracle']:g}x the oracle's; >= "
                  f"{t['identified_reduction'] * 100:g} % less than passive where the oracle gives >= "
                  f"{t['oracle_reduction'] * 100:g} %; the mean within {t['mean_error_m'] * 1e6:g} um of the set point; "
                  f"the identified values within {t['identification_error'] * 100:g} % of the truth's linearisation "
                  "(valve gain and time constant, the film per unit mass; the dead time within "
                  f"{t['dead_time_error_s'] * 1e6:g} us); the nominal law held or stopped by the interlock. "
                  "passive gap: the passive bearing's mean gap (where the film holds the rotor lower, its p-p "
                  "is small and the law's gain is the held gap and the friction power: power W, the mean "
                  "friction power loss of the passive bearing and of the identified law)."]
    efforts = [f"{r['rig']}: identified {r['efforts']['identified']:.3g}, oracle {r['efforts']['oracle']:.3g} Pa/um"
               for r in result["rigs"]]
    lines += ["", "efforts (the configured one, or the largest that meets the margin thresholds): "
                  + "; ".join(efforts) + "."]
    return "\n".join(lines) + "\n"
