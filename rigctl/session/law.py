"""The observer law of a configuration, designed at its set point.

The law's model (:class:`rigctl.control.observer_design.PlantModel`) comes from:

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

GRAVITY_M_S2 = 9.81
#: The observer law a run used, in its run folder: its model and tuning (controller replays
#: design the same law from it, whatever rig replays the recording).
LAW_NAME = "law.json"


def plant_model(cfg: Any, rig: Rig) -> PlantModel:
    """The observer law's model of ``rig`` under configuration ``cfg`` (a RigConfig)."""
    o = cfg.control.observer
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


def observer_for(cfg: Any, rig: Rig, period_s: float, plant: PlantModel | None = None) -> ObserverDesign:
    """The observer law of ``cfg`` for ``rig`` at loop period ``period_s`` (s).

    ``plant`` (e.g. a recorded run's, :func:`read_plant`) replaces the model the
    configuration and the rig would give.
    """
    o = cfg.control.observer
    weights = ObserverWeights(effort_Pa_per_um=o.effort_Pa_per_um, load_change_N_per_sqrt_s=o.load_change_N_per_sqrt_s,
                              pressure_change_Pa_per_sqrt_s=o.pressure_change_Pa_per_sqrt_s,
                              gap_noise_m=o.gap_noise_m, pressure_noise_Pa=o.pressure_noise_Pa,
                              output_delay_ticks=o.output_delay_ticks, max_gap_error_m=o.max_gap_error_m,
                              integral_time_s=o.integral_time_s)
    try:
        return design_observer_law(plant or plant_model(cfg, rig), period_s, weights)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def write_law(run_dir: str | Path, design: ObserverDesign) -> Path:
    """Record the law a run uses: its model, its tuning and its poles (``law.json``)."""
    poles = design.closed_loop_poles
    obs = design.observer_poles
    doc = {
        "law": "observer",
        "plant": asdict(design.plant),
        "period_s": design.period_s,
        "output_delay_ticks": design.delay,
        "max_gap_error_m": design.max_gap_error_m,
        "feedback_gains": design.k[:3 + design.delay].tolist(),
        "integral_gain_V_per_m_s": float(design.k[K_INTEGRAL]),
        "largest_closed_loop_pole": float(max(abs(poles))),
        "largest_observer_pole": float(max(abs(obs))),
    }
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
