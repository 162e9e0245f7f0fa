"""Build time of the film table, and its error against the full solver.

    .venv/bin/python tools/bench/bench_table.py                  # default table: threads 1 and N, node-by-node baseline
    .venv/bin/python tools/bench/bench_table.py --repeats 3      # interleaved repeats, medians and ratios
    .venv/bin/python tools/bench/bench_table.py --variants       # also the paper study's taper and cavitation tables
    .venv/bin/python tools/bench/bench_table.py --error 200      # also the error at 200 random points
    .venv/bin/python tools/bench/bench_table.py --squeeze --no-baseline --repeats 0  # the squeeze batch alone
    .venv/bin/python tools/bench/bench_table.py --split --no-baseline --repeats 0    # THD vs squeeze CPU, per table
    .venv/bin/python tools/bench/bench_table.py --first 3 --no-baseline --repeats 0  # a first session's build

Builds go through :func:`model.table_build.build_table` (no cache). The baseline is the
node-by-node build this one replaced: one :func:`model.film.solve` per table value,
each frozen-viscosity solve warm-started from the neighbouring squeeze velocity, in one
thread. Wall times and CPU times (all threads) per build, and the machine's load
average (on a shared machine, wall time above CPU time / threads is others' work).
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from model import ModelConfig, Problem  # noqa: E402
from model.film import solve  # noqa: E402
from model.film_table import FilmTable, FilmTableSpec, squeeze_scale_rad_s, table_axes  # noqa: E402
from model.squeeze_nodes import squeeze_nodes  # noqa: E402
from model.table_build import _Builder, build_table, reference_force  # noqa: E402

#: The paper study's variants that need a table of their own (rigctl.studies.paper).
VARIANTS = {
    "taper_0.3": {"bearing": {"taper_fraction": 0.3}},
    "taper_0.7": {"bearing": {"taper_fraction": 0.7}},
    "full_film": {"solver": {"cavitation": "full_film"}},
}


def node_by_node(cfg: ModelConfig, spec: FilmTableSpec) -> np.ndarray:
    """The force values of the former build: every value its own solve, one thread, N."""
    pr = Problem.from_config(cfg)
    speed = cfg.operating.speed_rad_s
    omega_s = squeeze_scale_rad_s(spec, speed)
    h, ps, z = table_axes(spec, omega_s)
    mid = spec.n_v // 2
    force = np.empty((spec.n_h, spec.n_p, spec.n_v))
    prev: list = [None] * spec.n_p
    for i, hi in enumerate(h):
        for j, pj in enumerate(ps):
            base = solve(pr, film_thickness_m=float(hi), supply_pressure_Pa=float(pj), speed_rad_s=speed,
                         thermal=spec.thermal, initial=prev[j])
            prev[j] = base
            force[i, j, mid] = base.total_force_N
            for step in (1, -1):
                last = base
                for k in range(mid + step, -1 if step < 0 else spec.n_v, step):
                    last = solve(pr, film_thickness_m=float(hi), supply_pressure_Pa=float(pj),
                                 squeeze_velocity_m_s=float(hi * omega_s * math.sinh(z[k])), speed_rad_s=speed,
                                 viscosity_Pa_s=base.viscosity_Pa_s, initial=last)
                    force[i, j, k] = last.total_force_N
    return force


def timed(fn, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN201
    """(result, wall s, CPU s of the process)."""
    w, c = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - w, time.process_time() - c


def squeeze_cost(repeats: int) -> None:
    """CPU time of one node's squeeze solves: batched, and one :func:`model.film.solve`
    each (from the same start), at three nodes across the envelope; medians."""
    cfg = ModelConfig()
    pr = Problem.from_config(cfg)
    spec = FilmTableSpec()
    omega_s = squeeze_scale_rad_s(spec, cfg.operating.speed_rad_s)
    _, _, z = table_axes(spec, omega_s)
    for h, p_s in ((10e-6, 3000.0), (100e-6, 5000.0), (400e-6, 50e3)):
        base = solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s)
        hdot = h * omega_s * np.sinh(np.delete(z, spec.n_v // 2))
        args = (pr.gap(h), base.viscosity_Pa_s, pr.r, pr.dr, pr.dtheta, pr.area, cfg.operating.speed_rad_s, False,
                hdot, p_s, 0.0, 0.0, True, 0.0, pr.omega_sor, cfg.solver.pressure_tolerance, cfg.solver.max_sweeps,
                base.pressure_Pa, pr.pads, pr.chamber_area_m2)
        squeeze_nodes(*args)
        batched, single = [], []
        for _ in range(repeats):
            c = time.thread_time()
            squeeze_nodes(*args)
            batched.append(time.thread_time() - c)
            c = time.thread_time()
            for v in hdot:
                solve(pr, film_thickness_m=h, supply_pressure_Pa=p_s, squeeze_velocity_m_s=float(v),
                      viscosity_Pa_s=base.viscosity_Pa_s, initial=base)
            single.append(time.thread_time() - c)
        b, n = statistics.median(batched), statistics.median(single)
        print(f"  squeeze solves of the node h = {h * 1e6:g} um, p_s = {p_s / 1e3:g} kPa ({hdot.size} hdot): "
              f"batched {b * 1e3:.2f} ms CPU, one solve each {n * 1e3:.2f} ms: {n / b:.1f}x")


def cpu_split(name: str, cfg: ModelConfig, spec: FilmTableSpec) -> None:
    """CPU time of the THD solves at rest and of the squeeze batches of one table, built
    node by node in this thread (the build's own steps, timed apart)."""
    bld = _Builder(cfg, spec, cfg.operating.speed_rad_s)
    below: list = [None] * spec.n_p
    rest = squeeze = 0.0
    iterations = 0
    for i in range(spec.n_h):
        for j in range(spec.n_p):
            c = time.thread_time()
            below[j] = bld.rest(i, j, below[j])
            rest += time.thread_time() - c
            iterations += below[j].iterations
            c = time.thread_time()
            bld.squeeze(i, j, below[j])
            squeeze += time.thread_time() - c
    nodes = spec.n_h * spec.n_p
    print(f"  {name:10s} CPU: THD solves at rest {rest:.2f} s ({iterations} THD iterations, "
          f"{rest / nodes * 1e3:.1f} ms per node), squeeze batches {squeeze:.2f} s ({squeeze / nodes * 1e3:.1f} ms per node)")


_FIRST_BUILD = """
import os, resource, sys, time
t0 = time.perf_counter()
from model import ModelConfig
from model.film_table import FilmTableSpec
from model.table_build import build_table, default_workers
from drivers.film_cache import squeeze_kernels_ahead
t1 = time.perf_counter()
workers = int(sys.argv[1]) or None
cfg = ModelConfig()
table = build_table(cfg, FilmTableSpec(), workers=workers, compiling=squeeze_kernels_ahead(cfg))
t2 = time.perf_counter()
ru = resource.getrusage(resource.RUSAGE_SELF)
rc = resource.getrusage(resource.RUSAGE_CHILDREN)  # the process compiling the squeeze kernels, if any
print(t1 - t0, t2 - t1, ru.ru_utime + ru.ru_stime, workers or default_workers(), table.build_time_s,
      rc.ru_utime + rc.ru_stime)
"""


def first_build(repeats: int, workers: int) -> None:
    """A first session's table build: a fresh interpreter with an empty numba cache (the
    kernels compile), then one with the kernels cached; wall and CPU (all threads) of each,
    and the CPU of the process that compiles the squeeze kernels meanwhile
    (:mod:`model.compile_ahead`, started as :mod:`drivers.film_cache` starts it); medians of ``repeats``."""
    import subprocess
    import tempfile

    rows: dict[str, list[tuple[float, ...]]] = {"empty numba cache": [], "kernels cached": []}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as d:
            env = dict(os.environ, NUMBA_CACHE_DIR=d)
            for name in rows:
                out = subprocess.run([sys.executable, "-c", _FIRST_BUILD, str(workers)], env=env, check=True,
                                     capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
                rows[name].append(tuple(float(x) for x in out.stdout.split()))
    print(f"default table in a fresh interpreter, {repeats} repeat(s), medians; load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    for name, v in rows.items():
        imp, build, cpu, used, _, child = (statistics.median(x[i] for x in v) for i in range(6))
        print(f"  {name:18s} import {imp:5.2f} s, build (with any compile) {build:6.2f} s wall "
              f"(runs {', '.join(f'{x[1]:.2f}' for x in v)}), process CPU {cpu:6.2f} s "
              f"+ {child:5.2f} s compiling elsewhere, {used:.0f} thread(s)")


def table_error(table: FilmTable, cfg: ModelConfig, spec: FilmTableSpec, n: int, seed: int = 7) -> np.ndarray:
    """|F_table - F_solver| / max(|F_solver|, 1 N) at n points: h log-uniform, p_s uniform,
    hdot asinh-spread over +-0.05 m/s (the sampling of docs/sim.md and the tests)."""
    pr = Problem.from_config(cfg)
    rng = np.random.default_rng(seed)
    errs = []
    for _ in range(n):
        h = math.exp(rng.uniform(math.log(spec.h_min_m), math.log(spec.h_max_m)))
        p = rng.uniform(0.0, spec.supply_pressure_max_Pa)
        v = float(np.clip(2.5e-4 * math.sinh(rng.uniform(-1, 1) * math.asinh(0.05 / 2.5e-4)), -0.05, 0.05))
        f_ref, _ = reference_force(pr, h, p, v, cfg.operating.speed_rad_s, thermal=spec.thermal)
        errs.append(abs(table.force(h, p, v) - f_ref) / max(abs(f_ref), 1.0))
    return np.array(errs)


def _stats(e: np.ndarray) -> str:
    return (f"median {np.median(e):.2e}, p90 {np.percentile(e, 90):.2e}, p99 {np.percentile(e, 99):.2e}, "
            f"max {e.max():.2e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=1, help="interleaved repeats of each build")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)),
                    help="threads of the parallel build (default: one per CPU, idle or not)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the node-by-node baseline")
    ap.add_argument("--variants", action="store_true", help="also build the paper study's variant tables")
    ap.add_argument("--error", type=int, default=0, metavar="N", help="error vs the full solver at N points")
    ap.add_argument("--squeeze", action="store_true", help="also time one node's squeeze solves (15 repeats)")
    ap.add_argument("--first", type=int, default=0, metavar="N",
                    help="also N first-session builds: empty numba cache, then kernels cached (subprocesses)")
    ap.add_argument("--split", action="store_true",
                    help="also the CPU time of the THD solves and the squeeze batches, per table")
    ap.add_argument("--first-workers", type=int, default=0, metavar="N",
                    help="threads of the --first builds (default: build_table's own choice)")
    args = ap.parse_args()

    if args.first:
        first_build(args.first, args.first_workers)
    if args.squeeze:
        squeeze_cost(15)
    if args.split:
        for name, sets in {"default": {}, **VARIANTS}.items():
            cpu_split(name, ModelConfig(**sets), FilmTableSpec())

    cfg, spec = ModelConfig(), FilmTableSpec()
    if args.repeats > 0:
        coarse = ModelConfig(solver={"n_r": 21, "n_theta": 32})
        build_table(coarse, FilmTableSpec.quick(n_h=4, n_p=4, n_v=5))  # compiles the kernels
        print(f"default table {spec.n_h}x{spec.n_p}x{spec.n_v} on the {cfg.solver.n_r}x{cfg.solver.n_theta} grid; "
              f"{args.repeats} interleaved repeat(s)")
        runs: dict[str, list[tuple[float, float]]] = {}
        table = None
        ref = None
        for _ in range(args.repeats):
            if not args.no_baseline:
                ref, w, c = timed(node_by_node, cfg, spec)
                runs.setdefault("node by node, 1 thread (baseline)", []).append((w, c))
            table, w, c = timed(build_table, cfg, spec, workers=1)
            runs.setdefault("batched, 1 thread", []).append((w, c))
            table, w, c = timed(build_table, cfg, spec, workers=args.workers)
            runs.setdefault(f"batched, {args.workers} threads", []).append((w, c))
        print(f"  load average over the last minutes: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"(on {os.cpu_count()} CPUs; above it, others' work shares them)")
        walls = {}
        for name, v in runs.items():
            walls[name] = statistics.median(x[0] for x in v)
            print(f"  {name:36s} wall median {walls[name]:6.2f} s  (runs {', '.join(f'{x[0]:.2f}' for x in v)}); "
                  f"CPU median {statistics.median(x[1] for x in v):6.2f} s")
        if ref is not None:
            base = walls["node by node, 1 thread (baseline)"]
            for name, w in walls.items():
                if not name.startswith("node by node"):
                    print(f"  speed-up of '{name}' over the baseline: {base / w:.1f}x")
            d = np.abs(table.force_N - ref) / np.maximum(np.abs(ref), 1.0)
            print(f"  batched vs node-by-node table values: max {d.max():.1e}, median {np.median(d):.1e} (relative)")
        if args.error:
            print(f"  error vs the full solver at {args.error} points: {_stats(table_error(table, cfg, spec, args.error))}")

    if args.variants:
        total = 0.0
        for name, sets in VARIANTS.items():
            vcfg = ModelConfig(**sets)
            vt, w, c = timed(build_table, vcfg, spec, workers=args.workers)
            total += w
            line = f"  variant {name:10s} {w:6.2f} s wall, {c:6.2f} s CPU"
            if args.error:
                line += f"; error at {args.error} points: {_stats(table_error(vt, vcfg, spec, args.error))}"
            print(line)
        print(f"  the three variant tables: {total:.1f} s")


if __name__ == "__main__":
    main()
