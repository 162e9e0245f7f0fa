"""The ``rigctl`` command line."""
from __future__ import annotations

import argparse
import sys

from rigctl import __version__
from drivers.errors import BackendUnavailableError, DriverError, UnknownBackendError
from rigctl.config import ConfigError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rigctl",
        description="Run the active thrust hybrid bearing test rig, its simulated twin and the film model.",
        epilog="Every command has its own --help. Configuration keys carry their SI unit in their name.",
    )
    parser.add_argument("--version", action="version", version=f"rigctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    from rigctl import model_cli, replay_cli, run_cli, study_cli

    run_cli.register(sub)
    replay_cli.register(sub)
    model_cli.register(sub)
    study_cli.register(sub)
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


if __name__ == "__main__":
    sys.exit(main())
