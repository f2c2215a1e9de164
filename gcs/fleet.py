"""The fleet: every vehicle the ground station hears, its state, its link, and commands.

Theory of operation
-------------------
Vehicles are discovered by HEARTBEAT (an autopilot, component 1). Each gets a
:class:`VehicleState` that telemetry keeps current (mode, armed, position, home, battery,
GPS, last CO2 reading) and a :class:`LinkMonitor`, the pure link-state machine::

    CONNECTED --(nothing heard for stale_s)--> STALE --(nothing heard for lost_s)--> LOST
        ^                                                                          |
        +------------------- a frame from the vehicle's autopilot ----------------+

Every accepted frame from the vehicle's autopilot component counts as "heard" (its
heartbeat, its position stream, an acknowledgement), as QGroundControl and MAVProxy judge
a link; frames from other components of the system (a companion computer) do not. Before
the watchdog declares a vehicle STALE or LOST it lets the links read what is already
waiting in their sockets (:meth:`Fleet.catch_up`), so a ground station that was itself
stalled by a busy machine judges its vehicles on what they sent, not on what it had not
yet read.

CO2 comes from whatever reads the sensor: the autopilot (an ArduPilot Lua script) or a
companion computer (component 191, ``locus co2-bridge``), which often reaches the ground
station over its own radio or Wi-Fi. A reading (``NAMED_VALUE_FLOAT "CO2"``), a sensor
state (``NAMED_VALUE_INT "CO2_STATE"``) and, from another route, a STATUSTEXT are taken
from any component of a known vehicle's system id on any link or address, except from
component 1 on a route that is not the vehicle's (a refused duplicate autopilot). Only the
vehicle's link and address is ever replied to. A reading is placed by its ``time_boot_ms``,
the autopilot's clock, among the autopilot's positions (:meth:`VehicleState.position_at`);
:func:`co2_not_ready` says why a vehicle's sensor keeps it from surveying.

Thresholds (2.5 s and 5 s by default) are measured on the injected clock, so they are
simulated seconds when the swarm is emulated at speed-up. A second autopilot claiming a
system id that is already live is refused loudly: it is logged as an error, counted in
``duplicates`` and its messages are ignored.

Commands go through :meth:`Fleet.command`: send, await the matching COMMAND_ACK with a
timeout, retry (incrementing ``confirmation``), optionally verify the effect (the mode
really changed), and return a :class:`CommandResult`. Fleet operations return one result
per vehicle. The 1 Hz GCS heartbeat runs in the same task group as everything else
(:meth:`Fleet.run`), so when the ground station stops, its heartbeat stops and the
vehicles' own failsafes react honestly.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from enum import Enum

from gcs.clock import Clock, wait_future
from gcs.link import Link
from gcs.thresholds import LOST_AFTER_S, STALE_AFTER_S
from locus_mavlink.ardupilot import ARDUCOPTER, FORCE_DISARM_MAGIC, CopterMode
from locus_mavlink.co2 import SensorState, co2_ppm, co2_state
from locus_mavlink.codec import COMPONENT_AUTOPILOT
from locus_mavlink.codec import mavlink as M
from locus_mavlink.units import deg_e7, from_deg_e7

__all__ = ["PREARM_CHECK_BIT", "CommandResult", "Fleet", "LinkMonitor", "LinkState", "VehicleState",
           "co2_not_ready", "co2_sensor_name"]

log = logging.getLogger("gcs.fleet")


class LinkState(str, Enum):
    CONNECTED = "CONNECTED"
    STALE = "STALE"
    LOST = "LOST"


class CommandResult(str, Enum):
    """What became of a command (MAV_RESULT values, plus the ground station's own)."""

    ACCEPTED = "ACCEPTED"
    TEMPORARILY_REJECTED = "TEMPORARILY_REJECTED"
    DENIED = "DENIED"
    UNSUPPORTED = "UNSUPPORTED"
    FAILED = "FAILED"
    IN_PROGRESS = "IN_PROGRESS"
    CANCELLED = "CANCELLED"
    TIMEOUT = "TIMEOUT"  # no acknowledgement after every retry
    NOT_VERIFIED = "NOT_VERIFIED"  # acknowledged, but the effect never showed
    NOT_CONNECTED = "NOT_CONNECTED"  # unknown or lost vehicle

    @property
    def ok(self) -> bool:
        return self is CommandResult.ACCEPTED


_MAV_RESULT = {
    M.MAV_RESULT_ACCEPTED: CommandResult.ACCEPTED,
    M.MAV_RESULT_TEMPORARILY_REJECTED: CommandResult.TEMPORARILY_REJECTED,
    M.MAV_RESULT_DENIED: CommandResult.DENIED,
    M.MAV_RESULT_UNSUPPORTED: CommandResult.UNSUPPORTED,
    M.MAV_RESULT_FAILED: CommandResult.FAILED,
    M.MAV_RESULT_IN_PROGRESS: CommandResult.IN_PROGRESS,
    6: CommandResult.CANCELLED,  # MAV_RESULT_CANCELLED (not in every pymavlink)
    M.MAV_RESULT_COMMAND_LONG_ONLY: CommandResult.UNSUPPORTED,
    M.MAV_RESULT_COMMAND_INT_ONLY: CommandResult.UNSUPPORTED,
}


def _report_crash(task: asyncio.Task) -> None:
    """A background task of the fleet that died of a bug says so (never silently)."""
    if not task.cancelled() and task.exception() is not None:
        log.error("%s failed", task.get_coro().__qualname__, exc_info=task.exception())


_TRY_AGAIN = frozenset({CommandResult.TIMEOUT, CommandResult.TEMPORARILY_REJECTED,
                        CommandResult.IN_PROGRESS, CommandResult.NOT_CONNECTED})


class LinkMonitor:
    """CONNECTED -> STALE -> LOST by heartbeat age (pure; time is passed in).

    Args:
        now_s: time of the first heartbeat.
        stale_s, lost_s: thresholds (lost_s > stale_s > 0).
    """

    def __init__(self, now_s: float, stale_s: float = STALE_AFTER_S, lost_s: float = LOST_AFTER_S):
        if not 0 < stale_s < lost_s:
            raise ValueError(f"need 0 < stale ({stale_s}) < lost ({lost_s})")
        self.stale_s = stale_s
        self.lost_s = lost_s
        self.last_heartbeat_s = now_s
        self.state = LinkState.CONNECTED

    def heartbeat(self, now_s: float) -> LinkState | None:
        """A heartbeat arrived; returns the new state if it changed."""
        self.last_heartbeat_s = now_s
        if self.state is not LinkState.CONNECTED:
            self.state = LinkState.CONNECTED
            return self.state
        return None

    def update(self, now_s: float) -> LinkState | None:
        """Re-evaluate at ``now_s``; returns the new state if it changed."""
        age = now_s - self.last_heartbeat_s
        new = LinkState.LOST if age >= self.lost_s else LinkState.STALE if age >= self.stale_s else (
            LinkState.CONNECTED)
        if new is not self.state and new is not LinkState.CONNECTED:
            self.state = new
            return new
        return None

    def age_s(self, now_s: float) -> float:
        return now_s - self.last_heartbeat_s


@dataclass
class VehicleState:
    """What the ground station knows about one vehicle (SI units)."""

    sysid: int
    link: Link
    peer: object
    monitor: LinkMonitor
    mode: int = -1
    armed: bool = False
    system_status: int = 0
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_amsl_m: float = math.nan
    alt_rel_m: float = math.nan
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    position_boot_ms: int = -1
    home: tuple[float, float, float] | None = None
    battery_pct: float = math.nan
    battery_v: float = math.nan
    gps_fix: int = 0
    satellites: int = 0
    co2_ppm: float = math.nan
    co2_boot_ms: int = -1
    co2_component: int = 0  # the component the latest reading came from (191: a companion)
    co2_sensor: SensorState | None = None  # its latest CO2_STATE (None: never told, as an ideal sensor)
    co2_sensor_s: float = math.nan  # clock time that state was last heard
    landed_state: int = 0
    params: dict[str, float] = field(default_factory=dict)
    positions: deque = field(default_factory=lambda: deque(maxlen=200))  # (boot_ms, lat, lon, rel)
    statustexts: deque = field(default_factory=lambda: deque(maxlen=50))
    # The autopilot's own pre-arm state (see gcs.readiness): SYS_STATUS's
    # MAV_SYS_STATUS_PREARM_CHECK bit, EKF_STATUS_REPORT.flags, and its "PreArm:" / "Arm:"
    # texts (text -> clock time last heard; cleared when the pre-arm bit turns healthy).
    prearm_reported: bool = False  # the bit is in onboard_control_sensors_present
    prearm_enabled: bool = False  # ... and enabled (ARMING_CHECK is not 0)
    prearm_healthy: bool = False  # ... and healthy: the checks pass (or it is armed)
    ekf_flags: int | None = None  # None until an EKF_STATUS_REPORT is heard
    autopilot_says: dict[str, float] = field(default_factory=dict)

    @property
    def link_state(self) -> LinkState:
        return self.monitor.state

    @property
    def mode_name(self) -> str:
        return ARDUCOPTER.mode_name(self.mode) if self.mode >= 0 else "-"

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat_deg) and self.gps_fix >= M.GPS_FIX_TYPE_3D_FIX

    def position_at(self, boot_ms: int) -> tuple[float, float, float] | None:
        """Where the vehicle was at ``boot_ms`` on its autopilot's clock (lat, lon, rel alt).

        Linear in time between the two reported positions (GLOBAL_POSITION_INT) that
        bracket ``boot_ms``. At the edges: after the newest position by at most
        ``EXTRAPOLATE_MS``, the newest position moved on by its reported velocity; later
        than that, the newest position as it is (no extrapolation further); before the
        oldest one kept, the oldest. Two bracketing positions more than ``INTERPOLATE_GAP_MS``
        apart (lost telemetry) give the nearer of the two. A clock that went back (the
        autopilot rebooted) never brackets. None when no position is known."""
        if not self.positions:
            return None
        ps = self.positions
        newest = ps[-1]
        if boot_ms >= newest[0]:
            dt_s = (boot_ms - newest[0]) / 1000.0
            if 0 < dt_s <= EXTRAPOLATE_MS / 1000.0 and self.position_boot_ms == newest[0]:
                vn, ve, vd = self.vel_ned_m_s
                lat = newest[1] + math.degrees(vn * dt_s / EARTH_RADIUS_M)
                lon = newest[2] + math.degrees(ve * dt_s / (EARTH_RADIUS_M * max(
                    math.cos(math.radians(newest[1])), 1e-6)))
                return lat, lon, newest[3] - vd * dt_s
            return newest[1], newest[2], newest[3]
        for k in range(len(ps) - 1, 0, -1):  # newest first: a reading is nearly always recent
            p0, p1 = ps[k - 1], ps[k]
            if p0[0] <= boot_ms <= p1[0]:
                gap = p1[0] - p0[0]
                if gap == 0:
                    return p1[1], p1[2], p1[3]
                if gap > INTERPOLATE_GAP_MS:
                    near = p0 if boot_ms - p0[0] <= p1[0] - boot_ms else p1
                    return near[1], near[2], near[3]
                f = (boot_ms - p0[0]) / gap
                return tuple(a + f * (b - a) for a, b in zip(p0[1:4], p1[1:4]))
        return self.nearest_position_at(boot_ms)  # before the oldest, or across a reboot

    def nearest_position_at(self, boot_ms: int) -> tuple[float, float, float] | None:
        """The reported position nearest in time to ``boot_ms`` (the oldest of equally near
        ones): how the log replay pairs a reading (gcs.replay), and position_at's fallback."""
        if not self.positions:
            return None
        best = min(self.positions, key=lambda p: abs(p[0] - boot_ms))
        return best[1], best[2], best[3]


EXTRAPOLATE_MS = 250
"""A CO2 reading newer than the newest position by up to this much (a bit more than one
5 Hz period: its bracketing position has not arrived yet) is placed by the newest
position's reported velocity; never further."""
INTERPOLATE_GAP_MS = 1000
"""Bracketing positions further apart than this (telemetry lost) are not interpolated."""
EARTH_RADIUS_M = 6_371_000.0

CO2_STATE_STALE_S = 5.0
"""A sensor state not heard again for this many clock seconds (the reader sends it at least
once a second) no longer counts as the sensor's state."""

_CO2_NOT_READY = {
    SensorState.WARMING: "CO2 sensor warming up",
    SensorState.ZEROING: "CO2 sensor zeroing",
    SensorState.FAULT: "CO2 sensor FAULT",
    SensorState.NO_SENSOR: "CO2 sensor NO_SENSOR (unplugged or not answering)",
}


def co2_sensor_name(v: VehicleState, now_s: float) -> str:
    """``v``'s CO2 sensor state by name ("ZEROING"), or "" when none was told or the last
    one is ``CO2_STATE_STALE_S`` old (the reader went quiet: nothing to wait for)."""
    if v.co2_sensor is None or now_s - v.co2_sensor_s >= CO2_STATE_STALE_S:
        return ""
    return v.co2_sensor.name


def co2_not_ready(v: VehicleState, now_s: float | None = None) -> str | None:
    """Why ``v``'s CO2 sensor keeps it from surveying, or None when nothing does.

    From the sensor state its CO2 reader sends (CO2_STATE): WARMING, ZEROING, FAULT and
    NO_SENSOR each give a reason naming the state ("CO2 sensor warming up"); READY, or no
    state ever heard (an ideal sensor, a Lua script that sends readings only), gives None.
    With ``now_s`` (the fleet's clock), a state last heard ``CO2_STATE_STALE_S`` or more
    ago is a reason too: the reader itself has gone quiet."""
    if v.co2_sensor is None:
        return None
    if now_s is not None and now_s - v.co2_sensor_s >= CO2_STATE_STALE_S:
        return f"CO2 sensor state not heard for {now_s - v.co2_sensor_s:.0f} s"
    return _CO2_NOT_READY.get(v.co2_sensor)


# Telemetry the ground station asks every vehicle for (message id -> Hz).
DEFAULT_STREAMS = {
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
}

PREARM_CHECK_BIT = 0x10000000
"""MAV_SYS_STATUS_PREARM_CHECK: ArduPilot sets it present always, enabled when any arming
check is enabled, healthy when the pre-arm checks pass or the vehicle is armed
(GCS_MAVLink/GCS.cpp, update_sensor_status_flags)."""

_READINESS_TYPES = frozenset({"SYS_STATUS", "EKF_STATUS_REPORT", "STATUSTEXT"})

Listener = Callable[[VehicleState, object], None]

_SENSOR_TYPES = frozenset({"NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"})
_SENSOR_TYPES_ELSEWHERE = _SENSOR_TYPES | {"STATUSTEXT"}  # from a companion on its own route

PENDING_INPUT_WALL_S = 0.5
"""Longest wall time the link watchdog lets the links read input already waiting in their
sockets before it evaluates the heartbeat ages."""

STREAM_REQUEST_DEADLINE_S = 60.0
"""Clock seconds the fleet keeps asking a vehicle for telemetry that was not acknowledged."""

RETRY_BACKOFF = 1.5
"""Each retry of a command waits this many times longer for its acknowledgement than the
try before (a lossy or congested link gets more time, not just more tries)."""

LOSS_GROUP_S = 0.02
"""Vehicles whose heartbeats stopped within this many clock seconds are declared LOST in
the same watchdog pass (one loss group)."""


def _peer_name(peer) -> str:
    """``host:port`` of a UDP peer or a TCP stream, else the link's own word for it."""
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"{peer[0]}:{peer[1]}"
    get = getattr(peer, "get_extra_info", None)
    if get is not None:
        addr = get("peername")
        if isinstance(addr, tuple) and len(addr) >= 2:
            return f"{addr[0]}:{addr[1]}"
    return str(peer)


class Fleet:
    """All vehicles over all links, on one clock.

    Args:
        clock: the injected clock.
        stale_s, lost_s: link-state thresholds (clock seconds).
        streams: telemetry to request from each vehicle (message id -> Hz).
        passive: only listen (log replay): never send anything, not even stream requests.
        heard_on: what keeps a vehicle CONNECTED: ``"any"`` frame from its autopilot (the
            live ground station), or its ``"heartbeat"`` only (log replay, whose fast path
            takes telemetry in bulk, not frame by frame).
    """

    def __init__(self, clock: Clock, *, stale_s: float = STALE_AFTER_S,
                 lost_s: float = LOST_AFTER_S, streams: dict[int, float] | None = None,
                 passive: bool = False, heard_on: str = "any"):
        LinkMonitor(0.0, stale_s, lost_s)  # validate the thresholds now
        if heard_on not in ("any", "heartbeat"):
            raise ValueError(f"heard_on must be 'any' or 'heartbeat', got {heard_on!r}")
        self.heard_on = heard_on
        self.clock = clock
        self.passive = passive
        self.stale_s = stale_s
        self.lost_s = lost_s
        self.streams = DEFAULT_STREAMS if streams is None else streams
        self.links: list[Link] = []
        self.vehicles: dict[int, VehicleState] = {}
        self.duplicates = 0
        self.on_link_state: list[Callable[[VehicleState, LinkState], None]] = []
        self.on_discovered: list[Callable[[VehicleState], None]] = []
        self.listeners: list[Listener] = []  # every message from a known vehicle
        # another ground station heard on a vehicle's link: called once per (vehicle, GCS)
        self.on_other_gcs: list[Callable[[VehicleState, str], None]] = []
        self.other_gcs: dict[tuple[int, int, str], str] = {}  # (vehicle, gcs sysid, where) -> warning
        self._acks: dict[tuple[int, int], asyncio.Future] = {}
        self._param_waiters: dict[tuple[int, str], asyncio.Future] = {}
        self._stream_tasks: dict[int, asyncio.Task] = {}
        self._group: asyncio.TaskGroup | None = None  # run()'s, while it runs

    def add_link(self, link: Link) -> None:
        self.links.append(link)

    def on_message(self, link: Link, msg) -> None:
        """Link callback: route one message."""
        src = msg.get_srcSystem()
        mtype = msg.get_type()
        v = self.vehicles.get(src)
        peer = link.peers.get(src)
        if v is not None and v.link is link and v.peer != peer and (
                v.link_state is not LinkState.LOST or msg.get_srcComponent() != COMPONENT_AUTOPILOT):
            # The link has just re-pointed this sysid at whoever sent this (a duplicate, or a
            # live vehicle's new address): keep sending to the vehicle we know until it is
            # LOST, and never to another component (a companion on its own address).
            link.peers[src] = v.peer
        if mtype == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS and not self.passive:
                self._other_gcs(link, peer, src)
            if msg.get_srcComponent() != COMPONENT_AUTOPILOT or msg.type == M.MAV_TYPE_GCS or (
                    msg.autopilot == M.MAV_AUTOPILOT_INVALID):
                return
            now = self.clock.now()
            if v is None:
                v = VehicleState(src, link, peer, LinkMonitor(now, self.stale_s, self.lost_s))
                self.vehicles[src] = v
                log.info("vehicle %d discovered on %s", src, link.url)
                for cb in self.on_discovered:
                    cb(v)
                if not self.passive:
                    self._stream_tasks[src] = self._start(self.request_streams(src))
            elif (v.link is not link or v.peer != peer) and v.link_state is not LinkState.LOST:
                self.duplicates += 1
                if self.duplicates == 1 or self.duplicates % 100 == 0:
                    log.error("duplicate system id %d on %s (already on %s): refused", src,
                              link.url, v.link.url)
                return
            elif v.link is not link or v.peer != peer:
                v.link, v.peer = link, peer  # it came back by another route
            v.mode = msg.custom_mode
            v.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            v.system_status = msg.system_status
            change = v.monitor.heartbeat(now)
            if change is not None:
                self._state_changed(v, change)
        elif v is not None and (mtype in _SENSOR_TYPES and v.link is link and v.peer == peer or (
                mtype in _SENSOR_TYPES_ELSEWHERE and msg.get_srcComponent() != COMPONENT_AUTOPILOT
                and (v.link is not link or v.peer != peer))):
            # CO2 comes from whatever reads the sensor: the autopilot (a Lua script) or a
            # companion computer (component 191), which may reach us over its own radio or
            # Wi-Fi, on another link or address. Any component of the vehicle's system id is
            # taken, except an autopilot on another route (a refused duplicate). None of it
            # counts as hearing the autopilot (below: only component 1 on its route does).
            self._on_sensor(v, msg, route=v.link is link and v.peer == peer)
        elif v is None or (v.link is not link or v.peer != peer):
            return  # not from a known vehicle (or from a refused duplicate)
        elif mtype == "GLOBAL_POSITION_INT":
            v.lat_deg, v.lon_deg = from_deg_e7(msg.lat), from_deg_e7(msg.lon)
            v.alt_amsl_m, v.alt_rel_m = msg.alt / 1000.0, msg.relative_alt / 1000.0
            v.vel_ned_m_s = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            v.position_boot_ms = msg.time_boot_ms
            v.positions.append((msg.time_boot_ms, v.lat_deg, v.lon_deg, v.alt_rel_m))
        elif mtype == "COMMAND_ACK":
            # An ACK for another GCS (one we forward to) settles nothing here, but the
            # listeners still get it: a forwarded GCS must hear its answers.
            mine = msg.target_system in (0, link.codec.srcSystem)
            fut = self._acks.get((src, msg.command)) if mine else None
            if fut is not None and not fut.done() and msg.result != M.MAV_RESULT_IN_PROGRESS:
                fut.set_result(msg.result)
        elif mtype == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            v.params[name] = float(msg.param_value)
            fut = self._param_waiters.get((src, name))
            if fut is not None and not fut.done():
                fut.set_result(float(msg.param_value))
        elif mtype == "HOME_POSITION":
            v.home = (from_deg_e7(msg.latitude), from_deg_e7(msg.longitude), msg.altitude / 1000.0)
        elif mtype == "SYS_STATUS":
            if msg.battery_remaining >= 0:
                v.battery_pct = float(msg.battery_remaining)
            v.battery_v = msg.voltage_battery / 1000.0
        elif mtype == "BATTERY_STATUS":
            if msg.battery_remaining >= 0:
                v.battery_pct = float(msg.battery_remaining)
        elif mtype == "GPS_RAW_INT":
            v.gps_fix, v.satellites = msg.fix_type, msg.satellites_visible
        elif mtype == "EXTENDED_SYS_STATE":
            v.landed_state = msg.landed_state
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            v.statustexts.append((self.clock.now(), text))
            log.info("vehicle %d: %s", src, text)
        if mtype in _READINESS_TYPES and msg.get_srcComponent() == COMPONENT_AUTOPILOT:
            self._note_readiness(v, msg, mtype)
        if self.heard_on == "any" and mtype != "HEARTBEAT" and msg.get_srcComponent() == COMPONENT_AUTOPILOT and (
                v.link is link and v.peer == peer):
            # any frame from its autopilot shows the vehicle is there, as QGroundControl and
            # MAVProxy judge a link: on a lossy radio five heartbeats in a row go missing
            # far more often than every frame of five seconds of telemetry
            change = v.monitor.heartbeat(self.clock.now())
            if change is not None:
                self._state_changed(v, change)
        for cb in self.listeners:
            cb(v, msg)

    def _on_sensor(self, v: VehicleState, msg, *, route: bool) -> None:
        """A CO2 reading, a CO2 sensor state or a text from whatever reads the sensor."""
        mtype = msg.get_type()
        if mtype == "NAMED_VALUE_FLOAT":
            ppm = co2_ppm(msg)
            if ppm is not None:
                # time_boot_ms is the autopilot's (the companion stamps it so): it pairs the
                # reading with the autopilot's positions (position_at)
                v.co2_ppm, v.co2_boot_ms = ppm, msg.time_boot_ms
                v.co2_component = msg.get_srcComponent()
        elif mtype == "NAMED_VALUE_INT":
            state = co2_state(msg)
            if state is not None:
                if state is not v.co2_sensor:
                    log.info("vehicle %d: CO2 sensor %s", v.sysid, state.name)
                v.co2_sensor, v.co2_sensor_s = state, self.clock.now()
        elif not route:  # STATUSTEXT of a companion on its own route ("CO2 sensor: zeroing")
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            v.statustexts.append((self.clock.now(), text))
            log.info("vehicle %d (component %d): %s", v.sysid, msg.get_srcComponent(), text)

    def _note_readiness(self, v: VehicleState, msg, mtype: str) -> None:
        """The autopilot's pre-arm state, kept apart from the rest of the telemetry."""
        if mtype == "SYS_STATUS":
            v.prearm_reported = bool(msg.onboard_control_sensors_present & PREARM_CHECK_BIT)
            v.prearm_enabled = bool(msg.onboard_control_sensors_enabled & PREARM_CHECK_BIT)
            healthy = v.prearm_reported and bool(msg.onboard_control_sensors_health & PREARM_CHECK_BIT)
            if healthy and not v.prearm_healthy:
                v.autopilot_says.clear()  # what it complained of is over
            v.prearm_healthy = healthy
        elif mtype == "EKF_STATUS_REPORT":
            v.ekf_flags = int(msg.flags)
        else:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            text = text.rstrip("\x00").strip()
            if text.startswith(("PreArm:", "Arm:")):
                v.autopilot_says[text] = self.clock.now()

    def _other_gcs(self, link: Link, peer, gcs_sysid: int) -> None:
        """A GCS heartbeat on ``link`` (our own transports never hand us our own frames, so
        it is another ground station, whatever its system id): warn once per vehicle on the
        link. ArduCopter's GCS failsafe is held off by any heartbeat from the system id in
        SYSID_MYGCS (MAV_GCS_SYSID from 4.7; GCS_Common.cpp ``handle_heartbeat``), so one
        with that id keeps a vehicle from its failsafe when we are gone."""
        where = _peer_name(peer)
        ours = link.codec.srcSystem
        for v in self.vehicles.values():
            if v.link is not link or (v.sysid, gcs_sysid, where) in self.other_gcs:
                continue
            mygcs = v.params.get("MAV_GCS_SYSID", v.params.get("SYSID_MYGCS"))
            mygcs = ours if mygcs is None else int(mygcs)
            if gcs_sysid == mygcs:
                what = ("its heartbeats also keep the vehicle's GCS failsafe from firing if we are lost")
            else:
                what = (f"it can command the vehicle; its heartbeats do not hold off the GCS failsafe "
                        f"(that needs system id {mygcs}, SYSID_MYGCS)")
            text = (f"vehicle {v.sysid}: another ground station (sysid {gcs_sysid} at {where}) is on its "
                    f"link; {what}")
            self.other_gcs[(v.sysid, gcs_sysid, where)] = text
            log.info("%s", text)  # the runner shows it as an event
            for cb in self.on_other_gcs:
                cb(v, text)

    def _state_changed(self, v: VehicleState, state: LinkState) -> None:
        log.warning("vehicle %d link %s", v.sysid, state.value) if state is not LinkState.CONNECTED else (
            log.info("vehicle %d link CONNECTED", v.sysid))
        for cb in self.on_link_state:
            cb(v, state)

    def check_links(self) -> None:
        """Advance every link monitor to now (called at 10 Hz by :meth:`run`)."""
        now = self.clock.now()
        for v in list(self.vehicles.values()):
            change = v.monitor.update(now)
            if change is not None:
                self._state_changed(v, change)

    # ------------------------------------------------------------------ tasks
    def _start(self, coro) -> asyncio.Task:
        """A background task: in :meth:`run`'s task group while it runs (a crash ends the
        run with its exception), else on its own with its crash logged."""
        if self._group is not None:
            try:
                return self._group.create_task(coro)
            except RuntimeError:  # the group is shutting down
                pass
        task = asyncio.ensure_future(coro)
        task.add_done_callback(_report_crash)
        return task

    async def run(self, extra: list[Callable[[], Awaitable[None]]] | None = None) -> None:
        """Heartbeat, link watchdog and ``extra`` tasks in one task group (until cancelled)."""
        try:
            async with asyncio.TaskGroup() as tg:
                self._group = tg  # the stream requests of vehicles discovered run here too
                tg.create_task(self._heartbeat_loop())
                tg.create_task(self._watchdog_loop())
                for make in extra or []:
                    tg.create_task(make())
        finally:
            self._group = None

    async def _heartbeat_loop(self) -> None:
        while True:
            hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE, 3)
            for link in self.links:
                link.send(hb)
            await self.clock.sleep(1.0)

    async def _watchdog_loop(self) -> None:
        while True:
            if self._next_deadline_s() <= self.clock.now():
                await self.catch_up()
            self.check_links()
            # wake just after the next threshold crossing, and at least every 0.1 s; the
            # margin lets vehicles that fell silent together (their last heartbeats a few ms
            # apart) turn LOST in one pass, so they are one loss group (Outer-Level First)
            await self.clock.sleep(min(0.1, self._next_deadline_s() - self.clock.now() + LOSS_GROUP_S))

    async def catch_up(self) -> None:
        """Let the links read what has already arrived, before a timeout is acted on (a
        vehicle declared STALE or LOST, a reading given up): when this process was stalled,
        what is missing may be waiting in a socket. Bounded (``PENDING_INPUT_WALL_S``) so
        a flood cannot hold the caller."""
        give_up = time.monotonic() + PENDING_INPUT_WALL_S
        while any(link.has_unread_input() for link in self.links) and time.monotonic() < give_up:
            await asyncio.sleep(0)

    def _next_deadline_s(self) -> float:
        nxt = float("inf")
        for v in self.vehicles.values():
            m = v.monitor
            if m.state is LinkState.CONNECTED:
                nxt = min(nxt, m.last_heartbeat_s + m.stale_s)
            elif m.state is LinkState.STALE:
                nxt = min(nxt, m.last_heartbeat_s + m.lost_s)
        return nxt

    # ------------------------------------------------------------------ commands
    def _send(self, v: VehicleState, msg) -> None:
        if self.passive:
            return
        v.link.send(msg, target_system=v.sysid)

    def send(self, sysid: int, msg) -> bool:
        """Send ``msg`` to vehicle ``sysid`` (no acknowledgement); False if unknown."""
        v = self.vehicles.get(sysid)
        if v is None:
            return False
        self._send(v, msg)
        return True

    async def command(self, sysid: int, command: int, *params: float, timeout_s: float = 1.0,
                      retries: int = 3, verify: Callable[[VehicleState], bool] | None = None,
                      verify_timeout_s: float = 3.0, as_int: bool = False,
                      frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> CommandResult:
        """Send a command (COMMAND_LONG, or COMMAND_INT with x/y as degE7), await its ACK
        (``timeout_s`` clock seconds for the first try, each retry ``RETRY_BACKOFF`` times
        longer, ``retries`` more tries; no more tries once the vehicle is LOST), then wait
        until ``verify`` holds. Never raises for a vehicle's answer."""
        v = self.vehicles.get(sysid)
        if v is None or v.link_state is LinkState.LOST:
            return CommandResult.NOT_CONNECTED
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        key = (sysid, command)
        loop = asyncio.get_running_loop()
        result: int | None = None
        for attempt in range(retries + 1):
            fut = loop.create_future()
            self._acks[key] = fut
            if as_int:
                msg = M.MAVLink_command_int_message(sysid, 1, frame, command, 0, 0, *p[:4],
                                                    int(p[4]), int(p[5]), p[6])
            else:
                msg = M.MAVLink_command_long_message(sysid, 1, command, min(attempt, 255), *p)
            self._send(v, msg)
            try:
                if await wait_future(self.clock, fut, timeout_s * RETRY_BACKOFF ** attempt):
                    result = fut.result()
                    break
            finally:
                if self._acks.get(key) is fut:
                    del self._acks[key]
            if v.link_state is LinkState.LOST:
                return CommandResult.NOT_CONNECTED
        if result is None:
            return CommandResult.TIMEOUT
        outcome = _MAV_RESULT.get(result, CommandResult.FAILED)
        if outcome.ok and verify is not None and not await self.wait_for(lambda: verify(v), verify_timeout_s):
            return CommandResult.NOT_VERIFIED
        return outcome

    async def wait_for(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
        """Poll ``predicate`` until true or ``timeout_s`` clock seconds pass."""
        end = self.clock.now() + timeout_s
        while True:
            if predicate():
                return True
            if self.clock.now() >= end:
                return False
            await self.clock.sleep(poll_s)

    async def set_mode(self, sysid: int, mode: CopterMode | int) -> CommandResult:
        mode = int(mode)
        return await self.command(sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                                  verify=lambda v: v.mode == mode)

    async def arm(self, sysid: int) -> CommandResult:
        return await self.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, verify=lambda v: v.armed)

    async def disarm(self, sysid: int, *, force: bool = False) -> CommandResult:
        return await self.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                  FORCE_DISARM_MAGIC if force else 0, verify=lambda v: not v.armed)

    async def takeoff(self, sysid: int, alt_m: float) -> CommandResult:
        """NAV_TAKEOFF. A retry after a lost ACK finds the vehicle already climbing and is
        refused (FAILED, as ArduCopter does); the climb itself then counts as accepted."""
        res = await self.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
        v = self.vehicles.get(sysid)
        if res in (CommandResult.FAILED, CommandResult.TIMEOUT) and v is not None:
            climbing = (M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_IN_AIR)
            if await self.wait_for(lambda: v.landed_state in climbing or v.alt_rel_m > 0.3, 3.0):
                return CommandResult.ACCEPTED
        return res

    async def set_param(self, sysid: int, name: str, value: float, *, timeout_s: float = 1.0,
                        retries: int = 3) -> CommandResult:
        """PARAM_SET until the PARAM_VALUE echo shows ``value``."""
        v = self.vehicles.get(sysid)
        if v is None or v.link_state is LinkState.LOST:
            return CommandResult.NOT_CONNECTED
        loop = asyncio.get_running_loop()
        for attempt in range(retries + 1):
            fut = loop.create_future()
            self._param_waiters[(sysid, name)] = fut
            self._send(v, M.MAVLink_param_set_message(sysid, 1, name.encode(), float(value),
                                                      M.MAV_PARAM_TYPE_REAL32))
            try:
                if not await wait_future(self.clock, fut, timeout_s * RETRY_BACKOFF ** attempt):
                    if v.link_state is LinkState.LOST:
                        return CommandResult.NOT_CONNECTED
                    continue
                echoed = fut.result()
            finally:
                self._param_waiters.pop((sysid, name), None)
            return CommandResult.ACCEPTED if math.isclose(echoed, value, rel_tol=1e-6, abs_tol=1e-6) else (
                CommandResult.DENIED)
        return CommandResult.TIMEOUT

    async def get_param(self, sysid: int, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> float | None:
        v = self.vehicles.get(sysid)
        if v is None:
            return None
        loop = asyncio.get_running_loop()
        for attempt in range(retries + 1):
            fut = loop.create_future()
            self._param_waiters[(sysid, name)] = fut
            self._send(v, M.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1))
            try:
                if await wait_future(self.clock, fut, timeout_s * RETRY_BACKOFF ** attempt):
                    return fut.result()
            finally:
                self._param_waiters.pop((sysid, name), None)
            if v.link_state is LinkState.LOST:
                return None
        return None

    async def request_streams(self, sysid: int, *, deadline_s: float = STREAM_REQUEST_DEADLINE_S
                              ) -> dict[int, CommandResult]:
        """Ask one vehicle for the telemetry the ground station needs; requests that were
        not acknowledged (a lossy radio) are asked again, with a growing pause, until
        ``deadline_s`` clock seconds have passed or the vehicle is LOST. A vehicle that
        answers UNSUPPORTED or DENIED is not asked again for that message."""
        out: dict[int, CommandResult] = {}
        want = dict(self.streams)
        home: CommandResult | None = None
        end = self.clock.now() + deadline_s
        pause = 1.0
        while True:
            for msg_id, hz in list(want.items()):
                out[msg_id] = await self.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
                if out[msg_id] not in _TRY_AGAIN:
                    del want[msg_id]
            v = self.vehicles.get(sysid)
            if home is None or (home in _TRY_AGAIN and (v is None or v.home is None)):
                home = await self.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
            done = not want and (home not in _TRY_AGAIN or (v is not None and v.home is not None))
            if done or v is None or v.link_state is LinkState.LOST or self.clock.now() >= end:
                if want:
                    log.warning("vehicle %d: no answer to stream requests for %s", sysid,
                                ", ".join(str(m) for m in sorted(want)))
                return out
            await self.clock.sleep(pause)
            pause = min(pause * 2.0, 8.0)

    async def each(self, sysids, op: Callable[[int], Awaitable[CommandResult]]) -> dict[int, CommandResult]:
        """Run ``op`` for every vehicle concurrently; one result per vehicle."""
        sysids = list(sysids)
        results = await asyncio.gather(*(op(s) for s in sysids))
        return dict(zip(sysids, results))

    def goto_global(self, sysid: int, lat_deg: float, lon_deg: float, alt_rel_m: float) -> bool:
        """A GUIDED position target (SET_POSITION_TARGET_GLOBAL_INT, altitude above home)."""
        mask = 0b110111111000  # position only
        return self.send(sysid, M.MAVLink_set_position_target_global_int_message(
            0, sysid, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask, deg_e7(lat_deg),
            deg_e7(lon_deg), float(alt_rel_m), 0, 0, 0, 0, 0, 0, 0, 0))

    def live(self) -> list[VehicleState]:
        return [v for v in self.vehicles.values() if v.link_state is not LinkState.LOST]

    async def close(self) -> None:
        for t in self._stream_tasks.values():
            t.cancel()
        for link in self.links:
            await link.close()
