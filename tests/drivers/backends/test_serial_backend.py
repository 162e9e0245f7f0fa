"""The serial backend against the device emulator through a real pseudo-terminal pair, at the
line's pace, in both protocols (the binary frames and the ASCII lines)."""
from __future__ import annotations

import importlib.util
import pathlib
import time

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.backends import serial_binary as sb
from drivers.backends.serial import SerialConfig, SerialRig, serial_budget
from drivers.base import Command
from drivers.channels import ChannelMap
from drivers.errors import CalibrationError, DeviceError, DeviceTimeoutError, ProtocolError

_EMU_PATH = pathlib.Path(__file__).resolve().parents[3] / "tools" / "serial_emulator.py"
_spec = importlib.util.spec_from_file_location("serial_emulator", _EMU_PATH)
serial_emulator = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(serial_emulator)

# Each protocol at a line rate it is meant for: ASCII for bring-up at 115200 baud, the binary
# frames at 2 Mbaud. The emulator keeps the line's time.
LINES = {"ascii": 115200, "binary": 2_000_000}
# What the emulator logs of the safe-state request of 0.5 V, pump off, in each protocol
# (binary: the valve count, 0.5 V of 10 V full scale is 1638).
SAFE_LOGGED = {"ascii": "SAFE 0.500000 0", "binary": "S 1638 0"}
# A read's volts come back exactly in ASCII, to half a count (76 uV) in 16-bit counts.
VOLTS_ATOL = {"ascii": 1e-6, "binary": 0.5 * 10.0 / 65535}
NAME = {"ascii": {"READ": "'READ'", "SAFE": "'SAFE'", "ID": "'ID'"},
        "binary": {"READ": r"R \(read\)", "SAFE": r"S \(safe\)", "ID": r"I \(identify\)"}}


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def now(self) -> float:
        self.t += 0.001
        return self.t


@pytest.fixture(params=sorted(LINES))
def protocol(request) -> str:
    return request.param


@pytest.fixture()
def emu(protocol):
    e = serial_emulator.SerialEmulator.start(baudrate=LINES[protocol])
    yield e
    e.stop()


def _rig(emu, protocol, **keys) -> SerialRig:
    return SerialRig({"port": emu.port, "protocol": protocol, "baudrate": LINES[protocol], **keys})


@pytest.fixture()
def rig(emu, protocol):
    r = _rig(emu, protocol, timeout_s=0.05, safe_valve_voltage_V=0.5)
    r.open(Clock())
    yield r
    emu.mode = "normal"
    r.close()


def test_open_identifies_and_goes_safe(emu, rig, protocol):
    assert rig.device_id == "rigctl-emulator 1.0"
    assert list(emu.log)[:2] == [{"ascii": "ID", "binary": "I"}[protocol], SAFE_LOGGED[protocol]]
    assert emu.safe[1] is False and emu.valve_V == pytest.approx(0.5, abs=2e-4)


def test_read_returns_device_volts_with_loop_timestamp(emu, rig, protocol):
    emu.volts = np.array([0.125, 9.5, 3.0, 4.25, 2.0, 7.75])
    s = rig.read()
    np.testing.assert_allclose(s.volts, emu.volts, rtol=0, atol=VOLTS_ATOL[protocol])
    assert s.t == pytest.approx(10.001)
    assert rig.last_device_time_us is not None and rig.last_device_time_us >= 0


def test_write_and_clamp(emu, rig, protocol):
    rig.write(Command(valve_voltage_V=2.5, pump_on=True))
    assert emu.log[-1] == {"ascii": "OUT 2.500000 1", "binary": "O 8192 1"}[protocol]
    assert emu.valve_V == pytest.approx(2.5, abs=2e-4) and emu.pump_on
    rig.write(Command(valve_voltage_V=-50.0, pump_on=False))
    assert emu.valve_V == pytest.approx(-10.0) and not emu.pump_on


def test_close_goes_safe_first(emu, protocol):
    r = _rig(emu, protocol, safe_valve_voltage_V=1.5, safe_pump_on=True)
    r.open(Clock())
    r.write(Command(4.0, False))
    r.close()
    assert emu.log[-1] == {"ascii": "SAFE 1.500000 1", "binary": "S 4915 1"}[protocol]
    assert emu.valve_V == pytest.approx(1.5, abs=2e-4) and emu.pump_on
    r.close()  # idempotent


def test_the_safe_valve_voltage_reaches_the_valve_through_its_calibration(emu, protocol):
    # safe_valve_voltage_V is in valve volts, as every tick's command: behind an amplifier of
    # gain 2 the device's output is half of it, in the safe state as in a tick's command.
    cm = ChannelMap({"valve": {"unit": "V", "gain": 2.0, "min_V": -10.0, "max_V": 10.0}})
    r = SerialRig({"port": emu.port, "protocol": protocol, "baudrate": LINES[protocol],
                   "safe_valve_voltage_V": 3.0, "safe_pump_on": True}, channel_map=cm)
    r.open(Clock())
    r.safe_state()
    assert emu.valve_V == pytest.approx(1.5, abs=2e-4) and emu.pump_on
    r.close()
    with pytest.raises(CalibrationError, match=r"safe_valve_voltage_V=30.0 V needs an output of 15 V .* outside "
                                               r"the allowed range \[valve_min_V, valve_max_V\] = \[-10.0, 10.0\] V"):
        SerialRig({"port": emu.port, "safe_valve_voltage_V": 30.0}, channel_map=cm)


def test_a_host_that_stops_talking_leaves_the_device_on_its_safe_outputs(protocol):
    # The device-side watchdog the backend arms at open (the safe-state request): a host that
    # dies (no close, no safe state of its own) leaves the outputs to the device, which drives
    # the remembered ones.
    e = serial_emulator.SerialEmulator.start(watchdog_s=0.2, baudrate=LINES[protocol])
    r = _rig(e, protocol, timeout_s=0.5, safe_valve_voltage_V=0.5)
    try:
        r.open(Clock())
        safe = e.safe
        r.write(Command(4.0, True))
        r.read()
        assert e.valve_V == pytest.approx(4.0, abs=2e-4) and e.pump_on and e.watchdog_trips == 0
        deadline = time.monotonic() + 5.0  # the watchdog's 0.2 s, on a loaded machine
        while e.watchdog_trips == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert (e.valve_V, e.pump_on) == safe and e.watchdog_trips == 1
        assert e.log[-1] == {"ascii": "READ", "binary": "R"}[protocol]  # the device did it alone
    finally:
        r.close()
        e.stop()


def test_silent_device_times_out(emu, rig, protocol):
    emu.mode = "silent"
    with pytest.raises(DeviceTimeoutError, match=rf"no reply to {NAME[protocol]['READ']}.*timeout_s=0.05"):
        rig.read()


def test_partial_reply_is_a_timeout_naming_the_bytes(emu, rig, protocol):
    emu.mode = "partial"
    shown = {"ascii": r"b'V 12'", "binary": r"a5 76 .. .."}[protocol]
    with pytest.raises(DeviceTimeoutError, match=rf"incomplete reply.*{shown}"):
        rig.read()


def test_garbled_reply_is_a_protocol_error(emu, rig, protocol):
    emu.mode = "garbled"
    with pytest.raises(ProtocolError, match=f"garbled reply to {NAME[protocol]['READ']}"):
        rig.read()


def test_wrong_ascii_field_count_is_a_protocol_error(emu, protocol, monkeypatch):
    r = _rig(emu, "ascii")
    r.open(Clock())
    try:
        monkeypatch.setattr(emu, "handle", lambda line: b"V 12 1.0 2.0\n")
        with pytest.raises(ProtocolError, match=r"'V 12 1.0 2.0'.*expected 'V <t_us> <6 volts>'"):
            r.read()
        monkeypatch.setattr(emu, "handle", lambda line: b"V 12 1 2 3 4 5 x\n")
        with pytest.raises(ProtocolError, match="garbled"):
            r.read()
        monkeypatch.setattr(emu, "handle", lambda line: b"YES\n")
        with pytest.raises(ProtocolError, match=r"'YES'.*expected 'OK'"):
            r.write(Command(1.0, False))
    finally:
        monkeypatch.undo()
        r.close()


def test_a_binary_frame_with_a_bad_crc_or_the_wrong_type_is_a_protocol_error(emu, monkeypatch):
    r = _rig(emu, "binary")
    r.open(Clock())
    real = emu.handle_frame
    try:
        def flipped(frame):
            reply = bytearray(real(frame))
            reply[5] ^= 0x01  # one bit of the first input's count
            return bytes(reply)

        monkeypatch.setattr(emu, "handle_frame", flipped)
        with pytest.raises(ProtocolError, match=r"garbled reply to R \(read\).*CRC mismatch"):
            r.read()
        monkeypatch.setattr(emu, "handle_frame", lambda frame: sb.encode(sb.ACK, frame[2]))
        with pytest.raises(ProtocolError, match=r"a b'k' frame \(expected b'v'\)"):
            r.read()
    finally:
        monkeypatch.undo()
        r.close()


def test_a_late_binary_reply_of_an_earlier_request_is_skipped(emu, monkeypatch):
    # A reply carrying an older sequence number (the late answer to a request that timed out)
    # comes first: the host takes the one that carries its own.
    r = _rig(emu, "binary")
    r.open(Clock())
    real = emu.handle_frame
    try:
        emu.volts = np.full(6, 6.5)
        stale = sb.encode(sb.SAMPLE, 0, sb.SAMPLE_FIELDS.pack(0, *([100] * 6), 0))
        monkeypatch.setattr(emu, "handle_frame", lambda frame: stale + real(frame))
        np.testing.assert_allclose(r.read().volts, 6.5, atol=VOLTS_ATOL["binary"])
    finally:
        monkeypatch.undo()
        r.close()


def test_device_error_reply(emu, rig, protocol):
    emu.mode = "error"
    message = {"ascii": "rejected 'READ': overtemperature", "binary": r"rejected R \(read\): device fault \(error 4\)"}
    with pytest.raises(DeviceError, match=message[protocol]):
        rig.read()


def test_recovers_after_timeout_without_shifted_replies(emu, rig):
    # A late reply to a timed-out request must not be taken as the next reply.
    emu.mode = "silent"
    with pytest.raises(DeviceTimeoutError):
        rig.write(Command(1.0, False))
    emu.mode = "normal"
    emu.volts = np.full(6, 6.5)
    np.testing.assert_allclose(rig.read().volts, 6.5, atol=1e-4)
    rig.write(Command(2.0, True))
    assert emu.valve_V == pytest.approx(2.0, abs=2e-4)


def test_safe_state_retries_once_then_raises(emu, rig, protocol, monkeypatch):
    calls = []
    handler = "handle" if protocol == "ascii" else "handle_frame"
    real = getattr(emu, handler)

    def flaky(request):
        calls.append(request)
        return None if len(calls) == 1 else real(request)

    monkeypatch.setattr(emu, handler, flaky)
    rig.safe_state()  # first attempt times out, the retry succeeds: no exception
    # the same safe-state request twice (a binary frame's sequence number moves on)
    same = [c if protocol == "ascii" else c[:2] + c[3:-2] for c in calls]
    assert len(calls) == 2 and same[0] == same[1] and same[0] == {"ascii": SAFE_LOGGED["ascii"],
                                                                  "binary": b"\xa5S" + sb.OUTPUT_FIELDS.pack(1638, 0)}[protocol]
    monkeypatch.setattr(emu, handler, lambda request: None)
    with pytest.raises(DeviceTimeoutError, match="could not drive .* to the safe state"):
        rig.safe_state()


def test_silent_device_at_open_is_a_clear_error(emu, protocol):
    emu.mode = "silent"
    r = _rig(emu, protocol, timeout_s=0.02)
    with pytest.raises(DeviceTimeoutError, match=f"no reply to {NAME[protocol]['ID']}"):
        r.open(Clock())
    assert r._ser is None  # port released


def test_wrong_device_id_refused(emu, protocol):
    r = _rig(emu, protocol, expected_id_prefix="athb-rig")
    with pytest.raises(DeviceError, match="expected_id_prefix='athb-rig'"):
        r.open(Clock())


def test_missing_port_is_a_device_error():
    with pytest.raises(DeviceError, match="cannot open serial port '/dev/does-not-exist'"):
        SerialRig({"port": "/dev/does-not-exist"}).open(Clock())


@pytest.mark.parametrize("protocol, what", [("ascii", "'SAFE'"), ("binary", r"I \(identify\)")])
def test_loop_url_echo_is_detected_as_garbled(protocol, what):
    # pyserial's loop:// echoes every request back: in ASCII 'ID' passes as an empty id,
    # then the echoed 'SAFE ...' is not 'OK'; in binary the echo is a host's frame type.
    r = SerialRig({"port": "loop://", "timeout_s": 0.02, "protocol": protocol})
    with pytest.raises(ProtocolError, match=rf"garbled reply to {what} from 'loop://'"):
        r.open(Clock())


def test_the_budget_is_the_bytes_a_tick_puts_on_the_line(emu, rig, protocol):
    # Each tick is a read and an output exchange. The emulator counts what crossed the line:
    # the binary frames are exactly the budget's 40 bytes a tick; the ASCII lines are at
    # most the budget's longest lines.
    budget = serial_budget(rig.config)
    before = emu.to_device.bits + emu.to_host.bits
    emu.volts = np.array([-9.999999, 9.999999, 0.0, 5.0, 2.5, 7.75])
    n = 5
    for _ in range(n):
        rig.read()
        rig.write(Command(-9.5, True))
    used = emu.to_device.bits + emu.to_host.bits - before
    if protocol == "binary":
        assert budget.bits_per_tick == 400 and used == n * 400
    else:
        assert used <= n * budget.bits_per_tick and budget.bits_per_tick == 1040


def test_the_emulated_line_keeps_its_time(emu, rig, protocol):
    # A read cannot come back sooner than its request and reply take on the line (a lower
    # bound: a loaded machine only makes it later).
    t0 = time.perf_counter()
    for _ in range(3):
        rig.read()
    per_read = (time.perf_counter() - t0) / 3
    request, reply = serial_budget(rig.config).messages[:2]
    assert per_read >= (request[1] + min(reply[1], 600)) / LINES[protocol] * 0.99


def test_the_documented_frames_byte_by_byte():
    # docs/drivers.md's tick, with the CRC computed bit by bit here (not by binascii).
    def crc16_ccitt_false(data: bytes) -> int:
        crc = 0xFFFF
        for byte in data:
            crc ^= byte << 8
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
                crc &= 0xFFFF
        return crc

    assert crc16_ccitt_false(b"123456789") == 0x29B1 == sb.crc16(b"123456789")
    documented = {
        "a5 52 07 ca 82": (sb.READ, 7, b""),
        "a5 76 07 87 d6 12 00 9a 19 33 33 cd 4c 66 66 00 40 e1 3a 00 17 d6":
            (sb.SAMPLE, 7, sb.SAMPLE_FIELDS.pack(1234567, 6554, 13107, 19661, 26214, 16384, 15073, 0)),
        "a5 4f 08 00 20 01 ac 4b": (sb.OUT, 8, sb.OUTPUT_FIELDS.pack(8192, 1)),
        "a5 6b 08 28 cc": (sb.ACK, 8, b""),
    }
    for text, (kind, seq, payload) in documented.items():
        frame = bytes.fromhex(text)
        assert sb.encode(kind, seq, payload) == frame
        assert crc16_ccitt_false(frame[:-2]) == int.from_bytes(frame[-2:], "little")
    assert sum(len(bytes.fromhex(t)) for t in documented) == 40


@pytest.mark.parametrize(
    "cfg, key",
    [
        ({"baudrate": 12345}, "baudrate=12345"),
        ({"timeout_s": -1}, "timeout_s"),
        ({"port": " "}, "port"),
        ({"protocol": "text"}, "protocol"),
        ({"line_utilisation": 1.5}, "line_utilisation"),
        ({"line_utilisation": 0}, "line_utilisation"),
        ({"valve_full_scale_V": 5.0}, r"valve range \[-10.0, 10.0\] V exceeds valve_full_scale_V=5.0"),
        ({"valve_min_V": 5, "valve_max_V": 5}, "valve_min_V must be below"),
        ({"baud": 9600}, "baud"),
    ],
)
def test_bad_config_names_key_and_value(cfg, key):
    with pytest.raises(ValidationError, match=key):
        SerialConfig.model_validate(cfg)
