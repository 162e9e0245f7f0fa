"""``rigctl run``: a recorded session of the rig."""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from rigctl.config import ConfigError
from rigctl.rig_config import load_rig_config
from rigctl.session import run_session
from rigctl.cli.viewer import add_viewer_arguments, liveview_from_args


def register(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser(
        "run",
        help="run a recorded session of the rig (the simulated rig by default)",
        description=(
            "Run the fixed-rate control loop on the configured rig and record it. With no arguments: the "
            "simulated rig of config/sim.toml, active control (PID on the gap) at the configured set point, "
            "the paper's axial load with A_D = 50 N, a few seconds on the real clock; then a summary. "
            "The run folder (recording.arrow, config.toml, events.jsonl, summary.json) goes under runs/."
        ),
        epilog=(
            "examples:\n"
            "  rigctl run --clock virtual --duration 20          # as fast as the CPU allows\n"
            "  rigctl run --mode passive                         # the passive bearing (constant supply pressure)\n"
            "  rigctl run --set sim.load.amplitude_N=75 --set control.kp_V_per_mm=5\n"
            "  rigctl run --config config/sim.toml --out runs/seed7 --seed 7"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: config/sim.toml)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key by its dotted name (repeatable), e.g. control.set_point_m=90e-6")
    r.add_argument("--duration", type=float, metavar="S", help="run length, s (loop.duration_s)")
    r.add_argument("--clock", choices=("real", "virtual"), help="real: wall-clock deadlines; virtual: as fast as possible (loop.clock)")
    r.add_argument("--mode", choices=("active", "passive", "manual"), help="active: PID on the gap (ATHB); passive: constant valve voltage (THB) (control.mode)")
    r.add_argument("--out", metavar="DIR", help="folder for run folders (recording.root, default runs/)")
    r.add_argument("--seed", type=int, help="seed of the simulated rig's noise (deterministic runs)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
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
        extra.append(f"recording.root={_toml_str(args.out)}")
    return list(args.overrides) + extra


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def format_summary(summary: dict[str, Any]) -> str:
    def um(k: str) -> str:
        v = summary.get(k)
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * 1e6:.3f} um"

    def num(k: str, scale: float = 1.0, unit: str = "", fmt: str = ".3f") -> str:
        v = summary.get(k)
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * scale:{fmt}} {unit}".rstrip()

    rows = [
        ("mode", str(summary.get("mode"))),
        ("set point", um("set_point_m")),
        ("gap mean", um("gap_mean_m")),
        ("gap RMS error", um("gap_rms_error_m")),
        ("peak-to-peak oscillation", um("gap_peak_to_peak_m")),
        ("mean friction power loss (100 Hz)", num("power_loss_mean_W", 1, "W")),
        ("ticks / missed / late", f"{summary.get('frames', 0)} / {summary.get('missed_ticks', 0)} / {summary.get('late_ticks', 0)}"),
        ("lateness p99", num("lateness_p99_s", 1e6, "us", ".1f")),
        ("safety", str(summary.get("loop_safety", "n/a"))),
        ("state at the end", str(summary.get("state", "n/a"))),
        ("exit", str(summary.get("exit"))),
        ("gap", str(summary.get("gap_verdict", "n/a"))),
        ("timing", str(summary.get("timing_verdict", "n/a"))),
    ]
    w = max(len(k) for k, _ in rows)
    note = f"(steady-state figures from t = {summary.get('settle_s', 0)} s)"
    return "\n".join(f"  {k:<{w}s}  {v}" for k, v in rows) + f"\n  {note}"


def cmd_run(args: argparse.Namespace) -> int:
    cfg, raw = load_rig_config(args.config, _overrides(args))
    view = liveview_from_args(args, cfg.loop.rate_hz, cfg.model_part() if cfg.rig.backend == "sim" else None)
    try:
        res = run_session(cfg, raw, seed=args.seed, progress=not args.quiet, liveview=view)
    finally:
        if view is not None:
            view.close()
    print(format_summary(res.summary))
    print(f"run folder: {res.run_dir}")
    if res.interrupted:
        print("interrupted: the recording was closed cleanly", file=sys.stderr)
        return 130
    return 0 if str(res.summary.get("exit")) == "ok" else 1
