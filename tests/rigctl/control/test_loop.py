"""The control loop on a tiny fake rig (first-order plant), on the virtual clock."""
from __future__ import annotations

import gc
import threading

import numpy as np
import pytest

from drivers.base import RawSample
from rigctl.control.clock import RealClock, VirtualClock
from rigctl.control.estimate import GapEstimator
from rigctl.control.frame import FIELD_NAMES, INDEX, Mode, SafetyState, to_columns
from rigctl.control.loop import DEFAULT_RATE_HZ, ControlLoop
from rigctl.control.pid import PID
from rigctl.control.safety import SafetyMonitor

from fake_time import FakeTime
from stand_in_loop import C_PER_V, M_PER_V, PA_PER_V, UM, FirstOrderRig, StandInChannels, make_loop

def col(frames, name):
    return [f[INDEX[name]] for f in frames]


def test_default_rate():
    assert DEFAULT_RATE_HZ == 2000.0


def test_frames_every_tick_schema_and_timing():
    loop, rig, frames, ev = make_loop()
    summary = loop.run(n_ticks=500)
    assert summary["ticks"] == 500 and len(frames) == 500
    assert all(len(f) == len(FIELD_NAMES) for f in frames)
    arr = to_columns(list(frames))
    assert list(arr["tick"]) == list(range(500))
    assert np.allclose(arr["t_s"], np.arange(500) * 5e-4)
    assert np.allclose(arr["period_s"], 5e-4)
    assert np.all(arr["lateness_s"] == 0.0) and np.all(arr["missed_ticks"] == 0)
    assert np.all(arr["compute_s"] > 0.0)
    assert np.all(arr["mode"] == Mode.ACTIVE) and np.all(arr["safety"] == SafetyState.OK)
    assert np.all(arr["sensor_ok"] == 0b1111)
    # Raw and SI channels agree through the channel map.
    assert np.allclose(arr["gap_1_m"], arr["raw_gap_1_V"] * M_PER_V)
    assert np.allclose(arr["supply_pressure_Pa"], arr["raw_supply_pressure_V"] * PA_PER_V)
    # Error is set point minus estimate; P/I/D terms sum to the command when unsaturated.
    assert np.allclose(arr["error_m"], arr["set_point_m"] - arr["gap_m"])
    # Truth absent on this rig: NaN / 0.
    assert np.all(np.isnan(arr["true_gap_m"])) and np.all(arr["contact"] == 0)
    assert rig.opened and rig.in_safe_state  # left in the safe state
    assert [k for _, k, _ in ev if k != "state"] == ["start", "stop"]


def test_truth_fields_when_the_rig_has_them():
    loop, rig, frames, _ = make_loop(rig=FirstOrderRig(with_truth=True))
    loop.run(n_ticks=3)
    f = frames[-1]
    assert f[INDEX["external_force_N"]] == -1.0 and f[INDEX["film_force_N"]] == 2.0
    assert f[INDEX["power_loss_W"]] == 4.0 and f[INDEX["true_gap_m"]] > 0


def test_active_holds_set_point_passive_does_not():
    loop, rig, frames, _ = make_loop(mode="active", set_point_m=50 * UM)
    loop.run(duration_s=1.0)
    assert len(frames) == 2000  # duration / period ticks on the virtual clock
    assert frames[-1][INDEX["gap_m"]] == pytest.approx(50 * UM, abs=0.05 * UM)
    # The command is P + I + D (unsaturated at the end).
    f = frames[-1]
    assert f[INDEX["valve_voltage_V"]] == pytest.approx(
        f[INDEX["p_term_V"]] + f[INDEX["i_term_V"]] + f[INDEX["d_term_V"]])
    loop, rig, frames, _ = make_loop(mode="passive", set_point_m=50 * UM, passive_valve_voltage_V=5.0)
    loop.run(duration_s=1.0)
    assert set(col(frames, "valve_voltage_V")) == {5.0}
    assert set(col(frames, "mode")) == {Mode.PASSIVE}
    assert frames[-1][INDEX["gap_m"]] == pytest.approx(40 * UM, abs=0.05 * UM)  # h_base + k * 5 V


def test_active_start_is_bumpless_from_the_initial_voltage():
    loop, rig, frames, _ = make_loop(mode="active", set_point_m=60 * UM, passive_valve_voltage_V=5.0)
    loop.run(n_ticks=3)
    v = col(frames, "valve_voltage_V")
    assert v[0] == 5.0  # tick 0: hand over at the initial voltage
    # Then it moves by the integral increment Ki e dt = 20 * 20 * 5e-4 = 0.2 V (the
    # P term, 0.05 * 20 = 1 V, is not added on top: no bump).
    assert v[1] - 5.0 == pytest.approx(0.2, abs=0.005)


def test_bumpless_passive_to_active_switch():
    loop, rig, frames, ev = make_loop(mode="passive", set_point_m=45 * UM, passive_valve_voltage_V=5.0)
    loop.run(n_ticks=400)
    loop.set_mode("active")
    loop.run(n_ticks=5)
    v = col(frames, "valve_voltage_V")
    m = col(frames, "mode")
    k = m.index(Mode.ACTIVE)
    assert k == 400
    assert v[k] == 5.0  # the switch tick applies the last voltage
    # Afterwards the voltage moves only by small increments (error 5 um: P = 0.25 V,
    # I step = 20 * 5 * 5e-4 = 0.05 V): no P jump.
    assert abs(v[k + 1] - v[k]) < 0.06
    kinds = [(kind, d) for _, kind, d in ev if kind == "mode"]
    assert kinds[0][1]["from"] == "passive" and kinds[0][1]["to"] == "active"


def test_manual_mode_bumpless_in_and_operator_voltage():
    loop, rig, frames, ev = make_loop(mode="active", set_point_m=45 * UM)
    loop.run(n_ticks=300)
    last = frames[-1][INDEX["valve_voltage_V"]]
    loop.set_mode("manual")
    loop.run(n_ticks=10)
    assert col(frames, "valve_voltage_V")[300:310] == [last] * 10  # holds the applied voltage
    assert set(col(frames, "mode")[300:]) == {Mode.MANUAL}
    loop.set_manual_voltage(7.0)
    loop.run(n_ticks=2)
    assert frames[-1][INDEX["valve_voltage_V"]] == 7.0
    # Back to active: continues from 7 V.
    loop.set_mode("active")
    loop.run(n_ticks=2)
    assert frames[-2][INDEX["valve_voltage_V"]] == 7.0
    assert abs(frames[-1][INDEX["valve_voltage_V"]] - 7.0) < 0.5


def test_slew_limit():
    loop, rig, frames, _ = make_loop(mode="manual", manual_valve_voltage_V=0.0, slew_V_per_s=1000.0)
    loop.run(n_ticks=2)
    loop.set_manual_voltage(10.0)
    loop.run(n_ticks=30)
    v = col(frames, "valve_voltage_V")
    steps = np.diff(v)
    assert np.max(steps) == pytest.approx(0.5)  # 1000 V/s * 0.5 ms
    assert v[-1] == 10.0


def test_set_point_ramp_and_gain_change_through_commands():
    loop, rig, frames, ev = make_loop(mode="active", set_point_m=40 * UM)
    loop.run(n_ticks=200)
    loop.set_set_point(50 * UM, ramp_rate_m_s=1e-3)  # 1 um/ms = 0.5 um per tick
    loop.run(n_ticks=30)
    sp = col(frames, "set_point_m")
    assert sp[200] == pytest.approx(40.5 * UM)
    assert sp[219] == pytest.approx(50 * UM)
    assert sp[229] == pytest.approx(50 * UM)
    before = frames[-1][INDEX["valve_voltage_V"]]
    loop.set_gains(kp=0.1)
    loop.run(n_ticks=1)
    assert abs(frames[-1][INDEX["valve_voltage_V"]] - before) < 0.1
    assert loop.pid.kp == 0.1
    kinds = [k for _, k, _ in ev]
    assert "set_point" in kinds and "gains" in kinds


def test_commands_from_another_thread_are_applied_at_tick_start():
    loop, rig, frames, ev = make_loop(mode="active")
    done = threading.Event()

    def operator():
        loop.set_set_point(45 * UM, ramp_rate_m_s=None)
        loop.mark("hello")
        done.set()

    th = threading.Thread(target=operator)
    th.start()
    th.join()
    assert done.is_set()
    loop.run(n_ticks=2)
    assert frames[0][INDEX["set_point_m"]] == 45 * UM
    kinds = [k for _, k, _ in ev if k != "state"]
    assert kinds == ["start", "set_point", "mark", "stop"]


def test_stop_command_ends_run():
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=10)
    loop.stop()
    summary = loop.run(n_ticks=1000)
    assert summary["ticks"] == 1
    assert rig.in_safe_state


def test_trip_commands_safe_state_then_reset_resumes_bumplessly():
    safety = SafetyMonitor(min_gap_m=30 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6)
    loop, rig, frames, ev = make_loop(mode="active", safety=safety, set_point_m=40 * UM)
    loop.run(n_ticks=100)
    writes_before = len(rig.writes)
    rig.force = -30 * UM  # a disturbance pushes the gap under 30 um
    loop.run(n_ticks=200)
    st = col(frames, "safety")
    assert SafetyState.TRIPPED in st
    k = st.index(SafetyState.TRIPPED)
    # From the trip on: safe state every tick, no writes, frames record the safe voltage.
    assert all(s == SafetyState.TRIPPED for s in st[k:])
    assert all(v == 0.0 for v in col(frames, "valve_voltage_V")[k:])
    assert len(rig.writes) == writes_before + (k - 100)
    trips = [d for _, kind, d in ev if kind == "safety" and d["to"] == "tripped"]
    assert trips and "min_gap_m" in trips[0]["reason"]
    # Latched although the disturbance goes.
    rig.force = 15 * UM  # the safe state (0 V) now leaves the gap at 35 um
    loop.run(n_ticks=50)
    assert frames[-1][INDEX["safety"]] == SafetyState.TRIPPED
    # Reset: control resumes from the safe voltage without a jump.
    loop.reset_safety()
    loop.run(n_ticks=3)
    assert frames[-3][INDEX["safety"]] != SafetyState.TRIPPED
    assert frames[-3][INDEX["valve_voltage_V"]] == 0.0
    assert abs(frames[-2][INDEX["valve_voltage_V"]]) < 0.5


def test_operator_trip():
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=5)
    loop.trip("e-stop")
    loop.run(n_ticks=5)
    assert set(col(frames, "safety")[5:]) == {SafetyState.TRIPPED}
    assert loop.safety.reason == "e-stop"


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_safe_state_on_exception_and_reraise(exc):
    rig = FirstOrderRig(fail_at_read=50, fail_exc=exc)
    loop, rig, frames, ev = make_loop(rig=rig)
    with pytest.raises(exc):
        loop.run(n_ticks=100)
    assert rig.in_safe_state and rig.safe_calls >= 1
    assert len(frames) == 49  # every completed tick was published
    assert ev[-1][1] == "error" and ev[-1][2]["type"] == exc.__name__


def test_exception_in_publish_still_safe():
    rig = FirstOrderRig()

    def bad_publish(frame):
        raise OSError("queue gone")

    loop = ControlLoop(rig, StandInChannels(), GapEstimator(mode="sensor"), PID(kp=0.05, ki=20.0, kd=0.0,
                       output_limits=(0, 10), error_scale=1e6), SafetyMonitor(), VirtualClock(5e-4),
                       publish=bad_publish, set_point_m=40 * UM)
    with pytest.raises(OSError):
        loop.run(n_ticks=10)
    assert rig.in_safe_state


def test_sensor_fallback_event():
    class DeadSensor1(FirstOrderRig):
        def read(self):
            s = super().read()
            v = s.volts.copy()
            v[0] = 11.0  # out of range
            return RawSample(s.t, v)

    loop, rig, frames, ev = make_loop(rig=DeadSensor1())
    loop.run(n_ticks=5)
    assert frames[-1][INDEX["sensor_ok"]] == 0b1110
    fb = [d for _, k, d in ev if k == "fallback"]
    assert fb and fb[0]["active"] is True
    # The estimate is the plane centre of sensors 2-4, still close to the true gap.
    assert frames[-1][INDEX["gap_m"]] == pytest.approx(frames[-1][INDEX["gap_2_m"]], abs=0.01 * UM)


def test_real_clock_same_loop_code():
    loop, rig, frames, ev = make_loop()
    loop.clock = RealClock(1e-3, wait="hybrid")
    loop.run(n_ticks=20)
    assert len(frames) == 20
    arr = to_columns(list(frames))
    # Real time: periods and lateness are measured, not assumed (no timing bounds asserted).
    assert np.all(arr["lateness_s"] >= 0.0)
    assert arr["missed_ticks"][-1] >= 0


def test_a_real_clock_run_freezes_the_heap_and_thaws_it_on_every_exit():
    # A full collection of the session's heap holds the GIL for tens of ms (heap.py): the
    # real-clock run freezes what exists at its start and gives it back at its end.
    assert gc.get_freeze_count() == 0
    seen = []
    loop, rig, frames, ev = make_loop()
    loop.clock = RealClock(1e-3, wait="hybrid")
    loop.run(n_ticks=20, progress=lambda tick, t: seen.append(gc.get_freeze_count()), progress_every_s=5e-3)
    assert seen and min(seen) > 1000  # the interpreter alone has thousands of objects
    assert gc.get_freeze_count() == 0

    # ... also when the run ends in an exception
    loop, rig, frames, ev = make_loop(rig=FirstOrderRig(fail_at_read=5))
    loop.clock = RealClock(1e-3, wait="hybrid")
    with pytest.raises(RuntimeError):
        loop.run(n_ticks=20)
    assert gc.get_freeze_count() == 0

    # The virtual clock does not pause to collect: nothing is frozen there.
    seen.clear()
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=20, progress=lambda tick, t: seen.append(gc.get_freeze_count()), progress_every_s=5e-3)
    assert seen and max(seen) == 0


@pytest.mark.parametrize("kwargs, word", [
    ({"mode": "auto"}, "mode"),
    ({"valve_limits_V": (10, 0)}, "valve_limits_V"),
    ({"passive_valve_voltage_V": 12.0}, "passive_valve_voltage_V"),
    ({"slew_V_per_s": -1.0}, "slew_V_per_s"),
    ({"set_point_m": -1.0}, "set_point_m"),
])
def test_bad_parameters(kwargs, word):
    with pytest.raises(ValueError, match=word):
        make_loop(**kwargs)


def test_bad_commands_rejected_in_caller_thread():
    loop, *_ = make_loop()
    with pytest.raises(ValueError, match="mode"):
        loop.set_mode("turbo")
    with pytest.raises(ValueError, match="valve_voltage_V"):
        loop.set_manual_voltage(11.0)
    with pytest.raises(ValueError, match="set_point_m"):
        loop.set_set_point(float("nan"))
    with pytest.raises(ValueError, match="kp"):
        loop.set_gains(kp=-1.0)


def test_failing_safe_state_does_not_mask_the_original_error():
    class BadSafe(FirstOrderRig):
        def safe_state(self):
            raise OSError("rig unreachable")

    loop, rig, frames, ev = make_loop(rig=BadSafe(fail_at_read=3))
    with pytest.raises(RuntimeError, match="sensor bus fault"):
        loop.run(n_ticks=10)
    assert ev[-1][1] == "error" and "rig unreachable" in ev[-1][2]["safe_state_error"]


class IdleRecordingRig(FirstOrderRig):
    """Notes each idle_until call, with the clock's time when it came."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.idles: list[tuple[float, float]] = []

    def idle_until(self, t_s: float) -> None:
        self.idles.append((self.clock.now(), t_s))


@pytest.mark.parametrize("clock_kind", ["real", "virtual"])
def test_on_the_real_clock_the_rig_gets_the_wait_to_the_next_deadline(clock_kind):
    rig = IdleRecordingRig()
    period = 5e-4
    if clock_kind == "real":
        ft = FakeTime(spin_step_ns=1000)
        clock = RealClock(period, wait="hybrid", spin_s=2e-4, time_ns=ft.time_ns, sleep=ft.sleep)
    else:
        clock = VirtualClock(period)
    loop = ControlLoop(rig, StandInChannels(), GapEstimator(mode="sensor", disagreement_m=20 * UM),
                       PID(kp=0.05, ki=20.0, kd=0.0, output_limits=(0.0, 10.0), error_scale=1e6),
                       SafetyMonitor(min_gap_m=5 * UM, max_gap_m=150 * UM, max_supply_pressure_Pa=1e6),
                       clock, publish=lambda f: None, mode="active", set_point_m=40 * UM)
    loop.run(n_ticks=20)
    if clock_kind == "virtual":
        assert rig.idles == []   # the virtual clock keeps one integration per tick (the batch's)
        return
    assert len(rig.idles) == 20
    for k, (now, until) in enumerate(rig.idles):
        assert until == pytest.approx((k + 1) * period, abs=1e-12)  # the next tick's deadline
        assert now < until                                         # called before it, after the write
    assert len(rig.writes) == 20


def test_a_run_that_ends_its_session_takes_the_safe_state_tick_before_it_returns():
    # A session's loop ends itself (end_on_return): on a real clock its rig, already safe, moves
    # on while the caller closes the session, and a safe-state frame taken then records that.
    loop, rig, frames, ev = make_loop()
    loop.run(n_ticks=100)
    assert len(frames) == 100 and "safe_state" not in [k for _, k, _ in ev]  # the caller ends it
    loop, rig, frames, ev = make_loop()
    loop.end_on_return = True
    loop.run(n_ticks=100)
    assert [k for _, k, _ in ev][-3:] == ["stop", "state", "safe_state"] and loop.state == "stopped"
    assert len(frames) == 101 and frames[-1][INDEX["tick"]] == 100
    assert frames[-1][INDEX["t_s"]] == pytest.approx(100 * 5e-4)  # the next deadline, no later
    loop.end(1.0, "duration reached")  # the session's own end is then a no-op
    assert len(frames) == 101 and [k for _, k, _ in ev].count("safe_state") == 1
