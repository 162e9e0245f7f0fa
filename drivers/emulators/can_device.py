"""The CAN backend's frame layout answered by an emulated device, on a python-can bus or as an
slcan adapter on a pseudo-terminal, at the bus's pace.

The device (:class:`CanDevice`) answers each SYNC with GAPS and AUX frames of that sequence
number and drives its signals from each CMD frame, with the layout and scaling of
:mod:`drivers.backends.can` (its configuration: ids, input and valve ranges). With a
``bitrate`` the bus keeps its time (:mod:`drivers.emulators.pacing`): every frame takes its
own bits (:func:`drivers.line_budget.can_frame_bits`, its real stuffing) on the one bus both
sides share, the device acts on a frame once it is off the bus and each answer arrives when
its last bit would. Transports:

* :meth:`CanDevice.serve_bus`: any python-can bus (``virtual`` in one process; ``socketcan``
  on a ``vcan`` interface across processes, where the kernel has one);
* :class:`SerialCanPty`: a pseudo-terminal speaking python-can's CAN-over-serial frames, which
  its ``serial`` interface opens as a CAN adapter: across processes with no kernel module
  (``rigctl emulate can``; the host: ``can.interface = "serial"``, ``can.channel =
  "/dev/pts/N"``);
* :class:`SlcanPty`: the same with the slcan (Lawicel) ASCII protocol, which python-can's
  ``slcan`` interface opens (``rigctl emulate can --adapter slcan``); python-can reads it a
  byte at a time, about half a millisecond of the host's time a tick more.
"""
from __future__ import annotations

import struct
import threading
import time
from typing import Any

import can

from drivers.backends.can import FLAG_SAFE, CanConfig
from drivers.emulators.pacing import Wire, wait_until
from drivers.emulators.pty import PtyServer, open_raw_pty
from drivers.emulators.signals import Signals
from drivers.line_budget import can_frame_bits

_GAPS = struct.Struct("<4H")
_AUX = struct.Struct("<HHBBH")
_CMD = struct.Struct("<hBB")


class CanDevice:
    """The device's side of the frame layout.

    Args:
        signals: what the device reads and drives.
        config: the CAN backend's configuration the host uses (ids, scaling).
        watchdog_s: with no SYNC for this long, drive the safe outputs of the last safe-state
            request, s; None: no watchdog.
        bitrate: the emulated bus's rate, bit/s; None: frames at memory speed.
        reply_latency_s: the answer to a SYNC starts no sooner than this after it arrived, s.
    """

    def __init__(self, signals: Signals, config: CanConfig | None = None, watchdog_s: float | None = None,
                 bitrate: float | None = None, reply_latency_s: float = 0.0) -> None:
        self.signals = signals
        self.config = config or CanConfig(interface="virtual", channel="emulated")
        self.watchdog_s = watchdog_s
        self.bitrate = bitrate
        self.reply_latency_s = float(reply_latency_s)
        #: The bus, shared by the host's frames and the device's.
        self.bus_wire = Wire(bitrate)
        self.safe: tuple[float, bool] | None = None
        self.syncs = 0
        self.commands = 0
        self._last_sync = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _bits(self, msg: Any) -> int:
        return can_frame_bits(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)

    def serve(self, msg: Any, seen_s: float, send: Any) -> None:
        """Take ``msg`` off the bus (seen at ``seen_s`` on the perf counter) and ``send`` each
        answer at the time its last bit arrives."""
        arrived = self.bus_wire.arrival(self._bits(msg), seen_s)
        wait_until(arrived)
        start = arrived + self.reply_latency_s
        for reply in self.handle(msg):
            wait_until(self.bus_wire.arrival(self._bits(reply), start))
            start = 0.0  # the next answer follows on the bus
            send(reply)

    def handle(self, msg: Any) -> list[can.Message]:
        """The frames the device sends in answer to ``msg`` (none for a command)."""
        c = self.config
        if msg.arbitration_id == c.sync_id and len(msg.data) >= 1:
            seq = msg.data[0]
            self.syncs += 1
            self._last_sync = time.monotonic()
            n = c.input_counts(self.signals.volts())
            t_ms = int(time.monotonic() * 1000) & 0xFFFF
            return [can.Message(arbitration_id=c.gaps_id, data=_GAPS.pack(*n[:4]), is_extended_id=c.extended_id),
                    can.Message(arbitration_id=c.aux_id, data=_AUX.pack(n[4], n[5], seq, 0, t_ms),
                                is_extended_id=c.extended_id)]
        if msg.arbitration_id == c.command_id and len(msg.data) == 4:
            counts, pump, flags = _CMD.unpack(bytes(msg.data))
            valve = c.valve_volts(counts)
            self.signals.drive(valve, bool(pump))
            self.commands += 1
            if flags & FLAG_SAFE:
                self.safe = (valve, bool(pump))
        return []

    def watchdog(self) -> None:
        """Drive the remembered safe outputs after watchdog_s without a SYNC (once per silence)."""
        if self.watchdog_s is not None and self.safe is not None and \
                time.monotonic() - self._last_sync > self.watchdog_s:
            self.signals.drive(*self.safe)
            self._last_sync = float("inf")  # until the next SYNC

    def serve_bus(self, bus: Any) -> None:
        """Answer on ``bus`` in a daemon thread until :meth:`stop`."""

        def serve() -> None:
            while not self._stop.is_set():
                msg = bus.recv(timeout=0.05)
                if msg is None:
                    self.watchdog()
                    continue
                self.serve(msg, time.perf_counter(), bus.send)

        self._thread = threading.Thread(target=serve, name="can-device", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def _slcan_frame(msg: can.Message) -> bytes:
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return (head + f"{len(msg.data):d}" + bytes(msg.data).hex().upper() + "\r").encode("ascii")


def _slcan_message(line: str) -> can.Message | None:
    """A data frame of an slcan line (``tIIIL...``, ``TIIIIIIIIL...``), else None."""
    try:
        if line[:1] == "t":
            return can.Message(arbitration_id=int(line[1:4], 16), is_extended_id=False,
                               data=bytes.fromhex(line[5:5 + 2 * int(line[4])]))
        if line[:1] == "T":
            return can.Message(arbitration_id=int(line[1:9], 16), is_extended_id=True,
                               data=bytes.fromhex(line[10:10 + 2 * int(line[9])]))
    except (ValueError, IndexError):
        pass
    return None


class _AdapterPty(PtyServer):
    """A CAN adapter on a pseudo-terminal with the device behind it, served in a thread from
    the start: ``port`` is the terminal the host opens; a subclass turns the bytes into frames
    (:meth:`_take`). ``priority``: the serving thread's SCHED_FIFO priority where the system
    allows it (None: the default)."""

    name = "adapter-pty"

    def __init__(self, device: CanDevice, priority: int | None = None) -> None:
        self.device = device
        super().__init__(*open_raw_pty(), priority=priority)
        self.serve_in_thread()

    def _idle(self) -> None:
        self.device.watchdog()


class SlcanPty(_AdapterPty):
    """An slcan adapter on a pseudo-terminal with the device behind it.

    ``port`` is the terminal the host opens (``can.Bus(interface="slcan", channel=port)``).
    Configuration commands (``S``, ``O``, ``C``, ``V``, ...) are acknowledged with ``\\r``;
    data frames go to the device, its answers come back as slcan frames.
    """

    name = "slcan-pty"

    def __init__(self, device: CanDevice, priority: int | None = None) -> None:
        self.open = False
        super().__init__(device, priority)

    def _take(self, buf: bytes, seen_s: float) -> bytes:
        while b"\r" in buf:
            raw, buf = buf.split(b"\r", 1)
            self._line(raw.decode("ascii", "replace"), seen_s)
        return buf

    def _line(self, line: str, seen_s: float) -> None:
        msg = _slcan_message(line)
        if msg is None:  # a configuration command
            if line[:1] == "O":
                self.open = True
            elif line[:1] == "C":
                self.open = False
            self._send(b"V1013\r" if line[:1] == "V" else b"\r")
        elif not self.open:
            self._send(b"\a")
        else:
            self.device.serve(msg, seen_s, lambda reply: self._send(_slcan_frame(reply)))


_SERIAL_CAN_HEAD = struct.Struct("<BIBI")  # 0xAA, timestamp ms, DLC, arbitration id


def _serial_can_frame(msg: can.Message) -> bytes:
    ident = msg.arbitration_id | (0x80000000 if msg.is_extended_id else 0)
    t_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
    return _SERIAL_CAN_HEAD.pack(0xAA, t_ms, len(msg.data), ident) + bytes(msg.data) + b"\xbb"


class SerialCanPty(_AdapterPty):
    """A CAN-over-serial adapter on a pseudo-terminal with the device behind it: the binary
    frames of python-can's ``serial`` interface (``0xAA``, timestamp ms uint32, DLC, id
    uint32 (bit 31: extended), data, ``0xBB``), which ``can.Bus(interface="serial",
    channel=port)`` opens. python-can reads them a field at a time (six reads a frame), where
    its ``slcan`` interface reads a byte at a time (22 for an 8-byte frame)."""

    name = "serial-can-pty"

    def _take(self, buf: bytes, seen_s: float) -> bytes:
        while len(buf) >= _SERIAL_CAN_HEAD.size + 1:
            if buf[0] != 0xAA:
                buf = buf[1:]  # out of step: find the next start
                continue
            _, _, dlc, ident = _SERIAL_CAN_HEAD.unpack_from(buf)
            end = _SERIAL_CAN_HEAD.size + min(dlc, 8)
            if len(buf) < end + 1:
                break
            data, buf = buf[_SERIAL_CAN_HEAD.size:end], buf[end + 1:]
            msg = can.Message(arbitration_id=ident & 0x1FFFFFFF, is_extended_id=bool(ident & 0x80000000), data=data)
            self.device.serve(msg, seen_s, lambda reply: self._send(_serial_can_frame(reply)))
        return buf
