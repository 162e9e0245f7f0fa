"""The serial backend against the device emulator through a real pseudo-terminal pair."""
from __future__ import annotations

import importlib.util
import pathlib
import time

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.base import Command
from drivers.errors import DeviceError, DeviceTimeoutError, ProtocolError
from drivers.backends.serial import SerialConfig, SerialRig

_EMU_PATH = pathlib.Path(__file__).resolve().parents[3] / "tools" / "serial_emulator.py"
_spec = importlib.util.spec_from_file_location("serial_emulator", _EMU_PATH)
serial_emulator = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(serial_emulator)


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def now(self) -> float:
        self.t += 0.001
        return self.t


@pytest.fixture()
def emu():
    e = serial_emulator.SerialEmulator.start()
    yield e
    e.stop()


@pytest.fixture()
def rig(emu):
    r = SerialRig({"port": emu.port, "timeout_s": 0.05, "safe_valve_voltage_V": 0.5})
    r.open(Clock())
    yield r
    emu.mode = "normal"
    r.close()


def test_open_identifies_and_goes_safe(emu, rig):
    assert rig.device_id == "rigctl-emulator 1.0"
    assert emu.log[:2] == ["ID", "SAFE 0.500000 0"]
    assert emu.safe == (0.5, False) and emu.valve_V == 0.5


def test_read_returns_device_volts_with_loop_timestamp(emu, rig):
    emu.volts = np.array([0.125, 9.5, 3.0, 4.25, 2.0, 7.75])
    s = rig.read()
    np.testing.assert_allclose(s.volts, emu.volts, atol=1e-6)
    assert s.t == pytest.approx(10.001)
    assert rig.last_device_time_us is not None and rig.last_device_time_us >= 0


def test_write_and_clamp(emu, rig):
    rig.write(Command(valve_voltage_V=2.5, pump_on=True))
    assert emu.log[-1] == "OUT 2.500000 1" and emu.valve_V == 2.5 and emu.pump_on
    rig.write(Command(valve_voltage_V=-50.0, pump_on=False))
    assert emu.valve_V == -10.0 and not emu.pump_on


def test_close_goes_safe_first(emu):
    r = SerialRig({"port": emu.port, "safe_valve_voltage_V": 1.5, "safe_pump_on": True})
    r.open(Clock())
    r.write(Command(4.0, False))
    r.close()
    assert emu.log[-1] == "SAFE 1.500000 1" and emu.valve_V == 1.5 and emu.pump_on
    r.close()  # idempotent


def test_a_host_that_stops_talking_leaves_the_device_on_its_safe_outputs():
    # The device-side watchdog the backend arms at open (SAFE): a host that dies (no close,
    # no safe state of its own) leaves the outputs to the device, which drives the SAFE ones.
    e = serial_emulator.SerialEmulator.start(watchdog_s=0.2)
    r = SerialRig({"port": e.port, "timeout_s": 0.5, "safe_valve_voltage_V": 0.5})
    try:
        r.open(Clock())
        assert e.safe == (0.5, False)
        r.write(Command(4.0, True))
        r.read()
        assert (e.valve_V, e.pump_on) == (4.0, True) and e.watchdog_trips == 0
        deadline = time.monotonic() + 5.0  # the watchdog's 0.2 s, on a loaded machine
        while e.watchdog_trips == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert (e.valve_V, e.pump_on) == (0.5, False) and e.watchdog_trips == 1
        assert e.log[-1] == "READ"  # the host said nothing more: the device did it alone
    finally:
        r.close()
        e.stop()


def test_silent_device_times_out(emu, rig):
    emu.mode = "silent"
    with pytest.raises(DeviceTimeoutError, match=r"no reply to 'READ'.*timeout_s=0.05"):
        rig.read()


def test_partial_line_is_a_timeout_naming_the_bytes(emu, rig):
    emu.mode = "partial"
    with pytest.raises(DeviceTimeoutError, match=r"incomplete reply.*b'V 12'"):
        rig.read()


def test_garbled_reply_is_a_protocol_error(emu, rig):
    emu.mode = "garbled"
    with pytest.raises(ProtocolError, match="garbled reply to 'READ'"):
        rig.read()


def test_wrong_field_count_is_a_protocol_error(emu, rig, monkeypatch):
    monkeypatch.setattr(emu, "handle", lambda line: b"V 12 1.0 2.0\n")
    with pytest.raises(ProtocolError, match=r"'V 12 1.0 2.0'.*expected 'V <t_us> <6 volts>'"):
        rig.read()
    monkeypatch.setattr(emu, "handle", lambda line: b"V 12 1 2 3 4 5 x\n")
    with pytest.raises(ProtocolError, match="garbled"):
        rig.read()
    monkeypatch.setattr(emu, "handle", lambda line: b"YES\n")
    with pytest.raises(ProtocolError, match=r"'YES'.*expected 'OK'"):
        rig.write(Command(1.0, False))


def test_device_error_reply(emu, rig):
    emu.mode = "error"
    with pytest.raises(DeviceError, match="rejected 'READ': overtemperature"):
        rig.read()


def test_recovers_after_timeout_without_shifted_replies(emu, rig):
    # A late reply to a timed-out request must not be taken as the next reply.
    emu.mode = "silent"
    with pytest.raises(DeviceTimeoutError):
        rig.write(Command(1.0, False))
    emu.mode = "normal"
    emu.volts = np.full(6, 6.5)
    np.testing.assert_allclose(rig.read().volts, 6.5)
    rig.write(Command(2.0, True))
    assert emu.valve_V == 2.0


def test_safe_state_retries_once_then_raises(emu, rig, monkeypatch):
    calls = []

    def flaky(line):
        calls.append(line)
        return None if len(calls) == 1 else b"OK\n"

    monkeypatch.setattr(emu, "handle", flaky)
    rig.safe_state()  # first attempt times out, the retry succeeds: no exception
    assert calls == ["SAFE 0.500000 0"] * 2
    monkeypatch.setattr(emu, "handle", lambda line: None)
    with pytest.raises(DeviceTimeoutError, match="could not drive .* to the safe state"):
        rig.safe_state()


def test_silent_device_at_open_is_a_clear_error(emu):
    emu.mode = "silent"
    r = SerialRig({"port": emu.port, "timeout_s": 0.02})
    with pytest.raises(DeviceTimeoutError, match="no reply to 'ID'"):
        r.open(Clock())
    assert r._ser is None  # port released


def test_wrong_device_id_refused(emu):
    r = SerialRig({"port": emu.port, "expected_id_prefix": "athb-rig"})
    with pytest.raises(DeviceError, match="expected_id_prefix='athb-rig'"):
        r.open(Clock())


def test_missing_port_is_a_device_error():
    with pytest.raises(DeviceError, match="cannot open serial port '/dev/does-not-exist'"):
        SerialRig({"port": "/dev/does-not-exist"}).open(Clock())


def test_loop_url_echo_is_detected_as_garbled():
    # pyserial's loop:// echoes every request back: 'ID' passes as an empty id,
    # then the echoed 'SAFE ...' is not 'OK' and must be refused.
    r = SerialRig({"port": "loop://", "timeout_s": 0.02})
    with pytest.raises(ProtocolError, match=r"safe state: garbled reply to 'SAFE' from 'loop://'.*expected 'OK'"):
        r.open(Clock())


@pytest.mark.parametrize(
    "cfg, key",
    [
        ({"baudrate": 12345}, "baudrate=12345"),
        ({"timeout_s": -1}, "timeout_s"),
        ({"port": " "}, "port"),
        ({"safe_valve_voltage_V": 11}, r"safe_valve_voltage_V=11.0 V is outside"),
        ({"valve_min_V": 5, "valve_max_V": 5}, "valve_min_V must be below"),
        ({"baud": 9600}, "baud"),
    ],
)
def test_bad_config_names_key_and_value(cfg, key):
    with pytest.raises(ValidationError, match=key):
        SerialConfig.model_validate(cfg)
