"""The MAVLink wire conventions shared by the ground station and the vehicle emulator.

This is the one module that knows how LoCUS maps onto MAVLink: the codec (MAVLink 2,
ArduPilot dialect), the ArduCopter profile (mode numbers, arming rules, the mission's
item-0-is-home quirk), the CO2 reading's carrier message, unit conversions between
MAVLink's integer units and SI, signing keys, and the link-state thresholds. Both sides
import it, so a convention changes in one place.

It lives in ``mavlink_sim`` because ``gcs`` may depend on ``mavlink_sim`` but not the other
way round (see docs/design.md).
"""

from __future__ import annotations

import hashlib
import ipaddress
import math
import os
import re
import time
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil reads it; we use the v20 codec directly
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "ARDUCOPTER",
    "CO2_NAME",
    "COMPONENT_AUTOPILOT",
    "GCS_SYSID",
    "LOST_AFTER_S",
    "MAX_VEHICLES",
    "STALE_AFTER_S",
    "ArduCopterProfile",
    "CopterMode",
    "co2_message",
    "co2_ppm",
    "deg_e7",
    "from_deg_e7",
    "load_signing_key",
    "mavlink",
    "new_codec",
    "parse_link_url",
    "pack",
    "signing_rejections",
    "signing_timestamp",
]

GCS_SYSID = 255
"""System id of the ground station (ArduPilot's SYSID_MYGCS default)."""
MAX_VEHICLES = 254
"""Most vehicles one ground station can tell apart: MAVLink system ids are one byte, 0 is
broadcast and 255 the ground station, which leaves 1..254."""
GCS_COMPONENT = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190, as MAVProxy and QGroundControl
COMPONENT_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1  # MAVSDK only recognises component 1

CO2_NAME = "CO2"
"""NAMED_VALUE_FLOAT name of the CO2 reading (value in ppm); a real vehicle sends it from
a Lua script with ``gcs:send_named_float('CO2', ppm)``."""

STALE_AFTER_S = 2.5
"""A vehicle is STALE after this long without a heartbeat (simulated seconds)."""
LOST_AFTER_S = 5.0
"""A vehicle is LOST after this long without a heartbeat; LOST starts heir recovery."""

FORCE_ARM_MAGIC = 2989  # COMPONENT_ARM_DISARM param2: arm despite failed checks
FORCE_DISARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: disarm even in flight


class CopterMode(IntEnum):
    """ArduCopter custom modes (HEARTBEAT.custom_mode)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


@dataclass(frozen=True)
class ArduCopterProfile:
    """Autopilot differences in one object: what ArduCopter does that MAVLink leaves open.

    Attributes:
        modes_needing_position: modes that refuse to engage without a position estimate.
        modes_allowing_arming: modes ArduCopter arms in from a GCS command.
        mission_item0_is_home: ArduPilot stores home as mission item 0; the first
            waypoint a user plans is seq 1. QGroundControl and Mission Planner send a home
            item first; MAVSDK's Mission plugin does not (its first item is taken as home),
            so with ArduPilot MAVSDK users upload via MissionRaw with home at seq 0.
        flight_sw_version: reported in AUTOPILOT_VERSION (4.5.7 official).
    """

    modes_needing_position: frozenset[int] = frozenset(
        {CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.BRAKE}
    )
    modes_allowing_arming: frozenset[int] = frozenset(
        {CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER}
    )
    mission_item0_is_home: bool = True
    flight_sw_version: int = (4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    capabilities: int = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    )

    def mode_name(self, custom_mode: int) -> str:
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return f"MODE{custom_mode}"


ARDUCOPTER = ArduCopterProfile()


def new_codec(sysid: int, component: int, key: bytes | None = None, link_id: int = 0) -> mavlink.MAVLink:
    """A MAVLink 2 codec (no socket): packs frames as ``sysid``/``component`` and parses.

    With a signing key, outgoing frames are signed and incoming frames without a valid
    signature are rejected (count them with :func:`signing_rejections`).
    """
    codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=component)
    codec.robust_parsing = True
    if key is not None:
        codec.signing.secret_key = key
        codec.signing.sign_outgoing = True
        codec.signing.link_id = link_id
        codec.signing.timestamp = signing_timestamp()
    return codec


def signing_rejections(codec: mavlink.MAVLink) -> tuple[int, int]:
    """Frames ``codec`` has refused for signing so far: ``(unsigned, bad_signature)``.

    pymavlink's counters overlap: ``badsig_count`` counts every signed frame whose
    signature (or timestamp) fails the check, and ``reject_count`` every frame that
    ``allow_unsigned_callback`` then refuses, which it is asked about for a badly signed
    frame as well as for an unsigned one. Our parsers refuse everything unverified (a
    callback that always returns False), so a bad signature adds one to both counters and
    an unsigned frame to ``reject_count`` only. Every frame counted here comes back from
    ``parse_buffer`` as BAD_DATA ("Invalid signature").

    Returns:
        Running totals since the codec was made; callers count one read by difference.
    """
    signing = codec.signing
    return signing.reject_count - signing.badsig_count, signing.badsig_count


def pack(msg: mavlink.MAVLink_message, codec: mavlink.MAVLink) -> bytes:
    """One frame of ``msg`` from ``codec``'s system, advancing its sequence number
    (pymavlink's ``pack`` alone leaves every frame at seq 0; its ``send`` advances it)."""
    frame = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return frame


def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink signing timestamp: 10 us units since 2015-01-01 UTC."""
    unix_s = time.time() if unix_s is None else unix_s
    return int((unix_s - 1_420_070_400) * 100_000)


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte signing key from a file: 64 hex digits, 32 raw bytes, or a passphrase
    (hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does).

    Raises:
        ValueError: the file is empty.
        OSError: the file cannot be read.
    """
    data = Path(path).read_bytes()
    text = data.strip()
    if not text:
        raise ValueError(f"{path}: empty signing key file")
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    return hashlib.sha256(text).digest()


def co2_message(time_boot_ms: int, ppm: float) -> mavlink.MAVLink_named_value_float_message:
    """The CO2 reading as it goes on the wire."""
    return mavlink.MAVLink_named_value_float_message(time_boot_ms, CO2_NAME.encode(), ppm)


def co2_ppm(msg: mavlink.MAVLink_message) -> float | None:
    """The CO2 reading carried by ``msg`` in ppm, or None when it is not one."""
    if msg.get_type() != "NAMED_VALUE_FLOAT":
        return None
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    if name.rstrip("\x00") != CO2_NAME:
        return None
    value = float(msg.value)
    return value if math.isfinite(value) else None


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


def deg_e7(deg: float) -> int:
    """Degrees to MAVLink's degE7 integers."""
    return int(round(deg * 1e7))


def from_deg_e7(value: int) -> float:
    """MAVLink's degE7 integers to degrees."""
    return value * 1e-7
