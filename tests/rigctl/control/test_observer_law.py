"""The observer law: its design, and the closed loop on the simulated rig (virtual clock, probe noise)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rigctl.control.observer_design import ObserverWeights, PlantModel, design_observer_law
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.sweep import QUICK_SETS
from drivers.channels import ChannelMap

# The paper's bearing at 99 um under its weight plus A_D = 50 N (docs/control.md's operating point).
PLANT = PlantModel(mass_kg=5.5, stiffness_N_per_m=0.80e6, damping_Ns_per_m=2880.0, force_per_Pa_m2=5.18e-3,
                   valve_gain_Pa_per_V=1e5, valve_time_constant_s=5e-3, gap_m=99e-6)


def test_design_is_stable_for_every_rate_and_delay():
    for rate in (1000.0, 2000.0, 5000.0, 20000.0):
        for delay in (0, 1):
            d = design_observer_law(PLANT, 1.0 / rate, ObserverWeights(output_delay_ticks=delay))
            assert np.max(np.abs(d.closed_loop_poles)) < 1.0
            assert np.max(np.abs(d.observer_poles)) < 1.0
            assert d.n == 4 + delay


@pytest.mark.parametrize("field, value", [("effort_Pa_per_um", 0.0), ("gap_noise_m", -1e-6),
                                          ("load_change_N_per_sqrt_s", math.inf), ("output_delay_ticks", 2)])
def test_bad_weights_name_the_key(field, value):
    w = ObserverWeights(**{field: value})
    with pytest.raises(ValueError, match=f"control.observer.{field}"):
        design_observer_law(PLANT, 5e-4, w)


def test_bad_plant_names_the_parameter():
    from dataclasses import replace
    with pytest.raises(ValueError, match="force_per_Pa_m2"):
        design_observer_law(replace(PLANT, force_per_Pa_m2=0.0), 5e-4)


def session(overrides=(), seconds=6.0, seed=2):
    """A virtual-clock session of the default configuration on the quick film table; its frames."""
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"'] + list(overrides))
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, seed)
    frames = []
    loop = build_loop(cfg, rig, cm, frames.append, None)
    try:
        loop.run(seconds)
    finally:
        rig.close()
    from rigctl.control.frame import to_columns
    return to_columns(frames), loop


def pp(cols, last_s=3.0):
    t = cols["t_s"]
    g = cols["true_gap_m"][t >= t[-1] - last_s]
    return float(np.ptp(g))


@pytest.mark.parametrize("amplitude_N", [25.0, 75.0])
def test_default_law_beats_the_passive_bearing_by_60_percent(amplitude_N):
    # The rig's reason to exist: at the default 2 kHz loop, with probe noise and runout,
    # the active bearing oscillates at least 60 % less (peak to peak, true gap) than the
    # passive one at the same start under the paper's load (measured: ~91-93 %).
    load = [f"sim.load.amplitude_N={amplitude_N}"]
    act, loop = session(load)
    pas, _ = session(load + ['control.mode="passive"'])
    assert loop.law.label == "observer"
    assert pp(act) <= 0.4 * pp(pas)
    # ... and holds the set point: the mean gap within 0.5 um of 99 um.
    t = act["t_s"]
    assert np.mean(act["true_gap_m"][t >= t[-1] - 3.0]) == pytest.approx(99e-6, abs=0.5e-6)
    assert np.all(act["safety"][t > 0.5] == 0)


def test_at_5_kHz_the_default_law_beats_the_passive_bearing_by_85_percent():
    # A faster loop leaves the law less delay to fight: at loop.rate_hz = 5000, with the
    # same probe noise, the paper's "up to 85 % less" is met at A_D = 50 N on a digital loop
    # (measured on the full table: 5.2 against 44.7 um, 88 % less).
    act, loop = session(["loop.rate_hz=5000"])
    pas, _ = session(["loop.rate_hz=5000", 'control.mode="passive"'])
    assert np.diff(act["t_s"][:3]) == pytest.approx([2e-4, 2e-4])
    assert pp(act) <= 0.15 * pp(pas)


def test_a_model_30_percent_off_still_beats_the_passive_bearing():
    # The law is designed from the film at the set point; a film 30 % stiffer and a valve
    # 30 % slower than the design assumes still leave it well inside the 60 % goal.
    act, _ = session(["control.observer.valve_time_constant_s=0.0065", "control.observer.design_load_N=140"])
    pas, _ = session(['control.mode="passive"'])
    assert pp(act) <= 0.4 * pp(pas)


def test_the_law_estimates_the_load():
    act, _ = session(seconds=3.0)
    t = act["t_s"]
    w = t > 1.0
    # The estimate carries the film's offset and the rotor's weight too: compare the motion.
    est = act["load_estimate_N"][w] - np.mean(act["load_estimate_N"][w])
    true = act["external_force_N"][w] - np.mean(act["external_force_N"][w])
    assert np.corrcoef(est, true)[0, 1] > 0.9
    assert np.std(est - true) < 0.25 * np.std(true)


def switch_to_active(overrides=()):
    """Passive for 1 s, then active; at 1.5 s a ramp to 110 um at 20 um/s; 3 s in all (one run)."""
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"', 'control.mode="passive"']
                             + list(overrides))
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 1)
    frames = []
    from rigctl.control.frame import INDEX, to_columns
    i_tick = INDEX["tick"]

    def publish(frame):
        frames.append(frame)
        if frame[i_tick] == 1999:
            loop.set_mode("active")
        elif frame[i_tick] == 2999:
            loop.set_set_point(110e-6, ramp_rate_m_s=20e-6)  # 0.55 s to 110 um

    loop = build_loop(cfg, rig, cm, publish, None)
    try:
        loop.run(3.0)
    finally:
        rig.close()
    c = to_columns(frames)
    return c, int(np.argmax(c["mode"] == 2))


def test_passive_to_active_is_bumpless_and_ramps_are_followed():
    c, k = switch_to_active()
    v = c["valve_voltage_V"]
    assert v[k] == pytest.approx(v[k - 1], abs=1e-12)  # the switch tick applies the voltage being applied
    # The sunk passive bearing is ~18 um below the set point: the law alone jumps by its
    # saturated gap feedback (5 um times its gain, ~0.1 V; see below); the handover keeps
    # the next ticks near the applied voltage, within the command's own noise.
    abrupt, k2 = switch_to_active(["control.observer.handover_s=1e-6"])
    jump = abs(abrupt["valve_voltage_V"][k2 + 1] - abrupt["valve_voltage_V"][k2 - 1])
    assert jump > 0.08
    assert np.max(np.abs(v[k:k + 5] - v[k - 1])) < 0.4 * jump
    sp = c["set_point_m"]
    j = int(np.argmax(sp > 99.0001e-6))
    assert sp[j + 200] == pytest.approx(sp[j] + 200 * 20e-6 / 2000.0, rel=1e-9)  # 20 um/s at 2 kHz
    tail = c["t_s"] > c["t_s"][-1] - 0.5
    assert np.mean(c["true_gap_m"][tail]) == pytest.approx(110e-6, abs=0.5e-6)


def test_a_controller_replay_of_an_observer_run_gives_the_same_commands(tmp_path):
    # The replay backend knows nothing of the rig's mechanics: the law is designed again
    # from the model the run recorded (law.json), and every command is the same.
    from rigctl.session.law import LAW_NAME
    from rigctl.playback import replay_through_controller
    from rigctl.data.runs import open_run
    from rigctl.session.run import run_session

    cfg, raw = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"', "loop.duration_s=0.5",
                                                          f'recording.root="{tmp_path}"'])
    res = run_session(cfg, raw, seed=4, progress=False)
    assert (res.run_dir / LAW_NAME).is_file()
    out = replay_through_controller(res.run_dir, [], out_root=tmp_path / "replays")
    s = open_run(out).summary
    assert s["replay_commands_identical"] is True and s["replay_ticks"] == 1001  # and the safe-state frame of the end


def _stable_on(valve_gain_factor: float, time_constant_factor: float, weights: ObserverWeights) -> bool:
    """The law designed for PLANT, closed around a plant whose valve differs by the factors."""
    from dataclasses import replace

    from rigctl.control.observer_loop import ObserverLoop

    truth = replace(PLANT, valve_gain_Pa_per_V=PLANT.valve_gain_Pa_per_V * valve_gain_factor,
                    valve_time_constant_s=PLANT.valve_time_constant_s * time_constant_factor)
    return ObserverLoop(truth, design_observer_law(PLANT, 5e-4, weights)).stable()


def test_the_default_law_is_stable_for_a_valve_2_5x_off_in_gain_and_2x_in_time_constant_at_once():
    box = [(g, t) for g in np.geomspace(0.4, 2.5, 7) for t in np.geomspace(0.5, 2.0, 5)]
    assert all(_stable_on(g, t, ObserverWeights()) for g, t in box)
    # A law that trusts its valve model over the pressure transducer is not: the same law with
    # the pressure's random walk of the earlier default (2e3 Pa^2/s) loses a 1.8x stronger valve.
    trusting = ObserverWeights(pressure_change_Pa_per_sqrt_s=math.sqrt(2e3))
    assert _stable_on(1.75, 1.0, trusting) and not _stable_on(1.85, 1.0, trusting)
    assert not _stable_on(2.5, 0.5, trusting)


def test_a_valve_twice_as_strong_and_fast_as_the_model_is_held_on_the_simulated_rig():
    # The nominal law on a rig whose valve is 2x stronger and 2x faster than its model: held
    # (the earlier default ran a limit cycle of about 200 um here, the valve at 0 V most of the time).
    cols, _ = session(["sim.truth.valve_gain_Pa_per_V=200e3", "sim.truth.valve_time_constant_s=0.0025"], seconds=4.0)
    t = cols["t_s"]
    late = t >= t[-1] - 2.0
    assert pp(cols, 2.0) < 10e-6
    assert np.mean(cols["valve_voltage_V"][late] <= 0.0) < 0.15
    assert np.all(cols["safety"][t > 0.5] != 2)


def test_the_gap_error_integral_holds_the_mean_on_a_valve_unlike_the_model():
    # A valve 2.5x weaker than the model: the feedforward through the model's valve gain falls
    # short, and only the integral brings the mean gap back to the set point.
    weak = ["sim.truth.valve_gain_Pa_per_V=40e3"]
    with_integral, _ = session(weak, seconds=4.0)
    without, _ = session(weak + ["control.observer.integral_time_s=0"], seconds=4.0)

    def mean(c):
        return float(np.mean(c["true_gap_m"][c["t_s"] >= c["t_s"][-1] - 2.0]))

    assert mean(with_integral) == pytest.approx(99e-6, abs=0.7e-6)
    assert mean(without) < 99e-6 - 3e-6


def test_the_integral_stops_while_the_command_is_at_the_limit_it_pushes_into():
    from rigctl.control import layout as L
    from rigctl.control.observer import observer_integrate

    d = design_observer_law(PLANT, 5e-4)
    P = np.zeros(L.N_P)
    P[L.P_OBS_XMAX] = 5e-6
    xi = np.zeros(2 * L.OBS_MAX)
    xi[0] = -2e-6  # the gap 2 um short: the integral pushes the command up
    assert observer_integrate(P, xi, d.k, 0.0, 1e-7, 5e-4, 3.0, 0.0, 10.0) == pytest.approx(1e-7 - 2e-6 * 5e-4)
    assert observer_integrate(P, xi, d.k, 0.0, 1e-7, 5e-4, 10.0, 0.0, 10.0) == 1e-7  # at the top: held
    assert observer_integrate(P, xi, d.k, 0.0, 1e-7, 5e-4, 0.0, 0.0, 10.0) == pytest.approx(1e-7 - 1e-9)
    xi[0] = 1e-3  # far off: the error saturates at max_gap_error_m, as the gap feedback does
    assert observer_integrate(P, xi, d.k, 0.0, 0.0, 5e-4, 3.0, 0.0, 10.0) == pytest.approx(5e-6 * 5e-4)
