"""``rigctl identify``: the plant at its operating point, identified on the rig (plant.toml)."""
from __future__ import annotations

import argparse
import json
import math
import sys

from rigctl.cli.commands import HELP
from rigctl.config.loading import ConfigError
from rigctl.studies.plant.identify import LAWS, fit_recording, report_lines, run_identification
from rigctl.studies.plant.response import ResponseError

_DESCRIPTION = """\
Identify the plant at its operating point: the servovalve's gain, time constant and dead time,
and the film's stiffness, damping and force per pascal, each with its standard error, for the
observer law to be designed from (control.observer.plant_file; docs/commissioning.md).

The excitation session runs the configured rig (any backend, either clock) at its set point with
a random-phase multisine added to the valve command: 0.02 V rms (--rms-V) over 40 lines from 1 Hz
to a fifth of the loop rate, none on the shaft's tenth order or its harmonics (the load's lines),
four realizations of three periods of 8 turns of that order (1.0 s at 500 rad/s): 13 s at 500
rad/s. The law holding the gap meanwhile (--law): "observer", the configured observer law on the
nominal model (the default: it keeps the gap within a few micrometres of the set point, so the
response is the linearisation there), or "safe", an integral action alone with a 0.5 Hz crossover
on the nominal model (it holds the mean gap on almost any valve, but leaves the load's swing).

The fit: the gap's and the supply pressure's response per volt of command at each line, the
valve fitted to the pressure's, the film per unit mass to the gap's (the exact sampled model of
the loop's zero-order hold), each point weighted by its spread over the realizations. The valve's
excitation moves the rotor only through the film, so the rotor mass is not determined: it is
given (--mass-kg, else control.observer.rotor_mass_kg, else the rig's nominal), and K, B and G
are per that mass (the law's dynamics depend only on K/m, B/m, G/m).

Writes into --out: plant.toml (the values, standard errors, operating point, fit quality, and
the run with its recording's SHA-256), response.csv and response.png (measured against fitted);
the session's run folder under OUT/runs/. --from RUN fits a recorded run that carried an
excitation instead (control.excitation.rms_V > 0)."""

_EPILOG = """\
examples:
  rigctl identify --clock virtual --out commissioning       # the simulated rig: plant.toml in commissioning/
  rigctl identify --clock virtual --out commissioning-weak --set sim.truth.valve_gain_Pa_per_V=50e3
  rigctl identify --from RUN --out refit                     # fit a recorded excitation again
  rigctl run --clock virtual --set control.observer.plant_file=commissioning/plant.toml
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help=HELP["identify"],
                       description=_DESCRIPTION, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: config/sim.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable); control.excitation.* shape the excitation")
    p.add_argument("--out", metavar="DIR", default="identify", help="where plant.toml goes (default identify/)")
    p.add_argument("--from", dest="from_run", metavar="RUN", help="fit this recorded run instead of running a session")
    p.add_argument("--law", choices=LAWS, default="observer", help="the law holding the gap during the excitation")
    p.add_argument("--rms-V", type=float, default=0.02, metavar="V", help="rms of the excitation, V (default 0.02)")
    p.add_argument("--mass-kg", type=float, metavar="KG", help="the rotor mass, kg (default: the configuration's)")
    p.add_argument("--clock", choices=("real", "virtual"), help="the loop's clock (loop.clock)")
    p.add_argument("--seed", type=int, help="seed of the simulated rig's noise")
    p.add_argument("--quick", action="store_true",
                   help="the coarse film grid and small table, two realizations of two periods (tests)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true", help="print plant.toml's content as JSON")
    p.set_defaults(func=cmd_identify)


def cmd_identify(args: argparse.Namespace) -> int:
    if args.mass_kg is not None and not (math.isfinite(args.mass_kg) and args.mass_kg > 0):
        raise ConfigError(f"--mass-kg {args.mass_kg:g}: must be a positive mass in kg")
    try:
        if args.from_run is not None:
            if args.overrides or args.config:
                raise ConfigError("--from RUN fits the run as it was recorded: --config and --set do not apply")
            ident = fit_recording(args.from_run, args.out, mass_kg=args.mass_kg)
        else:
            ident = run_identification(args.config, args.overrides, args.out, law=args.law, rms_V=args.rms_V,
                                       clock=args.clock, quick=args.quick, seed=args.seed, mass_kg=args.mass_kg,
                                       progress=not (args.quiet or args.json))
    except ResponseError as e:
        print(f"error: the excitation was not measured: {e}", file=sys.stderr)
        return 1
    if args.json:
        c = ident.content
        print(json.dumps({"plant": {k: getattr(c.plant, k) for k in c.plant.__dataclass_fields__},
                          "standard_error": c.standard_error, "identification": c.identification,
                          "operating_point": c.operating_point, "source": c.source,
                          "plant_file": str(ident.plant_path)}, indent=2))
    else:
        print("\n".join(report_lines(ident)))
    return 0
