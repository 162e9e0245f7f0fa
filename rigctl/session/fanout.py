"""One callable for several sinks: how a loop's frames and events reach the recorder and the live view."""
from __future__ import annotations

from typing import Any, Callable


def fan_out(*sinks: Callable[..., Any] | None) -> Callable[..., None] | None:
    """One callable calling each non-None sink in order (for the loop's publish/on_event)."""
    live = [s for s in sinks if s is not None]
    if not live:
        return None
    if len(live) == 1:
        return live[0]
    if len(live) == 2:
        a, b = live

        def two(*args: Any) -> None:
            a(*args)
            b(*args)
        return two

    def many(*args: Any) -> None:
        for s in live:
            s(*args)
    return many
