"""``rigctl devices`` asks every registered backend that discovers devices, a plug-in's too."""
from __future__ import annotations

import json

import pytest

from drivers.registry import register_backend, unregister_backend
from rigctl.cli import main

from plant import PlantRig


class BenchDaq(PlantRig):
    """A plug-in rig that knows what it could open."""

    name = "benchdaq"
    device_heading = "bench DAQs"

    @classmethod
    def discover_devices(cls):
        return {"boxes": [{"id": "box-7"}], "note": ""}

    @classmethod
    def device_lines(cls, found):
        return [f"box {b['id']}" for b in found["boxes"]]


@pytest.fixture()
def benchdaq():
    register_backend("benchdaq", BenchDaq, replace=True)
    yield
    unregister_backend("benchdaq")


def test_a_plug_in_discovers_its_own_devices(benchdaq, capsys):
    assert main(["devices", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["benchdaq"] == {"boxes": [{"id": "box-7"}], "note": ""}
    assert {"nidaqmx", "serial", "can"} <= set(found) and "sim" not in found and "replay" not in found
    assert main(["devices"]) == 0
    assert "bench DAQs:\n  box box-7" in capsys.readouterr().out
