"""``rigctl study quality``: the quality index over set point gap x roughness x A_D.

Every case is an ordinary recorded session of the active bearing (PID) on the virtual
clock through :func:`rigctl.sweep.run_sweep`: the same loop and simulated rig as
``rigctl run``, run in parallel through local processes or a Dask cluster, one run
folder per case under ``OUT/runs/<case>/`` (a stopped study resumes where it stopped).
The index (:mod:`rigctl.quality`) is evaluated on each run's last ``window_s`` seconds;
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
analysed (4 s, quick 2 s). A case whose mean gap misses its set point by more than
``max(2 um, 5 %)`` over the window is marked not held (the valve cannot carry that
set point against the load); the best set point is chosen among the held cases.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from rigctl.config import ConfigError
from rigctl.quality import QualityParams, quality_index
from rigctl.sweep import QUICK_SETS


FULL = dict(set_points_um=(50.0, 70.0, 85.0, 99.0, 115.0, 130.0, 150.0),
            roughness_um=(0.4, 5.0, 10.0, 20.0), amplitudes_N=(25.0, 35.0, 50.0, 75.0),
            duration_s=10.0, window_s=4.0)
QUICK = dict(set_points_um=(60.0, 99.0, 140.0), roughness_um=(0.4, 20.0), amplitudes_N=(25.0, 75.0),
             duration_s=5.0, window_s=2.0)

#: Mean-gap tolerance of a held set point: max(HELD_ABS_M, HELD_REL x set point).
HELD_ABS_M = 2e-6
HELD_REL = 0.05

CSV_COLUMNS = ("case", "set_point_um", "roughness_um", "amplitude_N", "index", "power_term", "stability_term",
               "mixed_penalty", "contact_penalty", "power_loss_W", "amplitude_um", "min_gap_um",
               "film_parameter", "mixed_lubrication", "contact", "tripped", "mean_error_um", "held", "run_dir")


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
        executor: ``local``, ``local:N`` or ``dask://HOST:PORT`` (see rigctl.sweep).
        seed: the simulated rig's noise seed of every case (common noise: the cases
            differ only by what is swept).
    """
    from rigctl.runs import open_run
    from rigctl.sweep import cases_grid, run_sweep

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
    fixed = list(QUICK_SETS if quick else ()) + list(overrides) + [
        'control.mode="active"', f"loop.duration_s={duration!r}", "sim.load.kind=\"paper\""]
    axes = {
        "control.set_point_m": [round(v * 1e-6, 12) for v in sps],
        "bearing.roughness_m": [round(v * 1e-6, 12) for v in rus],
        "sim.load.amplitude_N": ads,
    }
    cases = cases_grid("q", axes, fixed=fixed, seed=seed)
    # A bad base configuration or override fails here, before any worker starts.
    from rigctl.rig_config import load_rig_config

    load_rig_config(config_path, list(cases[0].overrides))
    results = run_sweep(cases, out / "runs", config_path=config_path, executor=executor,
                        max_workers=max_workers, progress=progress, desc="quality")
    rows = []
    for r in results:
        tag = r.case.tags
        frames = open_run(r.run_dir).frames
        q = quality_index(frames, tag["bearing.roughness_m"], params)
        sp = tag["control.set_point_m"]
        held = (not q.tripped) and abs(q.mean_error_m) <= max(HELD_ABS_M, HELD_REL * sp)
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
            "held": held, "run_dir": str(r.run_dir),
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
    report.write_text(format_report(rows, best, params, duration, quick, sps, rus, ads))
    (out / "study.json").write_text(json.dumps({
        "params": params.__dict__, "duration_s": duration, "quick": quick, "set_points_um": sps,
        "roughness_um": rus, "amplitudes_N": ads, "overrides": list(overrides), "seed": seed}, indent=2))
    return QualityStudy(rows, best, csv_path, report, plots, params)


def best_set_points(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (roughness, A_D): the row of least Q among the held set points (all if none is held)."""
    groups: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["roughness_um"], r["amplitude_N"]), []).append(r)
    best = []
    for key in sorted(groups):
        g = groups[key]
        held = [r for r in g if r["held"]]
        pool = held or g
        b = min(pool, key=lambda r: (r["index"], r["set_point_um"]))
        best.append({**b, "any_held": bool(held)})
    return best


def heat_maps(rows: list[dict[str, Any]], best: list[dict[str, Any]], out: Path) -> list[Path]:
    """One PNG per A_D: Q over set point (x) x roughness (y), best set point per roughness marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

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
                held[i, j] = r["held"]
        fig, ax = plt.subplots(figsize=(1.1 * len(sps) + 2.5, 0.7 * len(rus) + 2.0))
        im = ax.imshow(q, origin="lower", aspect="auto", cmap="viridis_r")
        for i in range(len(rus)):
            for j in range(len(sps)):
                if np.isfinite(q[i, j]):
                    ax.text(j, i, f"{q[i, j]:.2f}" + ("" if held[i, j] else "*"), ha="center", va="center",
                            fontsize=7, color="w" if q[i, j] > np.nanmean(q) else "k")
        for b in best:
            if b["amplitude_N"] == ad:
                ax.add_patch(plt.Rectangle((sps.index(b["set_point_um"]) - 0.5, rus.index(b["roughness_um"]) - 0.5),
                                           1, 1, fill=False, ec="red", lw=2))
        ax.set_xticks(range(len(sps)), [f"{v:g}" for v in sps])
        ax.set_yticks(range(len(rus)), [f"{v:g}" for v in rus])
        ax.set_xlabel("set point gap, um")
        ax.set_ylabel("composite RMS roughness, um")
        ax.set_title(f"quality index Q (lower is better), A_D = {ad:g} N\n"
                     "red: least Q per roughness; *: set point not held", fontsize=9)
        fig.colorbar(im, ax=ax, label="Q")
        path = out / f"quality_AD{ad:g}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def format_best_table(best: list[dict[str, Any]]) -> str:
    """The best set point per (roughness, A_D) as a markdown table."""
    lines = ["| roughness um | A_D N | best set point um | Q | N W | oscillation um | Lambda | mean error um | held |",
             "|---|---|---|---|---|---|---|---|---|"]
    for b in best:
        lam = b["film_parameter"]
        lines.append(
            f"| {b['roughness_um']:g} | {b['amplitude_N']:g} | **{b['set_point_um']:g}** | {b['index']:.3f} | "
            f"{b['power_loss_W']:.2f} | {b['amplitude_um']:.2f} | {'inf' if math.isinf(lam) else f'{lam:.1f}'} | "
            f"{b['mean_error_um']:+.2f} | {'yes' if b['any_held'] else 'no (none held)'} |")
    return "\n".join(lines)


def format_report(rows: list[dict[str, Any]], best: list[dict[str, Any]], p: QualityParams, duration: float,
                  quick: bool, sps: list[float], rus: list[float], ads: list[float]) -> str:
    amp = "peak-to-peak of the gap" if p.amplitude == "p2p" else "RMS of the gap about the set point"
    held = sum(r["held"] for r in rows)
    return f"""# Quality index study{' (quick)' if quick else ''}

Q = {p.w_power:g} N/{p.power_ref_W:g} W + {p.w_stability:g} A/{p.amplitude_ref_m * 1e6:g} um
+ {p.w_mixed:g} max(0, 1 - Lambda/{p.min_film_parameter:g}) + {p.w_contact:g} [contact or trip]; lower is better
(docs/quality.md). N: mean friction power loss sampled at {p.power_sample_hz:g} Hz; A: {amp};
Lambda = h_min / roughness; all over the last {p.window_s:g} s of each {duration:g} s run.

Active bearing (PID, configured gains), the paper's load F(t) with A_D; set points {', '.join(f'{v:g}' for v in sps)} um;
roughness {', '.join(f'{v:g}' for v in rus)} um; A_D {', '.join(f'{v:g}' for v in ads)} N: {len(rows)} cases,
{held} with the set point held (mean gap within max(2 um, 5 %) of it).

## Least Q per (roughness, A_D)

{format_best_table(best)}

All cases: quality.csv; maps: quality_AD*.png.
"""


def _params_from_args(args: argparse.Namespace, quick: bool) -> QualityParams:
    d = QUICK if quick else FULL
    kw: dict[str, Any] = {"window_s": args.window if args.window is not None else d["window_s"],
                          "amplitude": args.amplitude}
    if args.weights is not None:
        kw["w_power"], kw["w_stability"] = args.weights
    if args.refs is not None:
        kw["power_ref_W"], kw["amplitude_ref_m"] = args.refs[0], args.refs[1] * 1e-6
    if args.mixed_weight is not None:
        kw["w_mixed"] = args.mixed_weight
    try:
        return QualityParams(**kw)
    except ValueError as e:
        raise ConfigError(f"{e} (options --weights, --refs, --mixed-weight, --window)") from None


def register(ssub: argparse._SubParsersAction) -> None:
    q = ssub.add_parser(
        "quality",
        help="the quality index (power loss + stability) over set point x roughness x A_D",
        description=(
            "Sweep the active bearing over set point gap x surface roughness x load amplitude A_D (the paper's "
            "F(t)), each case a recorded virtual-clock session of the same loop and simulated rig as `rigctl run`, "
            "and map the quality index\n\n"
            "  Q = w_p N/N_ref + w_s A/A_ref + w_m max(0, 1 - Lambda/3) + w_c [contact or trip]   (lower is better)\n\n"
            "N the mean friction power loss (100 Hz samples), A the oscillation of the gap (peak-to-peak, or RMS "
            "about the set point), Lambda = h_min/roughness the film parameter (mixed lubrication below 3), over the "
            "last seconds of each run. Writes quality.csv, one heat map per A_D (quality_AD<N>.png) and report.md "
            "with the set point of least Q for each (roughness, A_D); prints that table. Roughness changes only "
            "the film parameter (the film has no flow factors). See docs/quality.md."
        ),
        epilog=(
            "examples:\n"
            "  rigctl study quality --quick --out out/quality-quick        # 12 cases, about a minute\n"
            "  rigctl study quality --out out/quality                      # 112 cases, 10 s each\n"
            "  rigctl study quality --set-points-um 60 80 100 --roughness-um 1 10 --amplitudes-N 50\n"
            "  rigctl study quality --weights 1 0 --out out/power-only     # power loss alone\n"
            "  rigctl study quality --executor dask://scheduler:8786       # on a Dask cluster\n"
            "A stopped study resumes: finished cases (clean run folders under OUT/runs/) are not run again."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    q.add_argument("--quick", action="store_true",
                   help="coarse film grid and small table, 5 s runs analysed over their last 2 s, 3 x 2 x 2 cases")
    q.add_argument("--out", default="out/quality", metavar="DIR", help="study folder (default out/quality)")
    q.add_argument("--config", metavar="FILE", help="base rig configuration (default config/sim.toml)")
    q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the base configuration (repeatable), e.g. control.kp_V_per_mm=10")
    q.add_argument("--executor", metavar="SPEC", help="local (default), local:N or dask://HOST:PORT")
    q.add_argument("--set-points-um", type=float, nargs="+", metavar="UM",
                   help="set point gaps, um (default 50 70 85 99 115 130 150; quick 60 99 140)")
    q.add_argument("--roughness-um", type=float, nargs="+", metavar="UM",
                   help="composite RMS roughness, um (default 0.4 5 10 20; quick 0.4 20)")
    q.add_argument("--amplitudes-N", type=float, nargs="+", metavar="N",
                   help="load amplitudes A_D, N (default 25 35 50 75; quick 25 75)")
    q.add_argument("--weights", type=float, nargs=2, metavar=("W_P", "W_S"),
                   help="weights of N/N_ref and A/A_ref (default 0.5 0.5)")
    q.add_argument("--refs", type=float, nargs=2, metavar=("N_REF_W", "A_REF_UM"),
                   help="normalisations N_ref in W and A_ref in um (default 40 10)")
    q.add_argument("--mixed-weight", type=float, metavar="W_M", help="weight of the mixed-lubrication penalty (default 1)")
    q.add_argument("--amplitude", choices=("p2p", "rms"), default="p2p",
                   help="A: peak-to-peak of the gap (default) or RMS of the gap about the set point")
    q.add_argument("--duration", type=float, metavar="S", help="length of each run, s (default 10, quick 5)")
    q.add_argument("--window", type=float, metavar="S", help="analysis window at the end of each run, s (default 4, quick 2)")
    q.add_argument("--seed", type=int, default=0, help="noise seed of every case (default 0)")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_quality)


def cmd_quality(args: argparse.Namespace) -> int:
    params = _params_from_args(args, args.quick)
    st = run_quality_study(
        args.out, quick=args.quick, config_path=args.config, overrides=args.overrides,
        set_points_um=args.set_points_um, roughness_um=args.roughness_um, amplitudes_N=args.amplitudes_N,
        params=params, duration_s=args.duration, executor=args.executor, seed=args.seed,
        progress=not args.quiet,
    )
    print(format_best_table(st.best))
    print(f"\n{len(st.rows)} cases; {st.csv_path}, {st.report_path}, " + ", ".join(str(p) for p in st.plots))
    return 0
