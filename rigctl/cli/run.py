"""``rigctl run``: a recorded session of the rig."""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from rigctl.cli.commands import HELP
from rigctl.config.calibration import calibration_copies
from rigctl.cli.summary import format_summary
from rigctl.config.loading import ConfigError, toml_string
from rigctl.operator.console_process import ConsoleProcess, has_terminal
from rigctl.operator.control_socket import ensure_token, serve_control
from rigctl.operator.plan import Plan, join_plans, load_plan, run_plan
from rigctl.data.outcome import ERROR, EXIT_STATUS, INTERRUPTED, RECORDING_FAILED, TRIPPED
from rigctl.config.rig import load_rig_config
from rigctl.session.run import command_limits, nominal_valve_gain, run_session
from rigctl.cli.viewer import add_viewer_arguments, liveview_from_args


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "run",
        help=HELP["run"],
        description=(
            "Run the fixed-rate control loop on the configured rig and record it. With no arguments: the "
            "simulated rig of config/sim.toml, active control of the gap (the configured control law, control.law) at the configured set point, "
            "the paper's axial load with A_D = 50 N, a few seconds on the real clock; then a summary. "
            "The run folder (recording.arrow, config.toml, events.jsonl, summary.json, session.json) goes under "
            "runs/. In a terminal a live console shows the session and takes commands (Esc: E-STOP): 'rigctl console', "
            "a process of its own on the session's control socket, so the loop's process renders nothing; without "
            "a terminal, a progress line. While it runs, 'rigctl ctl' sends commands through control.sock in the run "
            "folder (and 'rigctl console RUN' attaches another console). "
            "On the real clock the loop runs at SCHED_FIFO on a CPU of its own where the machine permits it (root, "
            "CAP_SYS_NICE or an rtprio limit; loop.realtime, loop.rt_priority, loop.cpu_affinity), its other threads "
            "and the recording's writer process on the other CPUs, and waits for each deadline with the hybrid wait "
            "(loop.wait); where it is not permitted one line says so and the loop spins as an ordinary thread. "
            "summary.json's 'realtime' says what was in force. The law rides through missed deadlines and failed "
            "reads (it predicts through them); a loop that stood still longer than safety.max_stall_s (10 ms) trips "
            "('stall', exit 3) before it writes a command. A serial or CAN rig's loop rate is checked against its "
            "line first: a rate the line cannot carry is refused (exit 2) with the highest one it does "
            "(docs/drivers.md, line budgets); an NI-DAQmx rig in hardware-timed single point is paced by the DAQ's "
            "sample clock."
        ),
        epilog=(
            "examples:\n"
            "  rigctl run --clock virtual --duration 20          # as fast as the CPU allows\n"
            "  rigctl run --mode passive                         # the passive bearing (constant supply pressure)\n"
            "  rigctl run --set sim.load.amplitude_N=75 --set control.kp_V_per_mm=5\n"
            "  rigctl run --config config/sim.toml --out runs/seed7 --seed 7\n"
            "  rigctl run --armed --plan config/plans/startup.toml --plan config/plans/shutdown.toml --duration 20\n"
            "  rigctl run --set 'loop.realtime=\"off\"'           # the loop an ordinary thread (as where not permitted)"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: config/sim.toml)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key by its dotted name (repeatable), e.g. control.set_point_m=90e-6")
    r.add_argument("--duration", type=float, metavar="S", help="run length, s (loop.duration_s)")
    r.add_argument("--clock", choices=("real", "virtual"), help="real: wall-clock deadlines; virtual: as fast as possible (loop.clock)")
    r.add_argument("--mode", choices=("active", "passive", "manual"), help="active: the control law on the gap (ATHB; control.law: observer by default, or the paper's pid); passive: constant valve voltage (THB) (control.mode)")
    r.add_argument("--out", metavar="DIR", help="folder for run folders (recording.root, default runs/)")
    r.add_argument("--seed", type=int, help="seed of the simulated rig's noise (deterministic runs)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--no-console", action="store_true",
                   help="no live console even in a terminal (the progress line instead); without a terminal "
                        "there is never a console")
    r.add_argument("--plan", dest="plans", action="append", default=[], metavar="FILE",
                   help="a session plan ([[step]] tables, e.g. config/plans/startup.toml); repeatable: "
                        "the plans run one after another; copied into the run folder")
    r.add_argument("--operator", metavar="NAME", help="who runs the session (session.operator)")
    r.add_argument("--notes", metavar="TEXT", help="notes recorded with the run (session.notes)")
    r.add_argument("--armed", action="store_true",
                   help="start armed: probes read and recorded, outputs safe until a mode command (session.start)")
    add_viewer_arguments(r)
    r.set_defaults(func=cmd_run)


def _overrides(args: argparse.Namespace) -> list[str]:
    extra = []
    if args.duration is not None:
        if not (args.duration > 0 and math.isfinite(args.duration)):
            raise ConfigError(f"--duration {args.duration}: must be a positive number of seconds")
        extra.append(f"loop.duration_s={args.duration!r}")
    if args.clock:
        extra.append(f'loop.clock="{args.clock}"')
    if args.mode:
        extra.append(f'control.mode="{args.mode}"')
    if args.out:
        extra.append(f"recording.root={toml_string(args.out)}")
    if args.operator is not None:
        extra.append(f"session.operator={toml_string(args.operator)}")
    if args.notes is not None:
        extra.append(f"session.notes={toml_string(args.notes)}")
    if args.armed:
        extra.append('session.start="armed"')
    return list(args.overrides) + extra



def _plan(args: argparse.Namespace, cfg: Any) -> tuple[Plan | None, dict[str, bytes]]:
    """The session plans of --plan, checked before anything is driven, and their copies."""
    plans: list[Plan] = []
    limits = command_limits(cfg, nominal_valve_gain(cfg))
    for path in args.plans:
        first = sum(len(p.steps) for p in plans) + 1
        plans.append(load_plan(path, backend=cfg.rig.backend, first_step=first, limits=limits))
    files = {f"plan/{i + 1}_{p.name}": p.content for i, p in enumerate(plans)}
    return (join_plans(plans) if plans else None), files


def ending_message(summary: dict[str, Any]) -> str | None:
    """The one line a session that did not complete prints on stderr (None when it completed)."""
    ended = summary.get("ended")
    if ended == TRIPPED:
        t = summary.get("trip_t_s")
        at = f" at t = {t:.4f} s" if isinstance(t, (int, float)) else ""
        unconfirmed = summary.get("rig_close_error") or summary.get("loop_safe_state_error")
        held = (f"the rig did not confirm its safe state ({unconfirmed}): its own watchdog holds the outputs"
                if unconfirmed else "the rig was held in its safe state to the end")
        return f"tripped{at}: {summary.get('trip_reason') or summary.get('trip_cause') or 'no reason given'}; {held}"
    if ended == RECORDING_FAILED:
        t = summary.get("t_last_s")
        last = f" (the recording holds {summary.get('frames', 0)} frames, to t = {t:.4f} s)" if t is not None else ""
        return (f"error: recording failed: {summary.get('recording_failure')}; the rig was stopped in its "
                f"safe state{last}")
    if ended == INTERRUPTED:
        tripped = (f"; it had tripped: {summary.get('trip_reason') or summary.get('trip_cause')}"
                   if summary.get("safety") == TRIPPED else "")
        if summary.get("clean_close"):
            return f"interrupted: the recording was closed cleanly{tripped}"
        return ("interrupted: the recording was NOT closed cleanly "
                f"({summary.get('recorder_error') or 'no end-of-stream marker'}); it reads up to its last good "
                f"batch{tripped}")
    if ended == ERROR:
        return str(summary.get("exit"))
    return None


def cmd_run(args: argparse.Namespace) -> int:
    cfg, raw = load_rig_config(args.config, _overrides(args))
    plan, files = _plan(args, cfg)
    files.update(calibration_copies(cfg.calibration.files))
    ss = cfg.session
    attachments: list[Any] = []
    if ss.control_socket:
        if ss.control_listen:
            # Checked (or made) before anything is driven: a TCP listener only with its token.
            _, made = ensure_token(ss.control_token_file)
            if made:
                print(f"made the control token file {ss.control_token_file} (mode 0600)", file=sys.stderr)
        attachments.append(lambda loop, run: serve_control(loop, run, ss.control_listen, ss.control_token_file))
    if plan is not None:
        attachments.append(lambda loop, run: run_plan(plan, loop, run))
    console = None
    if has_terminal() and not (args.no_console or args.quiet):
        if ss.control_socket:
            console = ConsoleProcess()  # after the socket: it talks to the session through it
            attachments.append(console.attach)
        else:
            print("no console: it talks to the session through its control socket (session.control_socket = "
                  "false); the progress line instead", file=sys.stderr)
    view = liveview_from_args(args, cfg.loop.rate_hz, cfg.model_part() if cfg.rig.backend == "sim" else None)
    try:
        res = run_session(cfg, raw, seed=args.seed, progress=not args.quiet, liveview=view,
                          attachments=attachments, files=files,
                          foreground=console.foreground if console is not None else None)
    finally:
        if view is not None:
            view.close()
    print(format_summary(res.summary))
    print(f"run folder: {res.run_dir}")
    message = ending_message(res.summary)
    if message:
        print(message, file=sys.stderr)
    if console is not None and console.returncode:
        print(f"the console ended with status {console.returncode}", file=sys.stderr)
    return int(res.summary.get("exit_status", EXIT_STATUS[INTERRUPTED] if res.interrupted else EXIT_STATUS[ERROR]))
