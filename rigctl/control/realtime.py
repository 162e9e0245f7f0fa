"""Real-time scheduling of the loop: what the machine permits, what is applied, what was in force.

A loop that shares its CPU with a CPU-bound process misses deadlines by whole scheduler
slices and loses the gap (docs/control.md, "Real-time scheduling"). Where the machine
allows it (root, ``CAP_SYS_NICE`` or an ``rtprio`` limit), the real clock runs the loop's
thread at SCHED_FIFO, pinned to a CPU of its own when there are two or more, and moves the
process's other threads off that CPU with a better share of the rest than an ordinary
process's (:func:`keep_threads_off`): a helper thread holding the GIL the loop waits for
must not wait behind a CPU-bound process for its turn.

:func:`plan_realtime` decides, before the session starts, what will be applied
(:class:`RealTimePlan`: policy, priority, CPUs, wait) and, where it is not permitted, the
one line that says so and what it costs; :func:`configure_realtime` applies it to the
calling thread; :func:`in_force` reads back what the kernel holds, for the summary.
Everything here is Linux's; elsewhere the loop runs as an ordinary thread and says so.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from dataclasses import dataclass
from typing import Iterable

from drivers.errors import RigctlError

__all__ = ["RealTimeError", "RealTimePlan", "RealTimeWarning", "configure_realtime", "fifo_refusal", "give_threads_back",
           "in_force", "keep_threads_off", "plan_realtime", "rt_budget_us", "rt_throttling_problem",
           "switch_interval_for"]

PR_SET_TIMERSLACK = 29
RT_RUNTIME_PATH = "/proc/sys/kernel/sched_rt_runtime_us"
RT_PERIOD_PATH = "/proc/sys/kernel/sched_rt_period_us"
#: Real-time settings of ``loop.realtime``.
REALTIME_SETTINGS = ("auto", "off", "required")
#: The loop's SCHED_FIFO priority by default (ros2_control's controller manager takes the same):
#: mid-range, below the kernel's own watchdog and migration threads (99).
DEFAULT_PRIORITY = 50
#: Niceness of the loop process's other threads while the loop runs at SCHED_FIFO: one holding
#: the GIL the loop waits for gets the CPU sooner beside an ordinary CPU-bound process
#: (measured: docs/benchmarks.md, "A busy host").
HELPER_NICE = -10
_PERMISSION = "needs root, CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf"


class RealTimeWarning(RuntimeWarning):
    """A real-time knob could not be applied."""


class RealTimeError(RigctlError, RuntimeError):
    """A real-time knob could not be applied and it was required."""


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def rt_budget_us(runtime_path: str | None = None, period_path: str | None = None) -> tuple[int, int] | None:
    """The kernel's real-time budget, ``(runtime_us, period_us)``: real-time threads may run
    ``runtime_us`` of every ``period_us``; None where there is none (-1, or the whole period)
    or it cannot be read (not Linux)."""
    runtime = _read_int(runtime_path or RT_RUNTIME_PATH)
    period = _read_int(period_path or RT_PERIOD_PATH) or 1_000_000
    if runtime is None or runtime < 0 or runtime >= period:
        return None
    return runtime, period


def rt_throttling_problem(wait: str, spin_s: float, period_s: float, priority: int | None,
                          runtime_path: str | None = None, period_path: str | None = None) -> str | None:
    """Why SCHED_FIFO with this wait would stall the loop, or None.

    A SCHED_FIFO thread that never sleeps (``spin``, or ``hybrid`` spinning at least a whole
    period) uses up the kernel's real-time budget: with ``kernel.sched_rt_runtime_us`` at
    Linux's default (950000 of every 1000000 us) the kernel stops it for 50 ms every second
    (measured here: 4.9 % of the deadlines of a 2 kHz loop missed, in 50 ms gaps). Where the
    budget is off (-1, or the whole of ``kernel.sched_rt_period_us``), or cannot be read, there
    is no budget to report (docs/control.md says why the spin is still not the default).
    """
    if priority is None or not never_sleeps(wait, spin_s, period_s):
        return None
    budget = rt_budget_us(runtime_path, period_path)
    if budget is None:
        return None
    runtime_us, period_us = budget
    how = "loop.wait = \"spin\"" if wait == "spin" else f"loop.spin_s = {spin_s:g} s (at least the period, {period_s:g} s)"
    return (f"loop.rt_priority = {priority} with {how}: a real-time thread that never sleeps is stopped by "
            f"the kernel for {(period_us - runtime_us) / 1000:g} ms of every {period_us / 1e6:g} s "
            f"(kernel.sched_rt_runtime_us = {runtime_us}); allowed: loop.wait = \"hybrid\" with loop.spin_s below "
            f"the period, or the budget off (sysctl kernel.sched_rt_runtime_us=-1, on a machine whose other cores "
            f"keep the system running)")


def never_sleeps(wait: str, spin_s: float, period_s: float) -> bool:
    """Whether a loop with this wait keeps its CPU all the time (s)."""
    return wait == "spin" or (wait == "hybrid" and spin_s >= period_s)


def _fifo_on_this_thread(priority: int) -> str | None:
    """Set the calling thread to SCHED_FIFO at ``priority`` (its children start ordinary);
    None on success, else why not, in words."""
    if not hasattr(os, "sched_setscheduler"):
        return "os.sched_setscheduler is not available on this OS"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(priority))
    except PermissionError:
        return f"permission denied ({_PERMISSION})"
    except OSError as exc:
        return str(exc)
    return None


def fifo_refusal(priority: int) -> str | None:
    """Why this process may not run a thread at SCHED_FIFO ``priority``, or None if it may.

    Asked of the kernel itself, on a thread of its own that ends at once, so that nothing
    of the caller's changes (root is not enough in a container without real-time rights;
    an ``rtprio`` limit is enough without root).
    """
    out: list[str | None] = []
    t = threading.Thread(target=lambda: out.append(_fifo_on_this_thread(priority)), name="rt-probe", daemon=True)
    t.start()
    t.join()
    return out[0] if out else "the probe thread did not report"


def _allowed_cpus() -> tuple[int, ...]:
    if not hasattr(os, "sched_getaffinity"):
        return ()
    return tuple(sorted(os.sched_getaffinity(0)))


@dataclass(frozen=True)
class RealTimePlan:
    """What the real clock applies to the loop's thread (decided by :func:`plan_realtime`).

    Attributes:
        priority: SCHED_FIFO priority, or None (an ordinary thread).
        loop_cpus: CPUs the loop's thread is pinned to, or None (not pinned).
        other_cpus: CPUs for every other thread of the process and the writer process, or None.
        wait: the real clock's wait (``hybrid``, ``spin`` or ``sleep``); spin_s its spin, s.
        note: the one line saying what is not in force and what that costs, or None.
        required: a refusal at the start is an error, not a warning.
    """

    priority: int | None
    loop_cpus: tuple[int, ...] | None
    other_cpus: tuple[int, ...] | None
    wait: str
    spin_s: float
    note: str | None = None
    required: bool = False


def plan_realtime(setting: str, priority: int, cpus: Iterable[int] | None, wait: str, spin_s: float,
                  period_s: float, refusal: str | None | bool = True,
                  available: Iterable[int] | None = None) -> RealTimePlan:
    """The real-time plan of a loop's settings (``loop.realtime``, ``loop.rt_priority``,
    ``loop.cpu_affinity``, ``loop.wait``, ``loop.spin_s``) on this machine.

    Args:
        setting: ``auto`` (SCHED_FIFO where permitted, else an ordinary thread and a note),
            ``off`` (an ordinary thread) or ``required`` (SCHED_FIFO or no session).
        priority: SCHED_FIFO priority, 1..99.
        cpus: CPUs for the loop; None: the last one this process may use when it may use two
            or more and the loop runs at SCHED_FIFO (else not pinned); empty: not pinned.
        wait: ``auto`` (under SCHED_FIFO ``hybrid``, else ``spin``) or a wait of the real clock.
        spin_s: the hybrid wait's spin, s; period_s: the loop's period, s.
        refusal: :func:`fifo_refusal`'s answer, or True to ask it here.
        available: the CPUs this process may use (default: its affinity).

    Raises:
        RealTimeError: ``required`` and SCHED_FIFO is refused (the line says why).
    """
    if setting not in REALTIME_SETTINGS:
        raise ValueError(f"loop.realtime = {setting!r}; allowed: {', '.join(REALTIME_SETTINGS)}")
    if not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValueError(f"loop.rt_priority = {priority!r}; allowed: an integer 1..99")
    fifo = setting != "off"
    note = None
    if fifo:
        if refusal is True:
            refusal = fifo_refusal(priority)
        if refusal:
            line = f"real-time scheduling is not permitted here (SCHED_FIFO priority {priority}: {refusal})"
            if setting == "required":
                raise RealTimeError(f"loop.realtime = \"required\": {line}")
            fifo = False
            note = (f"{line}: the loop runs as an ordinary thread and shares its CPU with every other process; "
                    f"beside CPU-bound processes it misses deadlines and can lose the gap (docs/control.md, "
                    f"\"Real-time scheduling\"; loop.realtime = \"off\" says this is meant)")
    cpu_list = _allowed_cpus() if available is None else tuple(sorted(set(available)))
    if cpus is not None:
        loop_cpus: tuple[int, ...] | None = tuple(sorted({int(c) for c in cpus})) or None
    elif fifo and len(cpu_list) >= 2:
        loop_cpus = (cpu_list[-1],)
    else:
        loop_cpus = None
    other = tuple(c for c in cpu_list if loop_cpus is None or c not in loop_cpus) if loop_cpus else None
    if wait == "auto":
        # Under SCHED_FIFO the loop sleeps part of each period: a real-time thread that never
        # sleeps starves the kernel's and other tasks' work on its CPU, and the kernel's
        # server for ordinary tasks then stops it for up to 50 ms (docs/control.md).
        wait = "hybrid" if fifo else "spin"
    return RealTimePlan(priority if fifo else None, loop_cpus, other or None, wait, float(spin_s), note,
                        setting == "required")


def configure_realtime(
    priority: int | None = None,
    cpus: Iterable[int] | None = None,
    timer_slack_ns: int | None = None,
) -> list[str]:
    """Apply the real-time knobs to the calling thread; return one message per knob.

    Args:
        priority: SCHED_FIFO priority (1..99), None = leave the scheduler alone. Threads
            and processes the calling thread starts afterwards start ordinary.
        cpus: CPU indices to pin to, None = leave the affinity alone.
        timer_slack_ns: timer slack, ns (>= 1; Linux default 50 000), None = leave.

    Returns:
        Messages, each starting with ``"ok:"`` or ``"failed:"``. Nothing raises
        for an OS refusal; a bad value raises ``ValueError``.
    """
    msgs: list[str] = []
    if priority is not None:
        if not isinstance(priority, int) or not 1 <= priority <= 99:
            raise ValueError(f"rt_priority={priority!r}; allowed: an integer 1..99 or None")
        why = _fifo_on_this_thread(priority)
        msgs.append(f"ok: SCHED_FIFO priority {priority}" if why is None else
                    f"failed: SCHED_FIFO priority {priority}: {why}")
    if cpus is not None:
        cpu_set = {int(c) for c in cpus}
        if not cpu_set or min(cpu_set) < 0:
            raise ValueError(f"cpu_affinity={sorted(cpu_set)!r}; allowed: a non-empty set of CPU indices >= 0")
        if not hasattr(os, "sched_setaffinity"):
            msgs.append("failed: CPU affinity: os.sched_setaffinity is not available on this OS")
        else:
            try:
                os.sched_setaffinity(0, cpu_set)
                msgs.append(f"ok: CPU affinity {sorted(cpu_set)}")
            except OSError as exc:
                msgs.append(f"failed: CPU affinity {sorted(cpu_set)}: {exc} "
                            f"(available: {sorted(os.sched_getaffinity(0))})")
    if timer_slack_ns is not None:
        if not isinstance(timer_slack_ns, int) or timer_slack_ns < 1:
            raise ValueError(f"timer_slack_ns={timer_slack_ns!r}; allowed: an integer >= 1 ns or None")
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            rc = libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(timer_slack_ns), 0, 0, 0)
            if rc != 0:
                err = ctypes.get_errno()
                msgs.append(f"failed: timer slack {timer_slack_ns} ns: prctl: {os.strerror(err)}")
            else:
                msgs.append(f"ok: timer slack {timer_slack_ns} ns")
        except (OSError, AttributeError) as exc:
            msgs.append(f"failed: timer slack {timer_slack_ns} ns: prctl unavailable ({exc})")
    return msgs


def switch_interval_for(period_s: float, current_s: float) -> float:
    """The interpreter's switch interval while a loop of ``period_s`` runs (s): at most a
    quarter of the period. A thread that holds the GIL when the loop wants it keeps it for
    up to the switch interval (5 ms by default, ten periods at 2 kHz) before it must give
    it back; a quarter period leaves the loop inside its slot."""
    return min(current_s, max(25e-6, 0.25 * period_s))


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def keep_threads_off(cpus: Iterable[int] | None, nice: int | None = HELPER_NICE) -> dict[int, tuple]:
    """Every thread of this process but the calling one: to ``cpus`` (None: leave their
    CPUs) and niceness ``nice`` (None: leave it). Threads they start later inherit both.

    Returns what each thread had (tid -> (CPUs, niceness)), for :func:`give_threads_back`.
    A thread that ended meanwhile, or a refusal, is passed over: this only helps.
    """
    me = threading.get_native_id()
    cpu_set = None if cpus is None else set(cpus)
    before: dict[int, tuple] = {}
    for tid in _threads():
        if tid == me:
            continue
        try:
            before[tid] = (os.sched_getaffinity(tid), os.getpriority(os.PRIO_PROCESS, tid))
            if cpu_set:
                os.sched_setaffinity(tid, cpu_set)
            if nice is not None:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            continue
    return before


def give_threads_back(before: dict[int, tuple]) -> None:
    """The CPUs and niceness :func:`keep_threads_off` took, given back to the threads still there."""
    for tid, (cpus, nice) in before.items():
        try:
            os.sched_setaffinity(tid, cpus)
            os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:
            continue


_POLICIES = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
             if hasattr(os, n)}


def in_force() -> dict:
    """The calling thread's scheduling as the kernel holds it: ``policy`` (``SCHED_FIFO``,
    ``SCHED_OTHER``, ...), ``priority`` (0 for an ordinary thread) and ``cpus``."""
    out: dict = {"policy": None, "priority": None, "cpus": list(_allowed_cpus()) or None}
    if hasattr(os, "sched_getscheduler"):
        try:
            policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
            out["policy"] = _POLICIES.get(policy, str(policy))
            out["priority"] = os.sched_getparam(0).sched_priority
        except OSError:
            pass
    return out
