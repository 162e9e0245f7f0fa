"""What a simulated rig's truth makes of the law's model: the plant the oracle law is designed
from (for studies only: no real rig tells its truth).

At the design gap (the set point) and the supply pressure that carries the true mean load
there (the true rotor's weight minus the external load's long-run mean), the true film's
stiffness, damping and force per pascal (the rig's own film table, ``SimRig.table``), the
true rotor mass and the true valve (``[sim.truth]``): the linearisation identification aims
at, and the model of a law that knows the rig as it is.
"""
from __future__ import annotations

from typing import Any

from model.operating_point import largest_supply_pressure_Pa, operating_point
from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel


def true_plant(cfg: Any, rig: Any) -> PlantModel:
    """The linearisation of the simulated ``rig``'s truth at ``cfg``'s set point (SI).

    Raises:
        ConfigError: the rig is not a simulated one, or its true film gives no positive
            stiffness, damping or force per pascal there.
    """
    true = getattr(rig, "true", None)
    if true is None:
        raise ConfigError(f"rig.backend = {cfg.rig.backend!r}: only a simulated rig knows its truth")
    tv = true.values
    facts = rig.plant_facts()
    gravity = rig.config.gravity_m_s2
    load = facts.mean_load_N + (tv["rotor_mass_kg"] - facts.rotor_mass_kg) * gravity
    h = cfg.control.set_point_m
    p_max = largest_supply_pressure_Pa(tv["valve_gain_Pa_per_V"], cfg.control.valve_max_V)
    op = operating_point(rig.table, h, load, facts.chamber_off_m2, p_max, saturate=True)
    k, b, g = op.stiffness_N_per_m, op.damping_Ns_per_m, op.force_per_Pa_m2
    if not (k > 0 and b > 0 and g > 0):
        raise ConfigError(f"the true film at {h * 1e6:.4g} um gives K = {k:.4g} N/m, B = {b:.4g} N s/m, "
                          f"dF/dp = {g:.4g} m^2: no law can be designed there")
    return PlantModel(mass_kg=tv["rotor_mass_kg"], stiffness_N_per_m=k, damping_Ns_per_m=b, force_per_Pa_m2=g,
                      valve_gain_Pa_per_V=tv["valve_gain_Pa_per_V"], valve_time_constant_s=tv["valve_time_constant_s"],
                      gap_m=h, valve_dead_time_s=tv["valve_dead_time_s"])
