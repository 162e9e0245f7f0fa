"""``rigctl export``: a run's recording as CSV or Parquet."""
from __future__ import annotations

import argparse
import sys

from rigctl.cli.commands import HELP
from rigctl.cli.args import check_run
from rigctl.data.export import NothingToExportError, export_run
from rigctl.data.outcome import DAMAGED_STATUS


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "export",
        help=HELP["export"],
        description=("Write a run's recording as CSV or Parquet for analysis elsewhere: one row per tick, one "
                     "column per frame field, named with its unit (gap_m, supply_pressure_Pa, valve_voltage_V). "
                     "Parquet keeps exact types and field descriptions; CSV numbers read back exactly."),
        epilog="examples:\n  rigctl export RUN --format parquet\n  rigctl export RUN --format csv --out step.csv",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("run", metavar="RUN", help="a run folder")
    e.add_argument("--format", choices=("csv", "parquet"), default="csv", help="output format (default csv)")
    e.add_argument("--out", metavar="FILE", default=None,
                   help="output file, or a folder for RUN.FORMAT (default: recording.csv / recording.parquet in the "
                        "run folder); an existing file is kept unless --force; never a link or a device")
    e.add_argument("--force", action="store_true", help="replace an existing output file")
    e.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    """Exit 0 for a whole recording, and for one a crash cut (no summary to say more was
    recorded); 5 when the file holds fewer frames than the run recorded (corrupt, or
    truncated after the run closed); nothing is written when no frame is good."""
    run = check_run(args.run, need_config=False)  # the recording is all an export needs
    try:
        res = export_run(run, args.format, args.out, force=args.force)
    except NothingToExportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return DAMAGED_STATUS
    print(res.describe())
    if res.damaged:
        print(f"error: the recording of {run} is damaged: the export holds only its good frames", file=sys.stderr)
        return DAMAGED_STATUS
    return 0
