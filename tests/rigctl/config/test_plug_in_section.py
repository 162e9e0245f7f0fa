"""A plug-in backend is configured like a built-in one: its section, named by ``rig.backend``,
is accepted and validated by the backend's own schema."""
from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, Field

from drivers.base import as_config
from drivers.channels import ChannelMap
from drivers.registry import register_backend, unregister_backend
from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.session.run import build_rig

from plant import PlantRig

NAME = "mydaq"


class MyDaqConfig(BaseModel):
    """The plug-in's own section."""

    model_config = ConfigDict(extra="forbid")

    device: str = "Dev1"
    gain: float = Field(1.0, gt=0, description="an input gain of the plug-in's own")
    seed: int = 3


class MyDaqRig(PlantRig):
    """A third-party rig: the test plant, configured by a schema of its own."""

    name = NAME
    Config = MyDaqConfig

    def __init__(self, config=None, **kwargs):
        self.config = as_config(MyDaqConfig, config)
        super().__init__({"seed": self.config.seed})


@pytest.fixture()
def mydaq():
    register_backend(NAME, MyDaqRig, replace=True)
    yield
    unregister_backend(NAME)


def _file(tmp_path: Path, section: str) -> Path:
    f = tmp_path / "rig.toml"
    f.write_text(f'[rig]\nbackend = "{NAME}"\n\n[control]\nset_point_m = 60e-6\nlaw = "pid"\n\n'
                 f'[loop]\nclock = "virtual"\nduration_s = 0.2\n\n[recording]\nroot = "{tmp_path / "runs"}"\n\n'
                 f"[{NAME}]\n{section}\n")
    return f


def test_the_plug_in_section_reaches_the_rig_through_its_schema(tmp_path, mydaq):
    cfg, raw = load_rig_config(_file(tmp_path, 'device = "Dev7"\ngain = 2.5'))
    assert raw[NAME] == {"device": "Dev7", "gain": 2.5}  # the run folder records it
    rig = build_rig(cfg, ChannelMap(cfg.channels))
    assert rig.config == MyDaqConfig(device="Dev7", gain=2.5)


@pytest.mark.parametrize("section, message", [
    ('devise = "Dev7"', r"unknown key mydaq\.devise \(value 'Dev7'\); allowed keys: device, gain, seed"),
    ("gain = -1.0", r"mydaq\.gain = -1\.0: must be greater than 0"),
])
def test_a_bad_plug_in_section_is_refused_by_its_own_schema(tmp_path, mydaq, section, message):
    cfg, _ = load_rig_config(_file(tmp_path, section))
    with pytest.raises(ConfigError, match=message):
        build_rig(cfg, ChannelMap(cfg.channels))


def _load(tmp_path: Path, text: str):
    f = tmp_path / "other.toml"
    f.write_text(text)
    return load_rig_config(f)


def test_only_the_selected_backend_may_add_a_section(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown key yourdaq \(value \{'device': 'Dev7'\}\); allowed keys: rig, "):
        _load(tmp_path, f'[rig]\nbackend = "{NAME}"\n\n[yourdaq]\ndevice = "Dev7"\n')
    with pytest.raises(ConfigError, match=r"--set 'yourdaq\.device=1': unknown section 'yourdaq'"):
        load_rig_config(None, ["yourdaq.device=1"])
    with pytest.raises(ConfigError, match=r"mydaq = 3: \[mydaq\] is a section"):
        _load(tmp_path, f'{NAME} = 3\n\n[rig]\nbackend = "{NAME}"\n')


def test_a_session_runs_on_the_plug_in_with_its_section(tmp_path, mydaq):
    assert main(["run", "--config", str(_file(tmp_path, 'device = "Dev7"')), "--quiet"]) == 0
    run = open_run(next((tmp_path / "runs").iterdir()))
    assert run.config[NAME] == {"device": "Dev7", "gain": 1.0, "seed": 3}  # as the schema read it
    assert run.summary["backend"] == NAME
