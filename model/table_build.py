"""Building the film table from the full solver.

At each table node (h, p_s): one THD solve at rest (warm-started from the previous h
at the same p_s), then the frozen-viscosity solves at every squeeze-velocity node,
all at once from the one assembled operator (:func:`model.squeeze_nodes.squeeze_nodes`;
node by node for the JFO cavitation model). Why: in a node-by-node build of a
29 x 13 x 33 table on the 41 x 64 grid, projected SOR took 80 % of the time and the
12,064 frozen solves about 140 sweeps each (a warm start from the neighbouring node
saves few at a tolerance of 1e-8; the SOR factor is near its optimum), the THD solves
15 %. Batching them cuts their cost about threefold (docs/sim.md).

Threads: the p_s columns are independent chains in h, so a pool of threads solves the
nodes, each submitted when the one below it in h is done (the kernels release the GIL).
Every node's inputs are fixed by its position, so the table does not depend on the
number of threads or their timing (tested bit for bit). Threads pay only on idle CPUs:
the kernel's autogroup scheduler shares a busy machine between sessions, not threads,
and threads that take turns at the GIL there wait for the scheduler at each turn; so by
default a build uses as many threads as CPUs are idle (:func:`default_workers`).

A first build (numba's cache empty) can have the squeeze kernels compiled by a second
process (:mod:`model.compile_ahead`, which the caller starts: ``compiling``; the film
model starts no process of its own) while this one compiles the THD kernels and solves
the nodes at rest; their squeeze batches are held until it has finished.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Protocol

import numpy as np

from model.config import ModelConfig
from model.film import SolveResult, solve
from model.film_table import FilmTable, FilmTableSpec, ProgressCallback, squeeze_scale_rad_s, table_axes, table_key
from model.problem import Problem
from model.squeeze_nodes import squeeze_nodes


def reference_force(problem: Problem, h_m: float, supply_pressure_Pa: float, squeeze_velocity_m_s: float,
                    speed_rad_s: float, thermal: bool = True) -> tuple[float, float]:
    """What the table stands for, from the full solver: (force N, power loss W).

    A THD (or isoviscous) solve at hdot = 0, then a frozen-viscosity solve at hdot.
    """
    base = solve(problem, film_thickness_m=h_m, supply_pressure_Pa=supply_pressure_Pa,
                 squeeze_velocity_m_s=0.0, speed_rad_s=speed_rad_s, thermal=thermal)
    if squeeze_velocity_m_s == 0.0:
        return base.total_force_N, base.power_loss_W
    r = solve(problem, film_thickness_m=h_m, supply_pressure_Pa=supply_pressure_Pa,
              squeeze_velocity_m_s=squeeze_velocity_m_s, speed_rad_s=speed_rad_s,
              viscosity_Pa_s=base.viscosity_Pa_s, initial=base)
    return r.total_force_N, r.power_loss_W


def runnable_elsewhere() -> int | None:
    """Threads runnable on the machine right now, other than the caller (Linux:
    ``/proc/loadavg``'s count of runnable scheduling entities); None where not known."""
    try:
        with open("/proc/loadavg") as f:
            return max(0, int(f.read().split()[3].split("/")[0]) - 1)
    except (OSError, IndexError, ValueError):
        return None


def default_workers() -> int:
    """Threads for a build: the CPUs this process may run on that are idle (a busy CPU
    is taken by what else runs; one thread at least).

    Busy is the 1-minute load average, or what is runnable right now if that is less:
    the average lags a minute behind, so just after a heavy command (an install, say) it
    still counts CPUs that are idle now."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    try:
        busy = os.getloadavg()[0]
    except OSError:  # no load average on this platform
        busy = 0.0
    now = runnable_elsewhere()
    if now is not None:
        busy = min(busy, float(now))
    return max(1, min(cpus, int(cpus - busy + 1.0)))


def _squeeze_jfo(problem: Problem, base: SolveResult, h: float, p_s: float, hdot: np.ndarray,
                 speed: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Frozen-viscosity JFO solves marching out from hdot = 0 (warm-started from the
    neighbouring node); ``hdot`` ordered as the table's nodes without the middle one."""
    m = hdot.size
    force, power = np.empty(m), np.empty(m)
    bad = 0
    half = m // 2
    for ks in (range(half, m), range(half - 1, -1, -1)):
        last = base
        for k in ks:
            r = solve(problem, film_thickness_m=h, supply_pressure_Pa=p_s, squeeze_velocity_m_s=float(hdot[k]),
                      speed_rad_s=speed, viscosity_Pa_s=base.viscosity_Pa_s, initial=last)
            last = r
            bad += not r.converged
            force[k], power[k] = r.total_force_N, r.power_loss_W
    return force, power, bad


class _Builder:
    """The solves of one table; :meth:`node` fills one (h, p_s) column of hdot values."""

    def __init__(self, model_config: ModelConfig, spec: FilmTableSpec, speed: float,
                 compiling: "Compiling | None" = None) -> None:
        self.cfg, self.spec, self.speed = model_config, spec, speed
        self.compiling = compiling  # the process compiling the squeeze kernels, if any
        self.problem = Problem.from_config(model_config)
        self.omega_s = squeeze_scale_rad_s(spec, speed)
        self.h, self.ps, self.z = table_axes(spec, self.omega_s)
        shape = (spec.n_h, spec.n_p, spec.n_v)
        self.force, self.power = np.empty(shape), np.empty(shape)
        self.tmax = np.empty(shape[:2])

    def rest(self, i: int, j: int, below: SolveResult | None) -> SolveResult:
        """The THD solve of node (i, j) at rest, from the solution ``below`` it in h."""
        base = solve(self.problem, film_thickness_m=float(self.h[i]), supply_pressure_Pa=float(self.ps[j]),
                     squeeze_velocity_m_s=0.0, speed_rad_s=self.speed, thermal=self.spec.thermal, initial=below)
        mid = self.spec.n_v // 2
        self.force[i, j, mid] = base.total_force_N
        self.power[i, j, mid] = base.power_loss_W
        self.tmax[i, j] = base.max_temperature_C
        return base

    def squeeze(self, i: int, j: int, base: SolveResult) -> int:
        """The frozen-viscosity solves of node (i, j) at every other hdot node; returns
        the count of unconverged solves (the THD solve's included)."""
        pr, sv, b, op = self.problem, self.cfg.solver, self.cfg.bearing, self.cfg.operating
        h, p_s, mid = float(self.h[i]), float(self.ps[j]), self.spec.n_v // 2
        hdot = h * self.omega_s * np.sinh(np.delete(self.z, mid))
        if sv.cavitation == "jfo":
            f, w, bad = _squeeze_jfo(pr, base, h, p_s, hdot, self.speed)
        else:
            if self.compiling is not None:
                self.compiling.finish()  # then the kernels load from numba's cache
            p_a = op.ambient_pressure_Pa
            p_g = p_s if b.groove_pressure == "supply" else p_a
            f, w, _, ok = squeeze_nodes(
                pr.gap(h), base.viscosity_Pa_s, pr.r, pr.dr, pr.dtheta, pr.area, self.speed,
                b.pad_boundary == "groove", hdot, p_s, p_a, p_g, sv.cavitation == "reynolds",
                sv.cavitation_pressure_Pa, pr.omega_sor, self.spec.squeeze_pressure_tolerance, sv.max_sweeps,
                base.pressure_Pa, pr.pads, pr.chamber_area_m2)
            bad = int(np.count_nonzero(~ok))
        others = np.arange(self.spec.n_v) != mid
        self.force[i, j, others] = f
        self.power[i, j, others] = w
        return bad + (not base.converged)

    def hydrostatic_line(self) -> tuple[float, float]:
        """F_hs(p) = a0 + a1 p, N and N/Pa: the force of a very thick film at rest."""
        h_inf = 100.0 * self.spec.h_max_m
        p_max = self.spec.supply_pressure_max_Pa
        f0 = solve(self.problem, film_thickness_m=h_inf, supply_pressure_Pa=0.0, speed_rad_s=0.0,
                   thermal=False).total_force_N
        f1 = solve(self.problem, film_thickness_m=h_inf, supply_pressure_Pa=p_max, speed_rad_s=0.0,
                   thermal=False).total_force_N
        return f0, (f1 - f0) / p_max


class Compiling(Protocol):
    """Kernels being compiled in another process (:class:`drivers.processes.CompileAhead`)."""

    def ready(self) -> bool:
        """True when nothing is compiling any more."""

    def finish(self) -> None:
        """Wait until the kernels are compiled (or give up on the process)."""


def build_table(model_config: ModelConfig, spec: FilmTableSpec, speed_rad_s: float | None = None,
                progress: ProgressCallback | None = None, workers: int | None = None,
                compiling: Compiling | None = None) -> FilmTable:
    """Build the table from the full solver.

    Args:
        model_config: the film model (bearing, fluid, solver).
        spec: the table's axes.
        speed_rad_s: shaft speed, rad/s (default ``model_config.operating.speed_rad_s``).
        progress: a callback ``(done, total)`` after each (h, p_s) node (called on this
            thread), or None.
        workers: solver threads (default :func:`default_workers`); the table does not
            depend on it.
        compiling: the squeeze kernels compiling in another process
            (:func:`drivers.film_cache.squeeze_kernels_ahead`), or None: they compile here.
    """
    t0 = time.perf_counter()
    # A first build: the squeeze kernels may compile in another process while this one
    # compiles the THD kernels and solves the first nodes at rest (model.compile_ahead).
    speed = model_config.operating.speed_rad_s if speed_rad_s is None else float(speed_rad_s)
    bld = _Builder(model_config, spec, speed, compiling)
    total = spec.n_h * spec.n_p
    bad = done = 0

    def node(i: int, j: int, below: SolveResult | None, squeeze: bool) -> tuple[SolveResult, int | None]:
        base = bld.rest(i, j, below)
        return base, (bld.squeeze(i, j, base) if squeeze else None)

    def ready() -> bool:  # the squeeze kernels are compiled (or compile here)
        return compiling is None or compiling.ready()

    pool = ThreadPoolExecutor(max_workers=max(1, min(workers or default_workers(), spec.n_p)),
                              thread_name_prefix="film-table")
    try:
        # A node is its THD solve at rest and then its squeeze batch, in one task. While
        # the squeeze kernels are still compiling elsewhere, the THD solves go on up each
        # column and the batches wait in ``held`` (a task waiting for them would hold a thread).
        held: list[tuple[int, int, SolveResult]] = []
        pending: dict[Future, tuple[int, int]] = {
            pool.submit(node, 0, j, None, ready()): (0, j) for j in range(spec.n_p)}
        while pending or held:
            if held and (ready() or not pending):
                if compiling is not None:
                    compiling.finish()
                for i, j, base in held:
                    pending[pool.submit(lambda i, j, b: (b, bld.squeeze(i, j, b)), i, j, base)] = (-1 - i, j)
                held.clear()
            finished, _ = wait(pending, timeout=None if ready() else 0.05, return_when=FIRST_COMPLETED)
            for fut in finished:
                i, j = pending.pop(fut)
                base, n_bad = fut.result()
                if i < 0:  # a held batch, done
                    i = -1 - i
                elif i + 1 < spec.n_h:  # the next node of this p_s column starts from this one
                    pending[pool.submit(node, i + 1, j, base, ready())] = (i + 1, j)
                if n_bad is None:
                    held.append((i, j, base))
                    continue
                bad += n_bad
                done += 1
                if progress is not None:
                    progress(done, total)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if compiling is not None:
            compiling.finish()
    return FilmTable(
        spec=spec, key=table_key(model_config, spec, speed), speed_rad_s=speed, h_m=bld.h,
        supply_pressure_Pa=bld.ps, z=bld.z, force_N=bld.force, power_loss_W=bld.power,
        max_temperature_C=bld.tmax, hydrostatic_N=bld.hydrostatic_line(), omega_s=bld.omega_s,
        built=True, build_time_s=time.perf_counter() - t0, not_converged=bad,
    )
