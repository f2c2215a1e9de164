"""An ArduCopter-like autopilot: the state machine of one emulated vehicle.

Theory of operation
-------------------
A :class:`Vehicle` is driven by two calls and produces decoded MAVLink messages:

* ``handle(msg, now_s)``: one incoming message (already decoded, any sender). Messages
  addressed to another system are ignored; commands are answered with COMMAND_ACK
  addressed to their sender, as ArduPilot does.
* ``tick(now_s)``: called once per physics tick after the shared flight model moved
  (:class:`mavlink_sim.world.SwarmWorld`): runs the active procedure (take-off, AUTO
  mission, RTL, LAND), at 10 Hz the housekeeping (battery, GCS failsafe, geofence,
  auto-disarm) and emits every telemetry stream that is due.

Outgoing messages collect in ``outbox``; the endpoint packs them with the vehicle's codec
and sends them. Nothing here owns a socket or reads a clock, so a vehicle can be tested
tick by tick and two runs with the same inputs are identical.

Modes follow ArduCopter (custom modes 0 STABILIZE, 2 ALT_HOLD, 3 AUTO, 4 GUIDED, 5 LOITER,
6 RTL, 9 LAND, 17 BRAKE). There is no RC input, so manual modes hold position. A vehicle
boots as ArduCopter SITL does (:mod:`mavlink_sim.boot`: GPS fix, HOME, then the EKF using
GPS); its pre-arm checks run at 1 Hz as ``AP_Arming::update()`` with ArduCopter's texts
("PreArm: Need Position Estimate" every 30 s while failing, "Arm: ..." on a refused arm) and
set the pre-arm bit of SYS_STATUS; arming needs them to pass and an armable mode unless
forced. The battery follows AP_BattMonitor (ArduCopter's defaults: no action on a low
battery), GUIDED targets outside an enabled fence are dropped, the GCS failsafe counts any
traffic from the GCS sysid, and RTL's return altitude follows RTL_CONE_SLOPE. Parameter
names are those of ArduCopter 4.7 (MAV_SYSID, MAV_GCS_SYSID) or 4.5 (``firmware``).
ArduPilot quirks kept on purpose: mission item 0 is home and AUTO starts at item 1;
disarming in flight needs the force code; NAV_TAKEOFF only works armed, landed, in GUIDED;
guided targets are ignored outside GUIDED and while landed; a velocity target times out
after 3 s. Streams: nothing but HEARTBEAT (1 Hz) and the CO2 reading (SIM_CO2_HZ) is sent
until a client asks (SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from locus_mavlink.ardupilot import (
    ARDUCOPTER,
    ARDUCOPTER_47_RENAMES,
    CURRENT_FIRMWARE,
    ArduCopterProfile,
    CopterMode,
    arducopter_params,
)
from locus_mavlink.codec import mavlink
from mavlink_sim import wire
from mavlink_sim.boot import SITL_EKF_READY_S, BootTimeline
from mavlink_sim.flight import POSITION, VELOCITY
from mavlink_sim.world import SwarmWorld

__all__ = ["DEFAULT_PARAMS", "PREARM_DISPLAY_PERIOD_S", "MissionItem", "Vehicle", "param_table",
           "resolve_param"]

log = logging.getLogger("mavlink_sim.autopilot")

M = mavlink
_HOUSEKEEPING_S = 0.1
_VELOCITY_TIMEOUT_S = 3.0
_UPLOAD_RETRY_S = 1.0
_UPLOAD_RETRIES = 8

PREARM_DISPLAY_PERIOD_S = 30.0
"""AP_Arming::update(): failing pre-arm checks are shown this often while disarmed (and 4 s
after the checks go from passing to failing)."""
_PREARM_IMMEDIATE_S = 4.0

# the emulator's own knobs: name: (default, MAV_PARAM_TYPE, (min, max))
_SIM_PARAMS: dict[str, tuple[float, int, tuple[float, float]]] = {
    "SIM_CO2_HZ": (2.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 50.0)),
    "SIM_CO2_NOISE": (0.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 1000.0)),
    "SIM_CO2_ENABLE": (1, M.MAV_PARAM_TYPE_INT8, (0, 1)),
    # hover current, A: 3.0 A from 3300 mAh is about an hour in the air
    "SIM_BATT_HOVER_A": (3.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 200.0)),
    "SIM_BATT_START": (100.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 100.0)),  # charge at boot, %
    "SIM_BATT_DRAIN": (1.0, M.MAV_PARAM_TYPE_REAL32, (0.0, 10000.0)),  # current x this, for tests
}


def param_table(firmware: str = CURRENT_FIRMWARE) -> dict[str, tuple[float, int, tuple[float, float]]]:
    """Every parameter a vehicle of ``firmware`` ("4.5" or "4.7") serves: ArduCopter's own
    (locus_mavlink.ardupilot, with that generation's names) and the emulator's SIM_*."""
    return {**arducopter_params(firmware), **_SIM_PARAMS}


DEFAULT_PARAMS = param_table(CURRENT_FIRMWARE)
"""The parameters of a vehicle of the current firmware generation."""

_OLD_NAMES = {new: old for old, new in ARDUCOPTER_47_RENAMES.items()}


def resolve_param(name: str, firmware: str = CURRENT_FIRMWARE) -> str | None:
    """The name ``name`` has on ``firmware`` (SYSID_MYGCS is MAV_GCS_SYSID on 4.7 and the
    reverse on 4.5), or None when that firmware has no such parameter."""
    table = param_table(firmware)
    for candidate in (name, ARDUCOPTER_47_RENAMES.get(name), _OLD_NAMES.get(name)):
        if candidate is not None and candidate in table:
            return candidate
    return None


# ArduPilot's REQUEST_DATA_STREAM groups, restricted to the messages we stream.
_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    M.MAV_DATA_STREAM_POSITION: (
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_BATTERY_STATUS,
        M.MAVLINK_MSG_ID_HOME_POSITION,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
}

_ON_GROUND, _TAKEOFF, _IN_AIR, _LANDING = (
    M.MAV_LANDED_STATE_ON_GROUND,
    M.MAV_LANDED_STATE_TAKEOFF,
    M.MAV_LANDED_STATE_IN_AIR,
    M.MAV_LANDED_STATE_LANDING,
)

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)

# the 4S pack: open-circuit volts per cell against remaining charge, and internal resistance
_CELLS = 4
_OCV_FRAC = (0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 1.00)
_OCV_CELL_V = (3.27, 3.50, 3.60, 3.70, 3.80, 3.95, 4.20)
_PACK_OHM = 0.02
_BATT_ALIVE_A = 0.4  # disarmed: the autopilot, GPS, radio
_BATT_IDLE_A = 1.0  # armed on the ground: motors at spin-armed
_MANUAL_THROTTLE_MODES = frozenset({CopterMode.STABILIZE})
_RTL_ALT_MIN_M = 2.0
_RTL_MIN_CONE_SLOPE = 0.5
_FENCE_MARGIN_M = 2.0

_MISSION_NAV = {
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
}
_MISSION_DO = {M.MAV_CMD_DO_CHANGE_SPEED}
_MISSION_FRAMES = {
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    M.MAV_FRAME_MISSION,
}
_ABSOLUTE_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT}
_DOWNLOAD_FRAMES = {
    M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


@dataclass(slots=True)
class MissionItem:
    """One stored mission item, in MISSION_ITEM_INT's fields (x, y in degE7)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1
    mission_type: int = M.MAV_MISSION_TYPE_MISSION


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_s: float = 0.0
    retries: int = 0


@dataclass
class _Stream:
    interval_s: float
    next_s: float


class Vehicle:
    """One emulated ArduCopter.

    Args:
        sysid: MAVLink system id (1..254).
        index: the vehicle's row in ``world``.
        world: the swarm's shared flight model, frame and sensor.
        rng: this vehicle's own generator (sensor noise).
        boot_unix_s: wall-clock Unix time of simulated time 0 (for SYSTEM_TIME).
        gps_lock_s: simulated seconds after boot until the GPS has a 3D fix.
        ekf_ready_s: simulated seconds after boot until the EKF uses GPS (ArduCopter SITL:
            42 s; HOME comes at 20/42 of it); 0: as soon as the GPS has its fix. See
            :mod:`mavlink_sim.boot`.
        boot: the whole boot timeline instead (overrides ``gps_lock_s`` and ``ekf_ready_s``).
        firmware: "4.7" (MAV_SYSID, MAV_GCS_SYSID) or "4.5" (SYSID_THISMAV, SYSID_MYGCS).
        params: parameter overrides by name (either generation's name).
        profile: the autopilot's quirks.
    """

    def __init__(
        self,
        sysid: int,
        index: int,
        world: SwarmWorld,
        rng: np.random.Generator,
        *,
        boot_unix_s: float = 0.0,
        gps_lock_s: float = 2.0,
        ekf_ready_s: float = SITL_EKF_READY_S,
        boot: BootTimeline | None = None,
        firmware: str = CURRENT_FIRMWARE,
        params: dict[str, float] | None = None,
        profile: ArduCopterProfile = ARDUCOPTER,
    ) -> None:
        if not 1 <= sysid <= 254:
            raise ValueError(f"sysid must be 1..254, got {sysid}")
        self.sysid = sysid
        self.index = index
        self.world = world
        self.flight = world.flight
        self.rng = rng
        self.boot_unix_s = boot_unix_s
        self.boot = boot if boot is not None else BootTimeline.arducopter(ekf_ready_s, gps_lock_s)
        self.gps_lock_s = self.boot.gps_fix_s
        self.firmware = firmware
        self.profile = profile
        self.outbox: list[mavlink.MAVLink_message] = []
        self._pending_after_ack: list[mavlink.MAVLink_message] = []  # replies sent after the ACK
        self.counters: dict[str, int] = {
            "received": 0,
            "ignored_other_target": 0,
            "refused": 0,
            "errors": 0,
            "fence_dropped": 0,
            "forwarded": 0,  # messages the swarm routed on to another of its links
        }
        self.param_defs = param_table(firmware)
        self.params: dict[str, float] = {k: float(v[0]) for k, v in self.param_defs.items()}
        self._p_sysid = resolve_param("SYSID_THISMAV", firmware)
        self._p_gcs = resolve_param("SYSID_MYGCS", firmware)
        self.params[self._p_sysid] = float(sysid)
        for name, value in (params or {}).items():
            real = resolve_param(name, firmware)
            if real is None:
                raise ValueError(f"unknown parameter {name}")
            self.params[real] = float(value)
        self._param_names = list(self.params)

        self.mode = int(CopterMode.STABILIZE)
        self.armed = False
        self.landed = True
        self.crashed = False
        self.gps_fix = False  # the GPS has a 3D fix
        self.home_set = False  # the EKF origin and HOME are set
        self.gps_ok = False  # the EKF uses GPS: a position estimate (Copter::position_ok())
        # pre-arm checks, run at 1 Hz as AP_Arming::update()
        self.prearm_ok = False
        self.prearm_failures: list[str] = []
        self._next_prearm_s = 1.0
        self._last_prearm_display_s = 0.0
        self._last_prearm_result = False
        self._prearm_report_now = False
        self.yaw_rad = 0.0
        self.now_s = 0.0
        self.proc: str | None = None  # "takeoff" | "auto" | "rtl" | "land"
        self._rtl_stage = ""
        self._stage_until_s = 0.0
        self._velocity_until_s = math.inf
        self._armed_landed_since_s: float | None = None
        self._next_housekeeping_s = 0.0
        self._last_housekeeping_s = 0.0
        self._land_xy = (0.0, 0.0)
        self._landing_descent = False
        self._rtl_alt_m = 0.0

        self.mission: list[MissionItem] = []  # seq 1.. (item 0 is home, synthesised)
        self.fence_items: list[MissionItem] = []
        self.rally_items: list[MissionItem] = []
        self.mission_current = 0
        self._mission_wait_until_s: float | None = None
        self._mission_reached_sent = -1
        self._upload: _Upload | None = None

        # battery
        self.battery_used_mah = self.params["BATT_CAPACITY"] * (1.0 - self.params["SIM_BATT_START"] / 100.0)
        self.battery_used_wh = 0.0
        self.battery_current_a = 0.0
        self.battery_fs = 0  # 0 none, 1 low, 2 critical (AP_BattMonitor's failsafe state)
        self.battery_failsafed = False  # has triggered a failsafe since boot (has_failsafed())
        self._batt_low_since_s: float | None = None
        self._batt_crit_since_s: float | None = None
        # failsafes
        self.last_gcs_heartbeat_s: float | None = None
        self.gcs_failsafe = False
        self.fence_breached = False
        self.co2_failed = False

        self.streams: dict[int, _Stream] = {}
        self._set_stream(M.MAVLINK_MSG_ID_HEARTBEAT, 1.0, 0.0)
        self._set_co2_stream(0.0)
        self._apply_speed_params()

    # ------------------------------------------------------------------ public API
    @property
    def position_enu_m(self) -> tuple[float, float, float]:
        p = self.flight.pos[self.index]
        return float(p[0]), float(p[1]), float(p[2])

    @property
    def home_enu_m(self) -> tuple[float, float, float]:
        h = self.world.homes[self.index]
        return float(h[0]), float(h[1]), float(h[2])

    @property
    def time_boot_ms(self) -> int:
        return int(self.now_s * 1000.0)

    def drain_battery(self, remaining_pct: float) -> None:
        """Fault injection: set the battery to ``remaining_pct`` percent."""
        cap = self.params["BATT_CAPACITY"]
        self.battery_used_mah = cap * (1.0 - max(0.0, min(100.0, remaining_pct)) / 100.0)

    def fail_co2_sensor(self, failed: bool = True) -> None:
        """Fault injection: the CO2 sensor stops (or resumes) reporting."""
        if failed and not self.co2_failed:
            self.statustext(M.MAV_SEVERITY_ERROR, "CO2 sensor failed")
        self.co2_failed = failed

    def statustext(self, severity: int, text: str) -> None:
        self.outbox.append(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ tick
    def tick(self, now_s: float) -> None:
        """Run procedures, housekeeping and streams at simulated time ``now_s``."""
        self.now_s = now_s
        i = self.index
        fl = self.flight
        if not self.gps_ok:
            self._boot_step(now_s)
        if fl.touched_down[i]:
            self._touchdown()
        if fl.mode[i] == VELOCITY and now_s >= self._velocity_until_s and self.proc is None:
            self._velocity_until_s = math.inf
            fl.hold(i)
        if self.proc is not None:
            self._run_procedure(now_s)
        v = fl.vel[i]
        if v[0] * v[0] + v[1] * v[1] > 0.25:
            self.yaw_rad = math.atan2(v[0], v[1])  # heading from north, clockwise
        if now_s >= self._next_housekeeping_s:
            self._next_housekeeping_s = now_s + _HOUSEKEEPING_S
            self._housekeeping(now_s)
        self._emit_streams(now_s)

    # ------------------------------------------------------------------ incoming
    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        """Act on one decoded incoming message; never raises."""
        self.now_s = now_s
        self.counters["received"] += 1
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            self.counters["ignored_other_target"] += 1
            return
        comp = getattr(msg, "target_component", 0)
        if comp not in (0, wire.COMPONENT_AUTOPILOT) and msg.get_type() != "HEARTBEAT":
            self.counters["ignored_other_target"] += 1
            return
        handler = self._HANDLERS.get(msg.get_type())
        if handler is None:
            return
        try:
            handler(self, msg)
        except Exception:  # bad input must never stop the vehicle; count and carry on
            self.counters["errors"] += 1
            log.debug("vehicle %d: error handling %s", self.sysid, msg.get_type(), exc_info=True)

    def is_our_gcs(self, sysid: int) -> bool:
        """GCS::sysid_is_gcs(): the sysid is SYSID_MYGCS (4.7: MAV_GCS_SYSID, or any sysid
        up to MAV_GCS_SYSID_HI when that is above it). Nothing else about the sender counts."""
        lo = int(self.params[self._p_gcs])
        if sysid == lo:
            return True
        hi = int(self.params.get("MAV_GCS_SYSID_HI", 0))
        return hi > lo and lo <= sysid <= hi

    def _gcs_seen(self, msg) -> None:
        """GCS::sysid_mygcs_seen(): traffic from our GCS keeps the GCS failsafe off."""
        if not self.is_our_gcs(msg.get_srcSystem()):
            return
        self.last_gcs_heartbeat_s = self.now_s
        if self.gcs_failsafe:
            self.gcs_failsafe = False
            self.statustext(M.MAV_SEVERITY_CRITICAL, "GCS Failsafe Cleared")

    def _on_heartbeat(self, msg) -> None:
        # GCS_MAVLINK::handle_heartbeat(): any HEARTBEAT from our GCS's sysid, whatever its
        # component or MAV_TYPE (a second GCS on the same sysid satisfies the failsafe too)
        self._gcs_seen(msg)

    def _on_rc_override(self, msg) -> None:
        # RC_CHANNELS_OVERRIDE and MANUAL_CONTROL from our GCS count as its heartbeat
        # (no RC is emulated, so their channels are ignored)
        if getattr(msg, "target", self.sysid) in (0, self.sysid):
            self._gcs_seen(msg)

    def _on_command_long(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        result = self._command(msg.command, params, None, msg)
        self._ack(msg, msg.command, result)

    def _on_command_int(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        result = self._command(msg.command, params, msg.frame, msg)
        self._ack(msg, msg.command, result)

    def _ack(self, msg, command: int, result: int) -> None:
        if result != M.MAV_RESULT_ACCEPTED:
            self.counters["refused"] += 1
        self.outbox.append(
            M.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_set_mode(self, msg) -> None:
        ok = bool(msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self.set_mode(
            int(msg.custom_mode)
        )
        result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED
        self._ack(msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _on_set_position_target_global_int(self, msg) -> None:
        if msg.coordinate_frame not in (
            M.MAV_FRAME_GLOBAL_INT,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        ):
            self.counters["refused"] += 1
            return
        pos = None
        if not msg.type_mask & 0b111:
            lat, lon = wire.from_deg_e7(msg.lat_int), wire.from_deg_e7(msg.lon_int)
            if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(msg.alt)):
                self.counters["refused"] += 1
                return
            pos = self._global_to_local(lat, lon, msg.alt, msg.coordinate_frame)
        vel = None
        if not msg.type_mask & 0b111000:
            vel = (msg.vy, msg.vx, -msg.vz)  # NED -> ENU
        self._guided_target(pos, vel, msg.yaw, msg.type_mask)

    def _on_set_position_target_local_ned(self, msg) -> None:
        frame = msg.coordinate_frame
        x, y, z = self.position_enu_m
        pos = None
        vel = None
        if not msg.type_mask & 0b111000:
            vel = (msg.vy, msg.vx, -msg.vz)
        if not msg.type_mask & 0b111:
            n, e, d = msg.x, msg.y, msg.z
            if frame == M.MAV_FRAME_LOCAL_NED:
                h = self.home_enu_m
                pos = (h[0] + e, h[1] + n, h[2] - d)
            elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
                pos = (x + e, y + n, z - d)
            elif frame == M.MAV_FRAME_BODY_OFFSET_NED:
                c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
                pos = (x + n * s + e * c, y + n * c - e * s, z - d)
            else:
                self.counters["refused"] += 1
                return
        if vel is not None and frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
            fwd, right, up = msg.vx, msg.vy, -msg.vz
            vel = (fwd * s + right * c, fwd * c - right * s, up)
        self._guided_target(pos, vel, msg.yaw, msg.type_mask)

    def _guided_target(self, pos, vel, yaw: float, type_mask: int) -> None:
        if self.mode != CopterMode.GUIDED or not self.armed or self.landed:
            return  # ArduCopter ignores guided targets outside GUIDED and on the ground
        values = [v for v in (pos or ()) + (vel or ())]
        if not all(math.isfinite(v) for v in values):
            self.counters["refused"] += 1
            return
        i = self.index
        if pos is not None and not self._destination_within_fence(pos):
            # ModeGuided::set_destination() refuses a destination outside the fence; a
            # SET_POSITION_TARGET_* has no reply, so the target is dropped silently
            self.counters["fence_dropped"] += 1
            return
        if pos is not None:
            self.proc = None
            self.flight.go_to(i, pos)
            self._velocity_until_s = math.inf
        elif vel is not None:
            self.proc = None
            self.flight.set_velocity(i, vel)
            self._velocity_until_s = self.now_s + _VELOCITY_TIMEOUT_S
        if not type_mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(yaw):
            self.yaw_rad = yaw

    def _on_request_data_stream(self, msg) -> None:
        groups = list(_STREAM_GROUPS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [
            msg.req_stream_id
        ]
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for g in groups:
            for msg_id in _STREAM_GROUPS.get(g, ()):
                self._set_stream(msg_id, 1.0 / rate if rate > 0 else 0.0, self.now_s)

    # -- parameters
    def _on_param_request_list(self, msg) -> None:
        for idx in range(len(self._param_names)):
            self._send_param(idx)

    def _on_param_request_read(self, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._send_param(msg.param_index)
            return
        name = _param_id(msg.param_id)
        if name in self.params:
            self._send_param(self._param_names.index(name))

    def _on_param_set(self, msg) -> None:
        name = _param_id(msg.param_id)
        if name not in self.params:
            return  # ArduPilot does not answer for unknown parameters
        value = float(msg.param_value)
        if not math.isfinite(value):
            self.counters["refused"] += 1
            return
        _, ptype, (lo, hi) = self.param_defs[name]
        value = min(max(value, lo), hi)
        if ptype != M.MAV_PARAM_TYPE_REAL32:
            value = float(round(value))
        self.params[name] = value
        if name.startswith(("WPNAV_", "PSC_")):
            self._apply_speed_params()
        if name == "SIM_CO2_HZ":
            self._set_co2_stream(self.now_s)
        if name == "SIM_CO2_ENABLE":
            self.fail_co2_sensor(value == 0)
        self._send_param(self._param_names.index(name))

    def _apply_speed_params(self) -> None:
        i, fl, p = self.index, self.flight, self.params
        fl.speed[i] = p["WPNAV_SPEED"] / 100.0
        fl.accel[i] = p["WPNAV_ACCEL"] / 100.0
        fl.climb[i] = p["WPNAV_SPEED_UP"] / 100.0
        fl.descent[i] = p["WPNAV_SPEED_DN"] / 100.0
        if hasattr(fl, "jerk"):  # the jerk-limited model (mavlink_sim.poscontrol)
            fl.jerk[i] = p["PSC_JERK_XY"]

    def _send_param(self, idx: int) -> None:
        name = self._param_names[idx]
        self.outbox.append(
            M.MAVLink_param_value_message(
                name.encode(), self.params[name], self.param_defs[name][1], len(self._param_names), idx
            )
        )

    # -- mission protocol (vehicle side)
    def _on_mission_count(self, msg) -> None:
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype not in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
            self._mission_ack(partner, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            self._store_items(mtype, [])
            self._mission_ack(partner, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if msg.count > 700:
            self._mission_ack(partner, M.MAV_MISSION_NO_SPACE, mtype)
            return
        self._upload = _Upload(partner, mtype, msg.count)
        self._request_next_item()

    def _request_next_item(self) -> None:
        up = self._upload
        assert up is not None
        up.last_request_s = self.now_s
        self.outbox.append(
            M.MAVLink_mission_request_int_message(
                up.partner[0], up.partner[1], len(up.items), up.mission_type
            )
        )

    def _on_mission_item_int(self, msg) -> None:
        self._mission_item(msg, msg.x, msg.y)

    def _on_mission_item(self, msg) -> None:
        self._mission_item(msg, wire.deg_e7(msg.x), wire.deg_e7(msg.y))

    def _mission_item(self, msg, x: int, y: int) -> None:
        up = self._upload
        if up is None or (msg.get_srcSystem(), msg.get_srcComponent()) != up.partner:
            return
        if msg.seq != len(up.items):
            self._request_next_item()  # out of sequence: ask again for the one we need
            return
        item = MissionItem(
            msg.seq, msg.frame, msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
            x, y, msg.z, msg.autocontinue, up.mission_type,
        )
        error = self._validate_item(item)
        if error is not None:
            self._upload = None
            self._mission_ack(up.partner, error, up.mission_type)
            return
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_next_item()
            return
        self._upload = None
        self._store_items(up.mission_type, up.items)
        self._mission_ack(up.partner, M.MAV_MISSION_ACCEPTED, up.mission_type)

    def _validate_item(self, item: MissionItem) -> int | None:
        if item.mission_type != M.MAV_MISSION_TYPE_MISSION:
            return None
        if item.seq == 0 and self.profile.mission_item0_is_home:
            return None  # home: stored but replaced by the real home on download
        if item.command not in _MISSION_NAV | _MISSION_DO:
            return M.MAV_MISSION_UNSUPPORTED
        if item.command in _MISSION_NAV and item.frame not in _MISSION_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        if not all(math.isfinite(v) for v in (item.param1, item.z)):
            return M.MAV_MISSION_INVALID
        if not (-900_000_000 <= item.x <= 900_000_000):
            return M.MAV_MISSION_INVALID_PARAM5_X
        if not (-1_800_000_000 <= item.y <= 1_800_000_000):
            return M.MAV_MISSION_INVALID_PARAM6_Y
        return None

    def _store_items(self, mtype: int, items: list[MissionItem]) -> None:
        if mtype == M.MAV_MISSION_TYPE_FENCE:
            self.fence_items = list(items)
        elif mtype == M.MAV_MISSION_TYPE_RALLY:
            self.rally_items = list(items)
        else:
            start = 1 if self.profile.mission_item0_is_home else 0
            self.mission = [
                MissionItem(**{**_item_fields(it), "seq": k + 1}) for k, it in enumerate(items[start:])
            ]
            self.mission_current = 1 if self.mission else 0
            self._mission_reached_sent = -1
            if self.mode == CopterMode.AUTO and self.proc == "auto":
                self._start_mission_item()

    def _mission_ack(self, partner: tuple[int, int], result: int, mtype: int) -> None:
        self.outbox.append(M.MAVLink_mission_ack_message(partner[0], partner[1], result, mtype))

    def _on_mission_request_list(self, msg) -> None:
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        self.outbox.append(
            M.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), len(self._download_items(mtype)), mtype
            )
        )

    def _download_items(self, mtype: int) -> list[MissionItem]:
        if mtype == M.MAV_MISSION_TYPE_FENCE:
            return self.fence_items
        if mtype == M.MAV_MISSION_TYPE_RALLY:
            return self.rally_items
        lat, lon, alt = self.world.homes_geo[self.index]
        home = MissionItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, x=wire.deg_e7(lat),
                           y=wire.deg_e7(lon), z=float(alt))
        return [home, *self.mission]

    def _on_mission_request_int(self, msg) -> None:
        self._send_item(msg, as_int=True)

    def _on_mission_request(self, msg) -> None:
        self._send_item(msg, as_int=False)

    def _send_item(self, msg, *, as_int: bool) -> None:
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        items = self._download_items(mtype)
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if not 0 <= msg.seq < len(items):
            self._mission_ack(partner, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        current = int(it.seq == self.mission_current)
        # ArduPilot stores a location's altitude frame, not the MAVLink frame it came in, and
        # sends it back as MAV_FRAME_GLOBAL / _RELATIVE_ALT / _TERRAIN_ALT even in MISSION_ITEM_INT
        frame = _DOWNLOAD_FRAMES.get(it.frame, it.frame)
        if as_int:
            out = M.MAVLink_mission_item_int_message(
                partner[0], partner[1], it.seq, frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, mtype,
            )
        else:
            out = M.MAVLink_mission_item_message(
                partner[0], partner[1], it.seq, frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x * 1e-7, it.y * 1e-7, it.z, mtype,
            )
        self.outbox.append(out)

    def _on_mission_clear_all(self, msg) -> None:
        mtype = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if mtype == M.MAV_MISSION_TYPE_ALL:
            for t in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
                self._store_items(t, [])
        else:
            self._store_items(mtype, [])
        self._mission_ack((msg.get_srcSystem(), msg.get_srcComponent()), M.MAV_MISSION_ACCEPTED, mtype)

    def _on_mission_set_current(self, msg) -> None:
        self._set_mission_current(int(msg.seq))

    def _on_mission_ack(self, msg) -> None:
        pass  # end of a download; nothing to do

    def _set_mission_current(self, seq: int) -> bool:
        if not 1 <= seq <= len(self.mission):
            return False
        self.mission_current = seq
        self._mission_reached_sent = -1
        if self.mode == CopterMode.AUTO and self.proc == "auto":
            self._start_mission_item()
        self.outbox.append(self._msg_mission_current())
        return True

    # ------------------------------------------------------------------ commands
    def _command(self, command: int, p: tuple, frame: int | None, msg) -> int:
        h = self._COMMANDS.get(command)
        if h is None:
            return M.MAV_RESULT_UNSUPPORTED
        return h(self, p, frame, msg)

    def _cmd_arm(self, p, frame, msg) -> int:
        if not math.isfinite(p[0]) or not math.isfinite(p[1]):
            return M.MAV_RESULT_DENIED
        if p[0] == 1:
            return self.arm(force=int(p[1]) == wire.FORCE_ARM_MAGIC)
        if p[0] == 0:
            return self.disarm(force=int(p[1]) == wire.FORCE_DISARM_MAGIC)
        return M.MAV_RESULT_DENIED

    def _cmd_takeoff(self, p, frame, msg) -> int:
        alt = p[6]
        if not math.isfinite(alt) or alt <= 0 or alt > 1000:
            return M.MAV_RESULT_DENIED
        if self.mode != CopterMode.GUIDED or not self.armed or not self.landed:
            return M.MAV_RESULT_FAILED
        x, y, _ = self.position_enu_m
        self._takeoff_to((x, y, alt))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_land(self, p, frame, msg) -> int:
        return M.MAV_RESULT_ACCEPTED if self.set_mode(CopterMode.LAND) else M.MAV_RESULT_FAILED

    def _cmd_rtl(self, p, frame, msg) -> int:
        return M.MAV_RESULT_ACCEPTED if self.set_mode(CopterMode.RTL) else M.MAV_RESULT_FAILED

    def _cmd_set_mode(self, p, frame, msg) -> int:
        if not all(math.isfinite(v) for v in p[:2]):
            return M.MAV_RESULT_DENIED
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        return M.MAV_RESULT_ACCEPTED if self.set_mode(int(p[1])) else M.MAV_RESULT_FAILED

    def _cmd_mission_start(self, p, frame, msg) -> int:
        already_auto = self.mode == CopterMode.AUTO
        if not self.set_mode(CopterMode.AUTO):
            return M.MAV_RESULT_FAILED
        running = self.proc == "auto" and self._mission_wait_until_s != math.inf
        if already_auto and self.armed and self.mission and not running:
            # ArduCopter: MISSION_START in AUTO starts the mission unless it is running
            # (start_or_resume(); a completed mission starts again from its first item)
            if self._mission_wait_until_s == math.inf or not 1 <= self.mission_current <= len(self.mission):
                self.mission_current = 1
            self.proc = "auto"
            self._start_mission_item()
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_mission_current(self, p, frame, msg) -> int:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        return M.MAV_RESULT_ACCEPTED if self._set_mission_current(int(p[0])) else M.MAV_RESULT_DENIED

    def _cmd_change_speed(self, p, frame, msg) -> int:
        speed = p[1]
        if not math.isfinite(speed) or speed > 20:
            return M.MAV_RESULT_DENIED
        if speed > 0:
            self.flight.speed[self.index] = speed
        return M.MAV_RESULT_ACCEPTED

    def _cmd_reposition(self, p, frame, msg) -> int:
        if not self.armed or self.landed:
            return M.MAV_RESULT_FAILED
        if self.mode != CopterMode.GUIDED:
            if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return M.MAV_RESULT_DENIED
            if not self.set_mode(CopterMode.GUIDED):
                return M.MAV_RESULT_FAILED
        if frame is None:  # COMMAND_LONG: degrees as floats, altitude relative to home
            lat, lon, frame = p[4], p[5], M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        else:
            lat, lon = wire.from_deg_e7(p[4]), wire.from_deg_e7(p[5])
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return M.MAV_RESULT_DENIED
        alt = p[6]
        if not math.isfinite(alt):  # NaN altitude: keep the current one
            lat0, lon0, alt0 = self.world.geodetic(self.index)
            alt, frame = alt0, M.MAV_FRAME_GLOBAL_INT
        target = self._global_to_local(lat, lon, alt, frame)
        if not self._destination_within_fence(target):
            self.counters["fence_dropped"] += 1
            return M.MAV_RESULT_FAILED  # the same refusal, answered (DO_REPOSITION)
        if p[0] > 0 and math.isfinite(p[0]):
            self.flight.speed[self.index] = min(p[0], 20.0)
        self.proc = None
        self.flight.go_to(self.index, target)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_message_interval(self, p, frame, msg) -> int:
        if not all(math.isfinite(v) for v in p[:2]):
            return M.MAV_RESULT_DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in self._GENERATORS:
            return M.MAV_RESULT_FAILED
        if interval_us < 0:
            interval_s = 0.0
        elif interval_us == 0:
            interval_s = 1.0 if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT else 0.0
        else:
            interval_s = interval_us * 1e-6
        self._set_stream(msg_id, interval_s, self.now_s)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, p, frame, msg) -> int:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        msg_id = int(p[0])
        if msg_id not in self._GENERATORS:
            return M.MAV_RESULT_FAILED
        s = self.streams.get(msg_id)
        # ArduPilot keeps whole milliseconds and reports interval_ms * 1000 (so a 5 Hz stream
        # reads back as 200000 us, not a float-truncated 199999)
        interval_us = round(s.interval_s * 1e3) * 1000 if s is not None and s.interval_s > 0 else -1
        self.outbox.append(M.MAVLink_message_interval_message(msg_id, interval_us))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p, frame, msg) -> int:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        gen = self._GENERATORS.get(int(p[0]))
        if gen is None:
            return M.MAV_RESULT_FAILED
        out = gen(self)
        if out is None:
            return M.MAV_RESULT_FAILED  # e.g. HOME_POSITION before home is set
        self._pending_after_ack.append(out)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_autopilot_capabilities(self, p, frame, msg) -> int:
        self._pending_after_ack.append(self._msg_autopilot_version())
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, p, frame, msg) -> int:
        out = self._msg_home_position()
        if out is None:
            return M.MAV_RESULT_FAILED
        self._pending_after_ack.append(out)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ modes and arming
    def set_mode(self, mode: int) -> bool:
        """Change flight mode as ArduCopter would; returns False when refused."""
        try:
            mode = int(CopterMode(mode))
        except ValueError:
            return False
        if self.crashed:
            return False
        if mode == self.mode:
            # Copter::set_mode() returns at once for the current mode: a GCS that repeats
            # its mode command (MAVProxy's `repeat`, QGC's retries) must not restart the
            # take-off, the RTL or the guided target in progress.
            return True
        if self.armed and not self.gps_ok and mode in self.profile.modes_needing_position:
            return False
        if mode == CopterMode.AUTO and self.armed:
            if not self.mission:
                self.statustext(M.MAV_SEVERITY_WARNING, "AUTO: no mission")
                return False
            first = self.mission[self.mission_current - 1] if self.mission_current else self.mission[0]
            if self.landed and first.command != M.MAV_CMD_NAV_TAKEOFF:
                self.statustext(M.MAV_SEVERITY_WARNING, "Auto: Missing Takeoff Cmd")
                return False
        previous = self.mode
        self.mode = mode
        if mode != previous:
            self.statustext(M.MAV_SEVERITY_INFO, f"Mode {CopterMode(mode).name}")
        self._enter_mode(mode)
        return True

    def _enter_mode(self, mode: int) -> None:
        i = self.index
        self.proc = None
        self._velocity_until_s = math.inf
        if not self.armed or self.landed:
            if mode == CopterMode.AUTO and self.armed and self.mission:
                self.proc = "auto"
                self._start_mission_item()
            return
        if mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE, CopterMode.STABILIZE,
                    CopterMode.ALT_HOLD):
            self.flight.hold(i)
        elif mode == CopterMode.RTL:
            self.proc = "rtl"
            self._rtl_stage = ""
            self._rtl_next_stage()
        elif mode == CopterMode.LAND:
            self.proc = "land"
            self._land_here()
        elif mode == CopterMode.AUTO:
            self.proc = "auto"
            if not 1 <= self.mission_current <= len(self.mission):
                self.mission_current = 1
            self._start_mission_item()

    def arm(self, *, force: bool = False) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        if self.crashed:
            return M.MAV_RESULT_FAILED
        if not force:
            # AP_Arming::arm(): every failing pre-arm check, then the arm checks, each told
            # as "Arm: <reason>"; the GCS gets MAV_RESULT_FAILED
            failures = self._run_prearm_checks()
            if not failures and self.mode not in self.profile.modes_allowing_arming:
                failures = [f"{self.profile.mode_name(self.mode)} mode not armable"]
            if failures:
                for reason in failures:
                    self.statustext(M.MAV_SEVERITY_CRITICAL, f"Arm: {reason}")
                return M.MAV_RESULT_FAILED
        self.armed = True
        self.landed = True
        self._armed_landed_since_s = self.now_s
        self.statustext(M.MAV_SEVERITY_INFO, "Arming motors")
        if self.mode == CopterMode.AUTO and self.mission:
            self.proc = "auto"
            self._start_mission_item()
        return M.MAV_RESULT_ACCEPTED

    def _prearm_failure(self) -> str | None:
        """The first failing pre-arm check (None: all pass)."""
        failures = self.prearm_checks()
        return failures[0] if failures else None

    def prearm_checks(self) -> list[str]:
        """ArduCopter's failing pre-arm checks now, in its order, without the "PreArm: "
        prefix (AP_Arming_Copter::run_pre_arm_checks and AP_Arming::pre_arm_checks, the
        checks an emulated vehicle can fail). Empty when armed."""
        if self.armed:
            return []
        b, now = self.boot, self.now_s
        p = self.params
        out: list[str] = []
        needs_position = self.mode in self.profile.modes_needing_position
        fence_needs_position = bool(p["FENCE_ENABLE"]) and bool(int(p["FENCE_TYPE"]) & 0b110)
        all_checks = int(p["ARMING_CHECK"]) != 0
        if all_checks and self.gcs_failsafe:
            out.append("GCS failsafe on")
        if self.mode not in _MANUAL_THROTTLE_MODES and not b.ekf_started(now):
            out.append("Need Alt Estimate")  # alt_checks(): always run
        if all_checks and now < b.gyros_s:
            out.append("Gyros inconsistent")  # ins_checks(): consistent for 10 s in a row
        # gps_checks(): the GPS itself when the mode needs a position, then the mandatory
        # position checks (run even with ARMING_CHECK=0)
        gps_failed = False
        if all_checks and needs_position:
            if not self.gps_fix:
                out.append("GPS 1: Bad fix")
                gps_failed = True
            elif not self.home_set:
                out.append("AHRS: waiting for home")
                gps_failed = True
        if not gps_failed and not self.gps_ok:
            if needs_position:
                out.append("Need Position Estimate")
            elif fence_needs_position:
                out.append("Fence enabled, need position estimate")
        if all_checks:
            out.extend(f"Battery 1 {r}" for r in self._battery_arming_failures())
            if self.battery_failsafed:
                out.append("Battery failsafe")  # AP_Arming_Copter::board_voltage_checks()
            if p["FENCE_ENABLE"] and self._fence_breach() is not None:
                out.append("Vehicle outside fence")
        return out

    def _battery_arming_failures(self) -> list[str]:
        """AP_BattMonitor_Backend::arming_checks(): the first reason only."""
        p = self.params
        v = self.battery_voltage_v
        remaining_mah = p["BATT_CAPACITY"] - self.battery_used_mah
        low_v, low_c, crit_v, crit_c = self._battery_thresholds(v, remaining_mah)
        for failed, reason in (
            (p["BATT_ARM_VOLT"] > 0 and v < p["BATT_ARM_VOLT"], "below minimum arming voltage"),
            (p["BATT_ARM_MAH"] > 0 and remaining_mah < p["BATT_ARM_MAH"], "below minimum arming capacity"),
            (low_v, "low voltage failsafe"),
            (low_c, "low capacity failsafe"),
            (crit_v, "critical voltage failsafe"),
            (crit_c, "critical capacity failsafe"),
        ):
            if failed:
                return [reason]
        return []

    def _run_prearm_checks(self) -> list[str]:
        """Run the checks as AP_Arming::pre_arm_checks() does: the pre-arm bit of SYS_STATUS
        follows, and a pass turning into a failure is reported at the next display."""
        failures = self.prearm_checks()
        ok = not failures
        if not ok and self._last_prearm_result:
            self._prearm_report_now = True
        self._last_prearm_result = ok
        self.prearm_ok = ok
        self.prearm_failures = failures
        return failures

    def _prearm_update(self, now_s: float) -> None:
        """AP_Arming::update() at 1 Hz: run the checks and, every PREARM_DISPLAY_PERIOD_S
        while disarmed (or 4 s after they start failing), send each failure as "PreArm: ..."."""
        since_ms = round((now_s - self._last_prearm_display_s) * 1000.0)  # ArduPilot's whole ms
        display = ((self._prearm_report_now and since_ms > _PREARM_IMMEDIATE_S * 1000)
                   or since_ms > PREARM_DISPLAY_PERIOD_S * 1000)
        if display:
            self._prearm_report_now = False
            self._last_prearm_display_s = now_s
        failures = self._run_prearm_checks()
        if display:
            for reason in failures:
                self.statustext(M.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")

    def disarm(self, *, force: bool = False) -> int:
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return M.MAV_RESULT_FAILED
        self._disarm()
        if not self.landed:  # forced disarm in flight: motors stop, the vehicle falls
            self.flight.fall(self.index)
            self.proc = None
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self._armed_landed_since_s = None
        self.proc = None if self.landed else self.proc
        self.statustext(M.MAV_SEVERITY_INFO, "Disarming motors")

    def _touchdown(self) -> None:
        i = self.index
        was_falling = self.flight.mode[i] == 3
        self.flight.stop(i)
        self.landed = True
        self.proc = None
        if was_falling:
            self.crashed = True
            self.statustext(M.MAV_SEVERITY_EMERGENCY, "Crash: vehicle hit the ground")
        if self.armed:
            self.statustext(M.MAV_SEVERITY_INFO, "Landed")
            self._disarm()

    def _boot_step(self, now_s: float) -> None:
        """GPS fix, then HOME (the EKF origin), then the EKF using GPS (mavlink_sim.boot)."""
        b = self.boot
        if not self.gps_fix and now_s >= b.gps_fix_s:
            self.gps_fix = True
        new_home = not self.home_set and now_s >= b.home_s
        if new_home:
            self.home_set = True
            self.statustext(M.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
        if now_s >= b.ekf_s:
            self.gps_ok = True
            self.statustext(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        if new_home:
            home = self._msg_home_position()
            if home is not None:
                self.outbox.append(home)

    # ------------------------------------------------------------------ procedures
    def _takeoff_to(self, target: tuple[float, float, float]) -> None:
        self.landed = False
        self._armed_landed_since_s = None
        self.proc = "takeoff"
        self.flight.go_to(self.index, target)

    def _land_here(self) -> None:
        i = self.index
        x, y, _ = self.flight.stopping_point(i)
        self._land_xy = (x, y)
        self.flight.go_to(i, (x, y, self.flight.pos[i, 2]))
        self._landing_descent = False

    def _run_procedure(self, now_s: float) -> None:
        proc = self.proc
        i = self.index
        fl = self.flight
        if proc == "takeoff":
            if fl.at_target(i):
                self.proc = None
        elif proc == "land":
            self._land_step()
        elif proc == "rtl":
            self._rtl_step(now_s)
        elif proc == "auto":
            self._auto_step(now_s)

    def _rtl_step(self, now_s: float) -> None:
        """One tick of RTL (the mode, or a mission's RETURN_TO_LAUNCH item): climb and fly
        home, loiter there, then land."""
        if self._rtl_stage == "land":
            self._land_step()
        elif self._rtl_stage == "loiter":
            if now_s >= self._stage_until_s:
                self._rtl_next_stage()
        elif self.flight.at_target(self.index):
            self._rtl_next_stage()

    def _land_step(self) -> None:
        i = self.index
        fl = self.flight
        if not self._landing_descent:
            h = fl.horizontal_speed(i)
            if h < 0.1:
                self._landing_descent = True
            else:
                return
        z = fl.pos[i, 2]
        rate = self.params["LAND_SPEED"] / 100.0 if z < 10.0 else self.params["WPNAV_SPEED_DN"] / 100.0
        fl.set_velocity(i, (0.0, 0.0, -rate))

    def _rtl_next_stage(self) -> None:
        i = self.index
        fl = self.flight
        x, y, z = self.position_enu_m
        hx, hy, hz = self.home_enu_m
        stage = self._rtl_stage
        if stage == "":
            self._rtl_stage = "climb"
            self._rtl_alt_m = hz + self.rtl_return_alt_m()
            fl.go_to(i, (x, y, self._rtl_alt_m))
        elif stage == "climb":
            self._rtl_stage = "return"
            fl.go_to(i, (hx, hy, self._rtl_alt_m))
        elif stage == "return":
            self._rtl_stage = "loiter"
            self._stage_until_s = self.now_s + self.params["RTL_LOIT_TIME"] / 1000.0
        elif stage == "loiter":
            self._rtl_stage = "land"
            self._land_here()

    def rtl_return_alt_m(self) -> float:
        """ModeRTL::compute_return_target(): the altitude above home RTL returns at from
        here: RTL_ALT (at least 2 m, and RTL_CLIMB_MIN above the present altitude), capped
        near home to RTL_CONE_SLOPE x the distance home (a slope below 0.5 is off), under
        the altitude fence's margin, and never below the present altitude."""
        p = self.params
        x, y, z = self.position_enu_m
        hx, hy, hz = self.home_enu_m
        alt = z - hz
        min_alt = max(_RTL_ALT_MIN_M, alt + max(0.0, p["RTL_CLIMB_MIN"] / 100.0))
        target = max(0.0, p["RTL_ALT"] / 100.0, min_alt)
        slope = p["RTL_CONE_SLOPE"]
        if slope >= _RTL_MIN_CONE_SLOPE:
            target = min(target, max(math.hypot(x - hx, y - hy) * slope, min_alt))
        if p["FENCE_ENABLE"] and int(p["FENCE_TYPE"]) & 1:
            target = min(target, p["FENCE_ALT_MAX"] - _FENCE_MARGIN_M)
        return max(target, alt)

    def _start_mission_item(self) -> None:
        """Begin executing mission item ``mission_current``."""
        i = self.index
        fl = self.flight
        self._mission_wait_until_s = None
        while 1 <= self.mission_current <= len(self.mission):
            it = self.mission[self.mission_current - 1]
            if it.command in _MISSION_DO:
                if it.command == M.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                    fl.speed[i] = min(it.param2, 20.0)
                self.mission_current += 1
                continue
            break
        else:
            self.proc = None  # mission complete: hold at the last point (ArduCopter's AUTO)
            if not self.landed:
                fl.hold(i)
            return
        self.outbox.append(self._msg_mission_current())
        x, y, z = self.position_enu_m
        if it.command == M.MAV_CMD_NAV_TAKEOFF:
            alt = self._item_alt(it)
            if self.landed and self.armed:
                self._takeoff_to((x, y, alt))
                self.proc = "auto"
            else:
                fl.go_to(i, (x, y, max(z, alt)))
        elif it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
            fl.go_to(i, self._item_target(it))
        elif it.command == M.MAV_CMD_NAV_LAND:
            if it.x or it.y:
                tx, ty, _ = self._item_target(it)
                fl.go_to(i, (tx, ty, z))
                self._land_xy = (tx, ty)
                self._landing_descent = False
            else:
                self._land_here()
        elif it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._rtl_stage = ""
            self._rtl_next_stage()

    def _item_alt(self, it: MissionItem) -> float:
        if it.frame in _ABSOLUTE_FRAMES:
            return it.z - float(self.world.homes_geo[self.index][2]) + self.home_enu_m[2]
        return it.z + self.home_enu_m[2]

    def _item_target(self, it: MissionItem) -> tuple[float, float, float]:
        x, y, _ = self.position_enu_m
        alt = self._item_alt(it)
        if it.x == 0 and it.y == 0:
            return x, y, alt
        lat, lon = wire.from_deg_e7(it.x), wire.from_deg_e7(it.y)
        ex, ny, _ = self.world.to_local(lat, lon, float(self.world.frame.origin.alt_amsl_m))
        return ex, ny, alt

    def _auto_step(self, now_s: float) -> None:
        if not 1 <= self.mission_current <= len(self.mission):
            return
        i = self.index
        fl = self.flight
        it = self.mission[self.mission_current - 1]
        seq = self.mission_current
        if it.command == M.MAV_CMD_NAV_LAND:
            self._land_step()
            return
        if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._rtl_step(now_s)
            return
        if self._mission_wait_until_s is None:
            radius = self.params["WPNAV_RADIUS"] / 100.0 if it.command == M.MAV_CMD_NAV_WAYPOINT else 0.0
            if it.command == M.MAV_CMD_NAV_TAKEOFF:
                radius = 0.0
            if not fl.at_target(i, radius) and fl.mode[i] == POSITION:
                return
            if self._mission_reached_sent != seq:
                self._mission_reached_sent = seq
                self.outbox.append(M.MAVLink_mission_item_reached_message(seq))
            hold = it.param1 if it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME) else 0.0
            self._mission_wait_until_s = now_s + max(0.0, hold)
        if now_s >= self._mission_wait_until_s:
            self.mission_current += 1
            if self.mission_current > len(self.mission):
                self.mission_current = len(self.mission)
                self._mission_wait_until_s = math.inf  # complete: hold here in AUTO
                self.outbox.append(self._msg_mission_current())
                return
            self._start_mission_item()

    # ------------------------------------------------------------------ housekeeping
    def _housekeeping(self, now_s: float) -> None:
        dt = now_s - self._last_housekeeping_s
        self._last_housekeeping_s = now_s
        i = self.index
        fl = self.flight
        if self.armed and not self.landed:
            speed = fl.horizontal_speed(i)
            current = self.params["SIM_BATT_HOVER_A"] * (1.0 + 0.04 * speed)
        elif self.armed:
            current = _BATT_IDLE_A
        else:
            current = _BATT_ALIVE_A
        self.battery_current_a = current
        drain = self.params["SIM_BATT_DRAIN"]  # charge used x this; the current reads true
        self.battery_used_mah += current * drain * dt * 1000.0 / 3600.0
        self.battery_used_wh += current * drain * self.battery_voltage_v * dt / 3600.0
        if self.armed:
            self._battery_failsafe(now_s)  # AP_BattMonitor::check_failsafes(): armed only
        else:
            self._batt_low_since_s = self._batt_crit_since_s = None
        if now_s + 1e-9 >= self._next_prearm_s:
            self._next_prearm_s += 1.0
            if self._next_prearm_s <= now_s:
                self._next_prearm_s = math.floor(now_s) + 1.0
            self._prearm_update(now_s)
        self._gcs_failsafe(now_s)
        self.upload_watchdog(now_s)
        if self.params["FENCE_ENABLE"] and self.armed and not self.landed:
            breach = self._fence_breach()
            if breach is not None and not self.fence_breached:
                self.fence_breached = True
                self.statustext(M.MAV_SEVERITY_CRITICAL, f"Fence Breached: {breach}")
                if self.params["FENCE_ACTION"]:
                    self.set_mode(CopterMode.RTL)
            elif breach is None and self.fence_breached:
                self.fence_breached = False
        if self.armed and self.landed and self.proc is None and self.params["DISARM_DELAY"] > 0:
            since = self._armed_landed_since_s
            if since is not None and now_s - since >= self.params["DISARM_DELAY"]:
                self.statustext(M.MAV_SEVERITY_INFO, "Auto disarm: not flying")
                self._disarm()

    @property
    def battery_remaining(self) -> float:
        """Remaining charge, fraction 0..1."""
        cap = self.params["BATT_CAPACITY"]
        return max(0.0, 1.0 - self.battery_used_mah / cap)

    @property
    def battery_voltage_v(self) -> float:
        """The 4S pack's voltage under the present load (what the power module reads)."""
        ocv = _CELLS * float(np.interp(self.battery_remaining, _OCV_FRAC, _OCV_CELL_V))
        return max(0.0, ocv - _PACK_OHM * self.battery_current_a)

    def _battery_thresholds(self, volts: float, remaining_mah: float) -> tuple[bool, bool, bool, bool]:
        """AP_BattMonitor_Backend::check_failsafe_types(): low voltage, low capacity,
        critical voltage, critical capacity (a threshold of 0 is off)."""
        p = self.params
        return (p["BATT_LOW_VOLT"] > 0 and volts < p["BATT_LOW_VOLT"],
                p["BATT_LOW_MAH"] > 0 and remaining_mah < p["BATT_LOW_MAH"],
                p["BATT_CRT_VOLT"] > 0 and volts < p["BATT_CRT_VOLT"],
                p["BATT_CRT_MAH"] > 0 and remaining_mah < p["BATT_CRT_MAH"])

    def _battery_failsafe(self, now_s: float) -> None:
        """AP_BattMonitor_Backend::update_failsafes() and AP_BattMonitor::check_failsafes():
        a voltage below a threshold for BATT_LOW_TIMER seconds (0: never), or remaining
        capacity below one at once, raises the failsafe (low, then critical, never back)."""
        p = self.params
        v = self.battery_voltage_v
        remaining_mah = p["BATT_CAPACITY"] - self.battery_used_mah
        low_v, low_c, crit_v, crit_c = self._battery_thresholds(v, remaining_mah)
        timer = p["BATT_LOW_TIMER"]
        if not crit_v:
            self._batt_crit_since_s = None
        elif self._batt_crit_since_s is None:
            self._batt_crit_since_s = now_s
        if not low_v:
            self._batt_low_since_s = None
        elif self._batt_low_since_s is None:
            self._batt_low_since_s = now_s
        level = 0
        if (crit_v and timer > 0 and now_s - self._batt_crit_since_s > timer) or crit_c:
            level = 2
        elif (low_v and timer > 0 and now_s - self._batt_low_since_s > timer) or low_c:
            level = 1
        if level <= self.battery_fs:
            return
        self.battery_fs = level
        self.battery_failsafed = True
        kind = "critical" if level == 2 else "low"
        self.statustext(M.MAV_SEVERITY_WARNING,
                        f"Battery 1 is {kind} {v:.2f}V used {self.battery_used_mah:.0f} mAh")
        action = int(p["BATT_FS_CRT_ACT"] if level == 2 else p["BATT_FS_LOW_ACT"])
        # Copter::handle_battery_failsafe(): landed disarms; otherwise announce and act
        if self.landed:
            self.statustext(M.MAV_SEVERITY_WARNING, "Battery Failsafe - Disarming")
            self._disarm()
            return
        self.statustext(M.MAV_SEVERITY_WARNING, "Battery Failsafe")
        self._failsafe_action(action, battery=True)

    def _gcs_failsafe(self, now_s: float) -> None:
        enable = int(self.params["FS_GCS_ENABLE"])
        last = self.last_gcs_heartbeat_s
        if enable == 0 or last is None or not self.armed or self.gcs_failsafe:
            return
        if now_s - last < self.params["FS_GCS_TIMEOUT"]:
            return
        self.gcs_failsafe = True
        self.statustext(M.MAV_SEVERITY_CRITICAL, "GCS Failsafe")
        if self.landed:
            self._disarm()
            return
        if enable == 2 and self.mode == CopterMode.AUTO:
            return  # continue the mission
        self._failsafe_action({1: 1, 2: 1, 3: 1, 4: 2, 5: 2, 6: 1, 7: 2}[enable], battery=False)

    def _failsafe_action(self, action: int, *, battery: bool) -> None:
        """action: battery (0 none, 1 land, 2 RTL, 3 SmartRTL/RTL, 4 SmartRTL/land, 5 terminate);
        GCS mapping is done by the caller as 1 RTL, 2 LAND."""
        if not self.armed or self.landed:
            return
        if battery:
            if action == 0:
                return
            if action == 5:
                self.disarm(force=True)
                return
            # 3 SmartRTL or RTL and 6 DO_LAND_START or RTL fly RTL; 4 SmartRTL or Land and
            # 7 Brake or Land land (no SmartRTL path nor landing sequence is emulated)
            mode = CopterMode.LAND if action in (1, 4, 7) else CopterMode.RTL
        else:
            mode = CopterMode.RTL if action == 1 else CopterMode.LAND
        if self.mode in (CopterMode.LAND,) or (self.mode == CopterMode.RTL and mode == CopterMode.RTL):
            return
        if not self.set_mode(mode):
            self.set_mode(CopterMode.LAND)

    def _destination_within_fence(self, target: tuple[float, float, float]) -> bool:
        """AC_Fence::check_destination_within_fence(): False for a point above the altitude
        fence or outside the circle, when the fence is enabled."""
        if not self.params["FENCE_ENABLE"]:
            return True
        ftype = int(self.params["FENCE_TYPE"])
        hx, hy, hz = self.home_enu_m
        if ftype & 1 and target[2] - hz > self.params["FENCE_ALT_MAX"]:
            return False
        return not (ftype & 2 and math.hypot(target[0] - hx, target[1] - hy) > self.params["FENCE_RADIUS"])

    def _fence_breach(self) -> str | None:
        ftype = int(self.params["FENCE_TYPE"])
        x, y, z = self.position_enu_m
        hx, hy, hz = self.home_enu_m
        if ftype & 1 and z - hz > self.params["FENCE_ALT_MAX"]:
            return "altitude"
        if ftype & 2 and math.hypot(x - hx, y - hy) > self.params["FENCE_RADIUS"]:
            return "circle"
        return None

    # ------------------------------------------------------------------ streams
    def _set_stream(self, msg_id: int, interval_s: float, now_s: float) -> None:
        if interval_s <= 0:
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                interval_s = 1.0  # HEARTBEAT cannot be switched off
            else:
                self.streams.pop(msg_id, None)
                return
        # tick-aligned schedule: every vehicle with the same rate reports on the same ticks
        # (so the swarm shares one geodetic conversion), the first report promptly
        first = math.ceil(now_s / interval_s - 1e-9) * interval_s
        self.streams[msg_id] = _Stream(interval_s, first)
        self._streams_due_s = min(self._streams_due_s, first)

    def _set_co2_stream(self, now_s: float) -> None:
        hz = self.params["SIM_CO2_HZ"]
        self._set_stream(-1, 1.0 / hz if hz > 0 else 0.0, now_s)

    _streams_due_s = -math.inf  # no stream is due before this (instances set their own)

    def _emit_streams(self, now_s: float) -> None:
        if self._pending_after_ack:
            self.outbox.extend(self._pending_after_ack)
            self._pending_after_ack.clear()
        eps = 1e-9
        if now_s + eps < self._streams_due_s:
            return  # most ticks: nothing due (streams run at a few Hz, ticks at 50)
        due = math.inf
        for msg_id, s in self.streams.items():
            if now_s + eps >= s.next_s:
                s.next_s += s.interval_s
                if s.next_s <= now_s + eps:  # fell behind (rate above the tick rate)
                    s.next_s = math.ceil(now_s / s.interval_s + eps) * s.interval_s
                    if s.next_s <= now_s + eps:
                        s.next_s += s.interval_s
                out = self._GENERATORS[msg_id](self) if msg_id >= 0 else self._msg_co2()
                if out is not None:
                    self.outbox.append(out)
            if s.next_s < due:
                due = s.next_s
        self._streams_due_s = due

    # -- message builders
    def _base_mode(self) -> int:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (CopterMode.GUIDED, CopterMode.AUTO, CopterMode.RTL, CopterMode.LOITER,
                         CopterMode.LAND, CopterMode.BRAKE):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode == CopterMode.AUTO:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def system_status(self) -> int:
        # GCS_MAVLINK_Copter::vehicle_system_status(): any failsafe (battery included) is
        # CRITICAL; the emulator adds EMERGENCY for a crash
        if self.crashed:
            return M.MAV_STATE_EMERGENCY
        if self.gcs_failsafe or self.battery_fs or self.fence_breached:
            return M.MAV_STATE_CRITICAL
        if self.armed:
            return M.MAV_STATE_ACTIVE
        return M.MAV_STATE_STANDBY

    def _msg_heartbeat(self):
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, self._base_mode(), self.mode,
            self.system_status(), 3,
        )

    co2_sensor = None
    """A :class:`mavlink_sim.sensor.Sba5Sensor` (issue 15: warm-up, zeroing, lag, noise, and
    the CO2_STATE it sends), or None: the ideal sensor."""

    def _msg_co2(self):
        if self.co2_sensor is not None:  # the SBA-5 model sends its state, texts and reading
            self.co2_sensor.failed = self.co2_failed or not self.params["SIM_CO2_ENABLE"]
            self.outbox.extend(self.co2_sensor.messages(self.now_s, self.time_boot_ms,
                                                        self.world.co2_ppm(self.index, None)))
            return None
        if self.co2_failed or not self.params["SIM_CO2_ENABLE"]:
            return None
        noise = self.params["SIM_CO2_NOISE"]
        ppm = self.world.co2_ppm(self.index, self.rng if noise == 0 else None)
        if noise > 0:
            ppm += float(self.rng.normal(0.0, noise))
        return wire.co2_message(self.time_boot_ms, ppm)

    def _msg_global_position_int(self):
        if not self.gps_fix:
            return None  # (ArduCopter sends zeros then; the EKF falls back on the GPS fix)
        lat, lon, alt = self.world.geodetic(self.index)
        v = self.flight.vel[self.index]
        hdg = int(round(math.degrees(self.yaw_rad) * 100)) % 36000
        rel = self.flight.pos[self.index, 2] - self.home_enu_m[2]
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms, wire.deg_e7(lat), wire.deg_e7(lon), int(round(alt * 1000)),
            int(round(rel * 1000)), int(round(v[1] * 100)), int(round(v[0] * 100)),
            int(round(-v[2] * 100)), hdg,
        )

    def _msg_local_position_ned(self):
        if not self.home_set:
            return None  # no EKF origin yet
        p, v = self.flight.pos[self.index], self.flight.vel[self.index]
        h = self.world.homes[self.index]
        return M.MAVLink_local_position_ned_message(
            self.time_boot_ms, p[1] - h[1], p[0] - h[0], -(p[2] - h[2]), v[1], v[0], -v[2]
        )

    def _msg_attitude(self):
        yaw = self.yaw_rad if self.yaw_rad <= math.pi else self.yaw_rad - 2 * math.pi
        return M.MAVLink_attitude_message(self.time_boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def _msg_vfr_hud(self):
        v = self.flight.vel[self.index]
        speed = math.hypot(v[0], v[1])
        alt = float(self.world.homes_geo[self.index][2]) + float(self.flight.pos[self.index, 2])
        throttle = 0 if not self.armed else (15 if self.landed else 50)
        heading = int(round(math.degrees(self.yaw_rad))) % 360
        return M.MAVLink_vfr_hud_message(speed, speed, heading, throttle, alt, float(v[2]))

    def _msg_gps_raw_int(self):
        v = self.flight.vel[self.index]
        speed = math.hypot(v[0], v[1])
        fix, sats = self.boot.gps_fix_type(self.now_s), self.boot.satellites(self.now_s)
        if self.gps_fix:
            lat, lon, alt = self.world.geodetic(self.index)
        else:
            lat = lon = alt = 0.0
        cog = int(round(math.degrees(math.atan2(v[0], v[1])) * 100)) % 36000 if speed > 0.2 else 0
        return M.MAVLink_gps_raw_int_message(
            int(self.now_s * 1e6), fix, wire.deg_e7(lat), wire.deg_e7(lon), int(round(alt * 1000)),
            80, 120, int(round(speed * 100)), cog, sats,
        )

    def _msg_sys_status(self):
        health = _SENSORS
        if not self.gps_fix:
            health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        if not self.boot.ekf_started(self.now_s):
            health &= ~M.MAV_SYS_STATUS_AHRS
        if self.battery_failsafed:
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY  # healthy() && !has_failsafed()
        enabled = _SENSORS if self.armed else _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        present = _SENSORS
        # GCS::update_sensor_status_flags(): the pre-arm bit is present always, enabled when
        # ARMING_CHECK is not 0, healthy while armed or while the 1 Hz checks pass
        present |= M.MAV_SYS_STATUS_PREARM_CHECK
        if int(self.params["ARMING_CHECK"]):
            enabled |= M.MAV_SYS_STATUS_PREARM_CHECK
        if self.armed or self.prearm_ok:
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        # the geofence bits as AC_Fence::sys_status_*(): present when a fence type is
        # configured (circle, altitude), enabled when FENCE_ENABLE and not report-only, and
        # healthy unless breached (a GCS such as MAVProxy reads a clear bit as "fence breach")
        if int(self.params["FENCE_TYPE"]) & 0b1011:
            present |= M.MAV_SYS_STATUS_GEOFENCE
            if self.params["FENCE_ENABLE"] and self.params["FENCE_ACTION"]:
                enabled |= M.MAV_SYS_STATUS_GEOFENCE
            if not self.fence_breached:
                health |= M.MAV_SYS_STATUS_GEOFENCE
        else:
            health |= M.MAV_SYS_STATUS_GEOFENCE
        return M.MAVLink_sys_status_message(
            present, enabled, health, 200, int(self.battery_voltage_v * 1000),
            int(self.battery_current_a * 100), int(round(self.battery_remaining * 100)),
            0, 0, 0, 0, 0, 0,
        )

    def _msg_battery_status(self):
        remaining = self.battery_remaining
        current = self.battery_current_a
        cap_mah = self.params["BATT_CAPACITY"]
        time_left = int(cap_mah * remaining / 1000.0 / current * 3600) if current > 0 else 0
        # GCS_MAVLINK::send_battery_status(): an analog monitor has no cell voltages, so the
        # pack's voltage goes in the first cell and the rest say "no cell" (UINT16_MAX)
        voltages = [min(int(self.battery_voltage_v * 1000), 0xFFFE)] + [0xFFFF] * 9
        state = (M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW,
                 M.MAV_BATTERY_CHARGE_STATE_CRITICAL)[self.battery_fs]
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, 0x7FFF, voltages,
            int(current * 100), int(self.battery_used_mah), int(self.battery_used_wh * 36),
            int(round(remaining * 100)), time_left, state, [0, 0, 0, 0], 0, 0,
        )

    def _msg_extended_sys_state(self):
        if self.landed:
            state = _ON_GROUND
        elif self.proc == "takeoff":
            state = _TAKEOFF
        elif self.proc == "land" or self._rtl_stage == "land" and self.proc in ("rtl", "auto"):
            state = _LANDING
        else:
            state = _IN_AIR
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, state)

    def _msg_home_position(self):
        if not self.home_set:
            return None
        lat, lon, alt = self.world.homes_geo[self.index]
        return M.MAVLink_home_position_message(
            wire.deg_e7(lat), wire.deg_e7(lon), int(round(alt * 1000)), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.now_s * 1e6),
        )

    def _msg_system_time(self):
        return M.MAVLink_system_time_message(int((self.boot_unix_s + self.now_s) * 1e6), self.time_boot_ms)

    def _msg_mission_current(self):
        # As ArduPilot's send_mission_current(): total excludes home (so seq == total on the
        # last item), a completed mission stays COMPLETE after AUTO is left (ModeAuto::exit
        # only stops a running mission), and mission_mode is 1 while the mode flies the mission.
        total = len(self.mission)
        if not self.mission:
            state = M.MISSION_STATE_NO_MISSION
        elif self._mission_wait_until_s == math.inf:
            state = M.MISSION_STATE_COMPLETE
        elif self.mode == CopterMode.AUTO and self.proc == "auto":
            state = M.MISSION_STATE_ACTIVE
        else:
            state = M.MISSION_STATE_NOT_STARTED
        mission_mode = 1 if self.mode == CopterMode.AUTO else 0
        return M.MAVLink_mission_current_message(self.mission_current, total, state, mission_mode)

    def _msg_ekf_status_report(self):
        # ArduCopter's EKF3 flags as a GCS sees them converge (mavlink_sim.boot): 0x0400
        # uninitialised, 0x00A7 constant-position mode, 0x033F once GPS is used. MAVSDK
        # asks for this message when a client calls Telemetry.set_rate_health().
        t = self.now_s
        flags = self.boot.ekf_flags(t)
        var = self.boot.ekf_variance(t)
        return M.MAVLink_ekf_status_report_message(flags, var, var, var, 0.02, 0.0, 0.0)

    def _msg_autopilot_version(self):
        return M.MAVLink_autopilot_version_message(
            self.profile.capabilities, self.profile.flight_sw_version, 0, 0, 0,
            b"\0" * 8, b"\0" * 8, b"\0" * 8, 0x1209, 0x5740, self.sysid, b"\0" * 18,
        )

    _GENERATORS: dict[int, Callable[[Vehicle], object]] = {
        M.MAVLINK_MSG_ID_HEARTBEAT: _msg_heartbeat,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _msg_global_position_int,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _msg_local_position_ned,
        M.MAVLINK_MSG_ID_ATTITUDE: _msg_attitude,
        M.MAVLINK_MSG_ID_VFR_HUD: _msg_vfr_hud,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: _msg_gps_raw_int,
        M.MAVLINK_MSG_ID_SYS_STATUS: _msg_sys_status,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: _msg_battery_status,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _msg_extended_sys_state,
        M.MAVLINK_MSG_ID_HOME_POSITION: _msg_home_position,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: _msg_system_time,
        M.MAVLINK_MSG_ID_MISSION_CURRENT: _msg_mission_current,
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _msg_autopilot_version,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _msg_ekf_status_report,
    }

    _COMMANDS = {
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        M.MAV_CMD_NAV_LAND: _cmd_land,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_MISSION_START: _cmd_mission_start,
        M.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
        M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_autopilot_capabilities,
        M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    }

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "RC_CHANNELS_OVERRIDE": _on_rc_override,
        "MANUAL_CONTROL": _on_rc_override,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_set_position_target_global_int,
        "SET_POSITION_TARGET_LOCAL_NED": _on_set_position_target_local_ned,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item_int,
        "MISSION_ITEM": _on_mission_item,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_REQUEST_INT": _on_mission_request_int,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "MISSION_SET_CURRENT": _on_mission_set_current,
        "MISSION_ACK": _on_mission_ack,
    }

    # -- frames
    def _global_to_local(self, lat: float, lon: float, alt: float, frame: int) -> tuple[float, float, float]:
        ground = float(self.world.frame.origin.alt_amsl_m)
        x, y, _ = self.world.to_local(lat, lon, ground)
        if frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL):
            z = alt - ground
        else:
            z = alt + self.home_enu_m[2]
        return x, y, z

    def upload_watchdog(self, now_s: float) -> None:
        """Re-request a mission item the client has not sent; give up after a while."""
        up = self._upload
        if up is None or now_s - up.last_request_s < _UPLOAD_RETRY_S:
            return
        up.retries += 1
        if up.retries > _UPLOAD_RETRIES:
            self._upload = None
            self._mission_ack(up.partner, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        self._request_next_item()


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def _item_fields(it: MissionItem) -> dict:
    return {name: getattr(it, name) for name in MissionItem.__dataclass_fields__}
