"""The loop's sensitivity: predicted from a plant, and measured on the rig.

The excitation ``r`` enters at the plant input, added to the law's command ``u = r + C y``;
with ``L = -C P`` the loop broken there (:meth:`rigctl.control.observer_loop.ObserverLoop.open_loop`),
``u = r / (1 + L)``: the command's response to the excitation, ``U / R``, *is* the sensitivity
function ``S = 1 / (1 + L)`` at that point, measured at each excited line
(:func:`rigctl.studies.plant.response.measured_response`). ISO 14839-3 judges a magnetic
bearing's loop by the peak of ``|S|`` measured so: below 3 (9.5 dB) zone A (newly
commissioned machines), below 4 (12 dB) B, below 5 (14 dB) C, above D.

The measurement runs the configured law in active mode with an excitation (64 lines from
5 Hz to a fifth of the loop rate: the peak lies near the loop's crossover, a few hundred
hertz), or reads a recorded run that carried one; the prediction is the same law designed
from the run's own model (``law.json``) around it.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel, design_observer_law
from rigctl.control.observer_loop import ObserverLoop, iso_zone
from rigctl.data.runs import CONFIG_NAME, open_run
from rigctl.session.law import LAW_NAME, observer_weights
from rigctl.config.rig import RigConfig, load_rig_config
from rigctl.session.run import run_session
from rigctl.studies.plant.response import ResponseError, measured_response
from rigctl.studies.sweep import QUICK_SETS

#: The measurement's excitation unless the configuration sets one.
MEASURE_EXCITATION = ("control.excitation.lines=64", "control.excitation.f_min_Hz=5.0")
QUICK_MEASURE = ("control.excitation.realizations=2", "control.excitation.periods=2")


def predicted(plant: PlantModel, cfg: RigConfig, frequencies_Hz: np.ndarray, design_plant: PlantModel | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
    """``|S|`` at ``frequencies_Hz`` of the law ``cfg`` designs from ``design_plant`` (default
    ``plant``) closed around ``plant``, and that loop's margins."""
    period = 1.0 / cfg.loop.rate_hz
    design = design_observer_law(design_plant or plant, period, observer_weights(cfg))
    loop = ObserverLoop(plant, design)
    theta = 2 * math.pi * np.asarray(frequencies_Hz, dtype=float) * period
    return np.abs(1.0 / (1.0 + loop.open_loop(theta))), loop.margins()


def run_measurement(config: str | None, overrides: Sequence[str], out_dir: str | Path, *, rms_V: float = 0.02,
                    quick: bool = False, seed: int | None = None, progress: bool = True) -> dict[str, Any]:
    """A session of the configured law in active mode with an excitation on its command,
    recorded under ``out_dir/runs``, and its sensitivity (:func:`sensitivity_of_run`)."""
    base = (list(QUICK_SETS) + list(QUICK_MEASURE) if quick else []) + list(overrides)
    cfg, _ = load_rig_config(config, base)
    if cfg.control.law != "observer":
        raise ConfigError(f"control.law = {cfg.control.law!r}: the measurement compares the observer law with its "
                          "prediction (control.law = \"observer\")")
    sets = base + ['control.mode="active"', "recording.root=" + json.dumps(str(Path(out_dir) / "runs"))]
    if cfg.control.excitation.rms_V == 0.0:
        sets += [f"control.excitation.rms_V={rms_V!r}", *MEASURE_EXCITATION]
    cfg, _ = load_rig_config(config, sets)
    ms = cfg.control.excitation.multisine(cfg.loop.rate_hz, cfg.operating.speed_rad_s)
    cfg, raw = load_rig_config(config, sets + [f"loop.duration_s={ms.end_s + 0.05!r}"])
    res = run_session(cfg, raw, seed=seed, progress=progress)
    if res.summary.get("ended") != "completed":
        raise ResponseError(f"the measurement session did not complete ({res.summary.get('ended')}: "
                            f"{res.summary.get('trip_reason') or res.summary.get('exit')}); its run: {res.run_dir}")
    return sensitivity_of_run(res.run_dir, out_dir)


def sensitivity_of_run(run_dir: str | Path, out_dir: str | Path | None = None) -> dict[str, Any]:
    """The measured ``|S|`` of a recorded run of the observer law that carried an excitation,
    beside the prediction from its own model; ``sensitivity.csv``/``.png`` into ``out_dir``.

    Raises:
        ConfigError: the run carried no excitation or ran no observer law.
    """
    run = open_run(run_dir)
    cfg, _ = load_rig_config(run.path / CONFIG_NAME)
    ms = cfg.control.excitation.multisine(cfg.loop.rate_hz, cfg.operating.speed_rad_s)
    if ms is None:
        raise ConfigError(f"run {run.path}: it carried no excitation (control.excitation.rms_V = 0)")
    try:
        law = json.loads((run.path / LAW_NAME).read_text())
    except OSError:
        raise ConfigError(f"run {run.path}: it ran no observer law ({LAW_NAME} is missing)") from None
    plant = PlantModel(**law["plant"])
    resp = measured_response(run.session_frames, ms, cfg.operating.speed_rad_s)
    f = resp.frequencies_Hz
    s_meas = np.abs(resp.command)
    s_sd = np.sqrt(np.where(np.isfinite(resp.command_var), resp.command_var, 0.0))
    s_pred, margins = predicted(plant, cfg, f)
    i = int(np.argmax(s_meas))
    out = {"run": str(run.path), "frequencies_Hz": f.tolist(), "measured": s_meas.tolist(), "measured_sd": s_sd.tolist(),
           "predicted": s_pred.tolist(), "peak": float(s_meas[i]), "peak_Hz": float(f[i]),
           "peak_dB": 20 * math.log10(float(s_meas[i])), "zone": iso_zone(float(s_meas[i])),
           "predicted_peak": margins["sensitivity_peak"], "predicted_peak_Hz": margins["sensitivity_peak_Hz"],
           "predicted_zone": iso_zone(margins["sensitivity_peak"]),
           "predicted_at_lines_peak": float(np.max(s_pred)),
           "model": law.get("source", {}).get("model", "nominal"), "lines": int(f.size),
           "realizations": resp.realizations}
    if out_dir is not None:
        write_sensitivity(Path(out_dir), out, plant, cfg)
    return out


def write_sensitivity(out: Path, r: dict[str, Any], plant: PlantModel, cfg: RigConfig) -> None:
    """``sensitivity.csv`` and ``sensitivity.png``: measured |S| against the prediction."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "sensitivity.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["f_Hz", "measured_abs_S", "measured_sd", "predicted_abs_S"])
        for row in zip(r["frequencies_Hz"], r["measured"], r["measured_sd"], r["predicted"]):
            w.writerow([f"{v:.6g}" for v in row])
    f = np.asarray(r["frequencies_Hz"])
    dense = np.geomspace(f[0], 0.45 * cfg.loop.rate_hz, 500)
    s_dense, _ = predicted(plant, cfg, dense)
    fig = Figure(figsize=(7, 4.2))
    ax = fig.add_subplot()
    ax.errorbar(f, 20 * np.log10(r["measured"]), yerr=2 * np.asarray(r["measured_sd"]) / np.asarray(r["measured"]) * 8.69,
                fmt="o", ms=3, label="measured |U/R| (2 sd)")
    ax.plot(dense, 20 * np.log10(s_dense), "-", label="predicted from the law's model")
    for level, name in ((3.0, "A/B 9.5 dB"), (4.0, "B/C 12 dB"), (5.0, "C/D 14 dB")):
        ax.axhline(20 * math.log10(level), ls=":", lw=0.8, color="grey")
        ax.text(dense[0], 20 * math.log10(level) + 0.2, f"ISO 14839-3 {name}", fontsize=7, color="grey")
    ax.set_xscale("log")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("|S|, dB")
    ax.set_title(f"sensitivity at the valve input: measured peak {r['peak']:.2f} ({r['peak_dB']:.1f} dB) at "
                 f"{r['peak_Hz']:.0f} Hz, zone {r['zone']}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(out / "sensitivity.png", dpi=110, bbox_inches="tight")
