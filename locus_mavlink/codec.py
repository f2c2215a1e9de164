"""The codec: pymavlink's generated MAVLink 2 classes (ArduPilot dialect), no socket.

pymavlink's ``MAVLink`` object packs frames and parses bytes handed to it; it never owns a
transport (``file=None``). We import the MAVLink 2 dialect module directly, so nothing
here depends on pymavlink's ``MAVLINK20`` environment switch; :func:`configure_mavutil`
is for code that uses :mod:`pymavlink.mavutil` (which reads that switch) and is called
there, not at import.
"""

from __future__ import annotations

import hashlib
import os
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "COMPONENT_AUTOPILOT",
    "GCS_COMPONENT",
    "GCS_SYSID",
    "MAX_VEHICLES",
    "configure_mavutil",
    "mavlink",
    "new_codec",
    "pack",
    "parse_signing_key",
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


def configure_mavutil() -> None:
    """Make :mod:`pymavlink.mavutil` speak MAVLink 2, as our codec does.

    ``mavutil`` picks the MAVLink 1 or 2 dialect from the ``MAVLINK20`` environment variable
    when it loads a dialect (``mavlink_connection``, ``set_dialect``); call this before
    using it. It sets the variable only when unset, so a user's choice stands. Nothing in
    this package calls it at import.
    """
    os.environ.setdefault("MAVLINK20", "1")


def new_codec(sysid: int, component: int, key: bytes | None = None, link_id: int = 0) -> mavlink.MAVLink:
    """A MAVLink 2 codec (no socket): packs frames as ``sysid``/``component`` and parses.

    With a signing key, outgoing frames are signed and incoming frames without a valid
    signature are rejected (count them with :func:`signing_rejections`, or parse with
    :class:`locus_mavlink.parser.FrameParser`, which does).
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
    """MAVLink signing timestamp: 10 us units since 2015-01-01 UTC (now, when ``unix_s`` is
    None: a signing timestamp is wall time by the protocol's definition)."""
    unix_s = time.time() if unix_s is None else unix_s
    return int((unix_s - 1_420_070_400) * 100_000)


def parse_signing_key(data: bytes, *, source: str = "signing key") -> bytes:
    """A 32-byte signing key from the contents of a key file: 64 hex digits, 32 raw bytes,
    or a passphrase (hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does).

    Args:
        data: the file's bytes (reading it is the caller's business).
        source: what to call it in an error (the file's path).

    Raises:
        ValueError: ``data`` is empty (or only white space).
    """
    text = data.strip()
    if not text:
        raise ValueError(f"{source}: empty signing key file")
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    return hashlib.sha256(text).digest()
