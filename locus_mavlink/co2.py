"""The CO2 reading's carrier, in one adapter so it can change.

No standard MAVLink gas message exists. A reading goes as ``NAMED_VALUE_FLOAT`` named
``"CO2"``, value in ppm, ``time_boot_ms`` the autopilot's (the ground station places it
between the autopilot's positions by that clock). A real vehicle sends it from an ArduPilot Lua script
(``gcs:send_named_float('CO2', ppm)``) or from the companion computer that reads the sensor;
the emulator sends the same.
"""

from __future__ import annotations

import math
from enum import IntEnum

from locus_mavlink.codec import mavlink

__all__ = ["CO2_NAME", "CO2_NAME_FIELD", "CO2_STATE_NAME", "SensorState", "co2_message", "co2_ppm",
           "co2_state", "co2_state_message"]

CO2_NAME = "CO2"
"""NAMED_VALUE_FLOAT name of the CO2 reading (value in ppm)."""
CO2_NAME_FIELD = CO2_NAME.encode().ljust(10, b"\x00")
"""The name as it lies in the payload (``char[10]``, zero padded): bulk decoders match it."""


def co2_message(time_boot_ms: int, ppm: float) -> mavlink.MAVLink_named_value_float_message:
    """The CO2 reading as it goes on the wire."""
    return mavlink.MAVLink_named_value_float_message(time_boot_ms, CO2_NAME.encode(), ppm)


def co2_ppm(msg: mavlink.MAVLink_message) -> float | None:
    """The CO2 reading carried by ``msg`` in ppm, or None when it is not one (or not finite)."""
    if msg.get_type() != "NAMED_VALUE_FLOAT":
        return None
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    if name.rstrip("\x00") != CO2_NAME:
        return None
    value = float(msg.value)
    return value if math.isfinite(value) else None


CO2_STATE_NAME = "CO2_STATE"
"""NAMED_VALUE_INT name of the CO2 sensor's state (a :class:`SensorState` value), sent by
whatever reads the sensor (``locus co2-bridge`` on the companion computer, the emulator)
at least once a second and at once on every change, beside a STATUSTEXT saying the change
in words ("CO2 sensor: warming up (43.1 C)")."""


class SensorState(IntEnum):
    """What the CO2 sensor is doing, as a ground station shows it.

    READY: readings are valid. WARMING: the analyser is heating up (SBA-5 ``W,`` records),
    no valid readings yet. ZEROING: an auto-zero is running (``Z,`` records), no readings
    until it ends. FAULT: the analyser reports an error status. NO_SENSOR: the reader has no
    sensor (unplugged, not answering).
    """

    READY = 0
    WARMING = 1
    ZEROING = 2
    FAULT = 3
    NO_SENSOR = 4


def co2_state_message(time_boot_ms: int, state: SensorState) -> mavlink.MAVLink_named_value_int_message:
    """The sensor state as it goes on the wire."""
    return mavlink.MAVLink_named_value_int_message(time_boot_ms, CO2_STATE_NAME.encode(), int(state))


def co2_state(msg: mavlink.MAVLink_message) -> SensorState | None:
    """The sensor state carried by ``msg``, or None when it is not one (or an unknown value)."""
    if msg.get_type() != "NAMED_VALUE_INT":
        return None
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    if name.rstrip("\x00") != CO2_STATE_NAME:
        return None
    try:
        return SensorState(int(msg.value))
    except ValueError:
        return None
