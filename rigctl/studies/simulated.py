"""The simulated rig of a rig configuration as the studies use it: its ``[sim]`` section,
validated in one place, and the film table it integrates."""
from __future__ import annotations

from pydantic import ValidationError

from drivers.backends.sim import SimConfig
from drivers.film_cache import load_or_build
from model.film_table import FilmTable
from rigctl.config.loading import ConfigError, format_validation_error
from rigctl.config.rig import RigConfig


def sim_config(cfg: RigConfig, *, needs: str | None = None, seed: int | None = None) -> SimConfig:
    """The configuration's ``[sim]`` section as a :class:`SimConfig` (``seed`` replacing its own).

    ``needs`` names what requires the simulated rig: with it, a configuration of another
    backend is a ConfigError saying so. A bad key is a ConfigError naming it.
    """
    if needs is not None and cfg.rig.backend != "sim":
        raise ConfigError(f"rig.backend = {cfg.rig.backend!r}: {needs} (rig.backend = \"sim\")")
    section = dict(cfg.sim)
    if seed is not None:
        section["seed"] = int(seed)
    try:
        return SimConfig.model_validate(section)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, prefix="sim.")) from None


def film_table(cfg: RigConfig, sim: SimConfig, progress: bool = True) -> FilmTable:
    """The film table of the configuration's bearing and ``[sim]`` table spec (built once, then cached)."""
    return load_or_build(cfg.model_part(), sim.table, cache_dir=sim.table_cache_dir, progress=progress)
