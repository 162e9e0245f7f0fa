"""Spinning to a deadline without the GIL.

The real clock's last stretch before a deadline is a busy wait (``loop.spin_s``): sleeping
would oversleep by the OS's wake-up latency. A busy wait in Python holds the GIL, and at
loop rates where the spin fills the whole period (5 kHz with the default 0.4 ms) the loop
thread then holds it all the time: every other thread (the recorder's writer, the live
view, the console) gets it back only at the interpreter's forced switches, one each 5 ms,
and the writer, which takes and gives back the GIL at every call into numpy, pyarrow or
the OS, falls seconds behind (docs/benchmarks.md, "Real clock").

:func:`spin_until` spins in compiled code with the GIL released, reading the same clock
as :func:`time.perf_counter_ns` (``CLOCK_MONOTONIC`` on Linux) through libc's
``clock_gettime``. Where that is not available (another OS, no libc), :data:`AVAILABLE`
is False and the clock spins in Python as before.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time

import numpy as np
from numba import njit

__all__ = ["AVAILABLE", "prepare", "spin_buffer", "spin_until"]

_CLOCK_MONOTONIC = 1


def _clock_gettime():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        f = libc.clock_gettime
    except (OSError, AttributeError):
        return None
    f.argtypes = [ctypes.c_int, ctypes.c_void_p]
    f.restype = ctypes.c_int
    # The compiled spin must read the clock the loop's deadlines are on.
    ts = (ctypes.c_int64 * 2)()
    if f(_CLOCK_MONOTONIC, ts) != 0 or abs(ts[0] * 1_000_000_000 + ts[1] - time.perf_counter_ns()) > 10_000_000:
        return None
    return f


_gettime = _clock_gettime()
AVAILABLE = _gettime is not None

if AVAILABLE:
    # Not cached: the compiled code holds the address of libc's clock_gettime, which is
    # this process's own.
    @njit(nogil=True, cache=False)
    def _spin(deadline_ns: int, ts: np.ndarray) -> int:
        while True:
            _gettime(_CLOCK_MONOTONIC, ts.ctypes)
            now = ts[0] * 1_000_000_000 + ts[1]
            if now >= deadline_ns:
                return now


def prepare() -> bool:
    """Compile the spin (a fraction of a second, once per process) and say whether it can
    spin without the GIL here; where numba cannot compile the call into libc, the spin
    falls back to Python."""
    global AVAILABLE
    if AVAILABLE:
        try:
            _spin(0, spin_buffer())
        except Exception:  # noqa: BLE001  (a numba or libc that will not do: the Python spin)
            AVAILABLE = False
    return AVAILABLE


def spin_buffer() -> np.ndarray:
    """The ``struct timespec`` a spinning thread reads the clock into (one per thread)."""
    return np.zeros(2, dtype=np.int64)


def spin_until(deadline_ns: int, buffer: np.ndarray | None = None) -> int:
    """Busy-wait until ``time.perf_counter_ns() >= deadline_ns`` (ns), the GIL released;
    return that time, ns. ``buffer``: a :func:`spin_buffer` of the calling thread's own
    (threads spinning at once must not share one), else a new one."""
    if AVAILABLE:
        return int(_spin(deadline_ns, spin_buffer() if buffer is None else buffer))
    now = time.perf_counter_ns()
    while now < deadline_ns:
        now = time.perf_counter_ns()
    return now
