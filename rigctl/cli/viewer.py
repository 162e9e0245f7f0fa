"""The live-view options shared by ``rigctl run`` and ``rigctl replay``: ``--viewer``, ``--rrd``."""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from rigctl.view.liveview import LiveView
from rigctl.view.sinks import DEFAULT_CONNECT_URL, LiveViewError, parse_sink


class _ViewerAction(argparse.Action):
    """``--viewer spawn``, ``--viewer serve [HOST:]PORT``, ``--viewer connect URL`` (repeatable)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        vals = list(values)
        kind = vals[0]
        if kind not in ("spawn", "connect", "serve"):
            parser.error(f"--viewer {kind}: allowed: spawn, connect [URL], serve [[HOST:]PORT]")
        if len(vals) > 2 or (kind == "spawn" and len(vals) > 1):
            parser.error(f"--viewer {' '.join(vals)}: too many values (spawn takes none, connect a URL, "
                         "serve a [HOST:]PORT)")
        spec = kind if len(vals) == 1 else f"{kind}:{vals[1]}"
        try:
            parse_sink(spec)
        except LiveViewError as exc:
            parser.error(str(exc))
        items = list(getattr(namespace, self.dest, None) or [])
        items.append(spec)
        setattr(namespace, self.dest, items)


def _frames_per_second(text: str) -> float:
    """``--viewer-hz``: a positive, finite number of frames per second of rig time."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed: frames per second > 0") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text}; allowed: a finite number of frames per second > 0")
    return v


def add_viewer_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--viewer spawn|connect [URL]|serve [[HOST:]PORT]`` (repeatable) and ``--rrd FILE``."""
    g = parser.add_argument_group(
        "live view (rerun)",
        "Show the run in the rerun viewer while it runs; several sinks at once are fine. The loop never "
        "waits for the viewer: a slow viewer gets thinned data, the recording gets everything.")
    g.add_argument("--viewer", dest="viewer", action=_ViewerAction, nargs="+", metavar="KIND",
                   default=[],
                   help="spawn: a viewer window on this machine; connect [URL]: a running viewer "
                        f"(default {DEFAULT_CONNECT_URL}); serve [[HOST:]PORT]: serve the data for a viewer "
                        "on a second screen (127.0.0.1:9876 unless told; use 0.0.0.0:PORT for the network; "
                        "connect with `rerun rerun+http://HOST:PORT/proxy`). Repeatable.")
    g.add_argument("--rrd", dest="rrd", metavar="FILE", default=None,
                   help="also write the live view to an .rrd file (open it later with `rerun FILE`)")
    g.add_argument("--viewer-hz", dest="viewer_hz", type=_frames_per_second, default=None, metavar="HZ",
                   help="show at most this many frames per second of rig time (default: every frame)")


def viewer_sinks(args: argparse.Namespace) -> list[str]:
    """The sink specs of parsed ``--viewer`` / ``--rrd`` arguments."""
    sinks = list(getattr(args, "viewer", None) or [])
    rrd = getattr(args, "rrd", None)
    if rrd:
        sinks.append(f"rrd:{rrd}")
    return sinks


def liveview_from_args(args: argparse.Namespace, rate_hz: float, model_config: Any = None) -> LiveView | None:
    """A :class:`LiveView` for the parsed arguments, or None when none was asked for or
    none of the asked sinks can open (the reason is printed to stderr)."""
    sinks = viewer_sinks(args)
    if not sinks:
        return None
    hz = getattr(args, "viewer_hz", None)
    view = LiveView(sinks, rate_hz=rate_hz, thin_to_hz=hz, model_config=model_config)
    for m in view.messages:
        print(f"live view: {m}", file=sys.stderr)
    if not view.enabled:
        print("live view: off (no sink could be opened); the run goes on", file=sys.stderr)
        return None
    for s in view.sinks:
        print(f"live view: {s}", file=sys.stderr)
    return view
