"""The serial backend's ASCII line protocol (``serial.protocol = "ascii"``), for bring-up by hand.

One request line and one reply line, ``\\n``-terminated, numbers in plain decimal (``.`` as
decimal separator), fields separated by one space; the host waits for the reply before the
next request.

============================  ==========================================  ==============================
request                       reply                                       meaning
============================  ==========================================  ==============================
``ID``                        ``ID <text>``                               identify (sent once at open)
``READ``                      ``V <t_us> <v1> <v2> <v3> <v4> <v5> <v6>``  sample every input channel
``OUT <valve_V> <0|1>``       ``OK``                                      drive valve voltage and pump
``SAFE <valve_V> <0|1>``      ``OK``                                      go to (and remember) safe state
(anything, on failure)        ``ERR <message>``                           device-side error
============================  ==========================================  ==============================

``<t_us>`` is the device's own sample time in microseconds; ``v1..v6`` the raw volts of the
input channels in :data:`drivers.base.INPUT_CHANNELS` order, ``%.6f``. A tick (``READ``, the
``V`` line, ``OUT``, ``OK``) is about 90 bytes; its line budget counts the longest lines of
volts under 100 V in magnitude and a device time of up to 10 digits (2.8 h): 104 bytes.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from drivers.base import INPUT_CHANNELS
from drivers.errors import DeviceError, DeviceTimeoutError, ProtocolError

# Longest reply line the protocol produces, with margin: 6 voltages and a time.
MAX_LINE_BYTES = 256
#: The longest lines of one tick: READ, the V line, OUT (or SAFE), OK.
TICK_BYTES = (("READ", len("READ\n")), ("V line", len("V " + "9" * 10 + " -10.000000" * 6 + "\n")),
              ("OUT", len("OUT -10.000000 1\n")), ("OK", len("OK\n")))


class AsciiLink:
    """The host's side of the line protocol on an open pyserial port (its errors: timeouts,
    garbled or refused replies; the port's own failures are the caller's to name)."""

    protocol = "ascii"

    def __init__(self, ser: Any, port: str, timeout_s: float) -> None:
        self._ser = ser
        self._port = port
        self._timeout_s = timeout_s

    def identify(self) -> str:
        reply = self._transact("ID")
        if not reply.startswith("ID"):
            raise ProtocolError(self._garbled("ID", reply, "'ID <text>'"))
        return reply[2:].strip()

    def read(self) -> tuple[int, int, np.ndarray]:
        """One sample: the device time (us), status 0 (the lines carry none) and the volts."""
        reply = self._transact("READ")
        fields = reply.split(" ")
        if len(fields) != 2 + len(INPUT_CHANNELS) or fields[0] != "V":
            raise ProtocolError(self._garbled("READ", reply, "'V <t_us> <6 volts>'"))
        try:
            t_us = int(fields[1])
            volts = np.array([float(x) for x in fields[2:]], dtype=float)
        except ValueError as exc:
            raise ProtocolError(self._garbled("READ", reply, "'V <t_us> <6 volts>'")) from exc
        if not np.all(np.isfinite(volts)):
            raise ProtocolError(self._garbled("READ", reply, "finite volts"))
        return t_us, 0, volts

    def output(self, valve_V: float, pump_on: bool, safe: bool = False) -> None:
        request = f"{'SAFE' if safe else 'OUT'} {valve_V:.6f} {int(bool(pump_on))}"
        reply = self._transact(request)
        if reply != "OK":
            raise ProtocolError(self._garbled(request.split(" ")[0], reply, "'OK'"))

    def _transact(self, request: str) -> str:
        """Send one request line, return the reply line without its terminator."""
        ser = self._ser
        # Drop anything stale (a late reply to a request that timed out) so replies never shift by one.
        ser.reset_input_buffer()
        ser.write(request.encode("ascii") + b"\n")
        raw = ser.read_until(b"\n", MAX_LINE_BYTES)
        keyword = request.split(" ")[0]
        if not raw:
            raise DeviceTimeoutError(
                f"no reply to {keyword!r} from {self._port!r} within timeout_s="
                f"{self._timeout_s} s (device silent or disconnected?)"
            )
        if not raw.endswith(b"\n"):
            if len(raw) >= MAX_LINE_BYTES:
                raise ProtocolError(
                    f"reply to {keyword!r} from {self._port!r} exceeds {MAX_LINE_BYTES} "
                    f"bytes without a line end: {raw[:40]!r}..."
                )
            raise DeviceTimeoutError(
                f"incomplete reply to {keyword!r} from {self._port!r} within timeout_s="
                f"{self._timeout_s} s: {raw!r}"
            )
        try:
            reply = raw.decode("ascii").strip()
        except UnicodeDecodeError as exc:
            raise ProtocolError(self._garbled(keyword, repr(raw), "ASCII")) from exc
        if reply.startswith("ERR"):
            raise DeviceError(
                f"device on {self._port!r} rejected {keyword!r}: {reply[3:].strip() or '(no message)'}"
            )
        return reply

    def _garbled(self, keyword: str, reply: str, expected: str) -> str:
        shown = reply if len(reply) <= 80 else reply[:80] + "..."
        return f"garbled reply to {keyword!r} from {self._port!r}: {shown!r} (expected {expected})"
