"""``rigctl study paper``, ``quality``, ``identify`` and ``robustness``: studies on the simulated rig."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from rigctl.cli.commands import HELP
from rigctl.cli import identify, study_robustness
from rigctl.config.loading import ConfigError
from rigctl.studies.paper.plan import AMPLITUDES_N
from rigctl.studies.paper.results import less_more
from rigctl.studies.paper.study import run_paper_study
from rigctl.studies.quality.index import QualityParams
from rigctl.studies.quality.study import FULL, QUICK, format_best_table, run_quality_study
from rigctl.studies.sweep import CaseError


def register(sub: argparse._SubParsersAction) -> None:
    st = sub.add_parser(
        "study",
        help=HELP["study"],
        description="Sweeps of recorded sessions on the simulated rig (virtual clock), run in parallel "
        "through local processes or a Dask cluster; each case is a run folder, so a study resumes "
        "where it stopped and its runs can be replayed.",
    )
    ssub = st.add_subparsers(dest="study_command", metavar="STUDY", required=True)
    _register_paper(ssub)
    _register_quality(ssub)
    identify.register(ssub)
    study_robustness.register(ssub)


_DESCRIPTION = """\
Reproduce section III of the paper (Babin, Majorov, Savin) on the simulated rig, two
configurations side by side:

  the paper profile (--config, default config/paper-sim.toml): the paper's simulation as the
    paper ran it: a 20 kHz loop acting as the continuous PID of its equations, no derivative
    filter, noise-free probes, and the values the paper leaves open (valve gain, set point, ...)
    identified from its own claims by `rigctl study identify`;
  the realizable rig (--rig, default config/sim.toml): the rig's own 2 kHz loop, noisy probes.

For each load amplitude A_D = 25, 35, 50, 75 N of F(t) = A_D sin(wt/10 + pi/2) sin(wt/5 + pi/2)
- A_D, the passive bearing (THB: constant supply pressure), the active one (ATHB: the PID
7.5/15/0.05 per mm of gap error) and a THB sized for the mean load run as recorded sessions on
the virtual clock, through the same loop and simulated rig as `rigctl run`, in parallel
(progress bar over the cases). Then one-at-a-time sensitivity sweeps of the paper profile at
A_D = 50 N (gains = valve gain, taper fraction, cavitation model, set point, passive supply
pressure, chamber force).

Writes into OUT: pressure.png, temperature.png (Fig. 4), fig7_trajectories[_rig].png/.csv
(Fig. 7, with a 0.5 s zoom), fig8_comparison[_rig].png and fig8_comparison.csv (Fig. 8: bars of
THB and ATHB per A_D), sensitivity.csv, results.json and report.md (the headline next to the
paper's 85 % and 42 %, worded "x % less" / "x % more", the claims, definitions, assumptions).
Each case is a run folder under OUT/runs/<case>/: running the same command again resumes.
"""

_EPILOG = """\
examples:
  rigctl study paper --quick                 # under a minute: coarse grid, 4 s / 8 s runs
  rigctl study paper --out studies/paper     # the full study: 12 s runs, all sensitivities
  rigctl study paper --executor local:2      # two worker processes
  rigctl study paper --executor dask://10.0.0.5:8786   # on an existing Dask cluster
  rigctl study paper --set sim.valve_time_constant_s=0.001 --set control.observer.accept_low_margins=true --out studies/paper-fast-valve   # a faster valve (both; its low margins accepted)

other configurations (a study of their own):
  rigctl study paper --rig my-rig.toml --out studies/paper-my-rig   # another realizable rig beside the profile

definitions: magnitude of oscillation = peak-to-peak of the true gap over the analysis window
(the headline), and the largest deviation from the set point; power loss = mean of the friction
power loss sampled at 100 Hz over the same window. See docs/study.md.
"""


def cmd_paper(args: argparse.Namespace) -> int:
    """``rigctl study paper``: run the study and print its headline."""
    out = args.out or ("studies/paper-quick" if args.quick else "studies/paper")
    try:
        res = run_paper_study(out, quick=args.quick, executor=args.executor, config_path=args.config,
                              rig_path=args.rig, overrides=args.overrides)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"paper study ({'quick' if args.quick else 'full'}) in {res['elapsed_s']:.0f} s: {out}/report.md")
    print("  ATHB against THB, A_D N      " + "".join(f"{a:>13g}" for a in AMPLITUDES_N))
    for name, h in (("paper profile", res["headline"]), ("realizable rig", res["rig"]["headline"])):
        for key, label in (("oscillation_reduction_pp", "oscillation p-p"), ("power_reduction", "power loss")):
            print(f"  {name + ', ' + label:<29s}" + "".join(f"{less_more(x):>13s}" for x in h[key]))
    h = res["headline"]
    print(f"  paper: up to 85 % less oscillation, 42 % less power loss; paper profile: up to "
          f"{less_more(h['oscillation_reduction_max'])}, {less_more(h['power_reduction_mean'])} on average")
    return 0


def _register_paper(ssub: argparse._SubParsersAction) -> None:
    """Add ``paper`` to the ``rigctl study`` subcommands."""
    p = ssub.add_parser("paper", help="the paper's Figs. 4, 7, 8: THB vs ATHB over A_D, the paper profile beside "
                        "the realizable rig", description=_DESCRIPTION, epilog=_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="short runs (paper profile 4 s, rig 8 s, the last 2 s analysed), coarse film grid and small "
                   "film table; of the sensitivities only gains x 2 and the passive pressure -/+30 %%. For tests and a "
                   "first look.")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default studies/paper, or studies/paper-quick with --quick); "
                   "the same command on the same folder resumes")
    p.add_argument("--executor", metavar="SPEC", default=None,
                   help="where the cases run: local (one process per core, the default), local:N (N processes) "
                   "or dask://HOST:PORT (an existing Dask scheduler; pip install -e '.[cluster]')")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="the paper profile (default config/paper-sim.toml)")
    p.add_argument("--rig", metavar="FILE", default=None,
                   help="the realizable rig put beside it (default config/sim.toml)")
    p.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                   help="override a configuration key for every case of both, e.g. --set sim.rotor_mass_kg=6 "
                   "(repeatable)")
    p.set_defaults(func=cmd_paper)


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


def _register_quality(ssub: argparse._SubParsersAction) -> None:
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
