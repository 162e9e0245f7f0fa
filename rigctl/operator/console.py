"""The live console of ``rigctl run`` in a terminal (textual; a hard dependency of rigctl).

The loop runs in its own thread; the console takes the terminal and reads the loop's
latest frame five times a second (it never touches the tick). It shows the session
state, gap and set point, the four probes and their health, supply pressure, valve
voltage, pump, power loss, lateness and missed ticks, the interlock status and the last
events; its keys send commands with the source ``console`` through the same state
checks as every other source:

=======  ==============================================================
key      command
=======  ==============================================================
Esc      **E-STOP**: trip (from every screen, dialogs included)
s        set point (um)
r        ramp: to (um) at (um/s)
a p m    mode active / passive / manual
v        manual valve voltage (V)
u        pump on/off
k        gains KP KI KD (V/mm, V/(mm s), V s/mm)
n        mark, with a note
c        reset a trip
d        disarm (running -> armed)
q        stop the session and quit
=======  ==============================================================

Without a terminal on both stdin and stdout (CI, a pipe) there is no console:
``rigctl run`` prints its progress line and never waits for input.
"""
from __future__ import annotations

import math
import sys
import threading
from collections import deque
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Footer, Input, Label, RichLog, Static

from rigctl.control.frame import INDEX
from rigctl.fanout import fan_out
from rigctl.operator.words import execute

#: Events kept for the console's log.
EVENTS_KEPT = 200


def has_terminal() -> bool:
    """True when both stdin and stdout are terminals (a console can take them)."""
    return sys.stdin.isatty() and sys.stdout.isatty()


def _num(v: Any, scale: float = 1.0, fmt: str = ".2f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale if scale != 1.0 else v:{fmt}}"


class Prompt(ModalScreen[str]):
    """One line of input; Enter answers (an empty answer cancels). Esc still trips."""

    def __init__(self, question: str) -> None:
        super().__init__()
        self.question = question

    def compose(self) -> ComposeResult:
        with Vertical(id="prompt"):
            yield Label(self.question)
            yield Input(id="answer")
            yield Label("Enter: send   empty Enter: cancel   Esc: E-STOP", classes="hint")

    def on_input_submitted(self, event: Input.Submitted) -> None:
        self.dismiss(event.value.strip())


class Console(App[None]):
    """The operator's console of one session.

    Args:
        loop: the session's control loop (its command methods and ``last_frame``).
        done: set by the session when the loop has ended (the console then quits).
        events: recent events ``(number, t_s, kind, detail)`` appended by the loop thread.
        run_name: shown in the title.
    """

    CSS = """
    #state { height: 3; content-align: center middle; text-style: bold; }
    .running { background: $success; } .armed { background: $warning; }
    .tripped { background: $error; } .idle, .stopped { background: $panel; }
    #readouts { height: auto; }
    .panel { width: 1fr; border: round $primary; padding: 0 1; height: auto; }
    #events { height: 1fr; border: round $primary; }
    #prompt { width: 60; height: auto; border: thick $accent; background: $surface; padding: 1; }
    Prompt { align: center middle; }
    .hint { color: $text-muted; }
    """
    BINDINGS = [
        Binding("escape", "estop", "E-STOP", priority=True),
        Binding("s", "ask('set-point')", "set point"),
        Binding("r", "ask('ramp')", "ramp"),
        Binding("a", "send('mode active')", "active"),
        Binding("p", "send('mode passive')", "passive"),
        Binding("m", "send('mode manual')", "manual"),
        Binding("v", "ask('valve')", "valve V"),
        Binding("u", "pump", "pump"),
        Binding("k", "ask('gains')", "gains"),
        Binding("n", "ask('mark')", "mark"),
        Binding("c", "send('reset')", "reset"),
        Binding("d", "send('disarm')", "disarm"),
        Binding("q", "quit_session", "stop+quit"),
    ]
    QUESTIONS = {
        "set-point": "set point, um",
        "ramp": "ramp: target um and rate um/s, e.g. 99 5",
        "valve": "manual valve voltage, V",
        "gains": "gains KP KI KD (V/mm, V/(mm s), V s/mm)",
        "mark": "note for the mark",
    }

    def __init__(self, loop: Any, done: threading.Event, events: deque, run_name: str = "") -> None:
        super().__init__()
        self.loop = loop
        self.done = done
        self.events = events
        self.run_name = run_name
        self._shown_events = 0
        self.replies: list[dict] = []  # every command's reply, newest last (tests read them)

    def compose(self) -> ComposeResult:
        yield Static("", id="state")
        with Horizontal(id="readouts"):
            yield Static("", id="gap", classes="panel")
            yield Static("", id="probes", classes="panel")
            yield Static("", id="rig", classes="panel")
            yield Static("", id="timing", classes="panel")
        yield Static("", id="reply")
        yield RichLog(id="events", wrap=True, markup=False)
        yield Footer()

    def on_mount(self) -> None:
        self.title = f"rigctl {self.run_name}"
        self.refresh_readouts()
        self.set_interval(0.2, self.refresh_readouts)

    # ------------------------------------------------------------------ readouts
    def refresh_readouts(self) -> None:
        """Redraw from the latest frame and the new events (textual's thread)."""
        loop = self.loop
        f = loop.last_frame

        def v(name: str) -> Any:
            return None if f is None else f[INDEX[name]]

        state = loop.state
        reason = loop.safety.reason
        head = self.query_one("#state", Static)
        head.set_classes(state)
        head.update(f"{state.upper()}   mode {loop.mode}   t {_num(v('t_s'), fmt='.2f')} s"
                    + (f"   interlock: {reason}" if reason else "   interlocks ok"))
        self.query_one("#gap", Static).update(
            f"gap        {_num(v('gap_m'), 1e6)} um\nset point  {_num(v('set_point_m'), 1e6)} um\n"
            f"error      {_num(v('error_m'), 1e6)} um")
        ok = v("sensor_ok") or 0
        self.query_one("#probes", Static).update("\n".join(
            f"probe {i}  {_num(v(f'gap_{i}_m'), 1e6)} um  {'ok' if ok >> (i - 1) & 1 else 'BAD'}"
            for i in range(1, 5)))
        pump = v("pump_on")
        self.query_one("#rig", Static).update(
            f"supply     {_num(v('supply_pressure_Pa'), 1e-3)} kPa\nvalve      {_num(v('valve_voltage_V'))} V\n"
            f"pump       {'-' if pump is None else 'on' if pump else 'off'}\n"
            f"power loss {_num(v('power_loss_W'), fmt='.1f')} W")
        self.query_one("#timing", Static).update(
            f"lateness {_num(v('lateness_s'), 1e6, '.0f')} us\nmissed   {_num(v('missed_ticks'), fmt='d')}\n"
            f"tick     {_num(v('tick'), fmt='d')}")
        log = self.query_one("#events", RichLog)
        for n, t, kind, detail in list(self.events):
            if n > self._shown_events:
                self._shown_events = n
                if kind == "safety" and "tripped" not in (detail.get("from"), detail.get("to")):
                    continue  # warnings come and go every few ticks; the panels show them
                log.write(f"{t:9.3f} s  {kind:<14s} {_detail(detail)}")
        if self.done.is_set():
            self.exit()

    # ------------------------------------------------------------------ commands
    def _reply(self, reply: dict) -> None:
        self.replies.append(reply)
        text = reply.get("error") or f"{reply.get('command')}: " + ("queued" if reply.get("queued") else "applied")
        self.query_one("#reply", Static).update(("REFUSED  " if not reply.get("ok") else "") + text)

    def send(self, words: list[str]) -> dict:
        """Send one command (words as ``rigctl ctl`` takes them) with the source ``console``."""
        reply = execute(self.loop, words, "console", self.run_name, wait_s=1.0)
        self._reply(reply)
        return reply

    def action_send(self, words: str) -> None:
        self.send(words.split())

    def action_estop(self) -> None:
        self.send(["trip", "E-STOP", "(console)"])

    def action_pump(self) -> None:
        f = self.loop.last_frame
        on = bool(f[INDEX["pump_on"]]) if f is not None else False
        self.send(["pump", "off" if on else "on"])

    def action_ask(self, word: str) -> None:
        def answered(text: str | None) -> None:
            if text:
                self.send(_console_words(word, text))

        self.push_screen(Prompt(self.QUESTIONS[word]), answered)

    def action_quit_session(self) -> None:
        self.send(["stop"])
        self.exit()


def _console_words(word: str, text: str) -> list[str]:
    """The console's answers in its display units (um, um/s) as SI command words."""
    parts = text.split()
    if word in ("set-point", "ramp"):
        try:
            return [word, *(repr(float(p) * 1e-6) for p in parts)]
        except ValueError:
            return [word, *parts]  # the command's own check names the bad value
    if word == "mark":
        return [word, text]
    return [word, *parts]


def _detail(detail: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in detail.items())


class ConsoleSession:
    """Both halves of a console for :func:`rigctl.session.run_session`: an attachment that
    taps the loop's events before the first tick, and the foreground that runs the app."""

    def __init__(self) -> None:
        self.events: deque = deque(maxlen=EVENTS_KEPT)  # (number, t_s, kind, detail)
        self._count = 0
        self.run_name = ""
        self.app: Console | None = None

    @contextmanager
    def attach(self, loop: Any, run: Any) -> Iterator[None]:
        self.run_name = run.path.name
        previous: Callable | None = loop.on_event
        loop.on_event = fan_out(previous, self.event)
        try:
            yield
        finally:
            loop.on_event = previous

    def event(self, t_s: float, kind: str, detail: dict) -> None:
        """The loop's on_event (loop thread): keep it for the console's log."""
        self._count += 1
        self.events.append((self._count, t_s, kind, detail))

    def foreground(self, loop: Any, done: threading.Event) -> None:
        self.app = Console(loop, done, self.events, self.run_name)
        self.app.run()
