"""The MAVLink wire conventions, under the emulator's old name.

They live in the protocol package :mod:`locus_mavlink` now (the codec, the ArduCopter
profile, the CO2 carrier, units, link URLs), which the ground station imports without the
emulator; this module re-exports them for the emulator's own modules and tests. The ground
station's link-state thresholds moved to :mod:`gcs.thresholds` and key-file reading to
:mod:`gcs.keys` (``mavlink_sim`` never imports ``gcs``).
"""

from __future__ import annotations

from locus_mavlink.ardupilot import (
    ARDUCOPTER,
    FORCE_ARM_MAGIC,
    FORCE_DISARM_MAGIC,
    ArduCopterProfile,
    CopterMode,
)
from locus_mavlink.co2 import CO2_NAME, co2_message, co2_ppm
from locus_mavlink.codec import (
    COMPONENT_AUTOPILOT,
    GCS_COMPONENT,
    GCS_SYSID,
    MAX_VEHICLES,
    mavlink,
    new_codec,
    pack,
    parse_signing_key,
    signing_rejections,
    signing_timestamp,
)
from locus_mavlink.units import deg_e7, from_deg_e7
from locus_mavlink.urls import LINK_KINDS, parse_link_url

__all__ = [
    "ARDUCOPTER",
    "CO2_NAME",
    "COMPONENT_AUTOPILOT",
    "FORCE_ARM_MAGIC",
    "FORCE_DISARM_MAGIC",
    "GCS_COMPONENT",
    "GCS_SYSID",
    "LINK_KINDS",
    "MAX_VEHICLES",
    "ArduCopterProfile",
    "CopterMode",
    "co2_message",
    "co2_ppm",
    "deg_e7",
    "from_deg_e7",
    "mavlink",
    "new_codec",
    "pack",
    "parse_link_url",
    "parse_signing_key",
    "signing_rejections",
    "signing_timestamp",
]
