"""Link URLs as pymavlink, MAVProxy and MAVSDK users type them, checked for form only.

``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``,
``serial:DEVICE:BAUD``. Nothing here opens anything: whether a port is free or a device
exists is found when the transport (``gcs.link``) opens the link.
"""

from __future__ import annotations

import ipaddress
import re

__all__ = ["LINK_KINDS", "parse_link_url"]

LINK_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")


def parse_link_url(url: str) -> tuple[str, str, int]:
    """A pymavlink-style link URL, ``kind:HOST:PORT`` or ``serial:DEVICE:BAUD``, to (kind,
    host or device, port or baud); the host defaults to 0.0.0.0 for listening kinds and
    127.0.0.1 otherwise.

    MAVSDK's spelling with ``//`` after the kind (``udpin://0.0.0.0:14550``,
    ``serial:///dev/ttyUSB0:57600``) means the same and is accepted. The host is an IPv4
    address or a host name; the port is in 1..65535; the device is an absolute
    path (``/dev/ttyUSB0``) or a Windows ``COMn``; the baud rate is a positive whole number.
    Only the form is checked here (no I/O): whether the port is free or the device exists is
    found when the link opens.

    Raises:
        ValueError: not one of those forms (the message is one line and shows the right form).
    """
    kind, sep, rest = url.partition(":")
    if not sep or kind not in LINK_KINDS:
        raise ValueError(f"{url!r}: expected one of {', '.join(k + ':' for k in LINK_KINDS)}")
    form = f"{kind}:{'DEVICE:BAUD' if kind == 'serial' else 'HOST:PORT'}"
    if rest.startswith("//"):  # MAVSDK's udpin://HOST:PORT, serial:///dev/ttyUSB0:BAUD
        rest = rest[2:]
    where, sep, num = rest.rpartition(":")
    if not sep:
        raise ValueError(f"{url!r}: expected {form}")
    if not _WHOLE_NUMBER.fullmatch(num):
        raise ValueError(f"{url!r}: {num!r} is not a number (expected {form})")
    n = int(num)
    if kind == "serial":
        if not where:
            raise ValueError(f"{url!r}: no device (expected {form}, e.g. serial:/dev/ttyUSB0:57600)")
        if not (where.startswith("/") or _COM_PORT.fullmatch(where)) or where.endswith("/") \
                or any(c.isspace() for c in where):
            raise ValueError(f"{url!r}: device {where!r} is not a device path (expected "
                             f"{form}, e.g. serial:/dev/ttyUSB0:57600 or serial:COM3:57600)")
        if n <= 0:
            raise ValueError(f"{url!r}: baud rate must be > 0")
    else:
        if not 0 < n < 65536:
            raise ValueError(f"{url!r}: port {n} out of range (1..65535)")
        where = where or ("0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1")
        if not _valid_host(where):
            raise ValueError(f"{url!r}: {where!r} is not a host (expected {form}, e.g. "
                             f"{kind}:0.0.0.0:14550)")
    return kind, where, n


_WHOLE_NUMBER = re.compile(r"[+-]?[0-9]+")
_COM_PORT = re.compile(r"COM[0-9]+", re.IGNORECASE)
_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")


def _valid_host(host: str) -> bool:
    """An IPv4 address (four parts 0..255) or a DNS host name (links are IPv4 sockets)."""
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return False
        return True
    return len(host) <= 253 and all(_HOST_LABEL.fullmatch(part) for part in host.split("."))
