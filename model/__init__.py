"""The thermo-hydrodynamic film model of the active thrust hybrid bearing.

Pure functions, small dataclasses and numba kernels; no time, threads, files or
hardware. Equations (1)-(4) of Babin, Majorov and Savin: the generalized Reynolds
equation with Dowson's functions and temperature-dependent viscosity (1), the
energy equation with viscous dissipation (2), the rotor's axial motion (3) and the
first-order servovalve (4). See ``docs/model.md``.
"""
from model.config import BearingConfig, FluidConfig, ModelConfig, OperatingConfig, SolverConfig
from model.problem import Problem
from model.film import (
    EquilibriumError,
    SolveResult,
    equilibrium,
    solve,
    stiffness_damping,
)

__all__ = [
    "BearingConfig",
    "FluidConfig",
    "ModelConfig",
    "OperatingConfig",
    "SolverConfig",
    "Problem",
    "SolveResult",
    "EquilibriumError",
    "solve",
    "stiffness_damping",
    "equilibrium",
]
