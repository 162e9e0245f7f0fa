"""The live console through textual's pilot: readouts, commands with the source console, E-stop."""
import asyncio
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from rigctl.control.clock import RealClock
from rigctl.control.frame import INDEX
from rigctl.operator.console import Console, ConsoleSession, has_terminal
from test_loop import UM, make_loop


def test_without_a_terminal_there_is_no_console():
    assert not has_terminal()  # pytest captures stdin and stdout: never a console here


def test_keys_drive_the_loop_and_escape_trips_it_from_a_dialog():
    loop, rig, frames, ev = make_loop(mode="active", set_point_m=40 * UM)
    # A real clock that sleeps, at 100 Hz: a loop thread that ticks, but leaves textual's
    # pilot (which waits for the app to be idle after each key) time to be idle.
    loop.clock = RealClock(1e-2, wait="sleep")
    session = ConsoleSession()
    done = threading.Event()

    async def drive():
        with session.attach(loop, SimpleNamespace(path=Path("runs/20260101T000000.000Z_abcdef"))):
            def run():
                try:
                    loop.run()  # until stopped
                finally:
                    done.set()

            thread = threading.Thread(target=run, daemon=True)
            thread.start()
            app = Console(loop, done, session.events, session.run_name)
            async with app.run_test(size=(130, 40)) as pilot:
                await pilot.pause(0.5)
                assert "RUNNING" in str(app.query_one("#state").render())
                await pilot.press("s", "4", "5", "enter")
                assert app.replies[-1]["ok"] and loop.set_point_m == pytest.approx(45 * UM)
                await pilot.press("n")  # a dialog open: the E-stop key still trips
                await pilot.press("escape")
                assert app.replies[-1]["ok"] and loop.state == "tripped"
                await pilot.press("enter")  # empty answer: the mark dialog is cancelled
                await pilot.press("d")
                assert not app.replies[-1]["ok"] and "reset first" in app.replies[-1]["error"]
                await pilot.pause(0.4)
                assert "TRIPPED" in str(app.query_one("#state").render())
                await pilot.press("c")
                assert app.replies[-1]["ok"] and loop.state == "running"
                await pilot.press("q")
            thread.join(timeout=10)
        return app

    app = asyncio.run(drive())
    assert done.is_set() and loop.state == "stopped"
    ops = [(k, d.get("source")) for _, k, d in ev if k in ("set_point", "trip", "reset", "stop", "refused")]
    assert ops[:5] == [("set_point", "console"), ("trip", "console"), ("reset", "console"), ("stop", "console"),
                       ("stop", None)]
    trip = next(d for _, k, d in ev if k == "trip")
    assert "E-STOP" in trip["reason"]
    assert any(f[INDEX["safety"]] == 2 for f in frames)  # the trip reached the tick
