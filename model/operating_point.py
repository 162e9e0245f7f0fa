"""The film's operating point: the supply pressure that carries a load at a gap, and the
film's linear slopes there. One function for the control law's design and every study.

The slopes are those of the film force on the rotor, ``F(h, hdot, p_s) - A_off p_s``
(``A_off``: the chamber's area when its force is not part of the rig's film force):
stiffness ``K = -dF/dh``, damping ``B = -dF/dhdot`` and the force per supply pressure
``dF/dp_s``, a central difference of 1 % of ``p_s`` (at least 50 Pa) clipped at 0 Pa.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from model.film_table import NoSupplyPressure


@dataclass(frozen=True)
class OperatingPoint:
    """A gap, the load the film carries there, the supply pressure that does it and the
    film's slopes there (SI)."""

    gap_m: float
    load_N: float
    supply_pressure_Pa: float
    stiffness_N_per_m: float
    damping_Ns_per_m: float
    force_per_Pa_m2: float

    def as_dict(self) -> dict[str, float]:
        """The fields by name (what a study's results hold)."""
        return asdict(self)


def largest_supply_pressure_Pa(valve_gain_Pa_per_V: float, *valve_max_V: float) -> float:
    """The supply pressure the valve gives at the highest voltage a session can drive it
    to, Pa: its gain times the least of the valve maxima given (the control section's
    command limit, and the rig's own valve range where it is known), V."""
    return valve_gain_Pa_per_V * min(valve_max_V)


def operating_point(table: Any, h_m: float, load_N: float, chamber_off_m2: float, p_max_Pa: float,
                    *, saturate: bool = False) -> OperatingPoint:
    """The supply pressure in ``[0, p_max_Pa]`` that carries ``load_N`` (N) at gap ``h_m``
    (m) on the film ``table`` (a :class:`model.film_table.FilmTable`), and the slopes there.

    Raises :class:`~model.film_table.NoSupplyPressure` when no pressure in the range does
    (the film alone lifts the rotor there, or the valve cannot); with ``saturate`` the
    point is then taken at the end of the range a law will sit at (0 or ``p_max_Pa``),
    where it saturates, as any law must.
    """
    try:
        p = table.supply_pressure(load_N, h_m, p_max_Pa, chamber_off_m2)
    except NoSupplyPressure as e:
        if not saturate:
            raise
        p = 0.0 if e.too_much_at_zero else p_max_Pa

    def force(p_Pa: float) -> float:
        return table.force(h_m, p_Pa) - chamber_off_m2 * p_Pa

    _, dfdh, dfdv = table.force_and_slopes(h_m, p)
    dp = max(50.0, 0.01 * p)
    lo = max(0.0, p - dp)
    dfdp = (force(p + dp) - force(lo)) / (p + dp - lo)
    return OperatingPoint(gap_m=h_m, load_N=load_N, supply_pressure_Pa=p, stiffness_N_per_m=-dfdh,
                          damping_Ns_per_m=-dfdv, force_per_Pa_m2=dfdp)
