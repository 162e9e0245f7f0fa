"""``rigctl analyse``: the gap loop linearised at an operating point of the simulated rig
(:func:`rigctl.studies.loop.analysis.analyse`), printed as tables or JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

from rigctl.cli.analyse_plant import format_measurement, format_plant_margins
from rigctl.cli.commands import HELP
from rigctl.cli.table import format_table
from rigctl.config.loading import ConfigError
from rigctl.config.plant_file import read_plant_file
from rigctl.config.rig import load_rig_config
from rigctl.studies.loop.analysis import analyse
from rigctl.studies.plant.margins import plant_margins
from rigctl.studies.plant.response import ResponseError
from rigctl.studies.plant.sensitivity import run_measurement, sensitivity_of_run
from rigctl.studies.sweep import QUICK_SETS


def register(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser(
        "analyse",
        help=HELP["analyse"],
        description=(
            "Linearise the active bearing's gap loop at an operating point of the simulated rig: the gap "
            "(--gap-um, default the set point) and the supply pressure that carries the rotor's mean load there "
            "(weight plus the mean of sim.load, or --load-N). From the rig's film table: the film stiffness K, "
            "damping B and dF/dp_s. Then the configured law (control.law):\n\n"
            "  observer (the default): the discrete loop broken at the valve input, the law as a dynamic system "
            "from the measured gap and pressure to the command, the plant sampled with a zero-order hold (and "
            "control.observer.output_delay_ticks of delay): gain and phase margins, closed-loop poles (|z|, Hz, "
            "damping), |S| of the load at the paper's load frequencies (closed over open loop), and the gap's "
            "predicted peak-to-peak under the configured load with the rig's probe and pressure noise (4 s from "
            "rest, the last 3 s, seed sim.seed);\n"
            "  pid: the continuous loop with the PID (control.kp/ki/kd per mm of gap error, --gains), the valve "
            "and 1.5 periods of sampling delay: poles, margins, |S|.\n\n"
            "For every law: the passive bearing as the rig runs it (control.passive_valve_voltage_V, the "
            "simulated rig's own plant) and the full-state-feedback bound: the least peak-to-peak an LQR on "
            "gap, gap rate and pressure (plus a slow integral) reaches knowing the state exactly but not the "
            "load, with no and with one sample of output delay, at its cheap-control limit; and the reductions "
            "of the peak-to-peak against the passive bearing. A law that estimates the load, as the observer "
            "law does, can beat that bound. Last, a table for each loop rate (--rates-hz) x valve time "
            "constant (--valve-tau-ms). See docs/tune.md."
        ),
        epilog=(
            "examples:\n"
            "  rigctl analyse                                    # the configured law (observer) at the 99 um set point\n"
            "  rigctl analyse --set loop.rate_hz=5000 --rates-hz 2000 5000 --valve-tau-ms 5   # the law at 5 kHz\n"
            "  rigctl analyse --set control.observer.output_delay_ticks=1 --json   # a law that models a tick of delay\n"
            "  rigctl analyse --set control.law=pid --gains 28.26 110 0.0666 --set sim.valve_gain_Pa_per_V=1e4"
            "   # the PID gains rigctl tune finds (docs/tune.md)\n"
            "  rigctl analyse --gap-um 80 --rates-hz 1000 2000   # a thinner film\n"
            "  rigctl analyse --load-N 54                         # the rotor's weight alone\n"
            "  rigctl analyse --plant commissioning/plant.toml    # the law from an identified plant: margins, |S| peak\n"
            "  rigctl analyse --measure --out sensitivity         # |S| measured on the rig with an excitation\n\n"
            "--plant FILE: the law the configuration designs from a plant identified on the rig (rigctl identify), "
            "closed around that plant: gain, phase and delay margins and the sensitivity peak, each against the "
            "thresholds a session in active mode refuses a law below (gain margin 6 dB, phase margin 30 deg, delay "
            "margin half a loop period, |S| peak 3: ISO 14839-3's zone A), beside the nominal law around the same "
            "plant. --measure: a session of the configured law (with --plant, that file's) in active mode with a "
            "multisine added to its command (64 lines from 5 Hz to a fifth of the loop rate, --rms-V), whose "
            "response U/R is the sensitivity at the valve input; its peak judged as ISO 14839-3 judges magnetic "
            "bearings, beside the prediction from the law's model; sensitivity.csv and .png into --out. --from RUN "
            "measures a recorded run that carried an excitation."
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
                   help="PID gains V/mm, V/(mm s), V s/mm (default the configuration's; control.law = pid only)")
    a.add_argument("--rates-hz", type=float, nargs="+", default=[500.0, 1000.0, 2000.0, 5000.0], metavar="HZ",
                   help="loop rates of the table, Hz (default 500 1000 2000 5000)")
    a.add_argument("--valve-tau-ms", type=float, nargs="+", default=[2.0, 5.0, 10.0], metavar="MS",
                   help="valve time constants T_sv of the table, ms (default 2 5 10)")
    a.add_argument("--quick", action="store_true", help="the coarse film grid and small table of the tests")
    a.add_argument("--plant", metavar="FILE", help="a plant identified on the rig (plant.toml): the margins of the "
                   "law designed from it")
    a.add_argument("--measure", action="store_true", help="measure the loop's sensitivity on the rig (an excitation "
                   "added to the command while the law runs)")
    a.add_argument("--from", dest="from_run", metavar="RUN", help="with --measure: a recorded run that carried an "
                   "excitation, instead of a session")
    a.add_argument("--out", metavar="DIR", default="sensitivity", help="with --measure: where sensitivity.csv/.png "
                   "and the session's run go (default sensitivity/)")
    a.add_argument("--rms-V", type=float, default=0.02, metavar="V", help="with --measure: rms of the excitation, V")
    a.add_argument("--seed", type=int, help="with --measure: seed of the simulated rig's noise")
    a.add_argument("--json", action="store_true", help="print the result as JSON")
    a.set_defaults(func=cmd_analyse)


def _check(name: str, values: Sequence[float], lo: float, hi: float, unit: str) -> list[float]:
    out = []
    for v in values:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(f"{name} {v:g}: allowed {lo:g} .. {hi:g} {unit}")
        out.append(float(v))
    return out


def _db(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.1f}"


def _operating_point(r: dict[str, Any]) -> list[str]:
    op = r["operating_point"]
    return [
        "operating point (film table of the simulated rig)",
        f"  gap h                  {op['gap_m'] * 1e6:10.2f} um",
        f"  mean load              {op['load_N']:10.2f} N   (weight {op['weight_N']:.2f} N)",
        f"  supply pressure p_s    {op['supply_pressure_Pa'] / 1e3:10.3f} kPa (valve {op['valve_voltage_V']:.3f} V)",
        f"  film stiffness K       {op['stiffness_N_per_m'] / 1e6:10.3f} N/um",
        f"  film damping B         {op['damping_Ns_per_m'] / 1e3:10.3f} kN s/m",
        f"  dF/dp_s                {op['force_per_Pa_m2'] * 1e3:10.3f} mN/Pa",
        f"  rotor on film          {op['natural_frequency_Hz']:10.1f} Hz, damping ratio {op['damping_ratio']:.2f}",
    ]


def _pid_loop(r: dict[str, Any]) -> list[str]:
    g, mg = r["gains"], r["margins"]
    f1, f2 = r["load_frequencies_Hz"]
    lines = [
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
    rows = [[f"{t['rate_hz']:g}", f"{t['valve_time_constant_s'] * 1e3:g}", _db(t["gain_margin_dB"]),
             f"{t['phase_margin_deg']:.1f}", "yes" if t["stable"] else "NO", f"{t['least_damping']:.3f}",
             f"{t['sensitivity'][0]:.3f}", f"{t['sensitivity'][1]:.3f}"] for t in r["table"]]
    lines += ["", "margins against loop rate and valve time constant",
              format_table(("rate Hz", "T_sv ms", "GM dB", "PM deg", "stable", "zeta min", f"|S| {f1:.0f} Hz",
                            f"|S| {f2:.0f} Hz"), rows, align="rrrrrrrr", indent="  ")]
    return lines


def _um(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 1e6:.2f}"


def _pct(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 100:.1f}"


def _observer_loop(r: dict[str, Any]) -> list[str]:
    o, mg = r["observer"], r["margins"]
    f1, f2 = r["load_frequencies_Hz"]
    lower = mg["lower_gain_margin_dB"]
    lines = [
        f"observer law: effort {o['effort_Pa_per_um']:g} Pa/um, load change {o['load_change_N_per_sqrt_s']:g} N/sqrt(s), "
        f"noise {o['gap_noise_m'] * 1e6:g} um / {o['pressure_noise_Pa']:g} Pa, output delay {o['output_delay_ticks']} "
        f"tick{'' if o['output_delay_ticks'] == 1 else 's'}; valve {r['valve']['gain_Pa_per_V']:g} Pa/V, "
        f"T_sv {r['valve']['time_constant_s'] * 1e3:g} ms; "
        f"{r['loop_rate_hz']:g} Hz",
        "  the discrete loop broken at the valve input (the law from measured gap and pressure to the command;",
        "  the plant sampled with a zero-order hold" + (", one sample of output delay)" if o["output_delay_ticks"] else ")"),
        f"  stable                 {'yes' if mg['stable'] else 'NO'} (largest pole |z| = {mg['largest_pole_magnitude']:.4f})",
        f"  gain margin            {_db(mg['gain_margin_dB']):>10s} dB at {mg['phase_crossover_Hz']:.1f} Hz",
    ]
    if lower is not None and math.isfinite(lower):
        lines.append(f"  lower gain margin      {lower:10.1f} dB at {mg['lower_phase_crossover_Hz']:.1f} Hz")
    lines += [
        f"  phase margin           {mg['phase_margin_deg']:10.1f} deg at {mg['gain_crossover_Hz']:.1f} Hz",
        f"  |S| load -> gap at {f1:.1f} / {f2:.1f} Hz   {mg['sensitivity'][0]:.3f} / {mg['sensitivity'][1]:.3f}"
        "   (the gap's response with the law over the command held)",
        "  closed-loop poles (z-plane; the equivalent continuous pole's frequency and damping):",
        format_table(("|z|", "Hz", "damping", "z"),
                     [[f"{p['magnitude']:.4f}", f"{p['frequency_Hz']:.1f}" if math.isfinite(p["frequency_Hz"]) else "-",
                       f"{p['damping']:.3f}",
                       f"{p['re']:.4f}" + (f" +- {p['im']:.4f}j" if p["im"] > 0 else "")] for p in mg["poles"]],
                     align="rrrl", indent="    "),
    ]
    return lines


def _prediction(r: dict[str, Any]) -> list[str]:
    pr, pa, mg = r["prediction"], r["passive"], r["margins"]
    load = pr["load"]
    what = (f"the paper's load, A_D = {load['amplitude_N']:g} N" if load.get("kind") == "paper"
            else f"sim.load ({load.get('kind')})")
    lines = [f"gap peak-to-peak under {what} (the linear model from rest, {pr['duration_s']:g} s, the last "
             f"{pr['window_s']:g} s; noise seed {pr['seed']}: gap estimate {pr['gap_noise_m'] * 1e6:.3g} um rms, "
             f"pressure {pr['pressure_noise_Pa']:g} Pa rms)"]
    if "peak_to_peak_m" in mg:
        sat = r["observer"]["max_gap_error_m"]
        inside = "inside" if mg["largest_error_m"] < sat else "BEYOND"
        lines.append(f"  observer law                       {_um(mg['peak_to_peak_m']):>7s} um   "
                     f"({_um(mg['peak_to_peak_noise_free_m'])} um without the noise; largest error "
                     f"{_um(mg['largest_error_m'])} um, {inside} the {sat * 1e6:g} um where its gap feedback saturates)")
        lines.append(f"  passive, open loop at this point   {_um(mg['passive_here_peak_to_peak_m']):>7s} um   "
                     f"(the valve held at {r['operating_point']['valve_voltage_V']:.3f} V)")
    lines.append(f"  passive bearing as the rig runs it {_um(pa['peak_to_peak_m']):>7s} um   "
                 f"({pa['valve_voltage_V']:g} V: {pa['supply_pressure_Pa'] / 1e3:.3g} kPa, mean gap "
                 f"{pa['mean_gap_m'] * 1e6:.1f} um{', TOUCHING' if pa['contact'] else ''}; the simulated rig's own "
                 f"plant, {pa['duration_s']:g} s, the last {pa['window_s']:g} s)")
    return lines


def _bound(r: dict[str, Any]) -> list[str]:
    b, red = r["bound"], r["reductions"]
    pp = r["passive"]["peak_to_peak_m"]
    lines = [f"full-state-feedback bound: LQR on x, x', p and a {b['integral_time_s']:g} s integral of x, the state "
             "known exactly, the load not known; its cheap-control limit over the effort weight"]
    for key, label in (("no_delay", "no output delay"), ("one_sample_delay", "one sample of output delay")):
        v = b[key]
        lines.append(f"  {label:27s} {_um(v['limit_m']):>7s} um p-p   (within 1 % of it from "
                     f"{v['limit_effort_Pa_per_um']:.2g} Pa/um)")
    sweep = [(e, p0, p1) for (e, p0), (_, p1) in zip(b["no_delay"]["sweep"], b["one_sample_delay"]["sweep"])]
    decades = [s for s in sweep if abs(math.log10(s[0]) - round(math.log10(s[0]))) < 1e-9]
    lines.append("  " + format_table(["effort Pa/um"] + [f"{e:.0e}" for e, _, _ in decades],
                                     [["no delay, um"] + [_um(p) for _, p, _ in decades],
                                      ["one sample, um"] + [_um(p) for _, _, p in decades]],
                                     indent="").replace("\n", "\n  "))
    lines.append('  A law that estimates the load (the observer law) can beat this "bound": the bound\'s state '
                 "feedback does not know the load.")
    lines += ["", f"reduction of the gap's peak-to-peak against the passive bearing as the rig runs it "
                  f"({_um(pp)} um)"]
    if "law" in red:
        lines.append(f"  observer law (predicted)          {_pct(red['law']):>6s} %")
    lines.append(f"  bound, no output delay            {_pct(red['bound_no_delay']):>6s} %")
    lines.append(f"  bound, one sample of delay        {_pct(red['bound_one_sample_delay']):>6s} %")
    if "law" in red:
        delay = r["observer"]["output_delay_ticks"]
        diff = (red["law"] - red["bound_one_sample_delay" if delay else "bound_no_delay"]) * 100
        own = "one sample" if delay else "none"
        lines.append(f"  the law beats the bound with its own output delay ({own}) by {diff:.1f} points" if diff >= 0
                     else f"  the law is {-diff:.1f} points short of the bound with its own output delay ({own}); "
                          "the goal: within 10 points")
    return lines


def _observer_table(r: dict[str, Any]) -> list[str]:
    f1, f2 = r["load_frequencies_Hz"]
    rows = [[f"{t['rate_hz']:g}", f"{t['valve_time_constant_s'] * 1e3:g}", _db(t["gain_margin_dB"]),
             f"{t['phase_margin_deg']:.1f}", "yes" if t["stable"] else "NO", f"{t['largest_pole_magnitude']:.4f}",
             f"{t['sensitivity'][0]:.3f}", f"{t['sensitivity'][1]:.3f}", _um(t["peak_to_peak_m"]),
             _pct(t["reduction"]), _um(t["bound_no_delay_m"]), _um(t["bound_one_sample_delay_m"])]
            for t in r["table"]]
    return ["", "the observer law against loop rate and valve time constant (designed for each; p-p predicted as "
                "above; the bound's cheap-control limits)",
            format_table(("rate Hz", "T_sv ms", "GM dB", "PM deg", "stable", "|z| max", f"|S| {f1:.0f} Hz",
                          f"|S| {f2:.0f} Hz", "p-p um", "red. %", "bound um", "bound+1 um"), rows,
                         align="r" * 12, indent="  ")]


def format_analysis(r: dict[str, Any]) -> str:
    """The analysis as printed tables."""
    lines = _operating_point(r) + [""]
    if r["law"] == "pid":
        lines += _pid_loop(r)
    else:
        lines += _observer_loop(r)
    lines += [""] + _prediction(r) + [""] + _bound(r)
    if r["law"] != "pid":
        lines += _observer_table(r)
    return "\n".join(lines)


def _plant_or_measure(args: argparse.Namespace) -> int:
    """``--plant`` alone: the margins of the law from the plant; ``--measure``: the sensitivity."""
    if args.from_run is not None and not args.measure:
        raise ConfigError("--from RUN: measures a recorded run's sensitivity; give --measure with it")
    overrides = (list(QUICK_SETS) if args.quick else []) + list(args.overrides)
    plant_path = str(Path(args.plant).resolve()) if args.plant else None
    if args.measure:
        if args.from_run is not None:
            r = sensitivity_of_run(args.from_run, args.out)
        else:
            if not (math.isfinite(args.rms_V) and 0.0 < args.rms_V <= 1.0):
                raise ConfigError(f"--rms-V {args.rms_V:g}: allowed 0 < rms <= 1 V")
            sets = list(args.overrides) + ([f"control.observer.plant_file={json.dumps(plant_path)}"]
                                           if plant_path else [])
            try:
                r = run_measurement(args.config, sets, args.out, rms_V=args.rms_V, quick=args.quick, seed=args.seed,
                                    progress=not args.json)
            except ResponseError as e:
                print(f"error: the sensitivity was not measured: {e}", file=sys.stderr)
                return 1
        print(json.dumps(_nan_to_none(r), indent=2, allow_nan=False) if args.json else format_measurement(r))
        return 0
    cfg, _ = load_rig_config(args.config, overrides)
    r = plant_margins(cfg, read_plant_file(plant_path))
    print(json.dumps(_nan_to_none(r), indent=2, allow_nan=False) if args.json else format_plant_margins(r))
    return 0


def cmd_analyse(args: argparse.Namespace) -> int:
    if args.plant or args.measure or args.from_run:
        return _plant_or_measure(args)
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
