"""The run folder's ``config.toml``: the exact configuration, written with tomli-w.

:func:`dumps_toml` first turns what a configuration may hold (numpy scalars and arrays,
tuples, paths, pydantic models) into TOML's own types, naming the key of anything that
has no TOML form (``None`` among them), then lets tomli-w write it.
"""
from __future__ import annotations

import os
from typing import Any, Mapping

import numpy as np
import tomli_w


def _plain(value: Any) -> Any:
    """numpy scalars/arrays, tuples, paths and pydantic models -> plain TOML types."""
    if hasattr(value, "model_dump"):           # pydantic v2 model
        return value.model_dump(mode="python")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def _toml_ready(value: Any, where: str) -> Any:
    """``value`` as str/int/float/bool/list/dict only; TypeError naming ``where`` otherwise."""
    value = _plain(value)
    if isinstance(value, (bool, int, float, str)):  # NaN and infinities too: TOML has nan, inf
        return value
    if isinstance(value, list):
        return [_toml_ready(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"TOML keys must be str, got {k!r} ({type(k).__name__})")
            out[k] = _toml_ready(v, f"{where}.{k}" if where else k)
        return out
    if value is None:
        raise TypeError(f"config key {where!r}: None has no TOML form (omit the key)")
    raise TypeError(f"config key {where!r}: cannot write {type(value).__name__} "
                    f"{value!r} as TOML (str, int, float, bool, lists, dicts)")


def dumps_toml(data: Mapping[str, Any]) -> str:
    """Nested dict of str/int/float/bool/lists -> TOML text (round-trips via tomllib).

    Sub-dicts become ``[tables]``, lists of dicts ``[[arrays of tables]]``. numpy
    scalars, tuples, paths and pydantic models are converted; ``None`` and other types
    raise :class:`TypeError` naming the key.
    """
    data = _plain(data)
    if not isinstance(data, Mapping):
        raise TypeError(f"configuration must be a dict, got {type(data).__name__}")
    return tomli_w.dumps(_toml_ready(data, ""))
