"""``rigctl devices``: what this machine offers the hardware backends.

Each backend that can discover devices says so itself (:class:`drivers.base.DeviceDiscovery`:
NI-DAQmx devices through the NI driver, the serial ports pyserial lists, the CAN interfaces
python-can detects, and any plug-in's); this module asks every registered backend and
puts the answers together. A backend whose library is missing (the ``hardware`` extra)
is reported with the registry's reason, never raised.
"""
from __future__ import annotations

from typing import Any

from drivers.base import DeviceDiscovery
from drivers.errors import BackendUnavailableError
from drivers.registry import available_backends, load_backend

#: The hardware backends whose library may be missing: reported even when they cannot load.
_HEADINGS = {"nidaqmx": "NI-DAQmx", "serial": "serial ports", "can": "CAN interfaces"}


def _discoverers() -> dict[str, Any]:
    """Every registered backend that discovers devices, by name (or the reason it cannot load)."""
    out: dict[str, Any] = {}
    for name in available_backends():
        try:
            factory = load_backend(name)
        except BackendUnavailableError as e:
            if name in _HEADINGS:
                out[name] = e
            continue
        if isinstance(factory, type) and isinstance(factory, DeviceDiscovery):
            out[name] = factory
    return out


def devices() -> dict[str, Any]:
    """What each backend that discovers devices finds, by backend name."""
    found: dict[str, Any] = {}
    for name, factory in _discoverers().items():
        if isinstance(factory, BackendUnavailableError):
            found[name] = {"devices": [], "note": str(factory)}
        else:
            found[name] = factory.discover_devices()
    return found


def format_devices(found: dict[str, Any]) -> str:
    """The devices as a short report: a heading per backend, a line per device, or the note."""
    discoverers = _discoverers()
    lines = []
    for name, part in found.items():
        factory = discoverers.get(name)
        known = not isinstance(factory, (BackendUnavailableError, type(None)))
        lines.append(f"{factory.device_heading if known else _HEADINGS.get(name, name)}:")
        lines += [f"  {line}" for line in (factory.device_lines(part) if known else [])]
        lines += [f"  {part['note']}"] if part.get("note") else []
    return "\n".join(lines)
