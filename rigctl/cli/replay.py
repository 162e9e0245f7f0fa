"""``rigctl replay``: a recorded run to the viewer, or through the controller."""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from rigctl.cli.commands import HELP
from rigctl.cli.args import check_run
from rigctl.config.loading import ConfigError
from drivers.recording import COMPLETE
from rigctl.data.outcome import DAMAGED_STATUS
from rigctl.data.runs import open_run
from rigctl.playback import replay_through_controller, replay_to_viewer
from rigctl.cli.viewer import add_viewer_arguments, viewer_sinks


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "replay",
        help=HELP["replay"],
        description=(
            "Send a recorded run to the rerun viewer or to an .rrd file with its recorded timelines "
            "(t = the rig's acquisition time, tick), its events and the live view's layout, so it can be "
            "scrubbed. As fast as possible by default; --speed paces it like a live run.\n\n"
            "With --control the recorded measurements (raw volts) go through the controller again instead: "
            "the run's own configuration plus any --set overrides, on the run's own tick times (a real-clock "
            "run's late ticks and missed deadlines included), with the recorded operator commands at their ticks. "
            "The replayed commands are recorded in a new run folder beside the recorded ones (compare.arrow: "
            "recorded vs replayed valve voltage per tick). With no --set the commands must come out identical "
            "(a real-clock run's within 1e-9 V), else it says why they differ and exits 1; with --set it is a "
            "what-if (the recorded plant does not respond to the new commands) and it names the keys it changed."
        ),
        epilog=(
            "examples:\n"
            "  rigctl replay runs/20260509T073525.123Z_3f9a1c --rrd step.rrd     # then: rerun step.rrd\n"
            "  rigctl replay RUN --viewer spawn --speed 1 --from 2 --to 4          # live pace, a 2 s window\n"
            "  rigctl replay RUN --viewer serve 0.0.0.0:9876                       # for a viewer elsewhere, until Ctrl-C\n"
            "  rigctl replay RUN --control                                         # regression: same commands?\n"
            "  rigctl replay RUN --control --set control.observer.effort_Pa_per_um=2e4   # what-if on the law\n"
            "  rigctl replay RUN --control --set control.law='\"pid\"'                 # the paper's PID instead"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("run", metavar="RUN", help="a run folder (holding recording.arrow and config.toml)")
    add_viewer_arguments(r)
    r.add_argument("--speed", type=float, metavar="X", default=None,
                   help="pace the replay at X times real time (1 = as recorded); default: as fast as possible")
    r.add_argument("--from", dest="t_from", type=float, metavar="S", default=None,
                   help="start of the window, s of rig time (the recording's t_s)")
    r.add_argument("--to", dest="t_to", type=float, metavar="S", default=None,
                   help="end of the window, s of rig time")
    r.add_argument("--serve-for", type=_serve_seconds, metavar="S", default=None,
                   help="with --viewer serve: serve the replay for S seconds, then exit (default: until Ctrl-C)")
    r.add_argument("--no-film", action="store_true",
                   help="do not draw the film's pressure and temperature fields (simulated-rig runs)")
    r.add_argument("--control", action="store_true",
                   help="replay through the controller instead of to the viewer; records a new run folder")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="with --control: override a key of the recorded configuration (repeatable), "
                        "e.g. control.set_point_m=90e-6")
    r.add_argument("--out", metavar="DIR", default=None,
                   help="with --control: folder for the new run folder (default: beside RUN)")
    r.set_defaults(func=cmd_replay)


def _serve(described: list[str], serve_for_s: float | None) -> None:
    """Keep a served replay up: until Ctrl-C, or for ``serve_for_s`` seconds."""
    where = "; ".join(d for d in described if d.startswith("serving"))
    until = "until Ctrl-C" if serve_for_s is None else f"for {serve_for_s:g} s"
    deadline = math.inf if serve_for_s is None else time.monotonic() + serve_for_s
    try:  # from before the line that says so: a Ctrl-C right after it ends the serving, not the command
        print(f"replay: sent; {where} {until}", file=sys.stderr, flush=True)
        while time.monotonic() < deadline:
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        print("replay: stopped serving", file=sys.stderr)


def _serve_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text}: allowed a finite number of seconds >= 0")
    return v


#: Allowed --speed: slower than a thousandth of real time a replay would never end; past
#: ten thousand times it is as fast as possible anyway.
SPEED_RANGE = (1e-3, 1e4)


def cmd_replay(args: argparse.Namespace) -> int:
    """Exit 0 when sent (or, with --control, when the commands match or a what-if ran);
    5 when the recording or another of the run's files is damaged (what reads is still
    replayed, and each problem is printed)."""
    run = check_run(args.run, need_config=False)  # --control says so below if it has none
    lo, hi = SPEED_RANGE
    if args.speed is not None and not (lo <= args.speed <= hi):
        raise ConfigError(f"--speed {args.speed}: allowed {lo:g} .. {hi:g} times real time (1 = as recorded); "
                          "leave it out for as fast as possible")
    for flag, v in (("--from", args.t_from), ("--to", args.t_to)):
        if v is not None and not math.isfinite(v):
            raise ConfigError(f"{flag} {v}: must be a finite number of seconds of rig time")
    if args.t_from is not None and args.t_to is not None and not args.t_from < args.t_to:
        raise ConfigError(f"--from {args.t_from} s must be before --to {args.t_to} s")
    recorded = open_run(run)
    if recorded.recording.frames_good == 0:
        print(f"error: nothing to replay in {run}: the recording holds no good frame "
              f"({recorded.describe_recording()})", file=sys.stderr)
        return DAMAGED_STATUS
    if recorded.integrity != COMPLETE or recorded.damaged:
        print(f"replay: recording {recorded.describe_recording()}; replaying its good frames", file=sys.stderr)
    for problem in recorded.problems:
        print(f"replay: DAMAGED: {problem}", file=sys.stderr)
    if args.control and not recorded.config:
        raise ConfigError(f"{run}: a replay through the controller needs the run's configuration, and it has none "
                          f"that reads ({'; '.join(recorded.problems)})")
    rc = _replay(args, run)
    # A damaged run: 5, whether the commands matched or differed (the damage says why).
    return DAMAGED_STATUS if rc in (0, 1) and (recorded.damaged or recorded.problems) else rc


def _replay(args: argparse.Namespace, run: Path) -> int:
    if args.control:
        if args.speed is not None or args.t_from is not None or args.t_to is not None:
            raise ConfigError("--control replays the whole run on the virtual clock: --speed, --from and --to "
                              "do not apply")
        out = replay_through_controller(run, args.overrides, args.out)
        s = open_run(out).summary or {}
        print(f"replayed {s.get('replay_ticks')} ticks through the controller"
              + (f" with {', '.join(args.overrides)}" if args.overrides else " with the recorded configuration")
              + f", {s.get('replay_operator_commands', 0)} recorded operator commands")
        print(f"commands: {s.get('replay_verdict')}")
        for reason in s.get("replay_reasons") or []:
            print(f"  - {reason}")
        print(f"run folder: {out}  (compare.arrow: recorded vs replayed valve voltage per tick)")
        if s.get("replay_within_tolerance") or s.get("replay_changed_keys"):
            return 0
        if not s.get("replay_reasons"):
            print("replay: the commands differ with the recorded configuration and nothing to explain it: "
                  "the controller does not reproduce this run", file=sys.stderr)
        return 1
    if args.overrides or args.out:
        raise ConfigError("--set and --out apply with --control only (replay through the controller)")
    sinks = viewer_sinks(args)
    if not sinks:
        raise ConfigError("where to? give --viewer spawn|connect [URL]|serve [[HOST:]PORT] and/or --rrd FILE")
    serving = any(spec.startswith("serve") for spec in sinks)
    if args.serve_for is not None and not serving:
        raise ConfigError("--serve-for applies with --viewer serve only")
    res = replay_to_viewer(run, sinks, speed=args.speed, t_from=args.t_from, t_to=args.t_to,
                           film_images_hz=0.0 if args.no_film else 1.0,
                           hold=(lambda described: _serve(described, args.serve_for)) if serving else None)
    for m in res["messages"]:
        print(f"replay: {m}", file=sys.stderr)
    if not res["sinks"]:
        print("replay: no sink could be opened; nothing sent", file=sys.stderr)
        return 1
    span = ("" if res["rows"] == 0 else f" (t = {res['t_first_s']:.6g} .. {res['t_last_s']:.6g} s)")
    print(f"sent {res['rows']} frames{span}, {res['events']} events, {res['film_images']} film images "
          f"in {res['wall_s']:.2f} s to: {'; '.join(res['sinks'])}")
    return 0
