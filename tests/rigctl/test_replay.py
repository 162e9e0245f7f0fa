"""Replay of recorded runs: to an .rrd (read back with rerun's reader), through the
controller (the regression: identical commands), export, and the CLI's errors."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from drivers.base import Command, RawSample, Rig, Truth
from drivers.registry import register_backend, unregister_backend
from rigctl.cli import build_parser
from rigctl.frame import FIELD_NAMES
from rigctl.liveview import EVENTS_PATH, SCALAR_PATHS, SIM_PATHS
from rigctl.replay import ReplayError, read_compare, replay_through_controller, replay_to_viewer
from rigctl.runs import open_run

rr_chunk = pytest.importorskip("rerun.chunk")

from rrd_read import rrd_rows  # noqa: E402

UM = 1e-6
PLANT = "replaytest_plant"


class PlantRig(Rig):
    """First-order gap plant behind the default channel map (gap 50 um/V, supply 10 kPa/V).

    Gap relaxes to 20 um + 8 um/V * valve voltage with a 4 ms time constant; a seeded
    noise on every sensor, a small tilt and a once-per-rev runout make the estimator and
    safety do real work. Truth fields are filled like a simulated rig's.
    """

    name = PLANT

    def __init__(self, config=None, **kwargs):
        cfg = dict(config or {})
        self.rng = np.random.default_rng(int(cfg.get("seed", 3)))
        self.h = 40 * UM
        self.v = 0.0
        self.t = 0.0

    def open(self, clock):
        self.clock = clock

    def read(self) -> RawSample:
        self.t = self.clock.now()
        runout = 0.5 * UM * math.sin(2 * math.pi * 25.0 * self.t)
        tilt = (0.3 * UM, -0.2 * UM, -0.3 * UM, 0.2 * UM)
        gaps = [self.h + runout * (i == 0) + tilt[i] + self.rng.normal(0, 0.05 * UM) for i in range(4)]
        p = 1e4 * self.v + self.rng.normal(0, 20.0)
        volts = np.array([g / 50e-6 for g in gaps] + [p / 1e4, 4.0 + self.rng.normal(0, 1e-3)])
        return RawSample(self.t, volts)

    def _advance(self, v):
        self.v = v
        dt = self.clock.period_s
        h_eq = 20 * UM + 8 * UM * v
        self.h += (h_eq - self.h) * (1 - math.exp(-dt / 4e-3))

    def write(self, command: Command) -> None:
        self._advance(command.valve_voltage_V)

    def safe_state(self) -> None:
        self._advance(0.0)

    def close(self) -> None:
        pass

    def truth(self):
        return Truth(gap_m=self.h, gap_rate_m_s=0.0, external_force_N=-50.0, film_force_N=50.0,
                     supply_pressure_Pa=1e4 * self.v, power_loss_W=2.5 + self.v, contact=False)


@pytest.fixture(scope="module", autouse=True)
def plant_backend():
    register_backend(PLANT, PlantRig, replace=True)
    yield
    unregister_backend(PLANT)


def config_dict(root: Path, seconds: float = 1.0, rate_hz: float = 1000.0) -> dict:
    return {"rig": {"backend": PLANT},
            "loop": {"clock": "virtual", "rate_hz": rate_hz, "duration_s": seconds},
            "control": {"set_point_m": 60e-6},
            "recording": {"root": str(root), "batch_interval_s": 0.05}}


def record_run(root: Path, seconds: float = 1.0, rate_hz: float = 1000.0, operator: bool = True,
               live=None) -> Path:
    """A recorded session, as rigctl run makes it, plus operator commands mid-run."""
    from drivers.channels import ChannelMap
    from rigctl.config import validate
    from rigctl.liveview import fan_out
    from rigctl.rig_config import RigConfig
    from rigctl.runs import create_run
    from rigctl.session import build_loop, build_rig

    cfg = validate(RigConfig, config_dict(root, seconds, rate_hz))
    raw = cfg.model_dump(mode="json", exclude_none=True)
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm)
    run = create_run(cfg.recording.root, "rec", raw, fsync_interval_s=None)
    with run:
        box = {}
        n = int(seconds * rate_hz)

        def publish(frame):
            run.publish(frame)
            if operator and frame[1] == n // 3:
                box["loop"].set_set_point(70e-6)
            if operator and frame[1] == n // 2:
                box["loop"].set_mode("manual", 6.0)
            if operator and frame[1] == (2 * n) // 3:
                box["loop"].set_mode("active")
                box["loop"].mark("back to active")

        pub = fan_out(publish, live.publish if live else None)
        ev = fan_out(lambda t, kind, d: run.event(kind, t, **d), live.event if live else None)
        loop = build_loop(cfg, rig, cm, pub, ev)
        box["loop"] = loop
        summary = loop.run(cfg.loop.duration_s)
        run.summary.update({f"loop_{k}": v for k, v in summary.items()})
    return run.path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return record_run(tmp_path_factory.mktemp("runs"), seconds=1.0)


# ------------------------------------------------------------------ to the viewer
def test_replay_to_rrd_has_every_entity_with_the_recordings_rows(recorded, tmp_path):
    run = open_run(recorded)
    n = run.table.num_rows
    out = tmp_path / "replay.rrd"
    res = replay_to_viewer(recorded, [f"rrd:{out}"], film_images_hz=0.0)
    assert res["rows"] == n == 1000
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
    from test_liveview import synthetic_frame

    from rigctl.runs import create_run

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
    assert rep.num_rows == rec.num_rows == 1000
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
    assert cmp.num_rows == 1000
    assert np.array_equal(cmp.column("recorded_valve_voltage_V").to_numpy(),
                          rec.column("valve_voltage_V").to_numpy())
    # The operator commands really happened again (manual at 6 V in the middle third).
    v = rep.column("valve_voltage_V").to_numpy()
    assert np.all(v[520:660] == 6.0)
    kinds = [e["kind"] for e in open_run(out).events]
    assert kinds.count("mode") == 2 and "mark" in kinds


def test_controller_replay_what_if_changes_the_commands(recorded, tmp_path):
    from rigctl.rig_config import ControlSection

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


def test_controller_replay_bad_override_names_the_key(recorded, tmp_path):
    from rigctl.config import ConfigError

    with pytest.raises(ConfigError, match="nosuchsection"):
        replay_through_controller(recorded, ["nosuchsection.x=1"], out_root=tmp_path)


# ------------------------------------------------------------------ export
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_export_round_trip(recorded, tmp_path, fmt):
    from rigctl.export import export_run

    path = export_run(recorded, fmt, tmp_path / f"out.{fmt}")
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
    from rigctl.export import ExportError, export_run

    with pytest.raises(ExportError, match="format='xlsx'; allowed: csv, parquet"):
        export_run(recorded, "xlsx")


# ------------------------------------------------------------------ CLI
def require_replay_command():
    parser = build_parser()
    if not any(a.dest == "command" and "replay" in (getattr(a, "choices", None) or {}) for a in parser._actions):
        pytest.skip("rigctl replay is not registered in rigctl/cli.py yet")


def run_cli(argv, capsys):
    from rigctl.cli import main

    require_replay_command()
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_replay_to_rrd_and_export(recorded, tmp_path, capsys):
    code, out, err = run_cli(["replay", str(recorded), "--rrd", str(tmp_path / "c.rrd"), "--no-film"], capsys)
    assert code == 0, err
    assert "sent 1000 frames" in out
    assert rrd_rows(tmp_path / "c.rrd")["/gap/estimate_um"] == 1000
    code, out, err = run_cli(["export", str(recorded), "--format", "parquet", "--out", str(tmp_path / "e.parquet")],
                             capsys)
    assert code == 0 and (tmp_path / "e.parquet").is_file()


def test_cli_replay_control(recorded, tmp_path, capsys):
    code, out, err = run_cli(["replay", str(recorded), "--control", "--out", str(tmp_path)], capsys)
    assert code == 0, err
    assert "identical" in out


@pytest.mark.parametrize("argv_tail, message", [
    (["--rrd", "x.rrd", "--from", "3", "--to", "1"], "--from 3.0 s must be before --to 1.0 s"),
    (["--rrd", "x.rrd", "--speed", "-2"], "--speed -2.0: must be a positive number"),
    (["--rrd", "x.rrd", "--speed", "nan"], "--speed nan: must be a positive number"),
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
