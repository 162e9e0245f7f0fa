"""``rigctl emulate``: the simulated rig served as a serial or CAN device for a host session.

The device runs the configuration's simulated rig (the film model, the load, the probes'
noise) on the wall clock; a host session on another process talks to it through the real
``serial`` or ``can`` backend, so the whole chain (protocol, channel map, estimator,
interlocks, control) runs as it would against the rig. The line keeps its time: the serial
device at the configuration's ``serial.baudrate``, the CAN bus at ``can.bitrate``
(:mod:`drivers.emulators.pacing`), so a rehearsal meets a real line's timing; the emulated
device's own latency (a pseudo-terminal and Python: about 0.1 ms a reply here) stands in for
an adapter's (``reply_latency_s`` adds more). A host loop rate the line cannot carry is
refused before anything is served, as the host would refuse it.

The line the emulator prints connects a session to it as printed: the same configuration
file and overrides (but the simulated rig's own ``sim.*``), the device's terminal and, when
the configuration does not say them, what the observer law is designed from and the
simulated rig knows of itself: the rotor mass, the servovalve's gain and time constant (a
real rig's come from ``rigctl check --valve-step``) and the load the film carries on
average (the weight and the mean of the simulated load; on a real rig, what the operator
knows of the load applied).
"""
from __future__ import annotations

import copy
import shlex
from typing import Any, Sequence

from drivers.channels import ChannelMap
from drivers.emulators.serial_device import SerialEmulator
from drivers.emulators.signals import SimSignals
from drivers.errors import BackendUnavailableError
from drivers.registry import HARDWARE_HINT
from rigctl.config.rig import RigConfig
from rigctl.session.run import build_rig, check_line

#: The device-side watchdog: without a request for this long the device drives its safe outputs, s.
WATCHDOG_S = 0.5
#: What the observer law is designed from that a hardware rig's configuration says, and the
#: simulated rig knows: [control.observer] key -> the rig's PlantFacts field.
_FACTS = {"rotor_mass_kg": "rotor_mass_kg", "valve_gain_Pa_per_V": "valve_gain_Pa_per_V",
          "valve_time_constant_s": "valve_time_constant_s", "design_load_N": "mean_load_N"}


class Emulator:
    """A running emulated device: ``port`` to connect to, ``host_sets`` and ``connect`` for ``rigctl run``."""

    def __init__(self, kind: str, server: Any, signals: SimSignals, host_sets: list[str], rate_bps: float,
                 connect: str) -> None:
        self.kind = kind
        self.server = server
        self.signals = signals
        self.port: str = server.port
        self.host_sets = host_sets
        #: The emulated line's rate, bit/s.
        self.rate_bps = rate_bps
        #: The command line that connects a session to this device, as it is to be typed.
        self.connect = connect

    def stop(self) -> None:
        self.server.stop()
        self.signals.close()


def _can_device() -> tuple[Any, Any, dict[str, Any]]:
    # python-can (the hardware extra) is needed by the CAN device only
    try:
        from drivers.backends.can import CanConfig  # optional dependency: python-can
        from drivers.emulators.can_device import CanDevice, SerialCanPty, SlcanPty  # optional dependency: python-can
    except ModuleNotFoundError as e:
        raise BackendUnavailableError("can", e.name, HARDWARE_HINT) from None
    return CanConfig, CanDevice, {"serial": SerialCanPty, "slcan": SlcanPty}


#: The CAN adapters the emulator can be, by python-can interface name: a CAN-over-serial box
#: (python-can reads its frames a field at a time) or an slcan one (a byte at a time: about
#: half a millisecond more of the host's time a tick here, docs/benchmarks.md "Links").
CAN_ADAPTERS = ("serial", "slcan")


def host_config(cfg: RigConfig, kind: str) -> RigConfig:
    """The configuration as the host session will see it: ``cfg`` on the ``kind`` backend."""
    host = copy.deepcopy(cfg)
    host.rig.backend = kind
    return host


def _connect_line(config_path: str | None, overrides: Sequence[str], sets: list[str]) -> str:
    words = ["rigctl", "run"] + (["--config", config_path] if config_path else [])
    for item in [o for o in overrides if not o.strip().startswith("sim.")] + sets:
        words += ["--set", item]
    return " ".join(shlex.quote(w) for w in words)


#: The emulated device's threads ask for this SCHED_FIFO priority (where the system allows):
#: a device's firmware owns its processor, and the line's time should not stretch with the host's load.
DEVICE_PRIORITY = 20


def start_emulator(cfg: RigConfig, kind: str, seed: int | None = None, *, config_path: str | None = None,
                   overrides: Sequence[str] = (), priority: int | None = DEVICE_PRIORITY,
                   adapter: str = "serial", reply_latency_s: float = 0.0) -> Emulator:
    """Build the configuration's simulated rig and serve it as a ``serial`` or ``can`` device at
    the line rate of the configuration's ``[serial]`` or ``[can]`` section.

    ``config_path`` and ``overrides`` are what the configuration was loaded from; the printed
    connect line repeats them. ``priority``: the device threads' SCHED_FIFO priority where the
    system allows it (None: the system's default). ``adapter``: the CAN adapter emulated
    (:data:`CAN_ADAPTERS`). ``reply_latency_s``: no reply sooner than this after its request,
    s (the emulator's own, about 0.1 ms here, comes anyway). Raises ConfigError when the
    host's loop rate does not fit the line.
    """
    if kind not in ("serial", "can"):
        raise ValueError(f"emulate {kind!r}; allowed: serial, can")
    if adapter not in CAN_ADAPTERS:
        raise ValueError(f"adapter {adapter!r}; allowed: {', '.join(CAN_ADAPTERS)}")
    if kind == "can":  # before the rig is built: a missing library is said at once
        CanConfig, CanDevice, adapters = _can_device()
    host = host_config(cfg, kind)
    channel_map = ChannelMap(cfg.channels)
    host_rig = build_rig(host, channel_map)  # the host's section, validated, and its line
    check_line(host, host_rig)
    line = host_rig.config
    sim_cfg = copy.deepcopy(cfg)
    sim_cfg.rig.backend = "sim"
    rig = build_rig(sim_cfg, channel_map, seed)
    signals = SimSignals(rig, priority=priority)
    sets = [] if cfg.rig.backend == kind else [f"rig.backend={kind}"]
    if kind == "serial":
        server: Any = SerialEmulator.start("rigctl-emulator sim 1.0", signals=signals, watchdog_s=WATCHDOG_S,
                                           baudrate=line.baudrate, scaling=line, reply_latency_s=reply_latency_s,
                                           priority=priority)
        sets.append(f"serial.port={server.port}")
        rate = float(line.baudrate)
    else:
        can_cfg = CanConfig.model_validate({**line.model_dump(), "interface": adapter, "channel": "emulated"})
        server = adapters[adapter](CanDevice(signals, can_cfg, watchdog_s=WATCHDOG_S, bitrate=line.bitrate,
                                             reply_latency_s=reply_latency_s), priority=priority)
        sets += [f"can.interface={adapter}", f"can.channel={server.port}"]
        rate = float(line.bitrate)
    if cfg.control.law == "observer":
        facts = rig.plant_facts()
        observer = cfg.control.observer
        sets += [f"control.observer.{k}={getattr(facts, f):.6g}" for k, f in _FACTS.items()
                 if getattr(observer, k) is None]
    return Emulator(kind, server, signals, sets, rate, _connect_line(config_path, overrides, sets))
