"""What a command's failure means for its exit status, without importing the commands.

The application's errors live in the rooms that raise them (the configuration, the
recorder, the replay, the drivers); importing those rooms to name their errors would
make every command as slow to start as the heaviest. So the errors are named here by
import path, and an error is of a kind only when its module is loaded: a command that
never imported the recorder cannot have raised its error.
"""
from __future__ import annotations

import sys


class BadInput(ValueError):
    """A command line that cannot be done as given (a bad word, no such session); exit 2."""


#: Bad input whose message may hold one line per problem, each naming its key.
CONFIG_ERRORS = ("rigctl.config:ConfigError", "rigctl.data.export:ExportError", "rigctl.view.sinks:LiveViewError",
                 "rigctl.playback:ReplayError", "drivers.errors:CalibrationError",
                 "drivers.errors:UnknownBackendError", "drivers.errors:BackendUnavailableError",
                 "rigctl.operator.client:TokenError")
#: Bad input of one line: a run folder that is not one, a file that cannot be read.
PATH_ERRORS = ("rigctl.data.writer:RunFolderError", "rigctl.data.runs:NotARunError")
#: The rig failed (exit 1, "error: rig: ...").
RIG_ERRORS = ("drivers.errors:DriverError",)
#: Errors of one line, exit 1 (loop.realtime = "required" on a machine that does not permit it).
ONE_LINE_ERRORS = ("rigctl.control.realtime:RealTimeError",)
#: Warnings shown as the one line they are written as.
ONE_LINE_WARNINGS = ("rigctl.control.realtime:RealTimeWarning",)


def loaded(names: tuple[str, ...]) -> tuple[type[BaseException], ...]:
    """The classes named ``module:Class`` whose module is loaded."""
    out = []
    for name in names:
        module, _, cls = name.partition(":")
        m = sys.modules.get(module)
        if m is not None:
            out.append(getattr(m, cls))
    return tuple(out)
