"""A rig behind a serial line (``serial`` backend), through pyserial.

The port is opened with :func:`serial.serial_for_url`, so a device path
(``/dev/ttyUSB0``, ``COM3``), ``loop://`` or ``socket://host:port`` all work.

Two protocols (``protocol``), one request and one reply at a time, the host waiting for
each reply before the next request:

* ``"binary"`` (the default): fixed-size frames with a sequence number and a CRC-16,
  integer counts (:mod:`drivers.backends.serial_binary`): 40 bytes a tick, so a 2 kHz loop
  takes 40 % of a 2 Mbaud line;
* ``"ascii"``: text lines (``READ`` -> ``V <t_us> <6 volts>``, ``OUT <V> <0|1>`` -> ``OK``;
  :mod:`drivers.backends.serial_ascii`), for bring-up with a terminal: up to 104 bytes a
  tick, 55 Hz at 115200 baud.

Both have the same four requests: identify (once at open), read every input, drive the
valve and the pump, and go to the safe outputs, which the device also remembers so that
it can fall back to them by itself (its watchdog) when the host goes silent. The sample's
timestamp is the loop clock at the request; the device's own time is kept for diagnostics
(:attr:`SerialRig.last_device_time_us`).

:meth:`SerialRig.line_budget` gives the bytes of one tick at the configured baud rate; a
session refuses a loop rate above what the line carries at ``line_utilisation``
(:mod:`drivers.line_budget`).

Errors: no reply within ``timeout_s`` raises :class:`DeviceTimeoutError`; a reply that is not
the one the protocol allows (wrong keyword or type, wrong field count, unparsable number,
non-ASCII, unterminated line, a CRC mismatch) raises :class:`ProtocolError`; a refusal
(``ERR``, an ``e`` frame) raises :class:`DeviceError` with the device's message.

A device emulator serving both protocols on a pseudo-terminal, paced at the line's baud
rate, is :mod:`drivers.emulators.serial_device` (``rigctl emulate serial``).
"""
from __future__ import annotations

import logging
from typing import Any, Literal

from pydantic import ConfigDict, Field, field_validator

import serial  # optional library: a missing pyserial surfaces as BackendUnavailableError
from serial.tools import list_ports

from drivers.backends import serial_ascii, serial_binary
from drivers.backends.serial_ascii import AsciiLink
from drivers.backends.serial_binary import BinaryLink
from drivers.base import Clock, Command, RawSample, Rig, RigContext, as_config
from drivers.channels import ChannelMap, OutputSafetyConfig
from drivers.counts import CountScalingConfig
from drivers.errors import DeviceError, DeviceTimeoutError
from drivers.line_budget import DEFAULT_UTILISATION, LineBudget, serial_bits

log = logging.getLogger(__name__)

BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600, 1000000, 2000000, 3000000)
#: Bytes of one tick's requests and replies, by protocol (the longest lines for ASCII).
TICK_BYTES = {"ascii": serial_ascii.TICK_BYTES, "binary": serial_binary.TICK_BYTES}


class SerialConfig(CountScalingConfig, OutputSafetyConfig):
    """Configuration of the ``serial`` backend.

    Keys: ``port`` (device path or pyserial URL), ``protocol`` (``binary`` | ``ascii``),
    ``baudrate`` (bit/s), ``line_utilisation`` (the share of the period a tick's exchange may
    take), ``reply_latency_s`` (the device's and adapter's time to start a reply, s, counted
    twice a tick; a USB adapter's polling interval),
    ``timeout_s`` (reply timeout, s), ``write_timeout_s`` (s), ``check_id`` (identify at
    open), ``expected_id_prefix`` (refuse a device whose identity does not start with it;
    empty accepts any), the binary frames' count scaling (``input_min_V``,
    ``input_max_V``, ``valve_full_scale_V``: :class:`~drivers.counts.CountScalingConfig`),
    plus the output safety keys of :class:`~drivers.channels.OutputSafetyConfig`.
    """

    model_config = ConfigDict(extra="forbid")

    port: str = "/dev/ttyUSB0"
    protocol: Literal["binary", "ascii"] = "binary"
    baudrate: int = 2_000_000
    line_utilisation: float = Field(default=DEFAULT_UTILISATION, gt=0.0, le=1.0)
    reply_latency_s: float = Field(default=0.0, ge=0.0, le=0.1)
    timeout_s: float = Field(default=0.05, gt=0.0, le=10.0)
    write_timeout_s: float = Field(default=0.05, gt=0.0, le=10.0)
    check_id: bool = True
    expected_id_prefix: str = ""

    @field_validator("baudrate")
    @classmethod
    def _baud(cls, v: int) -> int:
        if v not in BAUDRATES:
            raise ValueError(f"baudrate={v} is not one of the allowed rates {list(BAUDRATES)} bit/s")
        return v

    @field_validator("port")
    @classmethod
    def _port(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("port must name a device path or pyserial URL, got an empty string")
        return v


def serial_budget(cfg: SerialConfig) -> LineBudget:
    """One tick of ``cfg``'s protocol on its line."""
    remedies = ['serial.protocol = "binary"'] if cfg.protocol == "ascii" else []
    if cfg.baudrate < max(BAUDRATES):
        remedies.append("a faster line (serial.baudrate)")
    if cfg.reply_latency_s:
        remedies.append("a quicker adapter (serial.reply_latency_s)")
    return LineBudget(
        line="serial line", protocol=f"{cfg.protocol} protocol", line_rate_bps=float(cfg.baudrate),
        rate_key="serial.baudrate", messages=tuple((n, serial_bits(b)) for n, b in TICK_BYTES[cfg.protocol]),
        utilisation=cfg.line_utilisation, utilisation_key="serial.line_utilisation", unit="bytes",
        remedy=", or ".join(remedies), replies=2, reply_latency_s=cfg.reply_latency_s,
        latency_key="serial.reply_latency_s")


class SerialRig(Rig):
    """The rig behind a serial line speaking one of the protocols of this module."""

    name = "serial"
    Config = SerialConfig

    #: ``rigctl devices``: the heading of this backend's part.
    device_heading = "serial ports"

    @classmethod
    def discover_devices(cls) -> dict[str, Any]:
        """The serial ports pyserial lists (USB-serial adapters, on-board ports)."""
        ports = [{"device": p.device, "description": p.description, "hwid": p.hwid} for p in list_ports.comports()]
        return {"ports": ports, "note": "" if ports else "no serial port found (rigctl emulate serial makes one)"}

    @classmethod
    def device_lines(cls, found: dict[str, Any]) -> list[str]:
        """One line per port: its device and description."""
        return [f"{p['device']}  {p['description']}" for p in found["ports"]]

    def __init__(self, config: SerialConfig | dict[str, Any] | None = None,
                 channel_map: ChannelMap | None = None) -> None:
        config = as_config(SerialConfig, config)
        self.config = config
        #: The output, V, that commands the safe valve voltage (the channel map's valve calibration).
        self._safe_out_V = config.safe_output_V(channel_map)
        self._ser: Any = None
        self._link: Any = None
        self._clock: Clock | None = None
        self.device_id: str | None = None
        #: Device sample time of the last read, microseconds.
        self.last_device_time_us: int | None = None
        #: Status flags of the last read (binary frames; 0 = healthy).
        self.last_status = 0

    @classmethod
    def from_config(cls, section: Any, context: RigContext) -> "SerialRig":
        """The rig of a rig configuration: its section, and the channel map whose valve
        calibration turns the safe valve voltage into the output that commands it."""
        return cls(section, channel_map=context.channel_map)

    def line_budget(self) -> LineBudget:
        """One tick's bytes at the configured baud rate (:func:`serial_budget`)."""
        return serial_budget(self.config)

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
        if cfg.protocol == "binary":
            self._link = BinaryLink(self._ser, cfg.port, cfg.timeout_s, cfg, cfg.write_timeout_s)
        else:
            self._link = AsciiLink(self._ser, cfg.port, cfg.timeout_s)
        self._clock = clock
        try:
            if cfg.check_id:
                self.device_id = self._exchange(self._link.identify, "ID")
                if not self.device_id.startswith(cfg.expected_id_prefix):
                    raise DeviceError(
                        f"device on {cfg.port!r} identifies as {self.device_id!r}, expected "
                        f"expected_id_prefix={cfg.expected_id_prefix!r}"
                    )
            self.safe_state()
        except Exception:
            self._ser.close()
            self._ser = self._link = None
            raise

    def read(self) -> RawSample:
        """Sample every input channel; timestamp = loop clock at the request, s."""
        assert self._clock is not None, "open() the rig first"
        t = self._clock.now()
        self.last_device_time_us, status, volts = self._exchange(self._link.read, "READ")
        if status != self.last_status:
            log.warning("serial device on %r: status flags %#04x", self.config.port, status)
            self.last_status = status
        return RawSample(t=t, volts=volts)

    def write(self, command: Command) -> None:
        """Drive the valve voltage (clamped to the configured range, V) and the pump."""
        v = self.config.clip_valve(float(command.valve_voltage_V), self._safe_out_V)
        self._exchange(lambda: self._link.output(v, bool(command.pump_on)), "OUT")

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Valve to ``safe_valve_voltage_V`` (the output the channel map commands it with), pump to ``safe_pump_on``.

        Retries once; raises a :class:`DeviceError` (or its subclass for a timeout
        or a protocol error) only if both attempts fail. A closed rig has nothing
        to make safe.
        """
        if self._ser is None:
            return
        cfg = self.config

        def safe() -> None:
            self._link.output(self._safe_out_V, cfg.safe_pump_on, safe=True)

        try:
            self._exchange(safe, "SAFE")
        except DeviceError as first:
            log.warning("serial safe state: first attempt failed (%s); retrying", first)
            try:
                self._exchange(safe, "SAFE")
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
                self._ser = self._link = None

    # --- the port ---------------------------------------------------------
    def _exchange(self, fn: Any, what: str) -> Any:
        """``fn()`` on the open link, the port's own failures named as the driver layer's errors."""
        if self._ser is None:
            raise DeviceError(f"serial rig on {self.config.port!r} is not open")
        try:
            return fn()
        except DeviceError:  # the link's own (a DeviceTimeoutError is also an OSError)
            raise
        except serial.SerialTimeoutException as exc:
            raise DeviceTimeoutError(
                f"writing {what!r} to {self.config.port!r} timed out after "
                f"write_timeout_s={self.config.write_timeout_s} s"
            ) from exc
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"serial port {self.config.port!r} failed: {exc}") from exc
