"""The maps and profiles of ``rigctl study identify`` (PNG beside a CSV of what is drawn).

* ``map_oscillation``: the best reduction of the peak-to-peak over A_D against the valve
  gain x loop rate, at the estimate's set point, passive pressure and taper; the paper's
  85 % as a contour.
* ``map_power``: the mean reduction of the friction power loss over A_D against the set
  point x passive supply pressure, at the estimate's valve gain, rate and taper; the
  paper's 42 % as a contour, the 85 % oscillation contour over the same plane, and the
  pressure that floats the unloaded rotor at each set point.
* ``profiles``: the profile of the objective J in each parameter, with J_min + DELTA_J.

Figures are drawn with matplotlib's object API (no pyplot state, no GUI backend).
"""
from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from rigctl.studies.paper.claims import AMPLITUDES_N, measured
from rigctl.studies.identify.fit import DELTA_J, Fit, Surface
from rigctl.studies.identify.space import DISPLAY, PARAMETERS, Point

PAPER_OSCILLATION = 0.85
PAPER_POWER = 0.42


def _edges(x: np.ndarray, log: bool = False) -> np.ndarray:
    """Cell edges around mesh values (geometric midpoints in log)."""
    v = np.log(x) if log else np.asarray(x, float)
    mid = 0.5 * (v[1:] + v[:-1])
    e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]]) if v.size > 1 else \
        np.array([v[0] - 0.5, v[0] + 0.5])
    return np.exp(e) if log else e


def _plain_log_x(ax: Any) -> None:
    """A log x axis labelled with plain numbers (100, 200, 500 rather than 2 x 10^2)."""
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])
    return path


def oscillation_map(fit: Fit, surface: Surface, est: Point, out: Path) -> list[Path]:
    """``map_oscillation.png`` / ``.csv`` over valve gain x loop rate at the estimate."""
    d = surface.d
    K = fit.mesh["valve_gain_Pa_per_V"]
    rates = np.asarray(d.grid.rate_hz)
    tp, tw = surface.thb(np.array([est.passive_supply_pressure_Pa]), est.taper_fraction)
    up = np.full((rates.size, K.size), np.nan)
    rows = []
    nodes = set(d.grid.valve_gain_Pa_per_V)
    for ri, f in enumerate(rates):
        ap, aw, sat = surface.athb(K, ri, np.array([est.set_point_m]), est.taper_fraction)
        v = measured(tp[0], tw[0], ap[:, 0], aw[:, 0], sat[:, 0])
        up[ri] = v["oscillation_up_to"]
        for ki, k in enumerate(K):
            node = k in nodes
            ki_grid = d.grid.valve_gain_Pa_per_V.index(k) if node else -1
            tripped = bool(node and np.any(np.isnan(d.control_pp[ki_grid, ri])))
            rows.append([float(k), float(f), float(up[ri, ki]), float(v["oscillation_more_than"][ki]),
                         *[float(x * 1e6) for x in ap[ki, 0]], *[float(x * 1e6) for x in tp[0]], int(node), int(tripped)])
    header = (["valve_gain_Pa_per_V", "rate_hz", "oscillation_reduction_up_to", "oscillation_reduction_mean"]
              + [f"athb_pp_um_A{a:g}" for a in AMPLITUDES_N] + [f"thb_pp_um_A{a:g}" for a in AMPLITUDES_N]
              + ["simulated", "tripped"])
    csv_path = _write_csv(out / "map_oscillation.csv", header, rows)
    fig = Figure(figsize=(11, 4.3))
    a1, a2 = fig.subplots(1, 2)
    y = np.arange(rates.size)
    m = a1.pcolormesh(_edges(K, log=True) / 1e3, _edges(y.astype(float)), 100 * up, cmap="viridis",
                      vmin=0, vmax=100, shading="flat")
    fig.colorbar(m, ax=a1, label="oscillation reduction, best over A_D, %")
    if rates.size > 1 and np.nanmax(up) > PAPER_OSCILLATION > np.nanmin(up):
        cs = a1.contour(K / 1e3, y, 100 * up, levels=[100 * PAPER_OSCILLATION], colors="w", linewidths=1.5)
        a1.clabel(cs, fmt="paper: %g %%", fontsize=8)
    for ri in range(rates.size):
        for ki, k in enumerate(d.grid.valve_gain_Pa_per_V):
            bad = np.any(np.isnan(d.control_pp[ki, ri]))
            a1.plot(k / 1e3, ri, "x" if bad else ".", color="r" if bad else "w", ms=6 if bad else 4)
    a1.plot(est.valve_gain_Pa_per_V / 1e3, int(np.argmin(np.abs(rates - est.rate_hz))), "*", color="orange",
            ms=14, mec="k", label="estimate")
    _plain_log_x(a1)
    a1.set_yticks(y, [f"{f / 1e3:g}" for f in rates])
    a1.set_xlabel("valve gain K_sv, kPa/V")
    a1.set_ylabel("loop rate, kHz")
    a1.set_title("a) best oscillation reduction (dots: runs, x: tripped)", fontsize=9)
    a1.legend(fontsize=8, loc="lower right")
    node_K = np.asarray(d.grid.valve_gain_Pa_per_V)
    node_idx = np.searchsorted(K, node_K)
    for ri, f in enumerate(rates):
        line, = a2.plot(K / 1e3, 100 * up[ri], label=f"{f / 1e3:g} kHz")
        a2.plot(node_K / 1e3, 100 * up[ri, node_idx], "o", color=line.get_color(), ms=4)
    a2.axhline(100 * PAPER_OSCILLATION, color="k", ls="--", lw=1, label="paper: up to 85 %")
    a2.axvline(est.valve_gain_Pa_per_V / 1e3, color="orange", lw=1, label="estimate")
    _plain_log_x(a2)
    a2.set_ylim(0, 100)
    a2.set_xlabel("valve gain K_sv, kPa/V")
    a2.set_ylabel("oscillation reduction, best over A_D, %")
    a2.set_title("b) the same per loop rate (dots: runs; gaps: unstable, tripped)", fontsize=9)
    a2.grid(alpha=0.3)
    a2.legend(fontsize=8)
    fig.suptitle(f"Oscillation reduction over valve gain x loop rate at set point {est.set_point_m * 1e6:.1f} um, "
                 f"passive {est.passive_supply_pressure_Pa / 1e3:.2f} kPa, taper {est.taper_fraction:g}", fontsize=10)
    fig.tight_layout()
    png = out / "map_oscillation.png"
    fig.savefig(png, dpi=110)
    return [png, csv_path]


def power_map(fit: Fit, surface: Surface, est: Point, float_sp_m: Sequence[float],
              float_p_Pa: Sequence[float], out: Path) -> list[Path]:
    """``map_power.png`` / ``.csv`` over set point x passive pressure at the estimate."""
    sp = fit.mesh["set_point_m"]
    p = fit.mesh["passive_supply_pressure_Pa"]
    ri = int(np.argmin(np.abs(np.asarray(surface.d.grid.rate_hz) - est.rate_hz)))
    ap, aw, sat = surface.athb(np.array([est.valve_gain_Pa_per_V]), ri, sp, est.taper_fraction)
    tp, tw = surface.thb(p, est.taper_fraction)
    v = measured(tp[None], tw[None], ap[0][:, None], aw[0][:, None], sat[0][:, None])  # (n_sp, n_p)
    pw, osc = v["power_less"], v["oscillation_up_to"]
    rows = [[float(sp[i]), float(p[j]), float(pw[i, j]), float(osc[i, j]), *[float(x) for x in aw[0, i]],
             *[float(x) for x in tw[j]]] for i in range(sp.size) for j in range(p.size)]
    header = (["set_point_m", "passive_supply_pressure_Pa", "power_reduction_mean", "oscillation_reduction_up_to"]
              + [f"athb_power_W_A{a:g}" for a in AMPLITUDES_N] + [f"thb_power_W_A{a:g}" for a in AMPLITUDES_N])
    csv_path = _write_csv(out / "map_power.csv", header, rows)
    fig = Figure(figsize=(7.5, 5.6))
    ax = fig.subplots()
    fig.subplots_adjust(bottom=0.24)
    m = ax.pcolormesh(_edges(sp) * 1e6, _edges(p) / 1e3, 100 * pw.T, cmap="magma", shading="flat")
    fig.colorbar(m, ax=ax, label="friction power reduction, mean over A_D, %")
    handles = []
    if sp.size > 1 and p.size > 1:
        if np.nanmax(pw) > PAPER_POWER > np.nanmin(pw):
            ax.contour(sp * 1e6, p / 1e3, 100 * pw.T, levels=[100 * PAPER_POWER], colors="k", linewidths=1.8)
            handles.append(Line2D([], [], color="k", lw=1.8, label="paper: 42 % less power loss"))
        if np.nanmax(osc) > PAPER_OSCILLATION > np.nanmin(osc):
            ax.contour(sp * 1e6, p / 1e3, 100 * osc.T, levels=[100 * PAPER_OSCILLATION], colors="c",
                       linewidths=1.4, linestyles="--")
            handles.append(Line2D([], [], color="c", lw=1.4, ls="--", label="paper: up to 85 % less oscillation"))
    ax.plot(np.asarray(float_sp_m) * 1e6, np.asarray(float_p_Pa) / 1e3, ":", color="0.8", lw=1.5,
            label="THB floats the unloaded rotor at the set point")
    g = surface.d.grid
    for s in g.set_point_m:
        ax.plot([s * 1e6] * len(g.passive_supply_pressure_Pa), np.asarray(g.passive_supply_pressure_Pa) / 1e3, ".",
                color="0.6", ms=3)
    ax.plot(est.set_point_m * 1e6, est.passive_supply_pressure_Pa / 1e3, "*", color="orange", ms=14, mec="k",
            label="estimate")
    if sp.size > 1:
        ax.set_xlim(sp[0] * 1e6, sp[-1] * 1e6)
    if p.size > 1:
        ax.set_ylim(p[0] / 1e3, p[-1] / 1e3)
    ax.set_xlabel("set point, um")
    ax.set_ylabel("passive supply pressure of the THB, kPa")
    ax.set_title(f"Power reduction over set point x passive pressure at K_sv "
                 f"{est.valve_gain_Pa_per_V / 1e3:.0f} kPa/V, {est.rate_hz / 1e3:g} kHz, taper {est.taper_fraction:g}",
                 fontsize=9)
    own = ax.get_legend_handles_labels()[0]
    fig.legend(handles=handles + own, fontsize=8, loc="lower center", ncol=2, frameon=False)
    png = out / "map_power.png"
    fig.savefig(png, dpi=110)
    return [png, csv_path]


def profiles(fit: Fit, est: Point, out: Path) -> list[Path]:
    """``profiles.png`` / ``.csv``: the profile of J in each parameter."""
    rows = []
    fig = Figure(figsize=(13, 3.2))
    axes = fig.subplots(1, len(PARAMETERS))
    for ax, name in zip(axes, PARAMETERS):
        x, prof = fit.profiles[name]
        label, unit, scale = DISPLAY[name]
        for xi, pi in zip(x, prof):
            rows.append([name, float(xi), float(pi)])
        finite = np.where(np.isfinite(prof), prof, np.nan)
        ax.plot(x * scale, finite, "o-" if x.size < 8 else "-", ms=4)
        ax.axhline(fit.J_global + DELTA_J, color="k", ls="--", lw=0.8)
        iv = fit.intervals[name]
        ax.axvspan(iv["lo"] * scale, iv["hi"] * scale, color="tab:green", alpha=0.15)
        ax.axvline(getattr(est, name) * scale, color="orange", lw=1.2)
        if name == "valve_gain_Pa_per_V" and x.size > 1:
            _plain_log_x(ax)
        if name == "rate_hz":
            ax.set_xticks(x * scale)
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(f"{label}, {unit}" if unit != "-" else label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("J, profile (min over the others)")
    fig.suptitle(f"Profiles of the objective: green where J <= J_min + {DELTA_J:g}; orange: the estimate", fontsize=9)
    fig.tight_layout()
    png = out / "profiles.png"
    fig.savefig(png, dpi=110)
    return [png, _write_csv(out / "profiles.csv", ["parameter", "value_SI", "J_profile"], rows)]
