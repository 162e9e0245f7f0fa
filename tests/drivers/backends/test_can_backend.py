"""The CAN backend on python-can's virtual bus, with an emulated device on the same channel.

The emulated device encodes its frames with ``struct`` straight from the layout
documented in :mod:`drivers.backends.can`, not with the backend's own helpers, so
an encoding mistake on either side shows up as a failure.
"""
from __future__ import annotations

import itertools
import struct
import threading
import time

import can
import numpy as np
import pytest
from pydantic import ValidationError

from drivers.base import Command
from drivers.channels import ChannelMap
from drivers.backends.can import CanConfig, CanRig, can_budget
from drivers.emulators.can_device import CanDevice as EmulatedDevice
from drivers.emulators.signals import FixedSignals
from drivers.errors import DeviceTimeoutError, ProtocolError

_channels = itertools.count()


class CanDevice:
    """Answers SYNC (0x080) with GAPS (0x181) and AUX (0x182); records commands (0x201)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.counts = [0, 65535, 32768, 100, 20000, 40000]
        self.mode = "normal"
        self.commands: list[tuple[int, int, int]] = []
        self.syncs: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _send(self, arb_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=False))

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.02)
            if msg is None:
                continue
            if msg.arbitration_id == 0x201:
                self.commands.append(struct.unpack("<hBB", msg.data))
            elif msg.arbitration_id == 0x080:
                seq = msg.data[0]
                self.syncs.append(seq)
                g, a = self.counts[:4], self.counts[4:]
                gaps = struct.pack("<4H", *g)
                aux = struct.pack("<HHBBH", a[0], a[1], seq, 0, 1234)
                if self.mode == "silent":
                    continue
                if self.mode == "stale_then_good":
                    # a late AUX of an older sequence first: must be skipped
                    self._send(0x182, struct.pack("<HHBBH", 1, 1, (seq - 1) & 0xFF, 0, 0))
                if self.mode == "short":
                    self._send(0x181, gaps[:6])
                    continue
                if self.mode == "aux_first":
                    self._send(0x182, aux)
                    continue
                if self.mode == "no_aux":
                    self._send(0x181, gaps)
                    continue
                self._send(0x181, gaps)
                self._send(0x182, aux)

    def wait_commands(self, n: int) -> list[tuple[int, int, int]]:
        # Frames cross threads: wait (bounded) until n commands are in, then compare.
        for _ in range(500):
            if len(self.commands) >= n:
                break
            time.sleep(0.002)
        return self.commands

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        self.t += 0.001
        return self.t


@pytest.fixture()
def channel() -> str:
    return f"rigctl-test-{next(_channels)}"


@pytest.fixture()
def device(channel):
    d = CanDevice(channel)
    yield d
    d.stop()


@pytest.fixture()
def rig(device, channel):
    r = CanRig({"interface": "virtual", "channel": channel, "timeout_s": 0.05,
                "safe_valve_voltage_V": 2.0})
    r.open(Clock())
    yield r
    device.mode = "normal"
    r.close()


def test_open_sends_safe_command(device, rig):
    cmds = device.wait_commands(1)
    # 2.0 V of 10 V full scale = 6553.4 -> 6553 counts, pump off, safe flag
    assert cmds[0] == (6553, 0, 1)


def test_the_safe_command_is_the_valve_voltage_through_its_calibration(device, channel):
    # safe_valve_voltage_V is valve volts: behind an amplifier of gain 2, 4 V at the valve is
    # the device's 2.0 V output, the counts of the test above.
    cm = ChannelMap({"valve": {"unit": "V", "gain": 2.0, "min_V": -10.0, "max_V": 10.0}})
    r = CanRig({"interface": "virtual", "channel": channel, "timeout_s": 0.05, "safe_valve_voltage_V": 4.0},
               channel_map=cm)
    r.open(Clock())
    try:
        assert device.wait_commands(1)[0] == (6553, 0, 1)
    finally:
        r.close()


def test_read_scales_counts_to_volts(device, rig):
    s = rig.read()
    step = 10.0 / 65535
    expected = np.array([0, 65535, 32768, 100, 20000, 40000]) * step
    np.testing.assert_allclose(s.volts, expected, rtol=0, atol=1e-12)
    assert s.volts[1] == pytest.approx(10.0)
    assert s.t == pytest.approx(0.001)
    assert rig.last_device_time_ms == 1234 and rig.last_status == 0
    assert device.syncs[-1] == 1
    rig.read()
    assert device.syncs[-1] == 2  # sequence increments per read


def test_custom_input_range(device, channel):
    r = CanRig({"interface": "virtual", "channel": channel, "input_min_V": -5.0, "input_max_V": 5.0})
    r.open(Clock())
    v = r.read().volts
    assert v[0] == pytest.approx(-5.0) and v[1] == pytest.approx(5.0)
    r.close()


def test_write_encodes_valve_counts_and_pump(device, rig):
    rig.write(Command(valve_voltage_V=-5.0, pump_on=True))
    rig.write(Command(valve_voltage_V=10.0, pump_on=False))
    rig.write(Command(valve_voltage_V=25.0, pump_on=False))  # clamped to valve_max_V
    cmds = device.wait_commands(4)
    assert cmds[1:4] == [(-16384, 1, 0), (32767, 0, 0), (32767, 0, 0)]


def test_close_goes_safe(device, channel):
    r = CanRig({"interface": "virtual", "channel": channel, "safe_pump_on": True})
    r.open(Clock())
    r.write(Command(3.0, False))
    r.close()
    cmds = device.wait_commands(3)
    assert cmds[-1] == (0, 1, 1)
    r.close()  # idempotent


def test_silent_device_times_out(device, rig):
    device.mode = "silent"
    with pytest.raises(DeviceTimeoutError, match=r"no GAPS and AUX frame.*timeout_s=0.05"):
        rig.read()
    device.mode = "no_aux"
    with pytest.raises(DeviceTimeoutError, match=r"no AUX frame"):
        rig.read()


def test_short_frame_and_wrong_order_are_protocol_errors(device, rig):
    device.mode = "short"
    with pytest.raises(ProtocolError, match=r"GAPS frame 0x181 .* DLC 6, expected 8"):
        rig.read()
    device.mode = "aux_first"
    with pytest.raises(ProtocolError, match="arrived before GAPS"):
        rig.read()


def test_stale_frames_are_skipped(device, rig):
    device.mode = "stale_then_good"
    np.testing.assert_allclose(rig.read().volts[4], 20000 * 10.0 / 65535)
    # After a timed-out read, the next read still matches its own SYNC.
    device.mode = "no_aux"
    with pytest.raises(DeviceTimeoutError):
        rig.read()
    device.mode = "normal"
    device.counts = [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(rig.read().volts, np.arange(1, 7) * 10.0 / 65535)


@pytest.mark.parametrize(
    "cfg, key",
    [
        ({"bitrate": 123}, "bitrate=123"),
        ({"command_id": 0x900}, r"command_id=0x900 is outside the allowed range \[0, 0x7ff\]"),
        ({"gaps_id": 0x182}, "must differ"),
        ({"valve_full_scale_V": 5.0}, "exceeds valve_full_scale_V=5.0"),
        ({"input_min_V": 10.0}, "input_min_V must be below"),
        ({"chanel": "can0"}, "chanel"),
    ],
)
def test_bad_config_names_the_key(cfg, key):
    with pytest.raises(ValidationError, match=key):
        CanConfig.model_validate(cfg)


def test_a_tick_on_the_paced_emulated_bus_stays_inside_its_budget(channel):
    # The emulated device keeps the bus's time: every frame takes its own bits at 1 Mbit/s,
    # one after another. A tick (SYNC, GAPS, AUX, CMD) is at most the budget's worst-case
    # 430 bits, and a read cannot come back before SYNC, GAPS and AUX have crossed the bus.
    cfg = CanConfig(interface="virtual", channel=channel)
    device = EmulatedDevice(FixedSignals(), cfg, bitrate=cfg.bitrate)
    device.serve_bus(can.Bus(interface="virtual", channel=channel))
    r = CanRig({"interface": "virtual", "channel": channel, "timeout_s": 0.5})
    r.open(Clock())
    try:
        for _ in range(5):  # past the first frames' start-up
            r.read()
            r.write(Command(1.0, True))
        bits0 = device.bus_wire.bits
        n = 20
        t0 = time.perf_counter()
        for _ in range(n):
            r.read()
            r.write(Command(1.0, True))
        elapsed = time.perf_counter() - t0
        for _ in range(200):  # the last CMD crosses the bus in the device's thread
            if device.bus_wire.bits - bits0 >= n * 300:
                break
            time.sleep(0.002)
        used = device.bus_wire.bits - bits0
    finally:
        r.close()
        device.stop()
    budget = can_budget(cfg)
    assert n * 300 <= used <= n * budget.bits_per_tick  # each tick's frames, their own stuffing
    assert elapsed >= n * sum(b for _, b in budget.messages[:3]) * 0.7 / cfg.bitrate
