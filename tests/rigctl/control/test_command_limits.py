"""Commands within the limits, from every source: set points inside the gap limits, a manual
valve voltage the pressure limit allows, a reset that resumes from the safe command, and the
operator's choice of what the reset applies while tripped."""
import pytest

from drivers.channels import ChannelMap
from rigctl.config.loading import ConfigError
from rigctl.control.command_limits import CommandLimits
from rigctl.control.frame import INDEX
from rigctl.control.safety import SafetyMonitor
from rigctl.control.states import CommandRefused
from rigctl.operator.dispatch import execute
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig, command_limits, nominal_valve_gain
from rigctl.studies.sweep import QUICK_SETS
from stand_in_loop import UM, make_loop

V = INDEX["valve_voltage_V"]


def limited_loop(**kw):
    """The stand-in loop with the gap limits 5..150 um and a 0.9 V manual ceiling (900 kPa at 1 MPa/V;
    the stand-in's pressure transducer reads 300 kPa)."""
    safety = SafetyMonitor(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=9e5)
    loop, rig, frames, ev = make_loop(safety=safety, passive_valve_voltage_V=0.5, **kw)
    loop.limit_manual_pressure(1e6)
    return loop, rig, frames, ev


def test_the_manual_ceiling_is_the_voltage_of_the_pressure_limit():
    lim = CommandLimits(5e-6, 400e-6, 0.0, 10.0).with_valve_gain(1e5, 9e4)
    assert lim.manual_max_V == pytest.approx(0.9)
    assert CommandLimits(5e-6, 400e-6, 0.0, 10.0).manual_max_V == 10.0  # no valve gain: the valve's range
    with pytest.raises(ValueError, match=r"valve_voltage_V=1.0 V; allowed: 0.0 .. 0.9 V \(0.9 V x 100000 Pa/V"):
        lim.manual_voltage(1.0)
    assert lim.manual_voltage(0.9) == 0.9


@pytest.mark.parametrize("words, message", [
    (["set-point", "1e-9"], "set-point: set_point_m=1e-09 m; allowed: between safety.min_gap_m = 5e-06 m"),
    (["set-point", "4.9e-3"], "and safety.max_gap_m = 0.00015 m"),
    (["ramp", "200e-6", "1e-6"], "set_point_m=0.0002 m; allowed: between"),
    (["valve", "10"], "valve_voltage_V=10.0 V; allowed: 0.0 .. 0.9 V (0.9 V x 1e+06 Pa/V"),
])
def test_a_command_beyond_the_limits_is_refused_with_them(words, message):
    loop, rig, frames, ev = limited_loop()
    loop.run(n_ticks=5)
    reply = execute(loop, words, "socket", wait_s=0.0)
    assert reply["ok"] is False and message in reply["error"]
    assert not loop._cmds  # nothing was queued
    with pytest.raises(ValueError, match="allowed"):
        loop.set_mode("manual", 5.0, source="plan")


def test_manual_without_a_voltage_holds_the_applied_one_capped_at_the_ceiling():
    loop, rig, frames, ev = limited_loop()
    loop.run(n_ticks=200)  # the PID drives well above 0.9 V to reach 40 um on the stand-in
    assert frames[-1][V] > 0.9
    loop.set_mode("manual", source="console")
    loop.run(n_ticks=3)
    assert frames[-1][V] == pytest.approx(0.9)
    mode = [d for _, k, d in ev if k == "mode"][-1]
    assert mode["limited_to_V"] == pytest.approx(0.9)


def test_reset_resumes_from_the_safe_voltage_never_the_one_that_tripped():
    loop, rig, frames, ev = limited_loop(mode="manual", manual_valve_voltage_V=0.8)
    loop.run(n_ticks=10)
    assert frames[-1][V] == 0.8
    loop.trip("e-stop", source="console")
    loop.run(n_ticks=5)
    assert loop.state == "tripped" and frames[-1][V] == 0.0
    loop.reset_safety(source="console")
    loop.run(n_ticks=5)
    assert loop.state == "running" and loop.mode == "manual"
    assert [f[V] for f in list(frames)[-5:]] == [0.0] * 5  # the safe voltage, not the 0.8 V it tripped at
    reset = [d for _, k, d in ev if k == "reset"][-1]
    assert reset["valve_voltage_V"] == 0.0 and reset["mode"] == "manual"


def test_while_tripped_the_operator_chooses_what_the_reset_applies():
    loop, rig, frames, ev = limited_loop()
    loop.run(n_ticks=10)
    loop.trip("e-stop", source="console")
    loop.run(n_ticks=2)
    # Refused before: now the choice for the reset; nothing is driven meanwhile.
    for ticket in (loop.set_mode("manual", source="socket"), loop.set_manual_voltage(0.3, source="socket"),
                   loop.set_pump(False, source="socket")):
        loop.run(n_ticks=2)
        assert ticket.accepted
    assert loop.state == "tripped" and frames[-1][V] == 0.0
    chosen = [d for _, k, d in ev if k in ("mode", "manual_voltage", "pump")]
    assert [d["applies_at"] for d in chosen] == ["reset"] * 3
    loop.reset_safety(source="socket")
    loop.run(n_ticks=3)
    assert loop.state == "running" and loop.mode == "manual"
    assert frames[-1][V] == 0.3 and frames[-1][INDEX["pump_on"]] == 0
    reset = [d for _, k, d in ev if k == "reset"][-1]
    assert reset["chosen_while_tripped"] == ["manual_voltage", "mode", "pump"]
    loop.trip("again")
    loop.run(n_ticks=1)
    with pytest.raises(CommandRefused, match="disarm refused: tripped"):
        loop.disarm()


@pytest.fixture(scope="module")
def observer_loop():
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"'])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 1)
    loop = build_loop(cfg, rig, cm, None, None)
    yield cfg, loop
    rig.close()


def test_the_session_loop_has_the_configurations_limits(observer_loop):
    cfg, loop = observer_loop
    assert loop.limits == command_limits(cfg, nominal_valve_gain(cfg))
    assert loop.limits.manual_max_V == pytest.approx(0.9)  # config/sim.toml: 90 kPa at 100 kPa/V
    assert (loop.limits.min_gap_m, loop.limits.max_gap_m) == (5e-6, 400e-6)


def test_gains_under_the_observer_law_are_refused_from_every_source(observer_loop):
    _, loop = observer_loop
    for source in ("socket", "console", "plan", "python"):
        with pytest.raises(CommandRefused, match='gains refused: the control law is observer'):
            loop.set_gains(1.0, 2.0, 0.0, source=source)
    reply = execute(loop, ["gains", "1", "2", "0"], "socket", wait_s=0.0)
    assert reply["ok"] is False and "no PID gains" in reply["error"]


def test_a_configured_passive_voltage_above_the_pressure_limit_is_a_configuration_error():
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"', "control.passive_valve_voltage_V=2"])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 1)
    try:
        with pytest.raises(ConfigError, match=r"control.passive_valve_voltage_V=2.0 V; allowed: 0.0 .. 0.9 V"):
            build_loop(cfg, rig, cm, None, None)
    finally:
        rig.close()
