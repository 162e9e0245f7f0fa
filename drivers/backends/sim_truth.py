"""What the simulated rig really is, where it differs from its drawings (``[sim.truth]``).

A real rig is never its nominal configuration: its valve is stronger or slower than the
data sheet, its rotor heavier, its pads ground to another taper, its water warmer. The
section ``[sim.truth]`` gives the simulated rig such a truth. Every key defaults to the
nominal value (the rest of the configuration: ``[sim]`` for the valve and the rotor,
``[bearing] [fluid] [solver]`` for the film, no dead time and no probe offsets); only
the simulated plant reads it (with a film table of its own when the film differs).
What the rig says of itself (:meth:`drivers.backends.sim.SimRig.plant_facts`), the
control law designed from it and the studies see the nominal configuration only, as
they would on hardware.

Keys (SI):

* ``valve_gain_Pa_per_V``, ``valve_time_constant_s``: the servovalve of equation (4);
* ``valve_dead_time_s``: the time between a command and the valve starting to act on it
  (a hydraulic line, an amplifier, a DAQ's output buffer), s; nominal 0;
* ``rotor_mass_kg``;
* ``taper_fraction``, ``taper_angle_deg``: the pads as they were ground;
* ``viscosity_Pa_s``: the lubricant at its supply temperature;
* ``cavitation``: the film's cavitation model (``full_film``, ``reynolds``, ``jfo``);
* ``probe_offsets_m``: four static offsets added to what each gap probe reads
  (a probe mounted proud or shy of its nominal position), m; nominal zeros.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from model import ModelConfig

#: The longest valve dead time the simulated plant delays a command by, s.
MAX_DEAD_TIME_S = 0.01


class TruthConfig(BaseModel):
    """``[sim.truth]``: the simulated rig's truth where it differs from the nominal (None: nominal)."""

    model_config = ConfigDict(extra="forbid")

    valve_gain_Pa_per_V: float | None = Field(None, gt=0, le=1e7, description="true servovalve gain, Pa/V")
    valve_time_constant_s: float | None = Field(None, gt=0, le=10, description="true servovalve time constant, s")
    valve_dead_time_s: float | None = Field(
        None, ge=0, le=MAX_DEAD_TIME_S, description="true servovalve dead time, s (nominal 0)")
    rotor_mass_kg: float | None = Field(None, gt=0, le=1e4, description="true rotor mass, kg")
    taper_fraction: float | None = Field(None, ge=0, le=1, description="true tapered fraction of a pad")
    taper_angle_deg: float | None = Field(None, ge=0, lt=10, description="true taper angle, deg")
    viscosity_Pa_s: float | None = Field(None, gt=0, le=10, description="true viscosity at the supply temperature, Pa s")
    cavitation: Literal["full_film", "reynolds", "jfo"] | None = Field(
        None, description="true cavitation model of the film")
    probe_offsets_m: tuple[float, float, float, float] | None = Field(
        None, description="static offsets of gap probes 1..4, m (nominal 0)")


#: The truth's keys in the order the summary names them.
KEYS = tuple(TruthConfig.model_fields)
#: The keys that change the film (the plant then integrates a film table of its own).
FILM_KEYS = ("taper_fraction", "taper_angle_deg", "viscosity_Pa_s", "cavitation")


@dataclass(frozen=True)
class Truth:
    """The resolved truth: every key's value, nominal where ``[sim.truth]`` leaves it unset."""

    values: dict[str, Any]
    nominal: dict[str, Any]
    model: ModelConfig  # the true film's model configuration

    @property
    def differences(self) -> dict[str, dict[str, Any]]:
        """The keys whose truth differs from the nominal: ``{key: {"nominal": .., "truth": ..}}``."""
        return {k: {"nominal": self.nominal[k], "truth": self.values[k]} for k in KEYS
                if self.values[k] != self.nominal[k]}

    @property
    def film_differs(self) -> bool:
        return any(self.values[k] != self.nominal[k] for k in FILM_KEYS)

    def config(self) -> TruthConfig:
        """The truth as a complete ``[sim.truth]`` section (what a run records)."""
        return TruthConfig(**self.values)


def nominal_values(sim: Any, model: ModelConfig) -> dict[str, Any]:
    """What the nominal configuration says of each truth key (``sim``: a SimConfig)."""
    b, f, s = model.bearing, model.fluid, model.solver
    return {"valve_gain_Pa_per_V": sim.valve_gain_Pa_per_V, "valve_time_constant_s": sim.valve_time_constant_s,
            "valve_dead_time_s": 0.0, "rotor_mass_kg": sim.rotor_mass_kg, "taper_fraction": b.taper_fraction,
            "taper_angle_deg": b.taper_angle_deg, "viscosity_Pa_s": f.viscosity_Pa_s, "cavitation": s.cavitation,
            "probe_offsets_m": (0.0, 0.0, 0.0, 0.0)}


def resolve(truth: TruthConfig, sim: Any, model: ModelConfig) -> Truth:
    """The truth of a simulated rig: ``truth``'s keys over the nominal ``sim`` and ``model``.

    Raises:
        ValueError: the true film's configuration is invalid (a taper the solver's grid
            cannot resolve), naming the ``sim.truth`` key.
    """
    nominal = nominal_values(sim, model)
    values = {k: (tuple(v) if isinstance(v, (list, tuple)) else v) if (v := getattr(truth, k)) is not None
              else nominal[k] for k in KEYS}
    true_model = model
    if any(values[k] != nominal[k] for k in FILM_KEYS):
        data = model.model_dump()
        data["bearing"].update(taper_fraction=values["taper_fraction"], taper_angle_deg=values["taper_angle_deg"])
        data["fluid"]["viscosity_Pa_s"] = values["viscosity_Pa_s"]
        data["solver"]["cavitation"] = values["cavitation"]
        try:
            true_model = ModelConfig.model_validate(data)
        except ValueError as e:
            raise ValueError(f"sim.truth: the true film cannot be modelled: {' '.join(str(e).split())}") from None
    return Truth(values=values, nominal=nominal, model=true_model)
