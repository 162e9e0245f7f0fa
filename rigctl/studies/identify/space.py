"""The unknowns of ``rigctl study identify``: what the paper leaves open, their grids, a point.

Five parameters the paper does not state, each with the configuration key it sets:

==============================  ==========================================  =============================
parameter                       configuration key                           why it is open
==============================  ==========================================  =============================
``valve_gain_Pa_per_V``         ``sim.valve_gain_Pa_per_V``                 equation (4) has K_sv, no value
``rate_hz``                     ``loop.rate_hz``                            the paper integrates its ODEs;
                                                                            it never says how the PID was
                                                                            sampled
``set_point_m``                 ``control.set_point_m``                     Y_sp is not given
``passive_supply_pressure_Pa``  ``control.passive_valve_voltage_V`` x K_sv  the THB's pressure is not given
``taper_fraction``              ``bearing.taper_fraction``                  the taper angle is given, not
                                                                            how much of a pad it covers
==============================  ==========================================  =============================

The PID's gains enter the loop only through their product with K_sv (the paper's 7.5 /
15 / 0.05 are kept, read per millimetre of gap error), so the valve gain stands for
both.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Sequence

from rigctl.config.loading import ConfigError

#: The parameters, in the order of every table and array.
PARAMETERS: tuple[str, ...] = ("valve_gain_Pa_per_V", "rate_hz", "set_point_m", "passive_supply_pressure_Pa",
                               "taper_fraction")
#: How each parameter is shown: label, unit, scale from SI to that unit.
DISPLAY: dict[str, tuple[str, str, float]] = {
    "valve_gain_Pa_per_V": ("valve gain K_sv", "kPa/V", 1e-3),
    "rate_hz": ("loop rate", "kHz", 1e-3),
    "set_point_m": ("set point", "um", 1e6),
    "passive_supply_pressure_Pa": ("passive supply pressure", "kPa", 1e-3),
    "taper_fraction": ("taper fraction", "-", 1.0),
}
#: The loop rates the configuration allows (``loop.rate_hz``), Hz.
RATE_LIMITS_HZ = (10.0, 20000.0)


@dataclass(frozen=True)
class Point:
    """One set of values of the unknowns (SI)."""

    valve_gain_Pa_per_V: float
    rate_hz: float
    set_point_m: float
    passive_supply_pressure_Pa: float
    taper_fraction: float

    def rounded(self) -> "Point":
        """Rounded to what a run can tell apart (3 significant digits of K_sv, 0.1 um,
        10 Pa, 0.01 of a pad), so that a case's name and its configuration agree."""
        return Point(float(f"{self.valve_gain_Pa_per_V:.3g}"), float(self.rate_hz),
                     round(self.set_point_m, 7), round(self.passive_supply_pressure_Pa, -1),
                     round(self.taper_fraction, 2))

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def describe(self) -> str:
        """``K_sv 270 kPa/V, loop 20 kHz, ...`` for reports."""
        parts = []
        for name in PARAMETERS:
            label, unit, scale = DISPLAY[name]
            parts.append(f"{label} {getattr(self, name) * scale:.4g} {unit}".rstrip(" -"))
        return ", ".join(parts)


@dataclass(frozen=True)
class Grid:
    """The values tried for each parameter (one value: held fixed, not identified)."""

    valve_gain_Pa_per_V: tuple[float, ...]
    rate_hz: tuple[float, ...]
    set_point_m: tuple[float, ...]
    passive_supply_pressure_Pa: tuple[float, ...]
    taper_fraction: tuple[float, ...]

    def __post_init__(self) -> None:
        for f in fields(self):
            values = tuple(sorted({float(v) for v in getattr(self, f.name)}))
            object.__setattr__(self, f.name, values)
        self.check()

    def check(self) -> None:
        """Raise :class:`ConfigError` naming the option and the value that is not allowed."""
        rules = {
            "valve_gain_Pa_per_V": ("--valve-gains-kPa-per-V", lambda v: v > 0, "positive"),
            "rate_hz": ("--rates-kHz", lambda v: RATE_LIMITS_HZ[0] <= v <= RATE_LIMITS_HZ[1],
                        f"{RATE_LIMITS_HZ[0] / 1e3:g}..{RATE_LIMITS_HZ[1] / 1e3:g} kHz (loop.rate_hz)"),
            "set_point_m": ("--set-points-um", lambda v: 0 < v <= 5e-3, "0..5000 um"),
            "passive_supply_pressure_Pa": ("--passive-pressures-kPa", lambda v: v >= 0, "0 or more"),
            "taper_fraction": ("--taper-fractions", lambda v: 0 < v < 1, "between 0 and 1"),
        }
        for name, (option, ok, allowed) in rules.items():
            values = getattr(self, name)
            if not values:
                raise ConfigError(f"{option}: needs at least one value")
            scale = DISPLAY[name][2]
            for v in values:
                if not (math.isfinite(v) and ok(v)):
                    raise ConfigError(f"{option} {v * scale:g}: must be {allowed}")

    def values(self, name: str) -> tuple[float, ...]:
        return getattr(self, name)

    def free(self) -> tuple[str, ...]:
        """The parameters with more than one value: the ones being identified."""
        return tuple(n for n in PARAMETERS if len(self.values(n)) > 1)

    def nearest(self, name: str, value: float) -> float:
        """The grid value nearest ``value`` (in log for the valve gain and the rate)."""
        log = name in ("valve_gain_Pa_per_V", "rate_hz")
        return min(self.values(name),
                   key=lambda v: abs(math.log(v / value)) if log and value > 0 else abs(v - value))

    def as_dict(self) -> dict[str, list[float]]:
        return {n: list(self.values(n)) for n in PARAMETERS}

    def replace(self, **values: Sequence[float] | None) -> "Grid":
        """A copy with some axes replaced (None keeps an axis)."""
        d: dict[str, Any] = {n: self.values(n) for n in PARAMETERS}
        d.update({k: tuple(v) for k, v in values.items() if v is not None})
        return Grid(**d)
