"""Benchmark of the film model: median solve times, growth with grid size, scipy baseline.

Prints, for the default grid (41 x 64 cells per pad) and grids 2x and 4x finer in
each direction: the isoviscous solve with the Reynolds cavitation condition, the THD
solve, and stiffness + damping (four perturbed solves); then the same isoviscous
solve by a plain scipy.sparse direct solve (an active set of direct solves for the
cavitation condition) at the same grid, as a ratio; then the start-up of a second
process with the numba cache warm.

    python tools/bench/bench_model.py [--repeats N] [--quick]
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from model import ModelConfig, Problem, solve, stiffness_damping
from model.fluid import dowson_uniform
from model.reynolds import _rhs, assemble


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def scipy_solve(pr: Problem, cav: bool = True) -> np.ndarray:
    """Reynolds by scipy.sparse.linalg.spsolve; the Reynolds condition by an active set."""
    cfg = pr.config
    op = cfg.operating
    h = pr.gap(op.film_thickness_m)
    f0, f1, f2 = dowson_uniform(h, np.full(h.shape, cfg.fluid.viscosity_Pa_s))
    gth, cth, gr = assemble(f2, f1 / f0, pr.r, pr.dr, pr.dtheta, op.speed_rad_s, False)
    diag, b = _rhs(gth, cth, gr, pr.area, 0.0, op.supply_pressure_Pa, op.ambient_pressure_Pa, False, 0.0)
    nr, nt = h.shape
    idx = np.arange(nr * nt).reshape(nr, nt)
    rows, cols, vals = [idx.ravel()], [idx.ravel()], [diag.ravel()]
    west = np.roll(idx, 1, axis=1)
    east = np.roll(idx, -1, axis=1)
    rows += [idx.ravel(), idx.ravel()]
    cols += [west.ravel(), east.ravel()]
    vals += [-gth[:, :nt].ravel(), -gth[:, 1:].ravel()]
    rows += [idx[1:].ravel(), idx[:-1].ravel()]
    cols += [idx[:-1].ravel(), idx[1:].ravel()]
    vals += [-gr[1:nr].ravel(), -gr[1:nr].ravel()]
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nr * nt, nr * nt))
    rhs = b.ravel()
    p_cav = cfg.solver.cavitation_pressure_Pa
    active = np.zeros(nr * nt, bool)
    for _ in range(100):
        free = ~active
        p = np.full(nr * nt, p_cav)
        af = a[free][:, free]
        p[free] = spla.spsolve(af.tocsc(), rhs[free] - a[free][:, active] @ p[active])
        if not cav:
            break
        resid = a @ p - rhs
        new_active = (active & (resid >= 0)) | (~active & (p < p_cav))
        if np.array_equal(new_active, active):
            break
        active = new_active
    return p.reshape(nr, nt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--quick", action="store_true", help="default grid only, 5 repeats")
    args = ap.parse_args()
    reps = 5 if args.quick else args.repeats
    scales = (1,) if args.quick else (1, 2, 4)
    print(f"median of {reps} runs, seconds (ms shown); grid = cells per pad (radial x circumferential)")
    print(f"{'grid':>10s} {'isoviscous':>12s} {'THD':>10s} {'K and B':>10s} {'sweeps':>7s} {'scipy':>10s} {'ratio':>7s} {'load diff':>10s}")
    for s in scales:
        cfg = ModelConfig(solver=dict(n_r=41 * s, n_theta=64 * s))
        pr = Problem.from_config(cfg)
        t_iso = median_time(lambda: solve(pr, thermal=False), reps)
        t_thd = median_time(lambda: solve(pr, thermal=True), max(3, reps // 3))
        base = solve(pr, thermal=True)
        t_kb = median_time(lambda: stiffness_damping(pr, base), max(3, reps // 3))
        iso = solve(pr, thermal=False)
        sreps = max(3, reps // 4) if s < 4 else 3
        t_sc = median_time(lambda: scipy_solve(pr), sreps)
        p_sc = scipy_solve(pr)
        w_sc = pr.pads * float(np.sum(p_sc * pr.area))
        diff = abs(w_sc - iso.load_N) / abs(w_sc)
        print(
            f"{41 * s:>4d} x {64 * s:<4d} {t_iso * 1e3:>10.2f}ms {t_thd * 1e3:>8.1f}ms {t_kb * 1e3:>8.1f}ms "
            f"{iso.sweeps:>7d} {t_sc * 1e3:>8.1f}ms {t_sc / t_iso:>6.1f}x {diff:>10.1e}"
        )
    code = (
        "import time; t0 = time.perf_counter();"
        "from model import ModelConfig, Problem, solve, stiffness_damping;"
        "pr = Problem.from_config(ModelConfig()); r = solve(pr); stiffness_damping(pr, r);"
        "print(time.perf_counter() - t0)"
    )
    t0 = time.perf_counter()
    inner = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    total = time.perf_counter() - t0
    print(f"second process, numba cache warm: imports + THD solve + K and B in {inner:.2f} s ({total:.2f} s with interpreter start)")


if __name__ == "__main__":
    main()
