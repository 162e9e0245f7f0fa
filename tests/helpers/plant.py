"""A first-order gap plant as a registered backend, and a recorded session of it."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from drivers.base import Command, RawSample, Rig, Truth
from drivers.channels import ChannelMap
from rigctl.config.loading import validate
from rigctl.data.run_folder import create_run
from rigctl.config.rig import RigConfig
from rigctl.session.run import build_loop, build_rig
from rigctl.session.fanout import fan_out

UM = 1e-6
PLANT = "replaytest_plant"


class PlantRig(Rig):
    """First-order gap plant behind the default channel map (gap 50 um/V, supply 10 kPa/V).

    Gap relaxes to 20 um + 8 um/V * valve voltage with a 4 ms time constant; a seeded
    noise on every sensor, a small tilt and a once-per-rev runout make the estimator and
    safety do real work. Truth fields are filled like a simulated rig's.
    """

    name = PLANT

    def __init__(self, config=None, **kwargs):
        cfg = dict(config or {})
        self.rng = np.random.default_rng(int(cfg.get("seed", 3)))
        self.h = 40 * UM
        self.v = 0.0
        self.t = 0.0

    def open(self, clock):
        self.clock = clock

    def read(self) -> RawSample:
        self.t = self.clock.now()
        runout = 0.5 * UM * math.sin(2 * math.pi * 25.0 * self.t)
        tilt = (0.3 * UM, -0.2 * UM, -0.3 * UM, 0.2 * UM)
        gaps = [self.h + runout * (i == 0) + tilt[i] + self.rng.normal(0, 0.05 * UM) for i in range(4)]
        p = 1e4 * self.v + self.rng.normal(0, 20.0)
        volts = np.array([g / 50e-6 for g in gaps] + [p / 1e4, 4.0 + self.rng.normal(0, 1e-3)])
        return RawSample(self.t, volts)

    def _advance(self, v):
        self.v = v
        dt = self.clock.period_s
        h_eq = 20 * UM + 8 * UM * v
        self.h += (h_eq - self.h) * (1 - math.exp(-dt / 4e-3))

    def write(self, command: Command) -> None:
        self._advance(command.valve_voltage_V)

    def safe_state(self) -> None:
        self._advance(0.0)

    def close(self) -> None:
        pass

    def truth(self):
        return Truth(gap_m=self.h, gap_rate_m_s=0.0, external_force_N=-50.0, film_force_N=50.0,
                     supply_pressure_Pa=1e4 * self.v, power_loss_W=2.5 + self.v, contact=False)


def config_dict(root: Path, seconds: float = 1.0, rate_hz: float = 1000.0, clock: str = "virtual") -> dict:
    # A shared test machine stalls a real-clock loop now and then: no stall trip (its own tests).
    return {"rig": {"backend": PLANT},
            "loop": {"clock": clock, "rate_hz": rate_hz, "duration_s": seconds, "wait": "sleep"},
            "control": {"set_point_m": 60e-6, "law": "pid"},
            "safety": {"max_stall_s": 0.0},
            "recording": {"root": str(root), "batch_interval_s": 0.05}}


def record_run(root: Path, seconds: float = 1.0, rate_hz: float = 1000.0, operator: bool = True,
               live=None, clock: str = "virtual", stall_s: float = 0.0) -> Path:
    """A recorded session, as rigctl run makes it, plus operator commands mid-run; on the
    real clock with ``stall_s``, a stall of that long every 100 ticks (missed deadlines)."""
    cfg = validate(RigConfig, config_dict(root, seconds, rate_hz, clock))
    raw = cfg.model_dump(mode="json", exclude_none=True)
    cm = ChannelMap(cfg.channels)
    rig = build_rig(cfg, cm)
    run = create_run(cfg.recording.root, "rec", raw, fsync_interval_s=None)
    with run:
        box = {}
        n = int(seconds * rate_hz)

        def publish(frame):
            run.publish(frame)
            if stall_s and frame[1] % 100 == 50:
                time.sleep(stall_s)
            if operator and frame[1] == n // 3:
                box["loop"].set_set_point(70e-6)
            if operator and frame[1] == n // 2:
                box["loop"].set_mode("manual", 6.0)
            if operator and frame[1] == (2 * n) // 3:
                box["loop"].set_mode("active")
                box["loop"].mark("back to active")

        pub = fan_out(publish, live.publish if live else None)
        ev = fan_out(lambda t, kind, d: run.event(kind, t, **d), live.event if live else None)
        loop = build_loop(cfg, rig, cm, pub, ev)
        box["loop"] = loop
        summary = loop.run(cfg.loop.duration_s)
        loop.end(loop.clock.now(), "duration reached")  # the session's safe-state frame, as a session ends
        run.summary.update({f"loop_{k}": v for k, v in summary.items()})
    return run.path
