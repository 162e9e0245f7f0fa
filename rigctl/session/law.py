"""The observer law of a configuration, designed at its set point.

The law's model (:class:`rigctl.control.observer_design.PlantModel`) comes from a plant
identified on the rig (``control.observer.plant_file``, written by ``rigctl identify``:
:mod:`rigctl.config.plant_file`), or else from:

* the rotor mass, valve gain and valve time constant: ``[control.observer]``'s
  ``rotor_mass_kg``, ``valve_gain_Pa_per_V``, ``valve_time_constant_s`` when set, else
  what the rig knows of itself (:meth:`drivers.base.Rig.plant_facts`: the simulated
  rig's own values); a hardware rig must set them (``rigctl check`` measures the
  valve's gain and time constant);
* the film's stiffness, damping and dF/dp_s at the design gap (``design_gap_m``,
  default the set point) and the supply pressure that carries the design load
  there (``design_load_N``, default the rig's mean load: weight minus the mean
  external load), from the film table of the configured bearing — the simulated
  rig's own table, or on hardware the same table built from ``[bearing] [fluid]
  [operating] [solver]``.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers.base import Rig
from drivers.film_cache import load_or_build
from model.film_table import FilmTableSpec
from model.operating_point import largest_supply_pressure_Pa, operating_point
from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import K_INTEGRAL, ObserverDesign, ObserverWeights, PlantModel, design_observer_law
from rigctl.control.observer_loop import MARGIN_THRESHOLDS, ObserverLoop, margin_shortfalls
from rigctl.config.plant_file import PlantFile, read_plant_file

GRAVITY_M_S2 = 9.81
#: The observer law a run used, in its run folder: its model and tuning (controller replays
#: design the same law from it, whatever rig replays the recording).
LAW_NAME = "law.json"


#: The model keys a plant file gives in full (it cannot be mixed with them).
_MODEL_KEYS = ("rotor_mass_kg", "valve_gain_Pa_per_V", "valve_time_constant_s", "design_gap_m", "design_load_N")


def plant_file(cfg: Any) -> PlantFile | None:
    """The plant file ``control.observer.plant_file`` names, read and checked (None: none named).

    Raises:
        ConfigError: the file does not read, or the configuration also sets a model key.
    """
    o = cfg.control.observer
    if o.plant_file is None:
        return None
    also = [k for k in _MODEL_KEYS if getattr(o, k) is not None]
    if also:
        raise ConfigError(f"control.observer.plant_file = {o.plant_file!r} gives the whole model; "
                          f"control.observer.{also[0]} cannot be set beside it")
    return read_plant_file(o.plant_file)


def plant_model(cfg: Any, rig: Rig) -> PlantModel:
    """The observer law's model of ``rig`` under configuration ``cfg`` (a RigConfig)."""
    o = cfg.control.observer
    identified = plant_file(cfg)
    if identified is not None:
        return identified.plant
    facts = rig.plant_facts()
    missing = [k for k in ("rotor_mass_kg", "valve_gain_Pa_per_V", "valve_time_constant_s")
               if getattr(o, k) is None and facts is None]
    if missing:
        raise ConfigError(
            f"control.law = 'observer' on the {cfg.rig.backend!r} backend needs "
            + ", ".join(f"control.observer.{k}" for k in missing)
            + " (the rig does not know them; rigctl check measures the valve)")
    mass = o.rotor_mass_kg if o.rotor_mass_kg is not None else facts.rotor_mass_kg
    ksv = o.valve_gain_Pa_per_V if o.valve_gain_Pa_per_V is not None else facts.valve_gain_Pa_per_V
    tsv = o.valve_time_constant_s if o.valve_time_constant_s is not None else facts.valve_time_constant_s
    if facts is not None:
        table, chamber_off = facts.film, facts.chamber_off_m2
        load = facts.mean_load_N
    else:
        table = load_or_build(cfg.model_part(), FilmTableSpec(), progress=True)
        chamber_off = 0.0
        load = mass * GRAVITY_M_S2
    if o.design_load_N is not None:
        load = o.design_load_N
    h = o.design_gap_m if o.design_gap_m is not None else cfg.control.set_point_m
    # Where no supply pressure carries the load at this gap, the law is designed at the end of the
    # range it will sit at, where it saturates.
    op = operating_point(table, h, load, chamber_off, largest_supply_pressure_Pa(ksv, cfg.control.valve_max_V),
                         saturate=True)
    k, b, g = op.stiffness_N_per_m, op.damping_Ns_per_m, op.force_per_Pa_m2
    if not (k > 0 and b > 0 and g > 0 and math.isfinite(k + b + g)):
        raise ConfigError(f"control.observer: the film at {h * 1e6:.4g} um gives K = {k:.4g} N/m, B = {b:.4g} N s/m, "
                          f"dF/dp = {g:.4g} m^2; the law needs all three > 0 (choose another design gap)")
    return PlantModel(mass_kg=mass, stiffness_N_per_m=k, damping_Ns_per_m=b, force_per_Pa_m2=g,
                      valve_gain_Pa_per_V=ksv, valve_time_constant_s=tsv, gap_m=h)


def observer_weights(cfg: Any) -> ObserverWeights:
    """The observer law's tuning in ``cfg``'s ``[control.observer]``."""
    o = cfg.control.observer
    return ObserverWeights(effort_Pa_per_um=o.effort_Pa_per_um, load_change_N_per_sqrt_s=o.load_change_N_per_sqrt_s,
                           pressure_change_Pa_per_sqrt_s=o.pressure_change_Pa_per_sqrt_s,
                           gap_noise_m=o.gap_noise_m, pressure_noise_Pa=o.pressure_noise_Pa,
                           output_delay_ticks=o.output_delay_ticks, max_gap_error_m=o.max_gap_error_m,
                           integral_time_s=o.integral_time_s, load_trend_s=o.load_trend_s)


def observer_for(cfg: Any, rig: Rig, period_s: float, plant: PlantModel | None = None) -> ObserverDesign:
    """The observer law of ``cfg`` for ``rig`` at loop period ``period_s`` (s).

    ``plant`` (e.g. a recorded run's, :func:`read_plant`) replaces the model the
    configuration and the rig would give.
    """
    try:
        return design_observer_law(plant or plant_model(cfg, rig), period_s, observer_weights(cfg))
    except ValueError as e:
        raise ConfigError(str(e)) from None


def checked_margins(cfg: Any, design: ObserverDesign) -> dict[str, Any]:
    """The law's margins around its own model (``rigctl analyse``'s), and what falls short of
    :data:`~rigctl.control.observer_loop.MARGIN_THRESHOLDS` (``shortfalls``), for ``law.json``.

    Raises:
        ConfigError: the session would start the law (active mode) and something falls short,
            unless ``control.observer.accept_low_margins``: the message names each shortfall,
            the thresholds and the largest effort that meets them.
    """
    period_s = design.period_s
    margins = ObserverLoop(design.plant, design).margins()
    short = margin_shortfalls(margins, period_s)
    if short and cfg.control.mode == "active" and not cfg.control.observer.accept_low_margins:
        t = MARGIN_THRESHOLDS
        gentler = _gentler_effort(design.plant, period_s, observer_weights(cfg))
        hint = (f"control.observer.effort_Pa_per_um = {gentler:.3g} meets them" if gentler is not None
                else "no effort down to a tenth of this one meets them")
        raise ConfigError(
            "control.observer: the law designed for this plant has " + "; ".join(short)
            + f" (allowed: gain margin >= {t['gain_margin_dB']:g} dB, phase margin >= {t['phase_margin_deg']:g} deg, "
            f"delay margin >= {t['delay_margin_periods']:g} loop period, sensitivity peak <= "
            f"{t['sensitivity_peak']:g}; {hint}; rigctl analyse shows them; "
            "control.observer.accept_low_margins = true runs it anyway)")
    keys = ("gain_margin_dB", "lower_gain_margin_dB", "phase_margin_deg", "delay_margin_s", "sensitivity_peak",
            "sensitivity_peak_Hz", "gain_crossover_Hz")
    return {**{k: margins[k] for k in keys}, "shortfalls": short, "thresholds": dict(MARGIN_THRESHOLDS)}


def effort_meeting_margins(cfg: Any, plant: PlantModel, period_s: float) -> float | None:
    """The configured effort if the law it gives around ``plant`` meets the margin thresholds,
    else the largest below it that does (what a refused session proposes), else None."""
    weights = observer_weights(cfg)
    try:
        design = design_observer_law(plant, period_s, weights)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if not margin_shortfalls(ObserverLoop(plant, design).margins(), period_s):
        return weights.effort_Pa_per_um
    return _gentler_effort(plant, period_s, weights)


def _gentler_effort(plant: PlantModel, period_s: float, weights: ObserverWeights) -> float | None:
    """The largest effort below ``weights``' (in steps of 10 %, down to a tenth) whose law meets
    the margin thresholds around ``plant``, or None."""
    effort = weights.effort_Pa_per_um
    for _ in range(22):
        effort *= 0.9
        w = dataclasses.replace(weights, effort_Pa_per_um=effort)
        try:
            d = design_observer_law(plant, period_s, w)
        except ValueError:
            return None
        if not margin_shortfalls(ObserverLoop(plant, d).margins(), period_s):
            return effort
    return None


def law_source(cfg: Any) -> dict[str, Any]:
    """Where a law's model came from, for ``law.json``: the plant file's path and SHA-256, or
    the configuration and the rig's own account of itself."""
    identified = plant_file(cfg)
    if identified is None:
        return {"model": "nominal"}
    return {"model": "plant_file", "plant_file": identified.path, "plant_file_sha256": identified.sha256,
            "identified_from": identified.source}


def write_law(run_dir: str | Path, design: ObserverDesign, source: dict[str, Any] | None = None,
              margins: dict[str, Any] | None = None) -> Path:
    """Record the law a run uses: its model, its tuning, its poles, where its model came from
    (``source``, :func:`law_source`) and its margins (:func:`checked_margins`) in ``law.json``."""
    poles = design.closed_loop_poles
    obs = design.observer_poles
    doc = {
        "law": "observer",
        "plant": asdict(design.plant),
        "period_s": design.period_s,
        "output_delay_ticks": design.output_delay_ticks,
        "max_gap_error_m": design.max_gap_error_m,
        "feedback_gains": design.k[:3 + design.delay].tolist(),
        "integral_gain_V_per_m_s": float(design.k[K_INTEGRAL]),
        "largest_closed_loop_pole": float(max(abs(poles))),
        "largest_observer_pole": float(max(abs(obs))),
        "source": source or {"model": "nominal"},
    }
    if margins is not None:
        doc["margins"] = {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in margins.items()}
    path = Path(run_dir) / LAW_NAME
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def read_plant(run_dir: str | Path) -> PlantModel | None:
    """The observer law's model a run recorded (None when it ran another law or none is recorded)."""
    try:
        doc = json.loads((Path(run_dir) / LAW_NAME).read_text())
        return PlantModel(**doc["plant"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
