"""`rigctl emulate`: the simulated rig behind the serial and CAN backends, across processes, at the line's pace."""
import os
import shlex
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.backends.can import CanConfig, CanRig
from drivers.base import Command
from drivers.emulators.can_device import CanDevice, SerialCanPty, SlcanPty
from drivers.emulators.signals import FixedSignals
from rigctl.cli import main
from rigctl.config.loading import ConfigError
from rigctl.data.runs import open_run
from rigctl.operator.emulate import start_emulator
from rigctl.config.rig import load_rig_config
from rigctl.studies.sweep import QUICK_SETS
from quick_session import session

FAST = [a for s in QUICK_SETS for a in ("--set", s)]
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def warm_table(tmp_path_factory):
    session(tmp_path_factory.mktemp("warm"), "loop.duration_s=0.01")


def _emulator(kind, *args):
    """``rigctl emulate KIND ARGS`` in a process of its own: (process, port, the printed line's words)."""
    proc = subprocess.Popen([sys.executable, "-m", "rigctl.cli", "emulate", kind, *args, *FAST],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    first = proc.stdout.readline()
    second = proc.stdout.readline()
    if "simulated rig" not in first:
        proc.wait(timeout=30)
        raise AssertionError(f"rigctl emulate {kind} exited {proc.returncode}: {proc.stderr.read()}")
    return proc, first.split(" on ")[1].split(",")[0], shlex.split(second.split("connect a session: ", 1)[1])


@pytest.mark.parametrize("kind", ["serial", "can"])
def test_a_rehearsal_run_as_printed_holds_the_gap(tmp_path, warm_table, kind):
    # The shipped configuration's device, its line paced at the configuration's rate, and the
    # session it prints, as printed, started armed (the configurations say so) with the
    # start-up plan, on the real clock: the gap held within 5 um of the set point and 20 um
    # peak to peak when the loop kept its line's time (tools/bench/bench_links.py --rehearse,
    # 8 s on an otherwise idle machine: docs/benchmarks.md, "Links"). The suite shares a loaded
    # machine, where the pseudo-terminals' own latency grows: the loop falling behind, the
    # bound is three times that. On a machine loaded beyond its CPUs (other real-clock
    # sessions on the loop's CPU, a study on every core) a real-clock rehearsal measures the
    # machine, not the rig: a session that did not hold there is skipped with its figures.
    load_before = os.getloadavg()[0]
    emu, port, words = _emulator(kind, "--config", f"config/{kind}.toml")
    try:
        assert port.startswith("/dev/pts/") and words[:4] == ["rigctl", "run", "--config", f"config/{kind}.toml"]
        r = subprocess.run([sys.executable, "-m", "rigctl.cli", *words[1:], "--plan", "config/plans/startup.toml",
                            "--duration", "4.5", "--quiet", "--out", str(tmp_path), *FAST],
                           capture_output=True, text=True, timeout=180, cwd=ROOT)
    finally:
        emu.send_signal(signal.SIGINT)
        emu.communicate(timeout=30)
    load = max(load_before, os.getloadavg()[0])
    if r.returncode == 3 and load > (os.cpu_count() or 1):
        pytest.skip(f"machine loaded beyond its CPUs (load average {load:.1f} on {os.cpu_count()}): "
                    f"the rehearsal tripped ({r.stderr.strip().splitlines()[-1]})")
    assert r.returncode == 0, r.stdout + r.stderr
    run = open_run(next(tmp_path.iterdir()))
    assert run.config["rig"]["backend"] == kind and run.config["session"]["start"] == "armed"
    assert any(e["kind"] == "mark" and "start-up done" in e["detail"]["text"] for e in run.events)
    f = run.session_frames  # the session's ticks, without the safe-state frame of its end
    assert np.isnan(f["true_gap_m"]).all()  # a device: no truth crosses the protocol
    # The line keeps its time: no tick's read and write took less than the line's wire time.
    line = run.config[kind]
    rate = line["baudrate"] if kind == "serial" else line["bitrate"]
    # (serial: the 40 bytes' 400 bits; CAN: SYNC, GAPS and AUX without a stuff bit, 277 bits)
    assert np.percentile(f["compute_s"], 1) > {"serial": 400, "can": 277}[kind] / rate
    steady = f[f["t_s"] > 3.5]  # the ramp to 99 um ends near 3 s
    assert abs(steady["gap_m"].mean() - 99e-6) < 5e-6
    period = 1.0 / run.config["loop"]["rate_hz"]
    kept_time = f["missed_ticks"][-1] < 0.005 * len(f) and np.percentile(f["compute_s"], 99) < 0.8 * period
    if not kept_time and load > (os.cpu_count() or 1) and np.ptp(steady["gap_m"]) > 60e-6:
        pytest.skip(f"machine loaded beyond its CPUs (load average {load:.1f} on {os.cpu_count()}): "
                    f"p-p {np.ptp(steady['gap_m']) * 1e6:.1f} um, {f['missed_ticks'][-1]} missed")
    assert np.ptp(steady["gap_m"]) <= (20e-6 if kept_time else 60e-6)


def test_the_printed_line_says_what_the_host_needs(warm_table):
    # Over the default configuration: the backend, the terminal, the overrides but the
    # simulated rig's own, and what the observer law needs that only the simulated rig knows.
    sets = ["sim.load.amplitude_N=20.0", *QUICK_SETS]
    cfg, _ = load_rig_config(None, sets)
    emu = start_emulator(cfg, "serial", overrides=sets, priority=None)
    try:
        words = shlex.split(emu.connect)
        given = [words[i + 1] for i, w in enumerate(words) if w == "--set"]
        assert words[:2] == ["rigctl", "run"] and "--config" not in words
        assert not any(g.startswith("sim.") for g in given)
        assert "solver.n_r=21" in given and "rig.backend=serial" in given and f"serial.port={emu.port}" in given
        facts = emu.signals.rig.plant_facts()
        assert f"control.observer.rotor_mass_kg={facts.rotor_mass_kg:.6g}" in given
        assert f"control.observer.valve_gain_Pa_per_V={facts.valve_gain_Pa_per_V:.6g}" in given
        assert f"control.observer.design_load_N={facts.mean_load_N:.6g}" in given
        assert emu.rate_bps == 2e6 and emu.server.baudrate == 2e6
    finally:
        emu.stop()
    # A configuration that gives them is repeated, with the terminal only.
    cfg, _ = load_rig_config(ROOT / "config/can.toml", list(QUICK_SETS))
    emu = start_emulator(cfg, "can", config_path="config/can.toml", overrides=list(QUICK_SETS), priority=None)
    try:
        assert emu.connect == ("rigctl run --config config/can.toml " + " ".join(f"--set {q}" for q in QUICK_SETS
                                                                              if not q.startswith("sim."))
                               + f" --set can.interface=serial --set can.channel={emu.port}"
                               + f" --set control.observer.design_load_N={emu.signals.rig.plant_facts().mean_load_N:.6g}")
        assert emu.server.device.bitrate == 1e6
    finally:
        emu.stop()


def test_the_emulator_refuses_a_loop_rate_its_line_cannot_carry(warm_table, capsys, monkeypatch):
    cfg, _ = load_rig_config(None, list(QUICK_SETS))
    with pytest.raises(ConfigError, match=r"loop.rate_hz = 2000 Hz is more than the CAN bus carries.*"
                                          r"allowed: loop.rate_hz <= 1162.7 Hz"):
        start_emulator(cfg, "can", priority=None)
    monkeypatch.chdir(ROOT)
    assert main(["emulate", "can", "--config", "config/can.toml", "--bitrate", "500000"]) == 2
    assert "can.bitrate = 500000 bit/s take 86% of the period" in capsys.readouterr().err
    assert main(["emulate", "serial", "--bitrate", "1000000"]) == 2
    assert "--bitrate 1000000: the can line's rate; allowed only with 'rigctl emulate can'" in capsys.readouterr().err


def test_the_can_device_answers_the_backend_on_a_virtual_bus_and_through_the_adapters():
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
    # The same device behind an slcan adapter and behind a CAN-over-serial one on a pty, opened
    # by python-can's slcan and serial interfaces.
    for adapter, interface, kw in ((SlcanPty, "slcan", {"sleep_after_open": 0}), (SerialCanPty, "serial", {})):
        pty = adapter(CanDevice(signals))
        bus = can.Bus(interface=interface, channel=pty.port, bitrate=500000, **kw)
        try:
            bus.send(can.Message(arbitration_id=0x080, data=[7], is_extended_id=False))
            got = [bus.recv(timeout=2.0) for _ in range(2)]
            assert [m.arbitration_id for m in got] == [0x181, 0x182], interface
            assert got[1].data[4] == 7  # the sequence number echoed
            assert list(got[0].data) == list(struct.pack("<4H", *CanConfig().input_counts(signals.values[:4])))
        finally:
            bus.shutdown()
            pty.stop()
