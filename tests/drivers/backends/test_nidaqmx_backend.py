"""The nidaqmx backend through nidaqmx's own Task API, with the C driver layer emulated.

``nidaqmx.Task()`` gets its interpreter from ``nidaqmx.utils._select_interpreter``,
which instantiates ``nidaqmx._library_interpreter.LibraryInterpreter`` (the ctypes
binding of the NI-DAQmx C library). We replace that class with
:class:`EmulatedDaqmx`, so the real Task, channel collections, timing, in-stream
and stream reader/writer code run and only the C calls are emulated.
"""
from __future__ import annotations

import re

import nidaqmx
import nidaqmx._library_interpreter
import numpy as np
import pytest
from nidaqmx.errors import DaqError
from pydantic import ValidationError

from drivers.base import INPUT_CHANNELS, Command
from drivers.errors import DeviceError, DeviceTimeoutError
from drivers.backends.nidaqmx import NidaqmxConfig, NidaqmxRig

# DAQmx attribute ids used by the code under test.
ATTR_TASK_NAME = 0x1276
ATTR_TASK_NUM_CHANS = 0x2181
ATTR_READ_NUM_CHANS = 0x217B
ATTR_READ_RELATIVE_TO = 0x190A
ATTR_READ_OFFSET = 0x190B


class EmulatedDaqmx:
    """Stands in for the NI-DAQmx C library: a device ``Dev1`` with ai0..7, ao0..1, port0."""

    def __init__(self) -> None:
        state = _STATE
        self.state = state

    def __getattr__(self, name: str):  # anything the backend should not need
        raise NotImplementedError(f"emulated DAQmx: {name} is not emulated")

    # tasks
    def create_task(self, name):
        s = self.state
        s["next"] += 1
        h = s["next"]
        s["tasks"][h] = {"name": name or f"_unnamedTask<{h}>", "chans": [], "kind": None,
                         "started": False, "attrs": {}, "timing": None}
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

    def clear_task(self, handle):
        self.state["calls"].append(("clear_task", handle))
        self.state["tasks"].pop(handle)

    def start_task(self, handle):
        self.state["tasks"][handle]["started"] = True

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
        self.state["tasks"][handle]["timing"] = (rate, mode, samps)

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
        ch = s["tasks"][handle]["chans"][0]
        if not ch["min"] <= value <= ch["max"]:
            raise DaqError(f"Requested value is not a supported value: {value}", -200561)
        s["ao"].append(value)

    def write_digital_lines(self, handle, n, auto_start, timeout, layout, data):
        self.state["do"].append(bool(data[0]))
        return 1


_PHYS = {"ai": r"Dev1/ai[0-7]", "ao": r"Dev1/ao[01]", "do": r"Dev1/port0/line[0-7]"}
_STATE: dict = {}


@pytest.fixture()
def daq(monkeypatch):
    """Emulated driver layer; returns its state dict (volts per physical AI channel, writes)."""
    _STATE.clear()
    _STATE.update(
        next=0, tasks={}, calls=[], reads=0, ao=[], do=[], fail_read=0, fail_writes=0,
        ai_volts={f"Dev1/ai{i}": 0.5 + i for i in range(8)},
    )
    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", EmulatedDaqmx)
    return _STATE


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        self.t += 0.001
        return self.t


def test_channels_created_in_input_order_and_read_maps_physical_channels(daq):
    # Wire the inputs to physical channels out of order: the sample must still be
    # in INPUT_CHANNELS order.
    phys = {n: f"Dev1/ai{5 - i}" for i, n in enumerate(INPUT_CHANNELS)}
    rig = NidaqmxRig({"ai_channels": phys, "terminal_config": "diff", "ai_min_V": 0, "ai_max_V": 10})
    rig.open(Clock())
    ai = next(t for t in daq["tasks"].values() if t["kind"] == "ai")
    assert [c["name"] for c in ai["chans"]] == list(INPUT_CHANNELS)
    assert [c["phys"] for c in ai["chans"]] == [phys[n] for n in INPUT_CHANNELS]
    assert {c["terminal"] for c in ai["chans"]} == {nidaqmx.constants.TerminalConfiguration.DIFF.value}
    assert {(c["min"], c["max"]) for c in ai["chans"]} == {(0.0, 10.0)}
    assert ai["timing"] is None  # on-demand by default
    s = rig.read()
    np.testing.assert_array_equal(s.volts, [5.5, 4.5, 3.5, 2.5, 1.5, 0.5])
    assert s.t == pytest.approx(0.001)
    # the sample is a copy: the next read must not change it
    daq["ai_volts"]["Dev1/ai5"] = 9.0
    s2 = rig.read()
    assert s.volts[0] == 5.5 and s2.volts[0] == 9.0 and s2.t > s.t
    rig.close()


def test_open_goes_safe_write_and_close_safe(daq):
    rig = NidaqmxRig({"safe_valve_voltage_V": 1.25, "safe_pump_on": False})
    rig.open(Clock())
    assert daq["ao"] == [1.25] and daq["do"] == [False]
    rig.write(Command(valve_voltage_V=3.0, pump_on=True))
    rig.write(Command(valve_voltage_V=3.5, pump_on=True))  # pump unchanged: not rewritten
    rig.write(Command(valve_voltage_V=99.0, pump_on=True))  # clamped to valve_max_V
    assert daq["ao"] == [1.25, 3.0, 3.5, 10.0] and daq["do"] == [False, True]
    rig.close()
    assert daq["ao"][-1] == 1.25 and daq["do"][-1] is False
    assert daq["tasks"] == {}  # every task cleared
    rig.close()  # second close is harmless


def test_pump_active_low_inverts_line(daq):
    rig = NidaqmxRig({"pump_active_high": False})
    rig.open(Clock())
    rig.write(Command(0.0, True))
    assert daq["do"] == [True, False]  # safe (off) -> high line; on -> low line
    rig.close()


def test_hardware_timing_reads_most_recent_sample(daq):
    rig = NidaqmxRig({"timing": "hardware", "sample_rate_Hz": 5000, "buffer_samples": 2000})
    rig.open(Clock())
    ai = next(t for t in daq["tasks"].values() if t["kind"] == "ai")
    assert ai["timing"] == (5000.0, nidaqmx.constants.AcquisitionType.CONTINUOUS.value, 2000)
    assert ai["attrs"][ATTR_READ_RELATIVE_TO] == nidaqmx.constants.ReadRelativeTo.MOST_RECENT_SAMPLE.value
    assert ai["attrs"][ATTR_READ_OFFSET] == -1
    assert ai["started"]
    rig.read()
    rig.close()


def test_bad_physical_channel_is_a_device_error_and_releases_tasks(daq):
    phys = {n: f"Dev1/ai{i}" for i, n in enumerate(INPUT_CHANNELS)}
    phys["supply_pressure"] = "Dev9/ai0"
    rig = NidaqmxRig({"ai_channels": phys})
    with pytest.raises(DeviceError, match=r"Dev9/ai0.*-200170"):
        rig.open(Clock())
    assert daq["tasks"] == {}


def test_read_timeout_and_failing_safe_state(daq):
    rig = NidaqmxRig()
    rig.open(Clock())
    daq["fail_read"] = -200284
    with pytest.raises(DeviceTimeoutError, match="-200284"):
        rig.read()
    daq["fail_read"] = -50405
    with pytest.raises(DeviceError, match="read AI task failed"):
        rig.read()
    # one failed write: safe_state retries and succeeds without raising
    daq["fail_writes"] = 1
    rig.safe_state()
    assert daq["ao"][-1] == 0.0
    # unreachable: two failures raise, and close still clears the tasks
    daq["fail_writes"] = 2
    with pytest.raises(DeviceError, match="Device not reachable"):
        rig.close()
    assert daq["tasks"] == {}


def test_missing_driver_is_a_clear_device_error(monkeypatch):
    from nidaqmx.errors import DaqNotFoundError

    class NoDriver:
        def __init__(self) -> None:
            raise DaqNotFoundError("Could not find an installation of NI-DAQmx.")

    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", NoDriver)
    with pytest.raises(DeviceError, match="NI-DAQmx driver not found"):
        NidaqmxRig().open(Clock())


@pytest.mark.parametrize(
    "cfg, key",
    [
        ({"ai_channels": {"gap_1": "Dev1/ai0"}}, "missing"),
        ({"ai_channels": {n: "Dev1/ai0" for n in INPUT_CHANNELS}}, "more than once"),
        ({"terminal_config": "single"}, "terminal_config"),
        ({"ai_min_V": 5, "ai_max_V": 1}, "ai_min_V"),
        ({"timeout_s": 0}, "timeout_s"),
        ({"safe_valve_voltage_V": 12}, "safe_valve_voltage_V=12"),
        ({"sample_rate": 1000}, "sample_rate"),
    ],
)
def test_bad_config_names_the_key(cfg, key):
    with pytest.raises(ValidationError, match=key):
        NidaqmxConfig.model_validate(cfg)
