"""The nidaqmx backend through nidaqmx's own Task API, with the C driver layer emulated
(tests/helpers/daqmx.py: the real Task, channel collections, timing, in-stream, stream
reader/writer and watchdog code run; only the C calls are emulated)."""
from __future__ import annotations

import ctypes
import threading
import time

import nidaqmx
import nidaqmx._lib
import numpy as np
import pytest
from nidaqmx.constants import AcquisitionType
from nidaqmx.errors import DaqError
from pydantic import ValidationError

import daqmx
from daqmx import ATTR_CONV_LATE_ERRORS_TO_WARNINGS, ATTR_READ_OFFSET, ATTR_READ_RELATIVE_TO, device_outputs
from drivers.backends import nidaqmx_rt
from drivers.backends.nidaqmx import NidaqmxConfig, NidaqmxRig
from drivers.base import INPUT_CHANNELS, Command
from drivers.channels import ChannelMap
from drivers.errors import CalibrationError, DeviceError, DeviceTimeoutError


@pytest.fixture()
def daq(monkeypatch):
    """Emulated driver layer; returns its state dict (volts per physical AI channel, writes)."""
    return daqmx.emulate(monkeypatch)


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
    assert ai["timing"][:3] == (5000.0, nidaqmx.constants.AcquisitionType.CONTINUOUS.value, 2000)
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
    class NoDriver:
        def __init__(self) -> None:
            raise nidaqmx.errors.DaqNotFoundError("Could not find an installation of NI-DAQmx.")

    monkeypatch.setattr(nidaqmx._library_interpreter, "LibraryInterpreter", NoDriver)
    with pytest.raises(DeviceError, match="NI-DAQmx driver not found"):
        NidaqmxRig().open(Clock())


def test_the_watchdog_drives_the_safe_outputs_when_the_host_stops(daq):
    # Expiration states: the safe valve voltage and the pump line's safe level; every write
    # resets the timer; a host that stops writing (killed, hung: no close) leaves the device
    # on them within the timeout, and its writes are refused until a new open clears it.
    rig = NidaqmxRig({"safe_valve_voltage_V": 0.5, "safe_pump_on": False, "pump_active_high": False,
                      "watchdog_timeout_s": 0.05})
    rig.open(Clock())
    wd = daq["watchdog"]
    assert not wd["started"] and wd["timeout"] == 0.05  # the set-up after open may take longer
    time.sleep(0.1)
    assert device_outputs() == (0.5, True) and not wd["expired"]  # safe since open, unwatched
    rig.safe_state()  # the loop's first tick
    assert wd["started"]
    assert (wd["ao_channel"], wd["ao_state"]) == ("Dev1/ao0", 0.5)
    assert (wd["do_channel"], wd["do_state"]) == ("Dev1/port0/line0", True)  # pump off = high, active low
    for _ in range(5):  # a loop writing every few ms keeps it from expiring
        rig.write(Command(4.0, True))
        time.sleep(0.01)
        assert device_outputs() == (4.0, False)
    deadline = time.monotonic() + 5.0
    while device_outputs() != (0.5, True) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert device_outputs() == (0.5, True) and wd["expired"]
    with pytest.raises(DeviceError, match="Watchdog timer expired"):
        rig.write(Command(4.0, True))
    rig._release()  # the dead host's tasks go with its process
    again = NidaqmxRig({"watchdog_timeout_s": 0.05})
    again.open(Clock())  # clears the expiration: the outputs answer again
    again.write(Command(2.0, True))
    assert device_outputs() == (2.0, True)
    again.close()
    assert daq["tasks"] == {}


def test_the_safe_outputs_are_the_valve_voltage_through_its_calibration(daq):
    # safe_valve_voltage_V is valve volts, as every tick's command: behind an amplifier of gain
    # 2 the safe state and the watchdog's expiration state both drive the AO to half of it.
    cm = ChannelMap({"valve": {"unit": "V", "gain": 2.0, "min_V": -10.0, "max_V": 10.0}})
    rig = NidaqmxRig({"safe_valve_voltage_V": 3.0, "watchdog_timeout_s": 1.0}, channel_map=cm)
    rig.open(Clock())
    assert daq["watchdog"]["ao_state"] == pytest.approx(1.5)
    rig.write(Command(4.0, True))
    rig.safe_state()
    assert device_outputs() == (pytest.approx(1.5), False)
    rig.close()
    with pytest.raises(CalibrationError, match=r"safe_valve_voltage_V=12.0 V is outside the allowed range"):
        NidaqmxRig({"safe_valve_voltage_V": 12})


def test_no_watchdog_task_when_its_timeout_is_zero(daq):
    rig = NidaqmxRig({"watchdog_timeout_s": 0})
    rig.open(Clock())
    assert daq["watchdog"] is None and len(daq["tasks"]) == 3
    rig.close()


def test_hardware_timed_single_point_paces_reads_and_outputs_on_one_clock(daq):
    rig = NidaqmxRig({"timing": "hw_single_point", "watchdog_timeout_s": 1.0})
    with pytest.raises(DeviceError, match="must take its clock from the rig"):
        rig.open(Clock())  # without the loop's rate there is no clock to run
    # 50 Hz: a clock slow enough that a loaded test machine keeps its edges
    assert rig.sample_clock(2e-2).period_s == 2e-2
    rig.open(Clock())
    ai = next(t for t in daq["tasks"].values() if t["kind"] == "ai")
    ao = next(t for t in daq["tasks"].values() if t["kind"] == "ao")
    assert ai["timing"][:2] == (50.0, AcquisitionType.HW_TIMED_SINGLE_POINT.value)
    assert ao["timing"][0] == 50.0 and ao["timing"][1] == AcquisitionType.HW_TIMED_SINGLE_POINT.value
    assert ao["timing"][3] == "/Dev1/ai/SampleClock"  # the valve goes out on the inputs' clock
    assert ai["rt"][ATTR_CONV_LATE_ERRORS_TO_WARNINGS] is True
    starts = [k for c, k in daq["calls"] if c == "start_task"]
    assert starts.index("ao") < starts.index("ai")  # the AO waits for the AI's clock
    clock = rig.sample_clock(2e-2)
    clock.wait()
    on_time = [clock.wait() for _ in range(5)]
    edge = daq["edge"]
    rig.read()
    rig.write(Command(1.0, True))
    assert daq["ao_writes_at_edge"][-1] == edge
    time.sleep(3.5 * 2e-2)  # a tick that overran three periods
    assert clock.wait() is True and daq["edge"] >= edge + 3
    assert on_time.count(True) <= 1  # at most the machine's own hiccup
    rig.close()


def test_no_sample_clock_without_hardware_timed_single_point(daq):
    assert NidaqmxRig().sample_clock(1e-3) is None
    assert NidaqmxRig({"timing": "hardware"}).sample_clock(1e-3) is None


def test_the_real_time_calls_reach_the_c_library_when_nidaqmx_does_not_wrap_them(monkeypatch):
    # nidaqmx 1.7's interpreter has neither call: they go to DAQmxWaitForNextSampleClock and
    # DAQmxSetRealTimeConvLateErrorsToWarnings through nidaqmx's library importer, with the
    # interpreter's own error check. Here a stand-in C library answers.
    calls = []

    class CFunction:
        def __init__(self, name, result):
            self.name, self.result, self.argtypes = name, result, None
            self.arg_lock = threading.Lock()

        def __call__(self, *args):
            calls.append((self.name, args))
            if self.name == "DAQmxWaitForNextSampleClock":
                args[2]._obj.value = True  # isLate, through the pointer the caller passed
            return self.result

    class Library:
        DAQmxWaitForNextSampleClock = CFunction("DAQmxWaitForNextSampleClock", 0)
        DAQmxSetRealTimeConvLateErrorsToWarnings = CFunction("DAQmxSetRealTimeConvLateErrorsToWarnings", 0)

    class Interpreter:
        def __init__(self):
            self.checked = []

        def check_for_error(self, code):
            self.checked.append(code)
            if code < 0:
                raise DaqError("timed out", code)

    class Task:
        _interpreter = Interpreter()
        _handle = 7

    monkeypatch.setattr(nidaqmx._lib.lib_importer, "_windll", Library())
    monkeypatch.setattr(nidaqmx._lib.lib_importer, "_task_handle", ctypes.c_void_p)
    assert nidaqmx_rt.wait_for_next_sample_clock(Task, 0.25) is True
    name, args = calls[-1]
    assert name == "DAQmxWaitForNextSampleClock" and args[:2] == (7, 0.25)
    nidaqmx_rt.report_late_samples_as_warnings(Task)
    assert calls[-1][0] == "DAQmxSetRealTimeConvLateErrorsToWarnings" and bool(calls[-1][1][1].value)
    Library.DAQmxWaitForNextSampleClock.result = -200284
    with pytest.raises(DaqError, match="timed out"):
        nidaqmx_rt.wait_for_next_sample_clock(Task, 0.25)
    Library.DAQmxWaitForNextSampleClock.result = 209802  # the warning of a late sample: no error
    assert nidaqmx_rt.wait_for_next_sample_clock(Task, 0.25) is True


@pytest.mark.parametrize(
    "cfg, key",
    [
        ({"ai_channels": {"gap_1": "Dev1/ai0"}}, "missing"),
        ({"ai_channels": {n: "Dev1/ai0" for n in INPUT_CHANNELS}}, "more than once"),
        ({"terminal_config": "single"}, "terminal_config"),
        ({"ai_min_V": 5, "ai_max_V": 1}, "ai_min_V"),
        ({"timeout_s": 0}, "timeout_s"),
        ({"sample_rate": 1000}, "sample_rate"),
        ({"timing": "single_point"}, "timing"),
        ({"watchdog_timeout_s": -1}, "watchdog_timeout_s"),
    ],
)
def test_bad_config_names_the_key(cfg, key):
    with pytest.raises(ValidationError, match=key):
        NidaqmxConfig.model_validate(cfg)
