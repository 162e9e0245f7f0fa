"""``rigctl devices``: NI-DAQmx devices, serial ports and CAN interfaces on this machine."""
from __future__ import annotations

import argparse
import json

from rigctl.cli.commands import HELP
from rigctl.operator.devices import devices, format_devices


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("devices", help=HELP["devices"],
                       description="List what the hardware backends could open on this machine: NI-DAQmx devices "
                                   "(or why none: no library, no driver), serial ports, and the CAN interfaces "
                                   "python-can detects.")
    d.add_argument("--json", action="store_true", help="print JSON instead of text")
    d.set_defaults(func=cmd_devices)


def cmd_devices(args: argparse.Namespace) -> int:
    found = devices()
    print(json.dumps(found, indent=2) if args.json else format_devices(found))
    return 0
