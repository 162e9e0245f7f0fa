"""Line budgets (bits a tick, the highest loop rate) and the emulated lines' time."""
from __future__ import annotations

import random

import pytest

from drivers.backends.can import CanConfig, can_budget
from drivers.backends.serial import SerialConfig, serial_budget
from drivers.emulators.pacing import Wire, wait_until
from drivers.line_budget import LineBudget, can_frame_bits, can_frame_bits_worst, serial_bits


def test_a_budget_carries_what_fits_and_refuses_the_rest_naming_the_keys():
    b = LineBudget(line="serial line", protocol="binary protocol", line_rate_bps=1e6, rate_key="serial.baudrate",
                   messages=(("a", 300), ("b", 200)), utilisation=0.5, utilisation_key="serial.line_utilisation",
                   unit="bytes", remedy="a faster line (serial.baudrate)")
    assert b.bits_per_tick == 500 and b.tick_time_s == pytest.approx(500e-6)
    assert b.highest_rate_hz == pytest.approx(1000.0)
    assert b.fraction(1000.0) == pytest.approx(0.5)
    assert b.refusal(1000.0) is None and b.refusal(999.0) is None
    msg = b.refusal(1500.0)
    assert msg.startswith("loop.rate_hz = 1500 Hz is more than the serial line carries: 50 bytes (500 bits) a tick")
    assert "serial.baudrate = 1000000 bit/s take 75% of the period, above serial.line_utilisation = 0.5" in msg
    assert msg.endswith("allowed: loop.rate_hz <= 1000 Hz, or a faster line (serial.baudrate)")
    assert "up to 1000 Hz" in b.describe(800.0) and "800 Hz spends 40% of its period on the serial line" in \
        b.describe(800.0)
    # Each reply the device takes 125 us to start (a USB adapter's polling): two a tick.
    slow = LineBudget(line="serial line", protocol="binary protocol", line_rate_bps=1e6, rate_key="serial.baudrate",
                      messages=(("a", 300), ("b", 200)), utilisation=0.5, utilisation_key="serial.line_utilisation",
                      replies=2, reply_latency_s=125e-6, latency_key="serial.reply_latency_s")
    assert slow.tick_time_s == pytest.approx(750e-6) and slow.highest_rate_hz == pytest.approx(0.5 / 750e-6)
    assert "(500 us + 2 replies x serial.reply_latency_s = 125 us)" in slow.describe(500.0)


def test_the_serial_ticks_by_protocol():
    # Binary: R 5 + v 22 + O 8 + k 5 = 40 bytes; at 2 Mbaud and half the line: 2500 Hz.
    binary = serial_budget(SerialConfig())
    assert [bits for _, bits in binary.messages] == [50, 220, 80, 50]
    assert binary.highest_rate_hz == pytest.approx(2500.0) and binary.refusal(2000.0) is None
    # ASCII, the longest lines: READ 5, V line 79, OUT 17, OK 3 = 104 bytes; 115200 baud: 55.4 Hz.
    ascii_ = serial_budget(SerialConfig(protocol="ascii", baudrate=115200))
    assert ascii_.bits_per_tick == serial_bits(104)
    assert ascii_.highest_rate_hz == pytest.approx(0.5 * 115200 / 1040)
    assert 'serial.protocol = "binary"' in ascii_.refusal(2000.0)
    # A high-speed USB adapter's 125 us a reply: the 2 Mbaud line's 200 us a tick become 450 us.
    usb = serial_budget(SerialConfig(reply_latency_s=125e-6))
    assert usb.highest_rate_hz == pytest.approx(0.5 / 450e-6) and usb.refusal(1000.0) is None
    assert usb.refusal(2000.0).endswith("or a quicker adapter (serial.reply_latency_s)")


def test_the_can_tick_with_worst_case_stuffing():
    # Davis et al.'s count for 11-bit ids: 34 + 8s + 13 + floor((33 + 8s) / 4).
    assert [can_frame_bits_worst(s) for s in (0, 1, 4, 8)] == [55, 65, 95, 135]
    assert [can_frame_bits_worst(s, extended=True) for s in (0, 8)] == [80, 160]
    b = can_budget(CanConfig())
    assert b.bits_per_tick == 65 + 135 + 135 + 95 == 430
    assert b.highest_rate_hz == pytest.approx(0.5e6 / 430)
    assert can_budget(CanConfig(bitrate=500_000)).refusal(2000.0).endswith(
        "allowed: loop.rate_hz <= 581.3 Hz, or a faster bus (can.bitrate)")
    with pytest.raises(ValueError, match="n_data=9"):
        can_frame_bits_worst(9)


def test_a_frames_own_stuffing_by_hand_and_never_above_the_worst_case():
    # Identifier 0, no data: SOF, 11 id bits, RTR, IDE, r0 and the 4 DLC bits are 19 zeros and
    # the CRC of all zeros is zero: 34 zeros, a stuff bit after every five equal bits (the stuff
    # bit starting the next run): 6 stuff bits; + 13 (CRC delimiter, ACK, EOF, inter-frame space).
    assert can_frame_bits(0x000, b"") == 34 + 6 + 13
    rng = random.Random(7)
    worst_seen = 0
    for _ in range(3000):
        extended = rng.random() < 0.3
        ident = rng.getrandbits(29 if extended else 11)
        data = bytes(rng.choice((0x00, 0xFF, rng.getrandbits(8))) for _ in range(rng.randint(0, 8)))
        bits = can_frame_bits(ident, data, extended)
        bound = can_frame_bits_worst(len(data), extended)
        assert bits <= bound
        worst_seen = max(worst_seen, bound - bits)
    assert worst_seen > 0


def test_a_wire_carries_messages_one_after_another():
    now = [10.0]
    w = Wire(1e6, clock=lambda: now[0])
    assert w.arrival(100) == pytest.approx(10.0001)          # 100 bits at 1 Mbit/s
    assert w.arrival(50) == pytest.approx(10.00015)          # queued behind the first
    assert w.arrival(10, start_s=11.0) == pytest.approx(11.00001)  # the wire was free by then
    assert w.bits == 160
    free = Wire(None, clock=lambda: now[0])
    assert free.arrival(10**6) == 10.0
    with pytest.raises(ValueError, match="rate_bps=0"):
        Wire(0)


def test_wait_until_sleeps_then_spins_to_the_time():
    t = [0.0]
    slept = []

    def clock():
        t[0] += 1e-5  # every look at the clock takes 10 us
        return t[0]

    def sleep(s):
        slept.append(s)
        t[0] += s

    wait_until(0.01, clock, sleep, spin_s=2e-4)
    assert t[0] >= 0.01 and slept and slept[0] == pytest.approx(0.01 - 1e-5 - 2e-4)
    slept.clear()
    wait_until(0.0, clock, sleep)  # already past: no sleep
    assert not slept
