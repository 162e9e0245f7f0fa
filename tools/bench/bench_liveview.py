"""Benchmark of the live view's cost and of replay to .rrd.

1. Virtual clock: ticks per second of a recorded loop (a first-order plant behind the
   default channel map, PID, estimator, safety, recorder) with the live view off and on
   (logging every frame to an .rrd file sink). Target: on is at most 10 % slower.
2. Replay of a 60 s, 1 kHz recorded run to an .rrd. Target: under 5 s.

Medians over a few repeats; figures only, no assertions.

    python tools/bench/bench_liveview.py [--seconds 30] [--repeats 5] [--rate 2000]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from drivers.base import Command, RawSample, Rig, Truth  # noqa: E402
from drivers.channels import ChannelMap  # noqa: E402
from drivers.registry import register_backend  # noqa: E402
from rigctl.config.loading import validate  # noqa: E402
from rigctl.control.frame import DTYPE, FIELD_NAMES, INDEX  # noqa: E402
from rigctl.session.fanout import fan_out  # noqa: E402
from rigctl.view.liveview import LiveView  # noqa: E402
from rigctl.playback import replay_to_viewer  # noqa: E402
from rigctl.config.rig import RigConfig  # noqa: E402
from rigctl.data.run_folder import create_run  # noqa: E402
from rigctl.session.run import build_loop, build_rig  # noqa: E402

UM = 1e-6


class BenchPlant(Rig):
    """First-order gap plant (20 um + 8 um/V, 4 ms) with a little deterministic dither."""

    name = "bench_plant"

    def __init__(self, config=None, **kwargs):
        self.h, self.v, self.k = 40 * UM, 0.0, 0
        self.volts = np.zeros(6)

    def open(self, clock):
        self.clock = clock
        self.alpha = 1 - math.exp(-clock.period_s / 4e-3)

    def read(self):
        self.k += 1
        d = 1e-4 * (self.k % 3)
        v = self.h / 50e-6 + d
        return RawSample(self.clock.now(), np.array([v, v + d, v - d, v, self.v + d, 4.0]))

    def write(self, command: Command):
        self.v = command.valve_voltage_V
        self.h += (20 * UM + 8 * UM * self.v - self.h) * self.alpha

    def safe_state(self):
        self.write(Command(0.0, False))

    def close(self):
        pass

    def truth(self):
        return Truth(self.h, 0.0, -50.0, 50.0, 1e4 * self.v, 3.0, False)


def loop_rate(seconds: float, rate_hz: float, live: str | None, root: str) -> tuple[float, dict]:
    """Ticks/s of a recorded loop; ``live``: None (off), "publish" (the loop's publish fans
    out to the live view) or "batch" (the recorder's on_batch feeds the live view)."""
    cfg = validate(RigConfig, {"rig": {"backend": "bench_plant"},
                               "loop": {"clock": "virtual", "rate_hz": rate_hz, "duration_s": seconds},
                               "control": {"set_point_m": 60e-6}})
    raw = cfg.model_dump(mode="json", exclude_none=True)
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm)
    view = LiveView([f"rrd:{root}/live.rrd"], rate_hz=rate_hz) if live else None
    on_batch = view.publish_batch if live == "batch" else None
    with create_run(root, config=raw, fsync_interval_s=None, on_batch=on_batch) as run:
        pub = fan_out(run.publish, view.publish if live == "publish" else None)
        ev = fan_out(lambda t, k, d: run.event(k, t, **d), view.event if view else None)
        loop = build_loop(cfg, rig, cm, pub, ev)
        t0 = time.perf_counter()
        s = loop.run(seconds)
        rate = s["ticks"] / (time.perf_counter() - t0)
    stats = view.close() if view else {}
    return rate, stats


def synthetic_run(root: str, seconds: float = 60.0, rate_hz: float = 1000.0) -> Path:
    ints = {i for i, n in enumerate(FIELD_NAMES) if DTYPE[n].kind == "i"}
    base = [0 if i in ints else 1.0 for i in range(len(FIELD_NAMES))]
    with create_run(root, "replay-bench", {"loop": {"rate_hz": rate_hz}}, fsync_interval_s=None) as run:
        for k in range(int(seconds * rate_hz)):
            f = list(base)
            f[INDEX["t_s"]] = k / rate_hz
            f[INDEX["tick"]] = k
            f[INDEX["gap_m"]] = 40e-6 + 1e-6 * math.sin(k * 1e-2)
            f[INDEX["true_gap_m"]] = math.nan
            run.publish(tuple(f))
            if k % 20000 == 0:
                time.sleep(0.05)  # let the writer keep up (its hand-off is bounded)
    return run.path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="rig time per loop run, s")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rate", type=float, default=2000.0, help="loop rate, Hz")
    a = ap.parse_args()
    register_backend("bench_plant", BenchPlant, replace=True)
    print(f"live view bench: python {sys.version.split()[0]}, loop {a.rate:g} Hz, {a.seconds:g} s of rig "
          f"time per run, median of {a.repeats}")
    rates: dict = {None: [], "publish": [], "batch": []}
    shown: dict = {"publish": [], "batch": []}
    for _ in range(a.repeats):
        # Interleaved so drifts of a shared machine hit every variant alike.
        for mode in rates:
            with tempfile.TemporaryDirectory() as tmp:
                r, st = loop_rate(a.seconds, a.rate, mode, tmp)
                rates[mode].append(r)
                if mode:
                    shown[mode].append((st["shown"], st["dropped"] + st["thinned_under_load"]))
    m_off = statistics.median(rates[None])
    print(f"  live view off:                        {m_off:10,.0f} ticks/s   (runs: {', '.join(f'{x:,.0f}' for x in rates[None])})")
    for mode, label in (("publish", "on, fed by loop publish:    "), ("batch", "on, fed by recorder batches:")):
        m = statistics.median(rates[mode])
        print(f"  live view {label} {m:10,.0f} ticks/s   slowdown {100 * (1 - m / m_off):5.1f} %  (runs: "
              f"{', '.join(f'{x:,.0f}' for x in rates[mode])}; shown/not shown: {shown[mode]})")
    print("  (target: at most 10 % slower)")
    with tempfile.TemporaryDirectory() as tmp:
        path = synthetic_run(tmp)
        walls = []
        for i in range(a.repeats):
            res = replay_to_viewer(path, [f"rrd:{tmp}/replay{i}.rrd"])
            walls.append(res["wall_s"])
        size = Path(f"{tmp}/replay0.rrd").stat().st_size
        print(f"replay of a 60 s, 1 kHz run ({res['rows']} frames) to .rrd: median {statistics.median(walls):.2f} s "
              f"(runs: {', '.join(f'{w:.2f}' for w in walls)}; {size / 1e6:.1f} MB)  (target: under 5 s)")


if __name__ == "__main__":
    main()
