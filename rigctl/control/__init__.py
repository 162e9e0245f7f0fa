"""The tick: the fixed-rate loop, its clocks, the gap estimator, the interlocks, the
control laws (the paper's PID, the observer law), the output limiter and the frame
schema every tick records.

The tick's arithmetic is compiled (numba kernels over the arrays of
:mod:`rigctl.control.layout`); the loop composes it in Python on the real clock and in a
compiled batch on the virtual clock. The room imports only :mod:`drivers.base` and
:mod:`drivers.errors` (the rig interface), :mod:`drivers.processes` (the process that
compiles the tick ahead) and its own modules, so the same arithmetic runs on hardware, in
simulation, in replay and in studies (an allow-list contract in ``pyproject.toml``).
"""
