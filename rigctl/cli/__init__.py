"""The ``rigctl`` command line: argparse only, one module per command, registered by import path.

Each module registers one command's parser and turns its arguments into a call of the
application (``rigctl.session``, ``rigctl.playback``, ``rigctl.studies``, ``rigctl.data``);
no module elsewhere imports from here. The commands are named in
:mod:`rigctl.cli.commands` with their one-line help; ``main`` imports only the module
of the command it runs, so that a light command (``rigctl ctl``) starts in tens of
milliseconds, and maps the application's errors to exit codes (:mod:`rigctl.cli.errors`).
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings
from importlib import import_module
from typing import Any, Iterable, NoReturn, Sequence

from rigctl import __version__
from rigctl.cli.commands import COMMANDS
from rigctl.cli.errors import ONE_LINE_WARNINGS, RigctlError, error_lines, loaded, one_line
from rigctl.data.outcome import BAD_INPUT_STATUS, ERROR, EXIT_STATUS, INTERRUPTED
from rigctl.interrupts import interrupts_once

#: Set to show the traceback of an unexpected error instead of its one line.
TRACEBACK_ENV = "RIGCTL_TRACEBACK"


class OneLineParser(argparse.ArgumentParser):
    """An argument error is one line naming the option, the value and what is allowed
    (argparse's own message), and where to read more; exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(BAD_INPUT_STATUS, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The parser of ``rigctl``: every command in full (``commands`` None), or only those
    named in full and the others as their one line of help (their modules not imported)."""
    wanted = None if commands is None else set(commands)
    parser = OneLineParser(
        prog="rigctl",
        description="Run the active thrust hybrid bearing test rig, its simulated twin and the film model.",
        epilog="Every command has its own --help. Configuration keys carry their SI unit in their name.",
    )
    parser.add_argument("--version", action="version", version=f"rigctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_line) in COMMANDS.items():
        if wanted is None or name in wanted:
            import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_line, add_help=False)  # listed in rigctl --help; never parsed
    return parser


def _command_named(argv: Sequence[str]) -> list[str]:
    """The command an argument list runs (its first word that is not an option), if any."""
    for a in argv:
        if not a.startswith("-"):
            return [a] if a in COMMANDS else []
    return []


_show_warning = warnings.showwarning


def _one_line_warning(message: Any, category: type, filename: str, lineno: int, file: Any = None,
                      line: str | None = None) -> None:
    """The loop's real-time warnings as the one line they are written as; others as Python shows them."""
    if issubclass(category, loaded(ONE_LINE_WARNINGS)):
        print(f"warning: {message}", file=file or sys.stderr)
    else:
        _show_warning(message, category, filename, lineno, file, line)


def main(argv: list[str] | None = None) -> int:
    """Run one command; every failure is one line on stderr and an exit status
    (docs/safety.md): 2 bad input, 1 an error, 130 interrupted, and a session's own
    status for how it ended (3 tripped, 4 recording failed)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_named(argv))
    args = parser.parse_args(argv)
    warnings.showwarning = _one_line_warning
    try:
        # The first Ctrl-C (or SIGTERM) stops the command; later ones cannot cut its close
        # short, nor the last lines it prints.
        with interrupts_once(keep_after=True):
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_STATUS[INTERRUPTED]
    except Exception as e:  # noqa: BLE001 (an operator gets one line, not a traceback)
        return _failed(e)


def _failed(e: Exception) -> int:
    """The exit status of an error, with its line(s) on stderr: what its class says for an
    error of rigctl's (:class:`drivers.errors.RigctlError`), bad input for a path that
    cannot be read, else an unexpected error of one line (or its traceback)."""
    if isinstance(e, RigctlError):
        print("\n".join(error_lines(e)), file=sys.stderr)
        return e.exit_status
    if isinstance(e, (FileNotFoundError, IsADirectoryError, PermissionError)):
        print(f"error: {one_line(e)}", file=sys.stderr)
        return BAD_INPUT_STATUS
    if os.environ.get(TRACEBACK_ENV):
        traceback.print_exc()
    else:
        print(f"error: {type(e).__name__}: {one_line(e)} (set {TRACEBACK_ENV}=1 for the traceback)",
              file=sys.stderr)
    return EXIT_STATUS[ERROR]
