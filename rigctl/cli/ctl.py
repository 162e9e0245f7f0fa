"""``rigctl ctl``: commands to a running session through its control socket.

A light client: it imports the standard library, the command words and the socket's
client, nothing of the rig (tests/rigctl/operator/test_light_client.py keeps it so).
"""
from __future__ import annotations

import argparse
import json
from typing import Any

from rigctl.cli.commands import HELP
from rigctl.cli.errors import BadInput
from rigctl.operator.client import BAD_REQUEST, Channel, ChannelError, TokenError, parse_address, read_token
from rigctl.operator.sessions import NoSessionError, find_session
from rigctl.operator.words import USAGE, WordError, parse


def register(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser(
        "ctl",
        help=HELP["ctl"],
        description=(
            "Send one command to a running session through control.sock in its run folder. Without --run "
            "it finds the one running session under --root, or says which are running. Every command goes "
            "through the session's state checks and is recorded as an event with the source 'socket'; the "
            "answer comes once the loop has applied the command (its next tick). --connect reaches a "
            "session's TCP listener (session.control_listen) with the token of --token-file."
        ),
        epilog="commands (SI values):\n" + "\n".join(f"  rigctl ctl {u}" for u in USAGE.values())
        + "\n\nA fault's kind and keys are checked by the session (they are its rig's).\n"
        + "exit codes: 0 accepted, 1 refused by the session, 2 bad command or no session",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_session_arguments(c)
    c.add_argument("words", nargs=argparse.REMAINDER, metavar="COMMAND ...", help="the command and its values")
    c.set_defaults(func=cmd_ctl)


def add_session_arguments(p: argparse.ArgumentParser, positional: bool = False) -> None:
    """How a client names its session: --run (or RUN) under --root, or --connect with --token-file."""
    if positional:
        p.add_argument("run", nargs="?", metavar="RUN", help="run folder, or its name under --root (default: the one "
                                                             "running session)")
    else:
        p.add_argument("--run", metavar="RUN", help="run folder, or its name under --root")
    p.add_argument("--root", default="runs", metavar="DIR", help="folder holding the run folders (default runs/)")
    p.add_argument("--connect", metavar="HOST:PORT", help="the session's TCP listener instead (session.control_listen)")
    p.add_argument("--token-file", metavar="FILE", help="with --connect: the file holding the session's token "
                                                         "(mode 0600; session.control_token_file)")


def open_channel(args: argparse.Namespace, timeout_s: float = 5.0) -> Channel:
    """The channel to the session the arguments name; BadInput when there is none."""
    if args.connect:
        if not args.token_file:
            raise BadInput("--connect needs --token-file (the session's token: session.control_token_file)")
        try:
            address = parse_address(args.connect)
        except ValueError as e:
            raise BadInput(f"--connect {e}") from None
        try:
            token = read_token(args.token_file)
        except TokenError as e:
            raise BadInput(f"--token-file: {e}") from None
        return Channel(tcp=address, token=token, timeout_s=timeout_s)
    if args.token_file:
        raise BadInput("--token-file goes with --connect (a Unix socket needs no token)")
    try:
        return Channel(find_session(args.run, args.root), timeout_s=timeout_s)
    except NoSessionError as e:
        raise BadInput(str(e)) from None


def cmd_ctl(args: argparse.Namespace) -> int:
    try:
        command = parse(args.words)  # a bad command is refused here, before looking for a session
    except WordError as e:
        raise BadInput(str(e)) from None
    with open_channel(args) as channel:
        try:
            reply = channel.request(args.words)
        except ChannelError as e:
            raise BadInput(f"session {session_name(channel)}: control socket does not answer ({e}); "
                           "is it still running?") from None
    if "status" in reply:
        print(json.dumps(reply["status"], indent=2))
        return 0
    if "events" in reply:
        for event in reply["events"]:
            print(format_event(event))
        return 0
    error = str(reply.get("error") or "")
    if error.startswith(BAD_REQUEST):  # words the session could check and this side could not
        raise BadInput(error[len(BAD_REQUEST):])
    if not reply.get("ok"):
        print(f"refused: {error}")
        return 1
    if reply.get("queued"):
        print(f"{reply['command']}: {reply['note']}")
    else:
        print(f"{reply.get('command', command.word)}: applied at t = {reply['t_s']:.4f} s")
    return 0


def session_name(channel: Channel) -> str:
    """The session a channel reaches, by its run folder's name (or its TCP address)."""
    return channel.path.parent.name if channel.path is not None else channel.where


def format_event(event: list[Any]) -> str:
    """One event of an ``events`` answer as a line: number, rig time, kind, detail."""
    n, t, kind, detail = event
    text = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in (detail or {}).items())
    return f"{n:5d} {t if t is not None else float('nan'):10.3f} s  {kind:<14s} {text}"
