"""The paper study's results: reductions of the active bearing against the passive one, the
paper's claims with a verdict each, and the sensitivity rows."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from rigctl.studies.paper.plan import (AMPLITUDES_N, NEARLY_CONSTANT, PAPER_OSCILLATION_REDUCTION,
                                       PAPER_POWER_REDUCTION, REPRODUCED_WITHIN, SENSITIVITY_AMPLITUDE_N, Variant)


def reduction(passive: float, active: float) -> float:
    """1 - active / passive (positive: the active bearing has less)."""
    return 1.0 - active / passive if passive else math.nan


def run_reduction(p: dict[str, Any], a: dict[str, Any], key: str) -> float:
    """The reduction of figure ``key`` of run ``a`` against ``p``; NaN if either tripped."""
    if p.get("tripped") or a.get("tripped"):
        return math.nan
    return reduction(p[key], a[key])


def _spread(values: Sequence[float]) -> float:
    """(max - min) / mean."""
    a = np.asarray(values, float)
    return float((a.max() - a.min()) / a.mean())


def _increasing(values: Sequence[float]) -> bool:
    return all(b > a for a, b in zip(values, values[1:]))


def headline(main: dict[str, list[dict]]) -> dict[str, Any]:
    """Reductions per A_D (pp, maxdev, power) and the headline figures."""
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    red_pp = [run_reduction(p, a, "pp_m") for p, a in zip(P, A)]
    red_dev = [run_reduction(p, a, "maxdev_m") for p, a in zip(P, A)]
    red_pw = [run_reduction(p, a, "power_mean_W") for p, a in zip(P, A)]
    red_pp_m = [run_reduction(p, a, "pp_m") for p, a in zip(M, A)]
    red_pw_m = [run_reduction(p, a, "power_mean_W") for p, a in zip(M, A)]
    return {
        "amplitudes_N": list(AMPLITUDES_N),
        "oscillation_reduction_pp": red_pp,
        "oscillation_reduction_maxdev": red_dev,
        "power_reduction": red_pw,
        "oscillation_reduction_pp_vs_mean_load_passive": red_pp_m,
        "power_reduction_vs_mean_load_passive": red_pw_m,
        # "up to": the best over A_D, as the paper words it.
        "oscillation_reduction_max": float(np.nanmax(red_pp)),
        "oscillation_reduction_maxdev_max": float(np.nanmax(red_dev)),
        "power_reduction_mean": float(np.nanmean(red_pw)),
        "power_reduction_max": float(np.nanmax(red_pw)),
        "mean_load_passive_tripped": [bool(m["tripped"]) for m in M],
        "paper_oscillation_reduction": PAPER_OSCILLATION_REDUCTION,
        "paper_power_reduction": PAPER_POWER_REDUCTION,
        "spread_active_pp": _spread([a["pp_m"] for a in A]),
        "spread_passive_pp": _spread([p["pp_m"] for p in P]),
        "spread_active_power": _spread([a["power_mean_W"] for a in A]),
        "spread_passive_power": _spread([p["power_mean_W"] for p in P]),
    }


def _verdict(measured: float, paper: float) -> str:
    if abs(measured - paper) <= REPRODUCED_WITHIN:
        return "reproduced"
    if measured > 0 and paper > 0:
        return "partly (same direction, other size)"
    return "not reproduced"


def claims(main: dict[str, list[dict]], h: dict[str, Any], sp: float) -> list[dict[str, str]]:
    """Each claim of the paper's section III with what the model gives and a verdict."""
    P, A = main["passive"], main["active"]
    pp = lambda rows: [r["pp_m"] * 1e6 for r in rows]  # noqa: E731
    pw = lambda rows: [r["power_mean_W"] for r in rows]  # noqa: E731
    mean_dev = max(abs(a["gap_mean_m"] - sp) for a in A) * 1e6
    out = []

    def add(claim: str, measured: str, verdict: str) -> None:
        out.append({"claim": claim, "measured": measured, "verdict": verdict})

    def nums(v: Sequence[float], fmt: str = ".1f") -> str:
        return ", ".join(format(x, fmt) for x in v)

    add("up to 85 % less oscillation (ATHB vs THB)",
        f"peak-to-peak reduction {nums([100 * x for x in h['oscillation_reduction_pp']], '.0f')} % "
        f"at A_D = 25/35/50/75 N (best {100 * h['oscillation_reduction_max']:.0f} %); largest deviation "
        f"from the set point {nums([100 * x for x in h['oscillation_reduction_maxdev']], '.0f')} %",
        _verdict(h["oscillation_reduction_max"], PAPER_OSCILLATION_REDUCTION))
    add("the ATHB's oscillation is nearly constant over A_D",
        f"ATHB peak-to-peak {nums(pp(A))} um (spread {100 * h['spread_active_pp']:.0f} %)",
        "reproduced" if h["spread_active_pp"] < NEARLY_CONSTANT else "not reproduced")
    add("the THB's oscillation grows with A_D",
        f"THB peak-to-peak {nums(pp(P))} um", "reproduced" if _increasing(pp(P)) else "not reproduced")
    add("42 % less friction power loss",
        f"reduction {nums([100 * x for x in h['power_reduction']], '.0f')} % (mean {100 * h['power_reduction_mean']:.0f} %)",
        _verdict(h["power_reduction_mean"], PAPER_POWER_REDUCTION))
    add("the ATHB's power loss is constant over A_D",
        f"ATHB {nums(pw(A), '.2f')} W (spread {100 * h['spread_active_power']:.0f} %)",
        "reproduced" if h["spread_active_power"] < NEARLY_CONSTANT else "not reproduced")
    add("the THB's power loss grows with A_D",
        f"THB {nums(pw(P), '.2f')} W", "reproduced" if _increasing(pw(P)) else "not reproduced")
    add("the ATHB's position only slightly deviates from the set point",
        f"ATHB mean gap within {mean_dev:.2f} um of the set point; THB mean gap "
        f"{nums([p['gap_mean_m'] * 1e6 for p in P])} um",
        "reproduced (mean gap)" if mean_dev < 3.0 else "not reproduced")
    return out


def sensitivity(figures: dict[str, dict], run_variants: Sequence[Variant]) -> list[dict[str, Any]]:
    """Figures at the sensitivity amplitude per variant (a bearing the variant leaves
    alone is the baseline's)."""
    a = f"A{SENSITIVITY_AMPLITUDE_N:g}"
    rows = []
    for key, group, label, modes in [("baseline", "baseline", "baseline", ())] + [
            (v.key, v.group, v.label, v.modes) for v in run_variants]:
        p = figures[f"{key}_passive_{a}"] if "passive" in modes else figures[f"passive_{a}"]
        ac = figures[f"{key}_active_{a}"] if "active" in modes else figures[f"active_{a}"]
        rows.append({
            "variant": key, "group": group, "label": label,
            "passive_gap_mean_um": p["gap_mean_m"] * 1e6, "active_gap_mean_um": ac["gap_mean_m"] * 1e6,
            "passive_pp_um": p["pp_m"] * 1e6, "active_pp_um": ac["pp_m"] * 1e6,
            "passive_maxdev_um": p["maxdev_m"] * 1e6, "active_maxdev_um": ac["maxdev_m"] * 1e6,
            "passive_power_W": p["power_mean_W"], "active_power_W": ac["power_mean_W"],
            "passive_pressure_kPa": p["supply_pressure_mean_Pa"] / 1e3,
            "active_pressure_kPa": ac["supply_pressure_mean_Pa"] / 1e3,
            "oscillation_reduction_pp": run_reduction(p, ac, "pp_m"),
            "oscillation_reduction_maxdev": run_reduction(p, ac, "maxdev_m"),
            "power_reduction": run_reduction(p, ac, "power_mean_W"),
            "tripped": bool(p["tripped"] or ac["tripped"]),
            "active_valve_saturated_fraction": ac["valve_saturated_fraction"],
        })
    return rows
