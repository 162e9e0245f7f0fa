"""Every bad input is one line naming the key or option, the value and what is allowed:
a non-zero status, no traceback, and no run folder left behind."""
from __future__ import annotations

import json
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from drivers.backends.sim import SimConfig
from rigctl.cli import main
from rigctl.data.outcome import BAD_INPUT_STATUS, EXIT_STATUS
from rigctl.config.rig import RigConfig
from rigctl.studies.sweep import QUICK_SETS

from scratch_fs import tmpfs

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
#: The simulated rig's own film model is set through [bearing], [fluid], ... (tested there).
NOT_SET_DIRECTLY = ("sim.model.",)


def float_keys(model: type[BaseModel], prefix: str = "") -> list[tuple[str, typing.Any]]:
    """Every float key of a configuration model, dotted, with its default (arrays as ``key[]``)."""
    out = []
    for name, f in model.model_fields.items():
        key = f"{prefix}{name}"
        args = typing.get_args(f.annotation)
        candidates = [f.annotation, *args]
        sub = [c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)]
        if sub:
            out += float_keys(sub[0], key + ".")
        elif typing.get_origin(f.annotation) in (tuple, list) and float in args:
            out.append((key + "[]", f.default))
        elif float in candidates:
            out.append((key, f.default))
    return out


KEYS = [(k, d) for k, d in float_keys(RigConfig) + float_keys(SimConfig, "sim.")
        if not k.startswith(NOT_SET_DIRECTLY)]


def _override(key: str, default: typing.Any, text: str) -> str:
    """A ``--set`` line giving ``key`` the value ``text`` (an array: in its first place; a
    fault's key: in a fault that is otherwise valid)."""
    if key.endswith("[]"):
        rest = list(default)[1:] if isinstance(default, (tuple, list)) else []
        return f"{key[:-2]}=[{', '.join([text] + [repr(float(x)) for x in rest])}]"
    if key.startswith("sim.faults."):
        field = key.rsplit(".", 1)[1]
        return f'sim.faults=[{{kind = "probe_drift", channel = "gap_2", {field} = {text}}}]'
    return f"{key}={text}"


def _main(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as e:         # an argument error: argparse exits with its status
        return int(e.code)


def _run(tmp_path: Path, capsys, *args: str) -> tuple[int, str]:
    # The short duration as a key, before the tested override: a test of loop.duration_s wins.
    rc = _main(["run", "--clock", "virtual", "--out", str(tmp_path / "runs"), "--quiet",
                "--set", "loop.duration_s=0.01", *FAST, *args])
    io = capsys.readouterr()
    return rc, io.err


def _one_line_error(rc: int, err: str, *names: str) -> None:
    assert rc == BAD_INPUT_STATUS, err
    assert "Traceback" not in err and err.startswith("error: ") and err.count("\n") == 1, err
    for name in names:
        assert name in err, (name, err)


def _names_the_key(err: str, key: str) -> bool:
    """The message names the key, or, for a channel's calibration that puts a safety limit
    out of the sensor's reach, the channel and the limit (``channels.gap_N``: any probe)."""
    leaf = key.removesuffix("[]").removeprefix("sim.faults.").split(".")[-1]
    if leaf in err:
        return True
    parts = key.split(".")
    if parts[0] == "channels":
        channel = "gap_N" if parts[1].startswith("gap_") else parts[1]
        return f"channels.{channel}" in err and "safety." in err
    return False


def test_every_float_key_is_enumerated() -> None:
    keys = {k for k, _ in KEYS}
    assert len(keys) > 100 and {"control.kp_V_per_mm", "fluid.viscosity_Pa_s", "sim.valve_gain_Pa_per_V",
                                "estimator.probe_angles_deg[]", "sim.faults.rate_per_s"} <= keys


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_every_float_key_refuses_a_non_finite_value(tmp_path, capsys, value) -> None:
    for key, default in KEYS:
        rc, err = _run(tmp_path, capsys, "--set", _override(key, default, value))
        _one_line_error(rc, err, value)
        assert _names_the_key(err, key), (key, err)
        assert not (tmp_path / "runs").exists(), key


def test_every_float_key_given_a_negative_value_runs_or_says_why(tmp_path, capsys) -> None:
    accepted, refused = [], []
    for key, default in KEYS:
        magnitude = abs(default[0] if isinstance(default, (tuple, list)) else default or 1.0) or 1.0
        rc, err = _run(tmp_path, capsys, "--set", _override(key, default, repr(-magnitude)))
        assert "Traceback" not in err, (key, err)
        if rc == BAD_INPUT_STATUS:
            _one_line_error(rc, err)
            assert _names_the_key(err, key), (key, err)
            refused.append(key)
        else:
            # A negative value that is allowed (an offset, an angle, a valve range below 0 V)
            # makes a session that runs: completed, or tripped by what the value does.
            assert rc in (EXIT_STATUS["completed"], EXIT_STATUS["tripped"]), (key, rc, err)
            accepted.append(key)
    runs = tmp_path / "runs"
    assert not runs.exists() or len(list(runs.iterdir())) == len(accepted)   # no run folder for a refusal
    assert "fluid.viscosity_Pa_s" in refused and "sim.valve_gain_Pa_per_V" in refused


@pytest.mark.parametrize("argv, names", [
    (["--viewer-hz", "0"], ["--viewer-hz", "0"]),
    (["--viewer-hz", "nan"], ["--viewer-hz", "nan"]),
    (["--duration", "0"], ["--duration", "0"]),
    (["--duration", "inf"], ["--duration", "inf"]),
    (["--duration", "-1"], ["--duration", "-1"]),
    (["--seed", "x"], ["--seed", "'x'"]),
    (["--clock", "wall"], ["--clock", "'wall'"]),
    (["--set", "control.kp_V_per_mm"], ["--set", "KEY=VALUE"]),
    (["--set", "nosuch.key=1"], ["nosuch"]),
])
def test_run_options_at_their_edges(tmp_path, capsys, argv, names) -> None:
    rc, err = _run(tmp_path, capsys, *argv)
    _one_line_error(rc, err, *names)
    assert not (tmp_path / "runs").exists()


def test_a_config_file_that_is_not_utf8_or_not_a_file(tmp_path, capsys) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('[control]\nmode = "activ\xe9"\n'.encode("latin-1"))
    rc, err = _run(tmp_path, capsys, "--config", str(bad))
    _one_line_error(rc, err, str(bad), "not UTF-8")
    rc, err = _run(tmp_path, capsys, "--config", str(tmp_path))
    _one_line_error(rc, err, str(tmp_path), "not a file")
    assert not (tmp_path / "runs").exists()


def test_out_on_a_read_only_place(tmp_path, capsys) -> None:
    with tmpfs(tmp_path / "ro", read_only=True) as ro:
        for out in (ro, ro / "sub"):
            rc = _main(["run", "--clock", "virtual", "--duration", "0.01", "--out", str(out), "--quiet", *FAST])
            _one_line_error(rc, capsys.readouterr().err, str(ro), "Read-only file system")


@pytest.mark.parametrize("argv, names", [
    (["--speed", "1e-300", "--rrd", "x.rrd"], ["--speed", "1e-300"]),
    (["--speed", "0", "--rrd", "x.rrd"], ["--speed"]),
    (["--from", "nan", "--rrd", "x.rrd"], ["--from", "nan"]),
])
def test_replay_options_at_their_edges(tmp_path, capsys, argv, names) -> None:
    from rigctl.data.run_folder import create_run

    with create_run(tmp_path / "runs", name="r") as run:
        pass
    rc = _main(["replay", str(run.path), *argv])
    _one_line_error(rc, capsys.readouterr().err, *names)


@pytest.mark.parametrize("argv, names", [
    (["--set", "fluid.viscosity_Pa_s=1e300"], ["fluid.viscosity_Pa_s", "1e+300", "less than or equal to 10"]),
    (["--set", 'recording.name="..."'], ["recording.name", "'...'", "allowed: letters, digits"]),
    (["--operator", "A.\nB."], ["session.operator", "one line of text"]),
    (["--out", "runs\nelsewhere"], ["recording.root", "without newlines"]),
])
def test_the_values_that_used_to_break_a_run(tmp_path, capsys, argv, names) -> None:
    rc, err = _run(tmp_path, capsys, *argv)
    _one_line_error(rc, err, *names)
    assert not (tmp_path / "runs").exists()


def test_a_fluid_too_thick_for_the_film_is_bad_input(tmp_path, capsys) -> None:
    # Within the schema's range, but the THD iteration heats the film without bound at
    # 500 rad/s: the film model says so, instead of dividing by a vanished viscosity.
    rc, err = _run(tmp_path, capsys, "--set", "fluid.viscosity_Pa_s=10")
    err = err.rsplit("\r", 1)[-1]  # after the film table's progress bar
    assert rc == BAD_INPUT_STATUS and "Traceback" not in err and "ZeroDivision" not in err, err
    assert "fluid.viscosity_Pa_s = 10: the film heats without bound" in err


def test_a_section_that_is_a_value_in_the_file_is_blamed_on_the_file(tmp_path, capsys) -> None:
    cfg = tmp_path / "loop5.toml"
    cfg.write_text("loop = 5\n")
    rc, err = _run(tmp_path, capsys, "--config", str(cfg))
    _one_line_error(rc, err, str(cfg), "loop = 5", "[loop] is a section")
    assert "--set" not in err


def test_notes_keep_their_lines_and_quotes_exactly(tmp_path, capsys) -> None:
    rc, err = _run(tmp_path, capsys, "--notes", 'bearing "B2"\nwarm', "--operator", 'A. "Al" B.')
    assert rc == 0, err
    (run,) = (tmp_path / "runs").iterdir()
    meta = json.loads((run / "session.json").read_text())
    assert meta["notes"] == 'bearing "B2"\nwarm' and meta["operator"] == 'A. "Al" B.'
