"""The KML files: ``flight.kml`` (a flight, live or replayed) and ``plan.kml``.

KML 2.2 (namespace :data:`KML_NS`), as Google Earth, QGIS and GDAL read it: coordinates
``lon,lat,alt`` with ``altitudeMode absolute`` (metres AMSL).

A flight (:func:`write_flight_kml`): a folder of tracks (one LineString per vehicle), a
folder of CO2 samples (a Point each, named by its ppm, with sysid, t_s, co2_ppm and
waypoint as ExtendedData), and the marked points (estimate or best reading, true maximum,
fitted maximum and source). Written as text a chunk of rows at a time (no document tree),
so it costs no memory however long the flight. A plan (:func:`plan_kml`): home, the swarm
centre's route, the vehicle tracks, rally points and the fence (xml.etree).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from xml.sax.saxutils import escape, quoteattr

from gcs.flightdata import FlightData
from gcs.outputs.geojson import _rows, ccw, centre_route, fence_rings, vehicle_track
from gcs.plan import Plan

__all__ = ["KML_NS", "flight_kml_text", "plan_kml", "write_flight_kml"]

KML_NS = "http://www.opengis.net/kml/2.2"

_POINT_NAMES = {"estimate": "estimated plume maximum", "best_reading": "best reading (not a maximum)",
                "true_max": "true maximum", "fit_max": "fitted plume maximum",
                "fit_source": "fitted plume source"}


def flight_kml_text(data: FlightData) -> Iterator[str]:
    """The flight's KML document as text, a piece at a time (see the module docstring)."""
    yield f'<?xml version="1.0" encoding="utf-8"?>\n<kml xmlns="{KML_NS}"><Document>'
    yield f"<name>{escape(data.title)}</name>"
    yield "<Folder><name>tracks</name>"
    for sysid in data.tracks.order():
        yield (f"<Placemark><name>vehicle {sysid}</name><LineString><altitudeMode>absolute</altitudeMode>"
               f"<coordinates>")
        sep = ""
        for pts in data.tracks.of(sysid):
            coords = " ".join(f"{p[3]:.8f},{p[2]:.8f},{p[4]:.2f}" for p in _rows(pts)
                              if math.isfinite(p[2]) and math.isfinite(p[3]) and math.isfinite(p[4]))
            if coords:
                yield sep + coords
                sep = " "
        yield "</coordinates></LineString></Placemark>"
    yield "</Folder><Folder><name>CO2 samples</name>"
    alt0 = 0.0 if data.origin is None else float(data.origin[2])
    for chunk in data.samples.chunks():
        for r in _rows(chunk):
            if not (math.isfinite(r[2]) and math.isfinite(r[3]) and math.isfinite(r[7])):
                continue
            cells = [("sysid", int(r[1])), ("t_s", f"{r[0]:.3f}"), ("co2_ppm", f"{r[7]:.3f}")]
            if math.isfinite(r[9]):
                cells.append(("waypoint", int(r[9])))
            data_xml = "".join(f"<Data name={quoteattr(k)}><value>{val}</value></Data>" for k, val in cells)
            alt = alt0 + r[4] if math.isfinite(r[4]) else alt0
            yield (f"<Placemark><name>{r[7]:.1f} ppm</name><ExtendedData>{data_xml}</ExtendedData>"
                   f"<Point><altitudeMode>absolute</altitudeMode>"
                   f"<coordinates>{r[3]:.8f},{r[2]:.8f},{alt:.2f}</coordinates></Point></Placemark>")
    yield "</Folder>"
    for m in data.points:
        yield (f"<Placemark><name>{escape(_POINT_NAMES.get(m['kind'], m['kind']))}</name><Point>"
               f"<coordinates>{m['lon_deg']:.8f},{m['lat_deg']:.8f},0</coordinates></Point></Placemark>")
    yield "</Document></kml>\n"


def write_flight_kml(f, data: FlightData) -> None:
    """Write ``flight.kml`` of ``data`` to the text file ``f``."""
    f.writelines(flight_kml_text(data))


# --------------------------------------------------------------------------- plans


def plan_kml(plan: Plan) -> str:
    """The plan as KML 2.2 (home, centre route, vehicle tracks, fence), UTF-8 text."""
    ET.register_namespace("", KML_NS)

    def sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
        el = ET.SubElement(parent, f"{{{KML_NS}}}{tag}", attrib)
        if text is not None:
            el.text = text
        return el

    def coords(points) -> str:
        return " ".join(",".join(f"{c:.8f}" if i < 2 else f"{c:.2f}" for i, c in enumerate(p))
                        for p in points)

    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = sub(root, "Document")
    sub(doc, "name", f"LoCUS plan: {plan.request.drones} vehicles")
    for style, colour in (("track", "ff0000ff"), ("centre", "ff00ffff"), ("fence", "ff00aa00")):
        st = sub(doc, "Style", id=style)
        ls = sub(st, "LineStyle")
        sub(ls, "color", colour)
        sub(ls, "width", "2")
        ps = sub(st, "PolyStyle")
        sub(ps, "fill", "0")
    home = plan.request.home
    pm = sub(doc, "Placemark")
    sub(pm, "name", "home")
    pt = sub(pm, "Point")
    sub(pt, "altitudeMode", "absolute")
    sub(pt, "coordinates", coords([(home.lon_deg, home.lat_deg, home.alt_amsl_m)]))

    def line(name: str, style: str, points) -> None:
        pm = sub(doc, "Placemark")
        sub(pm, "name", name)
        sub(pm, "styleUrl", f"#{style}")
        ls = sub(pm, "LineString")
        sub(ls, "altitudeMode", "absolute")
        sub(ls, "coordinates", coords(points))

    line("swarm centre", "centre", centre_route(plan))
    for v in plan.vehicles:
        line(f"vehicle {v.sysid}", "track", vehicle_track(plan, v))
    for k, (lat, lon, alt) in enumerate(plan.request.rally_points_deg, start=1):
        pm = sub(doc, "Placemark")
        sub(pm, "name", f"rally point {k}")
        pt = sub(pm, "Point")
        sub(pt, "altitudeMode", "absolute")
        sub(pt, "coordinates", coords([(lon, lat, home.alt_amsl_m + alt)]))
    for name, _inclusion, ring in fence_rings(plan):
        pm = sub(doc, "Placemark")
        sub(pm, "name", name)
        sub(pm, "styleUrl", "#fence")
        poly = sub(pm, "Polygon")
        sub(poly, "altitudeMode", "clampToGround")
        lr = sub(sub(poly, "outerBoundaryIs"), "LinearRing")
        ring = ccw(ring)
        sub(lr, "coordinates", coords([(lon, lat) for lat, lon in ring + ring[:1]]))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
