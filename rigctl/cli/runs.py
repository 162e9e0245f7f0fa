"""``rigctl runs``: the recorded runs and their headline figures."""
from __future__ import annotations

import argparse
from typing import Any, Iterable

import json
from pathlib import Path

from rigctl.cli.args import check_run
from rigctl.cli.summary import format_summary
from rigctl.cli.table import format_table
from rigctl.data.listing import RunInfo, list_runs
from rigctl.data.metadata import SESSION_NAME
from rigctl.data.runs import open_run


def register(sub: argparse._SubParsersAction) -> None:
    rs = sub.add_parser("runs", help="list recorded runs with their summaries, or show one",
                        description="List the run folders under a root with their summaries and verdicts (newest "
                                    "last); with RUN, show that run's whole summary, session metadata and files. "
                                    "RUN is a name as the list prints it, a unique part of one (its id), or a path.")
    rs.add_argument("runs", nargs="*", metavar="RUN", help="runs to show in full")
    rs.add_argument("--root", default="runs", metavar="DIR", help="folder holding the run folders (default runs/)")
    rs.set_defaults(func=cmd_runs)


def _show(path: Path) -> str:
    run = open_run(path)
    lines = [f"run {run.name}  ({path})"]
    meta = path / SESSION_NAME
    if meta.is_file():
        m = json.loads(meta.read_text(encoding="utf-8"))
        who = ", ".join(f"{k} {m[k]!r}" for k in ("operator", "rig", "notes") if m.get(k))
        lines.append(f"  session: {who or '(no operator, rig or notes recorded)'}")
        lines += [f"  file {f['name']}  sha256 {f['sha256'][:16]}..." for f in m.get("files", [])]
    if run.summary is None:
        lines.append("  no summary.json: the session did not close (crashed, or still running); "
                     f"{run.table.num_rows} frames recorded")
    else:
        lines.append(format_summary(run.summary))
    return "\n".join(lines)


def cmd_runs(args: argparse.Namespace) -> int:
    if args.runs:
        print("\n\n".join(_show(check_run(name, args.root)) for name in args.runs))
        return 0
    runs = list_runs(args.root)
    if not runs:
        print(f"no runs under {args.root}/ (start one with: rigctl run)")
        return 0
    print(format_runs_table(runs))
    return 0


def _fmt_num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


#: Summary figures ``rigctl runs`` shows, with their display scale and unit.
HEADLINE = (("gap_mean_m", 1e6, "um", "gap"), ("gap_rms_error_m", 1e6, "um", "rms err"),
            ("gap_peak_to_peak_m", 1e6, "um", "p-p"), ("power_loss_mean_W", 1.0, "W", "loss"),
            ("missed_ticks", 1, "", "missed"))


def _headline(figures: dict) -> str:
    """The headline figures of a run summary (all of them when none is known)."""
    parts = [f"{label} {_fmt_num(figures[k] * scale)}{(' ' + unit) if unit else ''}"
             for k, scale, unit, label in HEADLINE if isinstance(figures.get(k), (int, float))]
    if not parts:
        return " ".join(f"{k}={_fmt_num(v)}" for k, v in figures.items())
    return ", ".join(parts)


def format_runs_table(runs: Iterable[RunInfo]) -> str:
    """Plain-text table of runs: name, start (UTC), duration (s), frames, closed
    cleanly, dropped frames, and the caller's summary figures as ``key=value``."""
    header = ("run", "start (UTC)", "duration s", "frames", "clean", "dropped", "gap held", "figures")
    rows = []
    for r in runs:
        start = (r.start_utc or "?").replace("T", " ")[:19]
        rows.append((r.name, start, f"{r.duration_s:.3f}", str(r.frames),
                     "yes" if r.clean_close else "NO (crashed)" if r.dropped_frames is None
                     else "no",
                     "?" if r.dropped_frames is None else str(r.dropped_frames),
                     {True: "yes", False: "NO"}.get(r.gap_held, "-"),
                     _headline(r.figures)))
    if not rows:
        return "no runs"
    return format_table(header, rows, align="llrrlrll", rule=True)
