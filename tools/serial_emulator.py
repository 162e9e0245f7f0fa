"""Emulated rig device speaking the serial backend's line protocol on a pseudo-terminal.

Bring-up helper and test fixture: it serves the protocol documented in
:mod:`drivers.backends.serial` on the master side of a pty, so the backend talks
to it through a real terminal device exactly as it would to a USB-serial box.

Run it by hand::

    python tools/serial_emulator.py    # prints the port, e.g. /dev/pts/7

and point the ``serial`` backend's ``port`` key at the printed path.

From Python (tests)::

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

N_INPUTS = 6


class SerialEmulator:
    """Serves the rig protocol on a pty master file descriptor in a thread.

    Attributes:
        volts: the six input voltages ``READ`` reports, V (set them freely).
        valve_V, pump_on: the last outputs written (``OUT`` or ``SAFE``).
        safe: ``(valve_V, pump_on)`` remembered from the last ``SAFE``.
        log: every request line received, in order.
        mode: fault injection, see the module docstring.
    """

    def __init__(self, master_fd: int, slave_fd: int, device_id: str = "rigctl-emulator 1.0") -> None:
        self._master = master_fd
        self._slave = slave_fd
        self.port = os.ttyname(slave_fd)
        self.device_id = device_id
        self.volts = np.array([1.0, 2.0, 3.0, 4.0, 2.5, 2.3])
        self.valve_V = float("nan")
        self.pump_on = False
        self.safe: tuple[float, bool] | None = None
        self.log: list[str] = []
        self.mode = "normal"
        self._t0 = time.monotonic_ns()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="serial-emulator", daemon=True)
        self._lock = threading.Lock()

    @classmethod
    def start(cls, device_id: str = "rigctl-emulator 1.0") -> "SerialEmulator":
        """Open a pty pair (raw mode) and serve its master side in a daemon thread."""
        master, slave = os.openpty()
        # Raw on both sides: no echo, no line editing, no CR/LF translation.
        tty.setraw(slave)
        tty.setraw(master)
        emu = cls(master, slave, device_id)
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

    def handle(self, line: str) -> bytes | None:
        """The reply (bytes, with terminator) to one request line; ``None`` for silence."""
        with self._lock:
            self.log.append(line)
            mode = self.mode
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
            vs = " ".join(f"{v:.6f}" for v in self.volts)
            return f"V {t_us} {vs}\n".encode()
        if kw in ("OUT", "SAFE") and len(parts) == 3:
            try:
                valve = float(parts[1])
                pump = {"0": False, "1": True}[parts[2]]
            except (ValueError, KeyError):
                return f"ERR bad arguments to {kw}\n".encode()
            self.valve_V, self.pump_on = valve, pump
            if kw == "SAFE":
                self.safe = (valve, pump)
            return b"OK\n"
        return f"ERR unknown request {line[:20]!r}\n".encode()


def main() -> int:
    """Serve the protocol on a new pty until Ctrl-C; print the port to connect to."""
    emu = SerialEmulator.start()
    print(f"rig emulator serving on {emu.port} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
