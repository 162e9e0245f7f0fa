"""Session states: the pure rules, and the loop enforcing them at drain time."""
import pytest

from rigctl.control.commands import Ticket
from rigctl.control.frame import INDEX
from rigctl.control.states import (ARMED, COMMANDS, IDLE, RUNNING, STOPPED, TRIPPED, CommandRefused,
                                   after, refusal, tripped_by_interlock)
from stand_in_loop import UM, make_loop


def test_every_state_allows_or_refuses_every_command_with_a_reason():
    for state in (IDLE, ARMED, RUNNING, TRIPPED, STOPPED):
        for cmd in COMMANDS:
            why = refusal(state, cmd, "gap low")
            assert why is None or (state.label in why and len(why) > 10)
    assert refusal(RUNNING, "pump") is None
    assert "held safe" in refusal(ARMED, "pump")
    assert "gap low" in refusal(TRIPPED, "disarm", "gap low")
    # Mode, manual voltage and pump while tripped: what the reset will apply (nothing is driven).
    assert all(refusal(TRIPPED, c) is None for c in ("mode", "manual_voltage", "pump"))
    assert refusal(TRIPPED, "trip") is None  # an E-stop is never refused while anything can be driven
    assert refusal(TRIPPED, "set_point") is None  # takes effect after the reset
    assert all(refusal(STOPPED, c) for c in COMMANDS)
    with pytest.raises(ValueError, match="allowed"):
        refusal(RUNNING, "launch")


def test_transitions():
    assert after(ARMED, "mode") == RUNNING
    assert after(RUNNING, "mode") == RUNNING
    assert after(RUNNING, "disarm") == ARMED
    assert after(RUNNING, "trip") == TRIPPED and after(ARMED, "trip") == TRIPPED
    assert after(TRIPPED, "reset", resume=ARMED) == ARMED
    assert after(TRIPPED, "reset", resume=RUNNING) == RUNNING
    assert after(TRIPPED, "trip") == TRIPPED
    assert all(after(s, "stop") == STOPPED for s in (IDLE, ARMED, RUNNING, TRIPPED))
    assert tripped_by_interlock(RUNNING) == TRIPPED and tripped_by_interlock(ARMED) == ARMED


def test_a_ticket_names_its_source():
    with pytest.raises(ValueError, match="allowed"):
        Ticket("trip", "radio")
    t = Ticket("trip", "console")
    assert not t.wait(0) and t.accepted is None
    t.settle(True, 1.5)
    assert t.wait(0) and t.accepted and t.t_s == 1.5


def states(ev):
    return [(d["from"], d["to"], d["source"]) for _, k, d in ev if k == "state"]


def test_armed_holds_the_outputs_safe_then_mode_starts_running_with_the_pump_off():
    loop, rig, frames, ev = make_loop(start="armed", mode="active")
    loop.run(n_ticks=20)
    assert loop.state == "armed"
    assert {f[INDEX["valve_voltage_V"]] for f in frames} == {0.0} and rig.in_safe_state
    assert states(ev) == [("idle", "armed", "loop")]
    with pytest.raises(CommandRefused, match="pump refused: armed"):
        loop.set_pump(True, source="console")
    t = loop.set_mode("manual", 2.0, source="socket")
    loop.run(n_ticks=5)
    assert t.accepted and loop.state == "running"
    assert states(ev)[-1] == ("armed", "running", "socket")
    assert frames[-1][INDEX["valve_voltage_V"]] == 2.0 and frames[-1][INDEX["pump_on"]] == 0
    loop.set_pump(True, source="plan")
    loop.run(n_ticks=2)
    assert frames[-1][INDEX["pump_on"]] == 1
    pump = [d for _, k, d in ev if k == "pump"]
    assert pump[-1]["source"] == "plan"
    loop.disarm()
    loop.run(n_ticks=2)
    assert loop.state == "armed" and frames[-1][INDEX["valve_voltage_V"]] == 0.0


def test_a_command_refused_at_drain_time_is_an_event_with_its_reason():
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=5)
    pump = loop.set_pump(False, source="socket")  # allowed when queued (running) ...
    loop.stop(source="console")                  # ... but the stop drained first ends the session
    loop._cmds.rotate(1)                          # the stop ahead of the pump in the queue
    loop.run(n_ticks=3)
    assert pump.wait(0) and pump.accepted is False and "stopped" in pump.reason
    refused = [d for _, k, d in ev if k == "refused"]
    assert refused == [{"command": "pump", "source": "socket", "state": "stopped",
                        "reason": pump.reason}]
    assert states(ev)[-1] == ("running", "stopped", "console")


def test_an_interlock_trip_and_a_reset_are_transitions():
    from rigctl.control.safety import SafetyMonitor
    safety = SafetyMonitor(min_gap_m=30 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6)
    loop, rig, frames, ev = make_loop(safety=safety, set_point_m=40 * UM)
    loop.run(n_ticks=50)
    rig.force = -30 * UM
    loop.run(n_ticks=100)
    assert loop.state == "tripped"
    trip = states(ev)[-1]
    assert trip == ("running", "tripped", "interlock")
    assert "min_gap_m" in [d for _, k, d in ev if k == "state"][-1]["reason"]
    with pytest.raises(CommandRefused, match="reset first"):
        loop.disarm()
    rig.force = 15 * UM
    loop.reset_safety(source="console")
    loop.run(n_ticks=1)
    # Back where the trip interrupted (the stand-in's probes then read stale: a new trip).
    assert ("tripped", "running", "console") in states(ev)


def test_stop_and_end_leave_the_session_stopped():
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=3)
    loop.stop(source="socket")
    loop.run(n_ticks=100)
    assert loop.state == "stopped" and states(ev)[-1] == ("running", "stopped", "socket")
    with pytest.raises(CommandRefused, match="stopped"):
        loop.trip()
    loop2, *_ , ev2 = make_loop()
    loop2.run(n_ticks=3)
    loop2.end(0.0015, "duration reached")
    assert loop2.state == "stopped" and states(ev2)[-1] == ("running", "stopped", "loop")
