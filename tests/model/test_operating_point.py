"""The one operating-point function: the supply pressure that carries a load, and the slopes there,
on a film whose force is linear in gap and supply pressure (closed form)."""
from __future__ import annotations

import pytest

from model.film_table import NoSupplyPressure
from model.operating_point import largest_supply_pressure_Pa, operating_point


class LinearFilm:
    """F(h, hdot, p) = G p - K h - B hdot: every slope constant."""

    G, K, B = 0.05, 2e7, 4e3  # m^2, N/m, N s/m

    def force(self, h_m: float, p_Pa: float, v: float = 0.0) -> float:
        return self.G * p_Pa - self.K * h_m - self.B * v

    def force_and_slopes(self, h_m: float, p_Pa: float, v: float = 0.0):
        return self.force(h_m, p_Pa, v), -self.K, -self.B

    def supply_pressure(self, load_N: float, h_m: float, p_max_Pa: float, chamber_off_m2: float = 0.0) -> float:
        lo, hi = (self.force(h_m, p) - chamber_off_m2 * p for p in (0.0, p_max_Pa))
        if not lo <= load_N <= hi:
            raise NoSupplyPressure(load_N, h_m, p_max_Pa, lo, hi)
        return (load_N + self.K * h_m) / (self.G - chamber_off_m2)


def test_the_pressure_that_carries_the_load_and_the_slopes_there():
    film, h, off = LinearFilm(), 40e-6, 0.01
    op = operating_point(film, h, 1000.0, off, 1e6)
    assert op.supply_pressure_Pa == pytest.approx((1000.0 + film.K * h) / (film.G - off))
    assert (op.stiffness_N_per_m, op.damping_Ns_per_m) == (film.K, film.B)
    assert op.force_per_Pa_m2 == pytest.approx(film.G - off)  # the chamber's share comes off
    assert op.as_dict()["gap_m"] == h and op.as_dict()["load_N"] == 1000.0


def test_no_pressure_in_range_is_refused_or_taken_at_the_end_the_law_sits_at():
    film, h = LinearFilm(), 40e-6
    with pytest.raises(NoSupplyPressure) as e:
        operating_point(film, h, 1e6, 0.0, 1e5)  # even 100 kPa carries too little
    assert not e.value.too_much_at_zero
    assert operating_point(film, h, 1e6, 0.0, 1e5, saturate=True).supply_pressure_Pa == 1e5
    low = operating_point(film, h, -2000.0, 0.0, 1e5, saturate=True)  # the film alone carries more
    assert low.supply_pressure_Pa == 0.0 and low.force_per_Pa_m2 == pytest.approx(film.G)  # clipped at 0 Pa


def test_the_largest_supply_pressure_is_at_the_least_valve_maximum():
    assert largest_supply_pressure_Pa(1e5, 10.0) == 1e6
    assert largest_supply_pressure_Pa(1e5, 10.0, 4.0) == 4e5
