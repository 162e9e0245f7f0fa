"""The live view: the frame stream in the rerun viewer, off the loop thread.

The loop thread calls :meth:`LiveView.publish` (a length check and a
``collections.deque.append``: it never blocks and never raises). A background thread
wakes every ``batch_interval_s`` of wall time, drains the hand-off and logs the frames
in columns with ``rr.send_columns`` (one call per entity per batch: a single ``rr.log``
costs tens of microseconds, far too much per tick). Events (mode and safety changes,
operator commands) arrive through :meth:`LiveView.event` and become ``rr.TextLog``
entries at their rig time.

Timelines: ``t`` is the rig's acquisition time (the frame's ``t_s``, a duration in s,
not the arrival time); ``tick`` is the tick index.

What is shown (entity paths carry the display unit; the recording stays SI)::

    gap/sensors_um        gap at sensors 1..4, um
    gap/estimate_um       estimated gap and set point, um
    gap/true_um           simulated rig only: true gap, um
    error/gap_error_um    set point minus estimated gap, um
    supply/pressure_kPa   measured supply pressure (gauge), kPa
    valve/voltage_V       servovalve command, V
    pid/terms_V           P, I, D terms, V
    disk/tilt_urad        tilt about x and y, urad
    disk/runout_um        runout estimate, um
    timing/tick_us        period, lateness, compute time, us
    timing/missed_ticks   missed deadlines so far
    state/codes           mode (0 passive, 1 manual, 2 active), safety (0 ok, 1 warning, 2 tripped)
    sim/force_N           simulated rig only: external load and film force, N
    sim/power_loss_W      simulated rig only: friction power loss, W
    film/pressure_kPa     simulated rig only: film pressure field of one pad, kPa (~1 Hz)
    film/temperature_C    simulated rig only: film temperature field of one pad, deg C (~1 Hz)
    events                text log: start/stop, mode, set point, gains, safety, faults, marks
    liveview/status       text log of the live view itself (what it dropped or thinned)
    liveview/dropped_frames  frames the live view did not show because it fell behind

Drop/thin policy (the loop and the recording never lose anything to the live view):

* ``thin_to_hz``: show at most this many frames per second of rig time (every k-th
  tick, chosen by tick number so it is deterministic). None shows every frame.
* When the viewer or the encoder falls behind, the hand-off grows. A drain that finds
  more than ``max_batch_frames`` waiting shows every k-th of them (the rest counted as
  *thinned under load*); a hand-off that reaches ``max_pending`` refuses new frames
  (counted as *dropped*). Both counts are logged (at most every 5 s), sent as
  ``liveview/status`` text and ``liveview/dropped_frames``, and returned by
  :meth:`LiveView.stats`.

Film fields: with a ``model_config`` the film's pressure and temperature fields are
solved for the recorded true gap and supply pressure at ``film_images_hz`` of rig
time, in a separate worker *process*: the film solver's kernels hold the GIL for tens
of milliseconds, which a thread would steal from the loop.

Sinks: ``"spawn"`` (a local viewer; without a display it says what to do instead and
carries on without it), ``"connect"`` / ``"connect:URL"`` / ``("connect", URL)`` (a
running viewer or server), ``"serve"`` / ``"serve:PORT"`` / ``"serve:HOST:PORT"`` (a gRPC
server a viewer on another screen connects to; bound to 127.0.0.1 unless a host is
given), ``"rrd:FILE"`` / ``("rrd", FILE)`` (an ``.rrd`` file). Several at once.
"""
from __future__ import annotations

import argparse
import itertools
import logging
import math
import os
import shutil
import sys
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from rigctl.control.frame import FIELD_NAMES, INDEX, EventKind

log = logging.getLogger(__name__)

N_FIELDS = len(FIELD_NAMES)
DEFAULT_SERVE_PORT = 9876
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"

#: (entity path, ((frame field, scale to the display unit, series name), ...), sim only)
SERIES: tuple[tuple[str, tuple[tuple[str, float, str], ...], bool], ...] = (
    ("gap/sensors_um", tuple((f"gap_{i}_m", 1e6, f"sensor {i}") for i in range(1, 5)), False),
    ("gap/estimate_um", (("gap_m", 1e6, "estimated gap"), ("set_point_m", 1e6, "set point")), False),
    ("gap/true_um", (("true_gap_m", 1e6, "true gap (sim)"),), True),
    ("error/gap_error_um", (("error_m", 1e6, "set point - gap"),), False),
    ("supply/pressure_kPa", (("supply_pressure_Pa", 1e-3, "supply pressure"),), False),
    ("valve/voltage_V", (("valve_voltage_V", 1.0, "valve voltage"),), False),
    ("pid/terms_V", (("p_term_V", 1.0, "P"), ("i_term_V", 1.0, "I"), ("d_term_V", 1.0, "D")), False),
    ("disk/tilt_urad", (("tilt_x_rad", 1e6, "tilt x"), ("tilt_y_rad", 1e6, "tilt y")), False),
    ("disk/runout_um", (("runout_m", 1e6, "runout"),), False),
    ("timing/tick_us", (("period_s", 1e6, "period"), ("lateness_s", 1e6, "lateness"),
                        ("compute_s", 1e6, "compute")), False),
    ("timing/missed_ticks", (("missed_ticks", 1.0, "missed ticks"),), False),
    ("state/codes", (("mode", 1.0, "mode (0 passive, 1 manual, 2 active)"),
                     ("safety", 1.0, "safety (0 ok, 1 warning, 2 tripped)")), False),
    ("sim/force_N", (("external_force_N", 1.0, "external load"), ("film_force_N", 1.0, "film force")), True),
    ("sim/power_loss_W", (("power_loss_W", 1.0, "friction power loss"),), True),
)
#: Entity paths of the scalar series, and of the sim-only ones.
SCALAR_PATHS: tuple[str, ...] = tuple(p for p, _, _ in SERIES)
SIM_PATHS: tuple[str, ...] = tuple(p for p, _, sim in SERIES if sim)
FILM_PRESSURE_PATH = "film/pressure_kPa"
FILM_TEMPERATURE_PATH = "film/temperature_C"
EVENTS_PATH = "events"
STATUS_PATH = "liveview/status"
DROPPED_PATH = "liveview/dropped_frames"

_I_T = INDEX["t_s"]
_I_TICK = INDEX["tick"]
_I_TRUE = INDEX["true_gap_m"]
_I_PS = INDEX["supply_pressure_Pa"]
_SERIES_IDX = tuple((path, np.array([INDEX[f] for f, _, _ in s]), np.array([k for _, k, _ in s]), sim)
                    for path, s, sim in SERIES)

# Event kinds shown as warnings / errors in the text log.
_ERROR_KINDS = {EventKind.FAULT.label, EventKind.ERROR.label, EventKind.TRIP.label}
_WARN_KINDS = {EventKind.SAFETY.label, EventKind.FALLBACK.label, EventKind.DROPPED.label}


class LiveViewError(ValueError):
    """A live-view argument is not valid; the message names it and what is allowed."""


# ====================================================================== sinks
def has_display() -> bool:
    """Whether a local viewer window can open (Linux needs DISPLAY or WAYLAND_DISPLAY)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def rerun_executable() -> str | None:
    """The ``rerun`` viewer binary: next to this Python (a venv's bin/) or on PATH."""
    here = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if here.is_file():
        return str(here)
    return shutil.which("rerun")


NO_DISPLAY_HINT = ("no display for a local viewer (DISPLAY/WAYLAND_DISPLAY unset): record to a file with "
                   "--rrd FILE and open it later with `rerun FILE`, or use --viewer serve and connect a "
                   "viewer on another machine with `rerun rerun+http://HOST:9876/proxy`")


def parse_sink(spec: Any) -> tuple[str, Any]:
    """One sink spec -> ``(kind, arg)``: ``("spawn", None)``, ``("connect", url)``,
    ``("serve", (host, port))`` or ``("rrd", Path)``. Raises :class:`LiveViewError`."""
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        kind, arg = str(spec[0]), spec[1]
    elif isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec)
        kind, _, arg = s.partition(":")
        arg = arg or None
    else:
        raise LiveViewError(f"viewer sink {spec!r}: allowed: 'spawn', 'connect[:URL]', 'serve[:[HOST:]PORT]', "
                            "'rrd:FILE' or a (kind, argument) pair")
    if kind == "spawn":
        return "spawn", None
    if kind == "connect":
        url = str(arg) if arg else DEFAULT_CONNECT_URL
        if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise LiveViewError(f"viewer connect URL {url!r}: allowed: rerun+http://HOST:PORT/proxy "
                                "(or rerun:// / rerun+https://)")
        return "connect", url
    if kind == "serve":
        host, port = "127.0.0.1", DEFAULT_SERVE_PORT
        if arg:
            text = str(arg)
            if ":" in text:
                host, _, ptxt = text.rpartition(":")
            else:
                ptxt = text
            try:
                port = int(ptxt)
            except ValueError:
                raise LiveViewError(f"viewer serve {text!r}: allowed: PORT or HOST:PORT "
                                    "(default 127.0.0.1:9876)") from None
            if not 0 <= port <= 65535:
                raise LiveViewError(f"viewer serve port {port}: allowed: 0..65535")
        return "serve", (host, port)
    if kind == "rrd":
        if not arg:
            raise LiveViewError("viewer sink 'rrd' needs a file: 'rrd:FILE'")
        return "rrd", Path(arg)
    raise LiveViewError(f"viewer sink kind {kind!r} (from {spec!r}): allowed: spawn, connect, serve, rrd")


def open_stream(sinks: Sequence[Any], application_id: str = "rigctl", blueprint: Any = None,
                spawn_port: int = 9876) -> tuple[Any, list[str], list[str]]:
    """A new rerun recording stream logging to ``sinks``.

    Returns ``(recording, described sinks, messages)``; ``recording`` is None when no
    sink could be opened (e.g. only ``spawn`` and no display). Messages say what was
    skipped and what to do instead.
    """
    import rerun as rr

    parsed = [parse_sink(s) for s in sinks]
    messages: list[str] = []
    native: list[Any] = []
    described: list[str] = []
    for kind, arg in parsed:
        if kind == "spawn":
            if not has_display():
                messages.append(f"--viewer spawn skipped: {NO_DISPLAY_HINT}")
                continue
            exe = rerun_executable()
            if exe is None:
                messages.append("--viewer spawn skipped: no `rerun` viewer binary found (pip install "
                                "rerun-sdk); use --rrd FILE instead")
                continue
            try:
                from rerun._spawn import _spawn_viewer

                _spawn_viewer(port=spawn_port, executable_path=exe)
            except Exception as exc:  # no crash for a viewer that cannot start
                messages.append(f"--viewer spawn failed ({exc}); use --rrd FILE or --viewer serve instead")
                continue
            native.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{spawn_port}/proxy"))
            described.append(f"spawned viewer on port {spawn_port}")
        elif kind == "connect":
            native.append(rr.GrpcSink(arg))
            described.append(f"viewer at {arg}")
        elif kind == "serve":
            host, port = arg
            sink = rr.GrpcServerSink(host, port)
            native.append(sink)
            uri = getattr(sink, "uri", f"rerun+http://{host}:{port}/proxy")
            described.append(f"serving on {uri} (connect with: rerun {uri})")
        elif kind == "rrd":
            arg.parent.mkdir(parents=True, exist_ok=True)
            native.append(rr.FileSink(str(arg)))
            described.append(f"file {arg}")
    if not native:
        return None, described, messages
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.set_sinks(*native)
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=True, make_default=True)
    return rec, described, messages


# ====================================================================== blueprint
def default_blueprint(sim: bool = True, film: bool = True, live_window_s: float | None = 10.0) -> Any:
    """The operator's layout: gap vs set point large on the left, the rest beside it.

    ``live_window_s``: the time series show the last this many seconds before the time
    cursor (a scrolling window for the live view); None shows the whole recording.
    """
    import rerun.blueprint as rrb

    kw: dict[str, Any] = {}
    if live_window_s is not None:
        kw["time_ranges"] = rrb.VisibleTimeRange(
            "t", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(live_window_s)),
            end=rrb.TimeRangeBoundary.cursor_relative())

    def ts(name: str, contents: Any) -> Any:
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents, **kw)

    gap = ts("Gap vs set point (um)", ["gap/**"])
    side = [
        ts("Error (um)", ["error/**"]),
        ts("Supply pressure (kPa)", ["supply/**"]),
        ts("Valve voltage (V)", ["valve/**"]),
        ts("PID terms (V)", ["pid/**"]),
        ts("Disk tilt (urad) and runout (um)", ["disk/**"]),
        ts("Loop timing (us) and missed ticks", ["timing/**"]),
    ]
    if sim:
        side.append(ts("Simulated rig: load, film force (N), power loss (W)", ["sim/**"]))
    bottom: list[Any] = [rrb.TextLogView(name="Events", origin=EVENTS_PATH),
                         rrb.TextLogView(name="Live view", origin="liveview")]
    if film and sim:
        bottom = [rrb.TensorView(name="Film pressure (kPa)", origin=FILM_PRESSURE_PATH),
                  rrb.TensorView(name="Film temperature (deg C)", origin=FILM_TEMPERATURE_PATH)] + bottom
    left = rrb.Vertical(gap, rrb.Horizontal(*bottom), row_shares=[3, 1])
    right = rrb.Grid(*side, grid_columns=2)
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=False)


# ====================================================================== logging helpers
def send_static_names(rec: Any, sim: bool = True) -> None:
    """Series names (with units) for every scalar entity, as static data."""
    import rerun as rr

    for path, series, is_sim in SERIES:
        if is_sim and not sim:
            continue
        rec.log(path, rr.SeriesLines(names=[name for _, _, name in series]), static=True)


def send_frame_columns(rec: Any, column: Callable[[int], np.ndarray], n: int,
                       *, include_sim: bool | None = None) -> list[str]:
    """Log ``n`` frames given column-wise: ``column(field_index) -> float array (n,)``.

    One ``send_columns`` per entity. Sim-only entities are sent when ``include_sim`` is
    True, or (None) when any true gap in the batch is finite. Returns the paths sent.
    """
    import rerun as rr

    if n == 0:
        return []
    t = np.asarray(column(_I_T), dtype=np.float64)
    tick = np.asarray(column(_I_TICK)).astype(np.int64)
    indexes = [rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=tick)]
    if include_sim is None:
        include_sim = bool(np.isfinite(np.asarray(column(_I_TRUE), dtype=np.float64)).any())
    sent = []
    for path, idx, scale, sim in _SERIES_IDX:
        if sim and not include_sim:
            continue
        if len(idx) == 1:
            values = np.asarray(column(int(idx[0])), dtype=np.float64) * scale[0]
        else:
            values = np.column_stack([np.asarray(column(int(i)), dtype=np.float64) for i in idx]) * scale
        rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values))
        sent.append(path)
    return sent


def event_text(kind: str, detail: dict) -> tuple[str, str]:
    """An event as one text-log line and its level (INFO, WARN, ERROR)."""
    level = "INFO"
    if kind in _ERROR_KINDS:
        level = "ERROR"
    elif kind in _WARN_KINDS:
        level = "WARN"
        if kind == EventKind.SAFETY.label and detail.get("to") == "tripped":
            level = "ERROR"
    if kind == EventKind.MODE.label and "to" in detail:
        text = f"mode {detail.get('from')} -> {detail['to']}"
    elif kind == EventKind.SAFETY.label:
        text = f"safety {detail.get('from')} -> {detail.get('to')}: {detail.get('reason') or ''}".rstrip(": ")
    elif kind == EventKind.SET_POINT.label and "set_point_m" in detail:
        text = f"set point {float(detail['set_point_m']) * 1e6:.3f} um"
        if detail.get("ramp_rate_m_s"):
            text += f" (ramp {float(detail['ramp_rate_m_s']) * 1e6:g} um/s)"
    else:
        parts = ", ".join(f"{k}={v}" for k, v in detail.items() if k not in ("wall_utc",))
        text = f"{kind}: {parts}" if parts else kind
    return text, level


def send_events(rec: Any, events: Sequence[tuple[float, str, dict]], rate_hz: float) -> None:
    """Log ``(t_s, kind, detail)`` events as TextLog rows on both timelines.

    The ``tick`` of an event is ``round(t_s * rate_hz)`` (exact on the virtual clock,
    the nearest tick on the real one).
    """
    import rerun as rr

    if not events:
        return
    t = np.array([float(e[0]) for e in events])
    texts, levels = zip(*(event_text(k, d) for _, k, d in events))
    tick = np.round(t * rate_hz).astype(np.int64)
    rec.send_columns(EVENTS_PATH,
                     indexes=[rr.TimeColumn("t", duration=t), rr.TimeColumn("tick", sequence=tick)],
                     columns=rr.TextLog.columns(text=list(texts), level=list(levels)))


def send_film(rec: Any, t_s: float, tick: int, pressure_Pa: np.ndarray, temperature_C: np.ndarray) -> None:
    """Log one pad's pressure (as kPa) and temperature (deg C) fields at rig time ``t_s``."""
    import rerun as rr

    rec.set_time("t", duration=float(t_s))
    rec.set_time("tick", sequence=int(tick))
    names = ["radius", "angle"]
    rec.log(FILM_PRESSURE_PATH, rr.Tensor(np.asarray(pressure_Pa, dtype=np.float32) * 1e-3, dim_names=names))
    rec.log(FILM_TEMPERATURE_PATH, rr.Tensor(np.asarray(temperature_C, dtype=np.float32), dim_names=names))


# ====================================================================== film worker
_PROBLEMS: dict[str, Any] = {}


def solve_film(model_config: dict, film_thickness_m: float, supply_pressure_Pa: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Pressure (Pa) and temperature (deg C) fields of one pad at a gap (m) and supply
    pressure (Pa gauge), without squeeze. Runs in the film worker process."""
    import json

    from model import ModelConfig, Problem, solve

    key = json.dumps(model_config, sort_keys=True, default=str)
    problem = _PROBLEMS.get(key)
    if problem is None:
        problem = _PROBLEMS[key] = Problem.from_config(ModelConfig.model_validate(model_config))
    res = solve(problem, film_thickness_m=film_thickness_m, supply_pressure_Pa=supply_pressure_Pa,
                squeeze_velocity_m_s=0.0)
    return np.asarray(res.pressure_Pa), np.asarray(res.temperature_C)


def _model_dict(model_config: Any) -> dict | None:
    if model_config is None:
        return None
    if hasattr(model_config, "model_dump"):
        return model_config.model_dump(mode="json")
    return dict(model_config)


def _film_worker_main() -> None:
    """The film worker process: pickled ``(model_config, gap_m, supply_Pa)`` requests on
    stdin, pickled ``("ok", pressure, temperature)`` or ``("error", text)`` on stdout."""
    import pickle

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            req = pickle.load(inp)
        except EOFError:
            return
        try:
            p, t = solve_film(*req)
            pickle.dump(("ok", p, t), out)
        except Exception as exc:  # reported to the parent, which turns film images off
            pickle.dump(("error", f"{type(exc).__name__}: {exc}"), out)
        out.flush()


class _FilmImager:
    """Solves film fields in one worker process, at most one request in flight.

    A process, not a thread: the solver's numba kernels hold the GIL for tens of ms.
    A plain subprocess (not multiprocessing) so the worker never re-imports the
    caller's ``__main__``. A small thread here does the blocking pipe I/O (which
    releases the GIL); the live view's drain thread only offers and polls.
    """

    def __init__(self, model_config: dict, every_s: float) -> None:
        self.model_config = model_config
        self.every_s = every_s
        self._next_t = -math.inf
        self._proc: Any = None
        self._thread: threading.Thread | None = None
        self._request: tuple | None = None
        self._result: tuple | None = None
        self._busy = False
        self._cv = threading.Condition()
        self.failed = False
        self.images = 0

    def _start(self) -> None:
        import subprocess

        code = "from rigctl.view.liveview import _film_worker_main; _film_worker_main()"
        self._proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self._thread = threading.Thread(target=self._io, name="rigctl-liveview-film", daemon=True)
        self._thread.start()

    def _io(self) -> None:
        import pickle

        proc = self._proc
        while True:
            with self._cv:
                while self._request is None and not self.failed:
                    self._cv.wait()
                if self.failed:
                    return
                req, at = self._request
            try:
                pickle.dump(req, proc.stdin)
                proc.stdin.flush()
                reply = pickle.load(proc.stdout)
            except Exception as exc:
                reply = ("error", f"the film worker stopped ({type(exc).__name__}: {exc})")
            with self._cv:
                self._request = None
                self._result = (reply, at)
                self._cv.notify_all()
                if reply[0] != "ok":
                    return

    def offer(self, t_s: float, tick: int, gap_m: float, supply_Pa: float) -> None:
        if self.failed or self._busy or t_s < self._next_t:
            return
        if not (math.isfinite(gap_m) and gap_m > 0 and math.isfinite(supply_Pa)):
            return
        if self._proc is None:
            self._start()
        self._next_t = t_s + self.every_s
        with self._cv:
            self._busy = True
            self._request = ((self.model_config, float(gap_m), max(0.0, float(supply_Pa))), (t_s, tick))
            self._cv.notify_all()

    def poll(self, rec: Any) -> None:
        with self._cv:
            res = self._result
            self._result = None
        if res is None:
            return
        self._busy = False
        reply, (t_s, tick) = res
        if reply[0] != "ok":
            self.failed = True
            log.warning("live view: film fields turned off, the solver failed: %s", reply[1])
            return
        send_film(rec, t_s, tick, reply[1], reply[2])
        self.images += 1

    def wait(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while self._busy and self._result is None and not self.failed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._cv.wait(left)

    def close(self) -> None:
        with self._cv:
            self.failed = True
            self._cv.notify_all()
        proc = self._proc
        if proc is not None:
            try:
                proc.stdin.close()
            except Exception:
                pass
            try:
                proc.wait(timeout=2.0)
            except Exception:
                proc.kill()  # our own worker, by its handle
            self._proc = None


# ====================================================================== the live view
class LiveView:
    """Frames to the rerun viewer, off the loop thread (see the module docstring).

    Args:
        sinks: sink specs (``"spawn"``, ``"connect:URL"``, ``"serve"``, ``"rrd:FILE"``, ...).
        rate_hz: the loop rate, Hz (for thinning and the tick of events).
        thin_to_hz: show at most this many frames per second of rig time (None: all).
        application_id: rerun application id (the viewer keys blueprints by it).
        blueprint: send the default operator blueprint (True), a given blueprint, or none (False).
        film_images_hz: film field images per second of rig time (0 disables them).
        model_config: the film model's configuration (``model.ModelConfig`` or its dict);
            film images are drawn only with it and only for frames with a true gap.
        batch_interval_s: wall time between drains, s.
        max_pending: hand-off bound, frames (beyond it new frames are dropped and counted).
        max_batch_frames: a drain with more frames waiting thins them to about this many.
    """

    def __init__(self, sinks: Sequence[Any], *, rate_hz: float, thin_to_hz: float | None = None,
                 application_id: str = "rigctl", blueprint: Any = True, film_images_hz: float = 1.0,
                 model_config: Any = None, batch_interval_s: float = 0.1, max_pending: int = 200_000,
                 max_batch_frames: int = 50_000, spawn_port: int = 9876) -> None:
        if isinstance(sinks, (str, os.PathLike)) or (isinstance(sinks, tuple) and len(sinks) == 2
                                                     and isinstance(sinks[0], str) and ":" not in sinks[0]
                                                     and sinks[0] in ("connect", "serve", "rrd")):
            sinks = [sinks]
        self.rate_hz = _positive("rate_hz", rate_hz, "Hz")
        if thin_to_hz is not None:
            thin_to_hz = _positive("thin_to_hz", thin_to_hz, "Hz")
        self.thin_to_hz = thin_to_hz
        # Deterministic thinning by tick number: every k-th tick.
        self.thin_every = 1 if thin_to_hz is None else max(1, int(round(self.rate_hz / thin_to_hz)))
        film_images_hz = float(film_images_hz)
        if not (film_images_hz >= 0 and math.isfinite(film_images_hz)):
            raise LiveViewError(f"film_images_hz={film_images_hz!r}; allowed: >= 0 (0 disables film images)")
        self.batch_interval_s = _positive("batch_interval_s", batch_interval_s, "s")
        self.max_pending = int(max_pending)
        self.max_batch_frames = max(1, int(max_batch_frames))
        self._q: deque = deque()
        self._bq: deque = deque()   # whole batches (publish_batch)
        self._batch_rows = 0
        self._bq_lock = threading.Lock()
        self._events: deque = deque()
        self.dropped = 0            # refused by publish (hand-off full or closed)
        self.thinned_under_load = 0  # not shown because a drain found too many frames
        self.thinned = 0            # not shown by thin_to_hz (by design, not a loss)
        self.shown = 0
        self.batches = 0
        self.errors = 0
        self._reported_lost = 0
        self._last_report = -math.inf
        self._closed = False
        self._close_lock = threading.Lock()
        self._stop = threading.Event()
        mc = _model_dict(model_config)
        self._film = _FilmImager(mc, 1.0 / film_images_hz) if (mc is not None and film_images_hz > 0) else None
        bp = None
        if blueprint is True:
            bp = default_blueprint(sim=True, film=self._film is not None)
        elif blueprint not in (False, None):
            bp = blueprint
        self.rec, self.sinks, self.messages = open_stream(sinks, application_id, bp, spawn_port)
        for m in self.messages:
            # info, not warning: liveview_from_args prints them for the command line.
            log.info("live view: %s", m)
        self.enabled = self.rec is not None
        if not self.enabled:
            self._closed = True
            return
        try:
            send_static_names(self.rec)
            for m in self.messages:
                self._status(0.0, m, "WARN")
        except Exception:
            log.exception("live view: could not send the series names")
        self._thread = threading.Thread(target=self._run, name="rigctl-liveview", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ loop thread
    def publish(self, frame: tuple) -> None:
        """Hand one frame (tuple in FIELD_NAMES order) to the live view. Never blocks, never raises."""
        if len(self._q) < self.max_pending:
            self._q.append(frame)
        else:
            self.dropped += 1

    def publish_batch(self, cols: np.ndarray) -> None:
        """Hand a whole batch (structured array of :data:`rigctl.control.frame.DTYPE`) to the live view.

        Meant for the recorder's ``on_batch`` callback (its writer thread, after the batch
        is on disk): the frames are then converted to columns once, by the recorder, and
        the loop thread does no live-view work at all. Never blocks, never raises.
        """
        n = len(cols)
        # A lock is fine here: this runs on the recorder's writer thread, not the loop's.
        with self._bq_lock:
            if self._batch_rows + n <= self.max_pending:
                self._batch_rows += n
                self._bq.append(cols)
                return
            self.dropped += n

    def event(self, t_s: float, kind: str, detail: dict | None = None) -> None:
        """An event at rig time ``t_s``, s (same signature as the loop's ``on_event``)."""
        if self._closed or len(self._events) >= 10_000:
            return
        self._events.append((float(t_s), str(kind), dict(detail or {})))

    # ------------------------------------------------------------ drain thread
    def _run(self) -> None:
        while not self._stop.wait(self.batch_interval_s):
            self._drain_once()
        # Final drain: everything handed off before close.
        self._drain_once()
        while self._q or self._bq:
            self._drain_once()

    def _drain_once(self) -> None:
        q = self._q
        n = len(q)
        pop = q.popleft
        frames = [pop() for _ in range(n)]
        evs = self._events
        ne = len(evs)
        events = [evs.popleft() for _ in range(ne)]
        nb = len(self._bq)
        batches = [self._bq.popleft() for _ in range(nb)]
        try:
            if frames:
                self._log_frames(frames)
            if batches:
                self._log_batches(batches)
            if events:
                send_events(self.rec, events, self.rate_hz)
            if self._film is not None:
                self._film.poll(self.rec)
            self._report()
        except Exception as exc:
            self.errors += 1
            if self.errors <= 3:
                log.warning("live view: logging failed (%s: %s); the loop and the recording are not "
                            "affected", type(exc).__name__, exc)

    def _log_frames(self, frames: list) -> None:
        k = self.thin_every
        if k > 1:
            kept = [f for f in frames if f[_I_TICK] % k == 0]
            self.thinned += len(frames) - len(kept)
            frames = kept
        if len(frames) > self.max_batch_frames:
            # Behind: show an even subset and say so.
            step = -(-len(frames) // self.max_batch_frames)
            kept = frames[::step]
            self.thinned_under_load += len(frames) - len(kept)
            frames = kept
        n = len(frames)
        if n == 0:
            return
        arr = np.fromiter(itertools.chain.from_iterable(frames), np.float64, count=n * N_FIELDS)
        arr = arr.reshape(n, N_FIELDS)
        self._send_frames(arr)
        self.shown += n
        self.batches += 1
        if self._film is not None:
            last = arr[-1]
            self._film.offer(float(last[_I_T]), int(last[_I_TICK]), float(last[_I_TRUE]), float(last[_I_PS]))

    def _log_batches(self, batches: list) -> None:
        cols = np.concatenate(batches) if len(batches) > 1 else batches[0]
        with self._bq_lock:
            self._batch_rows -= sum(len(b) for b in batches)
        k = self.thin_every
        if k > 1:
            keep = cols[cols["tick"] % k == 0]
            self.thinned += len(cols) - len(keep)
            cols = keep
        if len(cols) > self.max_batch_frames:
            step = -(-len(cols) // self.max_batch_frames)
            keep = cols[::step]
            self.thinned_under_load += len(cols) - len(keep)
            cols = keep
        n = len(cols)
        if n == 0:
            return
        self._send_columns(cols)
        self.shown += n
        self.batches += 1
        if self._film is not None:
            last = cols[-1]
            self._film.offer(float(last["t_s"]), int(last["tick"]), float(last["true_gap_m"]),
                             float(last["supply_pressure_Pa"]))

    def _send_columns(self, cols: np.ndarray) -> None:
        """Log a batch given as a structured array (see :meth:`publish_batch`)."""
        send_frame_columns(self.rec, lambda i: cols[FIELD_NAMES[i]], len(cols))
        self._last_t = float(cols["t_s"][-1])

    def _send_frames(self, arr: np.ndarray) -> None:
        """Log a batch given as an (n, N_FIELDS) float array (the one place that talks to rerun)."""
        send_frame_columns(self.rec, lambda i: arr[:, i], arr.shape[0])
        self._last_t = float(arr[-1, _I_T])

    def _status(self, t_s: float, text: str, level: str = "INFO") -> None:
        import rerun as rr

        self.rec.set_time("t", duration=float(t_s))
        self.rec.log(STATUS_PATH, rr.TextLog(text, level=level))

    def _report(self, final: bool = False) -> None:
        lost = self.dropped + self.thinned_under_load
        if lost == self._reported_lost:
            return
        now = time.monotonic()
        if not final and now - self._last_report < 5.0:
            return
        self._last_report = now
        new = lost - self._reported_lost
        self._reported_lost = lost
        t = getattr(self, "_last_t", 0.0)
        msg = (f"live view behind: {new} frames not shown since the last report ({self.dropped} dropped at "
               f"the hand-off, {self.thinned_under_load} thinned under load in total); the loop and the "
               "recording are not affected")
        log.warning(msg)
        import rerun as rr

        self._status(t, msg, "WARN")
        self.rec.log(DROPPED_PATH, rr.Scalars(float(lost)))

    # ------------------------------------------------------------ close
    def stats(self) -> dict[str, Any]:
        """Counters: frames shown, thinned (by thin_to_hz), thinned under load, dropped, batches, errors."""
        return {"shown": self.shown, "thinned": self.thinned, "thinned_under_load": self.thinned_under_load,
                "dropped": self.dropped, "batches": self.batches, "errors": self.errors,
                "pending": len(self._q) + self._batch_rows, "film_images": self._film.images if self._film else 0,
                "sinks": list(self.sinks), "messages": list(self.messages)}

    def close(self, timeout_s: float = 10.0) -> dict[str, Any]:
        """Show what was handed off, flush the sinks and stop. Idempotent; never raises."""
        with self._close_lock:
            if self._closed:
                return self.stats()
            self._closed = True
        try:
            self._stop.set()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("live view: the logging thread did not finish within %.1f s; %d frames not "
                            "shown", timeout_s, len(self._q))
            else:
                if self._film is not None:
                    self._film.wait(min(5.0, timeout_s))
                    self._film.poll(self.rec)
                self._report(final=True)
        except Exception as exc:
            log.warning("live view: error while closing: %s", exc)
        finally:
            if self._film is not None:
                self._film.close()
            try:
                self.rec.flush(timeout_sec=min(5.0, timeout_s))
            except Exception as exc:
                log.warning("live view: flush to the viewer did not complete (%s)", exc)
            try:
                self.rec.disconnect()
            except Exception:
                pass
        return self.stats()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"LiveView({self.sinks!r}, shown={self.shown}, dropped={self.dropped})"


def _positive(name: str, value: Any, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LiveViewError(f"{name}={value!r}; allowed: a positive number ({unit})") from None
    if not (v > 0 and math.isfinite(v)):
        raise LiveViewError(f"{name}={value!r} {unit}; allowed: a positive, finite number")
    return v


def fan_out(*sinks: Callable[..., Any] | None) -> Callable[..., None] | None:
    """One callable calling each non-None sink in order (for the loop's publish/on_event)."""
    live = [s for s in sinks if s is not None]
    if not live:
        return None
    if len(live) == 1:
        return live[0]
    if len(live) == 2:
        a, b = live

        def two(*args: Any) -> None:
            a(*args)
            b(*args)
        return two

    def many(*args: Any) -> None:
        for s in live:
            s(*args)
    return many


# ====================================================================== command line
class _ViewerAction(argparse.Action):
    """``--viewer spawn``, ``--viewer serve [HOST:]PORT``, ``--viewer connect URL`` (repeatable)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        vals = list(values)
        kind = vals[0]
        if kind not in ("spawn", "connect", "serve"):
            parser.error(f"--viewer {kind}: allowed: spawn, connect [URL], serve [[HOST:]PORT]")
        if len(vals) > 2 or (kind == "spawn" and len(vals) > 1):
            parser.error(f"--viewer {' '.join(vals)}: too many values (spawn takes none, connect a URL, "
                         "serve a [HOST:]PORT)")
        spec = kind if len(vals) == 1 else f"{kind}:{vals[1]}"
        try:
            parse_sink(spec)
        except LiveViewError as exc:
            parser.error(str(exc))
        items = list(getattr(namespace, self.dest, None) or [])
        items.append(spec)
        setattr(namespace, self.dest, items)


def add_viewer_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--viewer spawn|connect [URL]|serve [[HOST:]PORT]`` (repeatable) and ``--rrd FILE``."""
    g = parser.add_argument_group(
        "live view (rerun)",
        "Show the run in the rerun viewer while it runs; several sinks at once are fine. The loop never "
        "waits for the viewer: a slow viewer gets thinned data, the recording gets everything.")
    g.add_argument("--viewer", dest="viewer", action=_ViewerAction, nargs="+", metavar="KIND",
                   default=[],
                   help="spawn: a viewer window on this machine; connect [URL]: a running viewer "
                        f"(default {DEFAULT_CONNECT_URL}); serve [[HOST:]PORT]: serve the data for a viewer "
                        "on a second screen (127.0.0.1:9876 unless told; use 0.0.0.0:PORT for the network; "
                        "connect with `rerun rerun+http://HOST:PORT/proxy`). Repeatable.")
    g.add_argument("--rrd", dest="rrd", metavar="FILE", default=None,
                   help="also write the live view to an .rrd file (open it later with `rerun FILE`)")
    g.add_argument("--viewer-hz", dest="viewer_hz", type=float, default=None, metavar="HZ",
                   help="show at most this many frames per second of rig time (default: every frame)")


def viewer_sinks(args: argparse.Namespace) -> list[str]:
    """The sink specs of parsed ``--viewer`` / ``--rrd`` arguments."""
    sinks = list(getattr(args, "viewer", None) or [])
    rrd = getattr(args, "rrd", None)
    if rrd:
        sinks.append(f"rrd:{rrd}")
    return sinks


def liveview_from_args(args: argparse.Namespace, rate_hz: float, model_config: Any = None) -> LiveView | None:
    """A :class:`LiveView` for the parsed arguments, or None when none was asked for or
    none of the asked sinks can open (the reason is printed to stderr)."""
    sinks = viewer_sinks(args)
    if not sinks:
        return None
    hz = getattr(args, "viewer_hz", None)
    view = LiveView(sinks, rate_hz=rate_hz, thin_to_hz=hz, model_config=model_config)
    for m in view.messages:
        print(f"live view: {m}", file=sys.stderr)
    if not view.enabled:
        print("live view: off (no sink could be opened); the run goes on", file=sys.stderr)
        return None
    for s in view.sinks:
        print(f"live view: {s}", file=sys.stderr)
    return view


__all__ = [
    "LiveView", "LiveViewError", "add_viewer_arguments", "liveview_from_args", "viewer_sinks",
    "default_blueprint", "open_stream", "parse_sink", "fan_out", "has_display", "send_frame_columns",
    "send_events", "send_static_names", "SERIES", "SCALAR_PATHS", "SIM_PATHS",
]
