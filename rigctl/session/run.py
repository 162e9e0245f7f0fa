"""A session: the rig, the loop and the recording composed from one configuration.

``run_session`` is what ``rigctl run`` does: build the backend through the registry,
the channel map, estimator, PID, safety monitor and clock; open a run folder; run
the loop for the configured duration; and close everything on every exit path
(normal end, Ctrl-C, SIGTERM, an exception): the rig goes to its safe state and is
closed, the recording is drained and closed cleanly, ``summary.json`` is written.
"""
from __future__ import annotations

import os
import sys
import threading
import warnings
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ContextManager, Mapping, Sequence

from pydantic import BaseModel, ValidationError
from tqdm import tqdm

from drivers.base import Rig, RigContext
from drivers.channels import ChannelMap
from drivers.errors import CalibrationError, DeviceTimeoutError
from drivers.registry import create_rig, load_backend
from model.film import FilmSolutionError
from rigctl.control import compile_ahead
from rigctl.control.clock import RealClock, VirtualClock
from rigctl.control.device_clock import DeviceClock
from rigctl.control.realtime import RealTimePlan, RealTimeWarning, plan_realtime, rt_throttling_problem
from rigctl.session.fanout import fan_out
from rigctl.config.loading import ConfigError, add_allowed_keys, format_validation_error
from rigctl.control.command_limits import CommandLimits
from rigctl.control.estimate import GapEstimator
from rigctl.control.excitation import load_excitation
from rigctl.control.frame import INDEX, EventKind
from rigctl.control.states import CommandRefused
from rigctl.data.judgement import Course, figures_over
from rigctl.data.metadata import write_session_files
from rigctl.data.verdict import judge
from rigctl.control.loop import ControlLoop
from rigctl.control.pid import PID
from rigctl.control.observer_design import ObserverDesign
from rigctl.session.sim_batch import batch_for
from rigctl.session.law import checked_margins, law_source, observer_for, write_law
from rigctl.config.rig import RigConfig
from rigctl.data.batch_file import consumer_spec
from rigctl.data.run_folder import RunFolder, choose_writer, create_run
from rigctl.control.safety import SafetyMonitor
from rigctl.data.stats import RunStats
from rigctl.session.end import SessionWatch, interrupts_once

_I_GAP, _I_SET_POINT, _I_VALVE = INDEX["gap_m"], INDEX["set_point_m"], INDEX["valve_voltage_V"]


@dataclass
class SessionResult:
    """What a finished session leaves: its run folder and summary."""

    run_dir: Path
    summary: dict[str, Any]
    interrupted: bool = False


def build_rig(cfg: RigConfig, channel_map: ChannelMap, seed: int | None = None) -> Rig:
    """The configured backend, with configuration errors named by their section."""
    name = cfg.rig.backend
    context = RigContext(channel_map=channel_map, model_config=cfg.model_part(), seed=seed)
    try:
        return create_rig(name, cfg.backend_section(), context=context)
    except FilmSolutionError as e:  # the simulated rig's film, built from the configuration
        raise ConfigError(str(e)) from None
    except CalibrationError as e:  # the safe valve voltage, through the valve's calibration
        raise ConfigError(f"{name}.{e}") from None
    except ValidationError as e:
        message = format_validation_error(e, prefix=f"{name}.")
        model = getattr(load_backend(name), "Config", None)
        if isinstance(model, type) and issubclass(model, BaseModel):
            message = add_allowed_keys(message, model, f"{name}.")
        raise ConfigError(message) from None


def realtime_plan(cfg: RigConfig) -> RealTimePlan | None:
    """What the real clock of ``cfg`` will apply on this machine (None on the virtual clock):
    :func:`rigctl.control.realtime.plan_realtime` of ``[loop]``. Raises
    :class:`~rigctl.control.realtime.RealTimeError` when it is required and not permitted."""
    lp = cfg.loop
    if lp.clock != "real":
        return None
    return plan_realtime(lp.realtime, lp.rt_priority, lp.cpu_affinity, lp.wait, lp.spin_s, 1.0 / lp.rate_hz)


def check_line(cfg: RigConfig, rig: Rig) -> Any:
    """The rig's line budget (None for a rig without a line); ConfigError, before anything
    opens, when the line cannot carry the configured loop rate (drivers.line_budget)."""
    budget = rig.line_budget()
    if budget is not None:
        problem = budget.refusal(cfg.loop.rate_hz)
        if problem is not None:
            raise ConfigError(problem)
    return budget


def loop_clock(cfg: RigConfig, rig: Rig, realtime: RealTimePlan | None = None) -> Any:
    """The loop's clock: virtual, the device's sample clock when the rig offers one (a DAQ in
    hardware-timed single point), else the host's real clock; a real one under ``realtime``
    (default: :func:`realtime_plan` of ``cfg``)."""
    lp = cfg.loop
    period = 1.0 / lp.rate_hz
    source = rig.sample_clock(period)
    if lp.clock == "virtual":
        if source is not None:
            raise ConfigError(f'loop.clock = "virtual": the {cfg.rig.backend} rig paces the loop by its own sample '
                              f'clock ({cfg.rig.backend}.timing); allowed: loop.clock = "real"')
        return VirtualClock(period)
    plan = realtime or realtime_plan(cfg)
    rt = {"rt_priority": plan.priority, "cpu_affinity": plan.loop_cpus, "other_cpus": plan.other_cpus,
          "timer_slack_ns": lp.timer_slack_ns, "rt_strict": plan.required}
    if source is not None:
        return DeviceClock(source, **rt)
    return RealClock(period, wait=plan.wait, spin_s=plan.spin_s, **rt)


def nominal_valve_gain(cfg: RigConfig) -> float | None:
    """The servovalve gain a configuration states, Pa/V: ``control.observer.valve_gain_Pa_per_V``,
    else the backend section's ``valve_gain_Pa_per_V`` (the simulated rig's nominal valve,
    what its ``plant_facts`` say), else None (hardware that does not say)."""
    if cfg.control.observer.valve_gain_Pa_per_V:
        return cfg.control.observer.valve_gain_Pa_per_V
    try:
        model = getattr(load_backend(cfg.rig.backend), "Config", None)
        if isinstance(model, type) and issubclass(model, BaseModel):
            gain = getattr(model.model_validate(cfg.backend_section()), "valve_gain_Pa_per_V", None)
            return float(gain) if gain else None
    except (ValidationError, ValueError, ImportError):  # the rig's own build names the problem
        pass
    return None


def command_limits(cfg: RigConfig, valve_gain_Pa_per_V: float | None) -> CommandLimits:
    """What the operator's commands may ask for in a session of ``cfg`` (the loop's own check:
    :class:`~rigctl.control.command_limits.CommandLimits`), with a valve of this gain."""
    c, s = cfg.control, cfg.safety
    return CommandLimits(s.min_gap_m, s.max_gap_m, c.valve_min_V, c.valve_max_V, law=c.law).with_valve_gain(
        valve_gain_Pa_per_V, s.max_supply_pressure_Pa)


def build_loop(cfg: RigConfig, rig: Rig, channel_map: ChannelMap, publish: Callable | None,
               on_event: Callable | None, observer: ObserverDesign | None = None,
               publish_block: Callable | None = None, realtime: RealTimePlan | None = None) -> ControlLoop:
    """The control loop of a configuration around an already built rig.

    ``observer``: the observer law's design when the caller made it (default: designed
    here from the configuration and the rig, :func:`rigctl.session.law.observer_for`).
    ``realtime``: the real clock's plan when the caller made it (default:
    :func:`realtime_plan`).
    """
    c, e, s, lp = cfg.control, cfg.estimator, cfg.safety, cfg.loop
    period = 1.0 / lp.rate_hz
    pid = PID(
        c.kp_V_per_mm, c.ki_V_per_mm_s, c.kd_V_s_per_mm,
        output_limits=(c.valve_min_V, c.valve_max_V),
        derivative_filter_s=c.derivative_filter_s,
        ramp_rate=c.ramp_rate_m_s,
        anti_windup=c.anti_windup,
    )
    estimator = GapEstimator(e, period_s=period)
    facts = rig.plant_facts()
    # The pump check compares the pressure with what the valve asks for (K_sv u): without
    # a known valve gain it cannot, and is off.
    valve_gain = c.observer.valve_gain_Pa_per_V or (facts.valve_gain_Pa_per_V if facts else None)
    if not valve_gain:
        s = s.model_copy(update={"min_running_pressure_Pa": 0.0})
    safety = SafetyMonitor(s, valve_gain_Pa_per_V=valve_gain or 1.0)
    if c.law == "observer" and observer is None:
        observer = observer_for(cfg, rig, period)
    clock = loop_clock(cfg, rig, realtime)
    loop = ControlLoop(
        rig, channel_map, estimator, pid, safety, clock,
        publish=publish, publish_block=publish_block, mode=c.mode, law=c.law, observer=observer, handover_s=c.observer.handover_s,
        passive_valve_voltage_V=c.passive_valve_voltage_V,
        manual_valve_voltage_V=c.manual_valve_voltage_V, valve_limits_V=(c.valve_min_V, c.valve_max_V),
        slew_V_per_s=c.slew_V_per_s, set_point_m=c.set_point_m, pump_on=c.pump_on, on_event=on_event,
        start=cfg.session.start, batch=batch_for(rig.compiled_plant()),
    )
    # A manual (or passive) voltage no higher than the pressure limit allows, from every source.
    try:
        loop.limit_manual_pressure(valve_gain)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    try:
        excitation = c.excitation.multisine(lp.rate_hz, cfg.operating.speed_rad_s)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    load_excitation(loop.arrays.P, loop.arrays.exc, excitation)
    return loop


class Progress:
    """The session's progress on stderr: a tqdm bar over the run's rig time, with the
    gap, set point, valve voltage and missed ticks beside it (at most ``hz`` updates a
    second of wall time; once a second when the stream is not a terminal)."""

    def __init__(self, duration_s: float, loop: ControlLoop, stream: Any = None, hz: float = 5.0) -> None:
        self.loop = loop
        self._t = 0.0
        out = stream or sys.stderr
        tty = bool(getattr(out, "isatty", lambda: False)())
        self.bar = tqdm(total=float(duration_s), unit="s", file=out, leave=tty, dynamic_ncols=True,
                        mininterval=1.0 / hz if tty else 1.0,
                        bar_format="{l_bar}{bar:20}| {n:.2f}/{total:g} s{postfix}")

    def __call__(self, tick: int, t_s: float) -> None:
        f = self.loop.last_frame
        if f:
            self.bar.set_postfix_str(
                f"gap {f[_I_GAP] * 1e6:7.2f} um  set point {f[_I_SET_POINT] * 1e6:6.1f} um  "
                f"valve {f[_I_VALVE]:5.2f} V  missed {self.loop.clock.missed_total}", refresh=False)
        self.bar.update(max(0.0, min(t_s, self.bar.total) - self._t))
        self._t = min(t_s, self.bar.total)

    def done(self) -> None:
        self.bar.close()


#: Opens something beside the loop for the session's length (a control socket, a plan):
#: called with the loop and the run folder once both exist, before the first tick.
Attachment = Callable[[ControlLoop, RunFolder], ContextManager[Any]]
#: Runs in the calling thread while the loop runs in its own (a console); returns when
#: ``done`` is set or the operator quits (after asking the loop to stop).
Foreground = Callable[[ControlLoop, threading.Event], None]


def _halt(loop: ControlLoop, source: str) -> None:
    """Ask the loop to stop, whatever its state (a stopped loop needs nothing)."""
    try:
        loop.stop(source=source)
    except CommandRefused:
        pass


def _run_loop(loop: ControlLoop, duration_s: float, n_ticks: int | None, bar: Progress | None,
              foreground: Foreground | None, watch: Callable[[int, float], None] | None = None) -> dict[str, Any]:
    """The loop in this thread, or in its own while ``foreground`` holds this one;
    ``watch(tick, t_s)`` is called with the progress, on the loop's thread."""
    if foreground is None:
        try:
            return loop.run(duration_s, n_ticks=n_ticks, progress=fan_out(bar, watch))
        finally:
            if bar is not None:
                bar.done()
    done = threading.Event()
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["summary"] = loop.run(duration_s, n_ticks=n_ticks, progress=watch)
        except BaseException as exc:  # handed to the calling thread below
            out["error"] = exc
        finally:
            done.set()

    thread = threading.Thread(target=target, name="rig-loop", daemon=True)
    thread.start()
    try:
        foreground(loop, done)
    finally:
        # However the foreground ended (quit, Ctrl-C, SIGTERM, an error), the loop stops.
        if not done.is_set():
            _halt(loop, "console")
        thread.join()
    if "error" in out:
        raise out["error"]
    return out["summary"]


def writer_cpus(loop_cpus: Sequence[int] | None) -> list[int] | None:
    """The CPUs for a writer process: those of this process but the loop's (None: no
    choice to make, the loop is not pinned or has every CPU)."""
    if not loop_cpus or not hasattr(os, "sched_getaffinity"):
        return None
    rest = sorted(set(os.sched_getaffinity(0)) - set(loop_cpus))
    return rest or None


def run_session(cfg: RigConfig, raw: dict[str, Any], *, seed: int | None = None,
                progress: bool = True, stream: Any = None, liveview: Any = None,
                attachments: Sequence[Attachment] = (), foreground: Foreground | None = None,
                files: Mapping[str, bytes] | None = None) -> SessionResult:
    """Run one recorded session of ``cfg`` (``raw`` is recorded as its configuration).

    ``liveview`` (a :class:`rigctl.view.liveview.LiveView`) is fed from the recorder's batches,
    off the loop thread, and gets every event; the caller closes it after this returns.
    ``attachments`` open beside the loop (see :data:`Attachment`); ``foreground`` takes the
    calling thread while the loop runs in its own (see :data:`Foreground`). ``files``
    (name -> content) are written into the run folder and listed with their SHA-256 in
    ``session.json`` beside the operator, rig and notes of ``[session]``.
    """
    realtime = realtime_plan(cfg)
    if realtime is not None:
        problem = rt_throttling_problem(realtime.wait, realtime.spin_s, 1.0 / cfg.loop.rate_hz, realtime.priority)
        if problem is not None:
            raise ConfigError(problem)
        if realtime.note:
            warnings.warn(realtime.note, RealTimeWarning, stacklevel=2)
    channel_map = ChannelMap(cfg.channels)
    rig = build_rig(cfg, channel_map, seed)
    check_line(cfg, rig)
    # On a fresh install the tick compiles in another process from here (the film table,
    # which keeps both CPUs busy, is built), beside the run folder, the law's design and
    # the rig's own kernels; the loop's warm-up loads it (rigctl.control.compile_ahead).
    compile_ahead.start()
    # From here to the rig's close, a second Ctrl-C (or SIGTERM) cannot cut the close short.
    with interrupts_once():
        try:
            return _record_session(cfg, raw, rig, channel_map, progress, stream, liveview, attachments,
                                   foreground, files, realtime)
        finally:
            try:
                rig.close()
            except KeyboardInterrupt:
                rig.close()  # the first interrupt landed in the close: finish it (later ones are only noted)
                raise


def _close_rig(rig: Rig, run: RunFolder) -> DeviceTimeoutError | None:
    """Close the rig before the run folder: a device that no longer answers (its reads failed,
    the session tripped) cannot confirm its safe state; the summary says so
    (``rig_close_error``) and its own watchdog holds the outputs."""
    try:
        rig.close()
    except DeviceTimeoutError as exc:
        run.summary["rig_close_error"] = str(exc)
        return exc
    return None


def _record_session(cfg: RigConfig, raw: dict[str, Any], rig: Rig, channel_map: ChannelMap, progress: bool,
                    stream: Any, liveview: Any, attachments: Sequence[Attachment], foreground: Foreground | None,
                    files: Mapping[str, bytes] | None, realtime: RealTimePlan | None) -> SessionResult:
    record = dict(raw)
    if rig.config is not None:
        # The backend's own section with its defaults filled in: exactly what ran.
        record[cfg.rig.backend] = rig.config.model_dump(mode="json", exclude_none=True)
    # The law is designed (and a law short of its margins refused) before a run folder exists.
    observer = observer_for(cfg, rig, 1.0 / cfg.loop.rate_hz) if cfg.control.law == "observer" else None
    margins = checked_margins(cfg, observer) if observer is not None else None
    # The run statistics are made on the writer's side (a writer process makes its own).
    stats = consumer_spec(RunStats, rate_hz=cfg.loop.rate_hz, settle_s=cfg.loop.settle_s)
    run: RunFolder = create_run(
        cfg.recording.root, cfg.recording.name, record,
        batch_interval_s=cfg.recording.batch_interval_s,
        fsync_interval_s=cfg.recording.fsync_interval_s,
        on_batch=liveview.publish_batch if liveview is not None else None, consumer=stats,
        writer=choose_writer(cfg.recording.writer, cfg.loop.clock), writer_cpus=realtime.other_cpus if realtime else None,
        start_detail={"backend": cfg.rig.backend, "mode": cfg.control.mode, "clock": cfg.loop.clock},
    )
    watch = SessionWatch(run)
    ss = cfg.session
    course = Course()

    def judged_part() -> dict[str, Any]:
        # The run's course, and the gap's figures over the part that is judged (the
        # stream's statistics cover everything from settle_s: computed again when it is another).
        out = course.figures()
        windows, out["gap_judged_over"] = course.windows(cfg.loop.settle_s)
        if windows is not None:
            out.update(figures_over(run.path, windows, cfg.loop.rate_hz, cfg.loop.settle_s))
        return out

    run.summary_sources.append(judged_part)
    run.summary_sources.append(lambda: judge(
        run.summary, gap_tolerance_m=ss.gap_tolerance_m, gap_peak_to_peak_max_m=ss.gap_peak_to_peak_max_m,
        missed_ticks_warn_fraction=ss.missed_ticks_warn_fraction))
    interrupted = False
    try:
        with run:
            run.summary.update({"backend": cfg.rig.backend, "mode": cfg.control.mode,
                                "set_point_m": cfg.control.set_point_m, "rate_hz": cfg.loop.rate_hz,
                                "clock": cfg.loop.clock})
            truth = rig.truth_differences()
            if truth:
                run.summary["sim_truth"] = truth
            meta = write_session_files(run.path, cfg.session, files or {})
            run.event(EventKind.SESSION, 0.0, **meta)
            # The loop's events reach the event log from a thread of the run's own: their JSON
            # and their write are not done in a tick.
            on_event = fan_out(watch.on_event, course.on_event, lambda t, kind, detail: run.post_event(kind, t, detail),
                               liveview.event if liveview is not None else None)
            if observer is not None:
                write_law(run.path, observer, law_source(cfg), margins)
            # Frames reach the recorder in blocks: a virtual-clock run of the simulated
            # rig then goes in compiled batches (rigctl.session.sim_batch). With no deadline
            # to keep, the virtual clock waits for the writer rather than outrun the disk
            # and drop frames; the real clock never waits (its drops are counted).
            sink = run.publish_block_waiting if cfg.loop.clock == "virtual" else run.publish_block
            loop = build_loop(cfg, rig, channel_map, None, on_event, observer, sink, realtime)
            loop.end_on_return = True
            # The clock starts once the writer is up (a writer process's start-up is half a
            # second of CPU): else it would compete with the first deadlines. A writer that
            # does not start fails the run through its health check, as any other.
            run.recorder.wait_ready()
            watch.attach(loop)
            bar = Progress(cfg.loop.duration_s, loop, stream) if progress and foreground is None else None
            end = "error"
            loop_summary = None
            try:
                with ExitStack() as stack:
                    for attach in attachments:
                        stack.enter_context(attach(loop, run))
                    # A replayed recording ends by itself: stop at its last row, not on an error.
                    loop_summary = _run_loop(loop, cfg.loop.duration_s, rig.reads_left, bar, foreground,
                                             watch.progress)
                    end = "duration reached"
            except KeyboardInterrupt:
                end = "interrupted"
                raise
            finally:
                loop.end(loop.clock.now(), end)
                # Also when the loop did not return: an interrupted run's summary says
                # whether it had tripped, and why.
                run.summary.update(watch.safety_figures(loop_summary))
                closed = _close_rig(rig, run)
            run.summary.update({f"loop_{k}": v for k, v in loop_summary.items()})
            if realtime is not None:
                # What the kernel held for the loop's thread, and why not more where it could not.
                run.summary["realtime"] = {**loop.clock.realtime, "note": realtime.note}
            run.summary["state"] = loop.state
            if closed is not None and run.summary.get("safety") != "tripped":
                raise closed  # the rig stopped answering with nothing to say why: an error
    except KeyboardInterrupt:
        interrupted = True  # the run folder is closed: summary.json says "interrupted"
    return SessionResult(run.path, dict(run.summary), interrupted)
