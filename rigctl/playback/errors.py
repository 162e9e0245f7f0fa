"""The replays' own error."""
from __future__ import annotations

from drivers.errors import BadInputError


class ReplayError(BadInputError):
    """A replay argument is not valid; the message names it and what is allowed."""
