"""``rigctl study identify``: argparse and the printed summary."""
from __future__ import annotations

import argparse
import hashlib
import json
import sys

from rigctl.config.loading import ConfigError
from rigctl.studies.paper.claims import CLAIM_KEYS, PAPER_CLAIMS, with_targets
from rigctl.studies.identify.study import FULL, QUICK, run_identify
from rigctl.studies.identify.report import fmt
from rigctl.studies.identify.space import DISPLAY, PARAMETERS
from rigctl.studies.sweep import CaseError

_DESCRIPTION = """\
Estimate what the paper (Babin, Majorov, Savin) leaves open from its own claims.

Unknowns: the servovalve gain K_sv (equation 4 gives no value; the PID's gains 7.5/15/0.05 per
mm enter the loop only through their product with it), the loop rate the paper's PID was
sampled at (2..20 kHz; 20 kHz acts as the continuous controller of its equations), the set
point, the passive bearing's (THB's) supply pressure, and the taper fraction of a pad.

Claims (section III, and V): up to 85 % less oscillation; more than 80 % less (V); the ATHB's
magnitude practically constant over A_D while the THB's grows; 42 % less friction power loss;
the ATHB's power loss constant while the THB's grows. Each becomes a number measured on the
two bearings' runs at A_D = 25, 35, 50, 75 N (peak-to-peak of the gap, mean power loss at 100
Hz), with a target and a tolerance; the objective is J = sum of ((measured - target) /
tolerance)^2 (a bound counts only a shortfall).

Runs (each a recorded virtual-clock session through the same loop and simulated rig as
`rigctl run`, in parallel, resumable; progress bars per stage): the ATHB over valve gain x
loop rate and over set point, the THB over passive pressure, both over taper fraction at the
first estimate, then both at the estimate to check it. J is minimised on the response
surface those runs span; a parameter's interval is where its profile of J (the minimum over
all the others) stays within 1 of the minimum.

Writes into OUT: report.md (estimate, intervals, which parameters the claims do not pin
down, each claim's residual, which claim constrains which parameter), map_oscillation.png/
.csv (oscillation reduction over valve gain x loop rate, the paper's 85 % as a contour),
map_power.png/.csv (power reduction over set point x passive pressure, the paper's 42 %),
profiles.png/.csv, results.json; the runs under OUT/runs/<case>/.
"""

_EPILOG = f"""\
examples:
  rigctl study identify --quick                    # a small grid, 3 s runs: under a minute on 2 cores
  rigctl study identify --executor local:2         # the full grid, 6 s runs (several minutes)

other grids and readings (each a study of its own, in a folder of its own unless --out names one):
  rigctl study identify --valve-gains-kPa-per-V 100 200 300 500 --rates-kHz 20
  rigctl study identify --claim oscillation_up_to=0.80 --out studies/identify-80
  rigctl study identify --taper-fractions 0.5      # hold the taper fraction (no extra film tables)

claims (--claim KEY=VALUE sets a target): {', '.join(CLAIM_KEYS)}

The grid (full): valve gain {' '.join(f'{v / 1e3:g}' for v in FULL.grid.valve_gain_Pa_per_V)} kPa/V; rate
{' '.join(f'{v / 1e3:g}' for v in FULL.grid.rate_hz)} kHz; set point {' '.join(f'{v * 1e6:g}' for v in FULL.grid.set_point_m)} um;
passive pressure {' '.join(f'{v / 1e3:g}' for v in FULL.grid.passive_supply_pressure_Pa)} kPa; taper
{' '.join(f'{v:g}' for v in FULL.grid.taper_fraction)}. One value on an axis holds it fixed. See docs/study.md.
"""


def register(ssub: argparse._SubParsersAction) -> None:
    """Add ``identify`` to the ``rigctl study`` subcommands."""
    p = ssub.add_parser("identify", help="the paper's open parameters (valve gain, loop rate, set point, passive "
                        "pressure, taper) from its own claims", description=_DESCRIPTION, epilog=_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="3 s runs (last 1 s analysed), coarse film grid and small table, a small grid without the "
                   "taper fraction: for tests and a first look")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default studies/identify, or studies/identify-quick with --quick; with "
                   "other grids, claims or overrides a folder of their own, studies/identify-<hash>); the same "
                   "command on the same folder resumes")
    p.add_argument("--executor", metavar="SPEC", default=None,
                   help="local (one process per core, the default), local:N or dask://HOST:PORT")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="base configuration (default config/paper-sim.toml: noise-free probes, no derivative filter); "
                   "its values are the nominal point the grid's lines cross")
    p.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                   help="override a configuration key for every case (repeatable)")
    p.add_argument("--valve-gains-kPa-per-V", type=float, nargs="+", metavar="KPA_V", help="valve gains K_sv to try")
    p.add_argument("--rates-kHz", type=float, nargs="+", metavar="KHZ", help="loop rates to try (0.01..20 kHz)")
    p.add_argument("--set-points-um", type=float, nargs="+", metavar="UM", help="set points to try")
    p.add_argument("--passive-pressures-kPa", type=float, nargs="+", metavar="KPA",
                   help="the THB's supply pressures to try (gauge)")
    p.add_argument("--taper-fractions", type=float, nargs="+", metavar="F",
                   help="taper fractions of a pad to try (each needs a film table of its own)")
    p.add_argument("--claim", dest="claims", metavar="KEY=VALUE", action="append", default=[],
                   help="replace a claim's target, e.g. --claim power_less=0.35 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_identify)


def _claims(items: list[str]):
    targets = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            targets[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--claim {item!r}: expected KEY=NUMBER, e.g. oscillation_up_to=0.85") from None
        if not sep:
            raise ConfigError(f"--claim {item!r}: expected KEY=NUMBER, e.g. oscillation_up_to=0.85")
    try:
        return with_targets(targets, PAPER_CLAIMS)
    except ValueError as e:
        raise ConfigError(f"--claim: {e}") from None


def default_out(args: argparse.Namespace) -> str:
    """Without --out: studies/identify (studies/identify-quick with --quick) for the plan's own
    grid, claims and configuration, else a folder of those settings' own
    (studies/identify-<8 hex digits of them>), so that every identification has a folder
    of its own and the examples run in any order."""
    base = "studies/identify-quick" if args.quick else "studies/identify"
    settings = {k: getattr(args, k) for k in ("config", "overrides", "valve_gains_kPa_per_V", "rates_kHz",
                                              "set_points_um", "passive_pressures_kPa", "taper_fractions", "claims")}
    if not any(settings.values()):
        return base
    digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
    return f"{base}-{digest}"


def cmd_identify(args: argparse.Namespace) -> int:
    """Run the identification and print the estimate and the residuals."""
    plan = QUICK if args.quick else FULL

    def scaled(values, scale):
        return None if values is None else [v * scale for v in values]

    grid = plan.grid.replace(valve_gain_Pa_per_V=scaled(args.valve_gains_kPa_per_V, 1e3),
                             rate_hz=scaled(args.rates_kHz, 1e3), set_point_m=scaled(args.set_points_um, 1e-6),
                             passive_supply_pressure_Pa=scaled(args.passive_pressures_kPa, 1e3),
                             taper_fraction=args.taper_fractions)
    claims = _claims(args.claims)
    out = args.out or default_out(args)
    try:
        res = run_identify(out, quick=args.quick, executor=args.executor, config_path=args.config,
                           overrides=args.overrides, grid=grid, claims=claims, progress=not args.quiet)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"identification ({'quick' if args.quick else 'full'}) in {res['elapsed_s']:.0f} s, {res['cases']} cases: "
          f"{out}/report.md")
    print(f"  {'parameter':<26s}{'estimate':>14s}   interval (J within 1 of its minimum)")
    for name in PARAMETERS:
        iv = res["intervals"][name]
        rng = (", ".join(fmt(name, v) for v in iv["consistent"]) if name == "rate_hz"
               else f"{fmt(name, iv['lo'])} .. {fmt(name, iv['hi'])}")
        print(f"  {DISPLAY[name][0]:<26s}{fmt(name, res['estimate'][name]):>14s}   {rng}: {iv['verdict']}")
    print(f"  J = {res['J_check']:.2f} at the estimate; residuals (tolerances):")
    for c in res["claims"]:
        print(f"    {c['key']:<27s} {c['value']:7.3f} (target {c['target']:g}) {c['residual']:+6.2f}")
    return 0
