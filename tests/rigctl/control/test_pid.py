"""PID against analytic responses (error in um with error_scale=1e6, output in V)."""
from __future__ import annotations

import math

import pytest

from rigctl.control.pid import PID

UM = 1e-6


def test_p_only_step_output_is_kp_times_error_in_um():
    pid = PID(error_scale=1e6, kp=7.5, ki=0.0, kd=0.0)
    # 2 um more gap wanted -> +15 V (more gap -> more pressure -> more voltage).
    assert pid.update(52 * UM, 50 * UM, 5e-4) == pytest.approx(15.0, rel=1e-12)
    assert pid.p == pytest.approx(15.0, rel=1e-12)
    assert pid.error == pytest.approx(2.0, rel=1e-9)
    # Gap too large -> negative output.
    assert pid.update(50 * UM, 51 * UM, 5e-4) == pytest.approx(-7.5, rel=1e-9)


def test_error_scale_is_a_parameter():
    pid = PID(kp=2.0, ki=0.0, kd=0.0, error_scale=1.0)
    assert pid.update(3.0, 1.0, 0.1) == pytest.approx(4.0)


def test_i_only_constant_error_integral_is_exact():
    pid = PID(error_scale=1e6, kp=0.0, ki=15.0, kd=0.0)
    dt = 5e-4
    e_um = 0.4
    n = 1000
    for _ in range(n):
        u = pid.update(50.4 * UM, 50 * UM, dt)
    # u = Ki * e * t exactly (rectangular rule is exact for a constant error).
    assert u == pytest.approx(15.0 * e_um * n * dt, rel=1e-9)
    assert pid.i == pytest.approx(u)


def test_i_only_with_varying_dt():
    pid = PID(error_scale=1e6, kp=0.0, ki=2.0, kd=0.0)
    total = 0.0
    for dt in (1e-3, 2e-3, 5e-4, 3e-3):
        pid.update(51 * UM, 50 * UM, dt)
        total += dt
    assert pid.output == pytest.approx(2.0 * 1.0 * total, rel=1e-9)


def test_derivative_on_measurement_no_kick_on_set_point_step():
    pid = PID(error_scale=1e6, kp=0.0, ki=0.0, kd=0.05)
    pid.update(50 * UM, 50 * UM, 5e-4)
    u = pid.update(80 * UM, 50 * UM, 5e-4)  # set point steps, measurement steady
    assert u == 0.0 and pid.d == 0.0


def test_derivative_of_measurement_ramp_unfiltered():
    pid = PID(error_scale=1e6, kp=0.0, ki=0.0, kd=0.05, derivative_filter_s=0.0)
    dt = 1e-3
    rate_um_s = 100.0  # gap rising at 100 um/s
    for k in range(5):
        u = pid.update(50 * UM, (50 + rate_um_s * k * dt) * UM, dt)
    assert u == pytest.approx(-0.05 * rate_um_s, rel=1e-6)


def test_derivative_filter_time_constant():
    tau = 2e-3
    dt = 1e-4
    pid = PID(error_scale=1e6, kp=0.0, ki=0.0, kd=1.0, derivative_filter_s=tau)
    rate_um_s = 10.0
    pid.update(0.0, 0.0, dt)
    d = []
    for k in range(1, 200):
        d.append(pid.update(0.0, rate_um_s * k * dt * UM, dt))
    # Step of the raw derivative at sample 1: filtered response -r(1 - exp(-t/tau)),
    # t counted from the first sample that sees the ramp.
    for k in (0, 9, 19, 49, 198):
        t = (k + 1) * dt
        assert d[k] == pytest.approx(-rate_um_s * (1 - math.exp(-t / tau)), rel=1e-9)
    # At t = tau the filter reaches 1 - 1/e of its final value.
    k_tau = round(tau / dt) - 1
    assert d[k_tau] / -rate_um_s == pytest.approx(1 - math.exp(-1), rel=1e-9)


def _saturating_run(anti_windup: str | None):
    """First-order plant driven into saturation, then the set point comes back in reach."""
    if anti_windup is None:
        # Naive: no anti-windup, no limit on the integral (clamp only the output).
        pid = _NaivePID(kp=0.5, ki=50.0, lo=0.0, hi=10.0)
    else:
        pid = PID(error_scale=1e6, kp=0.5, ki=50.0, kd=0.0, output_limits=(0.0, 10.0), anti_windup=anti_windup)
    y = 0.0  # plant output, um; steady state y = 2 * u (um/V)
    dt = 1e-3
    ys = []
    for k in range(3000):
        sp = 40.0 if k < 1000 else 10.0  # 40 um unreachable (max 20 um), then 10 um
        u = pid.update(sp * UM, y * UM, dt)
        y += dt / 0.02 * (2.0 * u - y)
        ys.append(y)
    return ys


class _NaivePID:
    def __init__(self, kp, ki, lo, hi):
        self.kp, self.ki, self.lo, self.hi, self.i = kp, ki, lo, hi, 0.0

    def update(self, sp, m, dt):
        e = (sp - m) * 1e6
        self.i += self.ki * e * dt
        return min(max(self.kp * e + self.i, self.lo), self.hi)


@pytest.mark.parametrize("scheme", ["clamp", "back_calculation"])
def test_anti_windup_recovers_faster_than_naive(scheme):
    naive = _saturating_run(None)
    good = _saturating_run(scheme)

    def settle_index(ys):
        # First tick after the set-point change from which |y - 10| < 0.5 um holds.
        for k in range(1000, 3000):
            if all(abs(v - 10.0) < 0.5 for v in ys[k:]):
                return k
        return 10**9

    assert settle_index(good) < settle_index(naive)
    assert settle_index(good) - 1000 < 200  # within 0.2 s
    # The naive one winds up: it stays saturated high long after the change.
    assert naive[1100] > 19.0
    assert good[1100] < 12.0


def test_clamp_holds_integral_while_saturated():
    pid = PID(error_scale=1e6, kp=0.0, ki=10.0, kd=0.0, output_limits=(0.0, 1.0))
    for _ in range(1000):
        pid.update(10 * UM, 0.0, 1e-3)
    assert pid.output == 1.0
    assert pid.i == pytest.approx(1.0)
    # Error reverses: the output leaves the limit on the very first tick.
    u = pid.update(0.0, 10 * UM, 1e-3)
    assert u < 1.0


def test_bumpless_manual_to_auto():
    pid = PID(error_scale=1e6, kp=7.5, ki=15.0, kd=0.05, output_limits=(0.0, 10.0), derivative_filter_s=1e-3, auto=False)
    dt = 5e-4
    gap = 49.0
    for k in range(100):
        if k < 20:
            gap += 0.04  # moving, then steady (the filtered derivative decays)
        assert pid.update(50 * UM, gap * UM, dt) == pid.output  # manual: output held
    manual_u = 3.3
    pid.set_auto(True, manual_u)
    assert pid.output == pytest.approx(manual_u)
    # Next tick, same measurement: the output moves only by Ki*e*dt (+ a decayed
    # derivative remainder), although P alone is 7.5 V/um * 0.2 um = 1.5 V and
    # the integral had to go negative to hold 3.3 V.
    u = pid.update(50 * UM, gap * UM, dt)
    e_um = 50 - gap
    assert pid.i < 3.3 - 1.4
    assert u - manual_u == pytest.approx(15.0 * e_um * dt, abs=1e-6)
    # Without the bumpless init the P term alone would have jumped by ~7.5*0.8 V.
    naive = PID(error_scale=1e6, kp=7.5, ki=15.0, kd=0.05, output_limits=(0.0, 10.0))
    assert abs(naive.update(50 * UM, gap * UM, dt) - manual_u) > 1.0


def test_bumpless_exact_with_p_and_i_only():
    pid = PID(error_scale=1e6, kp=2.0, ki=4.0, kd=0.0, auto=False)
    pid.update(51 * UM, 50 * UM, 1e-3)  # e = 1 um
    pid.set_auto(True, 6.0)
    u = pid.update(51 * UM, 50 * UM, 1e-3)
    assert u == pytest.approx(6.0 + 4.0 * 1.0 * 1e-3, rel=1e-12)


def test_gain_change_without_output_jump():
    pid = PID(error_scale=1e6, kp=1.0, ki=5.0, kd=0.0, output_limits=(-100, 100))
    dt = 1e-3
    for _ in range(100):
        u0 = pid.update(52 * UM, 50 * UM, dt)  # e = 2 um
    pid.set_gains(kp=3.0, ki=10.0)
    u1 = pid.update(52 * UM, 50 * UM, dt)
    # Only the new integral increment differs: Ki_new * e * dt.
    assert u1 - u0 == pytest.approx(10.0 * 2.0 * dt, rel=1e-9)
    assert pid.tunings == (3.0, 10.0, 0.0)
    assert pid.p == pytest.approx(6.0)


def test_gain_change_kd_continuous():
    pid = PID(error_scale=1e6, kp=1.0, ki=0.0, kd=0.1, derivative_filter_s=0.0)
    dt = 1e-3
    for k in range(10):
        u0 = pid.update(0.0, k * 1.0 * UM, dt)  # 1000 um/s
    pid.set_gains(kd=0.2)
    u1 = pid.update(0.0, 10 * UM, dt)
    # P changes by -1 V (one more um); D and the integral shift cancel.
    assert u1 - u0 == pytest.approx(-1.0, rel=1e-9)


def test_set_point_ramp():
    pid = PID(error_scale=1e6, kp=1.0, ki=0.0, kd=0.0, ramp_rate=10 * UM)  # 10 um/s
    dt = 0.01
    pid.update(50 * UM, 50 * UM, dt)
    sps = []
    for _ in range(150):
        pid.update(60 * UM, 50 * UM, dt)
        sps.append(pid.set_point)
    # Moves 0.1 um per tick, reaches 60 um after 100 ticks, then stays.
    assert sps[0] == pytest.approx(50.1 * UM)
    assert sps[49] == pytest.approx(55.0 * UM)
    assert sps[99] == pytest.approx(60.0 * UM)
    assert sps[149] == 60 * UM
    assert pid.target == 60 * UM
    # Downward ramp too.
    pid.update(59 * UM, 50 * UM, dt)
    assert pid.set_point == pytest.approx(59.9 * UM)


def test_output_limits_clamp():
    pid = PID(error_scale=1e6, kp=7.5, ki=0.0, kd=0.0, output_limits=(0.0, 10.0))
    assert pid.update(60 * UM, 50 * UM, 1e-3) == 10.0
    assert pid.update(40 * UM, 50 * UM, 1e-3) == 0.0


@pytest.mark.parametrize("kwargs, word", [
    ({"output_limits": (5, 1)}, "output_limits"),
    ({"derivative_filter_s": -1}, "derivative_filter_s"),
    ({"error_scale": 0}, "error_scale"),
    ({"ramp_rate": -1}, "ramp_rate"),
    ({"anti_windup": "magic"}, "anti_windup"),
    ({"kp": float("nan")}, "kp"),
])
def test_bad_parameters_name_themselves(kwargs, word):
    with pytest.raises(ValueError, match=word):
        PID(**kwargs)


def test_bad_dt():
    with pytest.raises(ValueError, match="dt"):
        PID().update(0.0, 0.0, 0.0)


def test_default_gains_are_per_mm_of_gap_error():
    # The rig configuration's keys are V per mm: so is the default error scale.
    pid = PID(kp=7.5, ki=0.0, kd=0.0)
    assert pid.update(52 * UM, 50 * UM, 5e-4) == pytest.approx(7.5 * 2e-3, rel=1e-12)
