"""A device that does not answer is a failed read in every state: the session trips after
``safety.max_failed_reads`` and ends tripped (exit 3), armed or running, serial or CAN."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from drivers.emulators.serial_device import SerialEmulator
from drivers.emulators.signals import FixedSignals
from rigctl.cli.run import ending_message
from rigctl.data.runs import open_run
from rigctl.config.rig import load_rig_config
from rigctl.session.run import run_session
from rigctl.studies.sweep import QUICK_SETS

_channels = itertools.count()
# The paper's PID (no plant model to design), a short real-clock session that sleeps to its
# deadlines, and a reply timeout of 10 ms: a silent device costs 30 ms a tick (the read, and
# the safe state tried twice). No lateness or stall trips: a loaded test machine has both.
HOST = ['control.law="pid"', "loop.rate_hz=1000", 'loop.wait="sleep"', "loop.duration_s=0.6",
        "safety.max_failed_reads=3", "safety.max_consecutive_late=0", "safety.max_stall_s=0",
        "control.passive_valve_voltage_V=0.3", *QUICK_SETS]


class GoesSilent(FixedSignals):
    """Probes at 100 um, 25 kPa, 23 degC; the device stops answering after ``reads`` reads."""

    def __init__(self, reads: int) -> None:
        super().__init__((2.0, 2.0, 2.0, 2.0, 2.5, 2.3))
        self.reads = reads
        self.emulator: SerialEmulator | None = None

    def volts(self) -> np.ndarray:
        self.reads -= 1
        if self.reads <= 0 and self.emulator is not None:
            self.emulator.mode = "silent"
        return super().volts()


def _session(tmp_path, sets):
    cfg, raw = load_rig_config(None, [f'recording.root="{tmp_path}"', *HOST, *sets])
    return run_session(cfg, raw, progress=False)


@pytest.mark.parametrize("start", ["armed", "running"])
def test_a_serial_device_that_stops_answering_trips_the_session(tmp_path, start):
    signals = GoesSilent(reads=150)
    emu = SerialEmulator.start(signals=signals, baudrate=2_000_000)
    signals.emulator = emu
    try:
        res = _session(tmp_path, ['rig.backend="serial"', f'serial.port="{emu.port}"', "serial.timeout_s=0.01",
                                  f'session.start="{start}"', "control.valve_max_V=1.0"])
    finally:
        emu.stop()
    s = res.summary
    assert s["ended"] == "tripped" and s["exit_status"] == 3
    assert s["trip_cause"] == "read_failed" and "3 failed reads in a row" in s["trip_reason"]
    assert s["trips"] == 1
    # The device never confirmed the safe state after it fell silent: said, not raised.
    assert "could not drive" in s["rig_close_error"] and "no reply" in s["rig_close_error"]
    assert "did not confirm its safe state" in ending_message(s)
    f = open_run(res.run_dir).session_frames
    failed = np.isnan(f["raw_gap_1_V"])
    first = int(np.nonzero(~failed)[0][-1]) + 1  # silent from here to the end
    assert first >= 100  # (a loaded machine may time out a read before: one, not three in a row)
    tripped = np.nonzero(f["safety"] == 2)[0]
    assert tripped[0] == first + 2  # the third failed read in a row
    assert (f["valve_voltage_V"][tripped] == 0.0).all() and (f["pump_on"][tripped] == 0).all()


def test_a_can_session_with_nothing_on_the_bus_trips(tmp_path):
    res = _session(tmp_path, ['rig.backend="can"', 'can.interface="virtual"',
                              f'can.channel="nobody-{next(_channels)}"', "can.timeout_s=0.01",
                              'session.start="armed"'])
    s = res.summary
    assert s["ended"] == "tripped" and s["exit_status"] == 3 and s["trip_cause"] == "read_failed"
    f = open_run(res.run_dir).session_frames
    assert np.isnan(f["raw_gap_1_V"]).all()
    assert int(np.argmax(f["safety"] == 2)) == 2  # the third tick: three failed reads
    assert "rig_close_error" not in s  # a CAN command needs no answer: the safe frame went out
