"""``report.md`` of the paper study: the paper profile and the realizable rig beside the paper.

Every reduction is worded as the ATHB against the THB, "85 % less" or "184 % more", so a
negative reduction can never sit next to the paper's "85 % less" looking like a figure of
the same kind.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from rigctl.config.loading import default_path
from rigctl.studies.paper.claims import PAPER_CLAIMS
from rigctl.studies.paper.plan import AMPLITUDES_N
from rigctl.studies.paper.results import less_more


def _name(path: str, default: str) -> str:
    """A configuration as the report names it: the packaged default as config/<name>."""
    return f"config/{default}" if path == str(default_path(default)) else path


def _per_ad(values: Sequence[float]) -> str:
    return " / ".join(less_more(x) for x in values)


def _setup(op: dict[str, Any]) -> str:
    """One line: how a configuration runs its loop."""
    df = op["derivative_filter_s"]
    noise = op["gap_noise_m"]
    ksv = op["valve_gain_Pa_per_V"]
    if op["law"] == "pid":
        law = (f"the paper's PID ({'no derivative filter' if not df else f'{df * 1e3:g} ms derivative filter'}; "
               f"K_sv x Kp = {ksv * op['gains'][0] / 1e6:.3g} kPa per um of gap error)")
    else:
        law = f"the {op['law']} law (docs/control.md)"
    return (f"{law}, {op['rate_hz'] / 1e3:g} kHz loop, gap from "
            f"{'one probe' if op['estimator'] == 'sensor' else 'the plane fit of four probes'}, "
            f"{'noise-free probes' if not noise else f'{noise * 1e6:g} um probe noise'}, valve gain "
            f"{ksv / 1e3:g} kPa/V, set point {op['set_point_m'] * 1e6:.1f} um, THB at "
            f"{op['passive_supply_pressure_Pa'] / 1e3:.2f} kPa")


def _bearing_table(w: Any, main: dict[str, list[dict]]) -> None:
    w("| A_D, N | bearing | mean gap, um | peak-to-peak, um | max \\|h - h_sp\\|, um | power loss, W | "
      "mean p_s, kPa | safety trip |")
    w("|---|---|---|---|---|---|---|---|")
    for key, name in (("passive", "THB"), ("active", "ATHB"), ("passive_mean_load", "THB, mean load")):
        for r in main[key]:
            w(f"| {r['amplitude_N']:g} | {name} | {r['gap_mean_m'] * 1e6:.1f} | {r['pp_m'] * 1e6:.1f} | "
              f"{r['maxdev_m'] * 1e6:.1f} | {r['power_mean_W']:.2f} | {r['supply_pressure_mean_Pa'] / 1e3:.2f} | "
              f"{'**tripped**' if r['tripped'] else 'no'} |")
    w("")


def write_report(res: dict[str, Any], out: Path) -> Path:
    """report.md: headline next to the paper's, claims, why, definitions, assumptions, sensitivity."""
    h, rh, plan = res["headline"], res["rig"]["headline"], res["plan"]
    op, rop = res["operating_point"], res["rig_operating_point"]
    L: list[str] = []
    w = L.append
    w("# The paper study: THB vs ATHB on the simulated rig\n")
    w(f"{'Quick run (coarse film grid, small table, short runs: figures indicative only)' if plan['quick'] else 'Full run'}; "
      f"{len(res['cases'])} cases ({res['resumed_cases']} resumed), {res['elapsed_s']:.0f} s in all"
      + (f"; every case with `{' '.join(plan['overrides'])}`" if plan["overrides"] else "") + ".\n")
    w(f"- **Paper profile** `{_name(plan['config'], 'paper-sim.toml')}`: the paper's simulation as the paper ran it, {_setup(op)}; "
      f"{plan['duration_s']:g} s runs, the last {plan['window_s']:g} s analysed.")
    w(f"- **Realizable rig** `{_name(plan['rig'], 'sim.toml')}`: {_setup(rop)}; {plan['rig_duration_s']:g} s runs, the last "
      f"{plan['rig_window_s']:g} s analysed.\n")
    w("## Headline\n")
    w("Each figure is the ATHB against the THB at the same A_D: *less* where the active bearing has less.\n")
    w("| figure | paper | paper profile | realizable rig |")
    w("|---|---|---|---|")
    w(f"| oscillation (peak-to-peak), best over A_D | up to 85 % less | {less_more(h['oscillation_reduction_max'])} | "
      f"{less_more(rh['oscillation_reduction_max'])} |")
    w(f"| the same at A_D = 25 / 35 / 50 / 75 N | | {_per_ad(h['oscillation_reduction_pp'])} | "
      f"{_per_ad(rh['oscillation_reduction_pp'])} |")
    w(f"| oscillation (largest deviation from the set point), best | | {less_more(h['oscillation_reduction_maxdev_max'])} | "
      f"{less_more(rh['oscillation_reduction_maxdev_max'])} |")
    w(f"| friction power loss, mean over A_D | 42 % less | {less_more(h['power_reduction_mean'])} | "
      f"{less_more(rh['power_reduction_mean'])} |")
    w(f"| the same at A_D = 25 / 35 / 50 / 75 N | | {_per_ad(h['power_reduction'])} | {_per_ad(rh['power_reduction'])} |")
    w(f"| oscillation against a THB sized for the mean load | | "
      f"{_per_ad(h['oscillation_reduction_pp_vs_mean_load_passive'])} | "
      f"{_per_ad(rh['oscillation_reduction_pp_vs_mean_load_passive'])} |")
    w("")
    J, rJ = res["objective"], res["rig"]["objective"]
    w(f"Against the identification's objective (`rigctl study identify`, docs/study.md: each claim's residual in "
      f"units of its tolerance, J the sum of their squares): paper profile J = {J['J']:.2f}, realizable rig "
      f"J = {rJ['J']:.2f}.\n")
    w("| claim | tolerance | paper profile: measured, residual | realizable rig: measured, residual |")
    w("|---|---|---|---|")
    for c in PAPER_CLAIMS:
        w(f"| {c.key} ({'>=' if c.kind == 'at_least' else '='} {c.target:g}) | {c.tolerance:g} | "
          f"{J['values'][c.key]:.3f}, {J['residuals'][c.key]:+.1f} | {rJ['values'][c.key]:.3f}, "
          f"{rJ['residuals'][c.key]:+.1f} |")
    w("")
    w("### Per bearing, paper profile (analysis window; true gap)\n")
    _bearing_table(w, res["main"])
    w("### Per bearing, realizable rig\n")
    _bearing_table(w, res["rig"]["main"])
    w("## The paper's claims\n")
    w("| claim | paper profile | verdict | realizable rig | verdict |")
    w("|---|---|---|---|---|")
    for c, rc in zip(res["claims"], res["rig"]["claims"]):
        w(f"| {c['claim']} | {c['measured']} | {c['verdict']} | {rc['measured']} | {rc['verdict']} |")
    w("")
    w(f"Verdicts: a reduction is *reproduced* within {100 * plan['reproduced_within']:.0f} percentage points of the "
      f"paper's; *constant* means a spread (max - min) / mean below {100 * plan['nearly_constant']:.0f} %; *grows* "
      "means strictly increasing over the four amplitudes.\n")
    w("### Why the two differ\n")
    w(_why(res))
    w("## Definitions\n")
    w("- **Magnitude of oscillation** (the paper does not define it): over the analysis window (after the mean gap "
      "has settled), on the simulated rig's true gap (`true_gap_m`, without the probes' noise and runout): "
      "*peak-to-peak* max(h) - min(h) (**the headline**: the motion alone, whatever the mean gap), and the *largest "
      "deviation from the set point* max |h - h_sp|, which also counts the mean gap's offset.\n"
      "- **Mean friction power loss**: N_FR = M_FR w from the film (`power_loss_W`), sampled at 100 Hz over the "
      "analysis window and averaged, as the paper does.\n"
      "- **THB** (passive): `control.mode = \"passive\"`, the configuration's constant valve voltage "
      "(`control.passive_valve_voltage_V`), i.e. a constant supply pressure; it starts at rest at that pressure. "
      "**ATHB**: the PID on the gap error; it starts at rest at its set point. Its valve voltage being constant, "
      "the THB runs at 2 kHz (the loop rate only sets where the plant's substeps end).\n"
      "- **Load**: F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D with w = 500 rad/s: 8 Hz and 24 Hz "
      "components of A_D/2 on a mean of -A_D (towards the bearing, like the weight), between -2 A_D and 0.\n")
    w("## Assumptions the paper leaves open (paper profile)\n")
    w(f"1. **Valve gain** {op['valve_gain_Pa_per_V'] / 1e3:g} kPa/V, identified from the claims by `rigctl study "
      "identify` (the 85 % pins it); the gains 7.5 / 15 / 0.05 read per millimetre of gap error. The loop sees only "
      "their product: gains x 0.5 / x 2 below are also valve gain x 0.5 / x 2.")
    w(f"2. **Loop rate** {op['rate_hz'] / 1e3:g} kHz: the paper's equations are continuous; the claims only bound "
      "the rate from below (a 2 kHz PID cannot reach them).")
    w(f"3. **Set point** {op['set_point_m'] * 1e6:.1f} um, identified (the 42 % pins it).")
    w(f"4. **Passive supply pressure** {op['passive_supply_pressure_Pa'] / 1e3:.2f} kPa: the claims do not decide "
      "it; kept where the THB floats the unloaded rotor near 99 um.")
    w("5. **Taper fraction, cavitation, chamber force**: as in config/paper.toml (half of each pad tapered, "
      "Reynolds condition, the chamber's pi R_in^2 p_s on the disk); the claims do not decide the taper.")
    w("6. Not from the paper: clamping anti-windup, valve 0..10 V, sensor 1 as the gap signal, seed 0.\n")
    if plan["skipped_labels"]:
        w("**Skipped in this run** (run without `--quick` for them): "
          + ", ".join(plan["skipped_labels"]) + ".\n")
    a = plan["sensitivity_amplitude_N"]
    w(f"### Sensitivity at A_D = {a:g} N (paper profile)\n")
    w("| variant | THB mean gap, um | ATHB mean gap, um | THB p-p, um | ATHB p-p, um | oscillation, ATHB vs THB | "
      "THB power, W | ATHB power, W | power, ATHB vs THB |")
    w("|---|---|---|---|---|---|---|---|---|")
    for r in res["sensitivity"]:
        w(f"| {r['label']} | {r['passive_gap_mean_um']:.1f} | {r['active_gap_mean_um']:.1f} | {r['passive_pp_um']:.1f} | "
          f"{r['active_pp_um']:.1f} | {less_more(r['oscillation_reduction_pp'])} | {r['passive_power_W']:.2f} | "
          f"{r['active_power_W']:.2f} | {less_more(r['power_reduction'])} |")
    w("")
    w("## Files\n")
    w("- `pressure.png`, `temperature.png`: Fig. 4, the film at the set point gap and the passive supply pressure.\n"
      "- `fig7_trajectories.png` / `.csv` (paper profile), `fig7_trajectories_rig.png` / `.csv`: Fig. 7, true gap vs "
      "time per A_D, THB and ATHB, with a zoom on the last 0.5 s (CSV at 1 kHz, um).\n"
      "- `fig8_comparison.png` (paper profile), `fig8_comparison_rig.png`, `fig8_comparison.csv` (both): Fig. 8, "
      "bars of THB and ATHB per A_D, magnitude of oscillation and mean power loss.\n"
      "- `sensitivity.csv`, `results.json` (every figure of every case), `runs/<case>/`: the recorded runs "
      "(`rigctl replay`, `rigctl.data.runs.open_run`).\n")
    p = out / "report.md"
    p.write_text("\n".join(L) + "\n")
    return p


def _why(res: dict[str, Any]) -> str:
    """What makes the paper profile and the rig differ, from this run's numbers."""
    i = AMPLITUDES_N.index(res["plan"]["sensitivity_amplitude_N"])
    P, A = res["main"]["passive"][i], res["main"]["active"][i]
    rP, rA = res["rig"]["main"]["passive"][i], res["rig"]["main"]["active"][i]
    op, rop = res["operating_point"], res["rig_operating_point"]
    lines = [
        f"- **At A_D = {AMPLITUDES_N[i]:g} N** the paper profile's ATHB oscillates {A['pp_m'] * 1e6:.1f} um "
        f"peak-to-peak against its THB's {P['pp_m'] * 1e6:.1f} um ({less_more(1 - A['pp_m'] / P['pp_m'])}); the "
        f"realizable rig's ATHB {rA['pp_m'] * 1e6:.1f} um against {rP['pp_m'] * 1e6:.1f} um "
        f"({less_more(1 - rA['pp_m'] / rP['pp_m'])}).",
        _loop_line(op, rop),
        f"- **The power loss** follows the mean gap (about as 1/h): the ATHB holds its set point "
        f"({A['gap_mean_m'] * 1e6:.1f} um in the paper profile, {rA['gap_mean_m'] * 1e6:.1f} um on the rig) while the THB "
        f"sinks under the mean load to {P['gap_mean_m'] * 1e6:.1f} um; the reduction is set by how far apart the two "
        "mean gaps are, i.e. by the set point and the THB's pressure.",
    ]
    return "\n".join(lines) + "\n"


def _loop_line(op: dict[str, Any], rop: dict[str, Any]) -> str:
    """Why the two loops reject the load differently."""
    gain = op["valve_gain_Pa_per_V"] * op["gains"][0] / 1e6
    head = (f"- **The loop.** The paper profile's PID has K_sv x Kp = {gain:.3g} kPa per um of gap error: with the "
            "5 ms servovalve only a high loop gain rejects the load's 8 and 24 Hz components, and such a gain needs "
            "a fast, clean loop (a PID sampled at 2 kHz is unstable from about 100 kPa/V even on noise-free probes: "
            "`rigctl study identify`'s map of valve gain x loop rate, docs/study.md).")
    if rop["law"] == "pid":
        rgain = rop["valve_gain_Pa_per_V"] * rop["gains"][0] / 1e6
        return head + (f" The realizable rig runs the same PID at {rop['rate_hz'] / 1e3:g} kHz with "
                       f"K_sv x Kp = {rgain:.3g} kPa/um, a weak loop.")
    return head + (f" The realizable rig runs its own {rop['law']} law at {rop['rate_hz'] / 1e3:g} kHz "
                   "(docs/control.md), designed for its loop rate and noisy probes.")
