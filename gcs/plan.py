"""Offline survey planning (``locus plan``): formation, spiral, per-vehicle routes, time budget.

Theory of operation
-------------------
A plan is what a LoCUS survey would fly if it never met the plume: the swarm takes off at
home, assembles in formation around the start point, then its centre walks the
Archimedean spiral of :mod:`missions.search` out to the search radius, sampling at every
waypoint, and every vehicle returns home (RTL). Everything is computed as the survey
computes it (:mod:`missions.locus.survey`):

* the formation is :class:`~missions.locus.Formation` for ``N`` drones; drone ``i`` holds
  slot ``i``; ``F`` (levels completely filled, level 0 counts) gives the spiral parameter
  ``R_s = (2F - 1) r_max``;
* the swarm centre visits the fixed waypoints (``--waypoints-file``, a transit leg, no
  sampling) if any, then spiral waypoints ``i = 0, 1, ..., n`` about the last of them (or
  home), ``n`` the first index whose radius reaches the search radius;
* vehicle ``k`` flies centre + its slot offset (the formation is not rotated while it
  searches: rotation only happens when it follows a gradient), at the survey altitude above
  home.

Local positions are ENU metres about home; they become WGS-84 through
:class:`missions.geo.LocalFrame` (pymap3d, no flat-earth maths).

Flight time per vehicle (seconds), with ArduCopter's defaults where the plan has no say:

* take-off: a vertical rest-to-rest hop to the altitude at ``WPNAV_SPEED_UP`` (2.5 m/s);
* assembly: the horizontal hop from home to the vehicle's slot around the first waypoint;
  the swarm waits for its slowest member, so every vehicle spends the longest assembly;
* route: one :class:`~missions.dynamics.PointMass` hop (``speed``, 2.5 m/s^2) per
  centre hop (the same for every vehicle: the offsets are constant), plus ``sample_s`` of
  hovering at every spiral waypoint (the CO2 reading);
* RTL: climb to the vehicle's ``RTL_ALT`` (staggered: ``rtl_alt_base + k * step``), fly
  home, loiter ``RTL_LOIT_TIME`` (5 s), descend at ``WPNAV_SPEED_DN`` (1.5 m/s) to 10 m and
  at ``LAND_SPEED`` (0.5 m/s) below. With rally points, ArduCopter's RTL goes instead to
  the nearest rally point when it is within ``RALLY_LIMIT_KM`` (0.3 km) and nearer than
  home (``RALLY_INCL_HOME`` 1), at the higher of the rally point's altitude and
  ``RTL_ALT``, and lands there (on ground as high as home: the plan knows no terrain).

The margin is battery endurance minus flight time. The area covered is an estimate: the
length of the centre's path times the formation's width (``2 * height * r_max``; the
spiral's arms are ``2 R_s`` apart, never closer than that width, so swaths do not overlap)
plus the width's disc at the ends, capped by the disc the spiral reaches.

Warnings (never errors: the plan is for review) are raised when the flight does not fit
the battery or leaves it less than the reserve, when a waypoint or a track between
waypoints leaves the fence (circle about home, inclusion zones, exclusion zones; every
inclusion zone must hold the vehicle, as ArduPilot requires) or the altitude or a return
altitude reaches the fence ceiling, when a rally point lies outside the fence or is so high
that vehicles returning to it would lose their staggered return altitudes, and when a
parent-child link of the formation exceeds the radio range.

Pure: no I/O (file formats are in :mod:`gcs.plan_formats`, the picture in
:mod:`gcs.plan_map`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from missions.dynamics import PointMass
from missions.geo import GlobalPoint, LocalFrame
from missions.locus import Formation, FormationError, Packing
from missions.locus.survey import _full_levels
from missions.search import ArchimedeanSpiral

__all__ = [
    "BATTERY_FAILSAFE",
    "CLIMB_SPEED_M_S",
    "DESCENT_SPEED_M_S",
    "LAND_SPEED_M_S",
    "MAX_BATTERY_S",
    "MAX_HEIGHT_M",
    "MAX_MISSION_ITEMS",
    "RTL_LOITER_S",
    "Fence",
    "FenceZone",
    "Plan",
    "PlanError",
    "PlanRequest",
    "VehiclePlan",
    "Warning_",
    "build_plan",
    "circle_vertices_deg",
]

CLIMB_SPEED_M_S = 2.5
"""ArduCopter ``WPNAV_SPEED_UP`` default, m/s."""

BATTERY_FAILSAFE = (
    "battery failsafe: the plan sets none; ArduCopter's default takes no action on a low battery "
    "(BATT_FS_LOW_ACT = 0, BATT_FS_CRT_ACT = 0): set them on each vehicle (with BATT_LOW_VOLT / "
    "BATT_LOW_MAH, BATT_CRT_VOLT / BATT_CRT_MAH) if it should act on its own; `locus fly` pre-flight "
    "reports what each vehicle has")
"""The plan's line on the vehicles' battery failsafe (a plan cannot read a vehicle's
parameters; the pre-flight of ``locus fly`` does, :func:`gcs.runner.battery_failsafe`)."""
DESCENT_SPEED_M_S = 1.5
"""ArduCopter ``WPNAV_SPEED_DN`` default, m/s (RTL's final descent above 10 m)."""
LAND_SPEED_M_S = 0.5
"""ArduCopter ``LAND_SPEED`` default, m/s (the last 10 m)."""
LAND_ALT_LOW_M = 10.0
"""Below this the descent slows to ``LAND_SPEED``, metres."""
RTL_LOITER_S = 5.0
"""ArduCopter ``RTL_LOIT_TIME`` default, seconds."""
ACCEL_M_S2 = 2.5
"""ArduCopter ``WPNAV_ACCEL`` default, m/s^2."""
FENCE_CHECK_STEP_M = 2.0
"""Tracks are checked against the fence at points this far apart, metres."""
RALLY_LIMIT_M = 300.0
"""ArduPilot ``RALLY_LIMIT_KM`` default (0.3 km): a farther rally point is not used, metres."""
MAX_BATTERY_S = 86_400.0
"""Longest battery endurance accepted, seconds: a day (no battery multirotor comes close;
the Dragonfly flies an hour)."""
MAX_HEIGHT_M = 10_000.0
"""Highest altitude above home accepted (survey, RTL, fence ceiling), metres: MAVLink
carries altitudes as float32, and no multirotor survey climbs 10 km above its home."""
MAX_MISSION_ITEMS = 65_535
"""Most items in one vehicle's mission: MAVLink's MISSION_COUNT counts in a uint16."""


class PlanError(ValueError):
    """A plan was asked for something impossible; the message is one line."""


@dataclass(frozen=True, slots=True)
class FenceZone:
    """One geofence zone, as QGroundControl and ArduPilot store them.

    Attributes:
        kind: ``"circle"`` or ``"polygon"``.
        inclusion: True for a zone the vehicles must stay in, False for one they must avoid.
        vertices_deg: polygon vertices ``(lat, lon)`` in order (not closed), or for a
            circle its centre as the only vertex.
        radius_m: circle radius, metres (``None`` for a polygon).
    """

    kind: str
    inclusion: bool
    vertices_deg: tuple[tuple[float, float], ...]
    radius_m: float | None = None

    def __post_init__(self) -> None:
        if self.kind == "circle":
            if len(self.vertices_deg) != 1 or self.radius_m is None or not self.radius_m > 0:
                raise PlanError("a circular fence zone needs one centre and a radius > 0")
        elif self.kind == "polygon":
            if len(self.vertices_deg) < 3:
                raise PlanError(f"a fence polygon needs at least 3 vertices, got {len(self.vertices_deg)}")
        else:
            raise PlanError(f"unknown fence zone kind {self.kind!r}")
        for lat, lon in self.vertices_deg:
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise PlanError(f"fence vertex {lat}, {lon} is not a latitude, longitude")


@dataclass(frozen=True, slots=True)
class Fence:
    """The geofence: ArduPilot's circle about home and ceiling, and any zones.

    Attributes:
        radius_m: ``FENCE_RADIUS`` about home, metres, or ``None``.
        alt_max_m: ``FENCE_ALT_MAX`` above home, metres, or ``None``.
        zones: inclusion and exclusion zones (from a fence file).
    """

    radius_m: float | None = None
    alt_max_m: float | None = None
    zones: tuple[FenceZone, ...] = ()

    @property
    def enabled(self) -> bool:
        """True when any part of the fence is set."""
        return self.radius_m is not None or self.alt_max_m is not None or bool(self.zones)

    @property
    def fence_type(self) -> int:
        """ArduPilot ``FENCE_TYPE`` bits: 1 ceiling, 2 circle, 4 polygons and zones."""
        return ((1 if self.alt_max_m is not None else 0) | (2 if self.radius_m is not None else 0)
                | (4 if self.zones else 0))


@dataclass(frozen=True)
class PlanRequest:
    """What to plan.

    Attributes:
        home: launch point (WPL item 0 and ``plannedHomePosition``).
        drones: number of vehicles (>= 1).
        r_min_m, r_max_m, packing: formation geometry (see :mod:`missions.locus.slots`).
        altitude_m: survey altitude above home, metres.
        search_radius_m: the spiral goes out until its centre is this far from its start.
        speed_m_s: horizontal cruise speed (``WPNAV_SPEED``), m/s.
        battery_s: endurance of one battery, seconds (Dragonfly: 1 h).
        sample_s: hover time for the CO2 reading at every spiral waypoint, seconds.
        reserve_fraction: warn when the margin is below this fraction of the battery.
        fence: the geofence.
        radio_range_m: warn about parent-child links longer than this, or ``None``.
        fixed_waypoints_deg: swarm-centre waypoints ``(lat, lon)`` flown before the spiral,
            which then starts at the last of them.
        rtl_alt_base_m, rtl_alt_step_m: vehicle ``k`` returns at ``base + k * step``.
        sysids: MAVLink system id of each vehicle in launch order (default ``1..N``).
        rally_points_deg: rally points ``(lat, lon, alt)``, the altitude in metres above
            home (> 0): where RTL may go instead of home (see the module docstring).
    """

    home: GlobalPoint
    drones: int
    r_min_m: float
    r_max_m: float
    altitude_m: float
    search_radius_m: float
    packing: str = Packing.PAPER.value
    speed_m_s: float = 5.0
    battery_s: float = 3600.0
    sample_s: float = 1.0
    reserve_fraction: float = 0.2
    fence: Fence = field(default_factory=Fence)
    radio_range_m: float | None = None
    fixed_waypoints_deg: tuple[tuple[float, float], ...] = ()
    rtl_alt_base_m: float = 15.0
    rtl_alt_step_m: float = 2.0
    sysids: tuple[int, ...] | None = None
    rally_points_deg: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.drones, bool) or not isinstance(self.drones, int) or self.drones < 1:
            raise PlanError(f"drones must be a whole number >= 1, got {self.drones!r}")
        for name in ("altitude_m", "search_radius_m", "speed_m_s", "battery_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise PlanError(f"{name} must be a positive number, got {value!r}")
        for name in ("sample_s", "rtl_alt_base_m", "rtl_alt_step_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise PlanError(f"{name} must be a number >= 0, got {value!r}")
        if self.battery_s > MAX_BATTERY_S:
            raise PlanError(f"battery endurance {self.battery_s:g} s is over a day "
                            f"({MAX_BATTERY_S:g} s): no battery multirotor flies that long")
        if self.sample_s > self.battery_s:
            raise PlanError(f"sampling time {self.sample_s:g} s per waypoint is longer than "
                            f"the battery lasts ({self.battery_s:g} s)")
        for name in ("altitude_m", "rtl_alt_base_m", "rtl_alt_step_m"):
            if getattr(self, name) > MAX_HEIGHT_M:
                raise PlanError(f"{name} {getattr(self, name):g} m is above the "
                                f"{MAX_HEIGHT_M:g} m a survey may fly above home")
        if self.fence.alt_max_m is not None and not (
                math.isfinite(self.fence.alt_max_m) and 0 < self.fence.alt_max_m <= MAX_HEIGHT_M):
            raise PlanError(f"fence ceiling must be in (0, {MAX_HEIGHT_M:g}] m above home, "
                            f"got {self.fence.alt_max_m:g}")
        # No search reaches farther than a vehicle can fly out and back on one battery.
        reach_m = self.speed_m_s * self.battery_s / 2.0
        if self.search_radius_m > reach_m:
            raise PlanError(
                f"search radius {self.search_radius_m:g} m is beyond one battery's out-and-back "
                f"range: {self.speed_m_s:g} m/s x {self.battery_s:g} s / 2 = {reach_m:.0f} m")
        if self.fence.radius_m is not None and not (
                math.isfinite(self.fence.radius_m) and self.fence.radius_m > 0):
            raise PlanError(f"fence radius must be a positive number, got {self.fence.radius_m:g}")
        if not 0 <= self.reserve_fraction < 1:
            raise PlanError(f"reserve_fraction must be in [0, 1), got {self.reserve_fraction!r}")
        if self.radio_range_m is not None and not (
                math.isfinite(self.radio_range_m) and self.radio_range_m > 0):
            raise PlanError(f"radio_range_m must be a positive number, got {self.radio_range_m!r}")
        if self.sysids is not None:
            if len(self.sysids) != self.drones:
                raise PlanError(f"{len(self.sysids)} system ids for {self.drones} drones")
            if len(set(self.sysids)) != len(self.sysids) or not all(
                    1 <= s <= 254 for s in self.sysids):
                raise PlanError(f"system ids must be distinct and in [1, 254]: {list(self.sysids)}")
        for k, point in enumerate(self.rally_points_deg, start=1):
            if len(point) != 3:
                raise PlanError(f"rally point {k}: expected (lat, lon, alt), got {point!r}")
            lat, lon, alt = point
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise PlanError(f"rally point {k}: {lat:g}, {lon:g} is not a latitude, longitude")
            if not (math.isfinite(alt) and alt > 0):
                raise PlanError(f"rally point {k}: altitude must be > 0 m above home, got {alt:g}")


@dataclass(frozen=True, slots=True)
class Warning_:
    """One warning of a plan: a kind (``battery``, ``reserve``, ``fence``, ``fence_alt``,
    ``rally``, ``radio_range``) and a one-line message."""

    kind: str
    message: str


@dataclass
class VehiclePlan:
    """One vehicle's part of the plan.

    Attributes:
        sysid: MAVLink system id.
        drone: drone id (launch order, 0-based; the formation's id).
        slot, level: its slot and level in the formation.
        parent, heir: drone ids (``None`` for the root / a leaf).
        children: child drone ids.
        offset_m: slot offset from the swarm centre, east and north metres.
        xy_m: its waypoints (the centre route + offset), shape ``(n, 2)``, local metres.
        lat_deg, lon_deg: the same waypoints in WGS-84, shape ``(n,)``.
        rtl_alt_m: its ``RTL_ALT`` above home, metres.
        times_s: ``takeoff``, ``assembly``, ``route``, ``sampling``, ``rtl`` seconds.
        returns_to: the rally point (index into ``rally_points_deg``) its RTL at the end of
            the search goes to, or ``None`` for home.
        return_alt_m: the altitude of that return above home, metres (``RTL_ALT``, or a
            higher rally point's altitude).
    """

    sysid: int
    drone: int
    slot: int
    level: int
    parent: int | None
    heir: int | None
    children: list[int]
    offset_m: tuple[float, float]
    xy_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    rtl_alt_m: float
    times_s: dict[str, float]
    returns_to: int | None = None
    return_alt_m: float = 0.0

    @property
    def flight_s(self) -> float:
        """Total flight time, take-off to landing, seconds."""
        return float(sum(self.times_s.values()))


@dataclass
class Plan:
    """A computed plan; see the module docstring.

    Attributes:
        request: what was asked.
        frame: ENU frame about home.
        formation: the launch formation.
        full_levels: ``F``, filled levels (level 0 counts).
        spiral: the search spiral (centre: the start point).
        spiral_waypoints: ``n``, spiral waypoints flown after the start point.
        centre_xy_m: the swarm centre's route, fixed waypoints then spiral ``0..n``,
            shape ``(m, 2)``.
        n_fixed: how many of its first rows are fixed (transit) waypoints.
        vehicles: per-vehicle plans in launch order.
        coverage: ``path_m``, ``width_m``, ``swept_m2``, ``disc_m2``, ``radius_reached_m``.
        battery_radius_m: the spiral radius the battery allows when the full search does not
            fit, else ``None``.
        warnings: what to look at before flying.
        rally_xy_m: the rally points in local metres, shape ``(r, 2)``.
    """

    request: PlanRequest
    frame: LocalFrame
    formation: Formation
    full_levels: int
    spiral: ArchimedeanSpiral
    spiral_waypoints: int
    centre_xy_m: np.ndarray
    n_fixed: int
    vehicles: list[VehiclePlan]
    coverage: dict[str, float]
    battery_radius_m: float | None
    warnings: list[Warning_]
    rally_xy_m: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))

    @property
    def worst(self) -> VehiclePlan:
        """The vehicle with the longest flight."""
        return max(self.vehicles, key=lambda v: v.flight_s)


# ---------------------------------------------------------------- geometry helpers


def circle_vertices_deg(frame: LocalFrame, centre_deg: tuple[float, float], radius_m: float,
                        n: int = 72) -> list[tuple[float, float]]:
    """``n`` vertices ``(lat, lon)`` of a circle on the ground, counter-clockwise from east."""
    cx, cy, _ = frame.to_local(centre_deg[0], centre_deg[1], frame.origin.alt_amsl_m)
    t = 2 * np.pi * np.arange(n) / n
    lat, lon, _ = frame.to_global(float(cx) + radius_m * np.cos(t),
                                  float(cy) + radius_m * np.sin(t), 0.0)
    return list(zip(np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist()))


def _inside_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points; ``poly`` shape ``(k, 2)``, not closed."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), dtype=bool)
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    for ax, ay, bx, by in zip(px, py, qx, qy):
        crosses = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = ax + (y - ay) * (bx - ax) / (by - ay)
        inside ^= crosses & (x < x_at)
    return inside


def _densify(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Points along the polyline ``xy`` no more than ``step_m`` apart (vertices included)."""
    if len(xy) < 2:
        return xy
    seg = np.diff(xy, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step_m).astype(int))
    idx = np.repeat(np.arange(len(seg)), n)
    frac = np.concatenate([np.arange(k) / k for k in n])
    return np.vstack([xy[idx] + seg[idx] * frac[:, None], xy[-1:]])


def _rtl_s(climb_m, distance_m, rtl_alt_m, cruise: PointMass):
    """Seconds of an ArduCopter RTL (climb, fly to the return point, loiter, descend, land);
    vectorised over its arguments."""
    climb = PointMass(CLIMB_SPEED_M_S, ACCEL_M_S2)
    down = PointMass(DESCENT_SPEED_M_S, ACCEL_M_S2)
    fast = np.maximum(np.asarray(rtl_alt_m, dtype=float) - LAND_ALT_LOW_M, 0.0)
    slow = np.minimum(rtl_alt_m, LAND_ALT_LOW_M)
    return (climb.duration_s(np.maximum(climb_m, 0.0)) + cruise.duration_s(distance_m)
            + RTL_LOITER_S + down.duration_s(fast) + slow / LAND_SPEED_M_S)


def _return_points(xy: np.ndarray, rally_xy: np.ndarray, rally_alt: np.ndarray,
                   rtl_alt_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where ArduCopter's RTL goes from each point of ``xy`` (AP_Rally): the nearest rally
    point if it is within :data:`RALLY_LIMIT_M` and nearer than home, else home.

    Returns:
        per point: the distance to it (m), the return altitude above home (m: the higher of
        ``RTL_ALT`` and the rally point's), and the rally point's index (-1: home).
    """
    home_m = np.hypot(xy[:, 0], xy[:, 1])
    if not len(rally_xy):
        return home_m, np.full(len(xy), float(rtl_alt_m)), np.full(len(xy), -1)
    d = np.hypot(xy[:, None, 0] - rally_xy[None, :, 0], xy[:, None, 1] - rally_xy[None, :, 1])
    j = np.argmin(d, axis=1)
    dj = d[np.arange(len(xy)), j]
    use = (dj <= RALLY_LIMIT_M) & (dj < home_m)
    return (np.where(use, dj, home_m), np.where(use, np.maximum(rtl_alt_m, rally_alt[j]), rtl_alt_m),
            np.where(use, j, -1))


# ---------------------------------------------------------------------- the plan


def build_plan(req: PlanRequest) -> Plan:
    """Compute the plan of ``req`` (see the module docstring).

    Raises:
        PlanError: impossible formation geometry or fence.
    """
    try:
        formation = Formation(req.drones, req.r_min_m, req.r_max_m, req.packing)
    except (FormationError, ValueError) as exc:
        raise PlanError(str(exc)) from None
    try:
        frame = LocalFrame(req.home)
    except ValueError as exc:
        raise PlanError(f"home: {exc}") from None
    full = _full_levels(formation)

    # the swarm centre's route: fixed waypoints, then the spiral about the last of them
    if req.fixed_waypoints_deg:
        lat = np.array([p[0] for p in req.fixed_waypoints_deg])
        lon = np.array([p[1] for p in req.fixed_waypoints_deg])
        fx, fy, _ = frame.to_local(lat, lon, np.full(len(lat), req.home.alt_amsl_m))
        fixed = np.column_stack((np.atleast_1d(fx), np.atleast_1d(fy)))
        start = (float(fixed[-1, 0]), float(fixed[-1, 1]))
        fixed = fixed[:-1]  # the last one is the spiral's point 0
    else:
        fixed = np.empty((0, 2))
        start = (0.0, 0.0)
    spiral = ArchimedeanSpiral.for_formation(start, full, req.r_max_m)
    n_spiral = spiral.waypoints_to_radius(req.search_radius_m)
    items = len(fixed) + n_spiral + 5  # home, take-off, speed, the route, RTL
    if items > MAX_MISSION_ITEMS:  # counted before any waypoint is built
        raise PlanError(
            f"the spiral to {req.search_radius_m:g} m needs {items} mission items per vehicle "
            f"(arms {2 * spiral.r_s_m:g} m apart); MAVLink missions hold at most "
            f"{MAX_MISSION_ITEMS}: reduce the search radius or widen r_max")
    centre = np.vstack([fixed, spiral.points(0, n_spiral + 1)])
    n_fixed = len(fixed)

    cruise = PointMass(req.speed_m_s, ACCEL_M_S2)
    hops = np.hypot(*np.diff(centre, axis=0).T) if len(centre) > 1 else np.empty(0)
    hop_s = cruise.duration_s(hops)
    is_sample = np.arange(len(centre)) >= n_fixed  # the start point and every spiral point
    sampling_s = float(is_sample.sum() * req.sample_s)
    route_s = float(hop_s.sum())
    takeoff_s = float(PointMass(CLIMB_SPEED_M_S, ACCEL_M_S2).duration_s(req.altitude_m))

    if req.rally_points_deg:
        rlat = np.array([p[0] for p in req.rally_points_deg])
        rlon = np.array([p[1] for p in req.rally_points_deg])
        rx, ry, _ = frame.to_local(rlat, rlon, np.full(len(rlat), req.home.alt_amsl_m))
        rally_xy = np.column_stack((np.atleast_1d(rx), np.atleast_1d(ry)))
    else:
        rally_xy = np.empty((0, 2))
    rally_alt = np.array([p[2] for p in req.rally_points_deg], dtype=float)

    heirs = formation.heirs()
    sysids = req.sysids or tuple(range(1, req.drones + 1))
    offsets = formation.offsets()
    assembly = {d: float(cruise.duration_s(math.hypot(centre[0, 0] + ox, centre[0, 1] + oy)))
                for d, (ox, oy) in offsets.items()}
    assembly_s = max(assembly.values())
    vehicles = []
    for k, d in enumerate(formation.drones):
        ox, oy = offsets[d]
        xy = centre + np.array([ox, oy])
        lat, lon, _ = frame.to_global(xy[:, 0], xy[:, 1], np.full(len(xy), req.altitude_m))
        rtl_alt = req.rtl_alt_base_m + k * req.rtl_alt_step_m
        dist, ret_alt, to = (float(a[0]) for a in _return_points(xy[-1:], rally_xy, rally_alt, rtl_alt))
        rtl = float(_rtl_s(ret_alt - req.altitude_m, dist, ret_alt, cruise))
        vehicles.append(VehiclePlan(
            sysid=sysids[k], drone=d, slot=formation.slot_of(d), level=formation.level_of(d),
            parent=formation.parent(d), heir=heirs[d], children=formation.children(d),
            offset_m=(ox, oy), xy_m=xy, lat_deg=np.atleast_1d(lat), lon_deg=np.atleast_1d(lon),
            rtl_alt_m=rtl_alt,
            times_s={"takeoff": takeoff_s, "assembly": assembly_s, "route": route_s,
                     "sampling": sampling_s, "rtl": rtl},
            returns_to=None if to < 0 else int(to), return_alt_m=ret_alt,
        ))

    height = formation.height()
    width = 2.0 * height * req.r_max_m
    path = float(hops[n_fixed:].sum()) if len(hops) else 0.0
    reached = spiral.radius_m(n_spiral)
    disc = math.pi * (reached + width / 2) ** 2
    coverage = {
        "path_m": path,
        "width_m": width,
        "swept_m2": min(path * width + math.pi * (width / 2) ** 2, disc),
        "disc_m2": disc,
        "radius_reached_m": reached,
    }

    plan = Plan(req, frame, formation, full, spiral, n_spiral, centre, n_fixed, vehicles,
                coverage, None, [], rally_xy)
    plan.battery_radius_m = _battery_radius(plan, hop_s, is_sample, cruise)
    plan.warnings = _warnings(plan)
    return plan


def _battery_radius(plan: Plan, hop_s: np.ndarray, is_sample: np.ndarray,
                    cruise: PointMass) -> float | None:
    """The spiral radius at which the worst vehicle must turn back, if the search does not
    fit the battery; ``None`` when it fits."""
    req = plan.request
    if plan.worst.flight_s <= req.battery_s:
        return None
    # time on arrival at (and after sampling) each centre waypoint, then RTL from there
    elapsed = (plan.vehicles[0].times_s["takeoff"] + plan.vehicles[0].times_s["assembly"]
               + np.concatenate([[0.0], np.cumsum(hop_s)])
               + np.cumsum(is_sample) * req.sample_s)
    total = np.zeros(len(elapsed))
    rally_alt = np.array([p[2] for p in req.rally_points_deg], dtype=float)
    for v in plan.vehicles:
        dist, alt, _ = _return_points(v.xy_m, plan.rally_xy_m, rally_alt, v.rtl_alt_m)
        rtl = _rtl_s(alt - req.altitude_m, dist, alt, cruise)
        total = np.maximum(total, elapsed + rtl)
    ok = np.nonzero(total <= req.battery_s)[0]
    ok = ok[ok >= plan.n_fixed]
    if len(ok) == 0:
        return 0.0
    return float(plan.spiral.radius_m(int(ok[-1]) - plan.n_fixed))


def _warnings(plan: Plan) -> list[Warning_]:
    req = plan.request
    out: list[Warning_] = []
    worst = plan.worst
    if worst.flight_s > req.battery_s:
        allowed = plan.battery_radius_m or 0.0
        out.append(Warning_("battery", (
            f"the search does not fit the battery: vehicle {worst.sysid} needs "
            f"{worst.flight_s:.0f} s, the battery lasts {req.battery_s:.0f} s; "
            f"the battery allows a search radius of about {allowed:.0f} m "
            f"(asked {req.search_radius_m:g} m)")))
    elif req.battery_s - worst.flight_s < req.reserve_fraction * req.battery_s:
        margin = req.battery_s - worst.flight_s
        out.append(Warning_("reserve", (
            f"vehicle {worst.sysid} lands with {margin:.0f} s "
            f"({100 * margin / req.battery_s:.0f} %) of battery left, less than the "
            f"{100 * req.reserve_fraction:.0f} % reserve")))
    out.extend(_fence_warnings(plan))
    out.extend(_rally_warnings(plan))
    if req.radio_range_m is not None:
        over = [link for link in plan.formation.links() if link.length_m > req.radio_range_m]
        if over:
            worst_link = max(over, key=lambda link: link.length_m)
            sid = {v.drone: v.sysid for v in plan.vehicles}
            out.append(Warning_("radio_range", (
                f"{len(over)} parent-child link(s) exceed the radio range of "
                f"{req.radio_range_m:g} m (longest {worst_link.length_m:.2f} m, vehicle "
                f"{sid[worst_link.parent]} -> vehicle {sid[worst_link.child]})")))
    return out


def _fence_warnings(plan: Plan) -> list[Warning_]:
    req, fence, frame = plan.request, plan.request.fence, plan.frame
    out: list[Warning_] = []
    if fence.alt_max_m is not None:
        top = max(v.return_alt_m for v in plan.vehicles)
        if req.altitude_m >= fence.alt_max_m:
            out.append(Warning_("fence_alt", (
                f"the survey altitude {req.altitude_m:g} m reaches the fence ceiling "
                f"{fence.alt_max_m:g} m")))
        elif top >= fence.alt_max_m:
            out.append(Warning_("fence_alt", (
                f"the highest return altitude {top:g} m reaches the fence ceiling "
                f"{fence.alt_max_m:g} m")))
        high = [k for k, p in enumerate(req.rally_points_deg, start=1) if p[2] >= fence.alt_max_m]
        if high:
            out.append(Warning_("fence_alt", (
                f"rally point(s) {','.join(map(str, high))} reach the fence ceiling "
                f"{fence.alt_max_m:g} m")))
    zones: list[tuple[str, np.ndarray | None, float | None, bool]] = []
    if fence.radius_m is not None:
        zones.append((f"the {fence.radius_m:g} m fence circle about home", np.zeros((1, 2)),
                      fence.radius_m, True))
    for n, z in enumerate(fence.zones, start=1):
        lat = np.array([v[0] for v in z.vertices_deg])
        lon = np.array([v[1] for v in z.vertices_deg])
        x, y, _ = frame.to_local(lat, lon, np.full(len(lat), req.home.alt_amsl_m))
        pts = np.column_stack((np.atleast_1d(x), np.atleast_1d(y)))
        what = f"{'inclusion' if z.inclusion else 'exclusion'} {z.kind} {n} of the fence file"
        zones.append((what, pts, z.radius_m, z.inclusion))
    if not zones:
        return out
    for what, pts, radius, inclusion in zones:
        bad_vehicles = []
        worst_m = 0.0
        for v in plan.vehicles:
            track = _densify(np.vstack([[0.0, 0.0], v.xy_m, [0.0, 0.0]]), FENCE_CHECK_STEP_M)
            if radius is not None:
                d = np.hypot(track[:, 0] - pts[0, 0], track[:, 1] - pts[0, 1])
                inside = d <= radius
                worst_m = max(worst_m, float(d.max()) if inclusion else 0.0)
            else:
                inside = _inside_polygon(track, pts)
            bad = ~inside if inclusion else inside
            if bad.any():
                bad_vehicles.append(v.sysid)
        if bad_vehicles:
            verb = "leave" if inclusion else "enter"
            far = (f" (up to {worst_m:.0f} m from its centre)" if radius is not None and inclusion
                   else "")
            ids = ",".join(map(str, bad_vehicles[:8])) + ("..." if len(bad_vehicles) > 8 else "")
            out.append(Warning_("fence", (
                f"the tracks of {len(bad_vehicles)} vehicle(s) ({ids}) {verb} {what}{far}")))
        if len(plan.rally_xy_m):
            r = plan.rally_xy_m
            if radius is not None:
                inside = np.hypot(r[:, 0] - pts[0, 0], r[:, 1] - pts[0, 1]) <= radius
            else:
                inside = _inside_polygon(r, pts)
            bad = np.flatnonzero(~inside if inclusion else inside) + 1
            if len(bad):
                out.append(Warning_("fence", (
                    f"rally point(s) {','.join(map(str, bad.tolist()))} "
                    f"{'outside' if inclusion else 'inside'} {what}")))
    return out


def _rally_warnings(plan: Plan) -> list[Warning_]:
    """Rally points so high that the vehicles returning to them lose their stagger."""
    out = []
    for k, (_lat, _lon, alt) in enumerate(plan.request.rally_points_deg, start=1):
        low = [v.sysid for v in plan.vehicles if v.rtl_alt_m < alt]
        if len(low) >= 2:
            ids = ",".join(map(str, low[:8])) + ("..." if len(low) > 8 else "")
            lowest = min(v.rtl_alt_m for v in plan.vehicles)
            out.append(Warning_("rally", (
                f"rally point {k} at {alt:g} m is above the RTL_ALT of {len(low)} vehicles "
                f"({ids}): returning to it they would fly at the same altitude (give it "
                f"{lowest:g} m or less to keep the return altitudes staggered)")))
    return out
