"""Sweeps: cases through local processes (order, resume, a failing case) and a local Dask cluster."""
from __future__ import annotations

import concurrent.futures as cf
import json
from pathlib import Path

import pytest

from rigctl.config.loading import ConfigError
from rigctl.data.runs import open_run
from rigctl.studies.sweep import CASE_FILE, QUICK_SETS, Case, CaseError, cases_grid, make_executor, run_sweep

# Tiny cases: 0.2 s sessions (400 ticks) on a coarse film grid and a small table.
FAST = QUICK_SETS + ("loop.duration_s=0.2", "loop.settle_s=0.05")


def tiny_cases(prefix: str = "c") -> list[Case]:
    return cases_grid(prefix, {"sim.load.amplitude_N": [25.0, 50.0], "control.mode": ["passive", "active"]},
                      fixed=FAST)


def check_results(results, cases, out: Path) -> None:
    assert [r.case.name for r in results] == [c.name for c in cases]  # case order, not completion order
    for r in results:
        assert r.run_dir.parent == out / r.case.name
        assert r.summary["clean_close"] and r.summary["exit"] == "ok"
        assert r.summary["mode"] == r.case.tags["control.mode"]
        run = open_run(r.run_dir)
        assert len(run.frames) == 401 and len(run.session_frames) == 400  # 0.2 s at 2 kHz, and the end
        assert run.config["sim"]["load"]["amplitude_N"] == r.case.tags["sim.load.amplitude_N"]
        assert run.config["loop"]["clock"] == "virtual"


def test_local_processes_run_every_case_in_case_order_and_resume(tmp_path):
    cases = tiny_cases()
    first = run_sweep(cases, tmp_path, executor="local:2", progress=False)
    check_results(first, cases, tmp_path)
    assert not any(r.resumed for r in first)
    # A second run finds every run folder closed cleanly and runs nothing.
    seen = []
    again = run_sweep(cases, tmp_path, executor="local:2", progress=False, on_result=seen.append)
    assert all(r.resumed for r in again) and seen == []
    assert [r.run_dir for r in again] == [r.run_dir for r in first]
    # A run folder that did not close cleanly is run again; the others are resumed.
    summary = first[1].run_dir / "summary.json"
    data = json.loads(summary.read_text())
    summary.write_text(json.dumps(dict(data, clean_close=False)))
    third = run_sweep(cases, tmp_path, executor="local:1", progress=False)
    assert [r.resumed for r in third] == [True, False, True, True]
    assert third[1].run_dir != first[1].run_dir and third[1].summary["clean_close"]


def test_a_study_folder_never_mixes_settings(tmp_path):
    # Same case names, other settings (a longer run, another seed): nothing is resumed from
    # the other study's runs, and each study resumes its own afterwards.
    short = tiny_cases()[:1]
    longer = [Case(c.name, c.overrides + ("loop.duration_s=0.3",), c.seed, c.tags) for c in short]
    reseeded = [Case(c.name, c.overrides, 99, c.tags) for c in short]
    ex = cf.ThreadPoolExecutor(1)  # in this process: no worker to start for each of the four sweeps
    try:
        a = run_sweep(short, tmp_path, executor=ex, progress=False)
        b = run_sweep(longer, tmp_path, executor=ex, progress=False)
        assert not any(r.resumed for r in b) and all(len(open_run(r.run_dir).session_frames) == 600 for r in b)
        c = run_sweep(reseeded, tmp_path, executor=ex, progress=False)
        assert not any(r.resumed for r in c)
        again = run_sweep(short, tmp_path, executor=ex, progress=False)
    finally:
        ex.shutdown()
    assert all(r.resumed for r in again) and [r.run_dir for r in again] == [r.run_dir for r in a]
    assert json.loads((a[0].run_dir / CASE_FILE).read_text())["overrides"] == list(short[0].overrides)


def test_a_failing_case_raises_an_error_naming_it(tmp_path):
    # 10 V = 100 kPa: the hydrostatic force alone lifts the rotor, so the simulated rig
    # has no initial equilibrium; that shows only when the worker builds the rig.
    good = Case("good", FAST)
    bad = Case("lifts_off", FAST + ("sim.initial_valve_voltage_V=10.0",))
    with pytest.raises(CaseError, match=r"case 'lifts_off' failed: DriverError: .*initial_valve_voltage_V") as e:
        run_sweep([good, bad], tmp_path, executor="local:1", progress=False)
    assert e.value.case.name == "lifts_off"


def test_bad_executor_specs_are_refused():
    with pytest.raises(ConfigError, match="allowed: local, local:N or dask://HOST:PORT"):
        make_executor("threads")
    with pytest.raises(ConfigError, match="positive integer"):
        make_executor("local:0")
    with pytest.raises(ValueError, match="unique"):
        run_sweep([Case("a"), Case("a")], "unused", progress=False)


def test_cases_on_a_local_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    cases = tiny_cases("dask")[:3]
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        host, port = cluster.scheduler_address.removeprefix("tcp://").rsplit(":", 1)
        results = run_sweep(cases, tmp_path, executor=f"dask://{host}:{port}", progress=False)
        check_results(results, cases, tmp_path)
        assert not any(r.resumed for r in results)
        again = run_sweep(cases, tmp_path, executor=f"dask://{host}:{port}", progress=False)
        assert all(r.resumed for r in again)
    # The figures of the summaries are those of the cases: passive at constant voltage.
    by_name = {r.case.name: r for r in results}
    passive = [r for r in by_name.values() if r.case.tags["control.mode"] == "passive"]
    assert passive and all(r.summary["gap_mean_m"] > 0 for r in passive)


def test_an_unreachable_dask_scheduler_is_a_clear_error():
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        make_executor("dask://127.0.0.1:9", connect_timeout_s=1.0)
