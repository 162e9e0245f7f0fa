"""``report.md`` of ``rigctl study identify`` and the files beside it (maps, profiles)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rigctl.config.loading import default_path
from rigctl.studies.paper.claims import AMPLITUDES_N
from rigctl.studies.identify.fit import DELTA_J, Fit, Surface
from rigctl.studies.identify.plots import oscillation_map, power_map, profiles
from rigctl.studies.identify.space import DISPLAY, PARAMETERS, Point


def write_outputs(res: dict[str, Any], fit: Fit, surface: Surface, out: Path) -> list[Path]:
    """The maps, the profiles and ``report.md``; returns the files written."""
    est = Point(**res["estimate"])
    files = oscillation_map(fit, surface, est, out)
    files += power_map(fit, surface, est, res["float_pressure"]["set_point_m"],
                       res["float_pressure"]["pressure_Pa"], out)
    files += profiles(fit, est, out)
    p = out / "report.md"
    p.write_text(report(res))
    return files + [p]


def fmt(name: str, v: float) -> str:
    """A parameter's value in its display unit."""
    _, unit, scale = DISPLAY[name]
    return f"{v * scale:.4g}" + ("" if unit == "-" else f" {unit}")


def _interval_text(name: str, iv: dict[str, Any]) -> str:
    if iv["verdict"].startswith("held fixed"):
        return "fixed"
    if name == "rate_hz":
        return ", ".join(fmt(name, v) for v in iv["consistent"])
    lo = "(edge) " if iv["open_low"] else ""
    hi = " (edge)" if iv["open_high"] else ""
    return f"{lo}{fmt(name, iv['lo'])} .. {fmt(name, iv['hi'])}{hi}"


def report(res: dict[str, Any]) -> str:
    """The identification's report as Markdown."""
    plan, est, iv = res["plan"], res["estimate"], res["intervals"]
    L: list[str] = []
    w = L.append
    w("# Identification of the paper's open parameters from its claims\n")
    w(f"{'Quick run (coarse film grid, small table, 3 s runs: figures indicative only)' if plan['quick'] else 'Full run'}: "
      f"{plan['duration_s']:g} s per case on the virtual clock, the last {plan['window_s']:g} s analysed; base "
      f"configuration `{_name(plan['config'])}`" + (f" with `{' '.join(plan['overrides'])}`" if plan["overrides"] else "")
      + f"; {res['cases']} cases ({res['resumed_cases']} resumed); {res['elapsed_s']:.0f} s in all.\n")
    w("## Estimate\n")
    w(f"J = {res['J_check']:.2f} at the estimate from its own runs ({res['J_min']:.2f} on the response surface; "
      f"the smallest anywhere on the grid {res['J_global']:.2f}). Interval: the values whose profile of J stays "
      f"within {DELTA_J:g} of that smallest J.\n")
    w("| parameter | estimate | interval | verdict |")
    w("|---|---|---|---|")
    for name in PARAMETERS:
        label = DISPLAY[name][0]
        held = " (kept at the configuration's value: the claims do not decide it)" if name in res["held"] else ""
        w(f"| {label} | {fmt(name, est[name])} | {_interval_text(name, iv[name])} | {iv[name]['verdict']}{held} |")
    w("")
    w(f"The loop sees the valve gain only through its product with the PID's gains: K_sv x Kp = "
      f"{res['loop_gain_Pa_per_mm'] / 1e3:.0f} kPa per mm of gap error ({res['loop_gain_Pa_per_mm'] / 1e6:.2f} kPa/um) "
      f"with Kp = {res['kp_V_per_mm']:g} V/mm.\n")
    open_ = [DISPLAY[n][0] for n in PARAMETERS if n in res["free"] and iv[n]["verdict"] != "pinned down"]
    if open_:
        w("**Not pinned down by the claims**: " + ", ".join(
            f"{DISPLAY[n][0]} ({iv[n]['verdict']})" for n in PARAMETERS
            if n in res["free"] and iv[n]["verdict"] != "pinned down") + ".\n")
    w("## The claims, the objective and the residuals\n")
    w("J = sum over the claims of ((measured - target) / tolerance)^2; a lower bound counts only a shortfall. "
      "Measured at the estimate by its own runs (and on the response surface, in brackets).\n")
    w("| claim (section) | measured as | target | tolerance | at the estimate | residual |")
    w("|---|---|---|---|---|---|")
    for c in res["claims"]:
        rel = ">=" if c["kind"] == "at_least" else "="
        w(f"| \"{c['words']}\" ({c['where']}) | {c['measured']} | {rel} {c['target']:.3g} | {c['tolerance']:g} | "
          f"{c['value']:.3f} ({c['surface_value']:.3f}) | {c['residual']:+.2f} ({c['surface_residual']:+.2f}) |")
    w("")
    w("### Which claim constrains which parameter\n")
    w("Change of each residual when one parameter takes one step from the estimate (valve gain x 1.25, set point "
      "+ 5 um, passive pressure + 1 kPa, taper + 0.1, or the same step down at the top of the grid; the loop rate to "
      "the next lower one), the others held, on the response surface; *unstable*: the step reaches runs that "
      "tripped:\n")
    sens = res["sensitivity"]
    names = [n for n in PARAMETERS if n in sens]
    w("| claim | " + " | ".join(f"{DISPLAY[n][0]} -> {fmt(n, sens[n]['step_to'])}" for n in names) + " |")
    w("|---|" + "---|" * len(names))
    for c in res["claims"]:
        w(f"| {c['key']} | " + " | ".join(_change(sens[n][c['key']]) for n in names) + " |")
    w("")
    w("## The runs at the estimate\n")
    ch = res["check"]
    w("| A_D, N | THB mean gap, um | THB p-p, um | ATHB mean gap, um | ATHB p-p, um (surface) | THB power, W | "
      "ATHB power, W (surface) | oscillation reduction | power reduction |")
    w("|---|---|---|---|---|---|---|---|---|")
    for i, a in enumerate(AMPLITUDES_N):
        tp, ap = ch["thb_pp_m"][i], ch["athb_pp_m"][i]
        tw, aw = ch["thb_W"][i], ch["athb_W"][i]
        w(f"| {a:g} | {ch['thb_gap_mean_m'][i] * 1e6:.1f} | {tp * 1e6:.1f} | {ch['athb_gap_mean_m'][i] * 1e6:.1f} | "
          f"{ap * 1e6:.2f} ({ch['surface']['athb_pp_m'][i] * 1e6:.2f}) | {tw:.2f} | {aw:.2f} "
          f"({ch['surface']['athb_W'][i]:.2f}) | {_pct(1 - ap / tp)} | {_pct(1 - aw / tw)} |")
    w("")
    if any(ch["tripped"]):
        w("**A run at the estimate tripped**: its figures are not the bearing's (n/a above).\n")
    w("## Maps\n")
    w("- `map_oscillation.png` / `.csv`: the best oscillation reduction over A_D against valve gain x loop rate, at "
      "the estimate's set point, passive pressure and taper; the paper's 85 % as a contour; runs that tripped "
      "(the loop unstable at that gain and rate) marked x.")
    w("- `map_power.png` / `.csv`: the mean power reduction over A_D against set point x passive supply pressure, "
      "at the estimate's valve gain and rate; the paper's 42 % as a contour, the 85 % oscillation contour over the "
      "same plane (dashed), and the pressure at which the THB floats the unloaded rotor at each set point (dotted).")
    w("- `profiles.png` / `.csv`: the profile of J in each parameter (the minimum over all the others).\n")
    w("## How\n")
    w("The figures are those of `rigctl study paper` (peak-to-peak of the true gap and mean friction power loss at "
      "100 Hz over the analysis window), per A_D = 25, 35, 50, 75 N. The ATHB ran on the control grid (every valve "
      "gain x loop rate at the nominal set point) and on the set point line (every set point at the nominal valve "
      "gain and rate), the THB on the pressure line; with taper fractions, both at every fraction at the first "
      "estimate. The response surface multiplies these lines, each relative to the nominal point "
      f"({Point(**res['nominal']).describe()}); the estimate minimises J on it, and its own runs check it. "
      "See docs/study.md.\n")
    return "\n".join(L) + "\n"


def _name(path: str) -> str:
    """The base configuration as the report names it: the packaged default as config/paper-sim.toml."""
    return "config/paper-sim.toml" if path == str(default_path("paper-sim.toml")) else path


def _change(x: float) -> str:
    return f"{x:+.2f}" if np.isfinite(x) else "unstable"


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %" if np.isfinite(x) else "n/a"
