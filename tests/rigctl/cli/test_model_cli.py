"""`rigctl model ...` from the command line: JSON keys, overrides, plots, clear errors."""
import json
import subprocess
import sys

import pytest

from model import ModelConfig
from rigctl.cli import main
from rigctl.config.loading import ConfigError, apply_overrides, load_model_config, parse_value

KEYS = (
    "load_N total_force_N flow_in_m3_s flow_out_m3_s friction_torque_Nm power_loss_W "
    "stiffness_N_per_m damping_Ns_per_m max_pressure_Pa max_temperature_C iterations converged solve_time_s"
).split()


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_solve_json_has_every_key_and_override_changes_the_film(capsys):
    coarse = ["--set", "solver.n_r=21", "--set", "solver.n_theta=32"]
    base = run_json(capsys, "model", "solve", "--json", *coarse)
    for k in KEYS:
        assert k in base
    assert base["converged"] is True
    assert base["total_force_N"] == pytest.approx(base["load_N"] + base["chamber_force_N"])
    thin = run_json(capsys, "model", "solve", "--json", *coarse, "--set", "operating.film_thickness_m=40e-6")
    assert thin["film_thickness_m"] == 40e-6
    assert thin["load_N"] > 3 * base["load_N"]  # a thinner film carries far more
    assert thin["stiffness_N_per_m"] > base["stiffness_N_per_m"] > 0


def test_plot_writes_pressure_and_temperature_maps(tmp_path, capsys):
    assert main(["model", "solve", "--set", "solver.n_r=21", "--set", "solver.n_theta=32", "--plot", str(tmp_path)]) == 0
    for name in ("pressure.png", "temperature.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_equilibrium_and_its_clear_failure(capsys):
    coarse = ["--set", "solver.n_r=21", "--set", "solver.n_theta=32"]
    eq = run_json(capsys, "model", "equilibrium", "--load-N", "54", "--json", *coarse)
    assert eq["total_force_N"] == pytest.approx(54.0, rel=1e-4)
    assert main(["model", "equilibrium", "--load-N", "54", *coarse, "--set", "operating.supply_pressure_Pa=2e4"]) == 3
    assert "hydrostatic force alone" in capsys.readouterr().err


def test_map_prints_a_table_over_thickness_and_supply_pressure(capsys):
    rows = run_json(capsys, "model", "map", "--json", "--h-um", "30", "60", "--ps-kPa", "0", "5",
                    "--set", "solver.n_r=21", "--set", "solver.n_theta=32", "--set", "solver.thermal=false")
    assert len(rows) == 4
    f = {(r["h_um"], r["ps_kPa"]): r["total_force_N"] for r in rows}
    assert f[(30, 0)] > f[(60, 0)] and f[(60, 5)] > f[(60, 0)]


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("bearing.r_in_m=0.07", "bearing.r_in_m = 0.07 must be less than bearing.r_out_m = 0.06"),
        ("operating.film_thickness_m=-1e-5", "operating.film_thickness_m = -1e-05: must be greater than 0"),
        ("solver.n_r=5", "solver.n_r = 5: must be greater than or equal to 11"),
        ("bearing.taper_fraction=0.05", "solver.n_theta = 64 is too coarse for bearing.taper_fraction = 0.05"),
        ("bearing.colour=1", "unknown key bearing.colour"),
        ("solver.cavitation=\"elrod\"", "solver.cavitation = 'elrod'"),
        ("nosuch.key=1", "unknown section 'nosuch'"),
        ("film_thickness_m=1", "the key must be dotted"),
    ],
)
def test_bad_configuration_names_key_value_and_allowed(override, fragment, capsys):
    assert main(["model", "solve", "--set", override]) == 2
    err = capsys.readouterr().err
    assert fragment in err


def test_config_helpers():
    assert parse_value("1e-5") == 1e-5 and parse_value("true") is True and parse_value("abc") == "abc"
    assert parse_value("[1, 2]") == [1, 2]
    d = apply_overrides({"a": {"b": 1}}, ["a.c=2"], ["a"])
    assert d == {"a": {"b": 1, "c": 2}}
    with pytest.raises(ConfigError, match="does not exist"):
        load_model_config("/nonexistent.toml")


def test_console_script_help_teaches():
    out = subprocess.run([sys.executable, "-m", "rigctl.cli", "model", "solve", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "--set" in out.stdout and "operating.film_thickness_m" in out.stdout and "config/paper.toml" in out.stdout


def test_the_packaged_paper_case_is_the_models_defaults():
    # One source for "the paper's case": ModelConfig() and rigctl model solve agree.
    assert load_model_config() == ModelConfig()
