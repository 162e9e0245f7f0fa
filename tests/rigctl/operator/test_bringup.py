"""Bring-up: rigctl devices, rigctl check (channels, probe agreement, a valve step), calibration files."""
import importlib
import json
import math
from pathlib import Path

import pytest

from drivers.backends.sim import SimConfig
from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.data.metadata import sha256
from rigctl.operator.check import first_order
from rigctl.config.rig import load_rig_config
from rigctl.studies.sweep import QUICK_SETS

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
CONFIG = Path(__file__).resolve().parents[3] / "config"


def test_devices_reports_each_library_or_why_not(capsys):
    assert main(["devices", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert set(found) == {"nidaqmx", "serial", "can"}
    # No NI driver on this machine: said, not raised.
    assert found["nidaqmx"]["devices"] == [] and "NI-DAQmx" in found["nidaqmx"]["note"]
    assert all("interface" in c for c in found["can"]["interfaces"])
    assert not any(c["interface"] in ("virtual", "udp_multicast") for c in found["can"]["interfaces"])


def test_check_of_the_simulated_rig_reads_every_channel_and_fits_the_valve(capsys):
    code = main(["check", "--json", "--seconds", "0.5", "--valve-step", "0.05", "--pump", "on", *FAST,
                 "--set", 'loop.clock="virtual"'])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["ok"]
    assert report["samples"] == 1000 and set(report["channels"]) >= {"gap_1", "supply_pressure"}
    gap = report["channels"]["gap_1"]
    assert gap["in_range_fraction"] == 1.0 and 20e-6 < gap["si_mean"] < 150e-6
    assert 0 < gap["noise_si"] < 2e-6  # 0.1 um probe noise plus the runout's change per tick
    assert all(p["agrees"] for p in report["probes"].values())
    step = report["valve_step"]
    sim = SimConfig.model_validate(load_rig_config(None, list(QUICK_SETS))[0].sim)
    assert step["gain_Pa_per_V"] == pytest.approx(sim.valve_gain_Pa_per_V, rel=0.02)
    assert step["time_constant_s"] == pytest.approx(sim.valve_time_constant_s, abs=1e-3)


def test_a_valve_step_with_the_pump_off_says_there_is_no_response():
    import numpy as np
    t = np.arange(200) * 1e-3
    p = np.where(t >= 0.05, 0.0, 0.0) + 1.0
    out = first_order(t, p, 0.05, 1.0, noise_Pa=5.0)
    assert "no pressure response" in out["note"] and math.isnan(out["time_constant_s"])
    p = np.where(t >= 0.05, 3000.0 * (1 - np.exp(-(t - 0.05) / 0.01)), 0.0)
    out = first_order(t, p, 0.05, 0.3, noise_Pa=5.0)
    assert out["gain_Pa_per_V"] == pytest.approx(10e3, rel=0.01)
    assert out["time_constant_s"] == pytest.approx(0.01, abs=1.1e-3)


def test_bad_check_options_name_the_option(capsys):
    assert main(["check", "--seconds", "-1"]) == 2
    assert "--seconds -1.0: must be" in capsys.readouterr().err
    assert main(["check", "--valve-step", "50", *FAST]) == 2
    assert "--valve-step 50.0: must be within the valve limits 0.0..10.0 V" in capsys.readouterr().err


def test_calibration_files_reach_the_channel_map_and_the_run_folder(tmp_path):
    cal = tmp_path / "calibration"
    cal.mkdir()
    text = (CONFIG / "calibration" / "probe_2.toml").read_text().replace("gain = 50e-6", "gain = 51e-6")
    (cal / "probe_2.toml").write_text(text)
    cfg_file = tmp_path / "rig.toml"
    cfg_file.write_text('[calibration]\nfiles = ["calibration/probe_2.toml"]\n')
    cfg, raw = load_rig_config(cfg_file)
    assert cfg.channels.gap_2.gain == 51e-6 and cfg.channels.gap_1.gain == 50e-6
    assert raw["calibration"]["files"] == [str((cal / "probe_2.toml").resolve())]
    out = tmp_path / "runs"
    assert main(["run", "--config", str(cfg_file), "--clock", "virtual", "--duration", "0.05", "--quiet",
                 "--out", str(out), "--operator", "A. Operator", "--notes", "new probe 2", *FAST]) == 0
    run_dir = next(out.iterdir())
    copy = run_dir / "calibration" / "probe_2.toml"
    assert copy.read_text() == text
    meta = json.loads((run_dir / "session.json").read_text())
    assert meta["operator"] == "A. Operator" and meta["notes"] == "new probe 2"
    assert meta["files"] == [{"name": "calibration/probe_2.toml", "sha256": sha256(text.encode()),
                              "bytes": len(text.encode())}]


@pytest.mark.parametrize("edit,message", [
    (("channel = \"gap_2\"", "channel = \"gap_9\""), "channel = 'gap_9'; allowed: gap_1"),
    (("serial_number = \"EC-1042\"", "serial_number = 7"), "serial_number = 7: must name the sensor"),
    (("date = 2026-12-01", "date = \"yesterday\""), "date = 'yesterday': must be a TOML date"),
    (("gain = 50e-6", "gain = 0.0"), "gain must be finite and non-zero"),
])
def test_a_bad_calibration_file_is_refused_naming_the_key(tmp_path, edit, message):
    text = (CONFIG / "calibration" / "probe_2.toml").read_text().replace(*edit)
    (tmp_path / "p.toml").write_text(text)
    (tmp_path / "rig.toml").write_text('[calibration]\nfiles = ["p.toml"]\n')
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        load_rig_config(tmp_path / "rig.toml")


@pytest.mark.parametrize("name", ["serial.toml", "can.toml", "nidaqmx.toml", "replay.toml"])
def test_the_example_configurations_validate(name):
    cfg, _ = load_rig_config(CONFIG / name, ["replay.path=\"runs/x\""] if name == "replay.toml" else [])
    assert cfg.rig.backend == name.removesuffix(".toml")
    if name != "replay.toml":
        assert len(cfg.calibration.files) == 4 and cfg.session.start == "armed"
        # The backend's own section, by the backend's own schema.
        module = importlib.import_module(f"drivers.backends.{cfg.rig.backend}")
        schema = {"serial": "SerialConfig", "can": "CanConfig", "nidaqmx": "NidaqmxConfig"}[cfg.rig.backend]
        getattr(module, schema).model_validate(cfg.backend_section())
