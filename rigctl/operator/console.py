"""The live console of a session: a process of its own, over the session's control socket.

``rigctl console [RUN]`` attaches to a running session; ``rigctl run`` in a terminal starts
one for its session (:mod:`rigctl.operator.console_process`), so the loop's process renders
nothing. The console asks the socket for ``status`` and the new ``events`` five times a
second, and shows the session state, gap and set point, the four probes and their health,
supply pressure, valve voltage, pump, power loss, lateness and missed ticks, the
interlock status and the last events. Its keys send commands with the source ``console``
through the same state checks as every other source:

=======  ==============================================================
key      command
=======  ==============================================================
Esc      **E-STOP**: trip, from every screen; it closes any dialog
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
x        detach: quit, the session runs on (``rigctl console`` only)
=======  ==============================================================

A trip, from any source, closes an open dialog: no key meant for it lands in the next
screen. The E-stop goes on a connection of its own, ahead of any other command; one that
cannot be delivered says so in red. The console imports textual and the socket's client,
nothing of the rig: it starts in a fraction of a second, and a console that fails cannot
stall the loop.
"""
from __future__ import annotations

import math
import os
import queue
import threading
import time
from typing import Any, Callable

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Footer, Input, Label, RichLog, Static

from rigctl.operator.client import Channel, ChannelError

#: Readouts a second.
REFRESH_HZ = 5.0
#: A session that has not answered for this long is gone: the console ends, s.
GONE_S = 3.0


def _num(v: Any, scale: float = 1.0, fmt: str = ".2f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale if scale != 1.0 else v:{fmt}}"


def _detail(detail: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in detail.items())


class Prompt(ModalScreen[str]):
    """One line of input; Enter answers (an empty answer cancels). Esc trips and closes it."""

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


class Console(App[str]):
    """The operator's console of one session, over its control channel.

    Args:
        connect: makes a new :class:`~rigctl.operator.client.Channel` to the session (one
            for the readouts, one for the commands, one for each E-stop).
        owner: the console of ``rigctl run`` (quitting it ends the session); else an
            attached one, which may detach.
        run_name: shown in the title until the session's status names it.

    The app's result is how it ended: ``"stopped"``, ``"gone"``, ``"detached"`` or ``"quit"``.
    """

    CSS = """
    #state { height: 3; content-align: center middle; text-style: bold; }
    .running { background: $success; } .armed { background: $warning; }
    .tripped { background: $error; } .idle, .stopped, .gone { background: $panel; }
    #readouts { height: auto; }
    .panel { width: 1fr; border: round $primary; padding: 0 1; height: auto; }
    #events { height: 1fr; border: round $primary; }
    #prompt { width: 60; height: auto; border: thick $accent; background: $surface; padding: 1; }
    Prompt { align: center middle; }
    .hint { color: $text-muted; }
    .alarm { background: $error; text-style: bold; }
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

    def __init__(self, connect: Callable[[], Channel], owner: bool = False, run_name: str = "",
                 ready_fd: int | None = None) -> None:
        super().__init__()
        self.connect = connect
        self._ready_fd = ready_fd  # told once the first readouts are shown (rigctl run waits for it)
        self.owner = owner
        self.run_name = run_name
        self.status: dict[str, Any] = {}
        self.replies: list[dict] = []  # every command's reply, newest last (tests read them)
        self._last_event = -1          # the newest event number shown (-1: none asked yet)
        self._answered = time.monotonic()
        self._stopping = threading.Event()
        self._commands: queue.Queue = queue.Queue()
        self._ended = ""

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
        if not self.owner:  # an attached console may leave the session running
            self.bind("x", "detach", description="detach")
        for target, name in ((self._poll, "console-readouts"), (self._send_commands, "console-commands")):
            threading.Thread(target=target, name=name, daemon=True).start()

    def on_unmount(self) -> None:
        self._stopping.set()
        self._commands.put(None)

    # ------------------------------------------------------------------ threads
    def _call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn`` on textual's thread (from one of the console's threads)."""
        if not self._stopping.is_set():
            try:
                self.call_from_thread(fn, *args)
            except Exception:  # noqa: BLE001 (the app has ended meanwhile: its loop is closed)
                self._stopping.set()

    def _poll(self) -> None:
        channel = self.connect()
        period = 1.0 / REFRESH_HZ
        try:
            while not self._stopping.wait(period):
                try:
                    status = channel.request(["status"])["status"]
                    after = [] if self._last_event < 0 else [str(self._last_event)]
                    events = channel.request(["events", *after])
                except (ChannelError, KeyError, TypeError) as e:
                    self._call(self._lost, str(e))
                    continue
                self._call(self._show, status, events)
        finally:
            channel.close()

    def _send_commands(self) -> None:
        channel = self.connect()
        try:
            while True:
                item = self._commands.get()
                if item is None:
                    return
                words, then = item
                self._call(self._reply, _request(channel, words), then)
        finally:
            channel.close()

    # ------------------------------------------------------------------ readouts
    def _tell_ready(self) -> None:
        if self._ready_fd is not None:
            fd, self._ready_fd = self._ready_fd, None
            try:
                os.write(fd, b"ready\n")
                os.close(fd)
            except OSError:
                pass

    def _lost(self, why: str) -> None:
        self._tell_ready()
        gone_s = time.monotonic() - self._answered
        head = self.query_one("#state", Static)
        head.set_classes("gone")
        head.update(f"NO ANSWER from the session for {gone_s:.1f} s ({why})")
        if gone_s > GONE_S:
            self._end("gone")

    def _show(self, s: dict[str, Any], events: dict[str, Any]) -> None:
        """Redraw from a status and the new events (textual's thread)."""
        self._tell_ready()
        self._answered = time.monotonic()
        was = self.status.get("state")
        self.status = s
        state = s.get("state") or "-"
        if state == "tripped" and was != "tripped":
            self.close_dialogs()  # no key meant for a dialog lands after a trip
        if s.get("run") and s["run"] != self.run_name:
            self.run_name = s["run"]
            self.title = f"rigctl {self.run_name}"
        reason = s.get("safety_reason")
        head = self.query_one("#state", Static)
        head.set_classes(state)
        head.update(f"{state.upper()}   mode {s.get('mode')}   t {_num(s.get('t_s'))} s"
                    + (f"   interlock: {reason}" if reason else "   interlocks ok"))
        self.query_one("#gap", Static).update(
            f"gap        {_num(s.get('gap_m'), 1e6)} um\nset point  {_num(s.get('set_point_m'), 1e6)} um\n"
            f"error      {_num(s.get('error_m'), 1e6)} um")
        ok = s.get("sensor_ok") or 0
        probes = s.get("probes_m") or [None] * 4
        self.query_one("#probes", Static).update("\n".join(
            f"probe {i + 1}  {_num(p, 1e6)} um  {'ok' if ok >> i & 1 else 'BAD'}" for i, p in enumerate(probes)))
        pump = s.get("pump_on")
        self.query_one("#rig", Static).update(
            f"supply     {_num(s.get('supply_pressure_Pa'), 1e-3)} kPa\nvalve      {_num(s.get('valve_voltage_V'))} V\n"
            f"pump       {'-' if pump is None else 'on' if pump else 'off'}\n"
            f"power loss {_num(s.get('power_loss_W'), fmt='.1f')} W")
        self.query_one("#timing", Static).update(
            f"lateness {_num(s.get('lateness_s'), 1e6, '.0f')} us\nmissed   {_num(s.get('missed_ticks'), fmt='d')}\n"
            f"tick     {_num(s.get('tick'), fmt='d')}")
        log = self.query_one("#events", RichLog)
        ended = state == "stopped"
        for n, t, kind, detail in events.get("events", []):
            self._last_event = max(self._last_event, n)
            # The loop's own stop event (its summary, no source): the session has ended.
            ended = ended or (kind == "stop" and "source" not in (detail or {}))
            log.write(f"{_num(t, fmt='9.3f')} s  {kind:<14s} {_detail(detail or {})}")
        if self._last_event < 0:
            self._last_event = int(events.get("last") or 0)
        if ended:
            self._end("stopped")

    def _end(self, how: str) -> None:
        if not self._ended:
            self._ended = how
            self.exit(how)

    # ------------------------------------------------------------------ commands
    def _reply(self, reply: dict, then: Callable[[dict], None] | None = None) -> None:
        self.replies.append(reply)
        text = reply.get("error") or f"{reply.get('command')}: " + ("queued" if reply.get("queued") else "applied")
        line = self.query_one("#reply", Static)
        line.set_classes("alarm" if reply.get("alarm") else "")
        line.update(("REFUSED  " if not reply.get("ok") else "") + text)
        if then is not None:
            then(reply)

    def send(self, words: list[str], then: Callable[[dict], None] | None = None) -> None:
        """Send one command (words as ``rigctl ctl`` takes them) with the source ``console``;
        its reply is shown (and given to ``then``) when it comes."""
        self._commands.put((words, then))

    def action_send(self, words: str) -> None:
        self.send(words.split())

    def close_dialogs(self) -> None:
        """Close every open dialog (their answers are dropped)."""
        while len(self.screen_stack) > 1:
            self.pop_screen()

    def action_estop(self) -> None:
        self.close_dialogs()
        self.query_one("#reply", Static).update("E-STOP sent ...")

        def trip() -> None:
            channel = self.connect()
            try:
                reply = _request(channel, ["trip", "E-STOP", "(console)"])
            finally:
                channel.close()
            if not reply.get("ok") and not reply.get("error", "").startswith("trip refused"):
                reply = dict(reply, alarm=True, error=f"E-STOP NOT DELIVERED: {reply.get('error')}")
            self._call(self._reply, reply)

        threading.Thread(target=trip, name="console-estop", daemon=True).start()

    def action_pump(self) -> None:
        self.send(["pump", "off" if self.status.get("pump_on") else "on"])

    def action_ask(self, word: str) -> None:
        def answered(text: str | None) -> None:
            if text:
                self.send(_console_words(word, text))

        self.push_screen(Prompt(self.QUESTIONS[word]), answered)

    def action_quit_session(self) -> None:
        def then(reply: dict) -> None:
            if reply.get("ok") or self.status.get("state") == "stopped":
                self._end("quit")

        self.send(["stop"], then)

    def action_detach(self) -> None:
        if not self.owner:
            self._end("detached")


def _request(channel: Channel, words: list[str]) -> dict:
    try:
        return channel.request(words, source="console")
    except ChannelError as e:
        return {"ok": False, "command": words[0], "error": f"{words[0]}: the session does not answer ({e})"}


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
