"""What a command's failure means for its exit status, without importing the commands.

Every error rigctl raises on purpose derives from one root,
:class:`drivers.errors.RigctlError`, which carries its exit status and how its message
is shown; so the command line needs no list of the rooms' errors (importing those rooms
to name them would make every command as slow to start as the heaviest).
"""
from __future__ import annotations

import sys

from drivers.errors import BadInputError, RigctlError

__all__ = ["BadInput", "ONE_LINE_WARNINGS", "RigctlError", "error_lines", "loaded"]


class BadInput(BadInputError):
    """A command line that cannot be done as given (a bad word, no such session); exit 2."""


#: Warnings shown as the one line they are written as.
ONE_LINE_WARNINGS = ("rigctl.control.realtime:RealTimeWarning",)


def one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (its class name if it has none)."""
    return " ".join(str(e).split()) or type(e).__name__


def error_lines(e: RigctlError) -> list[str]:
    """The ``error:`` lines that show ``e``: one per problem, or its message on one line."""
    lines = str(e).splitlines() if e.lines_apart else [one_line(e)]
    return [f"error: {e.label}{line}" for line in lines or [type(e).__name__]]


def loaded(names: tuple[str, ...]) -> tuple[type[BaseException], ...]:
    """The classes named ``module:Class`` whose module is loaded."""
    out = []
    for name in names:
        module, _, cls = name.partition(":")
        m = sys.modules.get(module)
        if m is not None:
            out.append(getattr(m, cls))
    return tuple(out)
