"""The console apart from the loop: `rigctl run` on a terminal starts `rigctl console` as a
process of its own, which draws the session, takes its keys and ends with it; the session's
process never loads textual."""
import ast
import fcntl
import functools
import os
import pty
import select
import struct
import sys
import termios
import time
from pathlib import Path

from rigctl.control.clock import RealClock
from rigctl.control.frame import INDEX
from rigctl.data.runs import open_run
from rigctl.studies.sweep import QUICK_SETS
from stand_in_loop import make_loop

ROOT = Path(__file__).resolve().parents[3]
FAST = [a for s in QUICK_SETS for a in ("--set", s)]
# The passive bearing at 500 Hz holds whatever this shared machine's timing; the watchdog
# is off: the console's process is what is tested, not the loop's deadlines.
STEADY = ["--mode", "passive", "--set", "loop.rate_hz=500", "--set", "safety.max_consecutive_late=1000000"]


class Terminal:
    """A command on a pseudo-terminal (130 x 40) whose screen output is kept."""

    def __init__(self, cmd: list[str]):
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: the command, with the terminal as its stdin, stdout and stderr
            os.execve(cmd[0], cmd, dict(os.environ, TERM="xterm-256color"))
        fcntl.ioctl(self.fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 130, 0, 0))
        self.out = b""
        self.status: int | None = None

    def read(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and self.status is None:
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if r:
                try:
                    self.out += os.read(self.fd, 65536)
                except OSError:
                    pass
            p, st = os.waitpid(self.pid, os.WNOHANG)
            if p:
                self.status = os.waitstatus_to_exitcode(st)

    def until(self, condition, timeout_s: float = 60.0) -> None:
        t0 = time.monotonic()
        while not condition():
            assert time.monotonic() - t0 < timeout_s and self.status is None, self.text()[-2000:]
            self.read(0.1)

    def text(self) -> str:
        return self.out.decode("utf-8", "replace")

    def kill(self) -> None:
        if self.status is None:
            os.kill(self.pid, 9)
            os.waitpid(self.pid, 0)


def children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def cmdline(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")


def test_rigctl_run_on_a_terminal_runs_its_console_as_a_process_of_its_own(tmp_path, warm_table):
    root = tmp_path / "runs"
    term = Terminal([sys.executable, "-m", "rigctl.cli", "run", "--clock", "real", "--duration", "120",
                     "--out", str(root), *FAST, *STEADY])
    try:
        term.until(lambda: "interlocks ok" in term.text() and "PASSIVE" not in term.text() and "RUNNING" in term.text())
        consoles = [k for k in children(term.pid) if "console" in cmdline(k)]
        assert len(consoles) == 1, [cmdline(k) for k in children(term.pid)]
        console = consoles[0]
        args = cmdline(console)
        assert "--owner" in args and "--ready-fd" in args
        nice = os.getpriority(os.PRIO_PROCESS, console)
        assert nice == int(args[args.index("--nice") + 1])
        console_cpus = os.sched_getaffinity(console)
        os.write(term.fd, b"n")   # a dialog ...
        term.read(0.5)
        os.write(term.fd, b"\x1b")  # ... Esc: the E-stop, through the socket
        term.until(lambda: "TRIPPED" in term.text())
        os.write(term.fd, b"c")
        term.read(1.0)
        os.write(term.fd, b"q")   # stop the session and quit
        term.until(lambda: term.status is not None)
    finally:
        term.kill()
    assert term.status == 0, term.text()[-2000:]
    assert "console of " in term.text() and "run folder:" in term.text()  # the summary, after the console
    run = open_run(next(root.iterdir()))
    # Beside a loop at SCHED_FIFO on a CPU of its own: the ordinary priority, on the other
    # CPUs; else it yields the CPU to the loop.
    realtime = run.summary["realtime"]
    if realtime["policy"] == "SCHED_FIFO":
        assert nice == 0
        if realtime["other_cpus"]:
            assert console_cpus == set(realtime["other_cpus"]) and not console_cpus & set(realtime["cpus"])
    else:
        assert nice == 10
    ops = [(e["kind"], e["detail"].get("source")) for e in run.events
           if e["kind"] in ("trip", "reset", "stop", "mark")]
    # The loop's own stop (its summary) and the run folder's follow the console's.
    assert ops == [("trip", "console"), ("reset", "console"), ("stop", "console"), ("stop", None), ("stop", None)]


@functools.lru_cache(maxsize=None)
def _imports(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(our modules, external top-level packages) that module ``name`` imports."""
    base = ROOT.joinpath(*name.split("."))
    source = next((f for f in (base.with_suffix(".py"), base / "__init__.py") if f.is_file()), None)
    if source is None:
        return (), ()  # a name imported from a module, not a module
    ours, external = [], []
    for node in ast.parse(source.read_text()).body:  # imports sit at the top (tests/test_architecture.py)
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for n in names:
            parts = n.split(".")
            if parts[0] in ("rigctl", "drivers", "model"):
                ours += [".".join(parts[:i]) for i in range(1, len(parts) + 1)]
            else:
                external.append(parts[0])
    return tuple(ours), tuple(external)


def imported_by(module: str) -> set[str]:
    """Every module ``module`` imports, directly or through ours, read from the sources."""
    seen, todo, external = set(), [module], set()
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            ours, ext = _imports(name)
            todo += ours
            external.update(ext)
    return seen | external


def test_the_sessions_command_never_loads_textual():
    for module in ("rigctl.cli.run", "rigctl.session.run", "rigctl.operator.control_socket"):
        assert "textual" not in imported_by(module), module
    assert "textual" in imported_by("rigctl.cli.console")  # the walk sees it where it is


def test_the_time_a_console_takes_to_close_is_not_counted_as_missed_deadlines():
    # The session's end frame comes after the console has shown the end and given the
    # terminal back (a few tenths of a second): those slots are not deadlines of the run.
    loop, rig, frames, events = make_loop()
    loop.clock = RealClock(1e-2, wait="sleep")
    loop.run(n_ticks=20)
    missed = loop.clock.missed_total
    time.sleep(0.3)  # 30 slots
    loop.end(loop.clock.now(), "duration reached")
    assert frames[-1][INDEX["missed_ticks"]] == missed == loop.clock.missed_total
    assert [k for _, k, _ in events][-1] == "safe_state"
