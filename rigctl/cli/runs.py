"""``rigctl runs``: the recorded runs, how each ended, and what is wrong with a damaged one."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Iterable

from rigctl.cli.commands import HELP
from rigctl.cli.args import locate_run
from rigctl.cli.summary import format_summary
from rigctl.cli.table import format_table
from rigctl.data.listing import RunInfo, list_runs, run_info
from rigctl.data.metadata import SESSION_NAME
from rigctl.data.reading import read_recording_stream
from rigctl.data.runs import read_summary


def register(sub: argparse._SubParsersAction) -> None:
    rs = sub.add_parser(
        "runs", help=HELP["runs"],
        description=("List the run folders under a root (newest last): mode, clock, how the run ended "
                     "(completed, tripped, recording failed, interrupted, error), the trip's cause, whether "
                     "the recording is complete, truncated or corrupt, and the headline figures. A run with a "
                     "missing or unreadable summary, or a recording that does not match it, is listed as "
                     "DAMAGED with what is wrong. With RUN (a name as the list prints it, a unique part of one, "
                     "its id, or a path): that run in full, its session metadata and files, its recording "
                     "verified batch by batch."),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  rigctl runs\n  rigctl runs 20261215T074841.091Z_a0a597      # one run, verified",
    )
    rs.add_argument("run", nargs="*", metavar="RUN", help="runs to show in full: names as listed, ids or paths")
    rs.add_argument("--root", default="runs", metavar="DIR", help="folder holding the run folders (default runs/)")
    rs.add_argument("--quick", action="store_true",
                    help="check only each recording's framing (a cut, a broken stream), not every batch's checksum")
    rs.set_defaults(func=cmd_runs)


def cmd_runs(args: argparse.Namespace) -> int:
    if args.run:
        paths = [locate_run(r, root=args.root) for r in args.run]
        print("\n\n".join(format_run_detail(p) for p in paths))
        return 0
    runs = list_runs(args.root, verify=not args.quick)
    if not runs:
        print(f"no runs under {args.root}/ (start one with: rigctl run)")
        return 0
    print(format_runs_table(runs))
    damaged = sum(r.damaged for r in runs)
    if damaged:
        print(f"{damaged} damaged run{'s' if damaged != 1 else ''}: rigctl runs RUN says what is wrong")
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


def _recording_cell(r: RunInfo) -> str:
    text = r.recording
    if r.dropped_frames:
        text += f", {r.dropped_frames} dropped"
    return text


def format_runs_table(runs: Iterable[RunInfo]) -> str:
    """Plain-text table of runs: name, start (UTC), duration (s), frames, mode, clock, how
    it ended, the trip's cause, the recording's state and the headline figures; a damaged
    run says DAMAGED and its problems in place of its figures."""
    header = ("run", "start (UTC)", "duration s", "frames", "mode", "clock", "ended", "trip", "recording",
              "gap held", "figures")
    rows = []
    for r in runs:
        start = (r.start_utc or "?").replace("T", " ")[:19]
        ended = r.ended or "?"
        if r.damaged:
            ended = f"DAMAGED ({ended})" if r.ended else "DAMAGED"
        rows.append((r.name, start, f"{r.duration_s:.3f}", "?" if r.frames is None else str(r.frames),
                     r.mode or "?", r.clock or "?", ended, r.trip or "-", _recording_cell(r),
                     {True: "yes", False: "NO"}.get(r.gap_held, "-"),
                     "; ".join(r.problems) if r.damaged else _headline(r.figures)))
    if not rows:
        return "no runs"
    return format_table(header, rows, align="llrrllllll" + "l", rule=True)


def format_run_detail(path: Path) -> str:
    """One run in full: its session metadata and files, how it ended, its trip, every
    problem, its recording verified batch by batch (checksums included), its summary."""
    info = run_info(path)
    lines = [f"run {info.name}  ({info.path})"]
    s = read_summary(path) or {}  # what is wrong with it is among the problems
    try:
        verified = read_recording_stream(path).describe()
    except Exception as exc:  # noqa: BLE001 (a damaged run is described, not an error)
        verified = f"cannot be read ({' '.join(str(exc).split())})"
    meta = path / SESSION_NAME
    if meta.is_file():
        try:
            m = json.loads(meta.read_text(encoding="utf-8"))
            who = ", ".join(f"{k} {m[k]!r}" for k in ("operator", "rig", "notes") if m.get(k))
            lines.append(f"  session: {who or '(no operator, rig or notes recorded)'}")
            lines += [f"  file {f['name']}  sha256 {f['sha256'][:16]}..." for f in m.get("files", [])]
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            lines.append(f"  session: {SESSION_NAME} unreadable ({type(exc).__name__}: {exc})")
    rows = [
        ("mode / clock", f"{info.mode or '?'} / {info.clock or '?'}"),
        ("ended", f"{info.ended or '?'} (exit status {s.get('exit_status', '?')})"),
        ("safety", f"{s.get('safety') or '?'}" + (f": {s.get('trip_reason') or info.trip}"
                                                   f" at t = {s.get('trip_t_s')} s" if info.trip else "")),
        ("recording", verified),
        ("recording failure", str(s.get("recording_failure") or "-")),
    ]
    lines += [f"  {k:<18s} {v}" for k, v in rows]
    if info.problems:
        lines.append("  DAMAGED:")
        lines += [f"    - {p}" for p in info.problems]
    if s:
        lines.append(format_summary(s))
    return "\n".join(lines)
