"""Benchmark of the whole control loop on the simulated rig, with recording.

1. Virtual clock: ticks per second of the whole loop (simulated rig, estimator,
   interlocks, control law, frame, recording) in compiled batches (what a session
   does) and tick by tick from Python (the real clock's composition), and the plant
   step alone (rig.read + rig.write).
2. Real clock: lateness p50/p99/p99.9/max, missed deadlines and the tick's compute time
   (read to write, from the frames) of a recorded rigctl session at each ``--rates-hz``,
   each next to a bare loop of the same wait strategy doing nothing, run just before it
   (this machine's floor).

    python tools/bench/bench_loop.py [--seconds 60] [--virtual-seconds 20] [--rates-hz 1000 2000 5000] [--skip-real]
    python tools/bench/bench_loop.py --skip-virtual --interleave 6 --seconds 60   # bare and rigctl alternated
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_clock import measure  # noqa: E402

from drivers.base import Command  # noqa: E402
from drivers.channels import ChannelMap  # noqa: E402
from rigctl.control.clock import VirtualClock  # noqa: E402
from rigctl.control.loop import DEFAULT_RATE_HZ  # noqa: E402
from rigctl.config.rig import load_rig_config  # noqa: E402
from rigctl.data.runs import open_run  # noqa: E402
from rigctl.data.run_folder import create_run  # noqa: E402
from rigctl.session.run import build_loop, build_rig, run_session  # noqa: E402


def _virtual_run(cfg, raw, cm, seconds: float, batched: bool) -> float:
    """Ticks per second of one recorded virtual-clock run (batches, or tick by tick)."""
    rig = build_rig(cfg, cm, seed=1)
    try:
        with tempfile.TemporaryDirectory() as tmp, create_run(tmp, config=raw) as run:
            if batched:
                loop = build_loop(cfg, rig, cm, None, None, publish_block=run.publish_block)
            else:
                loop = build_loop(cfg, rig, cm, run.publish, None)
            t0 = time.perf_counter()
            s = loop.run(seconds)
            return s["ticks"] / (time.perf_counter() - t0)
    finally:
        rig.close()


def virtual(seconds: float, repeats: int) -> None:
    cfg, raw = load_rig_config(None, ['loop.clock="virtual"', f"loop.duration_s={seconds}"])
    cm = ChannelMap(cfg.channels)
    _virtual_run(cfg, raw, cm, 0.1, True)  # load the kernels
    batched, stepped, plant = [], [], []
    for _ in range(repeats):
        batched.append(_virtual_run(cfg, raw, cm, seconds, True))
        stepped.append(_virtual_run(cfg, raw, cm, min(seconds, 5.0), False))
        # The plant alone: read + write per tick on the same virtual clock.
        rig = build_rig(cfg, cm, seed=1)
        clock = VirtualClock(1.0 / cfg.loop.rate_hz)
        rig.open(clock)
        clock.start()
        cmd = Command(0.03, True)
        n = int(min(seconds, 5.0) * cfg.loop.rate_hz)
        t0 = time.perf_counter()
        for _ in range(n):
            clock.wait_next()
            rig.read()
            rig.write(cmd)
        plant.append((time.perf_counter() - t0) / n)
        rig.close()
    b, p = statistics.median(batched), statistics.median(stepped)
    rate = cfg.loop.rate_hz
    print(f"virtual clock, {rate:g} Hz loop, {seconds:g} s of rig time, median of {repeats}:")
    print(f"  whole loop with simulated rig and recording, compiled batches: {b:,.0f} ticks/s ({b / rate:.0f}x real time)")
    print(f"  the same tick by tick from Python (the real clock's composition): {p:,.0f} ticks/s ({1e6 / p:.1f} us per tick)")
    print(f"  ratio batches / tick by tick: {b / p:.1f}")
    print(f"  plant step alone (read + write, from Python): {statistics.median(plant) * 1e6:.2f} us per tick")


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def interleaved(seconds: float, wait: str, spin_s: float, rates: list[float], rounds: int) -> None:
    """Per rate, ``rounds`` alternations of a bare loop and a rigctl session of
    ``seconds / rounds`` each, so both meet the same moments of the machine's noise; the
    lateness of each kind pooled over its rounds (rigctl's from its recordings), the first
    ``loop.settle_s`` of each left out of both (the missed deadlines are of whole runs)."""
    part = seconds / rounds
    settle_s = load_rig_config()[0].loop.settle_s
    print(f"real clock, {wait} wait, {rounds} alternations of {part:g} s per kind and rate; lateness in us, pooled")
    print(f"  {'loop':<28s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>9s} {'missed':>8s}")
    for rate in rates:
        bare_late, rig_late, rig_comp, ratios = [], [], [], []
        bare_missed = rig_missed = rig_deadlines = bare_deadlines = 0
        for _ in range(rounds):
            b = measure(None, rate, part, wait=wait, spin_s=spin_s, keep=True)
            bare_late.append(b["lateness_s"][int(settle_s * rate):])
            bare_missed += b["missed"]
            bare_deadlines += b["ticks"] + b["missed"]
            with tempfile.TemporaryDirectory() as tmp:
                cfg, raw = load_rig_config(None, ['loop.clock="real"', f"loop.duration_s={part}", f"loop.rate_hz={rate}",
                                                  f'recording.root="{tmp}"', f'loop.wait="{wait}"', f"loop.spin_s={spin_s}"])
                res = run_session(cfg, raw, seed=1, progress=False)
                frames = open_run(res.run_dir).frames
                steady = np.asarray(frames["t_s"]) >= settle_s
                rig_late.append(np.asarray(frames["lateness_s"])[steady])
                rig_comp.append(np.asarray(frames["compute_s"])[steady])
                rig_missed += res.summary["missed_ticks"]
                rig_deadlines += res.summary["loop_ticks"] + res.summary["missed_ticks"]
            ratios.append(_pct(rig_late[-1], 99) / max(_pct(bare_late[-1], 99), 1e-9))
        bl, rl, rc = (np.concatenate(x) * 1e6 for x in (bare_late, rig_late, rig_comp))
        for name, lat, missed, n in (("bare loop", bl, bare_missed, bare_deadlines), ("rigctl loop", rl, rig_missed, rig_deadlines)):
            print(f"  {name + ' @ %g Hz' % rate:<28s} {_pct(lat, 50):8.1f} {_pct(lat, 99):8.1f} {_pct(lat, 99.9):8.1f} "
                  f"{lat.max():9.1f} {missed:>8d}")
        print(f"  {'':<28s} pooled p99 ratio rigctl/bare = {_pct(rl, 99) / max(_pct(bl, 99), 1e-3):.2f} "
              f"(per round: {', '.join(f'{r:.2f}' for r in ratios)}); rigctl missed "
              f"{100.0 * rig_missed / max(rig_deadlines, 1):.2f} % of deadlines, bare "
              f"{100.0 * bare_missed / max(bare_deadlines, 1):.2f} %; tick compute p50 {_pct(rc, 50):.1f} us, "
              f"p99 {_pct(rc, 99):.1f} us", flush=True)


def real(seconds: float, wait: str, spin_s: float, rates: list[float]) -> None:
    how = f"hybrid wait spinning the last {spin_s * 1e6:.0f} us" if wait == "hybrid" else f"{wait} wait"
    print(f"real clock, {how}, {seconds:g} s each; lateness in us")
    print(f"  {'loop':<28s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>9s} {'missed':>8s}")
    for rate in rates:
        bare = measure(None, rate, seconds, wait=wait, spin_s=spin_s)
        lat = bare["lateness_us"]
        print(f"  {'bare loop @ %g Hz' % rate:<28s} {lat['p50']:8.1f} {lat['p99']:8.1f} {lat['p99.9']:8.1f} {lat['max']:9.1f} "
              f"{bare['missed']:>8d}")
        with tempfile.TemporaryDirectory() as tmp:
            cfg, raw = load_rig_config(None, ['loop.clock="real"', f"loop.duration_s={seconds}", f"loop.rate_hz={rate}",
                                              f'recording.root="{tmp}"', f'loop.wait="{wait}"', f"loop.spin_s={spin_s}"])
            res = run_session(cfg, raw, seed=1, progress=False)
            s = res.summary
            print(f"  {'rigctl loop @ %g Hz' % rate:<28s} {s['lateness_p50_s'] * 1e6:8.1f} {s['lateness_p99_s'] * 1e6:8.1f} "
                  f"{s['lateness_p99_9_s'] * 1e6:8.1f} {s['lateness_max_s'] * 1e6:9.1f} {s['missed_ticks']:>8d}")
            ticks = s["loop_ticks"] + s["missed_ticks"]
            print(f"  {'':<28s} p99 ratio rigctl/bare = {s['lateness_p99_s'] * 1e6 / max(lat['p99'], 1e-3):.2f}; "
                  f"missed {100.0 * s['missed_ticks'] / max(ticks, 1):.2f} % of deadlines; tick compute "
                  f"p50 {s['compute_p50_s'] * 1e6:.1f} us, p99 {s['compute_p99_s'] * 1e6:.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="real-clock run length, s")
    ap.add_argument("--virtual-seconds", type=float, default=20.0, help="virtual-clock rig time, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--rates-hz", type=float, nargs="+", default=[1000.0, DEFAULT_RATE_HZ, 5000.0],
                    help="real-clock loop rates, Hz")
    ap.add_argument("--interleave", type=int, default=0, metavar="N",
                    help="real clock: N alternations of bare and rigctl per rate, the lateness pooled (0: one of each)")
    ap.add_argument("--skip-virtual", action="store_true")
    ap.add_argument("--wait", choices=("spin", "hybrid", "sleep"), default=None,
                    help="real-clock wait (default: the configuration's, loop.wait)")
    ap.add_argument("--spin-s", type=float, default=None, help="hybrid wait's spin window, s (default: the configuration's)")
    args = ap.parse_args()
    if not args.skip_virtual:
        virtual(args.virtual_seconds, args.repeats)
    if not args.skip_real and args.interleave > 0:
        loop_cfg = load_rig_config()[0].loop
        interleaved(args.seconds, args.wait or loop_cfg.wait, args.spin_s if args.spin_s is not None else loop_cfg.spin_s,
                    args.rates_hz, args.interleave)
    elif not args.skip_real:
        loop_cfg = load_rig_config()[0].loop
        spin = args.spin_s if args.spin_s is not None else loop_cfg.spin_s
        real(args.seconds, args.wait or loop_cfg.wait, spin, args.rates_hz)


if __name__ == "__main__":
    main()
