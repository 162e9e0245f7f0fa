"""``rigctl study quality``: the quality index over set point gap x roughness x A_D.

Every case is an ordinary recorded session of the active bearing (PID) on the virtual
clock through :func:`rigctl.studies.sweep.run_sweep`: the same loop and simulated rig as
``rigctl run``, run in parallel through local processes or a Dask cluster, one run
folder per case under ``OUT/runs/<case>/`` (a stopped study resumes where it stopped).
The index (:mod:`rigctl.studies.quality.index`) is evaluated on each run's last ``window_s`` seconds;
the study writes

    OUT/quality.csv            one row per case: the swept values, Q and its parts
    OUT/quality_AD<N>.png      per A_D a heat map of Q over set point x roughness,
                               the minimising set point of each roughness marked
    OUT/report.md              the definition used, the best set point per (roughness, A_D)

Roughness enters the simulated rig only through the film parameter: the film table has
no flow factors, so one table serves the whole sweep and the trajectories do not depend
on it; it is still swept as ``bearing.roughness_m`` so that each run folder records the
roughness its index was computed with (and so that a film model with flow factors would
need no change here).

Each active case starts where the simulated rig's initial valve voltage
(``sim.initial_valve_voltage_V``, 0.3 V = 3 kPa: the rotor floats at 99 um under its
weight alone) puts the rotor; the PID then takes it to the set point. The integral is
slow (Ki/Kp = 2 1/s), so the runs are long (10 s, quick 5 s) and only their end is
analysed (4 s, quick 2 s). A case is held as a session is (:data:`rigctl.data.verdict.HELD_MEANING`:
the mean gap error within ``session.gap_tolerance_m`` and the estimated gap's peak-to-peak
at most ``session.gap_peak_to_peak_max_m``, over the window, untripped), and *reached* when
the first half holds (the mean gap at the set point: an operating point, however much the
load shakes it); the best set point is chosen among the reached cases.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from rigctl.config.loading import ConfigError
from rigctl.data.runs import open_run
from rigctl.data.verdict import held
from rigctl.config.rig import load_rig_config
from rigctl.studies.quality.index import QualityParams, quality_index
from rigctl.studies.sweep import PAPER_LOOP, QUICK_SETS, cases_grid, run_sweep


FULL = dict(set_points_um=(50.0, 70.0, 85.0, 99.0, 115.0, 130.0, 150.0),
            roughness_um=(0.4, 5.0, 10.0, 20.0), amplitudes_N=(25.0, 35.0, 50.0, 75.0),
            duration_s=10.0, window_s=4.0)
QUICK = dict(set_points_um=(60.0, 99.0, 140.0), roughness_um=(0.4, 20.0), amplitudes_N=(25.0, 75.0),
             duration_s=5.0, window_s=2.0)


CSV_COLUMNS = ("case", "set_point_um", "roughness_um", "amplitude_N", "index", "power_term", "stability_term",
               "mixed_penalty", "contact_penalty", "power_loss_W", "amplitude_um", "min_gap_um",
               "film_parameter", "mixed_lubrication", "contact", "tripped", "mean_error_um", "peak_to_peak_um", "reached", "held",
               "run_dir")


@dataclass
class QualityStudy:
    """What ``run_quality_study`` produced: rows (one per case), the best set points, the files."""

    rows: list[dict[str, Any]]
    best: list[dict[str, Any]]
    csv_path: Path
    report_path: Path
    plots: list[Path] = field(default_factory=list)
    params: QualityParams = field(default_factory=QualityParams)


def _positive(name: str, values: Sequence[float], unit: str) -> list[float]:
    out = []
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{name} {v:g}: every value must be a positive number of {unit}")
        out.append(float(v))
    if not out:
        raise ConfigError(f"{name}: give at least one value ({unit})")
    if len(set(out)) != len(out):
        raise ConfigError(f"{name} {' '.join(f'{v:g}' for v in out)}: values must be distinct")
    return out


def run_quality_study(
    out_dir: str | Path,
    *,
    quick: bool = False,
    config_path: str | None = None,
    overrides: Sequence[str] = (),
    set_points_um: Sequence[float] | None = None,
    roughness_um: Sequence[float] | None = None,
    amplitudes_N: Sequence[float] | None = None,
    params: QualityParams | None = None,
    duration_s: float | None = None,
    executor: str | None = None,
    max_workers: int | None = None,
    seed: int | None = 0,
    progress: bool = True,
) -> QualityStudy:
    """Sweep set point x roughness x A_D with the active bearing and map the quality index.

    Args:
        out_dir: the study's folder (run folders under ``out_dir/runs``).
        quick: coarse film grid, small table, short runs, few points (a minute on 2 cores).
        config_path: base configuration (default config/sim.toml); ``overrides`` on top.
        set_points_um, roughness_um, amplitudes_N: the axes (um, um, N); defaults by ``quick``.
        params: the index's weights and references; its ``window_s`` defaults by ``quick``
            when ``params`` is None.
        duration_s: length of each run, s (default 10, quick 5); must exceed the window.
        executor: ``local``, ``local:N`` or ``dask://HOST:PORT`` (see rigctl.studies.sweep).
        seed: the simulated rig's noise seed of every case (common noise: the cases
            differ only by what is swept).
    """
    d = QUICK if quick else FULL
    sps = _positive("--set-points-um", set_points_um or d["set_points_um"], "um")
    rus = _positive("--roughness-um", roughness_um or d["roughness_um"], "um")
    ads = _positive("--amplitudes-N", amplitudes_N or d["amplitudes_N"], "N")
    params = params or QualityParams(window_s=d["window_s"])
    duration = float(duration_s if duration_s is not None else d["duration_s"])
    if not (math.isfinite(duration) and duration > params.window_s):
        raise ConfigError(f"--duration {duration:g}: must be longer than the analysis window "
                          f"({params.window_s:g} s)")
    out = Path(out_dir)
    fixed = list(PAPER_LOOP) + list(QUICK_SETS if quick else ()) + list(overrides) + [
        'control.mode="active"', f"loop.duration_s={duration!r}", "sim.load.kind=\"paper\""]
    axes = {
        "control.set_point_m": [round(v * 1e-6, 12) for v in sps],
        "bearing.roughness_m": [round(v * 1e-6, 12) for v in rus],
        "sim.load.amplitude_N": ads,
    }
    cases = cases_grid("q", axes, fixed=fixed, seed=seed)
    # A bad base configuration or override fails here, before any worker starts.
    base, _ = load_rig_config(config_path, list(cases[0].overrides))
    ss = base.session  # what "held" means: the sessions' own (rigctl.data.verdict.HELD_MEANING)
    results = run_sweep(cases, out / "runs", config_path=config_path, executor=executor,
                        max_workers=max_workers, progress=progress, desc="quality")
    rows = []
    for r in results:
        tag = r.case.tags
        frames = open_run(r.run_dir).session_frames
        q = quality_index(frames, tag["bearing.roughness_m"], params)
        sp = tag["control.set_point_m"]
        win = frames[frames["t_s"] >= frames["t_s"][-1] - params.window_s + 1e-12]
        known = win["gap_m"][np.isfinite(win["gap_m"])]
        pp = float(np.ptp(known)) if known.size else math.inf
        held_gap, _ = held(q.mean_error_m, pp, gap_tolerance_m=ss.gap_tolerance_m,
                           gap_peak_to_peak_max_m=ss.gap_peak_to_peak_max_m,
                           missing_frames=int(len(win) - known.size))
        is_held = (not q.tripped) and held_gap
        # Reached: the mean gap at its set point (held's first half): an operating point the
        # valve can hold the rotor at, however much the load makes it oscillate.
        reached = (not q.tripped) and abs(q.mean_error_m) <= ss.gap_tolerance_m
        rows.append({
            # Rounded: 4e-7 m * 1e6 is 0.39999999999999997 um, which would not match "0.4" anywhere.
            "case": r.case.name, "set_point_um": round(sp * 1e6, 9),
            "roughness_um": round(tag["bearing.roughness_m"] * 1e6, 9),
            "amplitude_N": tag["sim.load.amplitude_N"], "index": q.index, "power_term": q.power_term,
            "stability_term": q.stability_term, "mixed_penalty": q.mixed_penalty,
            "contact_penalty": q.contact_penalty, "power_loss_W": q.power_loss_W,
            "amplitude_um": q.amplitude_m * 1e6, "min_gap_um": q.min_gap_m * 1e6,
            "film_parameter": q.film_parameter, "mixed_lubrication": q.mixed_lubrication,
            "contact": q.contact, "tripped": q.tripped, "mean_error_um": q.mean_error_m * 1e6,
            "peak_to_peak_um": pp * 1e6, "reached": reached, "held": is_held, "run_dir": str(r.run_dir),
        })
    best = best_set_points(rows)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "quality.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    plots = heat_maps(rows, best, out)
    report = out / "report.md"
    report.write_text(format_report(rows, best, params, duration, quick, sps, rus, ads,
                                    ss.gap_tolerance_m, ss.gap_peak_to_peak_max_m))
    (out / "study.json").write_text(json.dumps({
        "params": params.__dict__, "duration_s": duration, "quick": quick, "set_points_um": sps,
        "roughness_um": rus, "amplitudes_N": ads, "overrides": list(overrides), "seed": seed}, indent=2))
    return QualityStudy(rows, best, csv_path, report, plots, params)


def best_set_points(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (roughness, A_D): the row of least Q among the set points reached (the mean gap at
    the set point within session.gap_tolerance_m; all if none is)."""
    groups: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["roughness_um"], r["amplitude_N"]), []).append(r)
    best = []
    for key in sorted(groups):
        g = groups[key]
        reached = [r for r in g if r["reached"]]
        pool = reached or g
        b = min(pool, key=lambda r: (r["index"], r["set_point_um"]))
        best.append({**b, "any_reached": bool(reached)})
    return best


def heat_maps(rows: list[dict[str, Any]], best: list[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per A_D: Q over set point (x) x roughness (y), best set point per roughness marked."""
    paths = []
    sps = sorted({r["set_point_um"] for r in rows})
    rus = sorted({r["roughness_um"] for r in rows})
    for ad in sorted({r["amplitude_N"] for r in rows}):
        q = np.full((len(rus), len(sps)), np.nan)
        held = np.ones_like(q, dtype=bool)
        for r in rows:
            if r["amplitude_N"] == ad:
                i, j = rus.index(r["roughness_um"]), sps.index(r["set_point_um"])
                q[i, j] = r["index"] if math.isfinite(r["index"]) else np.nan
                held[i, j] = r["reached"]
        fig = Figure(figsize=(1.1 * len(sps) + 2.5, 0.7 * len(rus) + 2.0))
        ax = fig.subplots()
        im = ax.imshow(q, origin="lower", aspect="auto", cmap="viridis_r")
        for i in range(len(rus)):
            for j in range(len(sps)):
                if np.isfinite(q[i, j]):
                    ax.text(j, i, f"{q[i, j]:.2f}" + ("" if held[i, j] else "*"), ha="center", va="center",
                            fontsize=7, color="w" if q[i, j] > np.nanmean(q) else "k")
        for b in best:
            if b["amplitude_N"] == ad:
                ax.add_patch(Rectangle((sps.index(b["set_point_um"]) - 0.5, rus.index(b["roughness_um"]) - 0.5),
                                           1, 1, fill=False, ec="red", lw=2))
        ax.set_xticks(range(len(sps)), [f"{v:g}" for v in sps])
        ax.set_yticks(range(len(rus)), [f"{v:g}" for v in rus])
        ax.set_xlabel("set point gap, um")
        ax.set_ylabel("composite RMS roughness, um")
        ax.set_title(f"quality index Q (lower is better), A_D = {ad:g} N\n"
                     "red: least Q per roughness; *: set point not reached", fontsize=9)
        fig.colorbar(im, ax=ax, label="Q")
        path = out / f"quality_AD{ad:g}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        paths.append(path)
    return paths


def format_best_table(best: list[dict[str, Any]]) -> str:
    """The best set point per (roughness, A_D) as a markdown table."""
    lines = ["| roughness um | A_D N | best set point um | Q | N W | oscillation um | Lambda | mean error um | reached | held |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for b in best:
        lam = b["film_parameter"]
        lines.append(
            f"| {b['roughness_um']:g} | {b['amplitude_N']:g} | **{b['set_point_um']:g}** | {b['index']:.3f} | "
            f"{b['power_loss_W']:.2f} | {b['amplitude_um']:.2f} | {'inf' if math.isinf(lam) else f'{lam:.1f}'} | "
            f"{b['mean_error_um']:+.2f} | {'yes' if b['any_reached'] else 'no (none reached)'} | "
            f"{'yes' if b['held'] else 'no'} |")
    return "\n".join(lines)


def format_report(rows: list[dict[str, Any]], best: list[dict[str, Any]], p: QualityParams, duration: float,
                  quick: bool, sps: list[float], rus: list[float], ads: list[float], ss_tol: float = 5e-6,
                  ss_pp: float = 20e-6) -> str:
    amp = "peak-to-peak of the gap" if p.amplitude == "p2p" else "RMS of the gap about the set point"
    held = sum(r["held"] for r in rows)
    reached = sum(r["reached"] for r in rows)
    return f"""# Quality index study{' (quick)' if quick else ''}

Q = {p.w_power:g} N/{p.power_ref_W:g} W + {p.w_stability:g} A/{p.amplitude_ref_m * 1e6:g} um
+ {p.w_mixed:g} max(0, 1 - Lambda/{p.min_film_parameter:g}) + {p.w_contact:g} [contact or trip]; lower is better
(docs/quality.md). N: mean friction power loss sampled at {p.power_sample_hz:g} Hz; A: {amp};
Lambda = h_min / roughness; all over the last {p.window_s:g} s of each {duration:g} s run.

Active bearing (PID, configured gains), the paper's load F(t) with A_D; set points {', '.join(f'{v:g}' for v in sps)} um;
roughness {', '.join(f'{v:g}' for v in rus)} um; A_D {', '.join(f'{v:g}' for v in ads)} N: {len(rows)} cases,
{reached} with the set point reached (the mean error within +-{ss_tol * 1e6:g} um,
session.gap_tolerance_m), {held} of them held as a session holds it (and the p-p at most
{ss_pp * 1e6:g} um, session.gap_peak_to_peak_max_m); the best set point among the reached ones.

## Least Q per (roughness, A_D)

{format_best_table(best)}

All cases: quality.csv; maps: quality_AD*.png.
"""
