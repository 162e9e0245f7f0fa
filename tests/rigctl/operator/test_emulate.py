"""`rigctl emulate`: the simulated rig behind the serial and CAN backends, across processes."""
import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from drivers.backends.can import CanConfig, CanRig
from drivers.base import Command
from drivers.emulators.can_device import CanDevice, SlcanPty
from drivers.emulators.signals import FixedSignals
from rigctl.data.runs import open_run
from rigctl.studies.sweep import QUICK_SETS
from quick_session import session

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
# No load but the weight: the set point is then held to within the probes' noise and runout.
# The emulated valve is the paper loop's 10 kPa/V one (0.299 V floats the rotor at 99 um).
STEADY = ["--set", "sim.load.amplitude_N=0.0", "--set", "sim.valve_gain_Pa_per_V=1e4",
          "--set", "sim.initial_valve_voltage_V=0.299"]
# The host on a shared, loaded machine: a generous reply timeout, 1 kHz, no watchdog trip,
# and the paper's PID, whose gentle gains ride out the stalls of a loaded machine (the
# observer law needs a loop that keeps time: docs/control.md). This test is about the
# transport across processes, not the law.
HOST = ["--set", "loop.rate_hz=1000", "--set", "safety.max_consecutive_late=100000",
        "--set", 'control.law="pid"', "--set", "control.passive_valve_voltage_V=0.299"]


@pytest.fixture(scope="module")
def warm_table(tmp_path_factory):
    session(tmp_path_factory.mktemp("warm"), "loop.duration_s=0.01")


def _emulator(kind):
    proc = subprocess.Popen([sys.executable, "-m", "rigctl.cli", "emulate", kind, *FAST, *STEADY],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()
    second = proc.stdout.readline()
    if "simulated rig" not in first:
        proc.wait(timeout=30)
        raise AssertionError(f"rigctl emulate {kind} exited {proc.returncode}: {proc.stderr.read()}")
    return proc, first.split()[-1], second.split("rigctl run ")[1].split()


@pytest.mark.parametrize("kind,extra", [("serial", ["--set", "serial.timeout_s=0.5", "--set", "serial.write_timeout_s=0.5"]),
                                        ("can", ["--set", "can.timeout_s=0.5"])])
def test_a_session_holds_the_gap_of_the_emulated_rig_in_another_process(tmp_path, warm_table, kind, extra):
    emu, port, sets = _emulator(kind)
    try:
        assert port.startswith("/dev/pts/")
        r = subprocess.run([sys.executable, "-m", "rigctl.cli", "run", "--clock", "real", "--duration", "3",
                            "--out", str(tmp_path), "--quiet", *sets, *FAST, *HOST, *extra],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        emu.send_signal(signal.SIGINT)
        emu.communicate(timeout=30)
    run = open_run(next(tmp_path.iterdir()))
    assert run.config["rig"]["backend"] == kind
    f = run.session_frames  # the session's ticks, without the safe-state frame of its end
    # Missed deadlines on a loaded machine are counted, not failures; the session ran 3 s.
    assert len(f) > 500 and f["t_s"][-1] > 2.5 and not (f["safety"] == 2).any()
    assert np.isnan(f["true_gap_m"]).all()  # a device: no truth crosses the protocol
    steady = f[f["t_s"] > 1.0]
    assert abs(steady["gap_m"].mean() - 99e-6) < 2e-6
    assert np.ptp(steady["gap_m"]) < 10e-6
    assert 2500 < steady["supply_pressure_Pa"].mean() < 3500  # the film model's 3 kPa, through the volts


def test_the_can_device_answers_the_backend_on_a_virtual_bus_and_through_slcan():
    signals = FixedSignals((1.0, 2.0, 3.0, 4.0, 2.5, 2.3))
    device = CanDevice(signals, CanConfig(interface="virtual", channel="emu-test"), watchdog_s=0.2)
    device.serve_bus(can.Bus(interface="virtual", channel="emu-test"))
    rig = CanRig({"interface": "virtual", "channel": "emu-test"})

    class Clock:
        def now(self):
            return 0.0

    rig.open(Clock())
    try:
        s = rig.read()
        np.testing.assert_allclose(s.volts, signals.values, atol=1e-3)  # 16-bit counts over 10 V
        rig.write(Command(4.0, True))
        for _ in range(200):
            if signals.valve_V == pytest.approx(4.0, abs=1e-3):
                break
            time.sleep(0.005)
        assert signals.valve_V == pytest.approx(4.0, abs=1e-3) and signals.pump_on
        time.sleep(0.4)  # no SYNC for longer than the watchdog: the safe outputs of the last request
        assert signals.valve_V == 0.0 and not signals.pump_on
    finally:
        rig.close()
        device.stop()
    # The same device behind an slcan adapter on a pty, opened by python-can's slcan interface.
    pty = SlcanPty(CanDevice(signals))
    bus = can.Bus(interface="slcan", channel=pty.port, bitrate=500000, sleep_after_open=0)
    try:
        bus.send(can.Message(arbitration_id=0x080, data=[7], is_extended_id=False))
        got = [bus.recv(timeout=2.0) for _ in range(2)]
        assert [m.arbitration_id for m in got] == [0x181, 0x182]
        assert got[1].data[4] == 7  # the sequence number echoed
    finally:
        bus.shutdown()
        pty.stop()
