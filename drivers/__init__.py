"""Hardware abstraction layer of rigctl: one rig interface, backends by name.

``drivers`` knows nothing of PID control or recording. Every backend speaks raw
signals (volts) through the same channel map, so calibration, estimation and
safety run the same code on hardware and in simulation.
"""
from pathlib import Path as _Path

from drivers.kernel_cache import forget_stale_kernels as _forget
from drivers.kernel_cache import package_dir as _package_dir

# The simulated rig's kernels are compiled with the film model's: forget both when either
# changed. The model's folder is found without importing it (a writer process needs none of it).
_here = _Path(__file__).resolve().parent
_forget(_here, [_here, _package_dir("model")])
