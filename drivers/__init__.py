"""Hardware abstraction layer of rigctl: one rig interface, backends by name.

``drivers`` knows nothing of PID control or recording. Every backend speaks raw
signals (volts) through the same channel map, so calibration, estimation and
safety run the same code on hardware and in simulation.
"""
from pathlib import Path as _Path

import model as _model
from drivers.kernel_cache import forget_stale_kernels as _forget

# The simulated rig's kernels are compiled with the film model's: forget both when either changed.
_forget(_Path(__file__).resolve().parent, [_Path(__file__).resolve().parent, _Path(_model.__file__).resolve().parent])
