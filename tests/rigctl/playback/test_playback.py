"""Replay of recorded runs: to an .rrd (read back with rerun's reader), through the
controller (the regression: identical commands), export, and the CLI's errors."""
from __future__ import annotations

import csv
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from drivers.registry import register_backend, unregister_backend
from rigctl.cli import build_parser
from rigctl.control.frame import FIELD_NAMES
from rigctl.view.bind import wait_listening
from rigctl.view.encoding import EVENTS_PATH, SCALAR_PATHS, SIM_PATHS
from rigctl.playback import (REAL_CLOCK_TOLERANCE_V, ReplayError, read_compare, replay_through_controller,
                             replay_to_viewer)
from rigctl.playback.recorded_clock import tick_starts
from rigctl.data.runs import open_run

rr_chunk = pytest.importorskip("rerun.chunk")

from plant import PLANT, PlantRig, record_run  # noqa: E402
from rrd_read import rrd_rows  # noqa: E402

UM = 1e-6


@pytest.fixture(scope="module", autouse=True)
def plant_backend():
    register_backend(PLANT, PlantRig, replace=True)
    yield
    unregister_backend(PLANT)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return record_run(tmp_path_factory.mktemp("runs"), seconds=1.0)


# ------------------------------------------------------------------ to the viewer
def test_replay_to_rrd_has_every_entity_with_the_recordings_rows(recorded, tmp_path):
    run = open_run(recorded)
    n = run.table.num_rows
    out = tmp_path / "replay.rrd"
    res = replay_to_viewer(recorded, [f"rrd:{out}"], film_images_hz=0.0)
    assert res["rows"] == n == 1001  # 1 s at 1 kHz and the session's safe-state frame
    rows = rrd_rows(out)
    for path in SCALAR_PATHS:
        assert rows.get("/" + path) == n, path
    # Events: everything in events.jsonl inside the window, operator commands included.
    assert rows["/" + EVENTS_PATH] == len(run.events) == res["events"]
    # Both timelines, with the recorded acquisition times.
    chunks = [c for c in rr_chunk.RrdReader(str(out)).stream().to_chunks()
              if c.entity_path == "/gap/estimate_um" and not c.is_static]
    assert set(chunks[0].timeline_names) == {"t", "tick"}
    t_ns = np.concatenate([c.to_record_batch().column("t").to_numpy().astype("int64") for c in chunks])
    assert np.abs(np.sort(t_ns) - run.table.column("t_s").to_numpy() * 1e9).max() <= 1.0  # integer ns
    # The blueprint travels with it.
    assert rr_chunk.RrdReader(str(out)).blueprints()


def test_replay_window_cuts_rows(recorded, tmp_path):
    out = tmp_path / "win.rrd"
    res = replay_to_viewer(recorded, [("rrd", out)], t_from=0.2, t_to=0.4, film_images_hz=0.0)
    t = open_run(recorded).table.column("t_s").to_numpy()
    expected = int(((t >= 0.2) & (t <= 0.4)).sum())
    assert res["rows"] == expected and 150 < expected < 250
    assert rrd_rows(out)["/gap/sensors_um"] == expected


def test_replay_paced_sends_the_same_rows(recorded, tmp_path):
    out = tmp_path / "paced.rrd"
    res = replay_to_viewer(recorded, [f"rrd:{out}"], speed=50.0, t_to=0.5, film_images_hz=0.0)
    assert rrd_rows(out)["/valve/voltage_V"] == res["rows"] == 501


def test_replay_of_a_hardware_run_has_no_sim_entities(tmp_path):
    from frames import synthetic_frame

    from rigctl.data.run_folder import create_run

    with create_run(tmp_path, "hw", {"loop": {"rate_hz": 100.0}}) as run:
        for k in range(300):
            run.publish(synthetic_frame(k, sim=False, rate_hz=100.0))
    out = tmp_path / "hw.rrd"
    replay_to_viewer(run.path, [f"rrd:{out}"])
    rows = rrd_rows(out)
    assert rows["/gap/estimate_um"] == 300
    assert not any(p.lstrip("/") in SIM_PATHS for p in rows)
    assert "/film/pressure_kPa" not in rows


def test_replay_argument_errors(recorded, tmp_path):
    with pytest.raises(ReplayError, match="--from 0.5 s must be before --to 0.2 s"):
        replay_to_viewer(recorded, [f"rrd:{tmp_path / 'x.rrd'}"], t_from=0.5, t_to=0.2)
    with pytest.raises(ReplayError, match="speed"):
        replay_to_viewer(recorded, [f"rrd:{tmp_path / 'x.rrd'}"], speed=0)


# ------------------------------------------------------------------ through the controller
def test_controller_replay_reproduces_the_recorded_commands(recorded, tmp_path):
    out = replay_through_controller(recorded, [], out_root=tmp_path)
    rec = open_run(recorded).table
    rep = open_run(out).table
    assert rep.num_rows == rec.num_rows == 1001  # the replay ends on the recorded safe-state frame
    # Not just the commands: every deterministic field of every frame is the same.
    for name in FIELD_NAMES:
        if name == "compute_s":  # wall time of the tick: differs run to run by nature
            continue
        a, b = rec.column(name).to_numpy(), rep.column(name).to_numpy()
        assert np.array_equal(a, b, equal_nan=True), name
    s = open_run(out).summary
    assert s["replay_commands_identical"] is True
    assert s["replay_max_abs_difference_V"] == 0.0
    assert s["replay_operator_commands"] == 4  # set point, manual, active, mark
    cmp = read_compare(out)
    assert cmp.num_rows == 1001
    assert np.array_equal(cmp.column("recorded_valve_voltage_V").to_numpy(),
                          rec.column("valve_voltage_V").to_numpy())
    # The operator commands really happened again (manual at 6 V in the middle third).
    v = rep.column("valve_voltage_V").to_numpy()
    assert np.all(v[520:660] == 6.0)
    kinds = [e["kind"] for e in open_run(out).events]
    assert kinds.count("mode") == 2 and "mark" in kinds


def test_controller_replay_what_if_changes_the_commands(recorded, tmp_path):
    from rigctl.config.rig import ControlSection

    kp = next(k for k in ControlSection.model_fields if k.startswith("kp"))
    base = float(open_run(recorded).config["control"][kp])
    out = replay_through_controller(recorded, [f"control.{kp}={base * 3 + 1}"], out_root=tmp_path)
    s = open_run(out).summary
    assert s["replay_commands_identical"] is False
    assert s["replay_max_abs_difference_V"] > 0
    assert open_run(out).config["control"][kp] == base * 3 + 1
    cmp = read_compare(out)
    d = cmp.column("difference_V").to_numpy()
    assert np.allclose(d, cmp.column("replayed_valve_voltage_V").to_numpy()
                       - cmp.column("recorded_valve_voltage_V").to_numpy())


def test_a_real_clock_run_replays_on_its_own_tick_times(tmp_path):
    # Stalls of 7 ms every 100 ticks at 1 kHz: deadlines missed, ticks late. Replayed on
    # the recorded tick times the law sees the periods it saw: the commands agree within
    # the stated tolerance (with the nominal period they did not, at the first late tick).
    run = record_run(tmp_path / "runs", seconds=0.6, clock="real", stall_s=0.007)
    rec = open_run(run)
    assert rec.table.column("missed_ticks").to_numpy()[-1] > 0
    out = replay_through_controller(run, [], out_root=tmp_path)
    s = open_run(out).summary
    assert s["replay_within_tolerance"] is True and s["replay_tolerance_V"] == REAL_CLOCK_TOLERANCE_V
    assert s["replay_max_abs_difference_V"] <= REAL_CLOCK_TOLERANCE_V
    assert any("a real-clock recording" in r for r in s["replay_reasons"])
    rep = open_run(out).table
    assert np.array_equal(rep.column("pump_on").to_numpy(), rec.table.column("pump_on").to_numpy())
    assert s["replay_operator_commands"] == 4  # each at the tick that drained it, whatever the missed deadlines


def test_tick_starts_are_the_real_clocks_grid():
    # Tick 3 after 2 missed deadlines at 2 kHz: its deadline is slot 5, 2.5 ms; 40 us late.
    start, deadline = tick_starts(np.array([0, 1, 2, 3]), np.array([0, 0, 2, 2]),
                                  np.array([0.0, 1e-5, 3e-5, 4e-5]), 5e-4)
    assert list(deadline) == [0.0, 5e-4, 2e-3, 2.5e-3]
    assert start == pytest.approx([0.0, 5.1e-4, 2.03e-3, 2.54e-3], abs=1e-15)


def test_a_control_replay_with_a_damaged_event_log_says_its_commands_are_missing(recorded, tmp_path, capsys):
    from rigctl.cli import main

    copy = tmp_path / "damaged"
    shutil.copytree(recorded, copy)
    ev = copy / "events.jsonl"
    lines = ev.read_bytes().split(b"\n")
    i = next(k for k, ln in enumerate(lines) if b'"kind": "set_point"' in ln)
    lines[i] = lines[i][:10] + b"\xff" + lines[i][11:]
    ev.write_bytes(b"\n".join(lines))
    assert main(["replay", str(copy), "--control", "--out", str(tmp_path / "out")]) == 5
    io = capsys.readouterr()
    assert f"DAMAGED: events.jsonl line {i + 1}: not UTF-8" in io.err
    assert "operator commands it held are missing from the replay" in io.out
    assert "commands: differ" in io.out and "3 recorded operator commands" in io.out


def test_controller_replay_bad_override_names_the_key(recorded, tmp_path):
    from rigctl.config.loading import ConfigError

    with pytest.raises(ConfigError, match="nosuchsection"):
        replay_through_controller(recorded, ["nosuchsection.x=1"], out_root=tmp_path)


# ------------------------------------------------------------------ export
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_round_trip(recorded, tmp_path, fmt):
    from rigctl.data.export import export_run

    path = export_run(recorded, fmt, tmp_path / f"out.{fmt}").path
    table = open_run(recorded).table
    if fmt == "parquet":
        back = pq.read_table(path)
        assert back.schema.names == list(FIELD_NAMES)
        for name in FIELD_NAMES:
            assert np.array_equal(back.column(name).to_numpy(), table.column(name).to_numpy(), equal_nan=True)
        assert b"description" in back.schema.field("gap_m").metadata
    else:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        assert tuple(rows[0]) == FIELD_NAMES
        assert len(rows) - 1 == table.num_rows
        for j, name in enumerate(FIELD_NAMES):
            col = np.array([float(r[j]) for r in rows[1:]])
            assert np.array_equal(col, table.column(name).to_numpy().astype(float), equal_nan=True), name


def test_export_bad_format(recorded):
    from rigctl.data.export import ExportError, export_run

    with pytest.raises(ExportError, match="format='xlsx'; allowed: csv, parquet"):
        export_run(recorded, "xlsx")


# ------------------------------------------------------------------ CLI
def require_replay_command():
    parser = build_parser()
    if not any(a.dest == "command" and "replay" in (getattr(a, "choices", None) or {}) for a in parser._actions):
        pytest.skip("rigctl replay is not registered in rigctl/cli/__init__.py yet")


def run_cli(argv, capsys):
    from rigctl.cli import main

    require_replay_command()
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_replay_to_rrd_and_export(recorded, tmp_path, capsys):
    code, out, err = run_cli(["replay", str(recorded), "--rrd", str(tmp_path / "c.rrd"), "--no-film"], capsys)
    assert code == 0, err
    assert "sent 1001 frames" in out
    assert rrd_rows(tmp_path / "c.rrd")["/gap/estimate_um"] == 1001
    code, out, err = run_cli(["export", str(recorded), "--format", "parquet", "--out", str(tmp_path / "e.parquet")],
                             capsys)
    assert code == 0 and (tmp_path / "e.parquet").is_file()


def test_cli_replay_control(recorded, tmp_path, capsys):
    code, out, err = run_cli(["replay", str(recorded), "--control", "--out", str(tmp_path)], capsys)
    assert code == 0, err
    assert "identical" in out


@pytest.mark.parametrize("argv_tail, message", [
    (["--rrd", "x.rrd", "--from", "3", "--to", "1"], "--from 3.0 s must be before --to 1.0 s"),
    (["--rrd", "x.rrd", "--speed", "-2"], "--speed -2.0: allowed 0.001 .. 10000 times real time"),
    (["--rrd", "x.rrd", "--speed", "nan"], "--speed nan: allowed 0.001 .. 10000 times real time"),
    (["--rrd", "x.rrd", "--speed", "1e-300"], "--speed 1e-300: allowed 0.001 .. 10000 times real time"),
    ([], "where to? give --viewer"),
    (["--control", "--speed", "2"], "--control replays the whole run"),
    (["--rrd", "x.rrd", "--set", "control.x=1"], "--set and --out apply with --control only"),
])
def test_cli_replay_errors(recorded, capsys, argv_tail, message):
    code, out, err = run_cli(["replay", str(recorded)] + argv_tail, capsys)
    assert code == 2
    assert message in err


def test_cli_not_a_run(tmp_path, capsys):
    (tmp_path / "config.toml").write_text("")
    code, out, err = run_cli(["replay", str(tmp_path), "--rrd", "x.rrd"], capsys)
    assert code == 2
    assert str(tmp_path) in err and "missing recording.arrow" in err
    code, out, err = run_cli(["export", str(tmp_path / "nope")], capsys)
    assert code == 2 and "does not exist" in err and "nope" in err


def test_cli_bad_viewer_kind(recorded, capsys):
    require_replay_command()
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["replay", str(recorded), "--viewer", "window"])
    assert "allowed: spawn, connect [URL], serve [[HOST:]PORT]" in capsys.readouterr().err


def test_a_served_replay_serves_until_stopped(recorded, tmp_path):
    # Sent, then still serving: a viewer on another screen connects at its own pace; Ctrl-C
    # (SIGINT) ends it cleanly.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "rigctl.cli", "replay", str(recorded), "--viewer", "serve",
                             f"127.0.0.1:{port}", "--no-film"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = ""
        while "replay: sent;" not in line:
            line = proc.stderr.readline()
            assert line or proc.poll() is None, proc.communicate()
        assert f"serving on rerun+http://127.0.0.1:{port}/proxy" in line and "until Ctrl-C" in line
        assert proc.poll() is None and wait_listening("127.0.0.1", port)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped serving" in err and "sent 1001 frames" in out
