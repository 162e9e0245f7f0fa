"""``rigctl study robustness``: the laws on simulated rigs whose truth differs from their model."""
from __future__ import annotations

import argparse
import sys

from rigctl.cli.table import format_table
from rigctl.studies.robustness import run_robustness, table_rows

_DESCRIPTION = """\
The observer law on simulated rigs whose truth ([sim.truth]) differs from the nominal
configuration the law is designed from: the valve's gain x0.5 and x2.5, its time constant x0.5
and x2 (alone and together), the rotor mass x0.8 and x1.25, the taper fraction 0.3 and 0.7, the
viscosity -20 % and +20 %, JFO cavitation, and two rigs with all of these at once. Per rig, four
recorded sessions at A_D = 50 N on the 2 kHz loop (virtual clock, 6 s; p-p of the true gap over
the last 3 s):

  passive     the passive bearing on that rig;
  nominal     the default law on the nominal model (the rig before commissioning): held, or
              stopped by the oscillation interlock (the interlock's largest figure over the run,
              as a fraction of its threshold, is the "watch" column: below 1 it saw nothing);
  identified  rigctl identify on the rig (an excitation session under the nominal law), then the
              law designed from its plant.toml (at the configured effort, or the largest below it
              that meets the margin thresholds, as a refused session proposes);
  oracle      the same design from the rig's truth (its linearisation at the set point; for
              studies only: a real rig has no oracle).

Targets judged per rig: the identified law's p-p at most 1.5x the oracle's; where the oracle
gives >= 85 % less than the passive bearing, the identified law >= 80 %; its mean gap within
1 um of the set point; the identified valve gain, time constant and film (per unit mass) within
10 % of the truth's linearisation, the dead time within 20 us; the nominal law held or tripped on
an oscillation, never a silent limit cycle.

Writes into OUT: results.json, report.md (the table), robustness.png and robustness.csv (the
p-p per law and rig), each rig's plant file (OUT/<rig>/identify/plant.toml, with its
response.png) and the oracle's (OUT/<rig>/oracle.toml); every session a run folder under
OUT/runs/<rig>/<law>/, so running the same command again resumes. See docs/commissioning.md."""

_EPILOG = """\
examples:
  rigctl study robustness --quick --out out/robustness-quick   # one rig, 3 s sessions, the coarse grid
  rigctl study robustness --out out/robustness                 # 16 rigs: 64 sessions, 16 identifications
  rigctl study robustness --rig "mass x0.8" --rig "JFO cavitation"
  rigctl study robustness --executor local:2
"""


def register(ssub: argparse._SubParsersAction) -> None:
    p = ssub.add_parser("robustness", help="the nominal, identified and oracle laws beside the passive bearing on "
                        "simulated rigs unlike their model ([sim.truth])", description=_DESCRIPTION, epilog=_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="one rig (the valve x2.5 stronger, x2 faster), 3 s sessions, "
                   "the coarse film grid and a short excitation")
    p.add_argument("--out", default="out/robustness", metavar="DIR", help="study folder (default out/robustness)")
    p.add_argument("--config", metavar="FILE", help="base rig configuration (default config/sim.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the base configuration (repeatable)")
    p.add_argument("--rig", dest="rigs", action="append", metavar="NAME",
                   help="only this rig (repeatable; the names of the table, e.g. \"mass x0.8\")")
    p.add_argument("--executor", metavar="SPEC", help="local (default), local:N or dask://HOST:PORT")
    p.add_argument("--seed", type=int, default=2, help="noise seed of every session (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_robustness)


def cmd_robustness(args: argparse.Namespace) -> int:
    result = run_robustness(args.out, quick=args.quick, config=args.config, overrides=args.overrides,
                            rigs=args.rigs, executor=args.executor, seed=args.seed, progress=not args.quiet)
    head, rows = table_rows(result)
    print(format_table(head, rows))
    missed = [r["rig"] for r in result["rigs"] if not r["targets"]["all"]]
    print(f"\n{len(result['rigs'])} rigs, targets met on {len(result['rigs']) - len(missed)}"
          + (f"; missed on: {', '.join(missed)}" if missed else "")
          + f". {args.out}/report.md, robustness.png, results.json")
    sys.stdout.flush()
    return 0
