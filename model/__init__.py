"""The thermo-hydrodynamic film model of the active thrust hybrid bearing.

Pure functions, small dataclasses and numba kernels; no time, threads, files or
hardware. Equations (1)-(4) of Babin, Majorov and Savin: the generalized Reynolds
equation with Dowson's functions and temperature-dependent viscosity (1), the
energy equation with viscous dissipation (2), the rotor's axial motion (3) and the
first-order servovalve (4). See ``docs/model.md``.
"""

import importlib as _importlib
from typing import TYPE_CHECKING as _TYPE_CHECKING, Any as _Any

# Loaded on first use (PEP 562): a process that needs one kernel module (the process
# that compiles the squeeze kernels ahead, model.compile_ahead) then imports numba and
# that module, not scipy and pydantic with the whole model (0.3 s of its start).
_WHERE = {
    "BearingConfig": "model.config",
    "FluidConfig": "model.config",
    "ModelConfig": "model.config",
    "OperatingConfig": "model.config",
    "SolverConfig": "model.config",
    "Problem": "model.problem",
    "SolveResult": "model.film",
    "EquilibriumError": "model.film",
    "FilmSolutionError": "model.film",
    "solve": "model.film",
    "stiffness_damping": "model.film",
    "equilibrium": "model.film",
}

__all__ = list(_WHERE)

if _TYPE_CHECKING:
    from model.config import BearingConfig, FluidConfig, ModelConfig, OperatingConfig, SolverConfig
    from model.film import EquilibriumError, FilmSolutionError, SolveResult, equilibrium, solve, stiffness_damping
    from model.problem import Problem


def __getattr__(name: str) -> _Any:
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'model' has no attribute {name!r}") from None
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(__all__) | {k for k in globals() if not k.startswith("_")})
