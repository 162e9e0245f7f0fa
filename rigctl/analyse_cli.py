"""``rigctl analyse``: the gap loop linearised at an operating point of the simulated rig.

The operating point is a gap h (the set point by default) and the supply pressure p_s
that carries the rotor's mean load there: weight plus the mean of the configured
external load (``sim.load``; the paper's F(t) has mean -A_D, pressing the rotor).
The film table the simulated rig integrates gives, at (h, p_s, hdot = 0), the film's
stiffness K = -dF/dh, damping B = -dF/dhdot and dF/dp_s (with the chamber's share
taken off when ``sim.chamber_force = false``, as the rig does); with the valve
(K_sv, T_sv), the rotor mass, the loop's sampling delay (1.5 periods) and the PID
(gains per mm of gap error, 1 ms derivative filter by default) they make
:class:`rigctl.analysis.LoopModel`, whose closed-loop poles, gain and phase margins and
sensitivity |S| = |1/(1+L)| at the paper's load frequencies (w/20pi and 3w/20pi Hz:
8.0 and 23.9 Hz at 500 rad/s) are printed, with a table of how the margins change with
the loop rate and T_sv.
"""
from __future__ import annotations

import argparse
import json
import math
from typing import Any, Sequence

import numpy as np

from rigctl.config import ConfigError
from rigctl.sweep import QUICK_SETS



def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser(
        "analyse",
        help="linear analysis of the gap loop: film stiffness and damping, poles, margins",
        description=(
            "Linearise the active bearing's gap loop at an operating point of the simulated rig: the gap "
            "(--gap-um, default the set point) and the supply pressure that carries the rotor's mean load there "
            "(weight plus the mean of sim.load, or --load-N). From the rig's film table: the film stiffness K, "
            "damping B and dF/dp_s; with the valve (sim.valve_gain_Pa_per_V, T_sv), the rotor mass, the loop's "
            "sampling delay (1.5 periods) and the PID (control.kp/ki/kd, per mm of gap error): the closed loop's "
            "poles, gain and phase margins and the sensitivity |S| at the paper's load frequencies; then a "
            "table of the margins for each loop rate (--rates-hz) x valve time constant (--valve-tau-ms). "
            "The model is rigctl.analysis.LoopModel; see docs/tune.md."
        ),
        epilog=(
            "examples:\n"
            "  rigctl analyse                                    # default config at its 99 um set point\n"
            "  rigctl analyse --gap-um 60 --rates-hz 1000 2000   # a thinner film\n"
            "  rigctl analyse --gains 68.5 237 0.159 --json       # tuned gains (rigctl tune), as JSON\n"
            "  rigctl analyse --load-N 54                         # the rotor's weight alone"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    a.add_argument("--config", metavar="FILE", help="rig configuration TOML (default: config/sim.toml)")
    a.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a configuration key (repeatable)")
    a.add_argument("--gap-um", type=float, metavar="H", help="operating gap, um (default control.set_point_m)")
    a.add_argument("--load-N", type=float, metavar="N",
                   help="mean load the film carries, N (default rotor weight minus the mean of sim.load)")
    a.add_argument("--gains", type=float, nargs=3, metavar=("KP", "KI", "KD"),
                   help="PID gains V/mm, V/(mm s), V s/mm (default the configuration's)")
    a.add_argument("--rates-hz", type=float, nargs="+", default=[500.0, 1000.0, 2000.0, 5000.0], metavar="HZ",
                   help="loop rates of the sensitivity table, Hz (default 500 1000 2000 5000)")
    a.add_argument("--valve-tau-ms", type=float, nargs="+", default=[2.0, 5.0, 10.0], metavar="MS",
                   help="valve time constants T_sv of the table, ms (default 2 5 10)")
    a.add_argument("--quick", action="store_true", help="the coarse film grid and small table of the tests")
    a.add_argument("--json", action="store_true", help="print the result as JSON")
    a.set_defaults(func=cmd_analyse)


def _check(name: str, values: Sequence[float], lo: float, hi: float, unit: str) -> list[float]:
    out = []
    for v in values:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"{name} {v:g}: allowed {lo:g} .. {hi:g} {unit}")
        out.append(float(v))
    return out


def operating_point(table: Any, h_m: float, load_N: float, chamber_off_m2: float, p_max_Pa: float
                    ) -> dict[str, float]:
    """Supply pressure carrying ``load_N`` at gap ``h_m`` and the film's slopes there (SI).

    Raises:
        ConfigError: no supply pressure in [0, p_max_Pa] carries the load at this gap.
    """
    from scipy.optimize import brentq

    def force(p: float) -> float:
        return table.force(h_m, p) - chamber_off_m2 * p

    f0, f1 = force(0.0) - load_N, force(p_max_Pa) - load_N
    if f0 > 0:
        raise ConfigError(
            f"--gap-um {h_m * 1e6:g}: the film alone carries {force(0.0):.4g} N there at zero supply pressure, more "
            f"than the load {load_N:.4g} N; no supply pressure holds this gap (choose a larger load, --load-N, or a "
            "larger gap)")
    if f1 < 0:
        raise ConfigError(
            f"--gap-um {h_m * 1e6:g}: even the valve's full {p_max_Pa / 1e3:g} kPa carries only {force(p_max_Pa):.4g} N "
            f"< the load {load_N:.4g} N there (choose a smaller gap or a smaller load)")
    p = float(brentq(lambda q: force(q) - load_N, 0.0, p_max_Pa, xtol=1e-6, rtol=1e-12))
    f, dfdh, dfdv = table.force_and_slopes(h_m, p)
    dp = max(50.0, 0.01 * p)
    lo = max(0.0, p - dp)
    dfdp = (force(p + dp) - force(lo)) / (p + dp - lo)
    return {"gap_m": h_m, "load_N": load_N, "supply_pressure_Pa": p, "stiffness_N_per_m": -dfdh,
            "damping_Ns_per_m": -dfdv, "force_per_Pa_m2": dfdp}


def film_loads(sim: Any, speed_rad_s: float) -> tuple[float, float, float]:
    """The force the film carries under ``sim.load``: (least, mean, largest), N.

    Weight minus the external load (negative presses the rotor), over 200 periods of the
    paper's slowest load component (w/10 rad/s), so its mean is the long-run mean.
    """
    from drivers.loads import LoadProfile

    t = np.linspace(0.0, 200.0 * 2 * math.pi * 10 / speed_rad_s, 200_001)
    f = sim.rotor_mass_kg * sim.gravity_m_s2 - LoadProfile(sim.load, speed_rad_s=speed_rad_s).evaluate(t)
    return float(f.min()), float(f.mean()), float(f.max())


def loop_model(op: dict[str, float], sim: Any, gains: Sequence[float], derivative_filter_s: float,
               rate_hz: float, valve_tau_s: float | None = None) -> Any:
    """:class:`rigctl.analysis.LoopModel` of an operating point (from :func:`operating_point`)."""
    from rigctl.analysis import LoopModel
    from rigctl.session import ERROR_SCALE_PER_M

    kp, ki, kd = (float(g) for g in gains)
    return LoopModel(mass_kg=sim.rotor_mass_kg, stiffness_N_per_m=op["stiffness_N_per_m"],
                     damping_Ns_per_m=op["damping_Ns_per_m"], force_per_Pa_m2=op["force_per_Pa_m2"],
                     valve_gain_Pa_per_V=sim.valve_gain_Pa_per_V,
                     valve_time_constant_s=sim.valve_time_constant_s if valve_tau_s is None else valve_tau_s,
                     kp=kp, ki=ki, kd=kd, derivative_filter_s=derivative_filter_s,
                     error_scale=ERROR_SCALE_PER_M, loop_rate_hz=rate_hz)


def analyse(cfg: Any, *, gap_m: float | None = None, load_N: float | None = None,
            gains: Sequence[float] | None = None, rates_hz: Sequence[float] = (500, 1000, 2000, 5000),
            valve_tau_s: Sequence[float] = (2e-3, 5e-3, 10e-3), progress: bool = False) -> dict[str, Any]:
    """The linear analysis of a configuration's loop at an operating point (SI; see module docstring)."""
    from pydantic import ValidationError

    from drivers.film_table import load_or_build
    from drivers.sim import SimConfig
    from rigctl.config import format_validation_error

    if cfg.rig.backend != "sim":
        raise ConfigError(f"rig.backend = {cfg.rig.backend!r}: rigctl analyse linearises the simulated rig's film "
                          "(rig.backend = \"sim\")")
    try:
        sim = SimConfig.model_validate(cfg.backend_section())
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, prefix="sim.")) from None
    table = load_or_build(cfg.model_part(), sim.table, cache_dir=sim.table_cache_dir, progress=progress)
    h = float(cfg.control.set_point_m if gap_m is None else gap_m)
    h_lo, h_hi = float(table.h_m[0]), float(table.h_m[-1])
    if not (h_lo <= h <= h_hi):
        raise ConfigError(f"--gap-um {h * 1e6:g}: allowed {h_lo * 1e6:g} .. {h_hi * 1e6:g} um (the film table's range)")
    speed = cfg.operating.speed_rad_s
    weight = sim.rotor_mass_kg * sim.gravity_m_s2
    if load_N is None:
        load_N = film_loads(sim, speed)[1]
    if not (math.isfinite(load_N) and load_N > 0):
        raise ConfigError(f"--load-N {load_N:g}: must be a positive force in N (the film pushes, it cannot pull)")
    chamber_off = 0.0 if sim.chamber_force else math.pi * cfg.bearing.r_in_m ** 2
    p_max = sim.valve_gain_Pa_per_V * min(sim.valve_max_V, cfg.control.valve_max_V)
    op = operating_point(table, h, float(load_N), chamber_off, p_max)
    c = cfg.control
    kp, ki, kd = (c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm) if gains is None else (float(g) for g in gains)
    if min(kp, ki, kd) < 0 or not all(math.isfinite(g) for g in (kp, ki, kd)):
        raise ConfigError(f"--gains {kp:g} {ki:g} {kd:g}: gains must be finite and >= 0")
    load_hz = (speed / (20 * math.pi), 3 * speed / (20 * math.pi))

    def model(rate: float, tau: float) -> Any:
        return loop_model(op, sim, (kp, ki, kd), c.derivative_filter_s, rate, tau)

    def figures(m: Any) -> dict[str, Any]:
        r = m.margins()
        s = 1.0 / (1.0 + m.open_loop(2 * math.pi * np.asarray(load_hz)))
        r["sensitivity"] = [float(abs(v)) for v in s]
        # The dominant pole is the integral's slow real one; the least damped is what rings.
        poles = m.closed_loop_poles()
        osc = poles[np.abs(poles.imag) > 1e-9 * np.abs(poles)]
        r["least_damping"] = float(np.min(-osc.real / np.abs(osc))) if osc.size else 1.0
        r["least_damped_Hz"] = float(np.abs(osc[np.argmin(-osc.real / np.abs(osc))]) / (2 * math.pi)) if osc.size else math.nan
        return r

    base = model(cfg.loop.rate_hz, sim.valve_time_constant_s)
    main = figures(base)
    poles = base.closed_loop_poles()
    poles = poles[np.argsort(-poles.real)]
    k, b, m = op["stiffness_N_per_m"], op["damping_Ns_per_m"], sim.rotor_mass_kg
    table_rows = []
    for rate in rates_hz:
        for tau in valve_tau_s:
            table_rows.append({"rate_hz": float(rate), "valve_time_constant_s": float(tau), **figures(model(rate, tau))})
    return {
        "operating_point": {**op, "valve_voltage_V": op["supply_pressure_Pa"] / sim.valve_gain_Pa_per_V,
                            "rotor_mass_kg": m, "weight_N": weight,
                            "natural_frequency_Hz": math.sqrt(k / m) / (2 * math.pi) if k > 0 else math.nan,
                            "damping_ratio": b / (2 * math.sqrt(k * m)) if k > 0 else math.nan},
        "gains": {"kp_V_per_mm": kp, "ki_V_per_mm_s": ki, "kd_V_s_per_mm": kd,
                  "derivative_filter_s": c.derivative_filter_s},
        "valve": {"gain_Pa_per_V": sim.valve_gain_Pa_per_V, "time_constant_s": sim.valve_time_constant_s},
        "loop_rate_hz": cfg.loop.rate_hz,
        "load_frequencies_Hz": list(load_hz),
        "margins": main,
        "poles_rad_s": [[float(p.real), float(p.imag)] for p in poles],
        "table": table_rows,
    }


def _db(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.1f}"


def format_analysis(r: dict[str, Any]) -> str:
    """The analysis as printed tables."""
    op, g, mg = r["operating_point"], r["gains"], r["margins"]
    f1, f2 = r["load_frequencies_Hz"]
    lines = [
        "operating point (film table of the simulated rig)",
        f"  gap h                  {op['gap_m'] * 1e6:10.2f} um",
        f"  mean load              {op['load_N']:10.2f} N   (weight {op['weight_N']:.2f} N)",
        f"  supply pressure p_s    {op['supply_pressure_Pa'] / 1e3:10.3f} kPa (valve {op['valve_voltage_V']:.3f} V)",
        f"  film stiffness K       {op['stiffness_N_per_m'] / 1e6:10.3f} N/um",
        f"  film damping B         {op['damping_Ns_per_m'] / 1e3:10.3f} kN s/m",
        f"  dF/dp_s                {op['force_per_Pa_m2'] * 1e3:10.3f} mN/Pa",
        f"  rotor on film          {op['natural_frequency_Hz']:10.1f} Hz, damping ratio {op['damping_ratio']:.2f}",
        "",
        f"loop: Kp {g['kp_V_per_mm']:g} V/mm, Ki {g['ki_V_per_mm_s']:g} V/(mm s), Kd {g['kd_V_s_per_mm']:g} V s/mm, "
        f"filter {g['derivative_filter_s'] * 1e3:g} ms; valve {r['valve']['gain_Pa_per_V']:g} Pa/V, "
        f"T_sv {r['valve']['time_constant_s'] * 1e3:g} ms; {r['loop_rate_hz']:g} Hz",
        f"  stable                 {'yes' if mg['stable'] else 'NO'}",
        f"  gain margin            {_db(mg['gain_margin_dB']):>10s} dB at {mg['phase_crossover_Hz']:.1f} Hz",
        f"  phase margin           {mg['phase_margin_deg']:10.1f} deg at {mg['gain_crossover_Hz']:.2f} Hz",
        f"  slowest pole           {mg['slowest_pole_Hz']:10.3f} Hz (the integral's; damping {mg['dominant_pole_damping']:.2f})",
        f"  least damped pole      {mg['least_damping']:10.3f} damping ratio at {mg['least_damped_Hz']:.1f} Hz",
        f"  |S| at {f1:.1f} / {f2:.1f} Hz    {mg['sensitivity'][0]:.3f} / {mg['sensitivity'][1]:.3f}",
        "  closed-loop poles (Pade(2) delay), rad/s:",
    ]
    for re_, im in r["poles_rad_s"]:
        if im >= 0:
            lines.append(f"    {re_:12.1f} {'+-' if im > 0 else '  '} {abs(im):10.1f}j"
                         f"   ({math.hypot(re_, im) / (2 * math.pi):8.1f} Hz)")
    lines += ["", "margins against loop rate and valve time constant",
              f"  {'rate Hz':>8s} {'T_sv ms':>8s} {'GM dB':>7s} {'PM deg':>7s} {'stable':>6s} {'zeta min':>8s} "
              f"{'|S| ' + format(f1, '.0f') + ' Hz':>9s} {'|S| ' + format(f2, '.0f') + ' Hz':>9s}"]
    for t in r["table"]:
        lines.append(f"  {t['rate_hz']:8g} {t['valve_time_constant_s'] * 1e3:8g} {_db(t['gain_margin_dB']):>7s} "
                     f"{t['phase_margin_deg']:7.1f} {'yes' if t['stable'] else 'NO':>6s} "
                     f"{t['least_damping']:8.3f} {t['sensitivity'][0]:9.3f} {t['sensitivity'][1]:9.3f}")
    return "\n".join(lines)


def cmd_analyse(args: argparse.Namespace) -> int:
    from rigctl.rig_config import load_rig_config

    rates = _check("--rates-hz", args.rates_hz, 10.0, 20000.0, "Hz")
    taus = [v * 1e-3 for v in _check("--valve-tau-ms", args.valve_tau_ms, 0.01, 10000.0, "ms")]
    gap = None
    if args.gap_um is not None:
        if not (math.isfinite(args.gap_um) and args.gap_um > 0):
            raise ConfigError(f"--gap-um {args.gap_um:g}: must be a positive gap in um")
        gap = args.gap_um * 1e-6
    overrides = (list(QUICK_SETS) if args.quick else []) + list(args.overrides)
    cfg, _ = load_rig_config(args.config, overrides)
    r = analyse(cfg, gap_m=gap, load_N=args.load_N, gains=args.gains, rates_hz=rates, valve_tau_s=taus,
                progress=not args.json)
    if args.json:
        print(json.dumps(_nan_to_none(r), indent=2, allow_nan=False))
    else:
        print(format_analysis(r))
    return 0


def _nan_to_none(x: Any) -> Any:
    """JSON has no NaN or infinity: they become null (an infinite gain margin: no phase crossover)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x
