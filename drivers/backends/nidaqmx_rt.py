"""The two NI-DAQmx calls of hardware-timed single point that nidaqmx 1.x does not wrap.

``DAQmxWaitForNextSampleClock(task, timeout, *isLate)`` (return at the task's next sample
clock edge; ``isLate`` when an edge passed before the call) and
``DAQmxSetRealTimeConvLateErrorsToWarnings(task, bool32)`` (a missed sample is then reported
by the wait's ``isLate`` rather than raised by the read) are in the NI-DAQmx C library and in
its gRPC interface (``WaitForNextSampleClock``, real-time attribute 0x22EE), but nidaqmx 1.7's
``Task`` and its library interpreter have neither. Each call here goes through the task's
interpreter when it has the method (a later nidaqmx, or an emulated driver layer in the
tests), else through ``nidaqmx._lib.lib_importer`` to the C library, the way the library
interpreter calls every other function, with the interpreter's own error check.
"""
from __future__ import annotations

import ctypes
from typing import Any

from nidaqmx._lib import c_bool32, lib_importer

#: DAQmx_RealTime_ConvLateErrorsToWarnings.
CONV_LATE_ERRORS_TO_WARNINGS = 0x22EE


def _c_function(name: str, argtypes: list[Any]) -> Any:
    c_func = getattr(lib_importer.windll, name)
    if c_func.argtypes is None:
        with c_func.arg_lock:
            if c_func.argtypes is None:
                c_func.argtypes = argtypes
    return c_func


def wait_for_next_sample_clock(task: Any, timeout_s: float) -> bool:
    """Wait for ``task``'s next sample clock edge; True when it came late (a sample missed).

    Raises the interpreter's DaqError (a timeout: error -200284 or -209800 family) on failure.
    """
    interpreter, handle = task._interpreter, task._handle
    own = getattr(interpreter, "wait_for_next_sample_clock", None)
    if own is not None:
        return bool(own(handle, timeout_s))
    c_func = _c_function("DAQmxWaitForNextSampleClock",
                         [lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(c_bool32)])
    is_late = c_bool32()
    code = c_func(handle, timeout_s, ctypes.byref(is_late))
    if code < 0:  # a positive code is the warning of a late sample, which is_late says
        interpreter.check_for_error(code)
    return bool(is_late.value)


def report_late_samples_as_warnings(task: Any) -> None:
    """A missed sample of ``task`` is the wait's ``isLate``, not an error of its read."""
    interpreter, handle = task._interpreter, task._handle
    own = getattr(interpreter, "set_real_time_attribute_bool", None)
    if own is not None:
        own(handle, CONV_LATE_ERRORS_TO_WARNINGS, True)
        return
    c_func = _c_function("DAQmxSetRealTimeConvLateErrorsToWarnings", [lib_importer.task_handle, c_bool32])
    interpreter.check_for_error(c_func(handle, c_bool32(True)))
