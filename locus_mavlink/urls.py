"""Connection strings as pymavlink, MAVProxy and MAVSDK users type them, checked for form only.

The one parser of links for every sub-command (``locus fly --connect/--forward``, ``locus sim
--gcs``, ``locus replay --play``, the co2-bridge): :func:`parse_connection` turns what the user
typed into a :class:`LinkAddress` whose :attr:`~LinkAddress.url` is the canonical spelling
(``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``udpbcast:HOST:PORT``, ``tcp:HOST:PORT``,
``tcpin:HOST:PORT`` or ``serial:DEVICE:BAUD``) that the transport (``gcs.link``) opens.

Accepted (the table in docs/user-guide.md, "Connection strings"):

==============================  =============================================================
pymavlink / MAVProxy            meaning
==============================  =============================================================
``udp:HOST:PORT``               listen on HOST:PORT, as ``mavutil.mavlink_connection`` does
                                (sends where the vehicles last sent from); on an *output*
                                (``--forward``, ``--gcs``, ``--play``) send to HOST:PORT, as
                                MAVProxy's ``--out`` does
``HOST:PORT``                   the same as ``udp:HOST:PORT``
``udpin:HOST:PORT``             listen
``udpout:HOST:PORT``            send to HOST:PORT (and hear the replies)
``udpbcast:HOST:PORT``          send to the broadcast address HOST:PORT until a vehicle
                                answers, then to that vehicle's address
``tcp:HOST:PORT``               connect to a TCP server (ArduPilot SITL: 5760)
``tcpin:HOST:PORT``             accept TCP clients
``/dev/ttyUSB0``                serial device at ``--baud`` (default 57600, as MAVProxy)
``/dev/ttyUSB0,57600``          serial device at 57600 baud (MAVProxy's spelling)
``COM3`` / ``COM3,57600``       a Windows serial port
==============================  =============================================================

==================================  =========================================================
MAVSDK                              meaning
==================================  =========================================================
``udp://[HOST]:PORT``               listen (MAVSDK 1.x; deprecated in 2.x for ``udpin://``)
``udpin://[HOST]:PORT``             listen (MAVSDK 2.x)
``udpout://HOST:PORT``              send to HOST:PORT (MAVSDK 2.x)
``tcp://HOST:PORT``                 connect (MAVSDK 1.x; ``tcpout://`` in 2.x)
``tcpout://HOST:PORT``              connect (MAVSDK 2.x)
``tcpin://[HOST]:PORT``             accept TCP clients (MAVSDK 2.x)
``serial:///dev/ttyUSB0[:BAUD]``    serial device (``serial://COM3:57600`` on Windows)
==================================  =========================================================

A listening form without a host listens on every address (0.0.0.0); a sending or connecting
form without a host goes to 127.0.0.1. Nothing here opens anything (sans-IO): whether a port is
free or a device exists is found when the transport opens the link.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

__all__ = [
    "ACCEPTED_FORMS",
    "DEFAULT_BAUD",
    "LINK_KINDS",
    "LinkAddress",
    "canonical_url",
    "parse_connection",
    "parse_link_url",
]

#: The transports, by their canonical names.
LINK_KINDS = ("udpin", "udpout", "udpbcast", "tcp", "tcpin", "serial")

#: Baud rate of a serial device given without one (MAVProxy's default; SiK radios' rate).
DEFAULT_BAUD = 57600

#: The one line naming every accepted form, for error messages.
ACCEPTED_FORMS = (
    "udp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT, tcp:HOST:PORT, "
    "tcpin:HOST:PORT, HOST:PORT, /dev/ttyUSB0[,BAUD], COM3[,BAUD], serial:DEVICE:BAUD, "
    "udp://[HOST]:PORT, udpin://[HOST]:PORT, udpout://HOST:PORT, tcp://HOST:PORT, "
    "tcpout://HOST:PORT, tcpin://[HOST]:PORT, serial:///dev/ttyUSB0[:BAUD]"
)

_LISTENING = ("udpin", "tcpin")


@dataclass(frozen=True)
class LinkAddress:
    """A parsed connection string.

    Attributes:
        kind: one of :data:`LINK_KINDS`.
        where: host (IPv4 address or name) or serial device.
        number: port, or baud rate for ``serial``.
        text: what the user typed.
    """

    kind: str
    where: str
    number: int
    text: str = ""

    @property
    def url(self) -> str:
        """The canonical spelling, e.g. ``udpin:0.0.0.0:14550``, ``serial:/dev/ttyUSB0:57600``."""
        return f"{self.kind}:{self.where}:{self.number}"

    @property
    def listens(self) -> bool:
        """Waits for the other side (udpin, tcpin) rather than reaching out to it."""
        return self.kind in _LISTENING

    def describe(self) -> str:
        """A few words for messages: ``listen on UDP 0.0.0.0:14550``, ``serial /dev/ttyUSB0 at 57600 baud``."""
        if self.kind == "serial":
            return f"serial {self.where} at {self.number} baud"
        return {
            "udpin": "listen on UDP", "udpout": "send to UDP", "udpbcast": "broadcast on UDP",
            "tcp": "connect to TCP", "tcpin": "accept TCP on",
        }[self.kind] + f" {self.where}:{self.number}"


#: scheme -> canonical kind; ``None`` is "udp", which depends on the direction.
_PYMAVLINK = {"udp": None, "udpin": "udpin", "udpout": "udpout", "udpbcast": "udpbcast",
              "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin", "serial": "serial"}
_MAVSDK = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp",
           "tcpin": "tcpin", "serial": "serial"}


def parse_connection(text: str, *, baud: int | None = None, outbound: bool = False) -> LinkAddress:
    """One connection string (any form of the module table) to a :class:`LinkAddress`.

    Args:
        text: as the user typed it.
        baud: the ``--baud`` option, for a serial device named without a baud rate
            (default :data:`DEFAULT_BAUD`); refused if the string names a different one.
        outbound: the link is an output (``--forward``, ``locus sim --gcs``, ``--play``):
            ``udp:HOST:PORT`` and ``HOST:PORT`` then send to HOST:PORT, as MAVProxy's
            ``--out`` does, instead of listening on it as ``mavutil.mavlink_connection`` does.

    Raises:
        ValueError: not one of those forms; the message is one line that names the string
            and, for a string of no known form, lists the accepted forms.
    """
    try:
        return _parse(text, baud, outbound)
    except ValueError as exc:
        message = str(exc)
        if "accepted:" not in message:
            message += f"; accepted: {ACCEPTED_FORMS}"
        raise ValueError(message) from None


def _parse(text: str, baud: int | None, outbound: bool) -> LinkAddress:
    if not isinstance(text, str):
        raise ValueError(f"{text!r}: not a connection string")
    s = text
    scheme, sep, rest = s.partition(":")
    if not s.strip():
        raise ValueError(f"{text!r}: not a connection string; accepted: {ACCEPTED_FORMS}")
    # A serial device without a scheme: /dev/ttyUSB0, /dev/ttyUSB0,57600, COM3, COM3,57600
    if s.startswith("/") or _COM_PORT.fullmatch(s.partition(",")[0]):
        device, comma, b = s.partition(",")
        if not comma and ":" in device and device.startswith("/"):  # /dev/ttyUSB0:57600
            device, _, b = device.rpartition(":")
            comma = ":"
        return LinkAddress("serial", _device(text, device),
                           _baud(text, b if comma else None, baud), text)
    if sep and scheme in _PYMAVLINK:
        mavsdk = rest.startswith("//")
        if mavsdk:
            if scheme not in _MAVSDK:
                raise ValueError(f"{text!r}: {scheme}:// is not a MAVSDK form; accepted: "
                                 f"{ACCEPTED_FORMS}")
            kind = _MAVSDK[scheme]
            rest = rest[2:]
        else:
            kind = _PYMAVLINK[scheme] or ("udpout" if outbound else "udpin")
        if kind == "serial":
            return _serial(text, rest, baud, "serial:///DEVICE:BAUD" if mavsdk else "serial:DEVICE:BAUD")
        host, port = _host_port(text, rest, f"{scheme}:{'//' if mavsdk else ''}HOST:PORT")
        return LinkAddress(kind, _host(text, host, kind, scheme), port, text)
    # HOST:PORT, as mavutil takes any string with a colon for UDP
    if sep and _WHOLE_NUMBER.fullmatch(rest) and scheme and _valid_host(scheme):
        kind = "udpout" if outbound else "udpin"
        host, port = _host_port(text, s, "HOST:PORT")
        return LinkAddress(kind, host, port, text)
    if sep and "://" in s:
        raise ValueError(f"{text!r}: unknown scheme {scheme}://; accepted: {ACCEPTED_FORMS}")
    if sep and scheme.lower() in _PYMAVLINK:
        raise ValueError(f"{text!r}: write {scheme.lower()}: in lower case; accepted: {ACCEPTED_FORMS}")
    raise ValueError(f"{text!r}: not a connection string; accepted: {ACCEPTED_FORMS}")


def parse_link_url(url: str, *, baud: int | None = None, outbound: bool = False) -> tuple[str, str, int]:
    """:func:`parse_connection` as a (kind, host or device, port or baud) tuple."""
    a = parse_connection(url, baud=baud, outbound=outbound)
    return a.kind, a.where, a.number


def canonical_url(text: str, *, baud: int | None = None, outbound: bool = False) -> str:
    """The canonical spelling of a connection string (:attr:`LinkAddress.url`)."""
    return parse_connection(text, baud=baud, outbound=outbound).url


def _serial(text: str, rest: str, baud: int | None, form: str) -> LinkAddress:
    device, sep, b = rest.rpartition(":")
    if not sep:  # serial:/dev/ttyUSB0, serial:///dev/ttyUSB0: the baud rate is --baud's
        device, b = rest, None
    if not device:
        raise ValueError(f"{text!r}: no device (expected {form}, e.g. serial:/dev/ttyUSB0:57600)")
    return LinkAddress("serial", _device(text, device), _baud(text, b, baud, form), text)


def _device(text: str, device: str, form: str = "DEVICE") -> str:
    if not device:
        raise ValueError(f"{text!r}: no device (expected {form}, e.g. /dev/ttyUSB0,57600)")
    if not (device.startswith("/") or _COM_PORT.fullmatch(device)) or device.endswith("/") \
            or any(c.isspace() for c in device):
        raise ValueError(f"{text!r}: device {device!r} is not a device path (expected "
                         f"/dev/ttyUSB0, /dev/ttyUSB0,57600, COM3 or serial:/dev/ttyUSB0:57600)")
    return device


def _baud(text: str, given: str | None, option: int | None, form: str = "DEVICE,BAUD") -> int:
    if given is None:
        n = DEFAULT_BAUD if option is None else option
    else:
        if not _WHOLE_NUMBER.fullmatch(given):
            raise ValueError(f"{text!r}: {given!r} is not a number (expected {form})")
        n = int(given)
        if option is not None and option != n:
            raise ValueError(f"{text!r}: names {n} baud but --baud is {option}; give one")
    if n <= 0:
        raise ValueError(f"{text!r}: baud rate must be > 0")
    return n


def _host_port(text: str, rest: str, form: str) -> tuple[str, int]:
    where, sep, num = rest.rpartition(":")
    if not sep:
        raise ValueError(f"{text!r}: expected {form}")
    if not _WHOLE_NUMBER.fullmatch(num):
        raise ValueError(f"{text!r}: {num!r} is not a number (expected {form})")
    n = int(num)
    if not 0 < n < 65536:
        raise ValueError(f"{text!r}: port {n} out of range (1..65535)")
    return where, n


def _host(text: str, where: str, kind: str, scheme: str) -> str:
    where = where or ("0.0.0.0" if kind in _LISTENING else "127.0.0.1")
    if not _valid_host(where):
        raise ValueError(f"{text!r}: {where!r} is not a host (expected {scheme}:HOST:PORT, e.g. "
                         f"{scheme}:0.0.0.0:14550)")
    return where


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
