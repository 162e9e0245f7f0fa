"""Loading configuration: TOML files, ``--set KEY=VALUE`` overrides, clear errors.

Each layer owns the schema of its own sections (``model`` owns ``[bearing]``,
``[fluid]``, ``[operating]``, ``[solver]``); this module reads files, applies
overrides by dotted key and turns validation failures into one message per problem
naming the key, the value and what is allowed.
"""
from __future__ import annotations

import copy
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, get_args

from pydantic import BaseModel, ValidationError

from drivers.errors import BadInputError
from model.config import ModelConfig

#: The package holding the default configurations (``sim.toml``, ``paper.toml``).
DEFAULTS_PACKAGE = "rigctl.defaults"
MODEL_SECTIONS = ("bearing", "fluid", "operating", "solver")


class ConfigError(BadInputError):
    """A configuration file or override is not valid; the message says what to change."""


def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (numbers, booleans, arrays, quoted strings), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: Iterable[str], sections: Iterable[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``section.key=value`` override applied."""
    out = copy.deepcopy(data)
    known = tuple(sections)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. operating.film_thickness_m=40e-6")
        key, _, value = item.partition("=")
        parts = key.strip().split(".")
        if len(parts) < 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: the key must be dotted, section.key (sections: {', '.join(known)})")
        if parts[0] not in known:
            raise ConfigError(f"--set {item!r}: unknown section {parts[0]!r}; sections: {', '.join(known)}")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item!r}: {p!r} is a value, not a section")
        node[parts[-1]] = parse_value(value.strip())
    return out


def check_sections(data: dict[str, Any], sections: Iterable[str], source: str) -> None:
    """ConfigError naming ``source`` when a section of ``data`` is a value, not a table: a
    ``--set`` into it would otherwise be blamed for the file's mistake."""
    for name in sections:
        if name in data and not isinstance(data[name], dict):
            raise ConfigError(f"{source}: {name} = {data[name]!r}: [{name}] is a section (a table of keys), "
                              f"not a value")


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string (quotes, backslashes, newlines and other control
    characters escaped), so a ``--set`` built from it reads back exactly ``text``."""
    return json.dumps(text, ensure_ascii=False)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file with errors that name the file."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"configuration file {str(p)!r} does not exist")
    if not p.is_file():
        raise ConfigError(f"configuration file {str(p)!r} is not a file")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start}); "
                          "a TOML file is UTF-8") from None
    except OSError as e:
        raise ConfigError(f"configuration file {str(p)!r} cannot be read: {e.strerror or e}") from None


def read_default(name: str) -> dict[str, Any]:
    """A packaged default configuration: ``sim.toml`` or ``paper-sim.toml`` (sessions) or ``paper.toml`` (the film model)."""
    return tomllib.loads(resources.files(DEFAULTS_PACKAGE).joinpath(name).read_text(encoding="utf-8"))


def default_path(name: str) -> Path:
    """The file of a packaged default configuration (for a case that names its base file)."""
    return Path(str(resources.files(DEFAULTS_PACKAGE).joinpath(name)))


def read_config(path: str | Path | None, default: str) -> dict[str, Any]:
    """The configuration file at ``path``, or the packaged ``default`` when ``path`` is None."""
    return read_default(default) if path is None else read_toml(path)


def format_validation_error(err: ValidationError, prefix: str = "") -> str:
    """One line per problem: ``key = value: what is allowed``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        key = f"{prefix}{loc}" if loc else prefix.rstrip(".")
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            lines.append(f"unknown key {key} (value {e['input']!r})")
        elif e["type"] == "value_error":
            lines.append(f"{key}: {msg}" if key else msg)
        else:
            lines.append(f"{key} = {e['input']!r}: {msg.replace('Input should be', 'must be')}")
    return "\n".join(lines)


def add_allowed_keys(message: str, model: type[BaseModel], prefix: str = "") -> str:
    """Append the allowed keys of a section (or of an item of an array of tables) to
    'unknown key' lines; ``prefix`` is the part of the keys that names ``model`` itself."""
    out = []
    for line in message.splitlines():
        if line.startswith("unknown key "):
            parts = line.split()[2].removeprefix(prefix).split(".")
            sub: Any = model
            for p in parts[:-1]:
                if p.isdigit():  # an item of a list of tables: its table's model
                    sub = next((a for a in get_args(sub) if hasattr(a, "model_fields")), None)
                    continue
                f = getattr(sub, "model_fields", {}).get(p)
                sub = f.annotation if f is not None else None
            if sub is not None and hasattr(sub, "model_fields"):
                line += f"; allowed keys: {', '.join(sub.model_fields)}"
        out.append(line)
    return "\n".join(out)


def non_finite(data: Any, prefix: str = "") -> list[str]:
    """One line per number in ``data`` (nested tables and arrays) that is NaN or infinite.

    Every quantity of a configuration is a finite number (a limit that is off is a key
    left out, not an infinity), so this one rule covers every float key of every
    section, the backends' sections included.
    """
    lines: list[str] = []
    if isinstance(data, dict):
        for k, v in data.items():
            lines += non_finite(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            lines += non_finite(v, f"{prefix}[{i}]")
    elif isinstance(data, float) and not math.isfinite(data):
        lines.append(f"{prefix} = {data!r}: must be a finite number")
    return lines


def validate(model: type[BaseModel], data: dict[str, Any], prefix: str = "") -> BaseModel:
    """Validate ``data`` against ``model`` or raise :class:`ConfigError` with readable lines
    (every non-finite number is refused first, see :func:`non_finite`)."""
    bad = non_finite(data, prefix.rstrip("."))
    if bad:
        raise ConfigError("\n".join(bad))
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(add_allowed_keys(format_validation_error(e, prefix), model, prefix)) from None


def load_model_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> ModelConfig:
    """The film-model configuration from a file (default: the packaged ``paper.toml``) and overrides.

    Sections of a whole rig configuration that are not the model's are ignored here;
    unknown keys inside the model's sections are errors.
    """
    data = read_config(path, "paper.toml")
    data = apply_overrides(data, overrides, MODEL_SECTIONS + tuple(k for k in data if k not in MODEL_SECTIONS))
    model_part = {k: v for k, v in data.items() if k in MODEL_SECTIONS}
    return validate(ModelConfig, model_part)  # type: ignore[return-value]
