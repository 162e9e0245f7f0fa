"""The serial backend's line protocol served on a pseudo-terminal by an emulated device.

It serves the protocol documented in :mod:`drivers.backends.serial` on the master side of
a pty, so the backend talks to it through a real terminal device exactly as it would to a
USB-serial box. What it reads and drives is its :class:`~drivers.emulators.signals.Signals`:
fixed voltages (tests) or the simulated rig (``rigctl emulate serial``)::

    emu = SerialEmulator.start()       # opens a pty and serves it in a thread
    port = emu.port                    # e.g. "/dev/pts/7"
    ...
    emu.stop()

Fault injection (``emu.mode``): ``"normal"``, ``"silent"`` (never answers),
``"garbled"`` (answers noise), ``"partial"`` (answers half a line without a line
end), ``"error"`` (answers ``ERR ...``).
"""
from __future__ import annotations

import os
import select
import sys
import threading
import time
import tty

import numpy as np

from drivers.emulators.signals import FixedSignals, Signals

N_INPUTS = 6


class SerialEmulator:
    """Serves the rig protocol on a pty master file descriptor in a thread.

    Args:
        signals: what ``READ`` reports and ``OUT``/``SAFE`` drive (default: fixed voltages).
        watchdog_s: with no request for this long, drive the outputs of the last ``SAFE``
            (a device-side watchdog, as the protocol intends), s; None: none.

    Attributes:
        volts: the six input voltages ``READ`` reports, V (fixed signals only; set them freely).
        valve_V, pump_on: the last outputs written (``OUT`` or ``SAFE``).
        safe: ``(valve_V, pump_on)`` remembered from the last ``SAFE``.
        log: every request line received, in order.
        mode: fault injection, see the module docstring.
    """

    def __init__(self, master_fd: int, slave_fd: int, device_id: str = "rigctl-emulator 1.0",
                 signals: Signals | None = None, watchdog_s: float | None = None) -> None:
        self._master = master_fd
        self._slave = slave_fd
        self.port = os.ttyname(slave_fd)
        self.device_id = device_id
        self.signals: Signals = signals if signals is not None else FixedSignals()
        self.watchdog_s = watchdog_s
        self.watchdog_trips = 0
        self._last_request = time.monotonic()
        self.valve_V = float("nan")
        self.pump_on = False
        self.safe: tuple[float, bool] | None = None
        self.log: list[str] = []
        self.mode = "normal"
        self._t0 = time.monotonic_ns()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="serial-emulator", daemon=True)
        self._lock = threading.Lock()

    @property
    def volts(self) -> np.ndarray:
        """The fixed input voltages ``READ`` reports, V (fixed signals only)."""
        return self.signals.values  # type: ignore[attr-defined]

    @volts.setter
    def volts(self, value: np.ndarray) -> None:
        self.signals.values = np.asarray(value, dtype=float)  # type: ignore[attr-defined]

    @classmethod
    def start(cls, device_id: str = "rigctl-emulator 1.0", signals: Signals | None = None,
              watchdog_s: float | None = None) -> "SerialEmulator":
        """Open a pty pair (raw mode) and serve its master side in a daemon thread."""
        master, slave = os.openpty()
        # Raw on both sides: no echo, no line editing, no CR/LF translation.
        tty.setraw(slave)
        tty.setraw(master)
        emu = cls(master, slave, device_id, signals, watchdog_s)
        emu._thread.start()
        return emu

    def stop(self) -> None:
        """Stop serving and close both sides of the pty."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "SerialEmulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- serving ----------------------------------------------------------
    def _serve(self) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                self._watchdog()
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:  # the other side went away
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                reply = self.handle(line.decode("ascii", "replace").strip())
                if reply is not None:
                    os.write(self._master, reply)

    def _watchdog(self) -> None:
        """No request for watchdog_s: the outputs of the last SAFE (once per silence)."""
        if self.watchdog_s is None or self.safe is None:
            return
        if time.monotonic() - self._last_request > self.watchdog_s and (self.valve_V, self.pump_on) != self.safe:
            self.valve_V, self.pump_on = self.safe
            self.signals.drive(*self.safe)
            self.watchdog_trips += 1

    def handle(self, line: str) -> bytes | None:
        """The reply (bytes, with terminator) to one request line; ``None`` for silence."""
        with self._lock:
            self.log.append(line)
            mode = self.mode
            self._last_request = time.monotonic()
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
            t_us = (time.monotonic_ns() - self._t0) // 1000
            vs = " ".join(f"{v:.6f}" for v in self.signals.volts())
            return f"V {t_us} {vs}\n".encode()
        if kw in ("OUT", "SAFE") and len(parts) == 3:
            try:
                valve = float(parts[1])
                pump = {"0": False, "1": True}[parts[2]]
            except (ValueError, KeyError):
                return f"ERR bad arguments to {kw}\n".encode()
            self.valve_V, self.pump_on = valve, pump
            self.signals.drive(valve, pump)
            if kw == "SAFE":
                self.safe = (valve, pump)
            return b"OK\n"
        return f"ERR unknown request {line[:20]!r}\n".encode()
