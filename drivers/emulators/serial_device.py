"""The serial backend's protocols served on a pseudo-terminal by an emulated device, at the line's pace.

It serves both protocols of :mod:`drivers.backends.serial` (the binary frames of
:mod:`drivers.backends.serial_binary`, told apart by their start byte 0xA5, and the ASCII
lines of :mod:`drivers.backends.serial_ascii`) on the master side of a pty, so the backend
talks to it through a real terminal device exactly as it would to a USB-serial box. With a
``baudrate`` every request is acted on once its last byte would have arrived and every reply
is released when its last byte would have (:mod:`drivers.emulators.pacing`, 10 bits a byte),
not before ``reply_latency_s`` after its request (the device's and adapter's turnaround), so
a session meets the line's timing. What it reads and drives is its
:class:`~drivers.emulators.signals.Signals`: fixed voltages (tests) or the simulated rig
(``rigctl emulate serial``)::

    emu = SerialEmulator.start(baudrate=2_000_000)   # opens a pty and serves it in a thread
    port = emu.port                                   # e.g. "/dev/pts/7"
    ...
    emu.stop()

Fault injection (``emu.mode``): ``"normal"``, ``"silent"`` (never answers),
``"garbled"`` (answers noise), ``"partial"`` (answers half a reply), ``"error"`` (refuses:
``ERR ...`` or an ``e`` frame, code 4).
"""
from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from drivers.backends import serial_binary as sb
from drivers.counts import CountScalingConfig
from drivers.emulators.pacing import Wire, wait_until
from drivers.emulators.pty import PtyServer, open_raw_pty
from drivers.emulators.signals import FixedSignals, Signals
from drivers.line_budget import serial_bits

N_INPUTS = 6
_REQUESTS = (sb.IDENTIFY, sb.READ, sb.OUT, sb.SAFE)


class SerialEmulator(PtyServer):
    """Serves the rig protocols on a pty master file descriptor in a thread.

    Args:
        signals: what a read reports and the outputs drive (default: fixed voltages).
        watchdog_s: with no request for this long, drive the outputs of the last safe-state
            request (a device-side watchdog, as the protocols intend), s; None: none.
        baudrate: the emulated line's rate, bit/s (8N1); None: bytes at memory speed.
        scaling: the binary frames' count scaling (default: 0..10 V inputs, 10 V valve).
        reply_latency_s: a reply starts no sooner than this after its request arrived, s.
        priority: SCHED_FIFO priority of the serving thread where the system allows it
            (:func:`~drivers.emulators.pacing.device_priority`); None: the system's default.

    Attributes:
        volts: the six input voltages a read reports, V (fixed signals only; set them freely).
        valve_V, pump_on: the last outputs written (out or safe).
        safe: ``(valve_V, pump_on)`` remembered from the last safe-state request.
        log: the last 10 000 requests received, in order (ASCII: the line; binary: its type
            letter, and the valve count and pump of ``O`` and ``S``).
        mode: fault injection, see the module docstring.
    """

    name = "serial-emulator"

    def __init__(self, master_fd: int, slave_fd: int, device_id: str = "rigctl-emulator 1.0",
                 signals: Signals | None = None, watchdog_s: float | None = None,
                 baudrate: float | None = None, scaling: CountScalingConfig | None = None,
                 reply_latency_s: float = 0.0, priority: int | None = None) -> None:
        super().__init__(master_fd, slave_fd, priority)
        self.device_id = device_id
        self.signals: Signals = signals if signals is not None else FixedSignals()
        self.watchdog_s = watchdog_s
        self.watchdog_trips = 0
        self.baudrate = baudrate
        self.scaling = scaling or CountScalingConfig()
        self.reply_latency_s = float(reply_latency_s)
        self.to_device = Wire(baudrate)
        self.to_host = Wire(baudrate)
        self._last_request = time.monotonic()
        self.valve_V = float("nan")
        self.pump_on = False
        self.safe: tuple[float, bool] | None = None
        self.log: deque[str] = deque(maxlen=10_000)
        self.mode = "normal"
        self._t0 = time.monotonic_ns()
        self._lock = threading.Lock()

    @property
    def volts(self) -> np.ndarray:
        """The fixed input voltages a read reports, V (fixed signals only)."""
        return self.signals.values  # type: ignore[attr-defined]

    @volts.setter
    def volts(self, value: np.ndarray) -> None:
        self.signals.values = np.asarray(value, dtype=float)  # type: ignore[attr-defined]

    @classmethod
    def start(cls, device_id: str = "rigctl-emulator 1.0", signals: Signals | None = None,
              watchdog_s: float | None = None, baudrate: float | None = None,
              scaling: CountScalingConfig | None = None, reply_latency_s: float = 0.0,
              priority: int | None = None) -> "SerialEmulator":
        """Open a pty pair (raw mode) and serve its master side in a daemon thread."""
        master, slave = open_raw_pty()
        emu = cls(master, slave, device_id, signals, watchdog_s, baudrate, scaling, reply_latency_s, priority)
        emu.serve_in_thread()
        return emu

    def __enter__(self) -> "SerialEmulator":
        return self

    # --- serving ----------------------------------------------------------
    def _take(self, buf: bytes, seen_s: float) -> bytes:
        while buf:
            request, buf = _split(buf)
            if request is None:
                break
            if not request:
                continue  # an empty line
            # The device acts once the request's last byte is in, and its reply is on the
            # host's side once the reply's last byte would be.
            arrived = self.to_device.arrival(serial_bits(len(request)), seen_s)
            wait_until(arrived)
            reply = self.handle_frame(request) if request[0] == sb.START else \
                self.handle(request.decode("ascii", "replace").strip())
            if reply is not None:
                wait_until(self.to_host.arrival(serial_bits(len(reply)), arrived + self.reply_latency_s))
                self._send(reply)
        return buf

    def _idle(self) -> None:
        """No request for watchdog_s: the outputs of the last SAFE (once per silence)."""
        if self.watchdog_s is None or self.safe is None:
            return
        if time.monotonic() - self._last_request > self.watchdog_s and (self.valve_V, self.pump_on) != self.safe:
            self.valve_V, self.pump_on = self.safe
            self.signals.drive(*self.safe)
            self.watchdog_trips += 1

    def _received(self, entry: str) -> str:
        with self._lock:
            self.log.append(entry)
            self._last_request = time.monotonic()
            return self.mode

    def _drive(self, valve: float, pump: bool, safe: bool) -> None:
        self.valve_V, self.pump_on = valve, pump
        self.signals.drive(valve, pump)
        if safe:
            self.safe = (valve, pump)

    def _device_time_us(self) -> int:
        return (time.monotonic_ns() - self._t0) // 1000

    def handle(self, line: str) -> bytes | None:
        """The reply (bytes, with terminator) to one ASCII request line; ``None`` for silence."""
        mode = self._received(line)
        if mode == "silent":
            return None
        if mode == "garbled":
            return b"\x15Zq#\xff!\n"
        if mode == "partial":
            return b"V 12"
        if mode == "error":
            return b"ERR overtemperature\n"
        parts = line.split(" ")
        kw = parts[0]
        if kw == "ID" and len(parts) == 1:
            return f"ID {self.device_id}\n".encode()
        if kw == "READ" and len(parts) == 1:
            vs = " ".join(f"{v:.6f}" for v in self.signals.volts())
            return f"V {self._device_time_us()} {vs}\n".encode()
        if kw in ("OUT", "SAFE") and len(parts) == 3:
            try:
                valve = float(parts[1])
                pump = {"0": False, "1": True}[parts[2]]
            except (ValueError, KeyError):
                return f"ERR bad arguments to {kw}\n".encode()
            self._drive(valve, pump, kw == "SAFE")
            return b"OK\n"
        return f"ERR unknown request {line[:20]!r}\n".encode()

    def handle_frame(self, frame: bytes) -> bytes | None:
        """The reply frame to one binary request frame; ``None`` for silence."""
        kind, seq = frame[1:2], frame[2]
        entry = kind.decode("ascii", "replace")
        if kind in (sb.OUT, sb.SAFE) and len(frame) == sb.frame_bytes(kind):
            count, pump = sb.OUTPUT_FIELDS.unpack_from(frame, sb.HEADER_BYTES)
            entry += f" {count} {pump}"
        mode = self._received(entry)
        if mode == "silent":
            return None
        if mode == "garbled":
            return b"\x15Zq#\xff!\x00\x07"
        if mode == "error":
            return sb.encode(sb.ERROR, seq, b"\x04")
        if kind not in _REQUESTS:
            return sb.encode(sb.ERROR, seq, b"\x02")
        if not sb.crc_ok(frame):
            return sb.encode(sb.ERROR, seq, b"\x01")
        if kind == sb.IDENTIFY:
            reply = sb.encode(sb.IDENTITY, seq, self.device_id.encode("ascii", "replace")[:sb.ID_BYTES]
                              .ljust(sb.ID_BYTES, b"\0"))
        elif kind == sb.READ:
            counts = self.scaling.input_counts(self.signals.volts())
            reply = sb.encode(sb.SAMPLE, seq, sb.SAMPLE_FIELDS.pack(self._device_time_us() & 0xFFFFFFFF, *counts, 0))
        else:
            count, pump = sb.OUTPUT_FIELDS.unpack_from(frame, sb.HEADER_BYTES)
            if pump not in (0, 1):
                return sb.encode(sb.ERROR, seq, b"\x03")
            self._drive(self.scaling.valve_volts(count), bool(pump), kind == sb.SAFE)
            reply = sb.encode(sb.ACK, seq)
        return reply[:len(reply) // 2] if mode == "partial" else reply


def _split(buf: bytes) -> tuple[bytes | None, bytes]:
    """The first whole request in ``buf`` (a binary frame or an ASCII line) and the rest;
    ``(None, buf)`` while it is incomplete. A binary frame of an unknown type is taken whole
    as its header (the device answers an error) and the rest dropped: it cannot be resynced."""
    if buf[0] == sb.START:
        if len(buf) < sb.HEADER_BYTES:
            return None, buf
        kind = buf[1:2]
        if kind not in _REQUESTS:
            return buf[:sb.HEADER_BYTES], b""
        n = sb.frame_bytes(kind)
        return (buf[:n], buf[n:]) if len(buf) >= n else (None, buf)
    if b"\n" not in buf:
        return (None, buf) if len(buf) < 4096 else (None, b"")
    line, rest = buf.split(b"\n", 1)
    return line, rest
