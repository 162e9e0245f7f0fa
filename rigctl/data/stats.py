"""Run statistics computed from the frame stream, batch by batch (off the loop thread).

The summary of a run (``summary.json``, ``rigctl runs``, the end of ``rigctl run``):
gap mean and RMS error, peak-to-peak oscillation, mean friction power loss sampled at
100 Hz (as the paper does), late ticks and lateness percentiles. Oscillation and
power figures skip the first ``settle_s`` seconds, where the loop is still pulling the
gap from its initial equilibrium to the set point. The run's last frame, the safe state
its session ended in, is counted but not judged.
"""
from __future__ import annotations

import math
import threading
from typing import Any, Sequence

import numpy as np


class RunStats:
    """Accumulates the summary figures of a run from batches of frames.

    Args:
        rate_hz: loop rate, Hz (for the 100 Hz power sampling).
        settle_s: time skipped before the steady-state figures, s.
        power_sample_hz: sampling rate of the friction power loss, Hz.
        late_threshold_s: lateness above which a tick counts as late, s (default a
            tenth of the period).
        windows: the judged part of the run as (start, end) pairs of rig time, s, instead
            of everything from ``settle_s`` (:mod:`rigctl.data.judgement`).
    """

    def __init__(self, rate_hz: float, settle_s: float = 0.5, power_sample_hz: float = 100.0,
                 late_threshold_s: float | None = None,
                 windows: Sequence[tuple[float, float]] | None = None) -> None:
        self.settle_s = float(settle_s)
        #: The judged part of the run, (start, end) pairs of rig time, s: frames inside one of
        #: them are the steady ones (None: every frame from ``settle_s`` on).
        self.windows = None if windows is None else [(float(a), float(b)) for a, b in windows]
        self.late_threshold_s = 0.1 / rate_hz if late_threshold_s is None else float(late_threshold_s)
        self.decimation = max(1, int(round(rate_hz / power_sample_hz)))
        self._lock = threading.Lock()
        self.frames = 0
        self.steady = 0
        #: Steady frames without a gap estimate (NaN: no healthy probe).
        self.gap_missing = 0
        self._gap_n = 0
        self._sum_gap = 0.0
        self._sum_err2 = 0.0
        self._sum_err = 0.0
        self._gap_min = math.inf
        self._gap_max = -math.inf
        self._true_min = math.inf
        self._true_max = -math.inf
        self._power_sum = 0.0
        self._power_n = 0
        self._lateness: list[np.ndarray] = []
        self._compute: list[np.ndarray] = []
        self.missed_ticks = 0
        self.t_last_s = math.nan
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self._chunk_rows = max(1, int(rate_hz))  # a second of frames

    def add(self, cols: np.ndarray) -> None:
        """Take one batch (structured array of :data:`rigctl.control.frame.DTYPE`).

        The figures are brought up to date once a second of frames has gathered (and by
        :meth:`result`): this runs on the recorder's writer thread, holding the GIL a
        real-clock loop waits for at its deadlines, and at these sizes a numpy call costs
        mostly its overhead (at 5 kHz, taking each batch on its own about doubled the
        loop's missed deadlines: docs/benchmarks.md, "Real clock").
        """
        with self._lock:
            self._pending.append(cols)
            self._pending_rows += len(cols)
            if self._pending_rows >= self._chunk_rows:
                self._consume()

    def _consume(self, final: bool = False) -> None:
        """Bring the figures up to date with the pending frames but the last one: the last
        frame of a run is its session's safe-state frame (rigctl.control.loop_end), not a
        tick of its control, so it is held back until another frame follows it, and at the
        end (``final``) only counted."""
        pending, self._pending, self._pending_rows = self._pending, [], 0
        if not pending:
            return
        last = pending[-1]
        self.missed_ticks = int(last["missed_ticks"][-1])
        self.t_last_s = float(last["t_s"][-1])
        if final:
            self.frames += 1
            pending[-1] = last[:-1]
        else:
            pending[-1], held = last[:-1], last[-1:]
            self._pending, self._pending_rows = [held], 1
        pending = [c for c in pending if len(c)]
        if not pending:
            return

        def joined(name: str) -> np.ndarray:
            return np.concatenate([c[name] for c in pending]) if len(pending) > 1 else pending[0][name]

        t = joined("t_s")
        self.frames += len(t)
        self._lateness.append(joined("lateness_s").astype(np.float32))
        self._compute.append(joined("compute_s").astype(np.float32))
        if self.windows is None:
            steady = t >= self.settle_s
        else:
            steady = np.zeros(len(t), dtype=bool)
            for a, b in self.windows:
                steady |= (t >= a) & (t < b)
        n = int(np.count_nonzero(steady))
        if n == 0:
            return
        whole = n == len(t)

        def field(name: str) -> np.ndarray:
            a = joined(name)
            return a if whole else a[steady]

        self.steady += n
        gap = field("gap_m")
        err = field("error_m")
        # A tick without a gap estimate (no healthy probe: NaN) is counted, and the gap's
        # figures are those of the ticks that had one, all from the same frames.
        known = np.isfinite(gap)
        if not known.all():
            self.gap_missing += int(np.count_nonzero(~known))
            gap, err = gap[known], err[known]
        if len(gap):
            self._gap_n += len(gap)
            self._sum_gap += float(gap.sum())
            self._sum_err2 += float(np.dot(err, err))
            self._sum_err += float(err.sum())
            self._gap_min = min(self._gap_min, float(gap.min()))
            self._gap_max = max(self._gap_max, float(gap.max()))
        tg = field("true_gap_m")
        if np.isfinite(tg).any():
            self._true_min = min(self._true_min, float(np.nanmin(tg)))
            self._true_max = max(self._true_max, float(np.nanmax(tg)))
        sample = field("power_loss_W")[field("tick") % self.decimation == 0]
        sample = sample[np.isfinite(sample)]
        self._power_sum += float(sample.sum())
        self._power_n += len(sample)

    def result(self) -> dict[str, Any]:
        """The summary figures (SI; NaN where there is nothing to say)."""
        with self._lock:
            self._consume(final=True)
            late = np.concatenate(self._lateness) if self._lateness else np.zeros(0, np.float32)
            comp = np.concatenate(self._compute) if self._compute else np.zeros(0, np.float32)
            n = self._gap_n
            nan = math.nan
            out: dict[str, Any] = {
                "frames_seen": self.frames,
                "settle_s": self.settle_s,
                "steady_frames": self.steady,
                "gap_missing_frames": self.gap_missing,
                "gap_mean_m": self._sum_gap / n if n else nan,
                "gap_rms_error_m": math.sqrt(self._sum_err2 / n) if n else nan,
                "gap_mean_error_m": self._sum_err / n if n else nan,
                "gap_peak_to_peak_m": self._gap_max - self._gap_min if n else nan,
                "true_gap_peak_to_peak_m": (self._true_max - self._true_min) if math.isfinite(self._true_min) else nan,
                "power_loss_mean_W": self._power_sum / self._power_n if self._power_n else nan,
                "missed_ticks": self.missed_ticks,
                "late_ticks": int(np.count_nonzero(late > self.late_threshold_s)) if late.size else 0,
                "late_threshold_s": self.late_threshold_s,
            }
            for q, name in ((50, "p50"), (99, "p99"), (99.9, "p99_9")):
                out[f"lateness_{name}_s"] = float(np.percentile(late, q)) if late.size else nan
            out["lateness_max_s"] = float(late.max()) if late.size else nan
            for q, name in ((50, "p50"), (99, "p99")):
                out[f"compute_{name}_s"] = float(np.percentile(comp, q)) if comp.size else nan
            return out
