"""The one root of rigctl's errors, and the errors of the hardware abstraction layer.

Every error rigctl raises on purpose, in any layer, subclasses :class:`RigctlError`, which
carries what the command line makes of it: its exit status (2 bad input, 1 an error) and
how its message is shown. It lives here, at the bottom of the layers the application
and the tick import, so that every room can derive from it. (The film model, a library
of its own, raises plain ``ValueError`` subclasses; the application translates them.)

Every error the driver layer raises on purpose subclasses :class:`DriverError`,
so the application can catch "the rig misbehaved" in one place and still tell
the cases apart.
"""
from __future__ import annotations


class RigctlError(Exception):
    """Root of every error rigctl raises on purpose.

    Class attributes, what ``rigctl`` does with it: ``exit_status`` (1: an error; 2: bad
    input), ``label`` (put before the message: ``"rig: "`` for the rig's failures) and
    ``lines_apart`` (True: each line of the message is a problem of its own, shown as
    its own ``error:`` line; False: the message is shown as one line).
    """

    exit_status = 1
    label = ""
    lines_apart = False


class BadInputError(RigctlError, ValueError):
    """Input that cannot be used as given (a configuration key, an argument, a file); exit
    status 2. The message may hold one line per problem, each naming its key."""

    exit_status = 2
    lines_apart = True


class DriverError(RigctlError):
    """Base class of every error raised by :mod:`drivers`: the rig failed (exit status 1)."""

    label = "rig: "


class UnknownBackendError(DriverError, LookupError):
    """No backend is registered under the requested name (bad input: exit status 2)."""

    exit_status, label, lines_apart = 2, "", True

    def __init__(self, name: str, known: list[str]) -> None:
        self.backend = name
        self.known = list(known)
        super().__init__(
            f"unknown rig backend {name!r}; known backends: {', '.join(self.known) or '(none)'}"
        )


class BackendUnavailableError(DriverError, ImportError):
    """A backend is registered but its module or library failed to import (exit status 2)."""

    exit_status, label, lines_apart = 2, "", True

    def __init__(self, name: str, missing_module: str | None, hint: str, cause: str = "") -> None:
        self.backend = name
        self.missing_module = missing_module
        self.hint = hint
        what = f"module {missing_module!r} could not be imported" if missing_module else cause
        msg = f"rig backend {name!r} is unavailable: {what}"
        if cause and missing_module:
            msg += f" ({cause})"
        msg += f"; {hint}"
        super().__init__(msg)


class CalibrationError(DriverError, ValueError):
    """A calibration cannot be applied or inverted (e.g. out of its range): bad input, exit status 2."""

    exit_status, label, lines_apart = 2, "", True


class DeviceError(DriverError):
    """The device reported an error or could not be reached."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """The device did not answer within the configured timeout."""


class ProtocolError(DeviceError):
    """The device answered something the protocol does not allow (garbled reply)."""
