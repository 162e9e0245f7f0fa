"""The paper study's figures: Figs. 4, 7 and 8 of the paper, each with its CSV.

* Fig. 4: the film's pressure and temperature maps (:func:`rigctl.studies.plots.film_maps`).
* Fig. 7: the rotor's trajectories, true gap against time per A_D for the THB and the
  ATHB: the whole run (the analysis window shaded) and a zoom on its last 0.5 s where
  single cycles of the load and each bearing's mean over the window show.
* Fig. 8, as the paper draws it: bars of the THB and the ATHB per A_D, a) magnitude of
  oscillation (peak-to-peak of the gap), b) mean friction power loss; a run that tripped
  the rig's safety is drawn as a hatched bar marked "tripped".

Figures are drawn with matplotlib's object API (no pyplot state, no GUI backend).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from model import Problem, solve
from rigctl.studies.paper.plan import AMPLITUDES_N, TRAJECTORY_CSV_HZ, ZOOM_S
from rigctl.studies.plots import film_maps

THB_COLOR, ATHB_COLOR = "tab:red", "tab:blue"


def fig4(cfg: Any, set_point_m: float, p_s: float, out: Path) -> list[Path]:
    """Fig. 4: pressure and temperature maps at the set point gap and the passive supply pressure."""
    pr = Problem.from_config(cfg.model_part())
    res = solve(pr, film_thickness_m=set_point_m, supply_pressure_Pa=p_s, thermal=True)
    return film_maps(pr, res, out)


def fig7(traj: dict[str, np.ndarray], sp: float, duration_s: float, window_s: float, out: Path, stem: str,
         label: str) -> list[Path]:
    """Fig. 7 of one configuration: ``traj`` maps ``passive_A25`` ... to (t_s, true gap m) columns."""
    t = np.arange(0.0, duration_s - 0.5 / TRAJECTORY_CSV_HZ, 1.0 / TRAJECTORY_CSV_HZ)
    names = [f"{m}_A{a:g}" for a in AMPLITUDES_N for m in ("passive", "active")]
    cols = [t] + [np.interp(t, traj[k][:, 0], traj[k][:, 1]) * 1e6 for k in names]
    csv = out / f"{stem}.csv"
    np.savetxt(csv, np.column_stack(cols), delimiter=",", comments="", fmt="%.6g",
               header="t_s," + ",".join(f"{k}_gap_um" for k in names))
    fig = Figure(figsize=(12, 10))
    axes = fig.subplots(len(AMPLITUDES_N), 2, gridspec_kw={"width_ratios": (2.2, 1)})
    t_end = duration_s
    for row, a, letter in zip(axes, AMPLITUDES_N, "abcd"):
        full, zoom = row
        for mode, color, name in (("passive", THB_COLOR, "THB (passive)"), ("active", ATHB_COLOR, "ATHB (active)")):
            tr = traj[f"{mode}_A{a:g}"]
            full.plot(tr[:, 0], tr[:, 1] * 1e6, lw=0.6, color=color, label=name)
            z = tr[tr[:, 0] >= t_end - ZOOM_S]
            w = tr[tr[:, 0] >= t_end - window_s]
            zoom.plot(z[:, 0], z[:, 1] * 1e6, lw=0.9, color=color)
            zoom.axhline(w[:, 1].mean() * 1e6, color=color, ls=":", lw=1.2,
                         label=f"{name.split()[0]} mean {w[:, 1].mean() * 1e6:.1f} um")
        for ax in row:
            ax.axhline(sp * 1e6, color="k", ls="--", lw=0.8, label="set point" if ax is full else None)
            ax.grid(alpha=0.3)
            ax.set_ylabel("axial gap h, um", fontsize=8)
        full.axvspan(t_end - window_s, t_end, color="0.92", zorder=-1)
        full.set_title(f"{letter}) A_D = {a:g} N (grey: analysis window)", fontsize=9)
        zoom.set_title(f"{letter}) last {ZOOM_S:g} s (dotted: window mean)", fontsize=9)
        zoom.legend(fontsize=7, loc="center right")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time t, s")
    fig.suptitle(f"Fig. 7: rotor trajectories under F(t), {label}: true axial gap", fontsize=11)
    fig.tight_layout()
    png = out / f"{stem}.png"
    fig.savefig(png, dpi=110)
    return [png, csv]


_FIG8_COLS = ("profile", "amplitude_N", "bearing", "gap_mean_um", "pp_um", "maxdev_um", "std_um", "power_mean_W",
              "supply_pressure_mean_kPa", "valve_saturated_fraction", "tripped")
_BEARINGS = {"passive": "THB", "active": "ATHB", "passive_mean_load": "THB_mean_load"}


def _bars(ax: Any, rows_thb: Sequence[dict], rows_athb: Sequence[dict], key: str, scale: float) -> None:
    """Grouped bars THB / ATHB per A_D with their values; tripped runs hatched and marked."""
    x = np.arange(len(AMPLITUDES_N))
    width = 0.38
    top = max([r[key] * scale for r in list(rows_thb) + list(rows_athb) if not r["tripped"]] or [1.0])
    for off, rows, color, name in ((-width / 2, rows_thb, THB_COLOR, "THB (passive)"),
                                   (width / 2, rows_athb, ATHB_COLOR, "ATHB (active)")):
        for i, r in enumerate(rows):
            if r["tripped"]:
                ax.bar(x[i] + off, 0.15 * top, width, color="none", edgecolor=color, hatch="//")
                ax.text(x[i] + off, 0.16 * top, "tripped", ha="center", va="bottom", fontsize=7, rotation=90)
            else:
                v = r[key] * scale
                ax.bar(x[i] + off, v, width, color=color, label=name if i == 0 else None)
                ax.text(x[i] + off, v, f"{v:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [f"{a:g}" for a in AMPLITUDES_N])
    ax.set_xlabel("load amplitude A_D, N")
    ax.set_ylim(0, 1.15 * top)
    ax.grid(axis="y", alpha=0.3)


def _fig8_png(main: dict[str, list[dict]], out: Path, name: str, label: str) -> Path:
    fig = Figure(figsize=(11, 4.3))
    a1, a2 = fig.subplots(1, 2)
    P, A = main["passive"], main["active"]
    _bars(a1, P, A, "pp_m", 1e6)
    a1.set_ylabel("magnitude of oscillation (peak-to-peak of the gap), um")
    a1.set_title("a) magnitude of oscillation", fontsize=10)
    _bars(a2, P, A, "power_mean_W", 1.0)
    a2.set_ylabel("mean friction power loss N_FR, W")
    a2.set_title("b) friction power loss (sampled at 100 Hz)", fontsize=10)
    for ax, key in ((a1, "pp_m"), (a2, "power_mean_W")):
        for i, (p, a) in enumerate(zip(P, A)):
            if not (p["tripped"] or a["tripped"]):
                red = 1 - a[key] / p[key]
                word = f"{100 * red:.0f} % less" if red >= 0 else f"{-100 * red:.0f} % more"
                ax.text(i, ax.get_ylim()[1] * 0.97, word, ha="center", va="top", fontsize=8)
    fig.suptitle(f"Fig. 8: THB and ATHB, {label} (ATHB against THB above each pair)", fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.legend(*a1.get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=9, frameon=False)
    png = out / name
    fig.savefig(png, dpi=110)
    return png


def fig8(main: dict[str, list[dict]], rig_main: dict[str, list[dict]], out: Path) -> list[Path]:
    """Fig. 8 of the paper profile and of the realizable rig, and one CSV of both."""
    csv = out / "fig8_comparison.csv"
    lines = [",".join(_FIG8_COLS)]
    for profile, m in (("paper", main), ("rig", rig_main)):
        for key, rows in m.items():
            for r in rows:
                lines.append(",".join(str(x) for x in (
                    profile, f"{r['amplitude_N']:g}", _BEARINGS[key], f"{r['gap_mean_m'] * 1e6:.3f}",
                    f"{r['pp_m'] * 1e6:.3f}", f"{r['maxdev_m'] * 1e6:.3f}", f"{r['std_m'] * 1e6:.3f}",
                    f"{r['power_mean_W']:.4f}", f"{r['supply_pressure_mean_Pa'] / 1e3:.4f}",
                    f"{r['valve_saturated_fraction']:.4f}", int(r["tripped"]))))
    csv.write_text("\n".join(lines) + "\n")
    return [_fig8_png(main, out, "fig8_comparison.png", "paper profile"),
            _fig8_png(rig_main, out, "fig8_comparison_rig.png", "realizable rig"), csv]


_SENS_COLS = ("variant", "group", "passive_gap_mean_um", "active_gap_mean_um", "passive_pp_um", "active_pp_um",
              "passive_maxdev_um", "active_maxdev_um", "passive_power_W", "active_power_W", "passive_pressure_kPa",
              "active_pressure_kPa", "oscillation_reduction_pp", "oscillation_reduction_maxdev", "power_reduction",
              "active_valve_saturated_fraction")


def write_sensitivity_csv(rows: list[dict], out: Path) -> Path:
    """``sensitivity.csv``: the figures of every variant at the sensitivity amplitude."""
    p = out / "sensitivity.csv"
    lines = [",".join(_SENS_COLS)]
    for r in rows:
        lines.append(",".join(r[k] if isinstance(r[k], str) else f"{r[k]:.6g}" for k in _SENS_COLS))
    p.write_text("\n".join(lines) + "\n")
    return p
