"""Parameter checks shared by the loop's parts: errors name the parameter, the value and what is allowed."""
from __future__ import annotations

import math


def number(name: str, value: float, allowed: str, *, positive: bool = False) -> float:
    """``value`` as a finite float (> 0 with ``positive``), else ValueError naming all three."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number; allowed: {allowed}") from None
    if not math.isfinite(v) or (positive and not v > 0.0):
        raise ValueError(f"{name}={value!r}; allowed: {allowed}")
    return v
