"""``rigctl check``: every channel read for a second with nothing driven; an optional valve step."""
from __future__ import annotations

import argparse
import json
import math

from rigctl.cli.commands import HELP
from drivers.channels import ChannelMap
from rigctl.config.loading import ConfigError
from rigctl.operator.check import check_rig, format_check
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_rig, check_line, loop_clock


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "check",
        help=HELP["check"],
        description=(
            "Open the configured rig with its outputs in the safe state, read every input channel for --seconds "
            "at the loop rate, and print per channel the raw volts, the calibrated value, the noise and the range "
            "check, and the gap probes' agreement; for a serial or CAN rig, its line budget: the bytes or bits a tick "
            "puts on the line, the share of it the loop rate takes and the highest rate it carries (a rate it cannot "
            "carry is refused, exit 2). With --valve-step V the valve is then stepped from its safe "
            "voltage to V (the pump off unless --pump on) and the supply pressure's response is fitted: gain and "
            "time constant. Exit 0 when every channel is in range and the probes agree, 1 otherwise."
        ),
        epilog="example:\n  rigctl check --config config/serial.toml --set serial.port=/dev/ttyUSB0 --valve-step 1",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: the simulated rig)")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable)")
    c.add_argument("--seconds", type=float, default=1.0, metavar="S", help="how long to read, s (default 1)")
    c.add_argument("--valve-step", type=float, metavar="V", help="then step the valve to V volts")
    c.add_argument("--pump", choices=("on", "off"), default="off", help="pump during the valve step (default off)")
    c.add_argument("--json", action="store_true", help="print JSON instead of a table")
    c.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.seconds) and 0 < args.seconds <= 60):
        raise ConfigError(f"--seconds {args.seconds}: must be a number of seconds in (0, 60]")
    cfg, _ = load_rig_config(args.config, args.overrides)
    lo, hi = cfg.control.valve_min_V, cfg.control.valve_max_V
    if args.valve_step is not None and not lo <= args.valve_step <= hi:
        raise ConfigError(f"--valve-step {args.valve_step}: must be within the valve limits {lo}..{hi} V")
    channel_map = ChannelMap(cfg.channels)
    rig = build_rig(cfg, channel_map)
    check_line(cfg, rig)  # a loop rate the line cannot carry is refused before the rig opens
    clock = loop_clock(cfg, rig) if rig.sample_clock(1.0 / cfg.loop.rate_hz) is not None else None
    try:
        report = check_rig(rig, channel_map, rate_hz=cfg.loop.rate_hz, seconds=args.seconds,
                           virtual=cfg.loop.clock == "virtual", disagreement_m=cfg.estimator.disagreement_m,
                           step_V=args.valve_step, pump_on=args.pump == "on", clock=clock)
    finally:
        rig.close()
    print(json.dumps(report, indent=2) if args.json else format_check(report))
    return 0 if report["ok"] else 1
