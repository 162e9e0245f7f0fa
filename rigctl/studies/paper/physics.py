"""The physics of the paper study: the passive bearing's supply pressure, and what one run shows."""
from __future__ import annotations

from typing import Any

import numpy as np

from drivers.backends.sim import SimConfig
from drivers.film_cache import load_or_build
from model.film_table import FilmTable, NoSupplyPressure
from model.operating_point import largest_supply_pressure_Pa, operating_point
from rigctl.config.loading import ConfigError
from rigctl.control.frame import SafetyState
from rigctl.studies.paper.plan import POWER_SAMPLE_HZ


def _table_and_sim(cfg: Any, progress: bool = True) -> tuple[FilmTable, SimConfig]:
    """The film table and SimConfig of a configuration (built and cached if missing)."""
    sim = SimConfig.model_validate(cfg.sim)
    return load_or_build(cfg.model_part(), sim.table, cache_dir=sim.table_cache_dir, progress=progress), sim


def float_pressure(cfg: Any, extra_load_N: float = 0.0, progress: bool = True) -> float:
    """The supply pressure (gauge, Pa) at which the rotor rests at ``control.set_point_m``.

    The film (with or without the chamber, as ``sim.chamber_force`` says) carries the
    rotor's weight plus ``extra_load_N`` at the set point with hdot = 0; bisection on
    the film table, whose force rises monotonically with p_s.
    """
    table, sim = _table_and_sim(cfg, progress)
    h = cfg.control.set_point_m
    area = 0.0 if sim.chamber_force else cfg.bearing.chamber_area_m2
    need = sim.rotor_mass_kg * sim.gravity_m_s2 + extra_load_N
    p_max = largest_supply_pressure_Pa(sim.valve_gain_Pa_per_V, sim.valve_max_V, cfg.control.valve_max_V)
    try:
        return operating_point(table, h, need, area, p_max).supply_pressure_Pa
    except NoSupplyPressure as e:
        if e.too_much_at_zero:
            raise ConfigError(
                f"control.set_point_m = {h:g}: the film alone carries {need:.4g} N there at 0 Pa supply pressure; "
                "allowed: a set point the rotor sinks below without supply pressure (a larger gap)") from None
        raise ConfigError(
            f"control.set_point_m = {h:g}: even {p_max:g} Pa (sim.valve_gain_Pa_per_V at the least of sim.valve_max_V "
            f"and control.valve_max_V) "
            f"does not carry {need:.4g} N there; allowed: a smaller set point or a larger valve gain") from None


#: The frame fields :func:`run_figures` and the study's trajectories read from a run.
FIGURE_FIELDS: tuple[str, ...] = ("t_s", "tick", "safety", "true_gap_m", "power_loss_W", "supply_pressure_Pa",
                                  "valve_voltage_V", "contact")


def run_figures(frames: np.ndarray, set_point_m: float, window_s: float, rate_hz: float,
                valve_limits_V: tuple[float, float]) -> dict[str, float]:
    """The study's figures of one run over its last ``window_s`` (SI, plus um/kPa copies).

    ``pp_m`` peak-to-peak of the true gap, ``maxdev_m`` largest |h - h_sp|, ``std_m``,
    ``gap_mean_m``, ``gap_min_m``, ``power_mean_W`` (sampled at 100 Hz), the supply
    pressure mean and range (Pa), the valve's time at a limit (fraction) and in contact.
    """
    t_end = float(frames["t_s"][-1])
    # A safety trip (e.g. the rotor lifting past safety.max_gap_m) puts the rig in its
    # safe state: what follows is not the bearing's behaviour under the load.
    tripped = bool(np.any(frames["safety"] == SafetyState.TRIPPED))
    w = frames[frames["t_s"] >= t_end - window_s + 0.5 / rate_hz]
    if len(w) < 10:
        raise ValueError(f"analysis window of {window_s} s holds only {len(w)} frames")
    h = w["true_gap_m"]
    decim = max(1, int(round(rate_hz / POWER_SAMPLE_HZ)))
    power = w["power_loss_W"][w["tick"] % decim == 0]
    ps = w["supply_pressure_Pa"]
    v = w["valve_voltage_V"]
    lo, hi = valve_limits_V
    return {
        "gap_mean_m": float(h.mean()),
        "gap_min_m": float(h.min()),
        "gap_max_m": float(h.max()),
        "pp_m": float(h.max() - h.min()),
        "maxdev_m": float(np.abs(h - set_point_m).max()),
        "std_m": float(h.std()),
        "power_mean_W": float(np.nanmean(power)),
        "supply_pressure_mean_Pa": float(ps.mean()),
        "supply_pressure_min_Pa": float(ps.min()),
        "supply_pressure_max_Pa": float(ps.max()),
        "valve_saturated_fraction": float(np.mean((v <= lo + 1e-9) | (v >= hi - 1e-9))),
        "contact_fraction": float(np.mean(w["contact"] != 0)),
        "tripped": tripped,
        "window_s": float(window_s),
        "set_point_m": float(set_point_m),
    }
