"""The tick: the fixed-rate loop, its clocks, the gap estimator, the interlocks, the
control laws (the paper's PID, the observer law), the output limiter and the frame
schema every tick records.

The tick's arithmetic is compiled (numba kernels over the arrays of
:mod:`rigctl.control.layout`); the loop composes it in Python on the real clock and in a
compiled batch on the virtual clock. The room imports only :mod:`drivers.base` and
:mod:`drivers.errors` (the rig interface) and its own modules, so the same arithmetic
runs on hardware, in simulation, in replay and in studies.
"""
from rigctl.control import _kernel_cache

# numba's on-disk cache keys a kernel by its own source file, not by the constants it
# takes from other modules: when the layout or the frame changes, forget the kernels.
_kernel_cache.forget_stale_kernels()
