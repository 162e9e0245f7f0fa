"""Errors of the hardware abstraction layer.

Every error the driver layer raises on purpose subclasses :class:`DriverError`,
so the application can catch "the rig misbehaved" in one place and still tell
the cases apart.
"""
from __future__ import annotations


class DriverError(Exception):
    """Base class of every error raised by :mod:`drivers`."""


class UnknownBackendError(DriverError, LookupError):
    """No backend is registered under the requested name."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.backend = name
        self.known = list(known)
        super().__init__(
            f"unknown rig backend {name!r}; known backends: {', '.join(self.known) or '(none)'}"
        )


class BackendUnavailableError(DriverError, ImportError):
    """A backend is registered but its module or library failed to import."""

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
    """A calibration cannot be applied or inverted (e.g. out of its range)."""


class DeviceError(DriverError):
    """The device reported an error or could not be reached."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """The device did not answer within the configured timeout."""


class ProtocolError(DeviceError):
    """The device answered something the protocol does not allow (garbled reply)."""
