"""An emulated NI-DAQmx driver layer under nidaqmx's own Task API.

``nidaqmx.Task()`` (and ``nidaqmx.system.WatchdogTask``) get their interpreter from
``nidaqmx.utils._select_interpreter``, which instantiates
``nidaqmx._library_interpreter.LibraryInterpreter`` (the ctypes binding of the NI-DAQmx C
library). :func:`emulate` replaces that class with :class:`EmulatedDaqmx`, so the real Task,
channel collections, timing, in-stream, stream reader/writer and watchdog code run and only
the C calls are emulated: a device ``Dev1`` with ai0..7, ao0..1 and port0/line0..7, its
sample clock (hardware-timed single point: edges at the configured rate from the AI task's
start; ``wait_for_next_sample_clock`` returns at the next one, late when it passed) and its
watchdog timer (expired when not reset for its timeout: the outputs at their expiration
states, writes refused until the expiration is cleared). Any call it does not emulate fails.
"""
from __future__ import annotations

import math
import re
import time

import nidaqmx._library_interpreter
from nidaqmx.constants import AcquisitionType, Level
from nidaqmx.errors import DaqError

# DAQmx attribute ids used by the code under test.
ATTR_TASK_NAME = 0x1276
ATTR_TASK_NUM_CHANS = 0x2181
ATTR_READ_NUM_CHANS = 0x217B
ATTR_READ_RELATIVE_TO = 0x190A
ATTR_READ_OFFSET = 0x190B
ATTR_CONV_LATE_ERRORS_TO_WARNINGS = 0x22EE
WATCHDOG_EXPIRED = -200636

_PHYS = {"ai": r"Dev1/ai[0-7]", "ao": r"Dev1/ao[01]", "do": r"Dev1/port0/line[0-7]"}
_STATE: dict = {}
HWTSP = AcquisitionType.HW_TIMED_SINGLE_POINT.value


def fresh_state() -> dict:
    """A new device: volts per physical AI channel, every write, the clock and the watchdog."""
    _STATE.clear()
    _STATE.update(
        next=0, tasks={}, calls=[], reads=0, ao=[], do=[], fail_read=0, fail_writes=0,
        ai_volts={f"Dev1/ai{i}": 0.5 + i for i in range(8)},
        # the sample clock: its start (perf counter) and rate; the last edge a wait returned at
        clock_t0=None, clock_rate=None, edge=0, edges_late=0, slow_write=(-1, 0.0),
        # the valve (AO) and pump (DO) as the device drives them, and its watchdog
        ao_out=math.nan, do_out=None, watchdog=None, ao_writes_at_edge=[],
    )
    return _STATE


def emulate(monkeypatch) -> dict:
    """Substitute the driver layer (pytest's monkeypatch); return the device's state."""
    state = fresh_state()
    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", EmulatedDaqmx)
    return state


def device_outputs() -> tuple[float, bool | None]:
    """The valve voltage and pump line the device drives now (its watchdog may have expired)."""
    s = _STATE
    wd = s["watchdog"]
    if wd is not None and wd["started"] and time.perf_counter() - wd["reset_t"] > wd["timeout"]:
        wd["expired"] = True
    if wd is not None and wd["expired"]:
        return wd["ao_state"], wd["do_state"]
    return s["ao_out"], s["do_out"]


class EmulatedDaqmx:
    """Stands in for the NI-DAQmx C library (see the module docstring)."""

    def __init__(self) -> None:
        self.state = _STATE

    def __getattr__(self, name: str):  # anything the backend should not need
        raise NotImplementedError(f"emulated DAQmx: {name} is not emulated")

    # tasks
    def create_task(self, name):
        s = self.state
        s["next"] += 1
        h = s["next"]
        s["tasks"][h] = {"name": name or f"_unnamedTask<{h}>", "chans": [], "kind": None,
                         "started": False, "attrs": {}, "timing": None, "rt": {}}
        s["calls"].append(("create_task", h))
        return h, True

    def get_task_attribute_string(self, handle, attr):
        assert attr == ATTR_TASK_NAME
        return self.state["tasks"][handle]["name"]

    def get_task_attribute_uint32(self, handle, attr):
        assert attr == ATTR_TASK_NUM_CHANS
        return len(self.state["tasks"][handle]["chans"])

    def get_read_attribute_uint32(self, handle, attr):
        assert attr == ATTR_READ_NUM_CHANS
        return len(self.state["tasks"][handle]["chans"])

    def set_read_attribute_int32(self, handle, attr, value):
        self.state["tasks"][handle]["attrs"][attr] = value

    def set_real_time_attribute_bool(self, handle, attr, value):
        self.state["tasks"][handle]["rt"][attr] = bool(value)

    def clear_task(self, handle):
        s = self.state
        s["calls"].append(("clear_task", handle))
        task = s["tasks"].pop(handle)
        if task["kind"] == "watchdog":
            task["wd"]["started"] = False  # a cleared watchdog task no longer times out

    def start_task(self, handle):
        s = self.state
        task = s["tasks"][handle]
        task["started"] = True
        s["calls"].append(("start_task", task["kind"]))
        if task["kind"] == "ai" and task["timing"] is not None and task["timing"][1] == HWTSP:
            s["clock_t0"], s["clock_rate"], s["edge"] = time.perf_counter(), task["timing"][0], 0
        if task["kind"] == "watchdog":
            task["wd"]["started"] = True
            task["wd"]["reset_t"] = time.perf_counter()

    def stop_task(self, handle):
        self.state["tasks"][handle]["started"] = False

    def internal_get_last_created_chan(self):
        raise NotImplementedError  # nidaqmx falls back to its own naming

    # channels
    def _add(self, handle, kind, phys, name, **kw):
        if not re.fullmatch(_PHYS[kind], phys):
            raise DaqError(f"Physical channel specified does not exist on this device: {phys}", -200170)
        task = self.state["tasks"][handle]
        task["kind"] = kind
        task["chans"].append({"phys": phys, "name": name, **kw})

    def create_ai_voltage_chan(self, handle, phys, name, terminal, min_val, max_val, units, scale):
        self._add(handle, "ai", phys, name, terminal=terminal, min=min_val, max=max_val, units=units)

    def create_ao_voltage_chan(self, handle, phys, name, min_val, max_val, units, scale):
        self._add(handle, "ao", phys, name, min=min_val, max=max_val, units=units)

    def create_do_chan(self, handle, lines, name, grouping):
        self._add(handle, "do", lines, name, grouping=grouping)

    def cfg_samp_clk_timing(self, handle, rate, source, edge, mode, samps):
        self.state["tasks"][handle]["timing"] = (rate, mode, samps, source)

    # the sample clock (hardware-timed single point)
    def _edge_now(self) -> int:
        s = self.state
        return int((time.perf_counter() - s["clock_t0"]) * s["clock_rate"])

    def wait_for_next_sample_clock(self, handle, timeout):
        s = self.state
        task = s["tasks"][handle]
        assert task["started"] and task["timing"][1] == HWTSP, "waits on a started hw-timed single point task"
        if s["clock_rate"] is None or s["clock_rate"] <= 0:
            time.sleep(timeout)
            raise DaqError("Wait for next sample clock timed out", -209805)
        now_edge = self._edge_now()
        want = s["edge"] + 1
        if now_edge >= want:  # it passed before the call: late; the latest edge is the one served
            s["edge"] = now_edge
            s["edges_late"] += 1
            return True
        t_edge = s["clock_t0"] + want / s["clock_rate"]
        while time.perf_counter() < t_edge:
            time.sleep(max(0.0, min(t_edge - time.perf_counter(), 1e-3)))
        s["edge"] = want
        return False

    # the watchdog timer
    def create_watchdog_timer_task_ex(self, device_name, session_name, timeout):
        if device_name != "Dev1":
            raise DaqError(f"Device identifier is invalid: {device_name}", -200220)
        h, _ = self.create_task(session_name)
        task = self.state["tasks"][h]
        task["kind"] = "watchdog"
        task["wd"] = self.state["watchdog"] = {"timeout": timeout, "started": False, "reset_t": 0.0,
                                                "expired": False, "ao_state": math.nan, "do_state": None}
        return h, True

    def cfg_watchdog_ao_expir_states(self, handle, channel_names, expir_state, output_type):
        wd = self.state["tasks"][handle]["wd"]
        wd["ao_channel"], wd["ao_state"], wd["ao_type"] = channel_names, float(expir_state[0]), int(output_type[0])

    def cfg_watchdog_do_expir_states(self, handle, channel_names, expir_state):
        wd = self.state["tasks"][handle]["wd"]
        wd["do_channel"], wd["do_state"] = channel_names, int(expir_state[0]) == Level.HIGH.value

    def control_watchdog_task(self, handle, action):
        wd = self.state["tasks"][handle]["wd"]
        if action == 0:  # reset the timer
            device_outputs()  # an expiry before this reset stands
            wd["reset_t"] = time.perf_counter()
        elif action == 1:  # clear the expiration
            wd["expired"] = False
            wd["reset_t"] = time.perf_counter()

    def _refuse_when_expired(self):
        device_outputs()
        wd = self.state["watchdog"]
        if wd is not None and wd["expired"]:
            raise DaqError("Watchdog timer expired: the outputs are locked until it is cleared", WATCHDOG_EXPIRED)

    # I/O
    def read_analog_f64(self, handle, n, timeout, fill, data):
        s = self.state
        if s["fail_read"]:
            raise DaqError("Wait Until Done did not indicate all samples were acquired", s["fail_read"])
        task = s["tasks"][handle]
        assert task["started"], "reads must run on a started task"
        for i, ch in enumerate(task["chans"]):
            data[i] = s["ai_volts"][ch["phys"]]
        s["reads"] += 1
        return data, 1

    def write_analog_scalar_f64(self, handle, auto_start, timeout, value):
        s = self.state
        if s["fail_writes"] > 0:
            s["fail_writes"] -= 1
            raise DaqError("Device not reachable", -50405)
        if len(s["ao"]) == s["slow_write"][0]:  # (the n-th write, seconds): a write that stalls
            time.sleep(s["slow_write"][1])
        self._refuse_when_expired()
        task = s["tasks"][handle]
        ch = task["chans"][0]
        if not ch["min"] <= value <= ch["max"]:
            raise DaqError(f"Requested value is not a supported value: {value}", -200561)
        s["ao"].append(value)
        s["ao_out"] = value
        if task["timing"] is not None and task["timing"][1] == HWTSP:
            s["ao_writes_at_edge"].append(s["edge"])  # goes out at the next edge of its clock

    def write_digital_lines(self, handle, n, auto_start, timeout, layout, data):
        self._refuse_when_expired()
        self.state["do"].append(bool(data[0]))
        self.state["do_out"] = bool(data[0])
        return 1
