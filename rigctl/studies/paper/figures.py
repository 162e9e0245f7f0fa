"""The paper study's figures (Figs. 4, 7, 8) and CSV files.

Drawn on :class:`matplotlib.figure.Figure` directly: no pyplot state, no GUI backend.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from model import Problem, solve
from rigctl.studies.paper.plan import AMPLITUDES_N, Plan
from rigctl.studies.plots import film_maps


def fig4(cfg: Any, set_point_m: float, p_s: float, out: Path) -> list[Path]:
    """Fig. 4: pressure and temperature maps at the set point gap and its supply pressure."""
    pr = Problem.from_config(cfg.model_part())
    res = solve(pr, film_thickness_m=set_point_m, supply_pressure_Pa=p_s, thermal=True)
    return film_maps(pr, res, out)


def fig7(t: np.ndarray | None, traj: dict[str, np.ndarray], sp: float, plan: Plan, out: Path) -> list[Path]:
    """Fig. 7: the rotor's trajectories (true gap vs time) per A_D, passive and active."""
    assert t is not None
    csv = out / "fig7_trajectories.csv"
    names = [f"{m}_A{a:g}" for a in AMPLITUDES_N for m in ("passive", "active")]
    n = min(len(t), *(len(traj[k]) for k in names))
    cols = [t[:n]] + [traj[k][:n] * 1e6 for k in names]
    header = "t_s," + ",".join(f"{k}_gap_um" for k in names)
    np.savetxt(csv, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.6g")
    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(2, 2, sharex=True, sharey=True)
    for ax, a, letter in zip(axes.flat, AMPLITUDES_N, "abcd"):
        ax.plot(t[:n], traj[f"passive_A{a:g}"][:n] * 1e6, lw=0.6, color="tab:red", label="THB (passive)")
        ax.plot(t[:n], traj[f"active_A{a:g}"][:n] * 1e6, lw=0.6, color="tab:blue", label="ATHB (active, PID)")
        ax.axhline(sp * 1e6, color="k", ls="--", lw=0.8, label="set point")
        ax.axvspan(plan.duration_s - plan.window_s, plan.duration_s, color="0.9", zorder=-1)
        ax.set_title(f"{letter}) A_D = {a:g} N", fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time, s")
    for ax in axes[:, 0]:
        ax.set_ylabel("axial gap h, um")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Rotor trajectories under F(t) (grey: analysis window)", fontsize=11)
    fig.tight_layout()
    png = out / "fig7_trajectories.png"
    fig.savefig(png, dpi=110)
    return [png, csv]


_FIG8_COLS = ("amplitude_N", "bearing", "gap_mean_um", "pp_um", "maxdev_um", "std_um", "power_mean_W",
              "supply_pressure_mean_kPa", "valve_saturated_fraction", "tripped")


def fig8(main: dict[str, list[dict]], out: Path) -> list[Path]:
    """Fig. 8: magnitude of oscillation and mean power loss vs A_D, passive and active."""
    csv = out / "fig8_comparison.csv"
    lines = [",".join(_FIG8_COLS)]
    labels = {"passive": "THB", "active": "ATHB", "passive_mean_load": "THB_mean_load"}
    for key, rows in main.items():
        for r in rows:
            lines.append(",".join(str(x) for x in (
                f"{r['amplitude_N']:g}", labels[key], f"{r['gap_mean_m'] * 1e6:.3f}", f"{r['pp_m'] * 1e6:.3f}",
                f"{r['maxdev_m'] * 1e6:.3f}", f"{r['std_m'] * 1e6:.3f}", f"{r['power_mean_W']:.4f}",
                f"{r['supply_pressure_mean_Pa'] / 1e3:.4f}", f"{r['valve_saturated_fraction']:.4f}",
                int(r["tripped"]))))
    csv.write_text("\n".join(lines) + "\n")
    fig = Figure(figsize=(11, 4.2))
    a1, a2 = fig.subplots(1, 2)
    ad = list(AMPLITUDES_N)
    style = {"passive": ("tab:red", "o", "THB (passive)"), "active": ("tab:blue", "s", "ATHB (active)"),
             "passive_mean_load": ("tab:orange", "^", "THB sized for the mean load")}
    for key, rows in main.items():
        col, mk, lab = style[key]
        # A tripped run's figures are those of the safe state, not of the bearing.
        rows = [r if not r["tripped"] else dict(r, pp_m=math.nan, maxdev_m=math.nan, power_mean_W=math.nan)
                for r in rows]
        ls = ":" if key == "passive_mean_load" else "-"
        a1.plot(ad, [r["pp_m"] * 1e6 for r in rows], ls, color=col, marker=mk, label=f"{lab}: peak-to-peak")
        a1.plot(ad, [r["maxdev_m"] * 1e6 for r in rows], "--", color=col, marker=mk, mfc="none", alpha=0.6,
                label=f"{lab}: max |h - h_sp|")
        a2.plot(ad, [r["power_mean_W"] for r in rows], ls, color=col, marker=mk, label=lab)
    a1.set_title("a) magnitude of oscillation (analysis window)", fontsize=10)
    a1.set_xlabel("A_D, N")
    a1.set_ylabel("um")
    a1.legend(fontsize=7)
    a2.set_title("b) mean friction power loss (sampled at 100 Hz)", fontsize=10)
    a2.set_xlabel("A_D, N")
    a2.set_ylabel("W")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.set_xticks(ad)
    fig.tight_layout()
    png = out / "fig8_comparison.png"
    fig.savefig(png, dpi=110)
    return [png, csv]


_SENS_COLS = ("variant", "group", "passive_gap_mean_um", "active_gap_mean_um", "passive_pp_um", "active_pp_um",
              "passive_maxdev_um", "active_maxdev_um", "passive_power_W", "active_power_W", "passive_pressure_kPa",
              "active_pressure_kPa", "oscillation_reduction_pp", "oscillation_reduction_maxdev", "power_reduction",
              "active_valve_saturated_fraction")


def write_sensitivity_csv(rows: list[dict], out: Path) -> Path:
    p = out / "sensitivity.csv"
    lines = [",".join(_SENS_COLS)]
    for r in rows:
        lines.append(",".join(r[k] if isinstance(r[k], str) else f"{r[k]:.6g}" for k in _SENS_COLS))
    p.write_text("\n".join(lines) + "\n")
    return p
