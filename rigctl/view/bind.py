"""Listening sockets of the live view: local unless told, and a failed bind is an error.

The viewer and the gRPC server of ``--viewer serve`` speak rerun's protocol without
authentication, so anything that can reach their port can read the run. rigctl binds
them to the loopback address unless an address is given, checks that it can listen
before it says so, and tells who else already listens on a port it was asked to use.
"""
from __future__ import annotations

import errno
import ipaddress
import socket
import time
from pathlib import Path

from drivers.errors import RigctlError

LOCAL_HOST = "127.0.0.1"

_PROC_NET = (Path("/proc/net/tcp"), Path("/proc/net/tcp6"))
_TCP_LISTEN = "0A"


class BindError(RigctlError, OSError):
    """An address the live view cannot listen on; the message names it and why."""


def parse_host(host: str) -> str:
    """An IP address to bind (``localhost`` is the loopback address); ValueError otherwise."""
    text = host.strip().strip("[]")
    if text == "localhost":
        return LOCAL_HOST
    return str(ipaddress.ip_address(text))


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address) can be reached from this machine only."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET


def claim_port(host: str, port: int) -> int:
    """Check that ``host:port`` can be listened on now (port 0: pick a free one); return the port.

    The probe socket is closed again before the caller's server binds: a race with
    another program for the same port is possible but not silent (see :func:`wait_listening`).
    """
    s = socket.socket(_family(host), socket.SOCK_STREAM)
    try:
        s.bind((host, port))
        s.listen(1)
        return s.getsockname()[1]
    except OSError as exc:
        why = "the port is in use" if exc.errno == errno.EADDRINUSE else (
            "that address is not one of this machine's" if exc.errno == errno.EADDRNOTAVAIL else
            exc.strerror or str(exc))
        raise BindError(exc.errno, f"cannot listen on {host}:{port}: {why}") from None
    finally:
        s.close()


def wait_listening(host: str, port: int, timeout_s: float = 2.0) -> bool:
    """Whether something accepts connections on ``host:port`` within ``timeout_s``, s
    (an unspecified address is tried through the loopback address)."""
    target = host
    if ipaddress.ip_address(host).is_unspecified:
        target = "::1" if ipaddress.ip_address(host).version == 6 else LOCAL_HOST
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((target, port), timeout=0.2):
                return True
        except OSError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)


def _decode(hex_addr: str) -> str:
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    # /proc/net/tcp6 prints the address as four 32-bit words, each in host (little-endian) order.
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    addr = ipaddress.IPv6Address(words)
    return str(addr.ipv4_mapped or addr)


def listeners(port: int) -> list[str] | None:
    """The addresses on which some socket of this machine listens on TCP ``port``, from
    ``/proc/net/tcp{,6}``; None where that cannot be read (not Linux)."""
    found: list[str] = []
    seen = False
    for table in _PROC_NET:
        try:
            lines = table.read_text().splitlines()[1:]
        except OSError:
            continue
        seen = True
        for line in lines:
            parts = line.split()
            if len(parts) < 4 or parts[3] != _TCP_LISTEN:
                continue
            addr, _, hex_port = parts[1].partition(":")
            if int(hex_port, 16) == port:
                found.append(_decode(addr))
    return found if seen else None
