"""``report.md`` of the paper study: the headline beside the paper's, the claims, the
definitions, every assumption the paper leaves open and its effect."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

from rigctl.studies.paper.plan import (AMPLITUDES_N, NEARLY_CONSTANT, REPRODUCED_WITHIN, SENSITIVITY_AMPLITUDE_N,
                                       Variant)


def pct(x: float) -> str:
    """A reduction (fraction) as signed percent, or n/a."""
    return f"{100 * x:+.0f} %" if math.isfinite(x) else "n/a"


def write_report(res: dict[str, Any], skipped: Sequence[Variant], out: Path) -> Path:
    """report.md: headline next to the paper's, definitions, claims, assumptions, sensitivity."""
    h, main, op, plan = res["headline"], res["main"], res["operating_point"], res["plan"]
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    L: list[str] = []
    w = L.append
    w("# The paper study: THB vs ATHB on the simulated rig\n")
    w(f"{'Quick run (coarse film grid, small table, short runs: figures indicative only)' if plan['quick'] else 'Full run'}: "
      f"{plan['duration_s']:g} s per case on the virtual clock, analysis window the last {plan['window_s']:g} s; "
      f"configuration `{plan['config']}`" + (f" with `{' '.join(plan['overrides'])}`" if plan["overrides"] else "")
      + f"; {len(res['cases'])} cases ({res['resumed_cases']} resumed); {res['elapsed_s']:.0f} s in all.\n")
    w("## Headline\n")
    w("Reductions are 1 - ATHB / THB at each A_D (positive: the active bearing has less).\n")
    w("| figure | paper | this model | per A_D = 25 / 35 / 50 / 75 N |")
    w("|---|---|---|---|")
    w(f"| oscillation (peak-to-peak), best over A_D | up to 85 % | {pct(h['oscillation_reduction_max'])} | "
      + " / ".join(pct(x) for x in h["oscillation_reduction_pp"]) + " |")
    w(f"| oscillation (largest deviation from the set point), best | up to 85 % | "
      f"{pct(h['oscillation_reduction_maxdev_max'])} | " + " / ".join(pct(x) for x in h["oscillation_reduction_maxdev"]) + " |")
    w(f"| friction power loss, mean over A_D | 42 % | {pct(h['power_reduction_mean'])} | "
      + " / ".join(pct(x) for x in h["power_reduction"]) + " |")
    w("| oscillation vs a THB sized for the mean load | - | | "
      + " / ".join(pct(x) for x in h["oscillation_reduction_pp_vs_mean_load_passive"]) + " |")
    w("| power loss vs a THB sized for the mean load | - | | "
      + " / ".join(pct(x) for x in h["power_reduction_vs_mean_load_passive"]) + " |")
    w("")
    w("Per bearing (analysis window; true gap of the simulated rig):\n")
    w("| A_D, N | bearing | mean gap, um | peak-to-peak, um | max \\|h - h_sp\\|, um | power loss, W | mean p_s, kPa | safety trip |")
    w("|---|---|---|---|---|---|---|---|")
    for rows, name in ((P, "THB"), (A, "ATHB"), (M, "THB, mean load")):
        for r in rows:
            w(f"| {r['amplitude_N']:g} | {name} | {r['gap_mean_m'] * 1e6:.1f} | {r['pp_m'] * 1e6:.1f} | "
              f"{r['maxdev_m'] * 1e6:.1f} | {r['power_mean_W']:.2f} | {r['supply_pressure_mean_Pa'] / 1e3:.2f} | "
              f"{'yes' if r['tripped'] else 'no'} |")
    w("")
    w("## The paper's claims\n")
    w("| claim | this model | verdict |")
    w("|---|---|---|")
    for c in res["claims"]:
        w(f"| {c['claim']} | {c['measured']} | {c['verdict']} |")
    w("")
    w(f"Verdicts: a reduction is *reproduced* within {100 * REPRODUCED_WITHIN:.0f} percentage points of the "
      f"paper's; *nearly constant* means a spread (max - min) / mean below {100 * NEARLY_CONSTANT:.0f} %; "
      "*grows* means strictly increasing over the four amplitudes.\n")
    w("### Why\n")
    w(_why(res))
    w("## Definitions\n")
    w(f"- **Magnitude of oscillation** (the paper does not define it). Two measures over the analysis window "
      f"(the last {plan['window_s']:g} s, after the mean gap has settled), on the simulated rig's true gap "
      "(`true_gap_m`, without the probes' noise and the 1 um runout):\n"
      "  - *peak-to-peak*: max(h) - min(h). **The headline uses this one**: it measures the motion alone, "
      "whatever the mean gap, which is what \"stability of motion\" asks; a bearing whose mean gap sinks is "
      "not counted as oscillating more for that.\n"
      "  - *largest deviation from the set point*: max |h - h_sp|. It also counts the mean gap's offset, the "
      "paper's \"as close to the set point as possible\"; the passive bearing's sinking mean shows up here.\n"
      "- **Mean friction power loss**: N_FR = M_FR w from the film (`power_loss_W`), sampled at 100 Hz "
      "(every 20th tick of the 2 kHz loop) over the analysis window and averaged, as the paper does.\n"
      "- **THB** (passive): `control.mode = \"passive\"`, a constant valve voltage, i.e. a constant supply "
      "pressure. **ATHB**: the PID on the gap error with the paper's gains.\n"
      "- **Load**: F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D with w = 500 rad/s: 8 Hz and 24 Hz "
      "components of A_D/2 each on a mean of -A_D (towards the bearing, like the weight), between -2 A_D and 0.\n")
    w("## Assumptions the paper leaves open, and their effect\n")
    w(f"Each is varied one at a time at A_D = {SENSITIVITY_AMPLITUDE_N:g} N; the table below gives the figures.\n")
    w(f"1. **Gain units and valve gain.** The gains 7.5 / 15 / 0.05 are read per millimetre of gap error "
      f"(V/mm, V/(mm s), V s/mm) with a servovalve of {op['valve_gain_Pa_per_V'] / 1e3:g} kPa/V "
      "(docs/control.md: stable with 13 dB gain margin; per micrometre no valve gain that carries the load is "
      "stable). Only the product of gain and valve gain matters to the loop, so gains x 0.5 / x 2 are also "
      "valve gain x 0.5 / x 2 (the passive bearing is unchanged: its pressure is set directly).")
    w("2. **Taper fraction.** The paper gives the taper angle (0.25 deg) but not how much of each pad it "
      "covers: 0.5 here; 0.3 and 0.7 probed.")
    w("3. **Cavitation model.** Reynolds (negative gauge pressures clipped at 0) here; full film probed.")
    w(f"4. **Set point.** {op['set_point_m'] * 1e6:g} um, where the unloaded rotor floats at the passive "
      "supply pressure; +-10 um probed (the passive pressure follows: it floats the rotor at the new set point).")
    w(f"5. **Passive supply pressure.** {op['passive_supply_pressure_Pa'] / 1e3:.2f} kPa "
      f"({op['passive_valve_voltage_V']:.3f} V): the pressure at which the rotor rests at the set point under "
      "its weight (F(0) = 0), so both bearings start at the same operating point and the THB sinks under the "
      "mean load. Probed: -30 % / +30 %, and a THB sized for the mean load (resting at the set point under "
      "m g + A_D, at every A_D: the table above).")
    w("6. **Chamber force.** The paper's load capacity R_Y integrates the pressure over the pads; the central "
      "feeding chamber's pi R_in^2 p_s also pushes on the disk. Included here (`sim.chamber_force = true`); "
      "excluded probed (the passive pressure then rises to float the rotor at the set point).")
    w("7. Not from the paper, fixed here: 2 kHz loop, 1 ms derivative filter, clamping anti-windup, valve "
      "0..10 V, sensor 1 as the gap signal, 0.1 um probe noise and 1 um runout, 16-bit ADC, seed 0.\n")
    if skipped:
        w("**Skipped in this run** (each needs a film table of its own; run without `--quick`): "
          + ", ".join(v.label for v in skipped) + ".\n")
    w(f"### Sensitivity at A_D = {SENSITIVITY_AMPLITUDE_N:g} N\n")
    w("| variant | THB mean gap, um | ATHB mean gap, um | THB p-p, um | ATHB p-p, um | osc. reduction (p-p) | "
      "osc. reduction (max dev) | THB power, W | ATHB power, W | power reduction | ATHB valve at a limit |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in res["sensitivity"]:
        w(f"| {r['label']} | {r['passive_gap_mean_um']:.1f} | {r['active_gap_mean_um']:.1f} | {r['passive_pp_um']:.1f} | "
          f"{r['active_pp_um']:.1f} | {pct(r['oscillation_reduction_pp'])} | {pct(r['oscillation_reduction_maxdev'])} | "
          f"{r['passive_power_W']:.2f} | {r['active_power_W']:.2f} | {pct(r['power_reduction'])} | "
          f"{100 * r['active_valve_saturated_fraction']:.0f} % |")
    w("")
    w(_sensitivity_text(res["sensitivity"]))
    w("## Files\n")
    w("- `pressure.png`, `temperature.png`: Fig. 4, the film at the set point gap and the passive supply pressure.\n"
      "- `fig7_trajectories.png` / `.csv`: Fig. 7, true gap vs time per A_D, THB and ATHB (CSV at 1 kHz, um).\n"
      "- `fig8_comparison.png` / `.csv`: Fig. 8, magnitude of oscillation (both measures) and mean power loss vs A_D.\n"
      "- `sensitivity.csv`, `results.json` (every figure of every case), `runs/<case>/`: the recorded runs "
      "(`rigctl replay`, `rigctl.data.runs.open_run`).\n")
    p = out / "report.md"
    p.write_text("\n".join(L) + "\n")
    return p


def _why(res: dict[str, Any]) -> str:
    """The physics behind the verdicts, with this run's numbers."""
    h, main = res["headline"], res["main"]
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    i = AMPLITUDES_N.index(SENSITIVITY_AMPLITUDE_N)
    sens = {r["variant"]: r for r in res["sensitivity"]}
    # The headings follow this run's verdicts (claims 0: oscillation, 3: power loss).
    v_osc, v_pow = res["claims"][0]["verdict"], res["claims"][3]["verdict"]
    lines = [
        f"- **The active bearing holds its set point; the passive one sinks.** The ATHB's mean gap stays at "
        f"{A[i]['gap_mean_m'] * 1e6:.1f} um at A_D = 50 N by raising the mean supply pressure to "
        f"{A[i]['supply_pressure_mean_Pa'] / 1e3:.1f} kPa; the THB at constant "
        f"{P[i]['supply_pressure_mean_Pa'] / 1e3:.1f} kPa sinks to {P[i]['gap_mean_m'] * 1e6:.1f} um under the mean "
        f"load -A_D (from {P[0]['gap_mean_m'] * 1e6:.1f} um at 25 N to {P[-1]['gap_mean_m'] * 1e6:.1f} um at 75 N).",
        f"- **Power loss: {v_pow}.** Friction goes as 1/h: the ATHB's larger gap costs less "
        f"({A[0]['power_mean_W']:.1f}..{A[-1]['power_mean_W']:.1f} W against the THB's "
        f"{P[0]['power_mean_W']:.1f}..{P[-1]['power_mean_W']:.1f} W), nearly constant because its gap is. The "
        f"reduction ({pct(h['power_reduction'][0])} at 25 N to {pct(h['power_reduction'][-1])} at 75 N) is set by "
        "how far the THB sinks, i.e. by the passive supply pressure assumed; against a THB sized for the mean load "
        f"(about the same mean gap) the power reduction is {_by_ad(h['power_reduction_vs_mean_load_passive'], M)}.",
        f"- **Oscillation: {v_osc}.** The film is much softer at the ATHB's gap than at the sunk THB's "
        "(K grows roughly as 1/h^3, and the squeeze damping likewise), and the loop cannot make up for it at the "
        "load's frequencies: with the valve's 32 Hz corner (T_sv = 5 ms) the PID rejects only about 30 % of the "
        "8 Hz and 24 Hz components (sensitivity 0.72 / 0.70, docs/control.md). So the ATHB oscillates "
        f"{'more' if A[i]['pp_m'] > P[i]['pp_m'] else 'less'} than the THB ({A[i]['pp_m'] * 1e6:.0f} against "
        f"{P[i]['pp_m'] * 1e6:.0f} um peak-to-peak at 50 N), and grows with A_D "
        f"({A[0]['pp_m'] * 1e6:.0f} to {A[-1]['pp_m'] * 1e6:.0f} um). Where the load lifts off (F -> 0) the "
        "larger supply pressure the ATHB needs for the mean load pushes the rotor far up.",
        f"- **Against a THB sized for the mean load** (resting at the set point under m g + A_D, so at about the "
        f"ATHB's mean gap) the reduction of the peak-to-peak is {_by_ad(h['oscillation_reduction_pp_vs_mean_load_passive'], M)}: "
        "there the loop's rejection of the load shows, and the THB's larger constant pressure makes it "
        "float high and loose whenever the load releases.",
    ]
    if any(m["tripped"] for m in M):
        lines.append(
            "- A THB sized for the mean load does not survive the larger amplitudes: when F(t) returns to 0 its "
            "hydrostatic force alone exceeds the rotor's weight, the rotor lifts past the gap limit "
            "(`safety.max_gap_m`) and the rig trips to its safe state (marked n/a). The ATHB avoids this by "
            "lowering the pressure as the gap opens.")
    g2 = sens.get("gains_x2")
    if g2:
        lines.append(f"- Doubling the gains (or the valve gain) gives {pct(g2['oscillation_reduction_pp'])} "
                     f"(p-p) at 50 N: more gain helps a little; the valve's lag, not the gains, bounds it.")
    lines.append("- 85 % less oscillation would need the loop to cancel most of the 8 and 24 Hz load, i.e. far "
                 "more servo bandwidth than a first-order valve with T_sv = 5 ms gives; and the comparison "
                 "depends on the THB's pressure, which the paper does not give (docs/study.md has what a faster "
                 "valve does: `--set sim.valve_time_constant_s=...`).\n")
    return "\n".join(lines) + "\n"


def _by_ad(values: Sequence[float], rows: Sequence[dict]) -> str:
    """'x at 25 N, y at 35 N, ...' with tripped runs as n/a."""
    return ", ".join(f"{'n/a (tripped)' if r['tripped'] else pct(v)} at {a:g} N"
                     for v, r, a in zip(values, rows, AMPLITUDES_N))


def _sensitivity_text(rows: list[dict]) -> str:
    """One line per assumption: how far it moves the headline reductions at 50 N."""
    base = rows[0]
    groups: dict[str, list[dict]] = {}
    for r in rows[1:]:
        groups.setdefault(r["group"], []).append(r)
    out = [f"Baseline at 50 N: oscillation reduction {pct(base['oscillation_reduction_pp'])} (p-p), "
           f"power reduction {pct(base['power_reduction'])}. Change under each assumption "
           "(percentage points of the reduction):\n"]
    for g, rs in groups.items():
        parts = [f"{r['label']}: oscillation {100 * (r['oscillation_reduction_pp'] - base['oscillation_reduction_pp']):+.0f}, "
                 f"power {100 * (r['power_reduction'] - base['power_reduction']):+.0f}" for r in rs]
        out.append(f"- **{g}**: " + "; ".join(parts))
    return "\n".join(out) + "\n"
