"""Accuracy of the simulated rig's RK4 integrator against its step, in the default session.

    .venv/bin/python tools/bench/bench_integrator.py                       # steps 10, 25, 50, 100, 250 us
    .venv/bin/python tools/bench/bench_integrator.py --steps 25 50 100 --duration 6 --window 4
    .venv/bin/python tools/bench/bench_integrator.py --amplitude 75 --set 'control.mode="passive"'  # thinner films

Each step runs the default session (config/sim.toml: active control, the paper's load
with A_D = 50 N, 2 kHz) on the virtual clock with the same seed, so the probe noise is the
same sequence in every run and only the integrator differs. Over the last ``--window``
seconds: the RK4 substeps per tick (the step, refined where the film is stiff; counted
by driving the plant again with the recorded commands), peak-to-peak and mean of the
true gap, mean and peak-to-peak of the film force, and the largest and RMS differences
of the true gap and film force traces from the run with the smallest step (the
reference). Also the wall time of each run.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from drivers.base import Command  # noqa: E402
from drivers.channels import ChannelMap  # noqa: E402
from rigctl.data.runs import open_run  # noqa: E402
from rigctl.config.rig import load_rig_config  # noqa: E402
from rigctl.session.run import build_rig, run_session  # noqa: E402


class _Clock:
    t = 0.0

    def now(self) -> float:
        return self.t


def substeps(cfg, frames: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """RK4 substeps of every tick: the session's plant driven again by its recorded
    commands (the plant is deterministic, so it retraces the recorded true gap)."""
    rig = build_rig(cfg, ChannelMap(cfg.channels), seed=0)
    clock = _Clock()
    rig.open(clock)
    n = np.empty(len(frames), np.int64)
    for k, row in enumerate(frames):
        clock.t = float(row["t_s"])
        rig.read()
        n[k] = rig.truth().extra["substeps"]
        if rig.truth().gap_m != row["true_gap_m"]:
            raise RuntimeError(f"the replayed plant left the recorded one at tick {k}")
        rig.write(Command(float(row["valve_voltage_V"]), bool(row["pump_on"])))
    rig.close()
    return n


def run(step_s: float, duration_s: float, amplitude_N: float, root: Path, extra: list[str]
        ) -> tuple[np.ndarray, float, np.ndarray]:
    """Frames of one virtual-clock session with ``sim.integration_step_s = step_s``, its
    wall time (s) and the substeps of each tick."""
    sets = ['loop.clock="virtual"', f"loop.duration_s={duration_s!r}", f"sim.integration_step_s={step_s!r}",
            f"sim.load.amplitude_N={amplitude_N!r}", f"recording.root={json.dumps(str(root / f'{step_s:.0e}'))}",
            *extra]
    cfg, raw = load_rig_config(None, sets)
    t0 = time.perf_counter()
    res = run_session(cfg, raw, seed=0, progress=False)
    wall = time.perf_counter() - t0
    frames = open_run(res.run_dir).session_frames  # without the end's safe-state tick
    return frames, wall, substeps(cfg, frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=float, nargs="+", default=[10, 25, 50, 100, 250], help="RK4 steps, us")
    ap.add_argument("--duration", type=float, default=6.0, help="session length, s of rig time")
    ap.add_argument("--window", type=float, default=4.0, help="analysis window at the end, s")
    ap.add_argument("--amplitude", type=float, default=50.0, help="A_D of the paper's load, N")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="another configuration override, e.g. control.mode=passive (repeatable)")
    args = ap.parse_args()

    steps = sorted(args.steps)
    out: dict[float, tuple[np.ndarray, float, np.ndarray]] = {}
    with tempfile.TemporaryDirectory(prefix="rk4-steps-") as tmp:
        for s in steps:
            out[s] = run(s * 1e-6, args.duration, args.amplitude, Path(tmp), args.set)
    ref_frames = out[steps[0]][0]
    t = ref_frames["t_s"]
    win = t >= t[-1] - args.window
    h_ref, f_ref = ref_frames["true_gap_m"][win], ref_frames["film_force_N"][win]
    print(f"default session{''.join(' --set ' + x for x in args.set)}, A_D = {args.amplitude:g} N, "
          f"virtual clock, {args.duration:g} s, "
          f"window the last {args.window:g} s ({win.sum()} ticks); reference: {steps[0]:g} us")
    print("| step | substeps per tick (mean, max) | gap p-p | gap mean | film force mean | film force p-p "
          "| max dgap | rms dgap | max dF | rms dF | run wall |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in steps:
        fr, wall, n = out[s]
        assert np.array_equal(fr["t_s"], t), "runs must share their tick times"
        h, f = fr["true_gap_m"][win], fr["film_force_N"][win]
        dh, df = h - h_ref, f - f_ref
        print(f"| {s:g} us | {n[win].mean():.2f}, {n[win].max()} | {np.ptp(h) * 1e6:.4f} um | {h.mean() * 1e6:.4f} um | {f.mean():.4f} N | "
              f"{np.ptp(f):.3f} N | {np.abs(dh).max() * 1e9:.3g} nm | {np.sqrt(np.mean(dh ** 2)) * 1e9:.3g} nm | "
              f"{np.abs(df).max():.3g} N | {np.sqrt(np.mean(df ** 2)):.3g} N | {wall:.1f} s |")


if __name__ == "__main__":
    main()
