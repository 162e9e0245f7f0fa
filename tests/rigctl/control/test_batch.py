"""The compiled batch on the virtual clock gives the frames of the tick-by-tick loop, bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.channels import ChannelMap
from rigctl.control.frame import FIELD_NAMES, INDEX, to_columns
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_loop, build_rig
from rigctl.studies.sweep import QUICK_SETS


def frames(sets, batched, seconds=1.0, plan=None):
    cfg, _ = load_rig_config(None, list(QUICK_SETS) + ['loop.clock="virtual"'] + list(sets))
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm, 5)
    rows, blocks = [], []
    loop = build_loop(cfg, rig, cm, None if batched else rows.append, None)
    if batched:
        loop.publish_block = blocks.append
    if plan is not None:
        # The plan timer: both paths apply its commands at the start of the tick it names.
        steps = list(plan)

        def due(t):
            while steps and steps[0][0] <= t + 1e-12:
                steps.pop(0)[1](loop)
            return steps[0][0] if steps else float("inf")

        loop.on_due, loop.due_s = due, steps[0][0]
    try:
        loop.run(seconds)
    finally:
        rig.close()
    if batched:
        assert len(blocks) > 1
        return np.concatenate(blocks), loop
    return np.array(rows, dtype=float), loop


@pytest.mark.parametrize("sets", [[], ['control.law="pid"', "sim.valve_gain_Pa_per_V=1e4",
                                       "sim.initial_valve_voltage_V=0.299", "control.passive_valve_voltage_V=0.299"]])
def test_batched_frames_equal_the_tick_by_tick_frames(sets):
    plan = [(0.2, lambda lp: lp.set_mode("passive")), (0.4, lambda lp: lp.set_mode("active")),
            (0.6, lambda lp: lp.set_set_point(105e-6, ramp_rate_m_s=1e-4)),
            (0.8, lambda lp: lp.trip("plan")), (0.85, lambda lp: lp.reset_safety())]
    a, la = frames(sets, batched=False, plan=plan)
    b, lb = frames(sets, batched=True, plan=plan)
    assert a.shape == b.shape == (2000, len(FIELD_NAMES))
    keep = [i for i, n in enumerate(FIELD_NAMES) if n != "compute_s"]
    diff = [FIELD_NAMES[i] for i in keep if not np.array_equal(a[:, i], b[:, i], equal_nan=True)]
    assert not diff
    c = to_columns([tuple(r) for r in b])
    assert set(c["mode"][int(0.25 * 2000):int(0.35 * 2000)]) == {0}  # the plan really ran
    assert 2 in set(c["safety"])
    assert la.summary(2000) == lb.summary(2000)


def test_a_probe_fault_in_a_batch_is_handled_at_its_tick():
    sets = ['sim.faults=[{kind="probe_fail", channel="gap_2", start_s=0.3, value_V=9.99}]']
    a, _ = frames(sets, batched=False)
    b, _ = frames(sets, batched=True)
    i = INDEX["sensor_ok"]
    assert np.array_equal(a[:, i], b[:, i])
    k = int(np.argmax(b[:, i] != 15))
    assert k == 600 and b[k, i] == 0b1101  # from the first faulty reading: the railed probe is out


def test_a_failed_read_in_a_batch_is_recorded_as_the_loop_records_it():
    # No reading (NaN raw volts) on the failed reads, on both paths.
    sets = ['sim.faults=[{kind="read_timeout", start_s=0.2, duration_s=0.0008}]']
    a, _ = frames(sets, batched=False, seconds=0.6)
    b, _ = frames(sets, batched=True, seconds=0.6)
    keep = [i for i, n in enumerate(FIELD_NAMES) if n != "compute_s"]
    assert np.array_equal(a[:, keep], b[:, keep], equal_nan=True)
    raw = b[:, INDEX["raw_gap_1_V"]]
    assert np.isnan(raw[400:402]).all() and not np.isnan(raw[402:]).any()
