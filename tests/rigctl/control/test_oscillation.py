"""The oscillation interlock: its two criteria on synthetic signals, a limit cycle on the simulated
rig tripped (or handed to the passive bearing) within 0.5 s, and the default session far from it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rigctl.control import layout as L
from rigctl.control.estimate_kernel import new_event_buffer
from rigctl.control.oscillation import GAP_BAND, LIMIT_CYCLE, PASSIVE, TRIP, configure_band, oscillation_watch
from rigctl.control.safety import configure
from rigctl.control.settings import SafetySettings
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.session.run import run_session
from rigctl.studies.plant.watch import oscillation_figures
from rigctl.studies.sweep import QUICK_SETS

DT = 5e-4


def watch(gap, u, action=TRIP):
    """Run the watch over the signals; (the tick it fired at or None, its criterion, S, events)."""
    P = np.zeros(L.N_P)
    configure(P, **SafetySettings().model_dump(), valve_gain_Pa_per_V=1e5)
    P[L.P_OSC_ACTION] = action
    P[L.P_VMIN], P[L.P_VMAX] = 0.0, 10.0
    configure_band(P, DT)
    S = np.zeros(L.N_S)
    ev = new_event_buffer(L.EV_CAPACITY)
    for k in range(gap.size):
        fired = oscillation_watch(P, S, gap[k], u[k], True, DT, ev)
        if fired:
            return k, fired, S, ev
    return None, 0, S, ev


t = np.arange(4000) * DT


def test_a_valve_banging_on_its_stop_is_a_limit_cycle():
    # 230 Hz, the command at 0 V 60 % of each period (as the x2.5 valve).
    phase = (t * 230.0) % 1.0
    u = np.where(phase < 0.6, 0.0, 0.3)
    k, fired, S, _ = watch(np.full(t.size, 99e-6), u)
    assert fired == LIMIT_CYCLE and k * DT < 0.15
    assert S[L.S_EXT_CAUSE] == 14 and S[L.S_EXT_VALUE] >= 0.3 and S[L.S_EXT_LIMIT] == 0.3


def test_sitting_at_a_limit_without_coming_and_going_is_not():
    # The film alone lifting the rotor: the law at 0 V for the whole second, one entry.
    u = np.where(t < 0.1, 0.2, 0.0)
    assert watch(np.full(t.size, 99e-6), u)[0] is None
    # ... nor is a load's 24 Hz swing of the gap, 10 um each way, below the band.
    assert watch(99e-6 + 10e-6 * np.sin(2 * math.pi * 24.0 * t), np.full(t.size, 0.2))[0] is None


def test_an_oscillation_above_the_loads_lines_trips_without_reaching_a_valve_limit():
    gap = 99e-6 + 4e-6 * np.sin(2 * math.pi * 230.0 * t) * np.minimum(1.0, t / 0.05)
    k, fired, _, _ = watch(gap, np.full(t.size, 0.2))
    assert fired == GAP_BAND and k * DT < 0.2


def test_the_passive_fallback_sets_its_flag_and_an_event_instead_of_a_trip():
    phase = (t * 230.0) % 1.0
    k, fired, S, ev = watch(np.full(t.size, 99e-6), np.where(phase < 0.6, 0.0, 0.3), action=PASSIVE)
    assert fired == LIMIT_CYCLE and S[L.S_OSC_FALLBACK] == 1.0 and S[L.S_EXT_CAUSE] == 0.0
    assert int(S[L.S_NEV]) == 1 and ev[0, 0] == L.EV_OSCILLATION and ev[0, 1] == LIMIT_CYCLE


# The earlier observer law (a filter that trusted its valve model, no integral) on a valve 2x
# stronger and 2x faster than the model: a limit cycle the valve's 0 V stop capped at ~200 um.
EARLIER_LAW_ON_A_STRONG_FAST_VALVE = ("control.observer.pressure_change_Pa_per_sqrt_s=44.72",
                                      "control.observer.integral_time_s=0", "control.observer.accept_low_margins=true",
                                      "sim.truth.valve_gain_Pa_per_V=200e3", "sim.truth.valve_time_constant_s=0.0025")


def session(tmp_path, *sets, seconds=1.5):
    cfg, raw = load_rig_config(None, [*QUICK_SETS, 'loop.clock="virtual"', f'recording.root="{tmp_path}"',
                                      f"loop.duration_s={seconds}", *sets])
    res = run_session(cfg, raw, seed=2, progress=False)
    return res, open_run(res.run_dir).session_frames, cfg


def test_a_limit_cycle_on_the_simulated_rig_trips_with_cause_oscillation_within_half_a_second(tmp_path):
    res, f, _ = session(tmp_path, *EARLIER_LAW_ON_A_STRONG_FAST_VALVE)
    assert res.summary["ended"] == "tripped" and res.summary["exit_status"] == 3
    assert res.summary["trip_cause"] == "oscillation" and res.summary["trip_t_s"] < 0.5
    assert res.summary["trip_reason"].startswith("oscillation:")
    tripped = f["safety"] == 2
    assert np.all(f["trip_cause"][tripped] == 14) and np.all(f["valve_voltage_V"][tripped] == 0.0)


def test_with_the_passive_fallback_the_rig_runs_on_as_the_passive_bearing(tmp_path):
    res, f, cfg = session(tmp_path, *EARLIER_LAW_ON_A_STRONG_FAST_VALVE, 'safety.oscillation="passive"')
    assert res.summary["ended"] == "completed" and res.summary["exit_status"] == 0
    fb = res.summary["fell_back_to_passive"]
    assert fb["t_s"] < 0.5 and fb["reason"].startswith("oscillation:")
    after = f["t_s"] > fb["t_s"] + 0.01
    assert np.all(f["mode"][after] == 0) and np.all(f["safety"] != 2)
    assert np.all(f["valve_voltage_V"][after] == pytest.approx(cfg.control.passive_valve_voltage_V))
    assert res.summary["mode"] == "active" and res.summary.get("state") == "stopped"


@pytest.mark.parametrize("amplitude_N", [25.0, 75.0])
def test_the_default_session_stays_far_from_the_interlock(tmp_path, amplitude_N):
    # Measured on the full film grid: at most 0.13 of either threshold (docs/safety.md).
    res, f, cfg = session(tmp_path, f"sim.load.amplitude_N={amplitude_N}", seconds=3.0)
    assert res.summary["ended"] == "completed"
    assert oscillation_figures(f, cfg)["ratio"] < 0.3
