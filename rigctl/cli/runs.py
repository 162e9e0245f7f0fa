"""``rigctl runs``: the recorded runs and their headline figures."""
from __future__ import annotations

import argparse

from rigctl.data.listing import format_runs_table, list_runs


def register(sub: argparse._SubParsersAction) -> None:
    rs = sub.add_parser("runs", help="list recorded runs with their summaries",
                        description="List the run folders under a root with their summaries (newest last).")
    rs.add_argument("--root", default="runs", metavar="DIR", help="folder holding the run folders (default runs/)")
    rs.set_defaults(func=cmd_runs)


def cmd_runs(args: argparse.Namespace) -> int:
    runs = list_runs(args.root)
    if not runs:
        print(f"no runs under {args.root}/ (start one with: rigctl run)")
        return 0
    print(format_runs_table(runs))
    return 0
