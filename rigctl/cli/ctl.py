"""``rigctl ctl``: commands to a running session through its control socket."""
from __future__ import annotations

import argparse
import json

from rigctl.config import ConfigError
from rigctl.operator.control_socket import request
from rigctl.operator.sessions import NoSessionError, find_session
from rigctl.operator.words import USAGE, WordError, parse


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "ctl",
        help="send a command to a running session (status, set-point, ramp, mode, valve, pump, ...)",
        description=(
            "Send one command to a running session through control.sock in its run folder. Without --run "
            "it finds the one running session under --root, or says which are running. Every command goes "
            "through the session's state checks and is recorded as an event with the source 'socket'."
        ),
        epilog="commands (SI values):\n" + "\n".join(f"  rigctl ctl {u}" for u in USAGE.values())
        + "\n\nexit codes: 0 accepted, 1 refused by the session, 2 bad command or no session",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("--run", metavar="RUN", help="run folder, or its name under --root")
    c.add_argument("--root", default="runs", metavar="DIR", help="folder holding the run folders (default runs/)")
    c.add_argument("words", nargs=argparse.REMAINDER, metavar="COMMAND ...", help="the command and its values")
    c.set_defaults(func=cmd_ctl)


def cmd_ctl(args: argparse.Namespace) -> int:
    try:
        parse(args.words)  # a bad command is refused here, before looking for a session
    except WordError as e:
        raise ConfigError(str(e)) from None
    try:
        sock = find_session(args.run, args.root)
    except NoSessionError as e:
        raise ConfigError(str(e)) from None
    try:
        reply = request(sock, args.words)
    except OSError as e:
        raise ConfigError(f"session {sock.parent.name}: control socket does not answer ({e}); "
                          "is it still running?") from None
    if "status" in reply:
        print(json.dumps(reply["status"], indent=2))
        return 0
    if not reply.get("ok"):
        print(f"refused: {reply.get('error')}")
        return 1
    if reply.get("queued"):
        print(f"{reply['command']}: {reply['note']}")
    else:
        print(f"{reply['command']}: applied at t = {reply['t_s']:.4f} s")
    return 0
