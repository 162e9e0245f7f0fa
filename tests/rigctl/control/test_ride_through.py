"""The loop rides through missed slots and failed reads, and trips on a stall: the observer law's
prediction and covariance across ticks without a reading (against an uninterrupted reference),
the stall trip before any command is written, the `late` interlock counting deadlines, and the
simulated rig's device-side watchdog. On a clock that stands still on purpose: no timing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.channels import ChannelMap
from rigctl.control import layout as L
from rigctl.control.clock import VirtualClock
from rigctl.control.frame import SafetyState, TripCause, to_columns
from rigctl.control.observer import covariance_predict, covariance_settled, load_trend, observer_correct, \
    observer_correct_cov
from rigctl.control.observer_design import ObserverWeights, PlantModel, design_observer_law
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.sweep import QUICK_SETS

PLANT = PlantModel(mass_kg=5.5, stiffness_N_per_m=0.80e6, damping_Ns_per_m=2880.0, force_per_Pa_m2=5.18e-3,
                   valve_gain_Pa_per_V=1e5, valve_time_constant_s=5e-3, gap_m=99e-6)
DT = 5e-4
UM = 1e-6


class StallingClock(VirtualClock):
    """A virtual clock that stands still for ``stalls`` (tick index -> slots missed): that tick
    starts ``missed`` periods late, as a real clock's after the process was stopped."""

    def __init__(self, period_s: float, stalls: dict[int, int]) -> None:
        super().__init__(period_s)
        self.stalls = dict(stalls)
        self._ticks = 0

    def start(self) -> None:
        super().start()
        self._ticks = 0

    def wait_next(self) -> tuple[float, float, int]:
        missed = self.stalls.get(self._ticks, 0)
        self._ticks += 1
        self._k += missed
        self.missed_total += missed
        return super().wait_next()[:2] + (missed,)


def loop_on(stalls=None, sets=(), seed=2):
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"', *sets])
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, seed)
    frames: list = []
    events: list = []
    loop = build_loop(cfg, rig, cm, frames.append, lambda t, kind, detail: events.append((t, kind, detail)))
    if stalls is not None:
        loop.clock = StallingClock(loop.clock.period_s, stalls)
    return loop, rig, frames, events


def run(stalls=None, seconds=2.0, sets=(), seed=2):
    loop, rig, frames, events = loop_on(stalls, sets, seed)
    try:
        loop.run(seconds)
        truth = rig.truth()
    finally:
        rig.close()
    return to_columns(frames), events, truth


# --------------------------------------------------------------------------- the kernels
def _design():
    return design_observer_law(PLANT, DT)


def _P(d):
    P = np.zeros(L.N_P)
    P[L.P_OBS_N], P[L.P_OBS_H] = d.n, PLANT.gap_m
    return P


def test_the_covariance_carried_one_tick_is_a_p_a_plus_q():
    d = _design()
    n = d.n
    pk = d.p.copy()
    covariance_predict(_P(d), pk, d.a, d.q, np.zeros_like(pk))
    a = d.a[:n, :n]
    assert np.allclose(pk[:n, :n], a @ d.p[:n, :n] @ a.T + d.q[:n, :n], rtol=1e-12, atol=0)


def test_at_the_steady_covariance_the_correction_is_the_steady_gains():
    d = _design()
    P = _P(d)
    xi0 = np.zeros(2 * L.OBS_MAX)
    xi0[:4] = (1e-6, 1e-4, 5e3, -60.0)
    a, b = xi0.copy(), xi0.copy()
    observer_correct(P, a, d.l, PLANT.gap_m + 3e-6, 5.2e3)
    pk = d.p.copy()
    observer_correct_cov(P, b, pk, d.r, PLANT.gap_m + 3e-6, 5.2e3, np.zeros_like(pk))
    assert np.allclose(b[:d.n], a[:d.n], rtol=1e-9, atol=0)


def test_after_ticks_without_a_reading_the_next_one_weighs_more_and_the_covariance_settles_back():
    d = _design()
    P, w = _P(d), np.zeros_like(d.p)
    pk = d.p.copy()
    for _ in range(10):  # 5 ms without a reading
        covariance_predict(P, pk, d.a, d.q, w)
    assert pk[3, 3] > 3 * d.p[3, 3]  # the load grows most uncertain
    xi_steady, xi_cov = np.zeros(2 * L.OBS_MAX), np.zeros(2 * L.OBS_MAX)
    observer_correct(P, xi_steady, d.l, PLANT.gap_m + 5e-6, 0.0)
    observer_correct_cov(P, xi_cov, pk.copy(), d.r, PLANT.gap_m + 5e-6, 0.0, w)
    # The estimate's gap is what 5 ms without a reading made uncertain: the reading now sets
    # it (the steady gain, which trusts its prediction, moves it 80 % of the way and puts the
    # rest into rate and load).
    assert xi_cov[0] == pytest.approx(5e-6, rel=0.01) and xi_steady[0] < 0.9 * 5e-6
    assert abs(xi_cov[3]) < 0.5 * abs(xi_steady[3])
    ticks = 0
    while not covariance_settled(P, pk, d.p, 1e-3):
        observer_correct_cov(P, np.zeros(2 * L.OBS_MAX), pk, d.r, PLANT.gap_m, 0.0, w)
        covariance_predict(P, pk, d.a, d.q, w)
        ticks += 1
        assert ticks < 2000
    assert ticks > 5


def test_the_load_trend_follows_the_rate_of_the_load_estimate():
    P, S = np.zeros(L.N_P), np.zeros(L.N_S)
    P[L.P_OBS_TREND_S] = 2e-3
    S[L.S_LOAD_PREV] = math.nan
    for k in range(200):
        load_trend(P, S, -60.0 + 3e3 * k * DT, DT)  # 3 kN/s
    assert S[L.S_LOAD_RATE] == pytest.approx(3e3, rel=1e-9)
    P[L.P_OBS_TREND_S] = 0.0  # off: no rate
    S[L.S_LOAD_RATE] = 0.0
    for k in range(20):
        load_trend(P, S, 3e3 * k * DT, DT)
    assert S[L.S_LOAD_RATE] == 0.0


# --------------------------------------------------------------------------- on the simulated rig
STALL_TICK = 2400     # 1.2 s: the load near its steepest rise
STALL_SLOTS = 10      # 5 ms at 2 kHz


@pytest.fixture(scope="module")
def reference():
    """The default session, uninterrupted, 2 s (seed 2)."""
    return run()[0]


def test_the_observer_predicts_through_the_slots_a_stalled_loop_missed(reference):
    cols, events, _ = run({STALL_TICK: STALL_SLOTS})
    t = cols["t_s"]
    k = np.flatnonzero(cols["period_s"] > 2 * DT)
    assert k.tolist() == [STALL_TICK] and cols["period_s"][STALL_TICK] == pytest.approx((STALL_SLOTS + 1) * DT)
    assert cols["missed_ticks"][-1] == STALL_SLOTS
    assert not [d for _, kind, d in events if kind == "safety" and d["to"] == "tripped"]
    # The first tick after the stall is the reference's tick of the same slot. Predicted through
    # the slots with the command held, the estimate carries on: its load is the uninterrupted
    # loop's within a few newtons, and its rate is as near the plant's as the uninterrupted
    # loop's ever is within two ticks (a law that restarted its estimate would start its
    # load from a static balance, tens of newtons off).
    j = int(np.searchsorted(reference["t_s"], t[STALL_TICK]))
    assert reference["t_s"][j] == pytest.approx(t[STALL_TICK])
    assert abs(cols["load_estimate_N"][STALL_TICK] - reference["load_estimate_N"][j]) < 3.0
    err, err_ref = _rate_error(cols), _rate_error(reference)
    worst_ref = np.nanmax(np.abs(err_ref[reference["t_s"] > 0.5]))
    assert abs(err[STALL_TICK]) < 2.0 * worst_ref
    assert np.nanmax(np.abs(err[STALL_TICK + 2:])) <= worst_ref


def _rate_error(cols) -> np.ndarray:
    """The observer's gap rate minus the plant's (central differences of the true gap), m/s."""
    g, t = cols["true_gap_m"], cols["t_s"]
    true = np.full(len(g), np.nan)
    true[1:-1] = (g[2:] - g[:-2]) / (t[2:] - t[:-2])
    return cols["gap_rate_m_s"] - true


def test_failed_reads_are_prediction_only_ticks(reference):
    # The same 5 ms, as ten failed reads on the virtual clock (the failed-read trip widened).
    t0 = STALL_TICK * DT
    fault = f'sim.faults=[{{kind="read_timeout", start_s={t0}, duration_s=0.005}}]'
    cols, _, _ = run(sets=(fault, "safety.max_failed_reads=20"))
    assert np.isnan(cols["raw_gap_1_V"][STALL_TICK:STALL_TICK + 10]).all()
    v = cols["valve_voltage_V"][STALL_TICK:STALL_TICK + 10]
    assert np.all(np.diff(v) != 0.0)  # the law commands through them, from its prediction
    # The load carried on at its rate through them: here, at the load's steepest rise, the gap
    # strays 11 um from the uninterrupted run's; held constant through them, 18 um.
    dev = np.abs(cols["true_gap_m"] - reference["true_gap_m"][:len(cols)])[STALL_TICK:]
    held, _, _ = run(sets=(fault, "safety.max_failed_reads=20", "control.observer.load_trend_s=0"))
    dev_held = np.abs(held["true_gap_m"] - reference["true_gap_m"][:len(held)])[STALL_TICK:]
    assert dev.max() < 0.75 * dev_held.max(), (dev.max(), dev_held.max())


def test_a_stall_longer_than_max_stall_s_trips_before_the_next_command():
    cols, events, truth = run({STALL_TICK: 30}, seconds=1.4)  # 15 ms > 10 ms
    trips = [(t, d) for t, kind, d in events if kind == "safety" and d["to"] == "tripped"]
    assert len(trips) == 1
    t, d = trips[0]
    assert d["cause"] == TripCause.STALL.label and d["limit"] == 0.01
    assert d["value"] == pytest.approx(30 * DT) and t == pytest.approx(cols["t_s"][STALL_TICK])
    s = cols["safety"]
    assert (s[:STALL_TICK] != SafetyState.TRIPPED).all() and (s[STALL_TICK:] == SafetyState.TRIPPED).all()
    # The tick after the stall already wrote the safe state, not the law's command.
    assert (cols["valve_voltage_V"][STALL_TICK:] == 0.0).all() and (cols["pump_on"][STALL_TICK:] == 0).all()
    assert "stood still 15.0 ms beyond its period" in d["reason"]


def test_the_late_interlock_counts_missed_deadlines_not_ticks():
    # 60 slots missed in one stall (30 ms), the stall trip off: 60 deadlines > 50 in a row.
    _, events, _ = run({STALL_TICK: 60}, seconds=1.4, sets=("safety.max_stall_s=0",))
    (d,) = [d for _, kind, d in events if kind == "safety" and d["to"] == "tripped"]
    assert d["cause"] == TripCause.LATE.label and d["value"] == 60 and d["limit"] == 50


def test_a_frozen_host_leaves_the_simulated_rig_in_its_safe_state():
    # 100 ms standing still, no host-side trip: the device's watchdog (20 ms) drives the safe
    # outputs meanwhile, as a serial or CAN device does; the host's next command drives again.
    cols, events, truth = run({STALL_TICK: 200}, seconds=1.4,
                              sets=("safety.max_stall_s=0", "safety.max_consecutive_late=0"))
    assert truth.extra["watchdog_trips"] == 1
    p = cols["supply_pressure_Pa"]
    # Pump off from 20 ms into the stall: 80 ms of decay at T_sv = 5 ms leaves nothing.
    assert p[STALL_TICK] < 1e-3 * p[STALL_TICK - 1] + 100.0
    _, _, quiet = run(seconds=0.5)
    assert quiet.extra["watchdog_trips"] == 0
