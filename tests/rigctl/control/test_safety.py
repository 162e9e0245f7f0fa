"""Safety monitor: limits, watchdog, warning band, latching and reset."""
from __future__ import annotations

import math

import pytest

from rigctl.control import layout as L
from rigctl.control.frame import SafetyState, TripCause
from rigctl.control.safety import SafetyMonitor

UM = 1e-6


def mon(**kw):
    base = dict(min_gap_m=10 * UM, max_gap_m=200 * UM, max_supply_pressure_Pa=5e5,
                min_healthy_sensors=2, max_consecutive_late=3, warn_gap_margin_m=5 * UM, limit_ticks=1)
    base.update(kw)
    return SafetyMonitor(**base)


def test_ok_in_the_middle():
    s = mon()
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK
    assert s.reason == "" and not s.tripped


@pytest.mark.parametrize("gap, p, n, word", [
    (9 * UM, 2e5, 4, "min_gap_m"),
    (201 * UM, 2e5, 4, "max_gap_m"),
    (50 * UM, 6e5, 4, "max_supply_pressure_Pa"),
    (50 * UM, 2e5, 1, "min_healthy_sensors"),
    (math.nan, 2e5, 0, "no gap estimate"),
])
def test_trips_and_latches(gap, p, n, word):
    s = mon()
    assert s.update(gap, p, n) == SafetyState.TRIPPED
    assert word in s.reason
    # Latched: good signals do not clear it.
    for _ in range(10):
        assert s.update(50 * UM, 2e5, 4) == SafetyState.TRIPPED
    assert word in s.reason
    s.reset()
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK


def test_warning_band_not_latched():
    s = mon()
    assert s.update(13 * UM, 2e5, 4) == SafetyState.WARNING  # within 5 um of the 10 um minimum
    assert "gap" in s.reason
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK
    assert s.update(50 * UM, 4.6e5, 4) == SafetyState.WARNING  # above 90 % of max pressure
    assert s.update(50 * UM, 2e5, 3) == SafetyState.WARNING  # a sensor lost, enough left
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK


def test_watchdog_counts_missed_deadlines_in_a_row_not_ticks():
    s = mon(max_consecutive_late=3)
    assert s.update(50 * UM, 2e5, 4, missed=1) == SafetyState.WARNING
    assert s.update(50 * UM, 2e5, 4, missed=1) == SafetyState.WARNING
    assert s.late_count == 2
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK  # streak broken
    for _ in range(2):
        assert s.update(50 * UM, 2e5, 4, missed=1) == SafetyState.WARNING
    assert s.update(50 * UM, 2e5, 4, missed=1) == SafetyState.TRIPPED
    assert s.cause == TripCause.LATE and "3 deadlines missed or late in a row" in s.reason
    # A loop that stood still for a second is one tick, 2000 deadlines at 2 kHz: at once.
    s = mon(max_consecutive_late=50)
    assert s.update(50 * UM, 2e5, 4, missed=2000) == SafetyState.TRIPPED and s.cause == TripCause.LATE


def test_a_gap_between_ticks_longer_than_max_stall_s_trips_at_once():
    s = mon(max_stall_s=0.01, max_consecutive_late=0)
    assert s.update(50 * UM, 2e5, 4, elapsed_s=5.5e-3) == SafetyState.OK  # 5 ms: rides through
    assert s.update(50 * UM, 2e5, 4, elapsed_s=0.0101) == SafetyState.TRIPPED
    assert s.cause == TripCause.STALL
    assert s.reason == "the loop stood still 10.1 ms beyond its period (max_stall_s 10.0 ms)"
    assert (s.S[L.S_CAUSE_VALUE], s.S[L.S_CAUSE_LIMIT]) == (0.0101, 0.01)
    s = mon(max_stall_s=0.0)  # off
    assert s.update(50 * UM, 2e5, 4, elapsed_s=5.0) == SafetyState.OK


def test_the_time_a_failed_read_waited_for_the_device_is_not_a_stall():
    # A device that stops answering costs its reply timeout every tick: that is the failed
    # reads' to count (read_failed), not the loop standing still.
    s = mon(max_stall_s=0.01, max_consecutive_late=0, max_failed_reads=3)
    assert s.update(50 * UM, 2e5, 4, read_ok=False, elapsed_s=5e-4) == SafetyState.OK
    assert s.update(50 * UM, 2e5, 4, read_ok=False, elapsed_s=0.03) != SafetyState.TRIPPED
    assert s.update(50 * UM, 2e5, 4, read_ok=False, elapsed_s=0.03) == SafetyState.TRIPPED
    assert s.cause == TripCause.READ_FAILED
    # ... and a reading that comes back after a slow failed read is no stall either.
    s = mon(max_stall_s=0.01, max_consecutive_late=0, max_failed_reads=3)
    s.update(50 * UM, 2e5, 4, read_ok=False, elapsed_s=5e-4)
    assert s.update(50 * UM, 2e5, 4, elapsed_s=0.03) != SafetyState.TRIPPED
    # After a good reading the stall check is back.
    assert s.update(50 * UM, 2e5, 4, elapsed_s=0.03) == SafetyState.TRIPPED and s.cause == TripCause.STALL


def test_watchdog_lateness_threshold():
    s = mon(max_consecutive_late=2, late_threshold_s=1e-4)
    assert s.update(50 * UM, 2e5, 4, lateness_s=5e-5) == SafetyState.OK
    assert s.update(50 * UM, 2e5, 4, lateness_s=2e-4) == SafetyState.WARNING
    assert s.update(50 * UM, 2e5, 4, lateness_s=2e-4) == SafetyState.TRIPPED


def test_watchdog_off():
    s = mon(max_consecutive_late=0)
    for _ in range(100):
        st = s.update(50 * UM, 2e5, 4, missed=1)
    assert st == SafetyState.WARNING


def test_limit_ticks_debounce():
    s = mon(limit_ticks=3)
    assert s.update(5 * UM, 2e5, 4) == SafetyState.WARNING
    assert s.update(5 * UM, 2e5, 4) == SafetyState.WARNING
    assert s.update(50 * UM, 2e5, 4) == SafetyState.OK  # one good tick resets the count
    for _ in range(2):
        s.update(5 * UM, 2e5, 4)
    assert s.update(5 * UM, 2e5, 4) == SafetyState.TRIPPED


def test_external_trip():
    s = mon()
    s.trip("operator stop")
    assert s.update(50 * UM, 2e5, 4) == SafetyState.TRIPPED
    assert s.reason == "operator stop"


@pytest.mark.parametrize("kwargs, word", [
    ({"min_gap_m": 0}, "min_gap_m"),
    ({"min_gap_m": 300 * UM}, "max_gap_m"),
    ({"max_supply_pressure_Pa": -1}, "max_supply_pressure_Pa"),
    ({"min_healthy_sensors": 5}, "min_healthy_sensors"),
    ({"max_consecutive_late": -1}, "max_consecutive_late"),
    ({"limit_ticks": 0}, "limit_ticks"),
    ({"warn_pressure_fraction": 1.5}, "warn_pressure_fraction"),
])
def test_bad_parameters(kwargs, word):
    with pytest.raises(ValueError, match=word):
        mon(**kwargs)
