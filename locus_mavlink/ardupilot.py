"""The ArduCopter profile: what ArduCopter does that MAVLink leaves open, in one place.

Mode numbers (``HEARTBEAT.custom_mode``), which modes arm and which need a position, the
mission's item-0-is-home quirk, the magic numbers of forced arming, and the parameters the
ground station sets or reads (their defaults, types and ranges as ArduCopter 4.5 has them).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from locus_mavlink.codec import mavlink

__all__ = [
    "ARDUCOPTER",
    "ARDUCOPTER_47_NEW_PARAMS",
    "ARDUCOPTER_47_RENAMES",
    "ARDUCOPTER_PARAMS",
    "BATT_FS_ACTIONS",
    "CURRENT_FIRMWARE",
    "FIRMWARE_GENERATIONS",
    "FORCE_ARM_MAGIC",
    "FORCE_DISARM_MAGIC",
    "PARAM_ALIASES",
    "RTL_MIN_CONE_SLOPE",
    "arducopter_params",
    "ArduCopterProfile",
    "CopterMode",
    "param_spellings",
]

M = mavlink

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


# ---------------------------------------------------------------------------------------
# The emulator-facing parameter table (mavlink_sim's vehicles serve exactly these; owned by
# the emulator work of issue 14). GCS-side helpers go below the table, not inside it.
# ---------------------------------------------------------------------------------------

#: ArduCopter parameters LoCUS uses: name -> (default, MAV_PARAM_TYPE, (min, max)), in the
#: parameter's own units (RTL_ALT cm, WPNAV_SPEED cm/s, FS_GCS_TIMEOUT s, ...), with the
#: names of ArduCopter up to 4.6 (see ARDUCOPTER_47_RENAMES for 4.7's). Defaults are
#: ArduCopter's own (Parameters.cpp, AP_BattMonitor_Params.cpp, GCS.cpp, mode_rtl.cpp).
ARDUCOPTER_PARAMS: dict[str, tuple[float, int, tuple[float, float]]] = {
    "SYSID_THISMAV": (1, M.MAV_PARAM_TYPE_INT16, (1, 255)),
    "SYSID_MYGCS": (255, M.MAV_PARAM_TYPE_INT16, (1, 255)),
    "FS_GCS_ENABLE": (0, M.MAV_PARAM_TYPE_INT8, (0, 7)),
    "FS_GCS_TIMEOUT": (5.0, M.MAV_PARAM_TYPE_REAL32, (2.0, 120.0)),
    "RTL_ALT": (1500, M.MAV_PARAM_TYPE_INT32, (200, 300000)),
    "RTL_LOIT_TIME": (5000, M.MAV_PARAM_TYPE_INT32, (0, 60000)),
    # RTL climbs no higher than distance x slope near home; below RTL_MIN_CONE_SLOPE: off
    "RTL_CONE_SLOPE": (3.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 10.0)),
    "RTL_CLIMB_MIN": (0, M.MAV_PARAM_TYPE_INT16, (0, 3000)),
    "WPNAV_SPEED": (500.0, M.MAV_PARAM_TYPE_REAL32, (20.0, 2000.0)),
    "WPNAV_ACCEL": (250.0, M.MAV_PARAM_TYPE_REAL32, (50.0, 500.0)),
    "WPNAV_SPEED_UP": (250.0, M.MAV_PARAM_TYPE_REAL32, (10.0, 1000.0)),
    "WPNAV_SPEED_DN": (150.0, M.MAV_PARAM_TYPE_REAL32, (10.0, 500.0)),
    "WPNAV_RADIUS": (200.0, M.MAV_PARAM_TYPE_REAL32, (5.0, 1000.0)),
    "PSC_JERK_XY": (5.0, M.MAV_PARAM_TYPE_REAL32, (1.0, 20.0)),  # m/s^3 (AC_PosControl)
    "LAND_SPEED": (50, M.MAV_PARAM_TYPE_INT16, (30, 200)),
    "DISARM_DELAY": (10, M.MAV_PARAM_TYPE_INT8, (0, 127)),
    # 1 = all checks, ArduCopter's default; GCSs read it (MAVProxy warns "Arming checks
    # disabled" when it is missing).
    "ARMING_CHECK": (1, M.MAV_PARAM_TYPE_INT32, (0, 2**20 - 1)),
    "FENCE_ENABLE": (0, M.MAV_PARAM_TYPE_INT8, (0, 1)),
    "FENCE_TYPE": (3, M.MAV_PARAM_TYPE_INT8, (0, 15)),
    "FENCE_ACTION": (1, M.MAV_PARAM_TYPE_INT8, (0, 7)),
    "FENCE_RADIUS": (300.0, M.MAV_PARAM_TYPE_REAL32, (30.0, 10000.0)),
    "FENCE_ALT_MAX": (100.0, M.MAV_PARAM_TYPE_REAL32, (10.0, 1000.0)),
    # battery monitor 1 as AP_BattMonitor_Params: 4 = analog voltage and current (as SITL
    # and any vehicle with a power module; a bare board defaults to 0, none). No action on
    # a low or critical battery unless the user sets one; only a 10.5 V low threshold.
    "BATT_MONITOR": (4, M.MAV_PARAM_TYPE_INT8, (0, 30)),
    "BATT_CAPACITY": (3300, M.MAV_PARAM_TYPE_INT32, (0, 1000000)),
    "BATT_LOW_TIMER": (10, M.MAV_PARAM_TYPE_INT8, (0, 120)),
    "BATT_LOW_VOLT": (10.5, M.MAV_PARAM_TYPE_REAL32, (0.0, 100.0)),
    "BATT_LOW_MAH": (0, M.MAV_PARAM_TYPE_INT32, (0, 1000000)),
    "BATT_CRT_VOLT": (0.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 100.0)),
    "BATT_CRT_MAH": (0, M.MAV_PARAM_TYPE_INT32, (0, 1000000)),
    "BATT_FS_LOW_ACT": (0, M.MAV_PARAM_TYPE_INT8, (0, 7)),
    "BATT_FS_CRT_ACT": (0, M.MAV_PARAM_TYPE_INT8, (0, 7)),
    "BATT_ARM_VOLT": (0.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 100.0)),
    "BATT_ARM_MAH": (0, M.MAV_PARAM_TYPE_INT32, (0, 1000000)),
}

#: ArduPilot 4.7 renamed the MAVLink system-id parameters (GCS_MAVLink/GCS.cpp "MAV_"
#: group); a 4.7 vehicle answers only to the new names. MAV_GCS_SYSID_HI is new in 4.7: with
#: it above MAV_GCS_SYSID, every sysid in between counts as "our GCS".
ARDUCOPTER_47_RENAMES: dict[str, str] = {"SYSID_THISMAV": "MAV_SYSID", "SYSID_MYGCS": "MAV_GCS_SYSID"}
ARDUCOPTER_47_NEW_PARAMS: dict[str, tuple[float, int, tuple[float, float]]] = {
    "MAV_GCS_SYSID_HI": (0, M.MAV_PARAM_TYPE_INT16, (0, 255)),
}

#: Firmware generations the emulator can be: the one a vehicle's parameter names follow.
FIRMWARE_GENERATIONS = ("4.5", "4.7")
CURRENT_FIRMWARE = "4.7"


def arducopter_params(firmware: str = CURRENT_FIRMWARE) -> dict[str, tuple[float, int, tuple[float, float]]]:
    """ARDUCOPTER_PARAMS with the parameter names of ``firmware`` ("4.5" up to 4.6, "4.7")."""
    if firmware not in FIRMWARE_GENERATIONS:
        raise ValueError(f"unknown firmware generation {firmware!r}; expected one of "
                         f"{', '.join(FIRMWARE_GENERATIONS)}")
    if firmware == "4.5":
        return dict(ARDUCOPTER_PARAMS)
    out = {ARDUCOPTER_47_RENAMES.get(k, k): v for k, v in ARDUCOPTER_PARAMS.items()}
    out.update(ARDUCOPTER_47_NEW_PARAMS)
    return out

# ---------------------------------------------------------------------------------------
# (end of the emulator-facing parameter table)
# ---------------------------------------------------------------------------------------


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
        capabilities: AUTOPILOT_VERSION.capabilities (MAV_PROTOCOL_CAPABILITY bits).
    """

    modes_needing_position: frozenset[int] = frozenset(
        {CopterMode.AUTO, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.BRAKE}
    )
    modes_allowing_arming: frozenset[int] = frozenset(
        {CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER}
    )
    mission_item0_is_home: bool = True
    flight_sw_version: int = (4 << 24) | (5 << 16) | (7 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
    capabilities: int = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    )

    def mode_name(self, custom_mode: int) -> str:
        """``GUIDED`` for 4; ``MODE<n>`` for a number this profile does not know."""
        try:
            return CopterMode(custom_mode).name
        except ValueError:
            return f"MODE{custom_mode}"


ARDUCOPTER = ArduCopterProfile()


# -- parameter spellings across ArduPilot versions ------------------------------------------

#: Parameters ArduPilot renamed: each name the ground station uses -> every spelling of it,
#: newest first. ArduPilot 4.7 moved the MAVLink system ids under ``MAV_``:
#: ``SYSID_THISMAV`` became ``MAV_SYSID`` and ``SYSID_MYGCS`` became ``MAV_GCS_SYSID``. A
#: vehicle knows one spelling of each; an older one does not answer the newer name.
PARAM_ALIASES: dict[str, tuple[str, ...]] = {
    "SYSID_THISMAV": ("MAV_SYSID", "SYSID_THISMAV"),
    "SYSID_MYGCS": ("MAV_GCS_SYSID", "SYSID_MYGCS"),
    "MAV_SYSID": ("MAV_SYSID", "SYSID_THISMAV"),
    "MAV_GCS_SYSID": ("MAV_GCS_SYSID", "SYSID_MYGCS"),
}


def param_spellings(name: str) -> tuple[str, ...]:
    """Every spelling of parameter ``name`` an ArduPilot may use (newest first); a name
    that was never renamed is its only spelling."""
    return PARAM_ALIASES.get(name, (name,))


#: ArduCopter's battery failsafe actions (BATT_FS_LOW_ACT, BATT_FS_CRT_ACT; AP_BattMonitor
#: and Copter's failsafe handler). 0, no action, is ArduCopter's default for both.
BATT_FS_ACTIONS: dict[int, str] = {
    0: "no action",
    1: "Land",
    2: "RTL",
    3: "SmartRTL or RTL",
    4: "SmartRTL or Land",
    5: "Terminate",
    6: "DO_LAND_START or RTL",
    7: "Brake or Land",
}

#: RTL_CONE_SLOPE values below this turn ArduCopter's RTL cone off (mode_rtl.cpp,
#: RTL_MIN_CONE_SLOPE): the return then climbs to RTL_ALT wherever it starts.
RTL_MIN_CONE_SLOPE = 0.5
