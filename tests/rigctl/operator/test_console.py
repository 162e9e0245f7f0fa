"""The live console through textual's pilot, over a real control socket: readouts, commands
with the source console, the E-stop from every dialog, no key in a dialog after a trip."""
import asyncio
import time

import pytest

from rigctl.control.frame import INDEX
from rigctl.operator.client import request
from rigctl.operator.console import Prompt
from rigctl.operator.console_process import has_terminal
from stand_in_loop import UM
from ticking_session import TickingSession as Session

DIALOGS = ("s", "r", "v", "k", "n")


def test_without_a_terminal_there_is_no_console():
    assert not has_terminal()  # pytest captures stdin and stdout: never a console here


async def until(pilot, condition, timeout_s=10.0):
    """Let the app run until ``condition()`` holds (the console's readouts come 5 times a second)."""
    t0 = time.monotonic()
    while not condition():
        assert time.monotonic() - t0 < timeout_s, "timed out"
        await pilot.pause(0.05)


async def press_and_wait(pilot, app, *keys):
    """Press ``keys``; wait for the reply to the command the last one sends."""
    n = len(app.replies)
    await pilot.press(*keys)
    await until(pilot, lambda: len(app.replies) > n)
    return app.replies[-1]


def test_keys_drive_the_loop_and_escape_trips_it_from_a_dialog(tmp_path):
    with Session(tmp_path) as s:
        loop = s.loop

        async def drive():
            app = s.console()
            async with app.run_test(size=(130, 40)) as pilot:
                await until(pilot, lambda: app.status.get("state") == "running")
                assert "RUNNING" in str(app.query_one("#state").render())
                reply = await press_and_wait(pilot, app, "s", "4", "5", "enter")
                assert reply["ok"] and loop.set_point_m == pytest.approx(45 * UM)
                await pilot.press("n", "x")  # a dialog open, a key typed in it: the E-stop key still trips
                assert isinstance(app.screen, Prompt)
                reply = await press_and_wait(pilot, app, "escape")
                assert reply["ok"] and loop.state == "tripped"
                assert not isinstance(app.screen, Prompt)  # ... and closes the dialog
                reply = await press_and_wait(pilot, app, "d")  # so this key reaches the console, not the dialog
                assert not reply["ok"] and "reset first" in reply["error"]
                await until(pilot, lambda: "TRIPPED" in str(app.query_one("#state").render()))
                reply = await press_and_wait(pilot, app, "c")
                assert reply["ok"] and loop.state == "running"
                await pilot.press("q")
                await until(pilot, lambda: s.done.is_set())
            return app

        app = asyncio.run(drive())
        assert app.return_value == "quit"
    assert loop.state == "stopped"
    ops = s.kinds("set_point", "trip", "reset", "stop", "mark")
    # No mark: the dialog's "x" was dropped with it.
    assert ops[:5] == [("set_point", "console"), ("trip", "console"), ("reset", "console"), ("stop", "console"),
                       ("stop", None)]
    trip = next(d for _, k, d in s.events if k == "trip")
    assert "E-STOP" in trip["reason"]
    assert any(f[INDEX["safety"]] == 2 for f in s.frames)  # the trip reached the tick


def test_escape_trips_from_every_dialog_and_closes_it(tmp_path):
    with Session(tmp_path) as s:
        async def drive():
            app = s.console()
            async with app.run_test(size=(130, 40)) as pilot:
                await until(pilot, lambda: app.status.get("state") == "running")
                for key in DIALOGS:
                    await pilot.press(key, "9")
                    assert isinstance(app.screen, Prompt), key
                    reply = await press_and_wait(pilot, app, "escape")
                    assert reply["ok"] and s.loop.state == "tripped", key
                    assert len(app.screen_stack) == 1, key  # every dialog closed
                    # The next key is the console's: a reset, not a "c" in a field.
                    reply = await press_and_wait(pilot, app, "c")
                    assert reply["ok"] and s.loop.state == "running", key
        asyncio.run(drive())
    trips = s.kinds("trip")
    assert trips == [("trip", "console")] * len(DIALOGS)
    assert not s.kinds("set_point", "ramp", "manual_voltage", "gains", "mark")  # no dialog's answer was sent


def test_a_trip_from_elsewhere_closes_an_open_dialog(tmp_path):
    with Session(tmp_path) as s:
        async def drive():
            app = s.console()
            async with app.run_test(size=(130, 40)) as pilot:
                await until(pilot, lambda: app.status.get("state") == "running")
                await pilot.press("s", "8")
                assert isinstance(app.screen, Prompt)
                assert request(s.server.path, ["trip", "from", "the", "bench"])["ok"]  # another client
                await until(pilot, lambda: not isinstance(app.screen, Prompt))
                await pilot.press("0", "enter")  # typed after the trip: no set point of 80 um goes out
                await pilot.pause(0.5)
                assert s.loop.set_point_m == pytest.approx(40 * UM)
                reply = await press_and_wait(pilot, app, "c")
                assert reply["ok"]
        asyncio.run(drive())
    assert s.kinds("trip", "reset") == [("trip", "socket"), ("reset", "console")]


def test_the_console_ends_with_the_session_and_says_when_an_estop_was_not_delivered(tmp_path):
    with Session(tmp_path) as s:
        async def drive():
            app = s.console(owner=False)
            async with app.run_test(size=(130, 40)) as pilot:
                await until(pilot, lambda: app.status.get("state") == "running")
                s.server.close()  # the session's channel is gone
                reply = await press_and_wait(pilot, app, "escape")
                assert not reply["ok"] and reply["error"].startswith("E-STOP NOT DELIVERED")
                assert "alarm" in app.query_one("#reply").classes
                await until(pilot, lambda: app.return_value is not None)
            return app

        app = asyncio.run(drive())
        assert app.return_value == "gone"


def test_an_attached_console_detaches_and_sees_the_session_end(tmp_path):
    with Session(tmp_path) as s:
        async def drive(owner, action):
            app = s.console(owner=owner)
            async with app.run_test(size=(130, 40)) as pilot:
                await until(pilot, lambda: app.status.get("state") == "running")
                await action(pilot)
                await until(pilot, lambda: app.return_value is not None)
            return app.return_value

        async def detach(pilot):
            await pilot.press("x")

        async def stop_elsewhere(pilot):
            assert request(s.server.path, ["stop"])["ok"]

        assert asyncio.run(drive(False, detach)) == "detached"
        assert s.loop.state == "running"  # the session runs on
        assert asyncio.run(drive(True, stop_elsewhere)) == "stopped"
