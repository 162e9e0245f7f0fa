"""The serial device emulator from the command line: ``python tools/serial_emulator.py [--baudrate N]``.

The emulator itself is :mod:`drivers.emulators.serial_device` (``SerialEmulator``, re-exported
here for the tests); this script serves fixed voltages (1, 2, 3, 4, 2.5, 2.3 V) in both
protocols (binary frames and ASCII lines) for wiring checks, the line paced at ``--baudrate``
(default none: at once). ``rigctl emulate serial`` serves the simulated rig instead, so that
a session against it controls the film model.
"""
from __future__ import annotations

import argparse
import sys
import time

from drivers.emulators.serial_device import SerialEmulator

__all__ = ["SerialEmulator"]


def main() -> int:
    """Serve the protocols on a new pty until Ctrl-C; print the port to connect to."""
    ap = argparse.ArgumentParser(description="the serial device with fixed voltages, on a pseudo-terminal")
    ap.add_argument("--baudrate", type=int, help="the emulated line's rate, bit/s (default: bytes at once)")
    args = ap.parse_args()
    emu = SerialEmulator.start(baudrate=args.baudrate)
    print(f"rig emulator (fixed voltages) serving on {emu.port} (Ctrl-C to stop); "
          "for the simulated rig: rigctl emulate serial", flush=True)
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
