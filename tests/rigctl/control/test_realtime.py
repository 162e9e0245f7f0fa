"""Real-time scheduling of the loop: the plan on a given machine, the OS calls (real where this
machine permits them, substituted where a refusal is the point), what a session records."""
from __future__ import annotations

import json
import os
import sys
import threading

import pytest

from rigctl.control import realtime as rt
from rigctl.control.clock import RealClock
from rigctl.control.realtime import (RealTimeError, RealTimeWarning, configure_realtime, give_threads_back, in_force,
                                     keep_threads_off, plan_realtime, rt_throttling_problem)
from rigctl.studies.sweep import QUICK_SETS

CPUS = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
FIFO_REFUSED = rt.fifo_refusal(rt.DEFAULT_PRIORITY) if sys.platform.startswith("linux") else "not Linux"
REFUSED = "permission denied (needs root, CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf)"


# --------------------------------------------------------------------------- the plan
def plan(setting="auto", cpus=None, wait="auto", refusal=None, available=(0, 1), **kw):
    return plan_realtime(setting, kw.get("priority", 50), cpus, wait, 4e-4, 5e-4, refusal=refusal,
                         available=available)


def test_where_permitted_the_loop_runs_fifo_on_the_last_cpu_and_the_rest_get_the_others():
    p = plan(available=(0, 1, 2, 3))
    assert (p.priority, p.loop_cpus, p.other_cpus, p.wait, p.note) == (50, (3,), (0, 1, 2), "hybrid", None)


def test_where_refused_the_loop_runs_ordinary_unpinned_spinning_and_one_line_says_what_it_costs():
    p = plan(refusal=REFUSED)
    assert (p.priority, p.loop_cpus, p.other_cpus, p.wait) == (None, None, None, "spin")
    assert "\n" not in p.note and "not permitted" in p.note and "permission denied" in p.note
    assert "misses deadlines" in p.note and 'loop.realtime = "off"' in p.note


def test_off_asks_nothing_and_pins_only_where_told():
    assert plan("off", refusal=REFUSED) == plan("off")  # the machine is not asked
    p = plan("off")
    assert (p.priority, p.loop_cpus, p.wait, p.note) == (None, None, "spin", None)
    p = plan("off", cpus=[0])
    assert (p.loop_cpus, p.other_cpus) == ((0,), (1,))


def test_required_without_permission_is_an_error_naming_the_key():
    with pytest.raises(RealTimeError, match=r'loop.realtime = "required": .*permission denied'):
        plan("required", refusal=REFUSED)
    assert plan("required").required and plan("required").priority == 50


@pytest.mark.parametrize("cpus, available, loop_cpus, other", [
    (None, (0,), None, None),        # one CPU: nothing to keep apart
    ([], (0, 1), None, None),        # [] : not pinned
    ([0], (0, 1), (0,), (1,)),       # the one asked for
    ([0, 1], (0, 1), (0, 1), None),  # every CPU: no other left
])
def test_the_cpus(cpus, available, loop_cpus, other):
    p = plan(cpus=cpus, available=available)
    assert (p.loop_cpus, p.other_cpus) == (loop_cpus, other)


def test_an_explicit_wait_is_kept_and_bad_settings_are_named():
    assert plan(wait="spin").wait == "spin" and plan(wait="sleep", refusal=REFUSED).wait == "sleep"
    with pytest.raises(ValueError, match="loop.realtime"):
        plan("sometimes")
    with pytest.raises(ValueError, match="loop.rt_priority"):
        plan(priority=0)


def test_the_switch_interval_leaves_a_gil_holder_a_quarter_period():
    assert rt.switch_interval_for(5e-4, 5e-3) == 1.25e-4
    assert rt.switch_interval_for(0.1, 5e-3) == 5e-3        # never longer than it was
    assert rt.switch_interval_for(1e-5, 5e-3) == 25e-6      # nor absurdly short


# --------------------------------------------------------------------------- the OS calls
def test_realtime_knob_values_checked():
    with pytest.raises(ValueError, match="rt_priority"):
        configure_realtime(priority=0)
    with pytest.raises(ValueError, match="timer_slack_ns"):
        configure_realtime(timer_slack_ns=0)


def test_realtime_knobs_report_instead_of_crashing():
    # Timer slack on the calling thread is harmless and allowed to anyone.
    msgs = configure_realtime(timer_slack_ns=50_000)
    assert len(msgs) == 1 and msgs[0].startswith(("ok:", "failed:"))


def _refuse(*a):
    raise PermissionError(1, "Operation not permitted")


def test_sched_fifo_refusal_is_a_message(monkeypatch):
    # Never really switch the test process to SCHED_FIFO: simulate the refusal.
    monkeypatch.setattr(os, "sched_setscheduler", _refuse, raising=False)
    msgs = configure_realtime(priority=10)
    assert msgs == [msgs[0]] and msgs[0].startswith("failed: SCHED_FIFO priority 10")
    assert "CAP_SYS_NICE" in msgs[0]
    assert rt.fifo_refusal(10) == REFUSED


def test_affinity_refusal_is_a_message(monkeypatch):
    def refuse(*a):
        raise OSError(22, "Invalid argument")

    monkeypatch.setattr(os, "sched_setaffinity", refuse, raising=False)
    msgs = configure_realtime(cpus=[999])
    assert msgs[0].startswith("failed: CPU affinity [999]")


def test_strict_realtime_raises_clear_error(monkeypatch):
    import rigctl.control.clock as clock_mod

    monkeypatch.setattr(clock_mod, "configure_realtime",
                        lambda *a: ["failed: SCHED_FIFO priority 50: permission denied (needs root)"])
    c = RealClock(1e-3, rt_priority=50, rt_strict=True)
    with pytest.raises(RealTimeError, match="needs root"):
        c.start()
    c = RealClock(1e-3, rt_priority=50)
    with pytest.warns(RealTimeWarning, match="permission denied"):
        c.start()
    c.finish()
    assert c.rt_messages[0].startswith("failed")


@pytest.mark.skipif(len(CPUS) < 2, reason="one CPU: no other to move a thread to")
def test_the_other_threads_are_moved_off_and_given_back():
    ready, done = threading.Event(), threading.Event()
    tid: list[int] = []

    def helper() -> None:
        tid.append(threading.get_native_id())
        ready.set()
        done.wait()

    t = threading.Thread(target=helper, daemon=True)
    t.start()
    ready.wait()
    try:
        before_cpus, before_nice = os.sched_getaffinity(tid[0]), os.getpriority(os.PRIO_PROCESS, tid[0])
        nice = -5 if os.geteuid() == 0 else None  # a lower niceness needs the privilege the loop has
        taken = keep_threads_off(CPUS[:1], nice)
        assert os.sched_getaffinity(tid[0]) == set(CPUS[:1])
        if nice is not None:
            assert os.getpriority(os.PRIO_PROCESS, tid[0]) == nice
        assert threading.get_native_id() not in taken  # the calling thread keeps its own
        give_threads_back(taken)
        assert os.sched_getaffinity(tid[0]) == before_cpus
        assert os.getpriority(os.PRIO_PROCESS, tid[0]) == before_nice
    finally:
        done.set()
        t.join()


@pytest.mark.skipif(FIFO_REFUSED is not None or len(CPUS) < 2, reason=f"SCHED_FIFO not permitted: {FIFO_REFUSED}")
def test_the_real_clock_runs_its_thread_fifo_pinned_and_gives_it_all_back():
    # On a thread of its own, which never spins: a real SCHED_FIFO for a moment, then back.
    seen: dict = {}
    main_tid = threading.get_native_id()
    main_before = os.sched_getaffinity(main_tid)

    def loop_thread() -> None:
        clock = RealClock(1e-3, wait="hybrid", rt_priority=50, cpu_affinity=CPUS[-1:], other_cpus=CPUS[:-1])
        clock.start()
        seen["during"] = dict(clock.realtime)
        seen["main_during"] = os.sched_getaffinity(main_tid)
        seen["switch_during"] = sys.getswitchinterval()
        clock.finish()
        seen["after"] = in_force()

    old_switch = sys.getswitchinterval()
    t = threading.Thread(target=loop_thread)
    t.start()
    t.join()
    d = seen["during"]
    assert (d["policy"], d["priority"], d["cpus"], d["other_cpus"]) == ("SCHED_FIFO", 50, CPUS[-1:], CPUS[:-1])
    assert seen["main_during"] == set(CPUS[:-1])          # the process's other threads kept off
    assert seen["switch_during"] == d["switch_interval_s"] == 2.5e-4
    assert seen["after"]["policy"] == "SCHED_OTHER" and seen["after"]["cpus"] == CPUS
    assert os.sched_getaffinity(main_tid) == main_before and sys.getswitchinterval() == old_switch


# --------------------------------------------------------------------------- the kernel's budget
@pytest.mark.parametrize("wait, spin_s, runtime, stalls", [
    ("spin", 4e-4, "950000", True),
    ("hybrid", 4e-4, "950000", False),     # sleeps before each deadline at 2 kHz: within budget
    ("hybrid", 6e-4, "950000", True),      # spins the whole 0.5 ms period
    ("spin", 4e-4, "-1", False),           # the budget is off
    ("spin", 4e-4, "1000000", False),      # ... the whole period
    ("sleep", 4e-4, "950000", False),
])
def test_a_fifo_loop_that_never_sleeps_is_refused_while_the_kernel_throttles_it(tmp_path, wait, spin_s, runtime,
                                                                                stalls):
    path, period = tmp_path / "sched_rt_runtime_us", tmp_path / "sched_rt_period_us"
    path.write_text(runtime + "\n")
    period.write_text("1000000\n")
    problem = rt_throttling_problem(wait, spin_s, 5e-4, 50, runtime_path=str(path), period_path=str(period))
    assert (problem is not None) == stalls
    if stalls:
        assert "loop.rt_priority = 50" in problem and "50 ms of every 1 s" in problem
        assert "950000" in problem and 'loop.wait = "hybrid"' in problem
    assert rt_throttling_problem(wait, spin_s, 5e-4, None, runtime_path=str(path), period_path=str(period)) is None


# --------------------------------------------------------------------------- a session
def _real_session(tmp_path, *sets):
    from rigctl.config.rig import load_rig_config
    from rigctl.session.run import run_session

    # No stall trip: these sessions are about the scheduling, on a machine the suite keeps busy.
    cfg, raw = load_rig_config(None, ['loop.clock="real"', "loop.duration_s=0.2", f'recording.root="{tmp_path}"',
                                      "safety.max_stall_s=0", *QUICK_SETS, *sets])
    return run_session(cfg, raw, seed=3, progress=False)


def test_a_session_refuses_fifo_with_a_throttled_spin_before_it_makes_a_run_folder(tmp_path, monkeypatch):
    from rigctl.config.loading import ConfigError

    budget = tmp_path / "sched_rt_runtime_us"
    budget.write_text("950000\n")
    monkeypatch.setattr(rt, "RT_RUNTIME_PATH", str(budget))
    monkeypatch.setattr(rt, "fifo_refusal", lambda priority: None)
    with pytest.raises(ConfigError, match="rt_priority"):
        _real_session(tmp_path, "loop.rt_priority=10", 'loop.wait="spin"')
    assert not any(tmp_path.glob("*/summary.json"))


def test_a_session_records_what_was_in_force(tmp_path):
    res = _real_session(tmp_path)
    r = json.loads((res.run_dir / "summary.json").read_text())["realtime"]
    assert r == res.summary["realtime"]
    assert r["switch_interval_s"] == 1.25e-4
    if FIFO_REFUSED is None:
        assert (r["policy"], r["priority"], r["wait"], r["note"]) == ("SCHED_FIFO", 50, "hybrid", None)
        if len(CPUS) >= 2:
            assert (r["cpus"], r["other_cpus"]) == (CPUS[-1:], CPUS[:-1])
    else:
        assert r["policy"] == "SCHED_OTHER" and "not permitted" in r["note"]


def test_where_it_is_not_permitted_a_session_says_so_in_one_line_and_runs_ordinary(tmp_path, monkeypatch):
    monkeypatch.setattr(rt, "fifo_refusal", lambda priority: REFUSED)
    with pytest.warns(RealTimeWarning) as caught:
        res = _real_session(tmp_path)
    lines = [str(w.message) for w in caught if issubclass(w.category, RealTimeWarning)]
    assert len(lines) == 1 and "\n" not in lines[0]
    r = res.summary["realtime"]
    assert (r["policy"], r["priority"], r["wait"], r["other_cpus"]) == ("SCHED_OTHER", 0, "spin", None)
    assert r["cpus"] == CPUS and "permission denied" in r["note"]
    assert res.summary["ended"] == "completed"


def test_required_and_not_permitted_runs_nothing_and_exits_1(tmp_path, monkeypatch, capsys):
    from rigctl.cli import main

    monkeypatch.setattr(rt, "fifo_refusal", lambda priority: REFUSED)
    rc = main(["run", "--duration", "0.2", "--quiet", "--out", str(tmp_path), "--set", 'loop.realtime="required"'])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith('error: loop.realtime = "required"') and "\n" not in err
    assert not any(tmp_path.iterdir())
