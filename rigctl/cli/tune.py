"""``rigctl tune``: PID gains for the configured load profile, found on the simulated rig."""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from rigctl.cli.commands import HELP
from rigctl.cli.table import format_table
from rigctl.config.loading import ConfigError
from rigctl.config.rig import load_rig_config
from rigctl.studies.sweep import QUICK_SETS
from rigctl.studies.tune import Evaluation, Objective, TuneResult, run_tune



def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "tune",
        help=HELP["tune"],
        description=(
            "Search PID gains (Kp V/mm, Ki V/(mm s), Kd V s/mm) that minimise\n\n"
            "  J = mean|e| / 1 um + lambda mean|du/dt| [V/s] + w_sat (fraction of time at a valve limit)\n"
            "      + w_gm max(0, GM_min - GM)\n\n"
            "over short sessions of the configured loop and simulated rig on the virtual clock, under the "
            "configuration's own load (sim.load; the paper's F(t) with A_D = 50 N by default), e = set point - "
            "true gap, u the valve command, GM the least linear gain margin (as `rigctl analyse`) at the set point "
            "under the least, mean and largest force of the load. Unstable gains do not stop the search: a session that trips the "
            "safety monitor, touches or diverges ends at once and scores badly. The search is a coarse scan of "
            "the start gains scaled together (x0.1 .. x10), then Nelder-Mead on log10 of the three gains, with "
            "at most --budget sessions; the same noise seed in every session makes it deterministic. Prints the "
            "tuned gains beside the start's and the paper's (7.5, 15, 0.05 per mm) with both objectives, and "
            "the tuned gains as --set lines. See docs/tune.md."
        ),
        epilog=(
            "examples:\n"
            "  rigctl tune                                        # default config, 4 s sessions, 40 sessions\n"
            "  rigctl tune --quick                                # coarse table, 2 s sessions, 20 sessions\n"
            "  rigctl tune --set sim.load.amplitude_N=75 --out out/tune75\n"
            "  rigctl tune --start 0.375 0.75 0.0025 --budget 30  # from a deliberately weak start\n"
            "  rigctl run $(rigctl tune --quiet --print-sets)     # run with the tuned gains"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    t.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: config/sim.toml)")
    t.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable), e.g. sim.load.amplitude_N=75")
    t.add_argument("--start", type=float, nargs=3, metavar=("KP", "KI", "KD"),
                   help="starting gains, V/mm, V/(mm s), V s/mm (default: the configuration's)")
    t.add_argument("--duration", type=float, metavar="S", help="length of each session, s (default 4, quick 2)")
    t.add_argument("--budget", type=int, metavar="N", help="sessions the search may run (default 40, quick 20)")
    t.add_argument("--effort-weight", type=float, default=0.01, metavar="LAMBDA",
                   help="lambda: weight of the mean |du/dt| in V/s (default 0.01)")
    t.add_argument("--saturation-weight", type=float, default=5.0, metavar="W",
                   help="weight of the fraction of time the valve sits at a limit (default 5)")
    t.add_argument("--error", choices=("abs", "squared"), default="abs",
                   help="error term: mean |e| (default) or RMS e, per 1 um")
    t.add_argument("--min-gain-margin-dB", type=float, default=6.0, metavar="DB",
                   help="GM_min: gain margin below which J is penalised, dB (default 6)")
    t.add_argument("--margin-weight", type=float, default=2.0, metavar="W",
                   help="w_gm: penalty per dB short of GM_min (default 2)")
    t.add_argument("--no-margin", action="store_true", help="no robustness term (gains may end at the stability edge)")
    t.add_argument("--no-scan", action="store_true", help="skip the coarse scan; Nelder-Mead from the start")
    t.add_argument("--seed", type=int, help="noise seed of every session (default the configuration's)")
    t.add_argument("--quick", action="store_true", help="coarse film grid and small table, 2 s sessions, budget 20")
    t.add_argument("--out", metavar="DIR", help="write tune.json, history.csv and gains.txt (the --set lines) here")
    t.add_argument("--json", action="store_true", help="print the result as JSON")
    t.add_argument("--print-sets", action="store_true", help="print only the tuned gains as --set options")
    t.add_argument("--quiet", action="store_true", help="no progress")
    t.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    overrides = (list(QUICK_SETS) if args.quick else []) + list(args.overrides)
    cfg, _ = load_rig_config(args.config, overrides)
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 4.0)
    budget = args.budget if args.budget is not None else (20 if args.quick else 40)
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration {duration}: must be a positive number of seconds")
    if budget < 1:
        raise ConfigError(f"--budget {budget}: must be a positive integer (sessions)")
    objective = Objective(effort_weight=args.effort_weight, saturation_weight=args.saturation_weight,
                          error=args.error, margin_weight=args.margin_weight,
                          min_gain_margin_dB=None if args.no_margin else args.min_gain_margin_dB)
    quiet = args.quiet or args.print_sets or args.json

    def on_eval(e, n: int) -> None:
        if not quiet:
            kp, ki, kd = e.gains
            tail = f"  failed: {e.failed}" if e.failed else ""
            print(f"[{n:3d}/{budget}] Kp {kp:9.4g}  Ki {ki:9.4g}  Kd {kd:9.4g}  J {e.J:10.4g}{tail}",
                  file=sys.stderr)

    res = run_tune(cfg, start=args.start, duration_s=duration, budget=budget, objective=objective,
                   seed=args.seed, scan=not args.no_scan, progress=not quiet, on_eval=on_eval)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "gains.txt").write_text("\n".join(res.set_lines()) + "\n")
        (out / "tune.json").write_text(json.dumps(_as_json(res, args, overrides), indent=2))
        with (out / "history.csv").open("w", newline="") as f:
            keys = list(res.history[0].as_dict())
            w = csv.DictWriter(f, fieldnames=["n"] + keys)
            w.writeheader()
            for i, e in enumerate(res.history, 1):
                w.writerow({"n": i, **e.as_dict()})
    if args.print_sets:
        print(" ".join(res.set_lines()))
    elif args.json:
        print(json.dumps(_as_json(res, args, overrides), indent=2))
    else:
        print(format_result(res))
        print("\ntuned gains:\n  " + " ".join(res.set_lines()))
    return 0


def _as_json(res, args: argparse.Namespace, overrides: list[str]) -> dict:
    def clean(d: dict) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    return {"best": clean(res.best.as_dict()), "start": clean(res.start.as_dict()),
            "paper": clean(res.paper.as_dict()), "sessions": res.sessions, "duration_s": res.duration_s,
            "objective": res.objective.__dict__, "set_lines": res.set_lines(),
            "config": args.config, "overrides": overrides}


def format_result(res: TuneResult) -> str:
    """The tuned, start and paper gains with their scores, as a text table."""
    def row(name: str, e: Evaluation) -> list[str]:
        kp, ki, kd = e.gains
        head = [name, f"{kp:.4g}", f"{ki:.4g}", f"{kd:.4g}", f"{e.J:.4g}"]
        if e.failed:
            return head + [""] * 6 + [f"failed: {e.failed} at {e.t_end_s:.3g} s"]
        return head + [f"{e.mean_abs_error_m * 1e6:.3f}", f"{e.rms_error_m * 1e6:.3f}", f"{e.effort_V_per_s:.3f}",
                       f"{100 * e.saturated_fraction:.1f}", f"{e.peak_to_peak_m * 1e6:.2f}",
                       f"{e.gain_margin_dB:.1f}", ""]
    o = res.objective
    gm = (f" + {o.margin_weight:g} x max(0, {o.min_gain_margin_dB:g} dB - GM)"
          if o.min_gain_margin_dB is not None else "")
    head = (f"objective J = {'mean |e|' if o.error == 'abs' else 'RMS e'}/{o.error_ref_m * 1e6:g} um + "
            f"{o.effort_weight:g} x mean|du/dt| [V/s] + {o.saturation_weight:g} x saturated fraction{gm}; "
            f"{res.duration_s:g} s sessions, {res.sessions} sessions")
    table = format_table(("gains", "Kp V/mm", "Ki V/mm/s", "Kd Vs/mm", "J", "|e| um", "rms e um", "du/dt V/s",
                          "sat %", "p-p um", "GM dB", ""),
                         [row("tuned", res.best), row("start", res.start), row("paper", res.paper)],
                         align="lrrrrrrrrrrl")
    lines = [head, table]
    if not res.paper.failed and not res.best.failed and res.best.J > 0:
        lines.append(f"J(paper) / J(tuned) = {res.paper.J / res.best.J:.3g}")
    return "\n".join(lines)
