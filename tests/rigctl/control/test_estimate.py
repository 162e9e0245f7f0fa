"""Gap estimator: exact plane fit on a synthetic tilted disk, health mask cases."""
from __future__ import annotations

import math

import pytest

from rigctl.control.estimate import GapEstimator

UM = 1e-6
OK4 = [True] * 4


def disk(h0, tilt_x, tilt_y, angles=(0, 90, 180, 270), r=0.05, bumps=(0, 0, 0, 0)):
    """Gap at each probe of a rigid disk tilted about x and y (right-hand), plus bumps."""
    out = []
    for a, bump in zip(angles, bumps):
        x, y = r * math.cos(math.radians(a)), r * math.sin(math.radians(a))
        out.append(h0 + math.tan(tilt_x) * y - math.tan(tilt_y) * x + bump)
    return out


@pytest.mark.parametrize("angles", [(0, 90, 180, 270), (10, 100, 200, 300), (45, 135, 225, 315)])
def test_tilt_and_centre_exact_for_tilted_disk(angles):
    est = GapEstimator(mode="mean", probe_angles_deg=angles, probe_radius_m=0.05, disagreement_m=None)
    g = disk(40 * UM, 2e-4, -1e-4, angles=angles)
    e = est.update(g, OK4)
    assert e.tilt_x_rad == pytest.approx(2e-4, rel=1e-9)
    assert e.tilt_y_rad == pytest.approx(-1e-4, rel=1e-9)
    assert e.gap_m == pytest.approx(40 * UM, rel=1e-9)
    assert est.residual_m == pytest.approx(0.0, abs=1e-15)
    assert e.sensor_ok == 0b1111 and e.n_healthy == 4 and not e.fallback


def test_sensor_mode_gap_and_runout():
    est = GapEstimator(mode="sensor", sensor=2, disagreement_m=None)
    g = disk(40 * UM, 2e-4, 0.0)  # sensor 2 at 90 deg sees +r*tan(tilt_x)
    e = est.update(g, OK4)
    assert e.gap_m == g[1]
    assert e.runout_m == pytest.approx(0.05 * math.tan(2e-4), rel=1e-9)
    # Sensor 1 at 0 deg sees no tilt about x: no runout.
    e1 = GapEstimator(mode="sensor", sensor=1, disagreement_m=None).update(g, OK4)
    assert e1.runout_m == pytest.approx(0.0, abs=1e-15)


def test_non_planar_residual():
    # A saddle (+b, -b, +b, -b) is invisible to the plane: h0 and tilt unchanged.
    b = 1 * UM
    g = disk(40 * UM, 0.0, 0.0, bumps=(b, -b, b, -b))
    est = GapEstimator(mode="mean", disagreement_m=None)
    e = est.update(g, OK4)
    assert e.gap_m == pytest.approx(40 * UM)
    assert e.tilt_x_rad == pytest.approx(0.0, abs=1e-12)
    assert est.residual_m == pytest.approx(b)
    assert e.runout_m == pytest.approx(b)


def test_three_probes_exact_plane_and_fallback():
    g = disk(40 * UM, 1e-4, 3e-4)
    est = GapEstimator(mode="sensor", sensor=1, disagreement_m=None)
    e = est.update(g, [False, True, True, True])  # chosen sensor out of range
    assert e.fallback
    assert e.sensor_ok == 0b1110 and e.n_healthy == 3
    # Plane through three probes: exact, and the centre (not the biased plain mean).
    assert e.gap_m == pytest.approx(40 * UM, rel=1e-9)
    assert e.tilt_x_rad == pytest.approx(1e-4, rel=1e-9)
    assert e.tilt_y_rad == pytest.approx(3e-4, rel=1e-9)
    assert math.isnan(e.runout_m)


def test_two_probes_plain_mean_no_tilt():
    g = [30 * UM, 31 * UM, 50 * UM, 60 * UM]
    e = GapEstimator(mode="mean", disagreement_m=None).update(g, [True, True, False, False])
    assert e.gap_m == pytest.approx(30.5 * UM)
    assert math.isnan(e.tilt_x_rad) and math.isnan(e.tilt_y_rad)
    assert e.sensor_ok == 0b0011


def test_no_healthy_sensor_gives_nan():
    e = GapEstimator(mode="sensor").update([40 * UM] * 4, [False] * 4)
    assert math.isnan(e.gap_m) and e.sensor_ok == 0 and e.n_healthy == 0 and e.fallback


def test_stale_sensor():
    est = GapEstimator(mode="sensor", stale_ticks=5, disagreement_m=None)
    masks = []
    for k in range(8):
        g = [40 * UM, (40 + 0.01 * k) * UM, (40 - 0.01 * k) * UM, (40 + 0.02 * k) * UM]
        masks.append(est.update(g, OK4).sensor_ok)
    # Sensor 1 identical from tick 0: stale on its 5th identical value (tick 4).
    assert masks[:4] == [0b1111] * 4
    assert masks[4:] == [0b1110] * 4
    # It recovers as soon as the value moves.
    assert est.update([40.1 * UM, 40 * UM, 41 * UM, 42 * UM], OK4).sensor_ok == 0b1111


def test_stale_off():
    est = GapEstimator(mode="sensor", stale_ticks=0, disagreement_m=None)
    for _ in range(1000):
        e = est.update([40 * UM] * 4, OK4)
    assert e.sensor_ok == 0b1111


def test_disagreement_with_four_and_three():
    est = GapEstimator(mode="sensor", disagreement_m=10 * UM, stale_ticks=0)
    g = [40 * UM, 41 * UM, 39 * UM, 80 * UM]  # sensor 4 far from the median of the others
    e = est.update(g, OK4)
    assert e.sensor_ok == 0b0111
    # With sensor 2 out of range: three candidates, voted against their median.
    e = est.update(g, [True, False, True, True])
    assert e.sensor_ok == 0b0101
    # Tilt within the threshold is not a disagreement.
    e = est.update(disk(40 * UM, 0.5e-4, 0.5e-4), OK4)  # spread 5 um < 10 um threshold
    assert e.sensor_ok == 0b1111


def test_disagreement_needs_two_others():
    est = GapEstimator(mode="sensor", disagreement_m=1 * UM, stale_ticks=0)
    e = est.update([40 * UM, 60 * UM, 0, 0], [True, True, False, False])
    assert e.sensor_ok == 0b0011  # cannot vote with one other


def test_nan_reading_is_unhealthy():
    e = GapEstimator(mode="sensor", disagreement_m=None).update([math.nan, 40 * UM, 40 * UM, 40 * UM], OK4)
    assert e.sensor_ok == 0b1110 and e.fallback and e.gap_m == pytest.approx(40 * UM)


@pytest.mark.parametrize("kwargs, word", [
    ({"mode": "median"}, "mode"),
    ({"sensor": 5}, "sensor"),
    ({"sensor": 0}, "sensor"),
    ({"probe_angles_deg": (0, 90, 180)}, "probe_angles_deg"),
    ({"probe_angles_deg": (0, 180, 0, 180)}, "collinear"),
    ({"probe_radius_m": 0}, "probe_radius_m"),
    ({"stale_ticks": 1}, "stale_ticks"),
    ({"disagreement_m": -1}, "disagreement_m"),
])
def test_bad_parameters(kwargs, word):
    with pytest.raises(ValueError, match=word):
        GapEstimator(**kwargs)


def test_estimator_takes_the_configuration_section():
    # One schema: the [estimator] section is the estimator's settings, so a configuration
    # value reaches the estimator unchanged and a bad one is refused in both places alike.
    from rigctl.config.rig import EstimatorSection

    section = EstimatorSection(mode="sensor", sensor=3, stale_ticks=7, drift_m=None)
    est = GapEstimator(section, period_s=1e-3)
    assert (est.mode, est.sensor, est.stale_ticks, est.drift_m) == ("sensor", 3, 7, None)
    for bad in ({"sensor": 5}, {"drift_tau_s": 0.0}, {"probe_radius_m": float("inf")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            EstimatorSection(**bad)
        with pytest.raises(ValueError, match=next(iter(bad))):
            GapEstimator(**bad)
    with pytest.raises(TypeError, match="not both"):
        GapEstimator(section, sensor=2)


@pytest.mark.parametrize("mode", ["sensor", "mean"])
def test_a_probe_voted_out_is_blended_in_not_stepped(mode):
    # Probe 1 reads 20 um high, the others 100 um: with disagreement_m = 15 um it is voted
    # out. The estimate holds on that tick (what the four gave on the tick before) and then
    # decays to the others' gap with the time constant blend_s: exp(-t / blend_s).
    dt, blend = 5e-4, 0.2
    est = GapEstimator(mode=mode, disagreement_m=15 * UM, stale_ticks=0, drift_m=None, blend_s=blend, period_s=dt)
    before = est.update([110 * UM, 100 * UM, 100 * UM, 100 * UM], OK4).gap_m  # 110 (sensor) or 102.5 (mean)
    assert before == pytest.approx(110 * UM if mode == "sensor" else 102.5 * UM)
    g = [120 * UM, 100 * UM, 100 * UM, 100 * UM]
    first = est.update(g, OK4)
    assert first.sensor_ok == 0b1110 and first.gap_m == pytest.approx(before, abs=1e-12)
    for k in range(1, 2001):
        e = est.update(g, OK4)
    assert e.gap_m - 100 * UM == pytest.approx((before - 100 * UM) * math.exp(-2000 * dt / blend), rel=1e-6)
    # Back in (it agrees again): blended the same way, from where the estimate stands.
    now = e.gap_m
    back = est.update([100 * UM] * 4, OK4)
    assert back.sensor_ok == 0b1111 and back.gap_m == pytest.approx(now * math.exp(-dt / blend)
                                                                        + 100 * UM * (1 - math.exp(-dt / blend)))


def test_without_blending_a_vote_steps_the_estimate():
    est = GapEstimator(mode="sensor", disagreement_m=15 * UM, stale_ticks=0, drift_m=None, blend_s=0.0)
    est.update([110 * UM, 100 * UM, 100 * UM, 100 * UM], OK4)
    e = est.update([120 * UM, 100 * UM, 100 * UM, 100 * UM], OK4)
    assert e.fallback and e.gap_m == pytest.approx(100 * UM)


def test_a_lost_estimate_starts_afresh():
    # No healthy probe: NaN, and no offset carried into the first estimate after it.
    est = GapEstimator(mode="mean", disagreement_m=None, stale_ticks=0, drift_m=None, blend_s=0.2)
    est.update([110 * UM] * 4, OK4)
    assert math.isnan(est.update([0.0] * 4, [False] * 4).gap_m)
    assert est.update([90 * UM] * 4, OK4).gap_m == pytest.approx(90 * UM)
