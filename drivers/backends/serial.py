"""A rig behind a serial line (``serial`` backend), through pyserial.

The port is opened with :func:`serial.serial_for_url`, so a device path
(``/dev/ttyUSB0``, ``COM3``), ``loop://`` or ``socket://host:port`` all work.

Protocol: ASCII, one request line and one reply line, ``\\n``-terminated,
numbers in plain decimal (``.`` as decimal separator), fields separated by one
space. The host always waits for the reply before the next request.

============================  ==========================================  ==============================
request                       reply                                       meaning
============================  ==========================================  ==============================
``ID``                        ``ID <text>``                               identify (sent once at open)
``READ``                      ``V <t_us> <v1> <v2> <v3> <v4> <v5> <v6>``  sample every input channel
``OUT <valve_V> <0|1>``       ``OK``                                      drive valve voltage and pump
``SAFE <valve_V> <0|1>``      ``OK``                                      go to (and remember) safe state
(anything, on failure)        ``ERR <message>``                           device-side error
============================  ==========================================  ==============================

``<t_us>`` is the device's own sample time in microseconds (kept for
diagnostics as :attr:`SerialRig.last_device_time_us`; the sample's timestamp is
the loop clock at the request). ``v1..v6`` are the raw volts of the input
channels in :data:`drivers.base.INPUT_CHANNELS` order. ``SAFE`` carries the safe
outputs so the device can fall back to them by itself (e.g. on its own
watchdog); a device without a watchdog treats it like ``OUT``.

Errors: no reply within ``timeout_s`` raises :class:`DeviceTimeoutError`; a reply
that is not the one the protocol allows (wrong keyword, wrong field count,
unparsable number, non-ASCII, unterminated line) raises :class:`ProtocolError`;
``ERR`` raises :class:`DeviceError` with the device's message.

A device emulator serving this protocol on a pseudo-terminal is in
``tools/serial_emulator.py``.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np
from pydantic import ConfigDict, Field, field_validator

import serial  # optional library: a missing pyserial surfaces as BackendUnavailableError

from drivers.base import Clock, Command, INPUT_CHANNELS, RawSample, Rig, as_config
from drivers.channels import OutputSafetyConfig
from drivers.errors import DeviceError, DeviceTimeoutError, ProtocolError

log = logging.getLogger(__name__)

_BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600, 1000000, 2000000)
# Longest reply line the protocol produces, with margin: 6 voltages and a time.
_MAX_LINE_BYTES = 256


class SerialConfig(OutputSafetyConfig):
    """Configuration of the ``serial`` backend.

    Keys: ``port`` (device path or pyserial URL), ``baudrate`` (bit/s),
    ``timeout_s`` (reply timeout, s), ``write_timeout_s`` (s), ``check_id``
    (``ID`` handshake at open), ``expected_id_prefix`` (refuse a device whose
    ``ID`` text does not start with it; empty accepts any), plus the output
    safety keys of :class:`~drivers.channels.OutputSafetyConfig`.
    """

    model_config = ConfigDict(extra="forbid")

    port: str = "/dev/ttyUSB0"
    baudrate: int = 115200
    timeout_s: float = Field(default=0.05, gt=0.0, le=10.0)
    write_timeout_s: float = Field(default=0.05, gt=0.0, le=10.0)
    check_id: bool = True
    expected_id_prefix: str = ""

    @field_validator("baudrate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in _BAUDRATES:
            raise ValueError(f"baudrate={v} is not one of the allowed rates {list(_BAUDRATES)} bit/s")
        return v

    @field_validator("port")
    @classmethod
    def _port(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("port must name a device path or pyserial URL, got an empty string")
        return v


class SerialRig(Rig):
    """The rig behind a serial line speaking the protocol of this module."""

    name = "serial"
    Config = SerialConfig

    def __init__(self, config: SerialConfig | dict[str, Any] | None = None) -> None:
        config = as_config(SerialConfig, config)
        self.config = config
        self._ser: Any = None
        self._clock: Clock | None = None
        self.device_id: str | None = None
        #: Device sample time of the last ``READ`` reply, microseconds.
        self.last_device_time_us: int | None = None

    # --- lifecycle --------------------------------------------------------
    def open(self, clock: Clock) -> None:
        """Open the port, identify the device and drive it to the safe state."""
        cfg = self.config
        try:
            self._ser = serial.serial_for_url(
                cfg.port, baudrate=cfg.baudrate, timeout=cfg.timeout_s,
                write_timeout=cfg.write_timeout_s,
            )
        except (serial.SerialException, ValueError, OSError) as exc:
            raise DeviceError(f"cannot open serial port {cfg.port!r}: {exc}") from exc
        self._clock = clock
        try:
            if cfg.check_id:
                reply = self._transact("ID")
                if not reply.startswith("ID"):
                    raise ProtocolError(self._garbled("ID", reply, "'ID <text>'"))
                self.device_id = reply[2:].strip()
                if not self.device_id.startswith(cfg.expected_id_prefix):
                    raise DeviceError(
                        f"device on {cfg.port!r} identifies as {self.device_id!r}, expected "
                        f"expected_id_prefix={cfg.expected_id_prefix!r}"
                    )
            self.safe_state()
        except Exception:
            self._ser.close()
            self._ser = None
            raise

    def read(self) -> RawSample:
        """Sample every input channel (``READ``); timestamp = loop clock at the request, s."""
        assert self._clock is not None, "open() the rig first"
        t = self._clock.now()
        reply = self._transact("READ")
        fields = reply.split(" ")
        if len(fields) != 2 + len(INPUT_CHANNELS) or fields[0] != "V":
            raise ProtocolError(self._garbled("READ", reply, "'V <t_us> <6 volts>'"))
        try:
            self.last_device_time_us = int(fields[1])
            volts = np.array([float(x) for x in fields[2:]], dtype=float)
        except ValueError as exc:
            raise ProtocolError(self._garbled("READ", reply, "'V <t_us> <6 volts>'")) from exc
        if not np.all(np.isfinite(volts)):
            raise ProtocolError(self._garbled("READ", reply, "finite volts"))
        return RawSample(t=t, volts=volts)

    def write(self, command: Command) -> None:
        """Drive the valve voltage (clamped to the configured range, V) and the pump."""
        v = self.config.clip_valve(float(command.valve_voltage_V))
        self._expect_ok(f"OUT {v:.6f} {int(bool(command.pump_on))}")

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Valve to ``safe_valve_voltage_V``, pump to ``safe_pump_on``.

        Retries once; raises a :class:`DeviceError` (or its subclass for a timeout
        or a protocol error) only if both attempts fail. A closed rig has nothing
        to make safe.
        """
        if self._ser is None:
            return
        cfg = self.config
        line = f"SAFE {cfg.safe_valve_voltage_V:.6f} {int(cfg.safe_pump_on)}"
        try:
            self._expect_ok(line)
        except DeviceError as first:
            log.warning("serial safe state: first attempt failed (%s); retrying", first)
            try:
                self._expect_ok(line)
            except DeviceError as exc:
                # Same error class (timeout, protocol, device) with the context added.
                raise type(exc)(f"could not drive {cfg.port!r} to the safe state: {exc}") from exc

    def close(self) -> None:
        """Go to the safe state, then release the port (also if the safe state failed)."""
        if self._ser is None:
            return
        try:
            self.safe_state()
        finally:
            try:
                self._ser.close()
            finally:
                self._ser = None

    # --- protocol ---------------------------------------------------------
    def _expect_ok(self, request: str) -> None:
        reply = self._transact(request)
        if reply != "OK":
            raise ProtocolError(self._garbled(request.split(" ")[0], reply, "'OK'"))

    def _transact(self, request: str) -> str:
        """Send one request line, return the reply line without its terminator."""
        ser = self._ser
        if ser is None:
            raise DeviceError(f"serial rig on {self.config.port!r} is not open")
        try:
            # Drop anything stale (a late reply to a request that timed out) so
            # replies never shift by one.
            ser.reset_input_buffer()
            ser.write(request.encode("ascii") + b"\n")
            raw = ser.read_until(b"\n", _MAX_LINE_BYTES)
        except serial.SerialTimeoutException as exc:
            raise DeviceTimeoutError(
                f"writing {request.split(' ')[0]!r} to {self.config.port!r} timed out after "
                f"write_timeout_s={self.config.write_timeout_s} s"
            ) from exc
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"serial port {self.config.port!r} failed: {exc}") from exc
        keyword = request.split(" ")[0]
        if not raw:
            raise DeviceTimeoutError(
                f"no reply to {keyword!r} from {self.config.port!r} within timeout_s="
                f"{self.config.timeout_s} s (device silent or disconnected?)"
            )
        if not raw.endswith(b"\n"):
            if len(raw) >= _MAX_LINE_BYTES:
                raise ProtocolError(
                    f"reply to {keyword!r} from {self.config.port!r} exceeds {_MAX_LINE_BYTES} "
                    f"bytes without a line end: {raw[:40]!r}..."
                )
            raise DeviceTimeoutError(
                f"incomplete reply to {keyword!r} from {self.config.port!r} within timeout_s="
                f"{self.config.timeout_s} s: {raw!r}"
            )
        try:
            reply = raw.decode("ascii").strip()
        except UnicodeDecodeError as exc:
            raise ProtocolError(self._garbled(keyword, repr(raw), "ASCII")) from exc
        if reply.startswith("ERR"):
            raise DeviceError(
                f"device on {self.config.port!r} rejected {keyword!r}: {reply[3:].strip() or '(no message)'}"
            )
        return reply

    def _garbled(self, keyword: str, reply: str, expected: str) -> str:
        shown = reply if len(reply) <= 80 else reply[:80] + "..."
        return f"garbled reply to {keyword!r} from {self.config.port!r}: {shown!r} (expected {expected})"
