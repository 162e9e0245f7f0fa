"""The squeeze batch's kernels compiled by another process while this one solves.

On a fresh install numba compiles every kernel on its first call, and a table's first
node needs two sets of them: the THD solve's (:mod:`model.reynolds`, :mod:`model.energy`)
and the squeeze batch's (:mod:`model.squeeze_nodes`), several seconds of CPU each
(docs/benchmarks.md). Numba compiles in one thread at a time, largely in Python, so a
thread of this process cannot compile one set while another compiles the other. A
second *process* can: :func:`start` launches one that compiles the squeeze kernels into
numba's on-disk cache (``@njit(cache=True)``) while this process compiles the THD
kernels and solves the first nodes at rest; the first squeeze batch here waits for it
and then loads the kernels from the cache instead of compiling them.

The child runs only when the cache has no squeeze kernels yet (a first build); if it
fails or is killed, this process compiles them itself, as before. It writes nothing but
numba's own cache files. It also compiles one THD kernel (``dissipation``), so that the
two processes finish compiling at about the same time (:func:`warm_up`).

This module is the child's half (``python -m model.compile_ahead``); the process is
started and waited for by :class:`drivers.processes.CompileAhead`
(:func:`drivers.film_cache.squeeze_kernels_ahead`), since the film model starts no
process of its own.
"""
from __future__ import annotations

import numpy as np

from model import energy, squeeze_nodes as sn
from model.config import ModelConfig
from model.problem import Problem

#: The squeeze batch's kernels: a first build waits for the child's cache entries of these.
SQUEEZE_KERNELS = (sn._sweeps, sn._operator, sn._forces)


def _warm_sweeps() -> None:
    """Compile the sweeps in both precisions for the argument types
    :func:`model.squeeze_nodes.psor_batch` passes, on a batch of two 2 x 4 grids."""
    nr, nt, m = 2, 4, 2
    for dtype in (np.float32, np.float64):
        c = np.zeros((nr, nt), dtype)
        sn._solve(np.zeros((nr + 2, nt + 2, m), dtype), c, c, c, c, c, c, np.zeros(m, dtype), 1.5, 0.0, 1e-3,
                  np.ones(m), 8, np.empty((m, nr, nt)), np.zeros(m, np.int64), np.zeros(m, np.bool_))


def warm_up() -> None:
    """Compile the squeeze batch's kernels for the argument types a table build passes
    (what the child process runs), and one of the THD solve's.

    The order evens out the two processes' compiling (docs/sim.md): first the THD solve's
    ``dissipation``, which the building process reaches after 2 s of compiling and then
    loads from the cache; then the sweeps alone; then one batch on a tiny grid of the
    same types. The batch also calls two of the THD solve's kernels
    (:func:`model.reynolds.assemble`, :func:`model.reynolds._rhs`), which the building
    process compiles within its first second: after the sweeps (about 1.3 s) they are in
    the cache and load here, instead of compiling in both processes (0.7 s of CPU)."""
    cfg = ModelConfig(solver={"n_r": 11, "n_theta": 16})  # the coarsest grid allowed
    pr = Problem.from_config(cfg)
    grid = np.ones(pr.area.shape)
    energy.dissipation(pr.gap(50e-6), grid, pr.r, 1.0, grid, grid, pr.area, grid)  # r, area read-only as in a build
    _warm_sweeps()
    sv = cfg.solver
    h = 50e-6
    gap = pr.gap(h)
    mu = np.full(gap.shape, cfg.fluid.viscosity_Pa_s)
    p_start = np.full(gap.shape, 1000.0)
    hdot = np.delete(np.array([-1e-3, 0.0, 1e-3]), 1)
    sn.squeeze_nodes(gap, mu, pr.r, pr.dr, pr.dtheta, pr.area, float(cfg.operating.speed_rad_s), False, hdot,
                     2000.0, float(cfg.operating.ambient_pressure_Pa), 0.0, True,
                     float(sv.cavitation_pressure_Pa), float(pr.omega_sor), float(sv.pressure_tolerance),
                     int(sv.max_sweeps), p_start, int(pr.pads), float(pr.chamber_area_m2))


if __name__ == "__main__":
    warm_up()
