"""``rigctl emulate serial|can``: the simulated rig as a device on a pseudo-terminal, at the line's pace."""
from __future__ import annotations

import argparse
import sys
import threading
import time

from rigctl.cli.commands import HELP
from rigctl.config.loading import ConfigError
from rigctl.operator.emulate import CAN_ADAPTERS, DEVICE_PRIORITY, start_emulator
from rigctl.config.rig import load_rig_config
from rigctl.interrupts import interrupts_once


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "emulate",
        help=HELP["emulate"],
        description=(
            "Run the configuration's simulated rig (the film model, the load, the probes) on the wall clock and "
            "serve it as a device: 'serial' speaks the serial backend's protocols (the binary frames and the ASCII "
            "lines) on a pseudo-terminal, 'can' speaks the CAN backend's frames through a CAN adapter on a "
            "pseudo-terminal (--adapter: python-can's CAN-over-serial 'serial' interface, or 'slcan'). The line "
            "keeps its time: every byte takes 10 bits at --baudrate (default serial.baudrate), every CAN frame its "
            "own bits at --bitrate (default can.bitrate), so a session against it meets a real line's timing (the "
            "emulator's own latency, about 0.1 ms a reply here, stands in for an adapter's; --reply-latency adds "
            "more); a loop rate the line cannot carry is refused "
            "(exit 2), as the session would refuse it. It prints where, and the rigctl run line that connects a "
            "session to it (the same configuration and overrides, the terminal, and the rotor and valve values "
            "the observer law needs when the configuration does not give them); Ctrl-C stops it. Without requests "
            "for 0.5 s the device drives the safe outputs it was last given."
        ),
        epilog=(
            "example:\n"
            "  rigctl emulate serial --config config/serial.toml   # prints /dev/pts/7 and the line to run\n"
            "  rigctl run --config config/serial.toml --set serial.port=/dev/pts/7 --plan config/plans/startup.toml\n"
            "  rigctl emulate can --config config/can.toml --bitrate 500000   # refused: 1 kHz needs 86 % of it"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("kind", choices=("serial", "can"), help="the device to emulate")
    e.add_argument("--config", metavar="FILE", help="rig configuration TOML of the simulated rig and the host's line "
                                                    "(default: config/sim.toml)")
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable); the printed line repeats all but sim.* ones")
    e.add_argument("--baudrate", type=int, metavar="BIT_S",
                   help="serial: the emulated line's rate, bit/s (serial.baudrate; the printed line says it)")
    e.add_argument("--bitrate", type=int, metavar="BIT_S",
                   help="can: the emulated bus's rate, bit/s (can.bitrate; the printed line says it)")
    e.add_argument("--adapter", choices=CAN_ADAPTERS, default="serial",
                   help="can: the adapter emulated, as python-can opens it (default serial: python-can reads its "
                        "frames a field at a time; slcan, a byte at a time, costs the host about 0.5 ms a tick more)")
    e.add_argument("--reply-latency", type=float, default=0.0, metavar="S",
                   help="no reply sooner than this after its request, s (a USB adapter's polling; default 0: the "
                        "emulator's own latency only)")
    e.add_argument("--seed", type=int, help="seed of the simulated rig's noise")
    e.add_argument("--rt-priority", type=int, default=DEVICE_PRIORITY, metavar="P",
                   help=f"SCHED_FIFO priority of the device's threads where the system allows it (root or "
                        f"CAP_SYS_NICE), so that the host's load does not stretch the line's time; 0: the system's "
                        f"default (default {DEVICE_PRIORITY})")
    e.set_defaults(func=cmd_emulate)


def cmd_emulate(args: argparse.Namespace) -> int:
    overrides = list(args.overrides)
    for flag, kind, key in (("baudrate", "serial", "serial.baudrate"), ("bitrate", "can", "can.bitrate")):
        value = getattr(args, flag)
        if value is not None:
            if args.kind != kind:
                raise ConfigError(f"--{flag} {value}: the {kind} line's rate; allowed only with 'rigctl emulate {kind}'")
            overrides.append(f"{key}={value}")
    if not 0 <= args.rt_priority <= 99:
        raise ConfigError(f"--rt-priority {args.rt_priority}: allowed 0 (none) or 1..99")
    if not 0 <= args.reply_latency <= 0.1:
        raise ConfigError(f"--reply-latency {args.reply_latency}: allowed 0..0.1 s")
    cfg, _ = load_rig_config(args.config, overrides)
    emu = start_emulator(cfg, args.kind, args.seed, config_path=args.config, overrides=overrides,
                         priority=args.rt_priority or None, adapter=args.adapter, reply_latency_s=args.reply_latency)
    print(f"{args.kind} device (simulated rig) on {emu.port}, the line at {emu.rate_bps:.0f} bit/s", flush=True)
    print(f"connect a session: {emu.connect}", flush=True)
    time.sleep(0.1)  # the serving thread has asked for its priority by now
    if getattr(emu.server, "priority_problem", None):
        print(f"note: {emu.server.priority_problem}", file=sys.stderr, flush=True)
    try:
        with interrupts_once():
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0
