"""Rig backends by name, the way python-can picks ``can.Bus(interface=...)``.

A backend is a factory ``factory(config) -> Rig`` (usually the Rig class itself,
whose constructor validates ``config``: a mapping, its own pydantic model, or
``None`` for the defaults). Backends are registered by *import path*
(``"package.module:attribute"``) and imported only when first asked for, so the
registry works before (or without) a backend's optional library.

Sources, in order of precedence:

1. :func:`register_backend` at run time (tests, applications);
2. the built-ins (``sim``, ``nidaqmx``, ``serial``, ``can``, ``replay``);
3. the entry-point group ``rigctl.backends`` of installed distributions, e.g. in a
   third party's ``pyproject.toml``::

       [project.entry-points."rigctl.backends"]
       mydaq = "mydaq_rigctl:MyDaqRig"

   An entry point may not take over a built-in name with a different target (it
   is ignored with a warning); pointing at the same target is fine.

Two failures, two errors: an unknown name raises
:class:`~drivers.errors.UnknownBackendError` (listing the known ones); a known
backend whose module or library fails to import raises
:class:`~drivers.errors.BackendUnavailableError` (naming the missing module and
what to install).
"""
from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from collections.abc import Callable
from typing import Any

from drivers.base import Rig, RigContext
from drivers.errors import BackendUnavailableError, DriverError, UnknownBackendError

#: Entry-point group third-party backends register under.
ENTRY_POINT_GROUP = "rigctl.backends"

#: What to install for a backend's optional library.
HARDWARE_HINT = "install the hardware extra: pip install 'rigctl[hardware]'"

BackendFactory = Callable[[Any], Rig]

_BUILTINS: dict[str, str] = {
    "sim": "drivers.backends.sim:SimRig",
    "nidaqmx": "drivers.backends.nidaqmx:NidaqmxRig",
    "serial": "drivers.backends.serial:SerialRig",
    "can": "drivers.backends.can:CanRig",
    "replay": "drivers.backends.replay:ReplayRig",
}
# Install hints for built-ins whose library is optional.
_HINTS: dict[str, str] = {
    "nidaqmx": HARDWARE_HINT + " (and NI-DAQmx itself from ni.com on the rig machine)",
    "serial": HARDWARE_HINT,
    "can": HARDWARE_HINT,
}

# Registered at run time: name -> import path or factory.
_registered: dict[str, str | BackendFactory] = {}
_registered_hints: dict[str, str] = {}
# Imported factories, by name.
_loaded: dict[str, BackendFactory] = {}


def register_backend(
    name: str,
    factory: str | BackendFactory,
    *,
    install_hint: str | None = None,
    replace: bool = False,
) -> None:
    """Register a backend under ``name``.

    Args:
        name: registry name (what a rig configuration's ``backend`` key names).
        factory: a callable ``factory(config) -> Rig`` or its import path
            ``"package.module:attribute"`` (imported on first use).
        install_hint: what to tell the user when the import fails.
        replace: allow replacing an existing registration or built-in.
    """
    if not name or not isinstance(name, str):
        raise ValueError(f"backend name must be a non-empty string, got {name!r}")
    if isinstance(factory, str):
        _split_path(factory)  # validate early
    elif not callable(factory):
        raise TypeError(f"backend {name!r}: factory must be callable or 'module:attr', got {factory!r}")
    if not replace and (name in _registered or name in _BUILTINS):
        raise DriverError(
            f"backend {name!r} is already registered; pass replace=True to replace it"
        )
    _registered[name] = factory
    if install_hint:
        _registered_hints[name] = install_hint
    _loaded.pop(name, None)


def unregister_backend(name: str) -> None:
    """Remove a run-time registration (built-ins come back if it shadowed one)."""
    _registered.pop(name, None)
    _registered_hints.pop(name, None)
    _loaded.pop(name, None)


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The ``rigctl.backends`` entry points of installed distributions, by name."""
    found: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        builtin = _BUILTINS.get(ep.name)
        if builtin is not None and ep.value.replace(" ", "") != builtin:
            warnings.warn(
                f"ignoring entry point {ep.name!r} = {ep.value!r} of group {ENTRY_POINT_GROUP!r}: "
                f"it would shadow the built-in backend {builtin!r}",
                RuntimeWarning,
                stacklevel=3,
            )
            continue
        found.setdefault(ep.name, ep)
    return found


def available_backends() -> list[str]:
    """Names of every known backend (registered, built-in, entry points), sorted.

    Known does not mean importable: a backend whose library is missing is listed
    and raises :class:`BackendUnavailableError` from :func:`create_rig`.
    """
    return sorted(set(_registered) | set(_BUILTINS) | set(_entry_points()))


def load_backend(name: str) -> BackendFactory:
    """The factory of backend ``name``, imported on first use.

    Raises:
        UnknownBackendError: no backend of that name.
        BackendUnavailableError: its module or library failed to import.
    """
    if name in _loaded:
        return _loaded[name]
    source: str | BackendFactory | importlib.metadata.EntryPoint
    if name in _registered:
        source = _registered[name]
    elif name in _BUILTINS:
        source = _BUILTINS[name]
    else:
        eps = _entry_points()
        if name not in eps:
            raise UnknownBackendError(name, available_backends())
        source = eps[name]
    hint = _registered_hints.get(name) or _HINTS.get(name)
    if isinstance(source, importlib.metadata.EntryPoint):
        factory = _import(name, source.value, hint, dist=_dist_name(source))
    elif isinstance(source, str):
        factory = _import(name, source, hint)
    else:
        factory = source
    _loaded[name] = factory
    return factory


def create_rig(name: str, config: Any = None, *, context: RigContext | None = None, **kwargs: Any) -> Rig:
    """Build the rig of backend ``name``.

    ``config`` is the backend's configuration (mapping, its pydantic model, or
    ``None`` for defaults). With a ``context`` (what a rig configuration says beyond
    the backend's section) a :class:`~drivers.base.Rig` class builds itself with
    :meth:`~drivers.base.Rig.from_config`; a plain factory function gets
    ``factory(config)``. Without one it is ``factory(config, **kwargs)`` (tests,
    scripts: e.g. a simulated rig with a prebuilt film table).

    Raises:
        UnknownBackendError, BackendUnavailableError: see :func:`load_backend`.
        pydantic.ValidationError: the configuration is invalid (names the key).
    """
    factory = load_backend(name)
    if context is not None and kwargs:
        raise TypeError(f"create_rig({name!r}): give a context or keyword arguments, not both")
    if context is not None and isinstance(factory, type) and issubclass(factory, Rig):
        rig = factory.from_config(config, context)
    else:
        rig = factory(config, **kwargs)
    if not isinstance(rig, Rig):
        raise DriverError(
            f"backend {name!r} returned {type(rig).__name__}, which is not a drivers.base.Rig"
        )
    return rig


def _split_path(path: str) -> tuple[str, str]:
    module, sep, attr = path.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"backend import path must look like 'package.module:attribute', got {path!r}")
    return module.strip(), attr.strip()


def _dist_name(ep: importlib.metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return getattr(dist, "name", None)


def _import(name: str, path: str, hint: str | None, dist: str | None = None) -> BackendFactory:
    module_name, attr = _split_path(path)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        missing = getattr(exc, "name", None)
        if hint is None:
            if missing and (module_name == missing or module_name.startswith(missing + ".")):
                where = f"the distribution {dist!r}" if dist else f"the package providing {module_name!r}"
                hint = f"the backend's own module is missing: install {where}"
            else:
                hint = f"install the package that provides {missing!r}" if missing else "check the installation"
        raise BackendUnavailableError(name, missing, hint, cause=str(exc)) from exc
    try:
        factory = getattr(module, attr)
    except AttributeError as exc:
        raise BackendUnavailableError(
            name, None, f"module {module_name!r} has no attribute {attr!r} (check the registration)",
            cause=f"{path!r} does not resolve",
        ) from exc
    if not callable(factory):
        raise BackendUnavailableError(name, None, "register a class or a function", cause=f"{path!r} is not callable")
    return factory
