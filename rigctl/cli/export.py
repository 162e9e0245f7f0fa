"""``rigctl export``: a run's recording as CSV or Parquet."""
from __future__ import annotations

import argparse

from rigctl.cli.args import check_run
from rigctl.data.export import export_run


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "export",
        help="export a run's recording as CSV or Parquet",
        description=("Write a run's recording as CSV or Parquet for analysis elsewhere: one row per tick, one "
                     "column per frame field, named with its unit (gap_m, supply_pressure_Pa, valve_voltage_V). "
                     "Parquet keeps exact types and field descriptions; CSV numbers read back exactly."),
        epilog="examples:\n  rigctl export RUN --format parquet\n  rigctl export RUN --format csv --out step.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("run", metavar="RUN", help="a run folder")
    e.add_argument("--format", choices=("csv", "parquet"), default="csv", help="output format (default csv)")
    e.add_argument("--out", metavar="FILE", default=None,
                   help="output file (default: recording.csv / recording.parquet in the run folder)")
    e.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    run = check_run(args.run)
    path = export_run(run, args.format, args.out)
    print(f"wrote {path}")
    return 0
