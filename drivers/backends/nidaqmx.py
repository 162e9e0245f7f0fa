"""A rig on an NI-DAQmx device (``nidaqmx`` backend), through the ``nidaqmx`` task API.

Three tasks, as on the paper's rig (analogue inputs, an analogue output for the
servovalve, a discrete output module for the pump):

* **AI task**: one voltage channel per input of :data:`drivers.base.INPUT_CHANNELS`,
  created in that order (so a read returns them in that order), on the physical
  channels of ``ai_channels`` (default ``<device>/ai0`` .. ``<device>/ai5``),
  range ``ai_min_V``..``ai_max_V``, terminal configuration ``terminal_config``.
* **AO task**: the valve on ``valve_channel`` (default ``<device>/ao0``), range
  ``valve_min_V``..``valve_max_V``.
* **DO task**: the pump on ``pump_line`` (default ``<device>/port0/line0``), one
  channel per line; ``pump_active_high = false`` inverts it.

Timing (``timing``):

* ``"on_demand"`` (default): each :meth:`NidaqmxRig.read` samples when it is called; the
  host's clock paces the loop.
* ``"hardware"``: the AI task runs continuously on the device's sample clock at
  ``sample_rate_Hz`` and each read returns the most recent sample
  (``ReadRelativeTo.MOST_RECENT_SAMPLE``, offset -1), so the loop never reads stale
  buffered data; the host's clock still paces the loop.
* ``"hw_single_point"``: hardware-timed single point. The AI task's sample clock runs at
  the loop rate and paces the loop: :meth:`NidaqmxRig.sample_clock` gives the session a
  clock whose every tick waits for the next edge (``DAQmxWaitForNextSampleClock``,
  :mod:`drivers.backends.nidaqmx_rt`); an edge that passed before the wait is a late
  sample, a missed deadline in the loop's statistics (late samples are warnings, not
  read errors: ``ConvLateErrorsToWarnings``). The AO task is timed by the same clock
  (``/<device>/ai/SampleClock``), so the valve voltage written in a tick goes out at the
  next edge: one period after its sample, always the same. The pump line stays
  software-timed (written when it changes).

All tasks are started at open (the AI task last, as its sample clock drives the AO's), so
reads and writes skip DAQmx's implicit start/stop.

Watchdog (``watchdog_timeout_s``, 0.5 s by default; 0: none): a DAQmx watchdog timer task
(``nidaqmx.system.WatchdogTask``) with the safe valve voltage as the AO channel's expiration
state and the pump line's safe level as the DO line's, configured at open (the outputs then
safe) and started by the first write after it, the loop's first tick (the session's set-up
between the two may take longer than the timeout). Every write (each tick, armed and tripped
included) resets its timer, so a host that stops (killed, hung, stalled past the timeout)
leaves the device to drive the valve and the pump to their safe states. An expired watchdog
locks the outputs: the next write is refused (a DeviceError that ends the session) until a
new session clears the expiration.

Reads and writes use the stream readers/writers
(``AnalogMultiChannelReader.read_one_sample`` into a preallocated array,
``AnalogSingleChannelWriter.write_one_sample``,
``DigitalSingleChannelWriter.write_one_sample_one_line``), the cheapest
per-sample calls of the API. The pump line is written only when it changes
(and always by :meth:`NidaqmxRig.safe_state`).

Testing without hardware: ``nidaqmx.Task`` obtains its driver layer from
``nidaqmx.utils._select_interpreter``, which builds
``nidaqmx._library_interpreter.LibraryInterpreter`` (the ctypes binding of the
NI-DAQmx C library). The tests substitute that class with an emulated
interpreter, so the real ``Task``, channel collections, timing, in-stream and
stream reader/writer code of nidaqmx 1.x run and only the C library is
replaced (the real-time calls nidaqmx does not wrap go through the substituted
interpreter too, :mod:`drivers.backends.nidaqmx_rt`). This backend has not run on a real
NI device.
"""
from __future__ import annotations

import logging
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field, model_validator

import nidaqmx  # optional library: a missing nidaqmx surfaces as BackendUnavailableError
import nidaqmx.constants as ni_const
import nidaqmx.errors as ni_errors
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogSingleChannelWriter, DigitalSingleChannelWriter
import nidaqmx.system
from nidaqmx.system import WatchdogTask
from nidaqmx.types import AOExpirationState, DOExpirationState

from drivers.backends import nidaqmx_rt
from drivers.base import Clock, Command, INPUT_CHANNELS, RawSample, Rig, RigContext, as_config
from drivers.channels import ChannelMap, OutputSafetyConfig
from drivers.errors import DeviceError, DeviceTimeoutError

log = logging.getLogger(__name__)

_TERMINAL = {
    "default": ni_const.TerminalConfiguration.DEFAULT,
    "rse": ni_const.TerminalConfiguration.RSE,
    "nrse": ni_const.TerminalConfiguration.NRSE,
    "diff": ni_const.TerminalConfiguration.DIFF,
    "pseudo_diff": ni_const.TerminalConfiguration.PSEUDO_DIFF,
}
# DAQmx error codes that mean "the read/write timed out".
_TIMEOUT_CODES = {-200284, -200474, -200292}


class NidaqmxConfig(OutputSafetyConfig):
    """Configuration of the ``nidaqmx`` backend.

    Keys: ``device`` (DAQmx device name, builds the default physical channels),
    ``ai_channels`` (input channel name -> physical channel, all six inputs),
    ``valve_channel`` (AO physical channel), ``pump_line`` (DO line),
    ``pump_active_high``, ``terminal_config`` (default | rse | nrse | diff |
    pseudo_diff), ``ai_min_V`` / ``ai_max_V`` (AI range, V), ``timing``
    (on_demand | hardware | hw_single_point), ``sample_rate_Hz`` and ``buffer_samples``
    (hardware timing only; hw_single_point runs at the loop rate), ``timeout_s`` (per
    read, write and sample clock wait, s), ``watchdog_timeout_s`` (the device's watchdog
    timer, s; 0 = none; 0.5 by default), plus the output safety keys
    of :class:`~drivers.channels.OutputSafetyConfig` (``valve_min_V`` /
    ``valve_max_V`` are also the AO channel's range).
    """

    model_config = ConfigDict(extra="forbid")

    device: str = "Dev1"
    ai_channels: dict[str, str] | None = None
    valve_channel: str | None = None
    pump_line: str | None = None
    pump_active_high: bool = True
    terminal_config: Literal["default", "rse", "nrse", "diff", "pseudo_diff"] = "default"
    ai_min_V: float = -10.0
    ai_max_V: float = 10.0
    timing: Literal["on_demand", "hardware", "hw_single_point"] = "on_demand"
    sample_rate_Hz: float = Field(default=10_000.0, gt=0.0, le=10e6)
    buffer_samples: int = Field(default=10_000, ge=2, le=100_000_000)
    timeout_s: float = Field(default=0.1, gt=0.0, le=10.0)
    watchdog_timeout_s: float = Field(default=0.5, ge=0.0, le=100.0)

    @model_validator(mode="after")
    def _fill(self) -> "NidaqmxConfig":
        if not self.ai_min_V < self.ai_max_V:
            raise ValueError(
                f"ai_min_V must be below ai_max_V, got ai_min_V={self.ai_min_V} V, ai_max_V={self.ai_max_V} V"
            )
        if self.ai_channels is None:
            self.ai_channels = {n: f"{self.device}/ai{i}" for i, n in enumerate(INPUT_CHANNELS)}
        else:
            missing = [n for n in INPUT_CHANNELS if n not in self.ai_channels]
            extra = [n for n in self.ai_channels if n not in INPUT_CHANNELS]
            if missing or extra:
                raise ValueError(
                    f"ai_channels must map exactly the inputs {list(INPUT_CHANNELS)}; "
                    f"missing {missing}, unknown {extra}"
                )
            phys = list(self.ai_channels.values())
            dup = sorted({p for p in phys if phys.count(p) > 1})
            if dup:
                raise ValueError(f"ai_channels uses the physical channels {dup} more than once")
        if self.valve_channel is None:
            self.valve_channel = f"{self.device}/ao0"
        if self.pump_line is None:
            self.pump_line = f"{self.device}/port0/line0"
        return self


class NidaqmxRig(Rig):
    """The rig on an NI-DAQmx device: AI task (6 inputs), AO task (valve), DO task (pump),
    and the device's watchdog timer."""

    name = "nidaqmx"
    Config = NidaqmxConfig

    #: ``rigctl devices``: the heading of this backend's part.
    device_heading = "NI-DAQmx"

    @classmethod
    def discover_devices(cls) -> dict[str, Any]:
        """The NI-DAQmx devices the driver sees, or why there are none (never raises)."""
        try:
            system = nidaqmx.system.System.local()
            devices = [{"name": d.name, "product": d.product_type, "serial_number": d.serial_num}
                       for d in system.devices]
        except Exception as e:  # the library raises its own error types when the C driver is absent
            return {"devices": [], "note": f"NI-DAQmx driver not usable here: {type(e).__name__}: {e}"}
        return {"devices": devices, "note": "" if devices else "the NI-DAQmx driver sees no device"}

    @classmethod
    def device_lines(cls, found: dict[str, Any]) -> list[str]:
        """One line per device: name, product, serial number."""
        return [f"{d['name']}  {d['product']}  serial {d['serial_number']}" for d in found["devices"]]

    def __init__(self, config: NidaqmxConfig | dict[str, Any] | None = None,
                 channel_map: ChannelMap | None = None) -> None:
        config = as_config(NidaqmxConfig, config)
        self.config = config
        #: The output, V, that commands the safe valve voltage (the channel map's valve calibration).
        self._safe_out_V = config.safe_output_V(channel_map)
        self._clock: Clock | None = None
        self._tasks: list[Any] = []
        self._ai: Any = None
        self._reader: Any = None
        self._valve_writer: Any = None
        self._pump_writer: Any = None
        self._watchdog: Any = None
        self._watchdog_running = False
        self._pump_state: bool | None = None
        self._buf = np.zeros(len(INPUT_CHANNELS))
        self._loop_rate_hz: float | None = None

    @classmethod
    def from_config(cls, section: Any, context: RigContext) -> "NidaqmxRig":
        """The rig of a rig configuration: its section, and the channel map whose valve
        calibration turns the safe valve voltage into the output that commands it."""
        return cls(section, channel_map=context.channel_map)

    def sample_clock(self, period_s: float) -> "DaqSampleClock | None":
        """With ``timing = "hw_single_point"``: the AI task's sample clock at ``period_s`` (s),
        which then paces the loop; else None (the host's clock paces it)."""
        if self.config.timing != "hw_single_point":
            return None
        self._loop_rate_hz = 1.0 / period_s
        return DaqSampleClock(self, period_s)

    # --- lifecycle --------------------------------------------------------
    def open(self, clock: Clock) -> None:
        """Create, configure and start the tasks and the watchdog, then go to the safe state."""
        cfg = self.config
        assert cfg.ai_channels is not None
        single_point = cfg.timing == "hw_single_point"
        if single_point and self._loop_rate_hz is None:
            raise DeviceError(
                "nidaqmx.timing = 'hw_single_point': the DAQ's sample clock paces the loop, so the loop must "
                "take its clock from the rig (a real-clock session does: loop.clock = \"real\")")
        self._clock = clock
        try:
            ai = self._new_task()
            for name in INPUT_CHANNELS:
                ai.ai_channels.add_ai_voltage_chan(
                    cfg.ai_channels[name],
                    name_to_assign_to_channel=name,
                    terminal_config=_TERMINAL[cfg.terminal_config],
                    min_val=cfg.ai_min_V,
                    max_val=cfg.ai_max_V,
                    units=ni_const.VoltageUnits.VOLTS,
                )
            if cfg.timing == "hardware":
                ai.timing.cfg_samp_clk_timing(
                    cfg.sample_rate_Hz,
                    sample_mode=ni_const.AcquisitionType.CONTINUOUS,
                    samps_per_chan=cfg.buffer_samples,
                )
                # Each read returns the newest sample, not the oldest unread one.
                ai.in_stream.relative_to = ni_const.ReadRelativeTo.MOST_RECENT_SAMPLE
                ai.in_stream.offset = -1
            elif single_point:
                ai.timing.cfg_samp_clk_timing(self._loop_rate_hz,
                                              sample_mode=ni_const.AcquisitionType.HW_TIMED_SINGLE_POINT)
                # A missed sample is the wait's "late", counted by the loop, not a read error.
                nidaqmx_rt.report_late_samples_as_warnings(ai)
            n = ai.number_of_channels
            if n != len(INPUT_CHANNELS):
                raise DeviceError(f"AI task has {n} channels, expected {len(INPUT_CHANNELS)}")
            self._reader = AnalogMultiChannelReader(ai.in_stream)
            # Shape checked above once; skip the per-read attribute query.
            self._reader.verify_array_shape = False

            ao = self._new_task()
            ao.ao_channels.add_ao_voltage_chan(
                cfg.valve_channel, name_to_assign_to_channel="valve",
                min_val=cfg.valve_min_V, max_val=cfg.valve_max_V,
                units=ni_const.VoltageUnits.VOLTS,
            )
            if single_point:
                # The valve goes out on the inputs' sample clock: one period after its sample.
                ao.timing.cfg_samp_clk_timing(self._loop_rate_hz, source=f"/{cfg.device}/ai/SampleClock",
                                              sample_mode=ni_const.AcquisitionType.HW_TIMED_SINGLE_POINT)
            self._valve_writer = AnalogSingleChannelWriter(ao.out_stream, auto_start=False)
            ao.start()

            do = self._new_task()
            do.do_channels.add_do_chan(
                cfg.pump_line, name_to_assign_to_lines="pump",
                line_grouping=ni_const.LineGrouping.CHAN_PER_LINE,
            )
            self._pump_writer = DigitalSingleChannelWriter(do.out_stream, auto_start=False)
            do.start()
            if cfg.watchdog_timeout_s > 0:
                self._watchdog = self._start_watchdog()
            ai.start()  # last: in hardware-timed single point its sample clock times the AO
            self.safe_state()
            self._ai = ai  # open: the next write starts the watchdog
        except ni_errors.DaqNotFoundError as exc:
            self._release()
            raise DeviceError(f"NI-DAQmx driver not found on this machine: {exc}") from exc
        except ni_errors.DaqError as exc:
            self._release()
            raise DeviceError(f"NI-DAQmx could not set up device {cfg.device!r}: {_daq_msg(exc)}") from exc
        except Exception:
            self._release()
            raise

    def _start_watchdog(self) -> Any:
        """The device's watchdog timer, configured (the safe outputs as its expiration states),
        started by the first write after open."""
        cfg = self.config
        wdt = WatchdogTask(cfg.device, timeout=cfg.watchdog_timeout_s)
        self._tasks.append(wdt)
        wdt.cfg_watchdog_ao_expir_states([AOExpirationState(
            cfg.valve_channel, self._safe_out_V, ni_const.WatchdogAOExpirState.VOLTAGE)])
        high = cfg.safe_pump_on if cfg.pump_active_high else not cfg.safe_pump_on
        wdt.cfg_watchdog_do_expir_states([DOExpirationState(
            cfg.pump_line, ni_const.Level.HIGH if high else ni_const.Level.LOW)])
        self._watchdog_running = False
        return wdt

    def read(self) -> RawSample:
        """Read one sample of every input channel; timestamp = loop clock at the call, s."""
        assert self._clock is not None and self._reader is not None, "open() the rig first"
        t = self._clock.now()
        try:
            self._reader.read_one_sample(self._buf, timeout=self.config.timeout_s)
        except ni_errors.DaqError as exc:
            raise _wrap(exc, "read AI task") from exc
        return RawSample(t=t, volts=self._buf.copy())

    def write(self, command: Command) -> None:
        """Write the valve voltage (clamped, V) and, when it changes, the pump line."""
        assert self._valve_writer is not None, "open() the rig first"
        valve_V = self.config.clip_valve(float(command.valve_voltage_V), self._safe_out_V)
        self._write(valve_V, bool(command.pump_on), False)

    @property
    def safe_command(self) -> Command:
        """``safe_valve_voltage_V`` and ``safe_pump_on`` of the configuration."""
        return self.config.safe_command

    def safe_state(self) -> None:
        """Valve to ``safe_valve_voltage_V`` (the output the channel map commands it with), pump to ``safe_pump_on``; retries once.

        Raises :class:`DeviceError` only if both attempts fail (device unreachable).
        """
        if self._valve_writer is None or self._pump_writer is None:
            return
        cfg = self.config
        try:
            self._write(self._safe_out_V, cfg.safe_pump_on, True)
        except DeviceError as first:
            log.warning("NI-DAQmx safe state: first attempt failed (%s); retrying", first)
            self._write(self._safe_out_V, cfg.safe_pump_on, True)

    def close(self) -> None:
        """Go to the safe state, then stop and clear every task (also if that failed)."""
        try:
            self.safe_state()
        finally:
            self._release()

    # --- helpers ----------------------------------------------------------
    def _new_task(self) -> Any:
        task = nidaqmx.Task()
        self._tasks.append(task)
        return task

    def _write(self, valve_V: float, pump_on: bool, force_pump: bool) -> None:
        try:
            self._valve_writer.write_one_sample(valve_V, timeout=self.config.timeout_s)
            if force_pump or pump_on != self._pump_state:
                line = pump_on if self.config.pump_active_high else not pump_on
                self._pump_writer.write_one_sample_one_line(line, timeout=self.config.timeout_s)
                self._pump_state = pump_on
            if self._watchdog is not None:
                self._feed_watchdog()
        except ni_errors.DaqError as exc:
            self._pump_state = None  # unknown now: write it next time
            raise _wrap(exc, "write outputs") from exc

    def _feed_watchdog(self) -> None:
        """Reset the watchdog's timer (the host is alive: every tick writes); the first write
        after open starts it, unlocking outputs an earlier session's expiry left locked."""
        wdt = self._watchdog
        if self._watchdog_running:
            wdt.reset_timer()
        elif self._ai is not None:  # open has finished
            wdt.start()
            wdt.clear_expiration()
            self._watchdog_running = True

    def _release(self) -> None:
        tasks, self._tasks = self._tasks, []
        self._reader = self._valve_writer = self._pump_writer = self._ai = self._watchdog = None
        for task in reversed(tasks):
            try:
                task.close()
            except Exception as exc:  # releasing must go on for the other tasks
                log.warning("NI-DAQmx: closing a task failed: %s", exc)


class DaqSampleClock:
    """The AI task's sample clock as the loop's pace (:class:`drivers.base.SampleClock`)."""

    def __init__(self, rig: NidaqmxRig, period_s: float) -> None:
        self.period_s = period_s
        self._rig = rig

    def wait(self) -> bool:
        """Return at the next sample clock edge; True when it passed before the call (late).
        Raises DeviceTimeoutError when none comes within ``timeout_s``, DeviceError when the
        device fails."""
        ai = self._rig._ai
        if ai is None:
            raise DeviceError("NI-DAQmx sample clock: the rig is not open")
        try:
            return nidaqmx_rt.wait_for_next_sample_clock(ai, self._rig.config.timeout_s)
        except ni_errors.DaqError as exc:
            raise _wrap(exc, "wait for the sample clock") from exc


def _daq_msg(exc: Exception) -> str:
    code = getattr(exc, "error_code", None)
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return f"{first} (DAQmx error {code})" if code is not None else first


def _wrap(exc: Exception, what: str) -> DeviceError:
    code = getattr(exc, "error_code", None)
    if code in _TIMEOUT_CODES:
        return DeviceTimeoutError(f"NI-DAQmx {what} timed out: {_daq_msg(exc)}")
    return DeviceError(f"NI-DAQmx {what} failed: {_daq_msg(exc)}")
