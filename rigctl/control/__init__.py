"""The tick: the fixed-rate loop, its clocks, the gap estimator, the safety interlocks,
the control law (PID), the output limiter and the frame schema every tick records.

It imports only :mod:`drivers.base` (the rig interface) and its own modules, so the
same arithmetic runs on hardware, in simulation, in replay and in compiled batches.
"""
