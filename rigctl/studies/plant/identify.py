"""``rigctl identify``: the plant at its operating point, identified on the rig.

1. **The excitation session** (:func:`identification_config`): the configured rig (any
   backend, either clock) at its set point, a random-phase multisine on the valve command
   (:mod:`rigctl.control.excitation`; 0.02 V rms over 40 lines from 1 Hz to a fifth of the
   loop rate, four realizations of three periods each) under one of two laws:

   * ``observer`` (the default): the configured observer law on the nominal model. It holds
     the gap within a few micrometres of the set point under the rig's own load, so the
     response measured is the linearisation there; the law is robust to a valve 0.4-2.5x as
     strong and 0.5-2x as slow as its model (docs/control.md), and the oscillation interlock
     stands by if the rig is further off than that;
   * ``safe``: an integral action alone on the gap error, its crossover at 0.5 Hz on the
     nominal model (gain margin above 30 dB: it holds the mean gap on almost any valve, but
     the load moves the gap as it moves the passive bearing's, tens of micrometres, and the
     film's response is then an average over that swing).

2. **The fit** (:func:`fit_recording`, also of a recorded run: ``--from RUN``): the measured
   response (:mod:`rigctl.studies.plant.response`), the valve and the film per unit mass
   fitted to it (:mod:`rigctl.studies.plant.fit`), the mass given (``--mass-kg``, else
   ``control.observer.rotor_mass_kg``, else the rig's nominal), the operating point the mean
   over the excitation; written as ``plant.toml`` (:mod:`rigctl.config.plant_file`), with
   ``response.csv`` and ``response.png`` (measured against fitted) beside it.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure
from pydantic import ValidationError

from drivers.backends.sim import SimConfig
from drivers.channels import ChannelMap
from drivers.recording import RECORDING_NAME
from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel
from rigctl.data.metadata import sha256
from rigctl.data.runs import CONFIG_NAME, open_run
from rigctl.session.law import plant_model
from rigctl.config.plant_file import PlantFile, write_plant_file
from rigctl.config.rig import RigConfig, load_rig_config
from rigctl.session.run import build_rig, run_session
from rigctl.studies.plant.fit import NAMES, PlantFit, fit_plant, model_response
from rigctl.studies.plant.response import Response, ResponseError, measured_response
from rigctl.studies.sweep import QUICK_SETS

PLANT_NAME = "plant.toml"
#: The safe law's crossover on the nominal model, Hz.
SAFE_CROSSOVER_HZ = 0.5
#: --quick: the coarse film grid, and two realizations of two periods.
QUICK_EXCITATION = ("control.excitation.realizations=2", "control.excitation.periods=2",
                    "control.excitation.lines=24")
LAWS = ("observer", "safe")


@dataclass(frozen=True)
class Identified:
    """What ``rigctl identify`` found: the plant file's content, the fit, the response, the run."""

    content: PlantFile
    fit: PlantFit
    response: Response
    run_dir: Path
    plant_path: Path | None = None


def identification_config(cfg: RigConfig, law: str, rms_V: float) -> list[str]:
    """The ``--set`` overrides that turn ``cfg`` into its excitation session: active mode, the
    law asked for, an excitation of ``rms_V`` (V) unless the configuration sets one, and a
    duration that covers it."""
    if law not in LAWS:
        raise ConfigError(f"--law {law!r}; allowed: {', '.join(LAWS)}")
    if not (math.isfinite(rms_V) and 0.0 < rms_V <= 1.0):
        raise ConfigError(f"--rms-V {rms_V:g}: allowed 0 < rms <= 1 V")
    sets = ['control.mode="active"']
    if cfg.control.excitation.rms_V == 0.0:
        sets.append(f"control.excitation.rms_V={rms_V!r}")
    if law == "observer":
        sets.append('control.law="observer"')
    else:
        rig = build_rig(cfg, ChannelMap(cfg.channels))
        try:
            nominal = plant_model(cfg, rig)
        finally:
            rig.close()
        dc_m_per_V = nominal.valve_gain_Pa_per_V * nominal.force_per_Pa_m2 / nominal.stiffness_N_per_m
        ki = 2 * math.pi * SAFE_CROSSOVER_HZ / dc_m_per_V * 1e-3  # V per (mm s), the PID's unit
        sets += ['control.law="pid"', "control.kp_V_per_mm=0.0", f"control.ki_V_per_mm_s={ki!r}",
                 "control.kd_V_s_per_mm=0.0"]
    return sets


def _excitation_end(cfg: RigConfig) -> float:
    ms = cfg.control.excitation.multisine(cfg.loop.rate_hz, cfg.operating.speed_rad_s)
    assert ms is not None
    return ms.end_s


def run_identification(config: str | None, overrides: Sequence[str], out_dir: str | Path, *, law: str = "observer",
                       rms_V: float = 0.02, clock: str | None = None, quick: bool = False, seed: int | None = None,
                       mass_kg: float | None = None, progress: bool = True) -> Identified:
    """The excitation session on the configured rig, recorded under ``out_dir/runs``, and its
    fit written into ``out_dir`` (``plant.toml``, ``response.csv``, ``response.png``)."""
    base = (list(QUICK_SETS) + list(QUICK_EXCITATION) if quick else []) + list(overrides)
    cfg, _ = load_rig_config(config, base)
    sets = base + identification_config(cfg, law, rms_V)
    if clock is not None:
        sets.append(f'loop.clock="{clock}"')
    sets.append("recording.root=" + json.dumps(str(Path(out_dir) / "runs")))
    cfg, raw = load_rig_config(config, sets)
    try:
        end = _excitation_end(cfg)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    cfg, raw = load_rig_config(config, sets + [f"loop.duration_s={end + 0.05!r}"])
    res = run_session(cfg, raw, seed=seed, progress=progress)
    if res.summary.get("ended") != "completed":
        raise ResponseError(f"the excitation session did not complete ({res.summary.get('ended')}: "
                            f"{res.summary.get('trip_reason') or res.summary.get('exit')}); its run: {res.run_dir}")
    return fit_recording(res.run_dir, out_dir, mass_kg=mass_kg)


def _given_mass(cfg: RigConfig, mass_kg: float | None) -> tuple[float, str]:
    """The rotor mass the fit's film values are scaled by, and where it came from."""
    if mass_kg is not None:
        if not (math.isfinite(mass_kg) and mass_kg > 0):
            raise ConfigError(f"--mass-kg {mass_kg:g}: must be a positive mass in kg")
        return float(mass_kg), "--mass-kg"
    o = cfg.control.observer
    if o.rotor_mass_kg is not None:
        return float(o.rotor_mass_kg), "control.observer.rotor_mass_kg"
    if cfg.rig.backend == "sim":
        try:
            return float(SimConfig.model_validate(dict(cfg.sim)).rotor_mass_kg), "sim.rotor_mass_kg (nominal)"
        except ValidationError:
            pass
    raise ConfigError("the valve's excitation does not determine the rotor mass: give it "
                      "(--mass-kg, or control.observer.rotor_mass_kg)")


def initial_guess(resp: Response) -> PlantModel:
    """A start for the fit read off the response (per kg): the valve's gain at the lowest line
    and its corner where the pressure's response has fallen by 3 dB; the film's static gain
    G/K at the lowest line and its natural frequency where the gap lags the pressure by 90 deg."""
    f, hp = resp.frequencies_Hz, resp.pressure
    ksv = abs(hp[0])
    below = np.nonzero(np.abs(hp) < ksv / math.sqrt(2.0))[0]
    tsv = 1.0 / (2 * math.pi * f[below[0]]) if below.size else 5e-3
    ratio = resp.gap / hp
    static = abs(ratio[0])
    lag = -np.unwrap(np.angle(ratio))
    over = np.nonzero(lag > math.pi / 2)[0]
    wn = 2 * math.pi * (f[over[0]] if over.size else f[len(f) // 2])
    return PlantModel(mass_kg=1.0, stiffness_N_per_m=wn ** 2, damping_Ns_per_m=1.4 * wn,
                      force_per_Pa_m2=static * wn ** 2, valve_gain_Pa_per_V=ksv, valve_time_constant_s=tsv,
                      gap_m=1e-4)


def fit_recording(run_dir: str | Path, out_dir: str | Path | None = None, *, mass_kg: float | None = None
                  ) -> Identified:
    """Fit the plant to a recorded run that carried an excitation; write its files into
    ``out_dir`` (None: write nothing).

    Raises:
        ConfigError: the run carried no excitation, or the mass is not known.
        ResponseError: the recording does not hold the excitation (too short, tripped).
    """
    run = open_run(run_dir)
    try:
        cfg, _ = load_rig_config(run.path / CONFIG_NAME)
    except ConfigError as e:
        raise ConfigError(f"run {run.path}: its configuration does not read: {e}") from None
    ms = cfg.control.excitation.multisine(cfg.loop.rate_hz, cfg.operating.speed_rad_s)
    if ms is None:
        raise ConfigError(f"run {run.path}: it carried no excitation (control.excitation.rms_V = 0); "
                          "record one with rigctl identify")
    frames = run.session_frames
    resp = measured_response(frames, ms, cfg.operating.speed_rad_s)
    period = 1.0 / cfg.loop.rate_hz
    fit = fit_plant(resp, period, initial_guess(resp))
    mass, mass_from = _given_mass(cfg, mass_kg)
    t = frames["t_s"]
    on = (t >= ms.start_s) & (t < ms.end_s)
    gap = frames["gap_m"][on]
    op = {"gap_m": float(np.mean(gap)), "gap_min_m": float(np.min(gap)), "gap_max_m": float(np.max(gap)),
          "supply_pressure_Pa": float(np.mean(frames["supply_pressure_Pa"][on])),
          "valve_voltage_V": float(np.mean(frames["valve_voltage_V"][on])),
          "set_point_m": float(cfg.control.set_point_m), "loop_rate_hz": float(cfg.loop.rate_hz),
          "speed_rad_s": float(cfg.operating.speed_rad_s), "safety_min_gap_m": float(cfg.safety.min_gap_m),
          "safety_max_gap_m": float(cfg.safety.max_gap_m)}
    plant = fit.plant(mass, op["gap_m"])
    se = fit.standard_errors
    standard_error = {"valve_gain_Pa_per_V": se["valve_gain_Pa_per_V"],
                      "valve_time_constant_s": se["valve_time_constant_s"],
                      "valve_dead_time_s": se["valve_dead_time_s"],
                      "stiffness_N_per_m": se["stiffness_per_kg"] * mass,
                      "damping_Ns_per_m": se["damping_per_kg"] * mass,
                      "force_per_Pa_m2": se["force_per_Pa_per_kg"] * mass}
    snr = np.abs(resp.gap) ** 2 / np.where(np.isfinite(resp.gap_var), resp.gap_var, np.nan)
    identification = {
        "mass_determined": False, "mass_given_by": mass_from,
        "per_unit_mass": {k: fit.values[k] for k in ("stiffness_per_kg", "damping_per_kg", "force_per_Pa_per_kg")},
        "chi2_per_dof": fit.chi2_per_dof, "dof": fit.dof,
        "rms_relative_residual_gap": fit.rms_relative_residual["gap"],
        "rms_relative_residual_pressure": fit.rms_relative_residual["pressure"],
        "lines": int(resp.frequencies_Hz.size), "realizations": resp.realizations, "periods_used": resp.windows,
        "f_min_Hz": float(resp.frequencies_Hz[0]), "f_max_Hz": float(resp.frequencies_Hz[-1]),
        "excitation_rms_V": float(cfg.control.excitation.rms_V),
        "median_gap_snr_dB": float(10 * np.log10(np.nanmedian(snr))) if np.any(np.isfinite(snr)) else math.nan,
        "law": cfg.control.law,
    }
    rec = run.path / RECORDING_NAME
    source = {"run": str(run.path.resolve()), "backend": cfg.rig.backend, "clock": cfg.loop.clock,
              "recording_sha256": sha256(rec.read_bytes()),
              "config_sha256": sha256((run.path / CONFIG_NAME).read_bytes())}
    content = PlantFile(plant=plant, standard_error=standard_error, identification=identification,
                        operating_point=op, source=source)
    path = None
    if out_dir is not None:
        out = Path(out_dir)
        path = write_plant_file(out / PLANT_NAME, content)
        write_response(out, resp, fit, period)
    return Identified(content=content, fit=fit, response=resp, run_dir=run.path, plant_path=path)


def write_response(out: Path, resp: Response, fit: PlantFit, period_s: float) -> tuple[Path, Path]:
    """``response.csv`` (each line: measured and fitted responses, standard deviations) and
    ``response.png`` (Bode plots of the gap's and the pressure's response per volt, measured
    with two standard deviations against the fitted model)."""
    out.mkdir(parents=True, exist_ok=True)
    f = resp.frequencies_Hz
    csv_path = out / "response.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["f_Hz", "gap_re_m_per_V", "gap_im_m_per_V", "gap_std_m_per_V", "gap_fit_re", "gap_fit_im",
                    "pressure_re_Pa_per_V", "pressure_im_Pa_per_V", "pressure_std_Pa_per_V", "pressure_fit_re",
                    "pressure_fit_im", "command_per_excitation_abs"])
        for i in range(f.size):
            w.writerow([f"{f[i]:.6g}", resp.gap[i].real, resp.gap[i].imag, math.sqrt(resp.gap_var[i]),
                        fit.model_gap[i].real, fit.model_gap[i].imag, resp.pressure[i].real, resp.pressure[i].imag,
                        math.sqrt(resp.pressure_var[i]), fit.model_pressure[i].real, fit.model_pressure[i].imag,
                        abs(resp.command[i])])
    dense = np.geomspace(f[0], f[-1], 400)
    hx, hp = model_response(fit.values, dense, period_s)
    fig = Figure(figsize=(9, 6.5))
    axes = fig.subplots(2, 2, sharex=True)
    v = fit.values
    for col, (meas, var, model, unit, scale, title) in enumerate((
            (resp.gap, resp.gap_var, hx, "um/V", 1e6, "gap per volt of valve command"),
            (resp.pressure, resp.pressure_var, hp, "kPa/V", 1e-3, "supply pressure per volt of valve command"))):
        sd = np.sqrt(np.where(np.isfinite(var), var, 0.0))
        mag, ph = np.abs(meas), np.degrees(np.unwrap(np.angle(meas)))
        top, bot = axes[0, col], axes[1, col]
        top.errorbar(f, mag * scale, yerr=2 * sd * scale, fmt="o", ms=3, label="measured (2 sd)")
        top.plot(dense, np.abs(model) * scale, "-", label="fitted model")
        top.set_yscale("log")
        top.set_ylabel(unit)
        top.set_title(title, fontsize=9)
        top.legend(fontsize=8)
        bot.plot(f, ph, "o", ms=3)
        bot.plot(dense, np.degrees(np.unwrap(np.angle(model))), "-")
        bot.set_ylabel("phase, deg")
        bot.set_xscale("log")
        bot.set_xlabel("frequency, Hz")
        for ax in (top, bot):
            ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"K_sv {v['valve_gain_Pa_per_V'] / 1e3:.4g} kPa/V, T_sv {v['valve_time_constant_s'] * 1e3:.4g} ms, "
                 f"dead time {v['valve_dead_time_s'] * 1e6:.2f} us; K/m {v['stiffness_per_kg']:.4g} 1/s^2, "
                 f"B/m {v['damping_per_kg']:.4g} 1/s, G/m {v['force_per_Pa_per_kg']:.4g} m^2/kg", fontsize=9)
    png = out / "response.png"
    fig.savefig(png, dpi=110, bbox_inches="tight")
    return csv_path, png


def report_lines(ident: Identified) -> list[str]:
    """The identification as the command line prints it."""
    c = ident.content
    pl, se, op, idn = c.plant, c.standard_error, c.operating_point, c.identification

    def row(label: str, value: float, err: float, unit: str, scale: float) -> str:
        rel = f"({err / value * 100:.2g} %)" if value else ""
        return f"  {label:26s} {value * scale:12.5g} +- {err * scale:.3g} {unit:8s} {rel}"

    lines = [f"plant at its operating point (gap {op['gap_m'] * 1e6:.2f} um: {op['gap_min_m'] * 1e6:.1f} .. "
             f"{op['gap_max_m'] * 1e6:.1f} um during the excitation; supply pressure "
             f"{op['supply_pressure_Pa'] / 1e3:.3f} kPa, valve {op['valve_voltage_V']:.4f} V)",
             row("valve gain K_sv", pl.valve_gain_Pa_per_V, se["valve_gain_Pa_per_V"], "kPa/V", 1e-3),
             row("valve time constant T_sv", pl.valve_time_constant_s, se["valve_time_constant_s"], "ms", 1e3),
             f"  {'valve dead time':26s} {pl.valve_dead_time_s * 1e6:12.2f} +- {se['valve_dead_time_s'] * 1e6:.3g} us",
             row("film stiffness K", pl.stiffness_N_per_m, se["stiffness_N_per_m"], "N/um", 1e-6),
             row("film damping B", pl.damping_Ns_per_m, se["damping_Ns_per_m"], "kN s/m", 1e-3),
             row("force per pascal G", pl.force_per_Pa_m2, se["force_per_Pa_m2"], "mN/Pa", 1e3),
             f"  {'rotor mass':26s} {pl.mass_kg:12.5g} kg (given by {idn['mass_given_by']}: the valve's excitation "
             "does not determine it; K, B and G are per this mass)",
             f"fit: chi^2/dof {idn['chi2_per_dof']:.2f}, rms residual {idn['rms_relative_residual_gap'] * 100:.1f} % "
             f"(gap), {idn['rms_relative_residual_pressure'] * 100:.1f} % (pressure); {idn['lines']} lines "
             f"{idn['f_min_Hz']:.3g} .. {idn['f_max_Hz']:.4g} Hz, {idn['realizations']} realizations, "
             f"median gap SNR {idn['median_gap_snr_dB']:.0f} dB; under the {idn['law']} law",
             f"run: {c.source['run']}"]
    if ident.plant_path is not None:
        lines.append(f"plant file: {ident.plant_path}  (control.observer.plant_file; rigctl analyse --plant)")
    return lines

