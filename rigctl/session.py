"""A session: the rig, the loop and the recording composed from one configuration.

``run_session`` is what ``rigctl run`` does: build the backend through the registry,
the channel map, estimator, PID, safety monitor and clock; open a run folder; run
the loop for the configured duration; and close everything on every exit path
(normal end, Ctrl-C, SIGTERM, an exception): the rig goes to its safe state and is
closed, the recording is drained and closed cleanly, ``summary.json`` is written.
"""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from pydantic import ValidationError

from drivers.base import Rig
from drivers.channels import ChannelMap
from drivers.registry import create_rig
from rigctl.control.clock import RealClock, VirtualClock
from rigctl.fanout import fan_out
from rigctl.config import ConfigError, format_validation_error
from rigctl.control.estimate import GapEstimator
from rigctl.control.loop import ControlLoop
from rigctl.control.pid import PID
from rigctl.rig_config import RigConfig
from rigctl.data.writer import RunFolder, create_run
from rigctl.control.safety import SafetyMonitor
from rigctl.data.stats import RunStats

#: The PID's error unit: gains are per millimetre of gap error (see rigctl.rig_config).
ERROR_SCALE_PER_M = 1e3


@dataclass
class SessionResult:
    """What a finished session leaves: its run folder and summary."""

    run_dir: Path
    summary: dict[str, Any]
    interrupted: bool = False


def build_rig(cfg: RigConfig, channel_map: ChannelMap, seed: int | None = None) -> Rig:
    """The configured backend, with configuration errors named by their section."""
    name = cfg.rig.backend
    section = cfg.backend_section()
    kwargs: dict[str, Any] = {}
    if name == "sim":
        kwargs["channel_map"] = channel_map
        kwargs["model_config"] = cfg.model_part()
        if seed is not None:
            section["seed"] = seed
    try:
        return create_rig(name, section, **kwargs)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, prefix=f"{name}.")) from None


def build_loop(cfg: RigConfig, rig: Rig, channel_map: ChannelMap, publish: Callable | None,
               on_event: Callable | None) -> ControlLoop:
    """The control loop of a configuration around an already built rig."""
    c, e, s, lp = cfg.control, cfg.estimator, cfg.safety, cfg.loop
    pid = PID(
        c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm,
        error_scale=ERROR_SCALE_PER_M,
        output_limits=(c.valve_min_V, c.valve_max_V),
        derivative_filter_s=c.derivative_filter_s,
        ramp_rate=c.ramp_rate_m_s,
        anti_windup=c.anti_windup,
    )
    estimator = GapEstimator(mode=e.mode, sensor=e.sensor, probe_angles_deg=e.probe_angles_deg,
                             probe_radius_m=e.probe_radius_m, stale_ticks=e.stale_ticks,
                             disagreement_m=e.disagreement_m)
    period = 1.0 / lp.rate_hz
    safety = SafetyMonitor(min_gap_m=s.min_gap_m, max_gap_m=s.max_gap_m,
                           max_supply_pressure_Pa=s.max_supply_pressure_Pa,
                           min_healthy_sensors=s.min_healthy_sensors,
                           max_consecutive_late=s.max_consecutive_late, limit_ticks=s.limit_ticks)
    if lp.clock == "virtual":
        clock: Any = VirtualClock(period)
    else:
        clock = RealClock(period, wait=lp.wait, spin_s=lp.spin_s, rt_priority=lp.rt_priority,
                          cpu_affinity=lp.cpu_affinity, timer_slack_ns=lp.timer_slack_ns)
    return ControlLoop(
        rig, channel_map, estimator, pid, safety, clock,
        publish=publish, mode=c.mode, passive_valve_voltage_V=c.passive_valve_voltage_V,
        manual_valve_voltage_V=c.manual_valve_voltage_V, valve_limits_V=(c.valve_min_V, c.valve_max_V),
        slew_V_per_s=c.slew_V_per_s, set_point_m=c.set_point_m, pump_on=c.pump_on, on_event=on_event,
    )


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt so a terminated run closes like Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class Progress:
    """A one-line live status on stderr, at most ``hz`` times a second of wall time."""

    def __init__(self, duration_s: float, loop: ControlLoop, stream: Any = None, hz: float = 5.0) -> None:
        self.duration_s = duration_s
        self.loop = loop
        self.stream = stream or sys.stderr
        self.min_wall = 1.0 / hz
        self._last = -math.inf
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if not self.tty:
            self.min_wall = 1.0

    def __call__(self, tick: int, t_s: float) -> None:
        now = time.monotonic()
        if now - self._last < self.min_wall:
            return
        self._last = now
        f = self.loop.last_frame
        from rigctl.control.frame import INDEX

        gap = f[INDEX["gap_m"]] * 1e6 if f else math.nan
        sp = f[INDEX["set_point_m"]] * 1e6 if f else math.nan
        v = f[INDEX["valve_voltage_V"]] if f else math.nan
        frac = min(1.0, t_s / self.duration_s) if self.duration_s else 0.0
        bar = "#" * int(frac * 20)
        line = (f"[{bar:<20s}] {t_s:7.2f}/{self.duration_s:g} s  gap {gap:7.2f} um  set point {sp:6.1f} um  "
                f"valve {v:5.2f} V  missed {self.loop.clock.missed_total}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self._last > -math.inf:
            self.stream.write("\n")
            self.stream.flush()


def run_session(cfg: RigConfig, raw: dict[str, Any], *, seed: int | None = None,
                progress: bool = True, stream: Any = None, liveview: Any = None) -> SessionResult:
    """Run one recorded session of ``cfg`` (``raw`` is recorded as its configuration).

    ``liveview`` (a :class:`rigctl.view.liveview.LiveView`) is fed from the recorder's batches,
    off the loop thread, and gets every event; the caller closes it after this returns.
    """
    channel_map = ChannelMap(cfg.channels)
    rig = build_rig(cfg, channel_map, seed)
    try:
        sim_cfg = getattr(rig, "config", None)
        record = dict(raw)
        if hasattr(sim_cfg, "model_dump"):
            # The backend's own section with its defaults filled in: exactly what ran.
            record[cfg.rig.backend] = sim_cfg.model_dump(mode="json", exclude_none=True)
        stats = RunStats(cfg.loop.rate_hz, cfg.loop.settle_s)
        run: RunFolder = create_run(
            cfg.recording.root, cfg.recording.name, record,
            batch_interval_s=cfg.recording.batch_interval_s,
            fsync_interval_s=cfg.recording.fsync_interval_s,
            on_batch=stats.add if liveview is None else fan_out(stats.add, liveview.publish_batch),
            start_detail={"backend": cfg.rig.backend, "mode": cfg.control.mode, "clock": cfg.loop.clock},
        )
        run.summary_sources.append(stats.result)
        interrupted = False
        try:
            with run:
                run.summary.update({"backend": cfg.rig.backend, "mode": cfg.control.mode,
                                    "set_point_m": cfg.control.set_point_m, "rate_hz": cfg.loop.rate_hz,
                                    "clock": cfg.loop.clock})
                on_event = fan_out(lambda t, kind, detail: run.event(kind, t, **detail),
                                   liveview.event if liveview is not None else None)
                loop = build_loop(cfg, rig, channel_map, run.publish, on_event)
                bar = Progress(cfg.loop.duration_s, loop, stream) if progress else None
                with sigterm_as_interrupt():
                    # A replayed recording ends by itself: stop at its last row, not on an error.
                    remaining = getattr(rig, "remaining", None)
                    try:
                        loop_summary = loop.run(cfg.loop.duration_s, n_ticks=remaining, progress=bar)
                    finally:
                        if bar is not None:
                            bar.done()
                run.summary.update({f"loop_{k}": v for k, v in loop_summary.items()})
        except KeyboardInterrupt:
            interrupted = True  # the run folder is closed: summary.json says "interrupted"
        return SessionResult(run.path, dict(run.summary), interrupted)
    finally:
        rig.close()
