"""``plant.toml``: a plant identified on the rig, the model an observer law can be designed from.

Written by ``rigctl identify`` (:mod:`rigctl.studies.plant.identify`), read through
``control.observer.plant_file`` (:func:`rigctl.session.law.plant_model`)::

    [plant]                       # the law's model at the operating point (SI)
    rotor_mass_kg = 5.5
    valve_gain_Pa_per_V = 99090.0
    valve_time_constant_s = 0.004949
    valve_dead_time_s = 2.1e-06
    stiffness_N_per_m = 812800.0
    damping_Ns_per_m = 2843.0
    force_per_Pa_m2 = 0.005087
    gap_m = 9.9e-05               # where it was identified: the law's design gap

    [standard_error]              # one standard error of each identified value, same units
    ...

    [identification]              # what the excitation determines and how well it fitted
    mass_determined = false       # the rotor mass was given, not measured
    ...

    [operating_point]             # mean gap, supply pressure, valve voltage during the excitation
    [source]                      # the run it came from: its folder, backend, recording's SHA-256

A file is read with every key checked: a missing or non-positive value is a ConfigError
naming the file and the key.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel
from rigctl.data.config_toml import dumps_toml
from rigctl.data.metadata import sha256

#: The [plant] keys and the PlantModel fields they fill.
PLANT_KEYS = {"rotor_mass_kg": "mass_kg", "stiffness_N_per_m": "stiffness_N_per_m",
              "damping_Ns_per_m": "damping_Ns_per_m", "force_per_Pa_m2": "force_per_Pa_m2",
              "valve_gain_Pa_per_V": "valve_gain_Pa_per_V", "valve_time_constant_s": "valve_time_constant_s",
              "gap_m": "gap_m", "valve_dead_time_s": "valve_dead_time_s"}


@dataclass(frozen=True)
class PlantFile:
    """A plant file's content: the model and what stands beside it."""

    plant: PlantModel
    standard_error: dict[str, float] = field(default_factory=dict)
    identification: dict[str, Any] = field(default_factory=dict)
    operating_point: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""
    path: str = ""


def plant_table(plant: PlantModel) -> dict[str, float]:
    """The ``[plant]`` table of a model."""
    return {key: float(getattr(plant, attr)) for key, attr in PLANT_KEYS.items()}


def write_plant_file(path: str | Path, content: PlantFile) -> Path:
    """Write ``content`` as TOML at ``path`` (its folder made); returns the path."""
    doc = {"plant": plant_table(content.plant), "standard_error": dict(content.standard_error),
           "identification": dict(content.identification), "operating_point": dict(content.operating_point),
           "source": dict(content.source)}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("# The plant at its operating point, identified on the rig (rigctl identify; docs/commissioning.md).\n"
                 + dumps_toml(doc), encoding="utf-8")
    return p


def read_plant_file(path: str | Path) -> PlantFile:
    """The plant file at ``path``, every ``[plant]`` key checked.

    Raises:
        ConfigError: the file is missing, not TOML, or a key is missing or not a positive
            finite number (the dead time may be 0).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"control.observer.plant_file = {str(p)!r}: cannot be read ({e.strerror or e})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"plant file {p}: not valid TOML: {e}") from None
    table = doc.get("plant")
    if not isinstance(table, dict):
        raise ConfigError(f"plant file {p}: no [plant] table (write one with rigctl identify)")
    values = {}
    for key, attr in PLANT_KEYS.items():
        v = table.get(key, 0.0 if key == "valve_dead_time_s" else None)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (
            v >= 0 if key == "valve_dead_time_s" else v > 0)
        if not ok:
            allowed = "a finite number >= 0" if key == "valve_dead_time_s" else "a finite number > 0"
            raise ConfigError(f"plant file {p}: plant.{key} = {v!r}; allowed: {allowed}")
        values[attr] = float(v)
    unknown = sorted(set(table) - set(PLANT_KEYS))
    if unknown:
        raise ConfigError(f"plant file {p}: unknown key plant.{unknown[0]}; allowed: {', '.join(PLANT_KEYS)}")
    return PlantFile(plant=PlantModel(**values), standard_error=dict(doc.get("standard_error", {})),
                     identification=dict(doc.get("identification", {})),
                     operating_point=dict(doc.get("operating_point", {})), source=dict(doc.get("source", {})),
                     sha256=sha256(raw), path=str(p.resolve()))
