"""File formats of ``locus plan``: QGC WPL 110, QGroundControl ``.plan`` and the fleet
manifest out; WPL 110 and ``.plan`` in (fences, fixed waypoints, rally points).

Writers turn a :class:`~gcs.plan.Plan` into text or JSON-able documents; readers turn text
into items and fence zones, raising :class:`PlanFileError` with one line that names the
file and the line (WPL) or the JSON path (``.plan``) at fault. No file is opened here: the
command line reads and writes (:mod:`gcs.cli.plan`).

Conventions followed (ArduPilot, QGroundControl):

* WPL 110: a ``QGC WPL 110`` line, then one tab-separated line per item: ``seq current
  frame command p1 p2 p3 p4 lat lon alt autocontinue``. Item 0 is home (frame 0, absolute
  altitude AMSL), as ArduPilot stores it and Mission Planner / MAVProxy write it; then
  NAV_TAKEOFF, DO_CHANGE_SPEED, one NAV_WAYPOINT per waypoint (frame 3, altitude above
  home, ``p1`` the hold time: the CO2 sample), NAV_RETURN_TO_LAUNCH.
* ``.plan``: ``fileType "Plan"``, mission version 2 with ``firmwareType`` 3 (ArduPilot),
  ``vehicleType`` 2 (quadrotor), ``plannedHomePosition`` and ``SimpleItem`` items *without*
  home (QGroundControl and MAVSDK's ``MissionRaw`` import insert it as item 0 for
  ArduPilot); ``geoFence`` version 2 (circles and polygons, ``[lat, lon]``),
  ``rallyPoints`` version 2 (``points``: ``[lat, lon, alt]``, altitude above home).
* Fence and rally files for MAVProxy's ``fence load`` and ``rally load`` (pymavlink's
  ``MissionItemProtocol_Fence`` / ``_Rally`` read them, as ``fence save`` / ``rally save``
  write them): WPL 110 without a home item. Fence: one item per circle
  (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION/EXCLUSION, ``p1`` the radius) and per polygon vertex
  (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION, ``p1`` the vertex count), frame 0;
  the circle about home (``FENCE_RADIUS``) is written as an inclusion circle, as in the
  ``.plan``. Rally: one MAV_CMD_NAV_RALLY_POINT per point, frame 3 (altitude above home).
* GeoJSON (RFC 7946) and KML 2.2 of a plan are written by the one output package, as a
  flight's are (:func:`gcs.outputs.geojson.plan_geojson`, :func:`gcs.outputs.kml.plan_kml`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from gcs.plan import FenceZone, Plan, VehiclePlan

# MAVLink numbers used here (common.xml), as plain ints: this module does not load pymavlink
from locus_mavlink.enums import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MAV_CMD_NAV_RALLY_POINT,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    MAV_FRAME_MISSION,
    MAV_TYPE_QUADROTOR,
)

__all__ = [
    "MANIFEST_SCHEMA_VERSION",
    "PlanFileError",
    "WplItem",
    "fence_items",
    "manifest_doc",
    "mission_items",
    "parse_fence",
    "parse_qgc_plan",
    "parse_rally",
    "parse_waypoints",
    "parse_wpl",
    "qgc_plan_doc",
    "rally_items",
    "vehicle_file_stem",
    "wpl_text",
]

MANIFEST_SCHEMA_VERSION = 1
GROUND_STATION = "LoCUS ground station"

_GLOBAL_FRAMES = {MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_INT,
                  MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV_FRAME_GLOBAL_TERRAIN_ALT,
                  MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_RELATIVE_FRAMES = {MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
RALLY_PARAMS = {"RALLY_LIMIT_KM": 0.3, "RALLY_INCL_HOME": 1}
"""The ArduPilot rally parameters the plan's return legs assume (their defaults)."""


class PlanFileError(ValueError):
    """A malformed plan, waypoint or fence file; one line naming the file and where."""


@dataclass(frozen=True, slots=True)
class WplItem:
    """One mission item as WPL 110 and ``.plan`` store it: ``params[4:7]`` are latitude,
    longitude (degrees) and altitude (metres, in ``frame``)."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    current: int = 0
    autocontinue: int = 1


def vehicle_file_stem(v: VehiclePlan) -> str:
    """``vehicle_01``: the base name of a vehicle's files (by system id)."""
    return f"vehicle_{v.sysid:02d}"


# ------------------------------------------------------------------------ writers


def mission_items(plan: Plan, v: VehiclePlan) -> list[WplItem]:
    """The vehicle's mission, home first (ArduPilot's item 0)."""
    req = plan.request
    home = req.home
    alt = req.altitude_m
    items = [
        WplItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT,
                (0, 0, 0, 0, home.lat_deg, home.lon_deg, home.alt_amsl_m), current=1),
        WplItem(1, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_TAKEOFF,
                (0, 0, 0, 0, home.lat_deg, home.lon_deg, alt)),
        WplItem(2, MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED,
                (1, req.speed_m_s, -1, 0, 0, 0, 0)),
    ]
    for k, (lat, lon) in enumerate(zip(v.lat_deg.tolist(), v.lon_deg.tolist())):
        hold = req.sample_s if k >= plan.n_fixed else 0.0
        items.append(WplItem(len(items), MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT,
                             (hold, 0, 0, 0, lat, lon, alt)))
    items.append(WplItem(len(items), MAV_FRAME_MISSION, MAV_CMD_NAV_RETURN_TO_LAUNCH,
                         (0, 0, 0, 0, 0, 0, 0)))
    return items


def _num(x: float) -> str:
    return f"{x:.8f}"


def wpl_text(items: list[WplItem]) -> str:
    """QGC WPL 110 text of ``items`` (home first)."""
    lines = ["QGC WPL 110"]
    for it in items:
        p = it.params
        lines.append("\t".join([str(it.seq), str(it.current), str(it.frame), str(it.command),
                                *(_num(x) for x in p[:4]), _num(p[4]), _num(p[5]),
                                f"{p[6]:.6f}", str(it.autocontinue)]))
    return "\n".join(lines) + "\n"


def fence_items(plan: Plan) -> list[WplItem]:
    """The fence as mission items (MAV_MISSION_TYPE_FENCE), for MAVProxy's ``fence load``:
    the circle about home, then every zone; empty when the fence has neither."""
    fence, home = plan.request.fence, plan.request.home
    items: list[WplItem] = []

    def add(command: int, p1: float, lat: float, lon: float) -> None:
        items.append(WplItem(len(items), MAV_FRAME_GLOBAL, command, (p1, 0, 0, 0, lat, lon, 0)))

    if fence.radius_m is not None:
        add(MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, fence.radius_m, home.lat_deg, home.lon_deg)
    for z in fence.zones:
        if z.kind == "circle":
            add(MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if z.inclusion else MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                z.radius_m, *z.vertices_deg[0])
        else:
            command = (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if z.inclusion
                       else MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
            for lat, lon in z.vertices_deg:
                add(command, len(z.vertices_deg), lat, lon)
    return items


def rally_items(plan: Plan) -> list[WplItem]:
    """The rally points as mission items (MAV_MISSION_TYPE_RALLY), for MAVProxy's
    ``rally load``: MAV_CMD_NAV_RALLY_POINT, altitude above home."""
    return [WplItem(k, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_RALLY_POINT,
                    (0, 0, 0, 0, lat, lon, alt), autocontinue=0)
            for k, (lat, lon, alt) in enumerate(plan.request.rally_points_deg)]


def _fence_doc(plan: Plan) -> dict[str, Any]:
    fence, home = plan.request.fence, plan.request.home
    circles = []
    polygons = []
    if fence.radius_m is not None:
        circles.append({"circle": {"center": [home.lat_deg, home.lon_deg],
                                   "radius": fence.radius_m},
                        "inclusion": True, "version": 1})
    for z in fence.zones:
        if z.kind == "circle":
            circles.append({"circle": {"center": list(z.vertices_deg[0]), "radius": z.radius_m},
                            "inclusion": z.inclusion, "version": 1})
        else:
            polygons.append({"inclusion": z.inclusion,
                             "polygon": [list(p) for p in z.vertices_deg], "version": 1})
    return {"circles": circles, "polygons": polygons, "version": 2}


def qgc_plan_doc(plan: Plan, v: VehiclePlan) -> dict[str, Any]:
    """The vehicle's QGroundControl ``.plan`` document (home as ``plannedHomePosition``)."""
    req = plan.request
    items = []
    for jump_id, it in enumerate(mission_items(plan, v)[1:], start=1):
        doc: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": it.command,
            "doJumpId": jump_id,
            "frame": it.frame,
            "params": [float(x) for x in it.params],
            "type": "SimpleItem",
        }
        if it.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT:
            doc.update({"AMSLAltAboveTerrain": None, "Altitude": it.params[6], "AltitudeMode": 1})
        items.append(doc)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": GROUND_STATION,
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": req.speed_m_s,
            "hoverSpeed": req.speed_m_s,
            "plannedHomePosition": [req.home.lat_deg, req.home.lon_deg, req.home.alt_amsl_m],
            "items": items,
        },
        "geoFence": _fence_doc(plan),
        "rallyPoints": {"points": [[lat, lon, alt] for lat, lon, alt in req.rally_points_deg],
                        "version": 2},
    }


def _r(x: float, nd: int = 3) -> float:
    return round(float(x), nd) + 0.0


def manifest_doc(plan: Plan, files: dict[int, dict[str, str]] | None = None) -> dict[str, Any]:
    """The fleet manifest: parameters, formation, spiral, time budget, per-vehicle
    parameters and files, warnings. ``files`` maps sysid to ``{"waypoints": name, ...}``.

    Autopilot parameters are in ArduPilot's own units (``RTL_ALT`` and ``WPNAV_SPEED`` in
    centimetres and cm/s, ``FENCE_RADIUS`` and ``FENCE_ALT_MAX`` in metres).
    """
    req, f = plan.request, plan.formation
    fence = req.fence
    sid = {v.drone: v.sysid for v in plan.vehicles}
    lay = f.layout
    longest = f.longest_link()
    worst = plan.worst
    vehicles = []
    for v in plan.vehicles:
        params: dict[str, float] = {
            "SYSID_THISMAV": v.sysid,
            "RTL_ALT": round(v.rtl_alt_m * 100),
            "WPNAV_SPEED": round(req.speed_m_s * 100),
            "FENCE_ENABLE": int(fence.enabled),
        }
        if fence.enabled:
            params["FENCE_TYPE"] = fence.fence_type
        if fence.radius_m is not None:
            params["FENCE_RADIUS"] = fence.radius_m
        if fence.alt_max_m is not None:
            params["FENCE_ALT_MAX"] = fence.alt_max_m
        if req.rally_points_deg:
            params.update(RALLY_PARAMS)
        vehicles.append({
            "sysid": v.sysid,
            "drone": v.drone,
            "slot": v.slot,
            "level": v.level,
            "parent_sysid": None if v.parent is None else sid[v.parent],
            "children_sysids": [sid[c] for c in v.children],
            "heir_sysid": None if v.heir is None else sid[v.heir],
            "offset_m": [_r(v.offset_m[0], 6), _r(v.offset_m[1], 6)],
            "rtl_alt_m": v.rtl_alt_m,
            "returns_to": "home" if v.returns_to is None else f"rally point {v.returns_to + 1}",
            "return_alt_m": v.return_alt_m,
            "waypoints": len(v.xy_m),
            "first_waypoint_deg": [float(v.lat_deg[0]), float(v.lon_deg[0])],
            "flight": {**{f"{k}_s": _r(t, 1) for k, t in v.times_s.items()},
                       "total_s": _r(v.flight_s, 1),
                       "margin_s": _r(req.battery_s - v.flight_s, 1)},
            "params": params,
            "files": (files or {}).get(v.sysid, {}),
        })
    return {
        "schema_version": MANIFEST_SCHEMA_VERSION,
        "kind": "locus-fleet-manifest",
        "generator": GROUND_STATION,
        "home": {"lat_deg": req.home.lat_deg, "lon_deg": req.home.lon_deg,
                 "alt_amsl_m": req.home.alt_amsl_m},
        "parameters": {
            "drones": req.drones,
            "r_min_m": req.r_min_m,
            "r_max_m": req.r_max_m,
            "packing": req.packing,
            "altitude_m": req.altitude_m,
            "search_radius_m": req.search_radius_m,
            "speed_m_s": req.speed_m_s,
            "battery_s": req.battery_s,
            "sample_s": req.sample_s,
            "reserve_fraction": req.reserve_fraction,
            "radio_range_m": req.radio_range_m,
            "fixed_waypoints": len(req.fixed_waypoints_deg),
        },
        "formation": {
            "levels": [{"level": k, "slots": n, "radius_m": k * req.r_max_m}
                       for k, n in enumerate(lay.counts)],
            "height": f.height(),
            "full_levels": plan.full_levels,
            "longest_link": None if longest is None else {
                "parent_sysid": sid[longest.parent], "child_sysid": sid[longest.child],
                "length_m": _r(longest.length_m, 6)},
            "slots": [{"slot": s, "level": int(lay.level[s]), "x_m": _r(lay.x_m[s], 6),
                       "y_m": _r(lay.y_m[s], 6),
                       "parent_slot": None if lay.parent[s] < 0 else int(lay.parent[s]),
                       "sysid": None if f.drone_at(s) is None else sid[f.drone_at(s)]}
                      for s in range(lay.level_start[f.height() + 1])],
        },
        "spiral": {
            "r_s_m": plan.spiral.r_s_m,
            "b_m_per_rad": plan.spiral.b_m_per_rad,
            "step_deg": math.degrees(plan.spiral.step_rad),
            "arm_spacing_m": plan.spiral.arm_spacing_m,
            "waypoints": plan.spiral_waypoints,
            "centre_deg": [float(x) for x in plan.frame.to_global(
                *plan.centre_xy_m[plan.n_fixed], 0.0)[:2]],
        },
        "coverage": {k: _r(x, 1) for k, x in plan.coverage.items()},
        "fence": {
            "enabled": fence.enabled,
            "radius_m": fence.radius_m,
            "alt_max_m": fence.alt_max_m,
            "zones": [{"kind": z.kind, "inclusion": z.inclusion,
                       "vertices_deg": [list(p) for p in z.vertices_deg],
                       "radius_m": z.radius_m} for z in fence.zones],
        },
        "rally_points": [{"lat_deg": lat, "lon_deg": lon, "alt_m": alt}
                         for lat, lon, alt in req.rally_points_deg],
        "flight": {
            "battery_s": req.battery_s,
            "worst_sysid": worst.sysid,
            "worst_total_s": _r(worst.flight_s, 1),
            "margin_s": _r(req.battery_s - worst.flight_s, 1),
            "fits_battery": worst.flight_s <= req.battery_s,
            "battery_radius_m": None if plan.battery_radius_m is None
            else _r(plan.battery_radius_m, 1),
        },
        "vehicles": vehicles,
        "warnings": [{"kind": w.kind, "message": w.message} for w in plan.warnings],
    }


# ------------------------------------------------------------------------ readers


def _finite(x: float) -> bool:
    return math.isfinite(x)


def parse_wpl(text: str, name: str) -> list[WplItem]:
    """Items of a QGC WPL 110 file (``#`` comment lines and blank lines skipped).

    Raises:
        PlanFileError: ``name: line N: ...`` for a bad header, field count or number.
    """
    lines = text.splitlines()
    if not lines or lines[0].strip() != "QGC WPL 110":
        first = lines[0].strip()[:40] if lines else ""
        raise PlanFileError(f"{name}: line 1: expected the header 'QGC WPL 110', got {first!r}")
    items = []
    for no, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split("\t") if "\t" in line else line.split()
        fields = [f.strip() for f in fields]
        if len(fields) != 12:
            raise PlanFileError(f"{name}: line {no}: expected 12 tab-separated fields "
                                f"(seq current frame command p1..p4 lat lon alt autocontinue), "
                                f"got {len(fields)}")
        try:
            seq, current, frame, command = (int(f) for f in fields[:4])
            autocontinue = int(fields[11])
        except ValueError:
            raise PlanFileError(f"{name}: line {no}: seq, current, frame, command and "
                                "autocontinue must be whole numbers") from None
        try:
            params = tuple(float(f) for f in fields[4:11])
        except ValueError:
            raise PlanFileError(f"{name}: line {no}: p1..p4, lat, lon and alt must be numbers") from None
        if seq != len(items):
            raise PlanFileError(f"{name}: line {no}: item number {seq}, expected {len(items)}")
        items.append(WplItem(seq, frame, command, params, current, autocontinue))  # type: ignore[arg-type]
    if not items:
        raise PlanFileError(f"{name}: no mission items after the header")
    return items


def _at(name: str, path: str, what: str) -> PlanFileError:
    return PlanFileError(f"{name}: {path}: {what}")


def _load_json(text: str, name: str) -> dict[str, Any]:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{name}: line {exc.lineno}, column {exc.colno}: not JSON: "
                            f"{exc.msg}") from None
    if not isinstance(doc, dict):
        raise _at(name, "$", "expected a JSON object")
    if doc.get("fileType") != "Plan":
        raise _at(name, "$.fileType", f'expected "Plan", got {json.dumps(doc.get("fileType"))}')
    return doc


def _number(value: Any, name: str, path: str) -> float:
    if value is None:
        return math.nan  # QGroundControl writes NaN parameters as null
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _at(name, path, f"expected a number, got {json.dumps(value)}")
    return float(value)


def _latlon(value: Any, name: str, path: str) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) < 2:
        raise _at(name, path, f"expected [lat, lon], got {json.dumps(value)}")
    lat, lon = _number(value[0], name, f"{path}[0]"), _number(value[1], name, f"{path}[1]")
    if not (-90 <= lat <= 90):
        raise _at(name, f"{path}[0]", f"latitude {lat:g} is not in [-90, 90]")
    if not (-180 <= lon <= 180):
        raise _at(name, f"{path}[1]", f"longitude {lon:g} is not in [-180, 180]")
    return lat, lon


def parse_qgc_plan(text: str, name: str) -> tuple[list[WplItem], list[FenceZone]]:
    """The mission items (``SimpleItem``s, home not included) and fence zones of a
    QGroundControl ``.plan`` document.

    Raises:
        PlanFileError: ``name: $.mission.items[3].params: ...`` naming the JSON path.
    """
    doc = _load_json(text, name)
    items: list[WplItem] = []
    mission = doc.get("mission", {})
    if not isinstance(mission, dict):
        raise _at(name, "$.mission", "expected an object")
    raw_items = mission.get("items", [])
    if not isinstance(raw_items, list):
        raise _at(name, "$.mission.items", "expected a list")
    for k, it in enumerate(raw_items):
        path = f"$.mission.items[{k}]"
        if not isinstance(it, dict):
            raise _at(name, path, "expected an object")
        if it.get("type") != "SimpleItem":
            raise _at(name, f"{path}.type", f"only SimpleItem is supported, got "
                      f"{json.dumps(it.get('type'))} (flatten complex items in QGroundControl)")
        for key in ("command", "frame"):
            v = it.get(key)
            if isinstance(v, bool) or not isinstance(v, int):
                raise _at(name, f"{path}.{key}", f"expected a whole number, got {json.dumps(v)}")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise _at(name, f"{path}.params", f"expected a list of 7 numbers, got {json.dumps(params)}")
        values = tuple(_number(p, name, f"{path}.params[{i}]") for i, p in enumerate(params))
        ac = it.get("autoContinue", True)
        if not isinstance(ac, bool):
            raise _at(name, f"{path}.autoContinue", f"expected true or false, got {json.dumps(ac)}")
        items.append(WplItem(k + 1, it["frame"], it["command"], values, 0, int(ac)))  # type: ignore[arg-type]
    zones: list[FenceZone] = []
    fence = doc.get("geoFence", {})
    if not isinstance(fence, dict):
        raise _at(name, "$.geoFence", "expected an object")
    for k, c in enumerate(fence.get("circles", []) or []):
        path = f"$.geoFence.circles[{k}]"
        circle = c.get("circle") if isinstance(c, dict) else None
        if not isinstance(circle, dict):
            raise _at(name, f"{path}.circle", "expected an object with center and radius")
        centre = _latlon(circle.get("center"), name, f"{path}.circle.center")
        radius = _number(circle.get("radius"), name, f"{path}.circle.radius")
        if not (_finite(radius) and radius > 0):
            raise _at(name, f"{path}.circle.radius", f"expected a radius > 0, got {radius:g}")
        zones.append(FenceZone("circle", bool(c.get("inclusion", True)), (centre,), radius))
    for k, p in enumerate(fence.get("polygons", []) or []):
        path = f"$.geoFence.polygons[{k}]"
        verts = p.get("polygon") if isinstance(p, dict) else None
        if not isinstance(verts, list) or len(verts) < 3:
            raise _at(name, f"{path}.polygon", "expected a list of at least 3 [lat, lon] vertices")
        vertices = tuple(_latlon(v, name, f"{path}.polygon[{i}]") for i, v in enumerate(verts))
        zones.append(FenceZone("polygon", bool(p.get("inclusion", True)), vertices))
    return items, zones


def _wpl_fence_zones(items: list[WplItem], name: str) -> list[FenceZone]:
    zones: list[FenceZone] = []
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in (MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            if not it.params[0] > 0:
                raise PlanFileError(f"{name}: item {it.seq}: fence circle radius (p1) must be > 0")
            zones.append(FenceZone("circle", it.command == MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                   ((it.params[4], it.params[5]),), it.params[0]))
            k += 1
        elif it.command in (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                            MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            n = int(it.params[0])
            group = items[k:k + n]
            if n < 3 or len(group) < n or any(g.command != it.command for g in group):
                raise PlanFileError(f"{name}: item {it.seq}: a fence polygon of {n} vertices "
                                    "needs that many consecutive vertex items (at least 3)")
            zones.append(FenceZone("polygon", it.command == MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                   tuple((g.params[4], g.params[5]) for g in group)))
            k += n
        else:
            k += 1
    return zones


def _is_plan(text: str) -> bool:
    return text.lstrip().startswith("{")


def parse_fence(text: str, name: str) -> list[FenceZone]:
    """Fence zones of a ``.plan`` (``geoFence``) or WPL 110 file (fence items 5001-5004,
    as MAVProxy's ``fence save`` writes them).

    Raises:
        PlanFileError: malformed, or no fence zone in it.
    """
    try:
        if _is_plan(text):
            zones = parse_qgc_plan(text, name)[1]
        else:
            zones = _wpl_fence_zones(parse_wpl(text, name), name)
    except PlanFileError:
        raise
    except ValueError as exc:  # a FenceZone's own checks
        raise PlanFileError(f"{name}: {exc}") from None
    if not zones:
        raise PlanFileError(f"{name}: no fence zone in it (a .plan needs geoFence circles or "
                            "polygons, a waypoint file fence items 5001-5004)")
    return zones


def parse_waypoints(text: str, name: str) -> list[tuple[float, float]]:
    """The NAV_WAYPOINT positions ``(lat, lon)`` of a ``.plan`` or WPL 110 file, in order
    (a WPL file's item 0 is home, as ArduPilot has it, and is skipped).

    Raises:
        PlanFileError: malformed, a waypoint with no position, or no waypoint in it.
    """
    if _is_plan(text):
        items = parse_qgc_plan(text, name)[0]
        where = "$.mission.items[{}]"
        offset = 1
    else:
        items = parse_wpl(text, name)[1:]
        where = "item {}"
        offset = 0
    out = []
    for it in items:
        if it.command != MAV_CMD_NAV_WAYPOINT:
            continue
        label = where.format(it.seq - offset)
        if it.frame not in _GLOBAL_FRAMES:
            raise PlanFileError(f"{name}: {label}: waypoint frame {it.frame} is not a global frame")
        lat, lon = it.params[4], it.params[5]
        if not (_finite(lat) and _finite(lon)) or (lat == 0 and lon == 0):
            raise PlanFileError(f"{name}: {label}: waypoint has no position")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise PlanFileError(f"{name}: {label}: {lat:g}, {lon:g} is not a latitude, longitude")
        out.append((lat, lon))
    if not out:
        raise PlanFileError(f"{name}: no NAV_WAYPOINT items in it")
    return out


def _plan_rally(doc: dict[str, Any], name: str) -> list[tuple[float, float, float | None]]:
    rally = doc.get("rallyPoints", {})
    if not isinstance(rally, dict):
        raise _at(name, "$.rallyPoints", "expected an object")
    points = rally.get("points", []) or []
    if not isinstance(points, list):
        raise _at(name, "$.rallyPoints.points", "expected a list of [lat, lon, alt]")
    out = []
    for k, p in enumerate(points):
        path = f"$.rallyPoints.points[{k}]"
        lat, lon = _latlon(p, name, path)
        alt = _number(p[2], name, f"{path}[2]") if len(p) > 2 else None
        if alt is not None and not math.isfinite(alt):
            alt = None
        out.append((lat, lon, alt))
    return out


def _legacy_rally(text: str, name: str) -> list[tuple[float, float, float | None]]:
    """MAVProxy's old rally file: ``RALLY lat lon alt break_alt land_dir flags`` lines."""
    out = []
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if fields[0].upper() != "RALLY" or len(fields) != 7:
            raise PlanFileError(f"{name}: line {no}: expected 'RALLY lat lon alt break_alt "
                                f"land_dir flags' (MAVProxy's rally file) or a QGC WPL 110 or "
                                f".plan file, got {line[:40]!r}")
        try:
            lat, lon, alt = (float(f) for f in fields[1:4])
        except ValueError:
            raise PlanFileError(f"{name}: line {no}: lat, lon and alt must be numbers") from None
        out.append((lat, lon, alt))
    return out


def parse_rally(text: str, name: str) -> list[tuple[float, float, float | None]]:
    """Rally points ``(lat, lon, alt above home or None)`` of a ``.plan`` (``rallyPoints``),
    a WPL 110 file of MAV_CMD_NAV_RALLY_POINT items (MAVProxy's ``rally save``) or
    MAVProxy's older ``RALLY ...`` file.

    Raises:
        PlanFileError: malformed, an altitude not above home, or no rally point in it.
    """
    if _is_plan(text):
        points = _plan_rally(_load_json(text, name), name)
    elif text.lstrip().startswith("QGC WPL"):
        points = []
        for it in parse_wpl(text, name):
            if it.command != MAV_CMD_NAV_RALLY_POINT:
                continue
            if it.frame not in _RELATIVE_FRAMES:
                raise PlanFileError(f"{name}: item {it.seq}: rally point frame {it.frame}: only "
                                    "altitudes above home (frame 3 or 6) are supported")
            points.append((it.params[4], it.params[5], it.params[6]))
    else:
        points = _legacy_rally(text, name)
    for k, (lat, lon, _alt) in enumerate(points, start=1):
        if not (_finite(lat) and _finite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180) or (
                lat == 0 and lon == 0):
            raise PlanFileError(f"{name}: rally point {k}: {lat:g}, {lon:g} is not a latitude, longitude")
    if not points:
        raise PlanFileError(f"{name}: no rally point in it (a .plan needs rallyPoints.points, a "
                            "waypoint file MAV_CMD_NAV_RALLY_POINT items 5100)")
    return points
