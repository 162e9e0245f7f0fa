"""Backends by name: built-ins, run-time registration, entry points, and the two errors."""
from __future__ import annotations

import sys
import textwrap

import pytest

from drivers import registry
from drivers.base import Command, RawSample, Rig
from drivers.errors import BackendUnavailableError, DriverError, UnknownBackendError
from drivers.registry import available_backends, create_rig, load_backend, register_backend
from drivers.backends.serial import SerialRig


@pytest.fixture(autouse=True)
def clean_registry(monkeypatch):
    monkeypatch.setattr(registry, "_registered", {})
    monkeypatch.setattr(registry, "_registered_hints", {})
    monkeypatch.setattr(registry, "_loaded", {})


class NullRig(Rig):
    name = "null"

    def __init__(self, config=None):
        self.config = config

    def open(self, clock):
        pass

    def read(self):
        return RawSample(0.0, None)

    def write(self, command: Command):
        pass

    def safe_state(self):
        pass

    def close(self):
        pass


def test_builtins_are_listed_without_importing_them():
    names = available_backends()
    assert {"sim", "nidaqmx", "serial", "can", "replay"} <= set(names)
    assert names == sorted(names)


def test_unknown_backend_names_it_and_lists_known():
    with pytest.raises(UnknownBackendError) as info:
        create_rig("modbus")
    msg = str(info.value)
    assert "'modbus'" in msg
    for known in ("can", "nidaqmx", "replay", "serial", "sim"):
        assert known in msg
    assert isinstance(info.value, DriverError) and not isinstance(info.value, BackendUnavailableError)


def test_create_builtin_with_config():
    rig = create_rig("serial", {"port": "loop://", "timeout_s": 0.2})
    assert isinstance(rig, SerialRig)
    assert rig.config.port == "loop://" and rig.config.timeout_s == 0.2


def test_missing_hardware_library_is_backend_unavailable(monkeypatch):
    # Make 'import serial' fail as if pyserial were not installed.
    monkeypatch.delitem(sys.modules, "drivers.backends.serial", raising=False)
    monkeypatch.setitem(sys.modules, "serial", None)
    with pytest.raises(BackendUnavailableError) as info:
        create_rig("serial", {"port": "loop://"})
    msg = str(info.value)
    assert "'serial'" in msg and "pip install 'rigctl[hardware]'" in msg
    assert info.value.backend == "serial" and info.value.missing_module == "serial"
    assert isinstance(info.value, DriverError) and not isinstance(info.value, UnknownBackendError)


def test_missing_library_of_registered_backend_names_module(tmp_path, monkeypatch):
    (tmp_path / "needs_lib_rig.py").write_text("import not_a_real_daq_library_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    register_backend("mydaq", "needs_lib_rig:Rig", install_hint="pip install mydaq")
    with pytest.raises(BackendUnavailableError, match=r"'mydaq'.*'not_a_real_daq_library_xyz'.*pip install mydaq"):
        load_backend("mydaq")


def test_missing_backend_module_itself(monkeypatch):
    register_backend("ghost", "drivers.no_such_backend_module:GhostRig")
    with pytest.raises(BackendUnavailableError, match=r"'ghost'.*'drivers.no_such_backend_module'.*own module is missing"):
        load_backend("ghost")


def test_bad_attribute_in_path():
    register_backend("typo", "drivers.backends.serial:SerialRigg")
    with pytest.raises(BackendUnavailableError, match="has no attribute 'SerialRigg'"):
        load_backend("typo")


def test_register_class_and_path(monkeypatch):
    register_backend("null", NullRig)
    rig = create_rig("null", {"x": 1})
    assert isinstance(rig, NullRig) and rig.config == {"x": 1}
    seen = {}
    register_backend("kw", lambda cfg, **kw: seen.update(kw) or NullRig(cfg))
    create_rig("kw", None, channel_map="cm")
    assert seen == {"channel_map": "cm"}
    assert "null" in available_backends()
    with pytest.raises(DriverError, match="already registered"):
        register_backend("null", NullRig)
    with pytest.raises(DriverError, match="already registered"):
        register_backend("sim", NullRig)
    register_backend("sim", NullRig, replace=True)  # explicit override of a built-in
    assert isinstance(create_rig("sim"), NullRig)
    with pytest.raises(ValueError, match="package.module:attribute"):
        register_backend("bad", "drivers.backends.serial.SerialRig")


def test_factory_must_return_a_rig():
    register_backend("notarig", lambda cfg: object())
    with pytest.raises(DriverError, match="'notarig' returned object, which is not a drivers.base.Rig"):
        create_rig("notarig")


def _install_dist(root, name, entry_points: str, modules: dict[str, str]) -> None:
    """A minimal installed distribution (dist-info with entry_points.txt) under ``root``."""
    info = root / f"{name}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for mod, src in modules.items():
        (root / f"{mod}.py").write_text(textwrap.dedent(src))


RIG_SRC = """
    from drivers.base import Rig, RawSample
    class ThirdPartyRig(Rig):
        name = "thirdparty"
        def __init__(self, config=None):
            self.config = config
        def open(self, clock): pass
        def read(self): return RawSample(0.0, None)
        def write(self, command): pass
        def safe_state(self): pass
        def close(self): pass
"""


def test_third_party_backend_via_entry_point(tmp_path, monkeypatch):
    _install_dist(
        tmp_path, "rigctl_thirdparty",
        """
        [rigctl.backends]
        thirdparty = thirdparty_rig:ThirdPartyRig
        broken = thirdparty_broken:Rig
        """,
        {"thirdparty_rig": RIG_SRC, "thirdparty_broken": "import missing_vendor_sdk_xyz\n"},
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert {"thirdparty", "broken"} <= set(available_backends())
    rig = create_rig("thirdparty", {"a": 2})
    assert type(rig).__name__ == "ThirdPartyRig" and rig.config == {"a": 2}
    with pytest.raises(BackendUnavailableError, match=r"'broken'.*'missing_vendor_sdk_xyz'"):
        create_rig("broken")


def test_entry_point_cannot_shadow_builtin(tmp_path, monkeypatch):
    _install_dist(
        tmp_path, "rigctl_evil",
        """
        [rigctl.backends]
        serial = evil_rig:ThirdPartyRig
        can = drivers.backends.can:CanRig
        """,
        {"evil_rig": RIG_SRC},
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.warns(RuntimeWarning, match="shadow the built-in backend 'drivers.backends.serial:SerialRig'"):
        names = available_backends()
    assert "serial" in names
    assert load_backend("serial") is SerialRig  # built-ins win over entry points
