"""The ``rigctl`` command line: argparse only, one module per command.

Each module registers one command's parser and turns its arguments into a call of the
application (``rigctl.session``, ``rigctl.playback``, ``rigctl.studies``, ``rigctl.data``);
no module elsewhere imports from here. ``main`` maps the application's errors to exit codes.
"""
from __future__ import annotations

import argparse
import sys

from drivers.errors import BackendUnavailableError, DriverError, UnknownBackendError
from rigctl import __version__
from rigctl.cli import analyse, check, ctl, devices, emulate, export, model, replay, run, runs, study, tune
from rigctl.config import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rigctl",
        description="Run the active thrust hybrid bearing test rig, its simulated twin and the film model.",
        epilog="Every command has its own --help. Configuration keys carry their SI unit in their name.",
    )
    parser.add_argument("--version", action="version", version=f"rigctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in (run, ctl, runs, replay, export, devices, check, emulate, model, study, tune, analyse):
        command.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (UnknownBackendError, BackendUnavailableError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except DriverError as e:
        print(f"error: rig: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


