"""The paper study's results: reductions of the active bearing against the passive one (worded
"x % less" or "x % more"), the paper's claims with a verdict each, the identification's
objective on the runs, and the sensitivity rows."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from rigctl.studies.paper.claims import PAPER_CLAIMS, measured, objective, residuals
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


def less_more(x: float) -> str:
    """A reduction in words that cannot be misread: ``85 % less`` or ``184 % more``."""
    if not math.isfinite(x):
        return "n/a (tripped)"
    return f"{100 * x:.0f} % less" if x >= 0 else f"{-100 * x:.0f} % more"


def _spread(values: Sequence[float]) -> float:
    """(max - min) / mean."""
    a = np.asarray(values, float)
    return float((a.max() - a.min()) / a.mean())


def _increasing(values: Sequence[float]) -> bool:
    return all(b > a for a, b in zip(values, values[1:]))


def headline(main: dict[str, list[dict]]) -> dict[str, Any]:
    """Reductions per A_D (pp, maxdev, power) and the headline figures (positive: the ATHB has less)."""
    P, A, M = main["passive"], main["active"], main["passive_mean_load"]
    red_pp = [run_reduction(p, a, "pp_m") for p, a in zip(P, A)]
    red_dev = [run_reduction(p, a, "maxdev_m") for p, a in zip(P, A)]
    red_pw = [run_reduction(p, a, "power_mean_W") for p, a in zip(P, A)]

    def best(v: list[float]) -> float:
        return float(np.nanmax(v)) if np.any(np.isfinite(v)) else float("nan")

    return {
        "amplitudes_N": list(AMPLITUDES_N),
        "oscillation_reduction_pp": red_pp,
        "oscillation_reduction_maxdev": red_dev,
        "power_reduction": red_pw,
        "oscillation_reduction_pp_vs_mean_load_passive": [run_reduction(p, a, "pp_m") for p, a in zip(M, A)],
        "power_reduction_vs_mean_load_passive": [run_reduction(p, a, "power_mean_W") for p, a in zip(M, A)],
        # "up to": the best over A_D, as the paper words it.
        "oscillation_reduction_max": best(red_pp),
        "oscillation_reduction_maxdev_max": best(red_dev),
        "power_reduction_mean": float(np.nanmean(red_pw)) if np.any(np.isfinite(red_pw)) else float("nan"),
        "power_reduction_max": best(red_pw),
        "mean_load_passive_tripped": [bool(m["tripped"]) for m in M],
        "paper_oscillation_reduction": PAPER_OSCILLATION_REDUCTION,
        "paper_power_reduction": PAPER_POWER_REDUCTION,
        "spread_active_pp": _spread([a["pp_m"] for a in A]),
        "spread_passive_pp": _spread([p["pp_m"] for p in P]),
        "spread_active_power": _spread([a["power_mean_W"] for a in A]),
        "spread_passive_power": _spread([p["power_mean_W"] for p in P]),
    }


def verdict(measured_value: float, paper: float) -> str:
    """``reproduced`` within REPRODUCED_WITHIN of the paper's figure."""
    if abs(measured_value - paper) <= REPRODUCED_WITHIN:
        return "reproduced"
    if measured_value > 0 and paper > 0:
        return "partly (same direction, other size)"
    return "not reproduced"


def claims(main: dict[str, list[dict]], h: dict[str, Any], sp: float) -> list[dict[str, str]]:
    """Each claim of the paper's section III with what the model gives and a verdict."""
    P, A = main["passive"], main["active"]
    pp = [r["pp_m"] * 1e6 for r in P], [r["pp_m"] * 1e6 for r in A]
    pw = [r["power_mean_W"] for r in P], [r["power_mean_W"] for r in A]
    mean_dev = max(abs(a["gap_mean_m"] - sp) for a in A) * 1e6

    def nums(v: Sequence[float], f: str = ".1f") -> str:
        return " / ".join(format(x, f) for x in v)

    def words(v: Sequence[float]) -> str:
        return " / ".join(less_more(x) for x in v)

    return [
        {"claim": "up to 85 % less oscillation (ATHB vs THB)",
         "measured": f"peak-to-peak {words(h['oscillation_reduction_pp'])} at A_D = 25 / 35 / 50 / 75 N "
                     f"(best {less_more(h['oscillation_reduction_max'])})",
         "verdict": verdict(h["oscillation_reduction_max"], PAPER_OSCILLATION_REDUCTION)},
        {"claim": "the ATHB's oscillation is practically constant over A_D",
         "measured": f"ATHB {nums(pp[1])} um peak-to-peak (grows by {pp[1][-1] - pp[1][0]:.1f} um; the THB by "
                     f"{pp[0][-1] - pp[0][0]:.1f} um)",
         "verdict": "reproduced" if h["spread_active_pp"] < NEARLY_CONSTANT else
         ("partly (grows, far less than the THB's)" if pp[1][-1] - pp[1][0] < 0.5 * (pp[0][-1] - pp[0][0])
          else "not reproduced")},
        {"claim": "the THB's oscillation grows with A_D",
         "measured": f"THB {nums(pp[0])} um peak-to-peak", "verdict": "reproduced" if _increasing(pp[0]) else "not reproduced"},
        {"claim": "42 % less friction power loss",
         "measured": f"{words(h['power_reduction'])} (mean {less_more(h['power_reduction_mean'])})",
         "verdict": verdict(h["power_reduction_mean"], PAPER_POWER_REDUCTION)},
        {"claim": "the ATHB's power loss is constant over A_D",
         "measured": f"ATHB {nums(pw[1], '.2f')} W (spread {100 * h['spread_active_power']:.1f} %)",
         "verdict": "reproduced" if h["spread_active_power"] < NEARLY_CONSTANT else "not reproduced"},
        {"claim": "the THB's power loss grows with A_D",
         "measured": f"THB {nums(pw[0], '.2f')} W", "verdict": "reproduced" if _increasing(pw[0]) else "not reproduced"},
        {"claim": "the ATHB's position only slightly deviates from the set point",
         "measured": f"ATHB mean gap within {mean_dev:.2f} um of the set point; THB mean gap "
                     f"{nums([p['gap_mean_m'] * 1e6 for p in P])} um",
         "verdict": "reproduced (mean gap)" if mean_dev < 3.0 else "not reproduced"},
    ]


def claim_objective(main: dict[str, list[dict]]) -> dict[str, Any]:
    """The identification's objective J (:mod:`rigctl.studies.paper.claims`) on these runs."""
    def col(rows: list[dict], key: str) -> np.ndarray:
        return np.array([np.nan if r["tripped"] else r[key] for r in rows])

    P, A = main["passive"], main["active"]
    v = measured(col(P, "pp_m"), col(P, "power_mean_W"), col(A, "pp_m"), col(A, "power_mean_W"),
                 col(A, "valve_saturated_fraction"))
    r = residuals(v)
    return {"J": float(objective(r)), "values": {k: float(x) for k, x in v.items()},
            "residuals": {k: float(x) for k, x in r.items()},
            "tolerances": {c.key: c.tolerance for c in PAPER_CLAIMS}}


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
