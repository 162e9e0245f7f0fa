"""``rigctl console``: the live console of a running session, in this terminal."""
from __future__ import annotations

import argparse
import contextlib
import os
import sys

from rigctl.cli.commands import HELP
from rigctl.cli.ctl import add_session_arguments, open_channel, session_name
from rigctl.cli.errors import BadInput
from rigctl.operator.client import ChannelError
from rigctl.operator.console import Console
from rigctl.operator.console_process import CONSOLE_NICE, has_terminal

#: How long the console waits for one answer before it shows the session as not answering, s.
CONSOLE_TIMEOUT_S = 2.0

_ENDINGS = {"stopped": "the session has ended", "gone": "the session no longer answers",
            "detached": "detached; the session runs on", "quit": "the session was asked to stop"}


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "console",
        help=HELP["console"],
        description=(
            "Attach a live console to a running session: its state, gap, probes, supply pressure, valve, "
            "pump, timing, interlocks and events, five times a second, and keys that send commands (Esc: "
            "E-STOP, from every screen; s set point, r ramp, a/p/m mode, v valve, u pump, k gains, n mark, "
            "c reset, d disarm, q stop the session and quit, x detach). It is a process of its own that "
            "talks to the session through control.sock, as 'rigctl ctl' does, so it cannot stall the loop; "
            "'rigctl run' in a terminal starts one for its session. Without RUN it finds the one running "
            "session under --root."
        ),
        epilog=(
            "examples:\n"
            "  rigctl console                                   # the one running session under runs/\n"
            "  rigctl console 20261215T080000.000Z_3f9a1c       # one of several\n"
            "  rigctl console --connect 10.0.0.7:7600 --token-file ~/.config/rigctl/token"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_session_arguments(c, positional=True)
    c.add_argument("--owner", action="store_true", help=argparse.SUPPRESS)  # the console of rigctl run
    c.add_argument("--ready-fd", type=int, help=argparse.SUPPRESS)  # told when the first readouts are up
    c.add_argument("--nice", type=int, default=CONSOLE_NICE, metavar="N",
                   help=f"the console's niceness (default {CONSOLE_NICE}: on the rig's host it yields the CPU to "
                        "a loop that is not at SCHED_FIFO; 0 keeps the ordinary priority)")
    c.set_defaults(func=cmd_console)


def cmd_console(args: argparse.Namespace) -> int:
    if not has_terminal():
        raise BadInput("rigctl console needs a terminal on stdin and stdout (from a script: rigctl ctl status)")
    if not 0 <= args.nice <= 19:
        raise BadInput(f"--nice {args.nice}: allowed 0 .. 19")
    with contextlib.suppress(OSError):
        os.nice(args.nice)
    with open_channel(args, timeout_s=CONSOLE_TIMEOUT_S) as channel:
        try:
            status = channel.request(["status"])["status"]
        except (ChannelError, KeyError) as e:
            raise BadInput(f"session {session_name(channel)}: control socket does not answer ({e})") from None
        name = status.get("run") or session_name(channel)
        how = Console(channel.another, owner=args.owner, run_name=name, ready_fd=args.ready_fd).run()
    if how is None:  # textual has shown the error
        print(f"console of {name}: ended by an error", file=sys.stderr)
        return 1
    print(f"console of {name}: {_ENDINGS.get(how, how)}")
    return 0
