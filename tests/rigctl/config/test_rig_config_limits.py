"""The configuration refuses limits the sensors cannot see; the valve's output calibration is applied."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.channels import ChannelMap
from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.control.frame import to_columns
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.sweep import QUICK_SETS


@pytest.mark.parametrize("sets, words", [
    (["safety.max_supply_pressure_Pa=150e3"], ["safety.max_supply_pressure_Pa = 150000 Pa",
                                               "full scale of channels.supply_pressure (100000 Pa"]),
    (["channels.gap_1.max_V=1.2"], ["safety.max_gap_m = 0.0004 m", "channels.gap_N (6e-05 m"]),
    (["safety.max_inflow_temperature_C=120"], ["safety.max_inflow_temperature_C", "channels.inflow_temperature"]),
    (["control.set_point_m=3e-6"], ["control.set_point_m = 3e-06 m", "safety.min_gap_m = 5e-06 m"]),
    (["control.set_point_m=450e-6"], ["control.set_point_m = 0.00045 m", "safety.max_gap_m = 0.0004 m"]),
])
def test_limits_beyond_what_the_sensors_see_are_refused(sets, words):
    with pytest.raises(ConfigError) as e:
        load_rig_config(None, sets)
    for w in words:
        assert w in str(e.value)


def test_the_cli_names_the_limit_and_the_channel(capsys, tmp_path):
    assert main(["run", "--clock", "virtual", "--duration", "0.1", "--out", str(tmp_path),
                 "--set", "safety.max_supply_pressure_Pa=150e3"]) == 2
    err = capsys.readouterr().err
    assert "safety.max_supply_pressure_Pa" in err and "channels.supply_pressure" in err
    assert not any(tmp_path.iterdir())  # nothing recorded, nothing driven


def test_the_valve_channel_calibration_reaches_the_valve():
    # An amplifier of gain 2 between DAQ and valve: the loop writes half the valve voltage,
    # and the simulated valve (behind the same calibration) sees the commanded voltage.
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"', "channels.valve.gain=2.0"])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 1)
    frames = []
    loop = build_loop(cfg, rig, cm, frames.append, None)
    try:
        loop.run(0.5)
        c = to_columns(frames)
        assert np.allclose(c["valve_output_V"], c["valve_voltage_V"] / 2.0)
        assert rig.truth().extra["valve_voltage_V"] == pytest.approx(c["valve_voltage_V"][-1], rel=1e-12)
    finally:
        rig.close()
    assert abs(np.mean(c["gap_m"][-200:]) - 99e-6) < 1e-6  # held as without an amplifier


@pytest.mark.parametrize("sets, message", [
    ([], "serial.safe_valve_voltage_V=11.0 V is outside the allowed range [valve_min_V, valve_max_V] = [-10.0, 10.0] V"),
    (["channels.valve.gain=2.0"], None),  # 11 V at the valve is 5.5 V out: allowed
    (["channels.valve.gain=0.5"], "serial.safe_valve_voltage_V=11.0 V needs an output of 22 V through the valve "
                                  "calibration, which is outside the allowed range"),
])
def test_the_hardware_safe_valve_voltage_is_checked_in_valve_volts(sets, message):
    cfg, _ = load_rig_config(None, ['rig.backend="serial"', 'serial.port="/dev/null"', "serial.safe_valve_voltage_V=11",
                                    *sets])
    if message is None:
        assert build_rig(cfg, ChannelMap(cfg.channels))._safe_out_V == pytest.approx(5.5)
        return
    with pytest.raises(ConfigError) as e:
        build_rig(cfg, ChannelMap(cfg.channels))
    assert message in str(e.value)
