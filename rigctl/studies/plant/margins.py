"""``rigctl analyse --plant``: the margins of the law designed from an identified plant.

The law the configuration designs (``[control.observer]``'s tuning, the loop rate) from the
plant file's model, closed around that same model (the identified plant is the best account
of the rig there is): gain margin (and a lower one, for a loop stable only above a gain),
phase margin, delay margin, the peak of the sensitivity function with its ISO 14839-3 zone,
the closed-loop poles, each against :data:`~rigctl.control.observer_loop.MARGIN_THRESHOLDS`;
and, beside it, the law the configuration's nominal model gives (what the rig runs without
the plant file) around the identified plant.
"""
from __future__ import annotations

import math
from typing import Any

from drivers.channels import ChannelMap
from rigctl.config.loading import ConfigError
from rigctl.control.observer_design import PlantModel, design_observer_law
from rigctl.control.observer_loop import MARGIN_THRESHOLDS, ObserverLoop, iso_zone, margin_shortfalls
from rigctl.control.sampled import pole_table
from rigctl.session.law import observer_weights, plant_model
from rigctl.config.plant_file import PlantFile
from rigctl.config.rig import RigConfig
from rigctl.session.run import build_rig


def _loop_figures(plant: PlantModel, design_plant: PlantModel, cfg: RigConfig) -> dict[str, Any]:
    period = 1.0 / cfg.loop.rate_hz
    try:
        design = design_observer_law(design_plant, period, observer_weights(cfg))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    loop = ObserverLoop(plant, design)
    m = loop.margins()
    m["zone"] = iso_zone(m["sensitivity_peak"])
    m["delay_margin_periods"] = m["delay_margin_s"] / period if math.isfinite(m["delay_margin_s"]) else math.nan
    m["shortfalls"] = margin_shortfalls(m, period)
    m["poles"] = pole_table(loop.poles(), period)
    m["feedback_gains"] = [float(v) for v in design.k[:3 + design.delay]]
    return m


def plant_margins(cfg: RigConfig, pf: PlantFile) -> dict[str, Any]:
    """The law from ``pf`` around ``pf``'s plant, and the nominal law around it (when the
    configuration gives a nominal model; else ``nominal`` is None)."""
    out: dict[str, Any] = {"plant": dict(pf.plant.__dict__), "standard_error": pf.standard_error,
                           "plant_file": pf.path, "plant_file_sha256": pf.sha256, "source": pf.source,
                           "loop_rate_hz": cfg.loop.rate_hz, "thresholds": dict(MARGIN_THRESHOLDS),
                           "observer": {k: v for k, v in cfg.control.observer.model_dump().items() if v is not None}}
    out["law"] = _loop_figures(pf.plant, pf.plant, cfg)
    nominal_cfg = cfg.model_copy(update={"control": cfg.control.model_copy(
        update={"observer": cfg.control.observer.model_copy(update={"plant_file": None})})})
    try:
        rig = build_rig(nominal_cfg, ChannelMap(nominal_cfg.channels))
        try:
            nominal = plant_model(nominal_cfg, rig)
        finally:
            rig.close()
        out["nominal_plant"] = dict(nominal.__dict__)
        out["nominal"] = _loop_figures(pf.plant, nominal, cfg)
    except ConfigError as e:
        out["nominal"] = None
        out["nominal_unavailable"] = str(e)
    return out
