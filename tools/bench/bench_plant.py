"""Cost of the simulated rig's plant: per tick at 2 kHz, per RK4 substep, per table
lookup; and the film table's build time.

    .venv/bin/python tools/bench/bench_plant.py            # default table (cached after the first run)
    .venv/bin/python tools/bench/bench_plant.py --rebuild  # time a fresh build of the default table
    .venv/bin/python tools/bench/bench_plant.py --quick    # quick spec on a coarse model grid
    .venv/bin/python tools/bench/bench_plant.py --error 200  # also the table's error vs the full solver
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from drivers.base import Command  # noqa: E402
from drivers.film_cache import load_or_build  # noqa: E402
from model.film_table import FilmTableSpec, film_eval, film_value  # noqa: E402
from model.table_build import reference_force  # noqa: E402
from drivers.backends.sim import SimRig  # noqa: E402
from model import ModelConfig, Problem  # noqa: E402


@njit(cache=True)
def _lookups(c, par, n):  # noqa: ANN001, ANN202
    s = 0.0
    for i in range(n):
        s += film_value(c, par, 1e-4 * (1.0 + 1e-7 * i), 3000.0, 1e-3)
    return s


@njit(cache=True)
def _lookups_slopes(c, par, n):  # noqa: ANN001, ANN202
    s = 0.0
    for i in range(n):
        s += film_eval(c, par, 1e-4 * (1.0 + 1e-7 * i), 3000.0, 1e-3)[1]
    return s


class _Clock:
    t = 0.0

    def now(self) -> float:
        return self.t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="quick table spec on a 21x32 model grid")
    ap.add_argument("--rebuild", action="store_true", help="build the table afresh (not from the cache)")
    ap.add_argument("--ticks", type=int, default=20000, help="ticks to time (2 kHz)")
    ap.add_argument("--error", type=int, default=0, metavar="N", help="measure the table error at N random points")
    args = ap.parse_args()

    mc = ModelConfig(solver=dict(n_r=21, n_theta=32)) if args.quick else ModelConfig()
    spec = FilmTableSpec.quick() if args.quick else FilmTableSpec()
    t0 = time.perf_counter()
    table = load_or_build(mc, spec, use_cache=not args.rebuild, progress=True)
    wall = time.perf_counter() - t0
    src = "built now" if table.built else f"from cache {table.path}"
    print(f"film table {spec.n_h}x{spec.n_p}x{spec.n_v} on a {mc.solver.n_r}x{mc.solver.n_theta} grid: "
          f"build time {table.build_time_s:.1f} s ({src}; this call {wall:.2f} s); "
          f"{table.not_converged} solves not converged")

    rig = SimRig({}, model_config=mc, table=table)
    clock = _Clock()
    rig.open(clock)
    dt = 5e-4
    per_tick, per_read = [], []
    for k in range(1, args.ticks + 1):
        clock.t = k * dt
        a = time.perf_counter_ns()
        rig.advance_to(clock.t)
        b = time.perf_counter_ns()
        per_tick.append(b - a)
    subs = rig.truth().extra["substeps"]
    for k in range(args.ticks + 1, 2 * args.ticks + 1):
        clock.t = k * dt
        a = time.perf_counter_ns()
        rig.read()
        rig.write(Command(1.1, True))
        per_read.append(time.perf_counter_ns() - a)
    med = statistics.median(per_tick) / 1e3
    print(f"plant advance, one 2 kHz tick: median {med:.2f} us ({subs} RK4 substeps of "
          f"{rig.config.integration_step_s * 1e6:.0f} us: {med / subs:.3f} us per substep)")
    print(f"read()+write() of the rig (plant + sensors + channel map + ADC): median "
          f"{statistics.median(per_read) / 1e3:.2f} us per tick")
    n = 2_000_000
    _lookups(table.force_coef, table.force_par, 10)
    _lookups_slopes(table.force_coef, table.force_par, 10)
    a = time.perf_counter()
    _lookups(table.force_coef, table.force_par, n)
    b = time.perf_counter()
    _lookups_slopes(table.force_coef, table.force_par, n)
    c = time.perf_counter()
    print(f"table lookup (inside numba): {(b - a) / n * 1e9:.0f} ns value, {(c - b) / n * 1e9:.0f} ns with slopes")

    if args.error:
        pr = Problem.from_config(mc)
        rng = np.random.default_rng(7)
        errs = []
        for _ in range(args.error):
            h = math.exp(rng.uniform(math.log(spec.h_min_m), math.log(spec.h_max_m)))
            p = rng.uniform(0.0, spec.supply_pressure_max_Pa)
            v = float(np.clip(2.5e-4 * math.sinh(rng.uniform(-1, 1) * math.asinh(0.05 / 2.5e-4)), -0.05, 0.05))
            f_ref, _ = reference_force(pr, h, p, v, mc.operating.speed_rad_s)
            errs.append(abs(table.force(h, p, v) - f_ref) / max(abs(f_ref), 1.0))
        e = np.array(errs)
        print(f"table error vs full solver at {args.error} random points (relative to max(|F|, 1 N)): "
              f"median {np.median(e):.2e}, p90 {np.percentile(e, 90):.2e}, p99 {np.percentile(e, 99):.2e}, "
              f"max {e.max():.2e}")


if __name__ == "__main__":
    main()
