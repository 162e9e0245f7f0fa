"""Every injected fault kind, from ``[[sim.faults]]``, in a recorded session on the virtual clock.

Each test runs ``rigctl run`` on the simulated rig of config/sim.toml (the quick film table)
with one fault from ``START_S`` and asserts the reaction within a number of ticks derived
from the configured limits (stated in its docstring), the event with its cause and values,
and that the recording is intact: it reads back complete through the checksum reader, one
frame per tick, as many as the summary says, and on a trip the safe state is in the frames
from the tripping tick on (valve at ``sim.safe_valve_voltage_V``, pump off) and the exit
status is the tripped one. A fault the rig should survive (a lost probe, noise, a load
spike within the bearing's capacity, a read timeout shorter than ``max_failed_reads``)
leaves a completed run with the estimate on the other probes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from drivers.backends.sim import SimConfig
from drivers.backends.sim_faults import FAULT_KEYS, FAULT_KINDS
from drivers.channels import ChannelMap
from rigctl.cli import main
from rigctl.control.frame import FIELD_NAMES, SafetyState, TripCause, to_columns
from rigctl.data.outcome import COMPLETED, EXIT_STATUS, TRIPPED
from rigctl.data.runs import Run, open_run
from rigctl.operator.dispatch import execute
from rigctl.operator.words import WordError, parse
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.sweep import QUICK_SETS
from ticking_session import TickingSession

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
CFG = load_rig_config(None, list(QUICK_SETS))[0]
SAFETY, EST, SIM = CFG.safety, CFG.estimator, SimConfig.model_validate(CFG.backend_section())
DT = 1.0 / CFG.loop.rate_hz
START_S = 0.3
K0 = round(START_S / DT)  # the first tick that reads the fault
UM = 1e-6


@dataclass
class Session:
    rc: int
    run: Run
    f: np.ndarray  # the recorded frames

    def events(self, kind: str) -> list[tuple[int, dict]]:
        """(tick, detail) of the events of ``kind``."""
        return [(round(e["t_s"] / DT), e["detail"]) for e in self.run.events if e["kind"] == kind]

    def trip(self) -> tuple[int, dict]:
        trips = [(k, d) for k, d in self.events("safety") if d["to"] == SafetyState.TRIPPED.label]
        assert len(trips) == 1, trips
        return trips[0]


def session(tmp_path: Path, *faults: str, duration_s: float = 0.6, sets: tuple[str, ...] = ()) -> Session:
    """A recorded virtual-clock session with ``faults`` (inline TOML tables), checked intact."""
    rc = main(["run", "--out", str(tmp_path), "--quiet", "--clock", "virtual", "--duration", str(duration_s),
               *FAST, "--set", f"sim.faults=[{', '.join(faults)}]", *(a for x in sets for a in ("--set", x))])
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    run = open_run(run_dir)
    n = round(duration_s / DT) + 1  # every tick of the duration, and the safe-state frame of the end
    assert run.integrity == "complete" and run.complete and not run.damaged, run.describe_recording()
    assert run.table.num_rows == run.recording.frames_good == run.summary["frames"] == n
    f = run.frames
    assert np.array_equal(f["tick"], np.arange(n))
    assert run.summary["dropped_frames"] == 0 and run.summary["frames_seen"] == n and run.summary["clean_close"]
    # The end: the loop's stop, the session stopped, the safe state it drove (in its frame),
    # and the run folder's close.
    assert [e["kind"] for e in run.events][-4:] == ["stop", "state", "safe_state", "stop"]
    end = run.events[-2]["detail"]
    assert end["frame"] and end["tick"] == n - 1 and end["reading"]
    assert f["valve_voltage_V"][-1] == end["valve_voltage_V"] == SIM.safe_valve_voltage_V
    assert f["pump_on"][-1] == end["pump_on"] == SIM.safe_pump_on
    s = Session(rc, run, f)
    if run.summary["ended"] == TRIPPED:
        k, d = s.trip()
        assert rc == EXIT_STATUS[TRIPPED] and run.summary["trip_cause"] == d["cause"]
        # The safe state, recorded from the tripping tick to the end.
        after = f[k:]
        assert np.all(after["safety"] == SafetyState.TRIPPED)
        assert np.all(after["trip_cause"] == TripCause.parse(d["cause"]))
        assert np.all(after["valve_voltage_V"] == SIM.safe_valve_voltage_V) and not after["pump_on"].any()
        assert f["safety"][k - 1] != SafetyState.TRIPPED
    else:
        assert rc == 0 and run.summary["ended"] == COMPLETED and run.summary["trips"] == 0
    return s


def survived_on_the_others(s: Session, probe: int, fault: str, tick: int) -> None:
    """``probe`` (1..4) voted out for ``fault`` at ``tick`` and never back; the run went on, with
    the estimate on the other three following the true gap."""
    ev = [(k, d) for k, d in s.events("probe") if d["probe"] == probe]
    assert ev[0][0] == tick and ev[0][1]["fault"] == fault and not ev[0][1]["healthy"], ev
    bit = 1 << (probe - 1)
    ok = s.f["sensor_ok"]
    assert np.all(ok[:tick] & bit) and not np.any(ok[tick:] & bit)
    assert np.all(ok[tick:] == 0b1111 & ~bit)
    after = s.f[tick:]
    # The change of probes is blended in (estimator.blend_s): the estimate holds on the tick
    # of the vote, then its error against the truth decays from what it was just before.
    # Three probes: the plane fit leaves part of the disk's 1 um runout in the estimate.
    err0 = abs(s.f["gap_m"][tick - 1] - s.f["true_gap_m"][tick - 1])
    decay = np.exp(-(after["t_s"] - after["t_s"][0]) / EST.blend_s)
    assert np.all(np.abs(after["gap_m"] - after["true_gap_m"]) < err0 * decay + 2 * UM)
    assert abs(s.f["gap_m"][tick] - s.f["gap_m"][tick - 1]) < 2 * UM  # no step
    assert not s.f["contact"].any()


@pytest.mark.parametrize("fault, kind", [
    ('{kind = "probe_fail", channel = "gap_2", start_s = 0.3}', "railed"),   # reads 0 V
    ('{kind = "probe_dead", channel = "gap_2", start_s = 0.3}', "railed"),   # below its span
    ('{kind = "probe_offset", channel = "gap_2", start_s = 0.3, offset = 80e-6}', "disagree"),
])
def test_a_failed_probe_is_voted_out_on_its_first_reading_and_the_rig_runs_on(tmp_path, fault, kind):
    """A probe at its rail (0 V: at the bottom of its span) or out of range is out on the
    first faulty reading (tick K0); one 80 um off is farther than estimator.disagreement_m
    (50 um) from the median of the others, out on the same tick."""
    survived_on_the_others(session(tmp_path, fault), 2, kind, K0)


def test_a_stuck_probe_is_voted_out_after_stale_ticks(tmp_path):
    """Held from tick K0, the reading is the same for estimator.stale_ticks (200) ticks in a
    row on tick K0 + stale_ticks - 1 (100 ms at 2 kHz): voted out there."""
    fault = '{kind = "probe_stuck", channel = "gap_3", start_s = 0.3}'
    survived_on_the_others(session(tmp_path, fault), 3, "stuck", K0 + EST.stale_ticks - 1)


def test_a_drifting_probe_is_voted_out_when_its_filtered_deviation_reaches_the_drift_limit(tmp_path):
    """A probe drifting at r = 20 um/s (the issue's undetected case) moves its deviation from
    the mean of the four at 3/4 r; low-passed with tau = estimator.drift_tau_s, the move
    after t is (3/4) r (t - tau (1 - exp(-t / tau))), which reaches estimator.drift_m (10 um)
    at t = 0.77 s: voted out there (within 10 ticks: noise and runout on the filter). Until
    then the estimate carries a quarter of the drift (under 4 um)."""
    r = 20e-6
    tau, lim = EST.drift_tau_s, EST.drift_m
    move = lambda t: 0.75 * r * (t - tau * (1.0 - math.exp(-t / tau)))  # noqa: E731
    lo, hi = 0.0, 10.0
    for _ in range(60):
        lo, hi = (lo, (lo + hi) / 2) if move((lo + hi) / 2) >= lim else ((lo + hi) / 2, hi)
    expected = K0 + hi / DT
    fault = f'{{kind = "probe_drift", channel = "gap_4", start_s = 0.3, rate_per_s = {r}}}'
    s = session(tmp_path, fault, duration_s=1.3)
    (k, d), = [(k, d) for k, d in s.events("probe") if d["probe"] == 4]
    assert abs(k - expected) <= 10, (k, expected)
    before = s.f[K0:k]
    assert np.max(np.abs(before["gap_m"] - before["true_gap_m"])) < r * (k - K0) * DT / 4 + 1 * UM
    survived_on_the_others(s, 4, "drift", k)


def test_the_chosen_probe_voted_out_for_drift_moves_the_rotor_back_without_a_step(tmp_path):
    """estimator.mode = "sensor" on probe 1, drifting at 100 um/s under the paper load: the
    loop holds the drifting reading, so the rotor follows the drift down until the vote
    (0.22 s after the drift starts); then the estimate goes over to the other three. It
    holds on the vote's tick and blends in over estimator.blend_s: the estimate moves less
    than 2 um there, and the rotor comes back to the set point without overshooting the
    band the load kept it in before the drift (stepped, it swung to 238 um)."""
    fault = '{kind = "probe_drift", channel = "gap_1", start_s = 0.3, rate_per_s = 100e-6}'
    s = session(tmp_path, fault, duration_s=1.5, sets=('estimator.mode="sensor"',))
    (k, d), = [(k, d) for k, d in s.events("probe") if d["probe"] == 1]
    assert d["fault"] == "drift" and 0.15 < (k - K0) * DT < 0.3
    f = s.f
    assert abs(f["gap_m"][k] - f["gap_m"][k - 1]) < 2 * UM
    band = f["true_gap_m"][(f["t_s"] > 0.1) & (f["t_s"] < START_S)]
    assert f["true_gap_m"][k] < band.min() - 5 * UM  # it had followed the drift
    assert f["true_gap_m"][k:].max() < band.max() + 1 * UM
    assert abs(f["true_gap_m"][-400:].mean() - CFG.control.set_point_m) < 1 * UM  # back at the set point


def test_probe_noise_is_survived_without_a_vote(tmp_path):
    """2 um rms more noise on one probe (20 times the rig's own) stays far inside
    estimator.disagreement_m (50 um, 25 sigma): no vote, no trip; the mean of four carries
    a quarter of it."""
    s = session(tmp_path, '{kind = "probe_noise", channel = "gap_1", start_s = 0.3, std = 2e-6}')
    assert not s.events("probe") and np.all(s.f["sensor_ok"] == 0b1111)
    after = s.f[K0:]
    assert np.std(after["gap_1_m"] - after["gap_2_m"]) > 1.5 * UM  # the noise is there
    assert np.std(after["gap_m"] - after["true_gap_m"]) < 1 * UM


def test_one_probe_left_trips_at_once(tmp_path):
    """Three probes failed on tick K0 leave one, fewer than safety.min_healthy_sensors (2):
    tripped on that tick (value 1, limit 2)."""
    s = session(tmp_path, *(f'{{kind = "probe_fail", channel = "gap_{i}", start_s = 0.3}}' for i in (1, 2, 3)))
    k, d = s.trip()
    assert k == K0 and d["cause"] == TripCause.FEW_PROBES.label
    assert d["value"] == 1 and d["limit"] == SAFETY.min_healthy_sensors


def test_a_railed_pressure_transducer_trips_after_limit_ticks(tmp_path):
    """The transducer at its full-scale rail (10 V) says nothing about over-pressure:
    pressure_sensor on tick K0 + safety.limit_ticks - 1."""
    s = session(tmp_path, '{kind = "probe_fail", channel = "supply_pressure", start_s = 0.3, value_V = 10.0}')
    k, d = s.trip()
    assert k == K0 + SAFETY.limit_ticks - 1 and d["cause"] == TripCause.PRESSURE_SENSOR.label


def _trips_after_debounce(s: Session, column: str, beyond, cause: TripCause, limit: float) -> int:
    """The trip is ``cause`` on the safety.limit_ticks-th tick in a row with ``column``
    ``beyond`` its limit (the debounce); its value is that tick's reading. The trip tick."""
    k, d = s.trip()
    assert d["cause"] == cause.label and d["limit"] == pytest.approx(limit)
    n = SAFETY.limit_ticks
    assert np.all(beyond(s.f[column][k - n + 1:k + 1])) and not beyond(s.f[column][k - n])
    assert d["value"] == pytest.approx(s.f[column][k])
    return k


def test_pressure_drift_trips_over_pressure_within_the_limit_over_the_rate(tmp_path):
    """The pressure reading drifting up at r = 1 MPa/s (the true pressure is at least 0)
    passes safety.max_supply_pressure_Pa (90 kPa) within max / r = 90 ms (180 ticks) of K0,
    and trips safety.limit_ticks - 1 ticks after it passes."""
    r = 1e6
    s = session(tmp_path, f'{{kind = "pressure_drift", start_s = 0.3, rate_per_s = {r}}}')
    lim = SAFETY.max_supply_pressure_Pa
    k = _trips_after_debounce(s, "supply_pressure_Pa", lambda p: p > lim, TripCause.PRESSURE_HIGH, lim)
    assert K0 < k <= K0 + math.ceil(lim / r / DT) + SAFETY.limit_ticks - 1


def test_inflow_temperature_drift_trips_within_the_margin_over_the_rate(tmp_path):
    """The inflow temperature reading drifting up at 500 degC/s from the supply's 23 degC
    passes safety.max_inflow_temperature_C (60 degC) after (60 - 23) / 500 = 74 ms (148
    ticks; the reading's noise moves it a tick or two) and trips limit_ticks - 1 later."""
    r = 500.0
    s = session(tmp_path, f'{{kind = "probe_drift", channel = "inflow_temperature", start_s = 0.3, rate_per_s = {r}}}')
    lim = SAFETY.max_inflow_temperature_C
    k = _trips_after_debounce(s, "inflow_temperature_C", lambda c: c > lim, TripCause.TEMPERATURE_HIGH, lim)
    expected = K0 + (lim - CFG.fluid.supply_temperature_C) / r / DT + SAFETY.limit_ticks - 1
    assert abs(k - expected) <= 3, (k, expected)


def test_a_stopped_pump_trips_after_the_pressure_falls_and_the_grace_time(tmp_path):
    """With the pump stopped on tick K0 the supply pressure p0 decays with the servovalve's
    time constant (sim.valve_time_constant_s, 5 ms), below safety.min_running_pressure_Pa
    (500 Pa) after T ln(p0 / 500 Pa); while the valve asks for more, pump_lost trips
    safety.pump_grace_s (100 ms) later: about 117 ms from K0 here (within 3 ticks)."""
    s = session(tmp_path, '{kind = "pump_stop", start_s = 0.3}')
    k, d = s.trip()
    assert d["cause"] == TripCause.PUMP_LOST.label and d["limit"] == SAFETY.min_running_pressure_Pa
    assert d["value"] < SAFETY.min_running_pressure_Pa
    p0 = s.f["supply_pressure_Pa"][K0 - 1]
    fall = SIM.valve_time_constant_s * math.log(p0 / SAFETY.min_running_pressure_Pa)
    expected = K0 + (fall + SAFETY.pump_grace_s) / DT
    assert abs(k - expected) <= 3, (k, expected)


def test_a_stuck_valve_leaves_the_gap_to_the_load_and_the_gap_limit_trips(tmp_path):
    """No interlock sees the valve itself (no position feedback): stuck on tick K0, the valve
    holds its voltage while the law asks for less, the falling paper load lifts the rotor
    and the gap passes safety.max_gap_m; gap_high trips on its limit_ticks-th tick beyond."""
    s = session(tmp_path, '{kind = "valve_stuck", start_s = 0.3}')
    k = _trips_after_debounce(s, "gap_m", lambda g: g > SAFETY.max_gap_m, TripCause.GAP_HIGH, SAFETY.max_gap_m)
    assert k > K0
    held = s.f["supply_pressure_Pa"][K0 + 20:k]
    assert np.ptp(s.f["valve_voltage_V"][K0:k]) > 0.1 and np.ptp(held) < 0.05 * held.mean()


def test_a_load_spike_within_capacity_is_survived(tmp_path):
    """100 N more load (twice the paper's amplitude A_D) for 50 ms: the gap dips and recovers,
    nothing trips, no contact."""
    s = session(tmp_path, '{kind = "load_spike", start_s = 0.3, force_N = -100.0, duration_s = 0.05}')
    # The force acts over the plant's steps from START_S: in the frames from the next tick.
    jump = np.diff(s.f["external_force_N"])
    assert jump[K0] == pytest.approx(-100, abs=3) and jump[K0 + 100] == pytest.approx(100, abs=3)
    assert s.f["true_gap_m"].min() > SAFETY.min_gap_m + SAFETY.warn_gap_margin_m


def test_a_load_spike_beyond_capacity_trips_within_limit_ticks(tmp_path):
    """5 kN closing the gap (50 times the spike above) for 20 ms: the law answers with full
    pressure and the rotor falls towards the pad; the first limit reached trips within
    1 + safety.limit_ticks ticks of the first frame carrying the force (K0 + 1): a tick for
    the law's answer to reach the supply, then the debounce. Here the pressure transducer
    reaches its rail before the gap reaches safety.min_gap_m."""
    s = session(tmp_path, '{kind = "load_spike", start_s = 0.3, force_N = -5000.0, duration_s = 0.02}')
    k, d = s.trip()
    assert d["cause"] in {c.label for c in (TripCause.GAP_LOW, TripCause.PRESSURE_HIGH, TripCause.PRESSURE_SENSOR)}
    assert K0 < k <= K0 + 1 + 1 + SAFETY.limit_ticks


def test_a_read_timeout_shorter_than_max_failed_reads_is_survived_and_recorded(tmp_path):
    """Two failed reads (0.8 ms from K0), fewer than safety.max_failed_reads (3): the rig runs
    on; the two frames record no reading (NaN) and keep the last gap estimate; the observer
    law goes on commanding from its prediction (the paper's PID, with no model, holds)."""
    s = session(tmp_path, '{kind = "read_timeout", start_s = 0.3, duration_s = 0.0008}')
    raw = s.f["raw_gap_1_V"]
    assert np.isnan(raw[K0:K0 + 2]).all() and not np.isnan(raw[K0 + 2:]).any() and not np.isnan(raw[:K0]).any()
    gap, v = s.f["gap_m"], s.f["valve_voltage_V"]
    assert gap[K0] == gap[K0 + 1] == gap[K0 - 1]
    assert v[K0] != v[K0 - 1] and v[K0 + 1] != v[K0]               # a prediction-only tick commands
    pid = session(tmp_path / "pid", '{kind = "read_timeout", start_s = 0.3, duration_s = 0.0008}',
                  sets=('control.law="pid"',))
    v = pid.f["valve_voltage_V"]
    assert v[K0] == v[K0 + 1] == v[K0 - 1]


def test_a_read_timeout_trips_on_the_max_failed_reads_th_failed_read(tmp_path):
    """Reads failing from K0 for 10 ms: read_failed on tick K0 + safety.max_failed_reads - 1
    (value and limit 3)."""
    s = session(tmp_path, '{kind = "read_timeout", start_s = 0.3, duration_s = 0.01}')
    k, d = s.trip()
    n = SAFETY.max_failed_reads
    assert k == K0 + n - 1 and d["cause"] == TripCause.READ_FAILED.label and d["value"] == d["limit"] == n
    assert np.isnan(s.f["raw_gap_1_V"][K0:K0 + 20]).all()


# --- the same faults by command ----------------------------------------------------------

#: One fault of every kind, one after another, each short enough to trip nothing.
SEQUENCE = (
    '{kind = "probe_noise", channel = "gap_1", start_s = 0.10, end_s = 0.15, std = 1e-6}',
    '{kind = "probe_offset", channel = "gap_2", start_s = 0.15, end_s = 0.20, offset = 1e-6}',
    '{kind = "load_spike", start_s = 0.20, duration_s = 0.02, force_N = -50.0}',
    '{kind = "read_timeout", start_s = 0.25, duration_s = 0.0008}',
    '{kind = "probe_stuck", channel = "gap_3", start_s = 0.30, end_s = 0.35}',
    '{kind = "probe_drift", channel = "gap_4", start_s = 0.35, end_s = 0.40, rate_per_s = 1e-5}',
    '{kind = "pressure_drift", start_s = 0.40, end_s = 0.45, rate_per_s = 1e5}',
    '{kind = "valve_stuck", start_s = 0.45, end_s = 0.47}',
    '{kind = "pump_stop", start_s = 0.47, end_s = 0.50}',
    '{kind = "probe_fail", channel = "gap_1", start_s = 0.50, end_s = 0.55, value_V = 9.99}',
    '{kind = "probe_dead", channel = "gap_2", start_s = 0.55, end_s = 0.60}',
)


def test_every_kind_injected_by_a_plan_step_gives_the_frames_of_the_configured_fault(tmp_path):
    """A plan's ``fault`` step takes the keys of ``[[sim.faults]]``: each of SEQUENCE given by
    a step 10 ms before its start_s records the same frames as from configuration, and an
    ``inject`` event with the source ``plan``."""
    kinds = {t.split('"')[1] for t in SEQUENCE}
    assert kinds == set(FAULT_KINDS)
    configured = session(tmp_path / "config", *SEQUENCE, duration_s=0.7)
    plan = tmp_path / "faults.toml"
    steps = []
    for t in SEQUENCE:
        keys = t.strip("{}")
        start = float(keys.split("start_s = ")[1].split(",")[0])
        steps.append(f'[[step]]\ndo = "fault"\nat_s = {start - 0.01:.2f}\n' + keys.replace(", ", "\n") + "\n")
    plan.write_text("".join(steps))
    rc = main(["run", "--out", str(tmp_path / "plan"), "--quiet", "--clock", "virtual", "--duration", "0.7",
               *FAST, "--plan", str(plan)])
    assert rc == 0
    planned = open_run(next((tmp_path / "plan").iterdir()))
    assert configured.rc == 0 and configured.run.summary["trips"] == 0
    for name in FIELD_NAMES:
        if name != "compute_s":
            np.testing.assert_array_equal(planned.frames[name], configured.f[name], err_msg=name)
    injected = [e["detail"] for e in planned.events if e["kind"] == "inject"]
    assert [d["fault"]["kind"] for d in injected] == [t.split('"')[1] for t in SEQUENCE]
    assert all(d["source"] == "plan" for d in injected)
    assert injected[3]["fault"] == {"kind": "read_timeout", "start_s": 0.25, "duration_s": 0.0008}


def test_a_fault_by_command_starts_at_the_tick_that_applies_it(tmp_path):
    """``rigctl ctl fault KIND KEY=VALUE ...`` (the words of the control socket) on a loop of
    the virtual clock: without start_s the fault acts from the tick that drains the command;
    a bad kind, key or value, or a start in the past, is refused in one line naming it."""
    cfg, _ = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"'])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 5)
    events, blocks = [], []
    loop = build_loop(cfg, rig, cm, None, lambda t, k, d: events.append((t, k, d)), publish_block=blocks.append)
    replies = []

    def at_100_ms(t):  # the loop's timer, as a plan's: on the loop thread at the start of a tick
        replies.append(execute(loop, ["fault", "probe_fail", "channel=gap_3", "value_V=0"], "socket", wait_s=0))
        replies.append(execute(loop, ["fault", "pump_stop", "start_s=0.01"], "socket", wait_s=0))
        return math.inf

    loop.on_due, loop.due_s = at_100_ms, 0.1
    try:
        loop.run(0.15)
    finally:
        rig.close()
    assert replies[0]["ok"] and replies[0]["queued"]
    assert not replies[1]["ok"] and "start_s = 0.01: allowed from now (0.0995 s of plant time) on" in replies[1]["error"]
    f = to_columns([tuple(r) for r in np.concatenate(blocks)])
    k = int(np.argmax(f["sensor_ok"] != 0b1111))
    assert k == round(0.1 / DT) and f["sensor_ok"][k] == 0b1011  # the first tick after the command
    (t, _, d), = [e for e in events if e[1] == "inject"]
    assert d["source"] == "socket" and d["fault"]["kind"] == "probe_fail" and d["fault"]["channel"] == "gap_3"
    assert round(t / DT) == k and d["fault"]["start_s"] < t
    # The form is checked by the words alone (rigctl ctl, before it looks for a session) ...
    for words, message in [
        (["fault"], "fault needs a kind: fault KIND [KEY=VALUE ...]"),
        (["fault", "probe_stuck", "channel"], "fault: 'channel' is not KEY=VALUE"),
    ]:
        with pytest.raises(WordError) as e:
            parse(words)
        assert message in str(e.value) and "\n" not in str(e.value)
    # ... the kind and its keys by the session, whose rig they are.
    for words, message in [
        (["fault", "probe_melt"], "fault: kind = 'probe_melt'; allowed: probe_fail, probe_stuck,"),
        (["fault", "pump_stop", "probe=2"], "fault: unknown key probe (value 2.0); allowed keys: kind, channel,"),
        (["fault", "probe_drift", "channel=gap_1", "rate_per_s=inf"], "fault: rate_per_s = inf: must be less than"),
    ]:
        reply = execute(loop, words, "socket", wait_s=0)
        assert not reply["ok"] and message in reply["error"] and "\n" not in reply["error"], reply


def test_rigctl_ctl_gives_the_sessions_refusal_of_a_bad_fault_as_bad_input(tmp_path, capsys):
    with TickingSession(tmp_path / "runs" / "20260101T000000.000Z_abcdef"):
        assert main(["ctl", "--root", str(tmp_path / "runs"), "fault", "valve_stuck", "channel=gap_1"]) == 2
    assert "error: fault: kind = 'valve_stuck' takes no channel (got 'gap_1')" in capsys.readouterr().err


def test_a_bad_configured_fault_names_the_key_and_the_allowed_ones(tmp_path, capsys):
    rc = main(["run", "--out", str(tmp_path), "--clock", "virtual", *FAST,
               "--set", 'sim.faults=[{kind = "pump_stop", channel_name = "gap_1"}]'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ["error: unknown key sim.faults.0.channel_name (value 'gap_1'); "
                               f"allowed keys: {', '.join(FAULT_KEYS)}"]
    assert not any(tmp_path.iterdir())
