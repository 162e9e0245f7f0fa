"""A rig behind a CAN bus (``can`` backend), through python-can.

Any python-can interface works (``socketcan``, ``pcan``, ``kvaser``, ``virtual``,
...): the configuration's ``interface``/``channel``/``bitrate`` go straight to
:class:`can.Bus`.

Frame layout (11-bit identifiers by default, all integers little-endian; the
identifiers are configuration keys):

==============  =========  ====  ===========================================================
frame           id         DLC   payload
==============  =========  ====  ===========================================================
SYNC  (host)    ``0x080``  1     ``[0]`` sequence number, uint8 (increments per read)
GAPS  (device)  ``0x181``  8     ``gap_1``, ``gap_2``, ``gap_3``, ``gap_4``: uint16 counts each
AUX   (device)  ``0x182``  8     ``[0:2]`` supply_pressure counts, ``[2:4]``
                                 inflow_temperature counts, ``[4]`` sequence number echoed
                                 from SYNC, ``[5]`` status flags (0 = healthy), ``[6:8]``
                                 device time, ms modulo 65536
CMD   (host)    ``0x201``  4     ``[0:2]`` valve, int16 counts; ``[2]`` pump (0/1);
                                 ``[3]`` flags, bit 0 = safe-state request
==============  =========  ====  ===========================================================

Scaling: an input count ``n`` (0..65535) is ``input_min_V + n * (input_max_V -
input_min_V) / 65535`` volts (default 0..10 V, so one count is 153 uV). The valve
count ``n`` (-32767..32767) is ``n * valve_full_scale_V / 32767`` volts (default
+-10 V, 305 uV per count).

One read: the host sends SYNC with a new sequence number and waits up to
``timeout_s`` for GAPS then AUX with that sequence number; AUX frames of an older
sequence (late replies) are skipped, and after a read that failed the next one first
drops whatever is queued (a late GAPS carries no sequence number). The timestamp is
the loop clock when SYNC is sent. The command frame is not acknowledged by the
device (the CAN controller's own acknowledgement and the next read's timeout
detect a dead device).
"""
from __future__ import annotations

import logging
import struct
import time
from typing import Any

from pydantic import ConfigDict, Field, field_validator, model_validator

import can  # optional library: a missing python-can surfaces as BackendUnavailableError

from drivers.base import Clock, Command, RawSample, Rig, RigContext, as_config
from drivers.channels import ChannelMap, OutputSafetyConfig
from drivers.counts import CountScalingConfig
from drivers.errors import DeviceError, DeviceTimeoutError, ProtocolError
from drivers.line_budget import DEFAULT_UTILISATION, LineBudget, can_frame_bits_worst

log = logging.getLogger(__name__)

BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
#: Data bytes of one tick's frames, in order on the bus.
TICK_FRAMES = (("SYNC", 1), ("GAPS", 8), ("AUX", 8), ("CMD", 4))
_GAPS = struct.Struct("<4H")
_AUX = struct.Struct("<HHBBH")
_CMD = struct.Struct("<hBB")
FLAG_SAFE = 0x01


class CanConfig(CountScalingConfig, OutputSafetyConfig):
    """Configuration of the ``can`` backend.

    Keys: ``interface`` (python-can interface name), ``channel`` (e.g. ``can0``),
    ``bitrate`` (bit/s), ``line_utilisation`` (the share of the period a tick's frames may
    take), ``reply_latency_s`` (the device's and adapter's time to start answering SYNC, s),
    ``timeout_s`` (wait for the sensor frames, s),
    ``sync_id`` / ``gaps_id`` / ``aux_id`` / ``command_id`` (arbitration ids),
    ``extended_id`` (29-bit ids), ``input_min_V`` / ``input_max_V`` (volts of input
    count 0 and 65535), ``valve_full_scale_V`` (volts of valve count 32767), plus
    the output safety keys of :class:`~drivers.channels.OutputSafetyConfig`.
    """

    model_config = ConfigDict(extra="forbid")

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    line_utilisation: float = Field(default=DEFAULT_UTILISATION, gt=0.0, le=1.0)
    reply_latency_s: float = Field(default=0.0, ge=0.0, le=0.1)
    timeout_s: float = Field(default=0.05, gt=0.0, le=10.0)
    sync_id: int = 0x080
    gaps_id: int = 0x181
    aux_id: int = 0x182
    command_id: int = 0x201
    extended_id: bool = False

    @field_validator("bitrate")
    @classmethod
    def _bitrate(cls, v: int) -> int:
        if v not in BITRATES:
            raise ValueError(f"bitrate={v} is not one of the allowed rates {list(BITRATES)} bit/s")
        return v

    @model_validator(mode="after")
    def _ids(self) -> "CanConfig":
        top = 0x1FFFFFFF if self.extended_id else 0x7FF
        ids = {k: getattr(self, k) for k in ("sync_id", "gaps_id", "aux_id", "command_id")}
        for k, v in ids.items():
            if not 0 <= v <= top:
                raise ValueError(f"{k}={v:#x} is outside the allowed range [0, {top:#x}]")
        if len(set(ids.values())) != len(ids):
            raise ValueError(f"arbitration ids must differ, got {ids}")
        return self


def can_budget(cfg: CanConfig) -> LineBudget:
    """One tick's frames on ``cfg``'s bus, with the worst-case bit stuffing."""
    return LineBudget(
        line="CAN bus", protocol=f"CAN 2.0{'B' if cfg.extended_id else 'A'} frames, worst-case stuffing",
        line_rate_bps=float(cfg.bitrate), rate_key="can.bitrate",
        messages=tuple((n, can_frame_bits_worst(b, cfg.extended_id)) for n, b in TICK_FRAMES),
        utilisation=cfg.line_utilisation, utilisation_key="can.line_utilisation",
        remedy=", or ".join(r for r, wanted in (("a faster bus (can.bitrate)", cfg.bitrate < max(BITRATES)),
                                                ("a quicker adapter (can.reply_latency_s)", cfg.reply_latency_s > 0))
                            if wanted),
        replies=1, reply_latency_s=cfg.reply_latency_s, latency_key="can.reply_latency_s")


#: CAN adapters worth looking for (python-can interface names); the virtual and UDP
#: multicast "interfaces" are always there and are not devices.
CAN_INTERFACES = ("socketcan", "pcan", "kvaser", "vector", "ixxat", "gs_usb", "nican", "neovi")


class CanRig(Rig):
    """The rig behind a CAN bus with the frame layout of this module."""

    name = "can"
    Config = CanConfig

    #: ``rigctl devices``: the heading of this backend's part.
    device_heading = "CAN interfaces"

    @classmethod
    def discover_devices(cls) -> dict[str, Any]:
        """The CAN interfaces python-can detects among :data:`CAN_INTERFACES`."""
        # python-can logs a line for every vendor library it cannot load while detecting:
        # quiet while asking, these are not this rig's problems.
        quiet = logging.getLogger("can")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)
        try:
            configs = can.detect_available_configs(interfaces=list(CAN_INTERFACES))
        finally:
            quiet.setLevel(level)
        found = [{k: str(v) for k, v in cfg.items()} for cfg in configs]
        return {"interfaces": found, "note": "" if found else
                "no CAN interface detected (socketcan needs a can0/vcan0 link; rigctl emulate can makes an slcan adapter)"}

    @classmethod
    def device_lines(cls, found: dict[str, Any]) -> list[str]:
        """One line per interface: its detected configuration."""
        return ["  ".join(f"{k}={v}" for k, v in c.items()) for c in found["interfaces"]]

    def __init__(self, config: CanConfig | dict[str, Any] | None = None,
                 channel_map: ChannelMap | None = None) -> None:
        config = as_config(CanConfig, config)
        self.config = config
        #: The output, V, that commands the safe valve voltage (the channel map's valve calibration).
        self._safe_out_V = config.safe_output_V(channel_map)
        self._bus: Any = None
        self._clock: Clock | None = None
        self._seq = 0
        self._unfinished = False  # a read that failed: the next one drops what the bus holds
        #: Status flags and device time (ms mod 65536) of the last AUX frame.
        self.last_status = 0
        self.last_device_time_ms: int | None = None

    @classmethod
    def from_config(cls, section: Any, context: RigContext) -> "CanRig":
        """The rig of a rig configuration: its section, and the channel map whose valve
        calibration turns the safe valve voltage into the output that commands it."""
        return cls(section, channel_map=context.channel_map)

    def line_budget(self) -> LineBudget:
        """One tick's frames at the configured bit rate (:func:`can_budget`)."""
        return can_budget(self.config)

    # --- lifecycle --------------------------------------------------------
    def open(self, clock: Clock) -> None:
        """Connect to the bus, then drive the device to the safe state."""
        cfg = self.config
        try:
            self._bus = can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)
            self._bus.set_filters(
                [
                    {"can_id": cfg.gaps_id, "can_mask": 0x1FFFFFFF, "extended": cfg.extended_id},
                    {"can_id": cfg.aux_id, "can_mask": 0x1FFFFFFF, "extended": cfg.extended_id},
                ]
            )
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DeviceError(
                f"cannot open CAN interface={cfg.interface!r} channel={cfg.channel!r}: {exc}"
            ) from exc
        self._clock = clock
        try:
            # Frames an earlier session left go now, not in the first tick (an empty poll can
            # wait the interface's own timeout: python-can's serial interface, 0.1 s).
            while self._bus.recv(timeout=0.0) is not None:
                pass
            self.safe_state()
        except Exception:
            self._bus.shutdown()
            self._bus = None
            raise

    def read(self) -> RawSample:
        """SYNC, then GAPS and AUX; timestamp = loop clock when SYNC is sent, s."""
        assert self._clock is not None, "open() the rig first"
        cfg = self.config
        bus = self._bus
        if bus is None:
            raise DeviceError("CAN rig is not open")
        if self._unfinished:
            # Late frames of an earlier, failed read must not pass for this one. (Only then: an
            # empty poll is not free on every interface; python-can's slcan waits its port's
            # timeout, a millisecond, for a byte.)
            while bus.recv(timeout=0.0) is not None:
                pass
        self._unfinished = True
        self._seq = (self._seq + 1) & 0xFF
        t = self._clock.now()
        self._send(cfg.sync_id, bytes((self._seq,)), "SYNC")
        deadline = time.monotonic() + cfg.timeout_s
        gaps: tuple[int, ...] | None = None
        while True:
            remaining = deadline - time.monotonic()
            msg = bus.recv(timeout=remaining) if remaining > 0 else None
            if msg is None:
                missing = "GAPS and AUX" if gaps is None else "AUX"
                raise DeviceTimeoutError(
                    f"no {missing} frame for SYNC seq {self._seq} on CAN channel {cfg.channel!r} "
                    f"within timeout_s={cfg.timeout_s} s (device silent or disconnected?)"
                )
            if msg.is_error_frame:
                log.warning("CAN error frame on %r: %s", cfg.channel, msg)
                continue
            if msg.arbitration_id == cfg.gaps_id:
                self._check_dlc(msg, 8, "GAPS")
                gaps = _GAPS.unpack_from(msg.data)
            elif msg.arbitration_id == cfg.aux_id:
                self._check_dlc(msg, 8, "AUX")
                p, temp, seq, status, t_ms = _AUX.unpack_from(msg.data)
                if seq != self._seq:
                    continue  # reply to an earlier SYNC
                if gaps is None:
                    raise ProtocolError(
                        f"AUX frame {cfg.aux_id:#x} for seq {seq} arrived before GAPS "
                        f"{cfg.gaps_id:#x} on CAN channel {cfg.channel!r}"
                    )
                break
        self._unfinished = False
        self.last_status = status
        self.last_device_time_ms = t_ms
        if status:
            log.warning("CAN device status flags %#04x", status)
        return RawSample(t=t, volts=cfg.input_volts((*gaps, p, temp)))

    def write(self, command: Command) -> None:
        """Send the command frame: valve voltage (clamped, V) and pump."""
        v = self.config.clip_valve(float(command.valve_voltage_V), self._safe_out_V)
        self._send(self.config.command_id, self._cmd_payload(v, bool(command.pump_on), 0), "CMD")

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Command frame with the safe outputs and the safe flag; retries once.

        Raises :class:`DeviceError` only if the frame cannot be sent twice.
        """
        if self._bus is None:
            return
        cfg = self.config
        payload = self._cmd_payload(self._safe_out_V, cfg.safe_pump_on, FLAG_SAFE)
        try:
            self._send(cfg.command_id, payload, "CMD(safe)")
        except DeviceError as first:
            log.warning("CAN safe state: first attempt failed (%s); retrying", first)
            self._send(cfg.command_id, payload, "CMD(safe)")

    def close(self) -> None:
        """Go to the safe state, then shut the bus down (also if the safe state failed)."""
        if self._bus is None:
            return
        try:
            self.safe_state()
        finally:
            try:
                self._bus.shutdown()
            finally:
                self._bus = None

    # --- frames -----------------------------------------------------------
    def _cmd_payload(self, valve_V: float, pump_on: bool, flags: int) -> bytes:
        return _CMD.pack(self.config.valve_count(valve_V), 1 if pump_on else 0, flags)

    def _send(self, arbitration_id: int, data: bytes, what: str) -> None:
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=self.config.extended_id
        )
        try:
            self._bus.send(msg, timeout=self.config.timeout_s)
        except (can.CanError, OSError) as exc:
            raise DeviceError(
                f"cannot send {what} frame {arbitration_id:#x} on CAN channel "
                f"{self.config.channel!r}: {exc}"
            ) from exc

    def _check_dlc(self, msg: Any, dlc: int, what: str) -> None:
        if msg.dlc != dlc or len(msg.data) != dlc:
            raise ProtocolError(
                f"{what} frame {msg.arbitration_id:#x} on CAN channel {self.config.channel!r} has "
                f"DLC {msg.dlc}, expected {dlc}: data {bytes(msg.data).hex()}"
            )
