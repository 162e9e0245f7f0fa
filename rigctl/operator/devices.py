"""``rigctl devices``: what this machine offers the hardware backends.

NI-DAQmx devices (through the ``nidaqmx`` library and the NI driver), serial ports
(pyserial's list) and CAN interfaces python-can detects. Each library is optional (the
``hardware`` extra); a missing library or driver is reported, never raised.
"""
from __future__ import annotations

import logging
from typing import Any

#: CAN adapters worth looking for (python-can interface names); the virtual and UDP
#: multicast "interfaces" are always there and are not devices.
CAN_INTERFACES = ("socketcan", "pcan", "kvaser", "vector", "ixxat", "gs_usb", "nican", "neovi")


def ni_devices() -> dict[str, Any]:
    """NI-DAQmx devices, or why there are none."""
    try:
        import nidaqmx.system  # optional dependency: the hardware extra
    except ImportError as e:
        return {"devices": [], "note": f"nidaqmx is not installed ({e}); pip install 'rigctl[hardware]'"}
    try:
        system = nidaqmx.system.System.local()
        devices = [{"name": d.name, "product": d.product_type, "serial_number": d.serial_num}
                   for d in system.devices]
    except Exception as e:  # the library raises its own error types when the C driver is absent
        return {"devices": [], "note": f"NI-DAQmx driver not usable here: {type(e).__name__}: {e}"}
    return {"devices": devices, "note": "" if devices else "the NI-DAQmx driver sees no device"}


def serial_ports() -> dict[str, Any]:
    """Serial ports pyserial lists (USB-serial adapters, on-board ports)."""
    try:
        from serial.tools import list_ports  # optional dependency: the hardware extra
    except ImportError as e:
        return {"ports": [], "note": f"pyserial is not installed ({e}); pip install 'rigctl[hardware]'"}
    ports = [{"device": p.device, "description": p.description, "hwid": p.hwid} for p in list_ports.comports()]
    return {"ports": ports, "note": "" if ports else "no serial port found (rigctl emulate serial makes one)"}


def can_interfaces() -> dict[str, Any]:
    """CAN interfaces python-can detects on this machine."""
    try:
        import can  # optional dependency: the hardware extra
    except ImportError as e:
        return {"interfaces": [], "note": f"python-can is not installed ({e}); pip install 'rigctl[hardware]'"}
    # python-can logs a line for every vendor library it cannot load while detecting:
    # quiet while asking, these are not this rig's problems.
    log = logging.getLogger("can")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        configs = can.detect_available_configs(interfaces=list(CAN_INTERFACES))
    finally:
        log.setLevel(level)
    found = [{k: str(v) for k, v in cfg.items()} for cfg in configs]
    return {"interfaces": found, "note": "" if found else
            "no CAN interface detected (socketcan needs a can0/vcan0 link; rigctl emulate can makes an slcan adapter)"}


def devices() -> dict[str, Any]:
    """Everything :func:`ni_devices`, :func:`serial_ports` and :func:`can_interfaces` find."""
    return {"nidaqmx": ni_devices(), "serial": serial_ports(), "can": can_interfaces()}


def format_devices(found: dict[str, Any]) -> str:
    """The devices as a short report."""
    lines = ["NI-DAQmx:"]
    ni = found["nidaqmx"]
    lines += [f"  {d['name']}  {d['product']}  serial {d['serial_number']}" for d in ni["devices"]]
    lines += [f"  {ni['note']}"] if ni["note"] else []
    lines.append("serial ports:")
    lines += [f"  {p['device']}  {p['description']}" for p in found["serial"]["ports"]]
    lines += [f"  {found['serial']['note']}"] if found["serial"]["note"] else []
    lines.append("CAN interfaces:")
    lines += ["  " + "  ".join(f"{k}={v}" for k, v in c.items()) for c in found["can"]["interfaces"]]
    lines += [f"  {found['can']['note']}"] if found["can"]["note"] else []
    return "\n".join(lines)
