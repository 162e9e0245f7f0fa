"""``rigctl emulate serial|can``: the simulated rig as a device on a pseudo-terminal."""
from __future__ import annotations

import argparse
import threading

from rigctl.cli.commands import HELP
from rigctl.operator.emulate import start_emulator
from rigctl.rig_config import load_rig_config
from rigctl.interrupts import interrupts_once


def register(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser(
        "emulate",
        help=HELP["emulate"],
        description=(
            "Run the configuration's simulated rig (the film model, the load, the probes) on the wall clock and "
            "serve it as a device: 'serial' speaks the serial backend's line protocol on a pseudo-terminal, 'can' "
            "speaks the CAN backend's frames through an slcan adapter on a pseudo-terminal (python-can's slcan "
            "interface). It prints where, and the --set options that point a session at it; Ctrl-C stops it. "
            "Without requests for 0.5 s the device drives the safe outputs it was last given."
        ),
        epilog=(
            "example:\n"
            "  rigctl emulate serial                   # prints e.g. /dev/pts/7\n"
            "  rigctl run --set rig.backend=serial --set serial.port=/dev/pts/7"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    e.add_argument("kind", choices=("serial", "can"), help="the device to emulate")
    e.add_argument("--config", metavar="FILE", help="rig configuration TOML of the simulated rig (default: config/sim.toml)")
    e.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable)")
    e.add_argument("--seed", type=int, help="seed of the simulated rig's noise")
    e.set_defaults(func=cmd_emulate)


def cmd_emulate(args: argparse.Namespace) -> int:
    cfg, _ = load_rig_config(args.config, args.overrides)
    emu = start_emulator(cfg, args.kind, args.seed)
    print(f"{args.kind} device (simulated rig) on {emu.port}", flush=True)
    print("connect a session: rigctl run " + " ".join(f"--set {s}" for s in emu.host_sets), flush=True)
    try:
        with interrupts_once():
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0
