"""The serial backend's binary framing (``serial.protocol = "binary"``): fixed-size frames with a CRC.

Every frame, in either direction (integers little-endian):

======  ====  ==========================================================================
offset  size  field
======  ====  ==========================================================================
0       1     ``0xA5``, the start of a frame
1       1     type: an ASCII letter, upper case from the host, lower case from the device
2       1     sequence number, uint8: the host's, +1 a request; a reply echoes it
3       n     payload, of the type's fixed size ``n``
3 + n   2     CRC-16/CCITT-FALSE of bytes 0 .. 2 + n (polynomial 0x1021, initial value
              0xFFFF, no reflection, no final XOR; ``binascii.crc_hqx(data, 0xFFFF)``)
======  ====  ==========================================================================

=========  ====  =======  ======================================================  ====
frame      type  payload  payload fields                                          size
=========  ====  =======  ======================================================  ====
identify   ``I`` 0                                                                5
read       ``R`` 0                                                                5
out        ``O`` 3        valve, int16 counts; pump, uint8 (0 off, 1 on)           8
safe       ``S`` 3        as ``O``; the device also remembers them for its watchdog 8
identity   ``i`` 32       the device's identity, ASCII, NUL-padded                 37
sample     ``v`` 17       device time, uint32 us (mod 2**32); the six inputs,      22
                          uint16 counts each (INPUT_CHANNELS order); status,
                          uint8 (0 = healthy)
ack        ``k`` 0                                                                5
error      ``e`` 1        code, uint8: 1 bad CRC, 2 unknown type, 3 bad argument,  6
                          4 device fault
=========  ====  =======  ======================================================  ====

``I`` is answered by ``i``, ``R`` by ``v``, ``O`` and ``S`` by ``k``; any of them by ``e``.
Counts scale as the CAN frames' do (:mod:`drivers.counts`: ``input_min_V``, ``input_max_V``,
``valve_full_scale_V``). A tick is ``R`` + ``v`` + ``O`` (or ``S``) + ``k``: 40 bytes, 400 bits
on an 8N1 line, 200 us at 2 Mbaud (the ASCII lines of the same tick: up to 104 bytes).

Example: ``R`` with sequence number 7 is ``A5 52 07 CA 82`` (its CRC is 0x82CA); docs/drivers.md
has a whole tick byte by byte.
"""
from __future__ import annotations

import binascii
import os
import select
import struct
import time
from typing import Any

import numpy as np

from drivers.errors import DeviceError, DeviceTimeoutError, ProtocolError

START = 0xA5
IDENTIFY, READ, OUT, SAFE = b"I", b"R", b"O", b"S"
IDENTITY, SAMPLE, ACK, ERROR = b"i", b"v", b"k", b"e"
#: Payload bytes of every frame type.
PAYLOAD = {IDENTIFY: 0, READ: 0, OUT: 3, SAFE: 3, IDENTITY: 32, SAMPLE: 17, ACK: 0, ERROR: 1}
#: What the device answers each request with (besides ``e``).
REPLY = {IDENTIFY: IDENTITY, READ: SAMPLE, OUT: ACK, SAFE: ACK}
HEADER_BYTES = 3
CRC_BYTES = 2
ID_BYTES = 32
SAMPLE_FIELDS = struct.Struct("<I6HB")
OUTPUT_FIELDS = struct.Struct("<hB")
ERROR_CODES = {1: "bad CRC", 2: "unknown type", 3: "bad argument", 4: "device fault"}
_NAMES = {IDENTIFY: "I (identify)", READ: "R (read)", OUT: "O (out)", SAFE: "S (safe)"}


def frame_bytes(kind: bytes) -> int:
    """Bytes of a frame of type ``kind``."""
    return HEADER_BYTES + PAYLOAD[kind] + CRC_BYTES


#: Bytes of one tick on the line: read and sample, out (or safe) and ack.
TICK_BYTES = (("R (read)", frame_bytes(READ)), ("v (sample)", frame_bytes(SAMPLE)),
              ("O (out)", frame_bytes(OUT)), ("k (ack)", frame_bytes(ACK)))


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (its check value: 0x29B1 for b"123456789")."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode(kind: bytes, seq: int, payload: bytes = b"") -> bytes:
    """One frame: start, type, sequence number, payload, CRC."""
    if len(payload) != PAYLOAD[kind]:
        raise ValueError(f"frame {kind!r} takes {PAYLOAD[kind]} payload bytes, got {len(payload)}")
    head = bytes((START, kind[0], seq & 0xFF)) + payload
    return head + crc16(head).to_bytes(2, "little")


def crc_ok(frame: bytes) -> bool:
    """Whether a whole frame's last two bytes are the CRC of the others."""
    return len(frame) >= HEADER_BYTES + CRC_BYTES and crc16(frame[:-2]) == int.from_bytes(frame[-2:], "little")


class _Port:
    """The frames' bytes on an open pyserial port: straight on the file descriptor of a POSIX
    port (a select and a read per chunk: a few microseconds a frame, where pyserial's read and
    write cost tens), else through pyserial. A reply's ``timeout_s`` is for the whole frame."""

    def __init__(self, ser: Any, timeout_s: float, write_timeout_s: float) -> None:
        self._ser = ser
        fd = getattr(ser, "fd", None)
        self._fd = fd if isinstance(fd, int) and type(ser).__module__ == "serial.serialposix" else None
        self._timeout_s = timeout_s
        self._write_timeout_s = write_timeout_s

    def send(self, data: bytes, what: str, port: str) -> None:
        self._ser.reset_input_buffer()  # a late frame of a request that timed out must not pass for its reply
        fd = self._fd
        if fd is None:
            self._ser.write(data)
            return
        deadline = time.perf_counter() + self._write_timeout_s
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                pass
            if view and not select.select([], [fd], [], max(0.0, deadline - time.perf_counter()))[1]:
                raise DeviceTimeoutError(f"writing {what} to {port!r} timed out after write_timeout_s="
                                         f"{self._write_timeout_s} s")

    def receive(self, n: int, deadline: float) -> bytes:
        """Up to ``n`` bytes, fewer when ``deadline`` (perf counter, s) passes first."""
        fd = self._fd
        if fd is None:
            return self._ser.read(n)
        got = b""
        while len(got) < n:
            left = deadline - time.perf_counter()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                break
            chunk = os.read(fd, n - len(got))  # no further: the next frame's bytes stay queued
            if not chunk:
                raise OSError("the port was closed")
            got += chunk
        return got


class BinaryLink:
    """The host's side of the binary framing on an open pyserial port (its errors: timeouts,
    garbled or refused replies; the port's own failures are the caller's to name)."""

    protocol = "binary"

    def __init__(self, ser: Any, port: str, timeout_s: float, counts: Any, write_timeout_s: float = 0.05) -> None:
        self._io = _Port(ser, timeout_s, write_timeout_s)
        self._port = port
        self._timeout_s = timeout_s
        self._counts = counts
        self._seq = 0

    def identify(self) -> str:
        payload = self._transact(IDENTIFY, b"")
        return payload.rstrip(b"\0").decode("ascii", "replace")

    def read(self) -> tuple[int, int, np.ndarray]:
        """One sample: the device time (us), its status flags and the six inputs' volts."""
        fields = SAMPLE_FIELDS.unpack(self._transact(READ, b""))
        return fields[0], fields[7], self._counts.input_volts(fields[1:7])

    def output(self, valve_V: float, pump_on: bool, safe: bool = False) -> None:
        self._transact(SAFE if safe else OUT, OUTPUT_FIELDS.pack(self._counts.valve_count(valve_V), 1 if pump_on else 0))

    def _transact(self, kind: bytes, payload: bytes) -> bytes:
        self._seq = seq = (self._seq + 1) & 0xFF
        what = _NAMES[kind]
        self._io.send(encode(kind, seq, payload), what, self._port)
        deadline = time.perf_counter() + self._timeout_s
        # A reply of an earlier sequence number (late) is skipped; a few at most can be queued.
        for _ in range(4):
            reply, body = self._reply(what, deadline)
            if body[2] == seq:
                break
        else:
            raise ProtocolError(f"no reply to {what} from {self._port!r} carries its sequence number {seq}")
        if reply == ERROR:
            code = body[3]
            raise DeviceError(f"device on {self._port!r} rejected {what}: {ERROR_CODES.get(code, 'code')} "
                              f"(error {code})")
        if reply != REPLY[kind]:
            raise ProtocolError(f"garbled reply to {what} from {self._port!r}: a {reply!r} frame "
                                f"(expected {REPLY[kind]!r})")
        return body[HEADER_BYTES:-CRC_BYTES]

    def _reply(self, what: str, deadline: float) -> tuple[bytes, bytes]:
        head = self._io.receive(HEADER_BYTES, deadline)
        if len(head) < HEADER_BYTES:
            raise self._timeout(what, head)
        kind = head[1:2]
        if head[0] != START or kind not in PAYLOAD or kind.isupper():
            raise ProtocolError(f"garbled reply to {what} from {self._port!r}: {head.hex(' ')} "
                                f"(expected a frame starting A5 and a reply type)")
        body = head + self._io.receive(PAYLOAD[kind] + CRC_BYTES, deadline)
        if len(body) < frame_bytes(kind):
            raise self._timeout(what, body)
        if not crc_ok(body):
            raise ProtocolError(f"garbled reply to {what} from {self._port!r}: CRC mismatch in {body.hex(' ')}")
        return kind, body

    def _timeout(self, what: str, got: bytes) -> DeviceTimeoutError:
        if not got:
            return DeviceTimeoutError(f"no reply to {what} from {self._port!r} within timeout_s="
                                      f"{self._timeout_s} s (device silent or disconnected?)")
        return DeviceTimeoutError(f"incomplete reply to {what} from {self._port!r} within timeout_s="
                                  f"{self._timeout_s} s: {got.hex(' ')}")
