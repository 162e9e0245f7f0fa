"""``rigctl analyse --plant`` and ``--measure``: the printed margins of a law from an identified
plant, and the sensitivity measured on the rig (the logic: :mod:`rigctl.studies.plant.margins`,
:mod:`rigctl.studies.plant.sensitivity`)."""
from __future__ import annotations

import math
from typing import Any

from rigctl.control.observer_loop import MARGIN_THRESHOLDS


def _db(v: float) -> str:
    return "inf" if math.isinf(v) else ("-" if not math.isfinite(v) else f"{v:.1f}")


def _ok(flag: bool) -> str:
    return "ok" if flag else "SHORT"


def loop_lines(m: dict[str, Any], rate_hz: float) -> list[str]:
    """A loop's margins against the thresholds, one per line."""
    t = MARGIN_THRESHOLDS
    lower = m.get("lower_gain_margin_dB", math.nan)
    dm, dmp = m["delay_margin_s"], m["delay_margin_periods"]
    peak = m["sensitivity_peak"]
    lines = [
        f"  stable                 {'yes' if m['stable'] else 'NO'} (largest pole |z| = {m['largest_pole_magnitude']:.4f})",
        f"  gain margin            {_db(m['gain_margin_dB']):>8s} dB at {m['phase_crossover_Hz']:.0f} Hz"
        f"      (>= {t['gain_margin_dB']:g} dB: {_ok(m['gain_margin_dB'] >= t['gain_margin_dB'])})",
    ]
    if math.isfinite(lower):
        lines.append(f"  lower gain margin      {lower:8.1f} dB at {m['lower_phase_crossover_Hz']:.0f} Hz"
                     f"      (<= -{t['gain_margin_dB']:g} dB: {_ok(lower <= -t['gain_margin_dB'])})")
    lines += [
        f"  phase margin           {m['phase_margin_deg']:8.1f} deg at {m['gain_crossover_Hz']:.0f} Hz"
        f"     (>= {t['phase_margin_deg']:g} deg: {_ok(m['phase_margin_deg'] >= t['phase_margin_deg'])})",
        f"  delay margin           {dm * 1e6:8.0f} us = {dmp:.2f} loop periods of {1e6 / rate_hz:.0f} us"
        f"   (>= {t['delay_margin_periods']:g}: {_ok(dmp >= t['delay_margin_periods'])})",
        f"  sensitivity peak       {peak:8.2f} = {20 * math.log10(peak):.1f} dB at {m['sensitivity_peak_Hz']:.0f} Hz: "
        f"ISO 14839-3 zone {m['zone']}   (<= {t['sensitivity_peak']:g}: {_ok(peak <= t['sensitivity_peak'])})",
    ]
    return lines


def format_plant_margins(r: dict[str, Any]) -> str:
    """``rigctl analyse --plant`` as printed."""
    p, se = r["plant"], r["standard_error"]

    def v(key: str, scale: float, unit: str, attr: str | None = None) -> str:
        err = se.get(key)
        return f"{p[attr or key] * scale:.5g}" + (f" +- {err * scale:.2g}" if err else "") + f" {unit}"

    lines = [f"plant file {r['plant_file']} (sha256 {r['plant_file_sha256'][:12]}...; identified on "
             f"{r['source'].get('backend', '?')}, run {r['source'].get('run', '?')})",
             f"  valve {v('valve_gain_Pa_per_V', 1e-3, 'kPa/V')}, T_sv {v('valve_time_constant_s', 1e3, 'ms')}, "
             f"dead time {v('valve_dead_time_s', 1e6, 'us')}",
             f"  film K {v('stiffness_N_per_m', 1e-6, 'N/um')}, B {v('damping_Ns_per_m', 1e-3, 'kN s/m')}, "
             f"G {v('force_per_Pa_m2', 1e3, 'mN/Pa')}; rotor {p['mass_kg']:g} kg; at {p['gap_m'] * 1e6:.2f} um",
             "", f"the law designed from it (effort {r['observer']['effort_Pa_per_um']:g} Pa/um, "
                 f"{r['loop_rate_hz']:g} Hz), around it:"]
    law = r["law"]
    lines += loop_lines(law, r["loop_rate_hz"])
    lines.append("  verdict: " + ("meets every threshold: a session runs it" if not law["shortfalls"] else
                                  "a session in active mode refuses it: " + "; ".join(law["shortfalls"])
                                  + " (control.observer.accept_low_margins = true runs it anyway)"))
    if r.get("nominal") is not None:
        lines += ["", "the law of the nominal model (the configuration without the plant file), around the "
                      "identified plant:"]
        lines += loop_lines(r["nominal"], r["loop_rate_hz"])
    elif r.get("nominal_unavailable"):
        lines += ["", f"(no nominal model to compare: {r['nominal_unavailable']})"]
    return "\n".join(lines)


def format_measurement(r: dict[str, Any]) -> str:
    """``rigctl analyse --measure`` as printed."""
    lines = [f"sensitivity measured at the valve input ({r['lines']} lines {r['frequencies_Hz'][0]:.3g} .. "
             f"{r['frequencies_Hz'][-1]:.4g} Hz, {r['realizations']} realizations; the law's model: {r['model']})",
             f"  measured peak          {r['peak']:8.2f} = {r['peak_dB']:.1f} dB at {r['peak_Hz']:.0f} Hz: "
             f"ISO 14839-3 zone {r['zone']}",
             f"  predicted (its model)  {r['predicted_peak']:8.2f} = {20 * math.log10(r['predicted_peak']):.1f} dB "
             f"at {r['predicted_peak_Hz']:.0f} Hz: zone {r['predicted_zone']} (at the excited lines: "
             f"{r['predicted_at_lines_peak']:.2f})",
             "  zones: A below 3 (9.5 dB), B below 4 (12 dB), C below 5 (14 dB), D above",
             f"run: {r['run']}"]
    return "\n".join(lines)
