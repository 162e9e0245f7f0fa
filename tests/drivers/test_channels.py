"""The channel map: calibration, inverse, range checks, configuration errors."""
from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.base import INPUT_CHANNELS
from drivers.channels import ChannelMap, ChannelMapConfig, OutputSafetyConfig
from drivers.errors import CalibrationError

POLY_GAP = {"kind": "polynomial", "unit": "m", "coefficients": [1e-5, 4.5e-5, 6e-7, -2e-8]}


def test_default_calibration_values():
    m = ChannelMap.default()
    si = m.to_si(np.array([10.0, 0.0, 5.0, 2.0, 3.0, 2.3]))
    # gap probes 0..10 V over 0..500 um; pressure 0..10 V over 0..100 kPa; temperature 0..100 degC
    np.testing.assert_allclose(si, [500e-6, 0.0, 250e-6, 100e-6, 30e3, 23.0], rtol=1e-12, atol=0)
    assert m.names == INPUT_CHANNELS
    assert m.units == ("m", "m", "m", "m", "Pa", "degC")


def test_linear_round_trip_is_exact():
    m = ChannelMap({"supply_pressure": {"unit": "Pa", "gain": 2.5e4, "offset": -1e3}})
    rng = np.random.default_rng(0)
    for _ in range(100):
        v = rng.uniform(-1.0, 11.0, 6)
        np.testing.assert_allclose(m.to_volts(m.to_si(v)), v, rtol=0, atol=1e-12)
    assert m.to_si(np.zeros(6))[4] == -1e3


def test_polynomial_calibration_and_inverse():
    m = ChannelMap({"gap_2": POLY_GAP})
    si = m.to_si(np.full(6, 3.0))
    c = POLY_GAP["coefficients"]
    assert si[1] == pytest.approx(c[0] + c[1] * 3 + c[2] * 9 + c[3] * 27, rel=1e-14)
    assert si[0] == pytest.approx(150e-6)  # other channels keep the default
    for x in np.linspace(0.0, 10.0, 41):
        volts = np.full(6, x)
        back = m.to_volts(m.to_si(volts))
        # stated accuracy: SI reproduced to 1e-12 of the span, volts to 1e-9 V
        np.testing.assert_allclose(back, volts, rtol=0, atol=1e-9)


def test_polynomial_inverse_decreasing_and_beyond_range():
    dec = {"kind": "polynomial", "unit": "degC", "coefficients": [100.0, -8.0, -0.2],
           "min_V": 0.0, "max_V": 10.0}
    m = ChannelMap({"inflow_temperature": dec})
    for x in (0.0, 0.3, 4.0, 9.99, 10.0):
        si = m.to_si(np.full(6, x))
        assert m.to_volts(si)[5] == pytest.approx(x, abs=1e-9)
    # beyond the range: linear extrapolation with the end slope (d/dV at 10 V = -12 degC/V)
    si_end = m.to_si(np.full(6, 10.0))[5]
    out = m.to_volts(np.array([0, 0, 0, 0, 0, si_end - 12.0]))[5]
    assert out == pytest.approx(11.0, abs=1e-9)


def test_in_range_flags_out_of_range_and_nan():
    m = ChannelMap({"gap_3": {"unit": "m", "gain": 50e-6, "min_V": 0.5, "max_V": 9.5}})
    ok = m.in_range(np.array([0.0, 10.0, 0.49, 5.0, -0.01, np.nan]))
    assert ok.tolist() == [True, True, False, True, False, False]
    assert m.in_range(np.array([5.0, 5.0, 9.5, 5.0, 10.0, 0.0])).all()
    assert not m.in_range(np.array([5.0, 5.0, 9.51, 5.0, 5.0, 5.0]))[2]


def test_valve_identity_and_gain():
    m = ChannelMap.default()
    assert m.valve_to_volts(3.3) == 3.3 and m.valve_from_volts(3.3) == 3.3
    assert m.valve_range_V == (-10.0, 10.0)
    amp = ChannelMap({"valve": {"unit": "V", "gain": 2.0, "offset": 0.5, "min_V": -5, "max_V": 5}})
    # amplifier: valve = 2 * daq + 0.5
    assert amp.valve_to_volts(4.5) == pytest.approx(2.0)
    assert amp.valve_from_volts(2.0) == pytest.approx(4.5)
    poly = ChannelMap({"valve": {"kind": "polynomial", "unit": "V", "coefficients": [0.0, 1.0, 0.01],
                                 "min_V": 0.0, "max_V": 10.0}})
    assert poly.valve_from_volts(poly.valve_to_volts(7.0)) == pytest.approx(7.0, abs=1e-12)


@pytest.mark.parametrize(
    "channel, cfg, message",
    [
        ("gap_1", {"unit": "m", "gain": 0.0}, "gain must be finite and non-zero, got gain=0.0"),
        ("gap_1", {"unit": "m"}, "gain is required"),
        ("gap_1", {"unit": "um", "gain": 50.0}, "gap_1.unit must be 'm'.*got 'um'"),
        ("supply_pressure", {"unit": "bar", "gain": 0.1}, "supply_pressure.unit must be 'Pa'"),
        ("gap_4", {"unit": "m", "gain": 1e-5, "min_V": 5, "max_V": 1}, "min_V=5.0 V, max_V=1.0 V"),
        ("gap_2", {"kind": "polynomial", "unit": "m", "coefficients": [0.0]}, "at least 2 entries"),
        ("gap_2", {"kind": "polynomial", "unit": "m", "coefficients": [0.0, 1.0], "gain": 1.0},
         "only allowed with kind = 'linear'"),
        ("gap_2", {"kind": "polynomial", "unit": "m", "coefficients": [0.0, 1.0, -0.2]},
         r"not strictly monotonic.*\[0.0, 10.0\] V.*near 2.5 V"),
        ("gap_2", {"kind": "cubic", "unit": "m"}, "kind"),
        ("gap_2", {"unit": "m", "gain": 1e-5, "gain_m_per_V": 1.0}, "gain_m_per_V"),
    ],
)
def test_bad_calibration_names_key_and_value(channel, cfg, message):
    with pytest.raises(ValidationError, match=message) as info:
        ChannelMapConfig.model_validate({channel: cfg})
    assert channel in str(info.value)


def test_unknown_channel_refused():
    with pytest.raises(ValidationError, match="gap_5"):
        ChannelMapConfig.model_validate({"gap_5": {"unit": "m", "gain": 1e-5}})


def test_output_safety_config():
    c = OutputSafetyConfig(valve_min_V=0.0, valve_max_V=10.0)
    assert c.clip_valve(11.0) == 10.0 and c.clip_valve(-1.0) == 0.0 and c.clip_valve(4.0) == 4.0
    assert c.clip_valve(float("nan")) == c.safe_valve_voltage_V
    with pytest.raises(CalibrationError, match=r"safe_valve_voltage_V=-1.0 V is outside .*\[0.0, 10.0\]"):
        OutputSafetyConfig(valve_min_V=0.0, valve_max_V=10.0, safe_valve_voltage_V=-1.0).safe_output_V()


def test_the_safe_valve_voltage_is_in_valve_volts_through_the_valve_calibration():
    # An amplifier of gain 2 between the DAQ and the valve: 6 V at the valve is 3 V out of the DAQ,
    # the safe state's as every tick's command.
    cm = ChannelMap({"valve": {"unit": "V", "gain": 2.0, "min_V": -10.0, "max_V": 10.0}})
    c = OutputSafetyConfig(valve_min_V=0.0, valve_max_V=5.0, safe_valve_voltage_V=6.0)
    assert c.safe_output_V(cm) == pytest.approx(3.0)
    assert c.clip_valve(float("nan"), c.safe_output_V(cm)) == pytest.approx(3.0)
    with pytest.raises(CalibrationError, match=r"safe_valve_voltage_V=12.0 V needs an output of 6 V through the "
                                               r"valve calibration, which is outside .*\[0.0, 5.0\] V"):
        OutputSafetyConfig(valve_min_V=0.0, valve_max_V=5.0, safe_valve_voltage_V=12.0).safe_output_V(cm)
