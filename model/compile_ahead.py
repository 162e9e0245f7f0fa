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
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from model import energy, squeeze_nodes as sn
from model.config import ModelConfig
from model.problem import Problem

#: The package root (the folder holding ``model/``), put on the child's import path.
_ROOT = Path(__file__).resolve().parents[1]


def _is_cached(dispatcher: object) -> bool:
    """Whether numba's cache has an index for this dispatcher (any signature); True if
    that cannot be told (then nothing is started: the kernels compile here as usual).
    (The same test for the tick is :func:`drivers.kernel_cache.is_cached`: the film model
    imports nothing of drivers.)"""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)  # type: ignore[attr-defined]
    except AttributeError:  # another numba version's layout, or caching disabled
        return True


def squeeze_kernels_cached() -> bool:
    """True when the squeeze batch's kernels are (or may be) in numba's on-disk cache."""
    return all(_is_cached(k) for k in (sn._sweeps, sn._operator, sn._forces))


def start() -> subprocess.Popen | None:
    """Launch the compiling process if the squeeze kernels are not cached; returns it
    (wait for it before the first squeeze batch) or None."""
    if squeeze_kernels_cached():
        return None
    # -P: not the current folder first on the import path, which may hold another
    # checkout's model/ (whose kernels would go to other cache entries); this one's root.
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH")) if p)
    try:
        return subprocess.Popen([sys.executable, "-P", "-c", "from model.compile_ahead import warm_up; warm_up()"],
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:  # no process can be started: compile here
        return None


def finish(proc: subprocess.Popen | None, timeout_s: float = 120.0) -> None:
    """Wait for the compiling process (at most ``timeout_s``, s; then it is killed and the
    kernels compile here). Safe to call from several threads and more than once."""
    if proc is None:
        return
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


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
