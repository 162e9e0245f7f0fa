"""A line's budget: the bits one tick puts on the wire, and the highest loop rate the line carries.

Every tick of a serial or CAN rig is a fixed exchange of messages (a read and its reply, a
command and its acknowledgement): so many bits on the line, one after another, each tick.
A request waits for its reply, so the line's time is latency inside the tick, not only
throughput: a tick takes ``bits_per_tick / line_rate_bps`` on the wire, plus, for each reply,
the time the device and the adapter take to start answering (``reply_latency_s``: the
backend's key of that name, 0 by default; a USB adapter's is its polling interval, docs/
drivers.md). The rest of the period holds the tick's own computation and the operating
system's wake-up, so a backend allows a tick at most ``utilisation`` of the period (its
``line_utilisation`` key, 0.5 by default) and a session refuses a loop rate above
``utilisation / tick_time_s`` before the rig opens.

Serial: 10 bits a byte (start bit, 8 data bits, stop bit: 8N1). CAN 2.0 (classic) data
frames with the worst-case bit stuffing and the 3-bit inter-frame space, as Davis, Burns,
Bril and Lukkien count them ("Controller Area Network (CAN) schedulability analysis",
Real-Time Systems 35, 2007): ``g + 8 s + 13 + floor((g + 8 s - 1) / 4)`` bits for ``s``
data bytes, ``g`` = 34 (11-bit identifier) or 54 (29-bit); :func:`can_frame_bits` counts
one frame's actual bits (its own stuffing), which an emulated bus takes as its time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: Bits on a serial line per byte: start, 8 data, stop (8N1).
SERIAL_BITS_PER_BYTE = 10
#: The share of a line a tick may take unless a backend's configuration says otherwise.
DEFAULT_UTILISATION = 0.5


@dataclass(frozen=True)
class LineBudget:
    """What one tick takes of a line.

    Attributes:
        line: what the line is ("serial line", "CAN bus").
        protocol: how the tick's messages are framed ("binary", "ascii", "CAN 2.0A").
        line_rate_bps: the line's rate, bit/s; ``rate_key`` names its configuration key.
        messages: ``(name, bits)`` of each message of one tick, in order on the wire.
        utilisation: the share of the line a tick may take (0..1]; ``utilisation_key`` names it.
        unit: how ``size`` counts a message ("bytes" on a serial line, "bits" on CAN).
        remedy: what else makes a faster loop fit (besides a lower loop rate).
        replies: how many of a tick's messages a request waits for (each costs ``reply_latency_s``).
        reply_latency_s: the device's and adapter's time to start a reply, s; ``latency_key`` names it.
    """

    line: str
    protocol: str
    line_rate_bps: float
    rate_key: str
    messages: tuple[tuple[str, int], ...]
    utilisation: float
    utilisation_key: str
    unit: str = "bits"
    remedy: str = ""
    replies: int = 0
    reply_latency_s: float = 0.0
    latency_key: str = ""

    @property
    def bits_per_tick(self) -> int:
        """Bits on the wire per tick."""
        return sum(bits for _, bits in self.messages)

    @property
    def size(self) -> str:
        """The tick's size as the line counts it: "40 bytes (400 bits)" or "430 bits"."""
        bits = self.bits_per_tick
        if self.unit == "bytes":
            return f"{bits // SERIAL_BITS_PER_BYTE} bytes ({bits} bits)"
        return f"{bits} bits"

    @property
    def wire_time_s(self) -> float:
        """How long one tick's messages take on the wire, s."""
        return self.bits_per_tick / self.line_rate_bps

    @property
    def tick_time_s(self) -> float:
        """How long one tick's exchange takes: the wire, and the replies' latency, s."""
        return self.wire_time_s + self.replies * self.reply_latency_s

    @property
    def highest_rate_hz(self) -> float:
        """The highest loop rate the line carries at :attr:`utilisation`, Hz."""
        return self.utilisation / self.tick_time_s

    def fraction(self, rate_hz: float) -> float:
        """The share of the period a loop at ``rate_hz`` spends on the line (may exceed 1)."""
        return self.tick_time_s * rate_hz

    @property
    def _latency(self) -> str:
        if not self.reply_latency_s:
            return ""
        return f" + {self.replies} replies x {self.latency_key} = {self.reply_latency_s * 1e6:g} us"

    def describe(self, rate_hz: float) -> str:
        """One line for ``rigctl check``: the tick's size, its share of the line, the highest rate."""
        return (f"{self.line}, {self.protocol}: {self.size} a tick at {self.rate_key} = {self.line_rate_bps:.0f} "
                f"bit/s ({self.wire_time_s * 1e6:.0f} us{self._latency}); {rate_hz:g} Hz spends "
                f"{self.fraction(rate_hz):.0%} of its period on the {self.line}, at most {self.utilisation:.0%} "
                f"({self.utilisation_key}): up to {_hz(self.highest_rate_hz)}")

    def refusal(self, rate_hz: float, rate_key: str = "loop.rate_hz") -> str | None:
        """Why the line cannot carry a loop at ``rate_hz`` (one line naming the keys), or None."""
        top = self.highest_rate_hz
        if rate_hz <= top * (1.0 + 1e-12):
            return None
        return (f"{rate_key} = {rate_hz:g} Hz is more than the {self.line} carries: {self.size} a tick "
                f"({self.protocol}) at {self.rate_key} = {self.line_rate_bps:.0f} bit/s{self._latency} take "
                f"{self.fraction(rate_hz):.0%} of the period, above {self.utilisation_key} = {self.utilisation:g}; "
                f"allowed: {rate_key} <= {_hz(top)}" + (f", or {self.remedy}" if self.remedy else ""))


def _hz(rate_hz: float) -> str:
    # Rounded down: the printed rate is one the line does carry.
    return f"{math.floor(rate_hz * 10.0) / 10.0:g} Hz"


def serial_bits(n_bytes: int) -> int:
    """Bits on an 8N1 serial line for ``n_bytes`` bytes."""
    return SERIAL_BITS_PER_BYTE * int(n_bytes)


def can_frame_bits_worst(n_data: int, extended: bool = False) -> int:
    """Bits of a CAN 2.0 data frame of ``n_data`` bytes on the bus, worst-case stuffing and
    the inter-frame space included (the formula of the module docstring)."""
    if not 0 <= n_data <= 8:
        raise ValueError(f"n_data={n_data}; allowed: 0..8 bytes (classic CAN)")
    g = 54 if extended else 34
    return g + 8 * n_data + 13 + (g + 8 * n_data - 1) // 4


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        top = ((crc >> 14) & 1) ^ b
        crc = (crc << 1) & 0x7FFF
        if top:
            crc ^= 0x4599
    return crc


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def can_frame_bits(arbitration_id: int, data: bytes, extended: bool = False) -> int:
    """Bits one CAN 2.0 data frame takes on the bus: its own stuff bits (a bit of the other
    level after five equal ones, from the start of frame to the end of the CRC), the CRC
    delimiter, acknowledgement, end of frame and the inter-frame space."""
    data = bytes(data)
    if len(data) > 8:
        raise ValueError(f"{len(data)} data bytes; allowed: 0..8 (classic CAN)")
    if extended:
        head = ([0] + _bits(arbitration_id >> 18, 11) + [1, 1] + _bits(arbitration_id & 0x3FFFF, 18)
                + [0, 0, 0])  # SOF, base id, SRR, IDE, extended id, RTR, r1, r0
    else:
        head = [0] + _bits(arbitration_id, 11) + [0, 0, 0]  # SOF, id, RTR, IDE, r0
    body = head + _bits(len(data), 4) + [b for byte in data for b in _bits(byte, 8)]
    body += _bits(_crc15(body), 15)
    stuffed = 0
    run_bit, run = body[0], 1
    for b in body[1:]:
        if b == run_bit:
            run += 1
        else:
            run_bit, run = b, 1
        if run == 5:
            stuffed += 1
            run_bit, run = 1 - run_bit, 1  # the stuff bit starts a run of its own
    return len(body) + stuffed + 1 + 2 + 7 + 3  # CRC delimiter, ACK slot and delimiter, EOF, IFS
