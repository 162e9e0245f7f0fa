"""``rigctl model ...``: solve the film model from the command line."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, Callable

from rigctl.cli.commands import HELP
from model import EquilibriumError, FilmSolutionError, ModelConfig, Problem, SolveResult, equilibrium, solve, stiffness_damping
from rigctl.cli.table import format_table
from rigctl.config.loading import ConfigError, load_model_config
from rigctl.studies.plots import film_maps

_ROWS = (
    ("film_thickness_m", "land film thickness h0", 1e6, "um"),
    ("supply_pressure_Pa", "supply pressure (gauge)", 1e-3, "kPa"),
    ("load_N", "load capacity, pads (paper's R_Y)", 1, "N"),
    ("chamber_force_N", "central chamber force pi R_in^2 p_s", 1, "N"),
    ("total_force_N", "total axial force", 1, "N"),
    ("flow_in_m3_s", "flow in from the chamber", 6e4, "l/min"),
    ("flow_out_m3_s", "flow out at R_out (and grooves)", 6e4, "l/min"),
    ("friction_torque_Nm", "friction torque M_FR", 1, "N m"),
    ("power_loss_W", "friction power loss N = M omega", 1, "W"),
    ("stiffness_N_per_m", "axial stiffness K = -dW/dh", 1e-6, "N/um"),
    ("damping_Ns_per_m", "axial damping B = -dW/d(dh/dt)", 1e-3, "kN s/m"),
    ("max_pressure_Pa", "max pressure", 1e-3, "kPa"),
    ("max_temperature_C", "max temperature", 1, "deg C"),
    ("film_parameter", "film parameter h_min/roughness", 1, ""),
    ("iterations", "THD iterations", 1, ""),
    ("converged", "converged", None, ""),
    ("solve_time_s", "solve time (after compilation)", 1e3, "ms"),
)


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="configuration TOML (default: config/paper.toml)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a configuration key by its dotted name, e.g. --set operating.film_thickness_m=40e-6 "
        "(repeatable; values are TOML: 1e-5, true, \"reynolds\")",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def register(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser(
        "model",
        help=HELP["model"],
        description="Solve the film model of the thrust hybrid bearing (equations (1)-(2) of the paper): "
        "pressure and temperature fields, load, flow, friction, stiffness and damping.",
    )
    msub = m.add_subparsers(dest="model_command", metavar="{solve,equilibrium,map}", required=True)
    s = msub.add_parser(
        "solve",
        help="solve at the configured operating point",
        description="Solve the film at [operating] of the configuration. Without --config it solves the "
        "paper's case, config/paper.toml.",
        epilog="example: rigctl model solve --set operating.film_thickness_m=40e-6 --json",
    )
    add_common(s)
    s.add_argument("--plot", metavar="DIR", help="write pressure.png and temperature.png maps (like the paper's Fig. 4)")
    s.set_defaults(func=_film_errors(cmd_solve))
    e = msub.add_parser(
        "equilibrium",
        help="find the film thickness that carries a load",
        description="Find the land film thickness h0 at which the total axial force (pads + central chamber) "
        "equals the load at the configured supply pressure. Fails with a clear message where none exists "
        "(the hydrostatic force alone exceeds the load, or the load is beyond the film).",
        epilog="example: rigctl model equilibrium --load-N 54 --set operating.supply_pressure_Pa=5e3",
    )
    add_common(e)
    e.add_argument("--load-N", type=float, required=True, help="axial load to carry, N (e.g. the rotor weight m g)")
    e.set_defaults(func=_film_errors(cmd_equilibrium))
    mp = msub.add_parser(
        "map",
        help="table of load and power loss over film thickness x supply pressure",
        description="Solve over a grid of land film thickness and supply pressure and print load capacity "
        "(total axial force) and friction power loss.",
    )
    add_common(mp)
    mp.add_argument("--h-um", type=float, nargs="+", default=[20, 30, 50, 80, 120, 200], help="film thicknesses, um")
    mp.add_argument("--ps-kPa", type=float, nargs="+", default=[0, 2, 5, 10, 20], help="supply pressures (gauge), kPa")
    mp.set_defaults(func=_film_errors(cmd_map))


def _film_errors(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """The command, with a film that has no solution for its fluid reported as bad input."""
    def run(args: argparse.Namespace) -> int:
        try:
            return command(args)
        except FilmSolutionError as e:
            raise ConfigError(str(e)) from None
    return run


def _config(args: argparse.Namespace) -> ModelConfig:
    return load_model_config(args.config, args.overrides)


def warm_up(cfg: ModelConfig) -> None:
    """Compile (or load from the numba cache) every kernel on a tiny grid, so timings are of the solve alone."""
    tiny = cfg.model_copy(deep=True)
    tiny.solver = tiny.solver.model_copy(update=dict(n_r=11, n_theta=16, max_iterations=2))
    tiny.bearing = tiny.bearing.model_copy(update=dict(taper_fraction=0.5, profile="tapered_land"))
    pr = Problem.from_config(tiny)
    res = solve(pr, thermal=True)
    stiffness_damping(pr, res)


def _report(res: SolveResult, as_json: bool, extra: dict[str, Any] | None = None) -> None:
    data = res.summary()
    data.update(extra or {})
    if as_json:
        print(json.dumps(data, indent=2, allow_nan=True))
        return
    for key, label, scale, unit in _ROWS:
        v = data.get(key)
        if v is None:
            continue
        if scale is None or isinstance(v, bool):
            text = str(v)
        elif isinstance(v, float) and math.isinf(v):
            text = "inf"
        else:
            text = f"{v * scale:.6g}"
        print(f"  {label:<40s} {text:>14s} {unit}")
    if not res.converged:
        print("warning: the solve did not converge (raise solver.max_iterations or loosen solver.tolerance)", file=sys.stderr)
    if res.mixed_lubrication:
        print(f"warning: film parameter {res.film_parameter:.2f} < 3: mixed lubrication, the smooth-film model is optimistic", file=sys.stderr)


def cmd_solve(args: argparse.Namespace) -> int:
    cfg = _config(args)
    pr = Problem.from_config(cfg)
    warm_up(cfg)
    t0 = time.perf_counter()
    res = solve(pr)
    t_solve = time.perf_counter() - t0
    stiffness_damping(pr, res)
    _report(res, args.json, {"solve_time_s": t_solve})
    if args.plot:
        for p in film_maps(pr, res, args.plot):
            print(f"wrote {p}", file=sys.stderr)
    return 0


def cmd_equilibrium(args: argparse.Namespace) -> int:
    cfg = _config(args)
    if not (args.load_N > 0 and math.isfinite(args.load_N)):
        raise ConfigError(f"--load-N = {args.load_N}: must be a positive number of newtons")
    pr = Problem.from_config(cfg)
    warm_up(cfg)
    t0 = time.perf_counter()
    try:
        res = equilibrium(pr, args.load_N)
    except EquilibriumError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    t_solve = time.perf_counter() - t0
    stiffness_damping(pr, res)
    _report(res, args.json, {"load_target_N": args.load_N, "solve_time_s": t_solve})
    return 0


def cmd_map(args: argparse.Namespace) -> int:
    cfg = _config(args)
    pr = Problem.from_config(cfg)
    if not all(h > 0 and math.isfinite(h) for h in args.h_um):
        raise ConfigError(f"--h-um {args.h_um}: film thicknesses must be finite numbers > 0 um")
    if not all(math.isfinite(p) for p in args.ps_kPa):
        raise ConfigError(f"--ps-kPa {args.ps_kPa}: supply pressures must be finite numbers of kPa (gauge)")
    rows = []
    prev = None
    for ps in args.ps_kPa:
        for h in args.h_um:
            prev = solve(pr, film_thickness_m=h * 1e-6, supply_pressure_Pa=ps * 1e3, initial=prev)
            rows.append(dict(h_um=h, ps_kPa=ps, total_force_N=prev.total_force_N, load_N=prev.load_N, power_loss_W=prev.power_loss_W, converged=prev.converged))
        prev = None
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for title, key in (("total axial force (pads + chamber), N", "total_force_N"), ("friction power loss, W", "power_loss_W")):
        print(title)
        grid = [[f"{ps:g}"] + [f"{r[key]:.4g}" for r in rows if r["ps_kPa"] == ps] for ps in args.ps_kPa]
        print(format_table(["p_s kPa \\ h0 um"] + [f"{h:g}" for h in args.h_um], grid,
                           align="r" * (1 + len(args.h_um)), indent="  "))
        print()
    return 0
