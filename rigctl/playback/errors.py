"""The replays' own error."""
from __future__ import annotations


class ReplayError(ValueError):
    """A replay argument is not valid; the message names it and what is allowed."""
