"""``rigctl emulate``: the simulated rig served as a serial or CAN device for a host session.

The device runs the configuration's simulated rig (the film model, the load, the probes'
noise) on the wall clock; a host session on another process talks to it through the real
``serial`` or ``can`` backend, so the whole chain (protocol, channel map, estimator,
interlocks, control) runs as it would against the rig.
"""
from __future__ import annotations

import copy
from typing import Any

from drivers.channels import ChannelMap
from drivers.emulators.serial_device import SerialEmulator
from drivers.errors import BackendUnavailableError
from drivers.registry import HARDWARE_HINT
from drivers.emulators.signals import SimSignals
from rigctl.rig_config import RigConfig
from rigctl.session import build_rig

#: The device-side watchdog: without a request for this long the device drives its safe outputs, s.
WATCHDOG_S = 0.5


class Emulator:
    """A running emulated device: ``port`` to connect to, ``host_sets`` for ``rigctl run``."""

    def __init__(self, kind: str, server: Any, signals: SimSignals, host_sets: list[str]) -> None:
        self.kind = kind
        self.server = server
        self.signals = signals
        self.port: str = server.port
        self.host_sets = host_sets

    def stop(self) -> None:
        self.server.stop()
        self.signals.close()


def _can_device() -> tuple[Any, Any, Any]:
    # python-can (the hardware extra) is needed by the CAN device only
    try:
        from drivers.backends.can import CanConfig  # optional dependency: python-can
        from drivers.emulators.can_device import CanDevice, SlcanPty  # optional dependency: python-can
    except ModuleNotFoundError as e:
        raise BackendUnavailableError("can", e.name, HARDWARE_HINT) from None
    return CanConfig, CanDevice, SlcanPty


def start_emulator(cfg: RigConfig, kind: str, seed: int | None = None) -> Emulator:
    """Build the configuration's simulated rig and serve it as a ``serial`` or ``can`` device."""
    if kind not in ("serial", "can"):
        raise ValueError(f"emulate {kind!r}; allowed: serial, can")
    if kind == "can":  # before the rig is built: a missing library is said at once
        CanConfig, CanDevice, SlcanPty = _can_device()
    sim_cfg = copy.deepcopy(cfg)
    sim_cfg.rig.backend = "sim"
    rig = build_rig(sim_cfg, ChannelMap(cfg.channels), seed)
    signals = SimSignals(rig)
    if kind == "serial":
        server: Any = SerialEmulator.start("rigctl-emulator sim 1.0", signals=signals, watchdog_s=WATCHDOG_S)
        sets = ["rig.backend=serial", f"serial.port={server.port}"]
    else:
        can_cfg = CanConfig.model_validate({**cfg.can, "interface": "slcan", "channel": "emulated"})
        server = SlcanPty(CanDevice(signals, can_cfg, watchdog_s=WATCHDOG_S))
        sets = ["rig.backend=can", 'can.interface="slcan"', f"can.channel={server.port}"]
    return Emulator(kind, server, signals, sets)
