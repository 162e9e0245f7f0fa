"""The emulated links: a tick's exchange beside its line budget, and the rehearsals on them.

Exchanges (the default): for each line (protocol and rate), an emulated device with fixed
voltages in a process of its own, paced at the line's rate, and the backend in this one doing
a read and a write (a tick's exchange) every period at a loop rate the line carries. It prints
the budget's time a tick (the wire, and the replies' latency) and the measured exchange (p50,
p99), so the emulated device's own cost (a pseudo-terminal, Python on both ends) shows beside
the line's.

Rehearsals (``--rehearse``): ``rigctl emulate KIND --config config/KIND.toml`` and the line it
prints, run as printed with ``--plan config/plans/startup.toml --duration S`` (8 s): the last
2 s of the gap (mean error from the set point, peak to peak), the deadlines missed, and the
tick's read, law and write (``compute_s``: p50, p99).

    .venv/bin/python tools/bench/bench_links.py [--ticks 2000] [--rehearse] [--seconds 8] [--runs 1] [--out DIR]

Timings: run it with nothing else running on the machine. No assertions: the figures depend on the machine.
"""
from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.backends.can import CanConfig, CanRig, can_budget
from drivers.backends.serial import SerialConfig, SerialRig, serial_budget
from drivers.base import Command
from rigctl.data.runs import open_run

ROOT = Path(__file__).resolve().parents[2]
#: (name, backend, its section, loop rate, Hz)
LINES = (
    ("serial ascii, 115200 baud", "serial", {"protocol": "ascii", "baudrate": 115200}, 50.0),
    ("serial binary, 115200 baud", "serial", {"protocol": "binary", "baudrate": 115200}, 100.0),
    ("serial binary, 2 Mbaud", "serial", {"protocol": "binary", "baudrate": 2_000_000}, 1000.0),
    ("serial binary, 2 Mbaud", "serial", {"protocol": "binary", "baudrate": 2_000_000}, 2000.0),
    ("CAN, 500 kbit/s", "can", {"bitrate": 500_000}, 500.0),
    ("CAN, 1 Mbit/s", "can", {"bitrate": 1_000_000}, 1000.0),
    ("CAN, 1 Mbit/s, serial adapter", "can", {"bitrate": 1_000_000, "interface": "serial"}, 1000.0),
)
_DEVICE = """
import sys, time
from drivers.emulators.signals import FixedSignals
kind, rate = sys.argv[1], float(sys.argv[2])
if kind == "serial":
    from drivers.emulators.serial_device import SerialEmulator
    server = SerialEmulator.start(baudrate=rate, priority=20)
elif kind == "can":
    from drivers.emulators.can_device import CanDevice, SlcanPty
    server = SlcanPty(CanDevice(FixedSignals(), bitrate=rate), priority=20)
else:
    from drivers.emulators.can_device import CanDevice, SerialCanPty
    server = SerialCanPty(CanDevice(FixedSignals(), bitrate=rate), priority=20)
print(server.port, flush=True)
sys.stdin.read()
"""


class _Clock:
    def now(self) -> float:
        return time.perf_counter()


def exchange(backend: str, section: dict, rate_hz: float, ticks: int) -> dict:
    """A read and a write every period against a paced device in another process."""
    line_rate = section.get("baudrate") or section.get("bitrate")
    section = dict(section)
    interface = section.pop("interface", "slcan")
    device = backend if interface == "slcan" else "serial-can"
    dev = subprocess.Popen([sys.executable, "-c", _DEVICE, device, str(line_rate)], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, cwd=ROOT)
    port = dev.stdout.readline().strip()
    if backend == "serial":
        cfg = SerialConfig(port=port, timeout_s=0.5, **section)
        rig, budget = SerialRig(cfg), serial_budget(cfg)
    else:
        cfg = CanConfig(interface=interface, channel=port, timeout_s=0.5, **section)
        rig, budget = CanRig(cfg), can_budget(cfg)
    took = np.empty(ticks)
    try:
        rig.open(_Clock())
        period_ns = round(1e9 / rate_hz)
        t_next = time.perf_counter_ns()
        for k in range(ticks):
            t0 = time.perf_counter_ns()
            rig.read()
            rig.write(Command(1.0, True))
            took[k] = (time.perf_counter_ns() - t0) * 1e-3
            t_next += period_ns
            while time.perf_counter_ns() < t_next:
                pass
    finally:
        rig.close()
        dev.stdin.close()
        dev.wait(timeout=10)
    took = took[ticks // 10:]
    return {"budget_us": budget.tick_time_s * 1e6, "share": budget.fraction(rate_hz),
            "p50_us": float(np.median(took)), "p99_us": float(np.percentile(took, 99))}


def rehearse(kind: str, seconds: float, out: Path) -> dict:
    """``rigctl emulate KIND --config config/KIND.toml``, and the printed line with the start-up plan."""
    emu = subprocess.Popen([sys.executable, "-m", "rigctl.cli", "emulate", kind, "--config", f"config/{kind}.toml"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        emu.stdout.readline()
        line = emu.stdout.readline().split("connect a session: ", 1)[1]
        words = shlex.split(line)
        run = subprocess.run([sys.executable, "-m", "rigctl.cli", *words[1:], "--plan", "config/plans/startup.toml",
                              "--duration", str(seconds), "--quiet", "--out", str(out)],
                             capture_output=True, text=True, cwd=ROOT, timeout=300)
    finally:
        emu.terminate()
        emu.wait(timeout=30)
    folder = sorted(out.iterdir())[-1]
    f = open_run(folder).session_frames
    last = f["t_s"] > f["t_s"][-1] - 2.0
    gap, sp = f["gap_m"][last], f["set_point_m"][last]
    return {"line": line.strip(), "exit": run.returncode, "mean_um": float((gap - sp).mean() * 1e6),
            "pp_um": float(np.ptp(gap) * 1e6), "missed": int(f["missed_ticks"][-1]), "ticks": len(f),
            "tick_p50_us": float(np.median(f["compute_s"]) * 1e6),
            "tick_p99_us": float(np.percentile(f["compute_s"], 99) * 1e6)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000, help="exchanges per line (default 2000)")
    ap.add_argument("--rehearse", action="store_true", help="the rehearsals instead of the exchanges")
    ap.add_argument("--seconds", type=float, default=8.0, help="rehearsal length, s (default 8)")
    ap.add_argument("--runs", type=int, default=1, help="rehearsals of each kind (default 1)")
    ap.add_argument("--out", help="keep the rehearsals' run folders here (default: a temporary folder)")
    args = ap.parse_args()
    if args.rehearse:
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(args.out or tmp)
            print(f"{'rehearsal':<8s} {'exit':>4s} {'mean err':>9s} {'p-p':>8s} {'missed':>13s} {'tick p50':>9s} "
                  f"{'p99':>8s}   (last 2 s of {args.seconds:g} s)")
            for n in range(args.runs):
                for kind in ("serial", "can"):
                    r = rehearse(kind, args.seconds, root / f"{kind}-{n}")
                    print(f"{kind:<8s} {r['exit']:4d} {r['mean_um']:+7.2f}um {r['pp_um']:6.2f}um "
                          f"{r['missed']:6d}/{r['ticks']:<6d} {r['tick_p50_us']:7.0f}us {r['tick_p99_us']:6.0f}us",
                          flush=True)
            print(f"(connect lines as printed, e.g. {r['line']})")
        return 0
    print(f"{'line':<28s} {'loop':>7s} {'budget a tick':>18s} {'exchange p50':>13s} {'p99':>8s}")
    for name, backend, section, rate in LINES:
        r = exchange(backend, section, rate, args.ticks)
        print(f"{name:<28s} {rate:5.0f}Hz {r['budget_us']:7.0f}us ({r['share']:4.0%}) {r['p50_us']:10.0f}us "
              f"{r['p99_us']:6.0f}us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
