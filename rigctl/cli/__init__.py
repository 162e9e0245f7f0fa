"""The ``rigctl`` command line: argparse only, one module per command.

Each module registers one command's parser and turns its arguments into a call of the
application (``rigctl.session``, ``rigctl.playback``, ``rigctl.studies``, ``rigctl.data``);
no module elsewhere imports from here. ``main`` maps the application's errors to exit codes.
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from typing import Any, NoReturn

from drivers.errors import BackendUnavailableError, CalibrationError, DriverError, UnknownBackendError
from rigctl import __version__
from rigctl.cli import analyse, check, ctl, devices, emulate, export, model, replay, run, runs, study, tune
from rigctl.config import ConfigError
from rigctl.control.realtime import RealTimeError, RealTimeWarning
from rigctl.data.export import ExportError
from rigctl.data.outcome import BAD_INPUT_STATUS, EXIT_STATUS, ERROR, INTERRUPTED
from rigctl.data.runs import NotARunError
from rigctl.data.writer import RunFolderError
from rigctl.playback import ReplayError
from rigctl.session_end import interrupts_once
from rigctl.view.sinks import LiveViewError

#: Set to show the traceback of an unexpected error instead of its one line.
TRACEBACK_ENV = "RIGCTL_TRACEBACK"


class OneLineParser(argparse.ArgumentParser):
    """An argument error is one line naming the option, the value and what is allowed
    (argparse's own message), and where to read more; exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(BAD_INPUT_STATUS, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="rigctl",
        description="Run the active thrust hybrid bearing test rig, its simulated twin and the film model.",
        epilog="Every command has its own --help. Configuration keys carry their SI unit in their name.",
    )
    parser.add_argument("--version", action="version", version=f"rigctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in (run, ctl, runs, replay, export, devices, check, emulate, model, study, tune, analyse):
        command.register(sub)
    return parser


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


_show_warning = warnings.showwarning


def _one_line_warning(message: Any, category: type, filename: str, lineno: int, file: Any = None,
                      line: str | None = None) -> None:
    """The loop's real-time warnings as the one line they are written as; others as Python shows them."""
    if issubclass(category, RealTimeWarning):
        print(f"warning: {message}", file=file or sys.stderr)
    else:
        _show_warning(message, category, filename, lineno, file, line)


def main(argv: list[str] | None = None) -> int:
    """Run one command; every failure is one line on stderr and an exit status
    (docs/safety.md): 2 bad input, 1 an error, 130 interrupted, and a session's own
    status for how it ended (3 tripped, 4 recording failed)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _one_line_warning
    try:
        # The first Ctrl-C (or SIGTERM) stops the command; later ones cannot cut its close
        # short, nor the last lines it prints.
        with interrupts_once(keep_after=True):
            return int(args.func(args) or 0)
    except (ConfigError, ExportError, LiveViewError, ReplayError, CalibrationError,
            UnknownBackendError, BackendUnavailableError) as e:
        # A configuration error may hold one line per problem: each names its key.
        print("\n".join(f"error: {line}" for line in str(e).splitlines() or [type(e).__name__]), file=sys.stderr)
        return BAD_INPUT_STATUS
    except (RunFolderError, NotARunError, FileNotFoundError, IsADirectoryError, PermissionError) as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return BAD_INPUT_STATUS
    except DriverError as e:
        print(f"error: rig: {_one_line(e)}", file=sys.stderr)
        return EXIT_STATUS[ERROR]
    except RealTimeError as e:  # loop.realtime = "required" on a machine that does not permit it
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return EXIT_STATUS[ERROR]
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_STATUS[INTERRUPTED]
    except Exception as e:  # noqa: BLE001 (an operator gets one line, not a traceback)
        if os.environ.get(TRACEBACK_ENV):
            traceback.print_exc()
        else:
            print(f"error: {type(e).__name__}: {_one_line(e)} (set {TRACEBACK_ENV}=1 for the traceback)",
                  file=sys.stderr)
        return EXIT_STATUS[ERROR]


