"""The GeoJSON files: ``flight.geojson`` (a flight, live or replayed) and ``plan.geojson``.

RFC 7946: one FeatureCollection, positions ``[lon, lat]`` or ``[lon, lat, alt]`` (altitude
metres AMSL), polygon rings closed and counter-clockwise, strict JSON (no NaN: a value that
is unknown is ``null``). QGIS, geojson.io and GDAL read them as they are.

A flight (:func:`write_flight_geojson`) is, in this order: one Point per CO2 sample
(``kind="sample"``: t_s, sysid, co2_ppm, alt_rel_m, waypoint; a sample without a position
has a null geometry), one LineString per vehicle track (``kind="track"``: sysid, points,
t_start_s, t_end_s; a Point when the vehicle has a single track point), then the marked
points (:func:`gcs.flightdata.marked_points`): ``estimate`` (the maximum found) or
``best_reading``, ``true_max``, ``fit_max``, ``fit_source``. The text is written a chunk of
rows at a time, never as a whole document in memory.

A plan (:func:`plan_geojson`): home, the swarm centre's route, every vehicle's track and
waypoints, rally points, the fence zones.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from gcs.flightdata import FlightData
from gcs.plan import Plan, VehiclePlan, circle_vertices_deg
from missions import strict_json

__all__ = ["build_geojson", "flight_geojson_text", "plan_geojson", "position",
           "write_flight_geojson"]

DEG_DECIMALS = 8
ALT_DECIMALS = 3


def position(lon, lat, alt=None) -> list[float] | None:
    """An RFC 7946 position ``[lon, lat(, alt)]`` (rounded), or None when lon/lat are not finite."""
    if not (math.isfinite(lon) and math.isfinite(lat)):
        return None
    p = [round(float(lon), DEG_DECIMALS), round(float(lat), DEG_DECIMALS)]
    if alt is not None and math.isfinite(alt):
        p.append(round(float(alt), ALT_DECIMALS))
    return p


def _dumps(obj) -> str:
    return strict_json.dumps(obj, compact=True, nonfinite="null")


def _num(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _rows(a: np.ndarray, block: int = 8192) -> Iterator[list]:
    """The rows of ``a`` as lists of Python numbers, a block at a time (bounded memory)."""
    for i in range(0, len(a), block):
        yield from a[i:i + block].tolist()


def _track_feature_text(data: FlightData, sysid: int) -> Iterator[str]:
    """One vehicle's track as a GeoJSON Feature's text, its coordinates written a chunk at a
    time."""
    points, first_t, last_t, single = 0, None, None, None
    for pts in data.tracks.of(sysid):  # how many coordinates: LineString, Point or nothing
        ok = np.isfinite(pts[:, 3]) & np.isfinite(pts[:, 2])
        points += int(np.count_nonzero(ok))
        if first_t is None and len(pts):
            first_t = float(pts[0, 0])
        if len(pts):
            last_t = float(pts[-1, 0])
        if single is None and ok.any():
            p = pts[np.flatnonzero(ok)[0]]
            single = position(p[3], p[2], p[4])
    if not points:
        return
    if points == 1:
        yield '{"type":"Feature","geometry":' + _dumps({"type": "Point", "coordinates": single})
    else:
        yield '{"type":"Feature","geometry":{"type":"LineString","coordinates":['
        sep = ""
        for pts in data.tracks.of(sysid):
            coords = [c for c in (position(p[3], p[2], p[4]) for p in _rows(pts)) if c is not None]
            if coords:
                yield sep + ",".join(_dumps(c) for c in coords)
                sep = ","
        yield "]}"
    yield ',"properties":' + _dumps({"kind": "track", "sysid": sysid, "points": points,
                                     "t_start_s": first_t, "t_end_s": last_t}) + "}"


def flight_geojson_text(data: FlightData) -> Iterator[str]:
    """The flight's FeatureCollection as text, a piece at a time (see the module docstring)."""
    yield '{"type":"FeatureCollection","features":['
    sep = ""
    alt0 = None if data.origin is None else float(data.origin[2])
    for chunk in data.samples.chunks():
        for r in _rows(chunk):
            p = position(r[3], r[2], None if alt0 is None else alt0 + r[4])
            yield sep + _dumps({"type": "Feature",
                                "geometry": None if p is None else {"type": "Point", "coordinates": p},
                                "properties": {"kind": "sample", "t_s": _num(r[0]), "sysid": int(r[1]),
                                               "co2_ppm": _num(r[7]), "alt_rel_m": _num(r[4]),
                                               "waypoint": int(r[9]) if math.isfinite(r[9]) else None}})
            sep = ","
    for sysid in data.tracks.order():
        first = True
        for part in _track_feature_text(data, sysid):
            yield (sep if first else "") + part
            first = False
        if not first:
            sep = ","
    for m in data.points:
        yield sep + _dumps({"type": "Feature",
                            "geometry": {"type": "Point", "coordinates": position(m["lon_deg"], m["lat_deg"])},
                            "properties": {"kind": m["kind"], **m["properties"]}})
        sep = ","
    yield "]}\n"


def write_flight_geojson(f, data: FlightData) -> None:
    """Write ``flight.geojson`` of ``data`` to the text file ``f``."""
    f.writelines(flight_geojson_text(data))


def build_geojson(data: FlightData) -> dict:
    """The flight's FeatureCollection as a document (in memory)."""
    return json.loads("".join(flight_geojson_text(data)))


# --------------------------------------------------------------------------- plans


def fence_rings(plan: Plan) -> list[tuple[str, bool, list[tuple[float, float]]]]:
    """Every fence zone as a ring of ``(lat, lon)`` (circles as 72-gons): name, inclusion."""
    fence, home = plan.request.fence, plan.request.home
    rings = []
    if fence.radius_m is not None:
        rings.append((f"fence circle {fence.radius_m:g} m", True,
                      circle_vertices_deg(plan.frame, (home.lat_deg, home.lon_deg),
                                          fence.radius_m)))
    for n, z in enumerate(fence.zones, start=1):
        ring = (circle_vertices_deg(plan.frame, z.vertices_deg[0], z.radius_m)
                if z.kind == "circle" else list(z.vertices_deg))
        rings.append((f"fence zone {n} ({'inclusion' if z.inclusion else 'exclusion'} {z.kind})",
                      z.inclusion, ring))
    return rings


def ccw(ring: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The ring counter-clockwise in (lon, lat), as RFC 7946 asks of exterior rings."""
    lon = np.array([p[1] for p in ring])
    lat = np.array([p[0] for p in ring])
    area2 = float(np.sum(lon * np.roll(lat, -1) - np.roll(lon, -1) * lat))
    return ring if area2 > 0 else ring[::-1]


def vehicle_track(plan: Plan, v: VehiclePlan) -> list[tuple[float, float, float]]:
    """Home, the waypoints and home again as (lon, lat, alt AMSL)."""
    home = plan.request.home
    alt = home.alt_amsl_m + plan.request.altitude_m
    pts = [(home.lon_deg, home.lat_deg, home.alt_amsl_m)]
    pts += [(lon, lat, alt) for lat, lon in zip(v.lat_deg.tolist(), v.lon_deg.tolist())]
    pts.append((home.lon_deg, home.lat_deg, home.alt_amsl_m))
    return pts


def centre_route(plan: Plan) -> list[tuple[float, float, float]]:
    alt = plan.request.home.alt_amsl_m + plan.request.altitude_m
    lat, lon, _ = plan.frame.to_global(plan.centre_xy_m[:, 0], plan.centre_xy_m[:, 1], 0.0)
    return [(lo, la, alt) for la, lo in zip(np.atleast_1d(lat).tolist(),
                                            np.atleast_1d(lon).tolist())]


def plan_geojson(plan: Plan) -> dict[str, Any]:
    """The plan as an RFC 7946 FeatureCollection: home, the swarm centre's route, every
    vehicle's track and waypoints, the fence zones."""
    home = plan.request.home
    features: list[dict[str, Any]] = [{
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [home.lon_deg, home.lat_deg, home.alt_amsl_m]},
        "properties": {"name": "home", "role": "home"},
    }, {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [list(p) for p in centre_route(plan)]},
        "properties": {"name": "swarm centre", "role": "centre", "waypoints": len(plan.centre_xy_m)},
    }]
    for v in plan.vehicles:
        track = vehicle_track(plan, v)
        props = {"sysid": v.sysid, "slot": v.slot, "level": v.level,
                 "rtl_alt_m": v.rtl_alt_m, "flight_s": round(v.flight_s, 1)}
        features.append({"type": "Feature",
                         "geometry": {"type": "LineString", "coordinates": [list(p) for p in track]},
                         "properties": {"name": f"vehicle {v.sysid} track", "role": "track", **props}})
        features.append({"type": "Feature",
                         "geometry": {"type": "MultiPoint",
                                      "coordinates": [list(p) for p in track[1:-1]]},
                         "properties": {"name": f"vehicle {v.sysid} waypoints", "role": "waypoints",
                                        **props}})
    for k, (lat, lon, alt) in enumerate(plan.request.rally_points_deg, start=1):
        features.append({"type": "Feature",
                         "geometry": {"type": "Point", "coordinates": [lon, lat, home.alt_amsl_m + alt]},
                         "properties": {"name": f"rally point {k}", "role": "rally", "alt_m": alt}})
    for name, inclusion, ring in fence_rings(plan):
        ring = ccw(ring)
        coords = [[lon, lat] for lat, lon in ring] + [[ring[0][1], ring[0][0]]]
        features.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [coords]},
                         "properties": {"name": name, "role": "fence", "inclusion": inclusion}})
    return {"type": "FeatureCollection", "features": features}
