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
    pid/terms_V           the law's gap, offset and rate terms (the PID's P, I, D), V
    disk/tilt_urad        tilt about x and y, urad
    disk/runout_um        runout estimate, um
    timing/lateness_us    tick start minus its deadline, us
    timing/compute_us     tick start to command written, us
    timing/period_us      time since the previous tick's start, us
    timing/missed_ticks   missed deadlines so far
    state/codes           mode (0 passive, 1 manual, 2 active), safety (0 ok, 1 warning, 2 tripped)
    sim/force_N           simulated rig only: external load and film force, N
    sim/power_loss_W      simulated rig only: friction power loss, W
    film/pressure_kPa     simulated rig only: film pressure field of one pad, kPa (~1 Hz)
    film/temperature_C    simulated rig only: film temperature field of one pad, deg C (~1 Hz)
    events                text log: start/stop, mode, set point, gains, safety, faults, marks
    event_table           markdown: the latest events, a line each (time, kind, source, detail)
    readout               markdown: gap, set point, supply pressure, state, mode, safety, trip cause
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

Sinks: see :mod:`rigctl.view.sinks`; the entity paths and encoding:
:mod:`rigctl.view.encoding`; the layout: :mod:`rigctl.view.blueprint`; the film
fields: :mod:`rigctl.view.film_worker`.
"""
from __future__ import annotations

import itertools
import logging
import math
import os
import threading
import time
from collections import deque
from typing import Any, Sequence

import numpy as np
import rerun as rr

from rigctl.control.frame import FIELD_NAMES, INDEX
from rigctl.view.blueprint import default_blueprint
from rigctl.view.encoding import DROPPED_PATH, N_FIELDS, STATUS_PATH, send_events, send_frame_columns, send_static_names
from rigctl.view.film_worker import FilmImager, model_dict
from rigctl.view.film_map import prepare_maps
from rigctl.view.readouts import Readouts
from rigctl.view.sinks import LiveViewError, open_stream

log = logging.getLogger(__name__)

_I_T = INDEX["t_s"]
_I_TICK = INDEX["tick"]
_I_TRUE = INDEX["true_gap_m"]
_I_PS = INDEX["supply_pressure_Pa"]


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
        mc = model_dict(model_config)
        self._film = FilmImager(mc, 1.0 / film_images_hz) if (mc is not None and film_images_hz > 0) else None
        if self._film is not None:
            # Before any loop starts: the worker's start-up and the first use of the maps'
            # code must not compete with deadlines (rigctl.view.film_map.prepare_maps).
            self._film.warm_up()
            prepare_maps(self._film.geometry)
        self._readouts = Readouts()
        bp = None
        if blueprint is True:
            bp = default_blueprint(sim=True, film=self._film is not None,
                                   film_bounds_mm=self._film.geometry.bounds_mm() if self._film is not None else None)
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
            if events:  # the session states first: the readouts of these frames show them
                self._readouts.events(events)
            if frames:
                self._log_frames(frames)
            if batches:
                self._log_batches(batches)
            if events:
                send_events(self.rec, events, self.rate_hz, self._readouts)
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
        send_frame_columns(self.rec, lambda i: cols[FIELD_NAMES[i]], len(cols), readouts=self._readouts)
        self._last_t = float(cols["t_s"][-1])

    def _send_frames(self, arr: np.ndarray) -> None:
        """Log a batch given as an (n, N_FIELDS) float array (the one place that talks to rerun)."""
        send_frame_columns(self.rec, lambda i: arr[:, i], arr.shape[0], readouts=self._readouts)
        self._last_t = float(arr[-1, _I_T])

    def _status(self, t_s: float, text: str, level: str = "INFO") -> None:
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
