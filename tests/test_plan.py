"""`locus plan`: geometry, time budget, warnings, exports (read back with pymavlink's
mavwp, schema checks), imports of fence and waypoint files and their one-line errors."""

from __future__ import annotations

import itertools
import json
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: mavwp builds MAVLink 2 items
from pymavlink import mavutil, mavwp

from gcs.cli import main
from gcs.plan import Fence, FenceZone, PlanRequest, build_plan
from gcs.plan_formats import (
    PlanFileError,
    fence_items,
    mission_items,
    parse_fence,
    parse_qgc_plan,
    parse_rally,
    parse_waypoints,
    parse_wpl,
    qgc_plan_doc,
    rally_items,
    wpl_text,
)
from missions.geo import GlobalPoint

pytestmark = pytest.mark.unit

M = mavutil.mavlink
HOME = GlobalPoint(37.7510, 14.9934, 2900.0)
BASE = ["plan", "--home", "37.7510,14.9934,2900", "--drones", "10", "--r-min", "3",
        "--r-max", "5", "--altitude", "20", "--rtl-alt", "25", "--search-radius", "150"]


def request(**kw) -> PlanRequest:
    args = {"home": HOME, "drones": 10, "r_min_m": 3.0, "r_max_m": 5.0, "altitude_m": 20.0,
            "search_radius_m": 150.0, "rtl_alt_base_m": 25.0, "fence": Fence(300.0, 100.0)}
    args.update(kw)
    return PlanRequest(**args)


def run_plan(tmp_path: Path, capsys, *extra: str, out: str = "out") -> tuple[int, str, str]:
    code = main([*BASE, "--out", str(tmp_path / out), *extra])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# ---------------------------------------------------------------- geometry, time


@pytest.mark.parametrize("drones,r_min,r_max,packing", [(10, 3, 5, "paper"), (20, 3, 3, "tight"),
                                                        (1, 2, 2, "paper")])
def test_waypoints_keep_r_min_and_the_spiral_reaches_the_search_radius(drones, r_min, r_max, packing):
    plan = build_plan(request(drones=drones, r_min_m=r_min, r_max_m=r_max, packing=packing,
                              search_radius_m=120.0))
    c = plan.centre_xy_m
    radius = np.hypot(c[:, 0], c[:, 1])
    assert radius[-1] >= 120.0 - 1e-9 and radius[-2] < 120.0
    assert plan.coverage["radius_reached_m"] == pytest.approx(radius[-1])
    # spiral points i * 12 deg, r = (R_s / pi) phi
    i = np.arange(len(c))
    assert np.allclose(radius, plan.spiral.r_s_m / math.pi * i * math.radians(12))
    assert len(plan.vehicles) == drones
    stack = np.stack([v.xy_m for v in plan.vehicles])  # (vehicles, waypoints, 2)
    for a, b in itertools.combinations(range(drones), 2):
        d = np.hypot(*(stack[a] - stack[b]).T)
        assert d.min() >= r_min - 1e-9


def test_global_coordinates_round_trip_through_the_local_frame():
    plan = build_plan(request())
    for v in plan.vehicles[:3]:
        x, y, _ = plan.frame.to_local(v.lat_deg, v.lon_deg, np.full(len(v.lat_deg), HOME.alt_amsl_m + 20))
        assert np.allclose(x, v.xy_m[:, 0], atol=1e-3) and np.allclose(y, v.xy_m[:, 1], atol=1e-3)
    # 150 m east of home is about 150 / (111320 cos(lat)) degrees of longitude
    far = plan.vehicles[0]
    assert far.lon_deg[-1] - HOME.lon_deg == pytest.approx(150 / (111_320 * math.cos(math.radians(37.751))), rel=5e-3)


def test_flight_time_adds_up_and_the_swarm_waits_for_its_slowest_member():
    plan = build_plan(request(sample_s=2.0))
    v0 = plan.vehicles[0]
    hops = np.hypot(*np.diff(plan.centre_xy_m, axis=0).T)
    # PointMass hops: d / v + v / a above v^2 / a = 10 m, else 2 sqrt(d / a)
    expected = np.where(hops >= 10, hops / 5 + 2, 2 * np.sqrt(hops / 2.5)).sum()
    assert v0.times_s["route"] == pytest.approx(expected)
    assert v0.times_s["sampling"] == pytest.approx(2.0 * len(plan.centre_xy_m))
    assert len({v.times_s["assembly"] for v in plan.vehicles}) == 1
    assert v0.flight_s == pytest.approx(sum(v0.times_s.values()))
    rtl = [v.times_s["rtl"] for v in plan.vehicles]
    assert rtl == sorted(rtl)  # higher staggered return altitudes take longer
    assert [v.rtl_alt_m for v in plan.vehicles] == [25.0 + 2 * k for k in range(10)]


# ---------------------------------------------------------------------- warnings


def test_warnings_fire_for_battery_fence_and_radio_range(tmp_path, capsys):
    plan = build_plan(request(battery_s=600.0, fence=Fence(100.0, 30.0), radio_range_m=4.0))
    kinds = {w.kind for w in plan.warnings}
    assert {"battery", "fence", "fence_alt", "radio_range"} <= kinds
    assert 0 < plan.battery_radius_m < 150
    quiet = build_plan(request(radio_range_m=6.0))
    assert quiet.warnings == [] and quiet.battery_radius_m is None

    code, out, _ = run_plan(tmp_path, capsys, "--battery-s", "600", "--fence-radius", "100",
                            "--radio-range", "4")
    assert code == 0
    assert "WARNING: the search does not fit the battery" in out
    assert "WARNING: the tracks of 10 vehicle(s)" in out and "leave the 100 m fence circle" in out
    assert "WARNING: 9 parent-child link(s) exceed the radio range of 4 m" in out
    code, out, _ = run_plan(tmp_path, capsys, "--battery-s", "1100", out="reserve")
    assert "less than the 20 % reserve" in out


def test_polygon_zones_inclusion_and_exclusion():
    frame = build_plan(request()).frame

    def square(cx, cy, half):
        pts = [(cx - half, cy - half), (cx + half, cy - half), (cx + half, cy + half), (cx - half, cy + half)]
        return tuple((float(p.lat_deg), float(p.lon_deg)) for p in (frame.point(x, y) for x, y in pts))

    ok = build_plan(request(fence=Fence(zones=(FenceZone("polygon", True, square(0, 0, 200)),))))
    assert not [w for w in ok.warnings if w.kind == "fence"]
    small = build_plan(request(fence=Fence(zones=(FenceZone("polygon", True, square(0, 0, 100)),))))
    assert [w.kind for w in small.warnings] == ["fence"]
    hole = build_plan(request(fence=Fence(zones=(FenceZone("polygon", False, square(60, 0, 10)),))))
    assert "enter exclusion polygon 1" in hole.warnings[0].message


# ----------------------------------------------------------------------- exports


def test_cli_writes_every_file_and_they_load_in_pymavlink(tmp_path, capsys):
    code, out, err = run_plan(tmp_path, capsys)
    assert code == 0, err
    d = tmp_path / "out"
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted(["manifest.json", "plan.geojson", "plan.kml", "fence.waypoints"]
                           + [f"vehicle_{k:02d}.{ext}" for k in range(1, 11) for ext in ("waypoints", "plan")])
    assert "slots per level 0:1  1:9" in out and "margin" in out and "WARNING" not in out
    manifest = json.loads((d / "manifest.json").read_text())
    n_wp = manifest["spiral"]["waypoints"] + 1
    for k in (1, 10):
        loader = mavwp.MAVWPLoader()
        count = loader.load(str(d / f"vehicle_{k:02d}.waypoints"))
        assert count == n_wp + 4  # home, take-off, speed, waypoints, RTL
        home = loader.wp(0)
        assert (home.seq, home.command, home.frame) == (0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL)
        assert (home.x, home.y, home.z) == pytest.approx((37.751, 14.9934, 2900.0))
        assert loader.wp(1).command == M.MAV_CMD_NAV_TAKEOFF and loader.wp(1).z == 20.0
        assert loader.wp(2).command == M.MAV_CMD_DO_CHANGE_SPEED and loader.wp(2).param2 == 5.0
        wps = [loader.wp(i) for i in range(3, count - 1)]
        assert {(w.command, w.frame, w.z, w.param1) for w in wps} == {
            (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 20.0, 1.0)}
        assert loader.wp(count - 1).command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH
        first = manifest["vehicles"][k - 1]["first_waypoint_deg"]
        assert (wps[0].x, wps[0].y) == pytest.approx(first, abs=1e-8)
    # the fence file, as MAVProxy's `fence load` reads it (pymavlink's fence loader)
    fence = mavwp.MissionItemProtocol_Fence()
    fence.load(str(d / "fence.waypoints"))
    assert fence.count() == 1
    c = fence.item(0)
    assert (c.command, c.frame, c.param1) == (M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_FRAME_GLOBAL, 300.0)
    assert (c.x, c.y) == pytest.approx((37.751, 14.9934), abs=1e-8)
    assert c.mission_type == M.MAV_MISSION_TYPE_FENCE
    assert manifest["files"]["fence"] == "fence.waypoints" and "rally" not in manifest["files"]


def _check_plan_schema(doc: dict) -> None:
    assert doc["fileType"] == "Plan" and doc["version"] == 1 and isinstance(doc["groundStation"], str)
    m = doc["mission"]
    assert (m["version"], m["firmwareType"], m["vehicleType"]) == (2, 3, 2)
    assert isinstance(m["cruiseSpeed"], float) and isinstance(m["hoverSpeed"], float)
    assert len(m["plannedHomePosition"]) == 3
    for k, it in enumerate(m["items"], start=1):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == k
        assert isinstance(it["command"], int) and isinstance(it["frame"], int)
        assert len(it["params"]) == 7 and all(isinstance(p, float) for p in it["params"])
        assert isinstance(it["autoContinue"], bool)
    assert doc["geoFence"]["version"] == 2
    for c in doc["geoFence"]["circles"]:
        assert len(c["circle"]["center"]) == 2 and c["circle"]["radius"] > 0
        assert isinstance(c["inclusion"], bool)
    for p in doc["geoFence"]["polygons"]:
        assert len(p["polygon"]) >= 3 and all(len(v) == 2 for v in p["polygon"])
    assert doc["rallyPoints"]["version"] == 2 and isinstance(doc["rallyPoints"]["points"], list)


def test_plan_and_manifest_schemas(tmp_path, capsys):
    code, out, err = run_plan(tmp_path, capsys, "--json")
    assert code == 0, err
    d = tmp_path / "out"
    doc = json.loads((d / "vehicle_03.plan").read_text())
    _check_plan_schema(doc)
    items = doc["mission"]["items"]
    assert items[0]["command"] == M.MAV_CMD_NAV_TAKEOFF and items[-1]["command"] == M.MAV_CMD_NAV_RETURN_TO_LAUNCH
    assert doc["mission"]["plannedHomePosition"] == [37.751, 14.9934, 2900.0]
    assert doc["geoFence"]["circles"][0]["circle"]["radius"] == 300.0

    manifest = json.loads((d / "manifest.json").read_text())
    printed = json.loads(out)
    assert printed.pop("out_dir") == str(d) and printed == manifest
    assert manifest["schema_version"] == 1 and manifest["kind"] == "locus-fleet-manifest"
    for key, kind in (("home", dict), ("parameters", dict), ("formation", dict), ("spiral", dict),
                      ("coverage", dict), ("fence", dict), ("flight", dict), ("vehicles", list),
                      ("warnings", list), ("files", dict)):
        assert isinstance(manifest[key], kind), key
    assert [lv["slots"] for lv in manifest["formation"]["levels"]] == [1, 9]
    vs = manifest["vehicles"]
    assert [v["params"]["RTL_ALT"] for v in vs] == [2500 + 200 * k for k in range(10)]
    assert {v["params"]["FENCE_RADIUS"] for v in vs} == {300.0}
    assert {v["params"]["FENCE_TYPE"] for v in vs} == {3}
    root = vs[0]
    assert root["parent_sysid"] is None and root["heir_sysid"] == 3
    assert root["children_sysids"] == list(range(2, 11))
    assert all(v["parent_sysid"] == 1 for v in vs[1:])
    assert vs[4]["files"] == {"waypoints": "vehicle_05.waypoints", "plan": "vehicle_05.plan"}
    assert manifest["flight"]["fits_battery"] is True


def test_geojson_and_kml(tmp_path, capsys):
    assert run_plan(tmp_path, capsys)[0] == 0
    d = tmp_path / "out"
    gj = json.loads((d / "plan.geojson").read_text())
    assert gj["type"] == "FeatureCollection"
    roles = [f["properties"]["role"] for f in gj["features"]]
    assert roles.count("track") == 10 and roles.count("fence") == 1 and "centre" in roles
    home = gj["features"][0]["geometry"]["coordinates"]
    assert home == [14.9934, 37.751, 2900.0]  # RFC 7946: lon, lat
    ring = next(f for f in gj["features"] if f["properties"]["role"] == "fence")["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and len(ring) == 73
    lon, lat = np.array(ring).T
    assert np.sum(lon[:-1] * lat[1:] - lon[1:] * lat[:-1]) > 0  # counter-clockwise
    kml = ET.parse(d / "plan.kml").getroot()
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    names = [e.text for e in kml.iterfind(".//k:Placemark/k:name", ns)]
    assert "home" in names and "vehicle 10" in names and "swarm centre" in names
    coords = kml.find(".//k:Placemark[k:name='vehicle 1']/k:LineString/k:coordinates", ns).text.split()
    assert coords[0].split(",")[:2] == ["14.99340000", "37.75100000"]


def test_output_folder_is_never_overwritten(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "mine.txt").write_text("user data")
    code, _, err = run_plan(tmp_path, capsys)
    assert code == 2 and err.count("\n") == 1 and "not empty" in err
    assert (tmp_path / "out" / "mine.txt").read_text() == "user data"


# ----------------------------------------------------------------------- imports


def test_written_files_import_back_as_fence_and_waypoints(tmp_path, capsys):
    plan = build_plan(request(fence=Fence(250.0, 100.0)))
    v = plan.vehicles[0]
    text = wpl_text(mission_items(plan, v))
    items = parse_wpl(text, "v.waypoints")
    assert len(items) == len(v.xy_m) + 4
    waypoints = parse_waypoints(text, "v.waypoints")
    expected = np.column_stack((v.lat_deg, v.lon_deg))
    assert np.allclose(waypoints, expected, atol=1e-8, rtol=0)
    doc = json.dumps(qgc_plan_doc(plan, v))
    assert np.allclose(parse_waypoints(doc, "v.plan"), expected, atol=1e-12, rtol=0)
    zones = parse_fence(doc, "v.plan")
    assert [(z.kind, z.inclusion, z.radius_m) for z in zones] == [("circle", True, 250.0)]
    items, _ = parse_qgc_plan(doc, "v.plan")
    assert [i.command for i in items][:2] == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_CHANGE_SPEED]


def test_fence_and_waypoint_files_on_the_command_line(tmp_path, capsys):
    frame = build_plan(request()).frame
    corners = [frame.point(x, y) for x, y in ((-80, -80), (80, -80), (80, 80), (-80, 80))]
    fence = tmp_path / "fence.waypoints"  # MAVProxy's `fence save` format
    fence.write_text("QGC WPL 110\n" + "".join(
        f"{k}\t0\t0\t5001\t4\t0\t0\t0\t{p.lat_deg:.8f}\t{p.lon_deg:.8f}\t0\t1\n"
        for k, p in enumerate(corners)))
    code, out, err = run_plan(tmp_path, capsys, "--fence-file", str(fence))
    assert code == 0, err
    assert "leave inclusion polygon 1 of the fence file" in out
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert {v["params"]["FENCE_TYPE"] for v in manifest["vehicles"]} == {7}

    east = frame.point(100, 0)
    route = tmp_path / "route.waypoints"
    route.write_text("QGC WPL 110\n"
                     f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME.lat_deg}\t{HOME.lon_deg}\t{HOME.alt_amsl_m}\t1\n"
                     f"1\t0\t3\t16\t0\t0\t0\t0\t{east.lat_deg:.8f}\t{east.lon_deg:.8f}\t20\t1\n")
    code, out, err = run_plan(tmp_path, capsys, "--waypoints-file", str(route),
                              "--search-radius", "30", out="route")
    assert code == 0, err
    manifest = json.loads((tmp_path / "route" / "manifest.json").read_text())
    assert manifest["spiral"]["centre_deg"] == pytest.approx([east.lat_deg, east.lon_deg], abs=1e-7)


@pytest.mark.parametrize("name,text,expected", [
    ("a.waypoints", "QGC WPL 100\n", "a.waypoints: line 1: expected the header 'QGC WPL 110'"),
    ("b.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\n", "b.waypoints: line 2: expected 12 tab-separated fields"),
    ("c.waypoints", "QGC WPL 110\n\n0\t1\t0\t16\t0\t0\t0\t0\tx\t14\t0\t1\n", "c.waypoints: line 3: p1..p4, lat, lon and alt must be numbers"),  # noqa: E501
    ("d.waypoints", "QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t37\t14\t0\t1\n", "d.waypoints: line 2: item number 1, expected 0"),  # noqa: E501
    ("e.waypoints", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t37\t14\t0\t1\n", "e.waypoints: no fence zone in it"),
    ("f.plan", '{"fileType": "Plan", "geoFence": {"circles": [{"circle": {"center": [37], "radius": 5}}]}}',
     "f.plan: $.geoFence.circles[0].circle.center: expected [lat, lon]"),
    ("g.plan", '{"fileType": "Plan",\n "geoFence": {"polygons": [{"polygon": [[1, 2], [3, 4]]}]}}',
     "g.plan: $.geoFence.polygons[0].polygon: expected a list of at least 3"),
    ("h.plan", '{"fileType": "Plan",\n "mission": {"items": [}}', "h.plan: line 2, column 24: not JSON"),
    ("i.plan", '{"fileType": "Mission"}', 'i.plan: $.fileType: expected "Plan", got "Mission"'),
    ("j.plan", '{"fileType": "Plan", "geoFence": {"polygons": [{"polygon": [[1, 2], [3, 4], [95, 4]]}]}}',
     "j.plan: $.geoFence.polygons[0].polygon[2][0]: latitude 95 is not in [-90, 90]"),
])
def test_malformed_fence_files_give_one_line_errors(tmp_path, capsys, name, text, expected):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(PlanFileError) as exc:
        parse_fence(text, str(path))
    assert str(exc.value).startswith(str(tmp_path / expected.split(":")[0]))
    code, out, err = run_plan(tmp_path, capsys, "--fence-file", str(path))
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and expected in err
    assert not (tmp_path / "out").exists()  # nothing is written for bad input


@pytest.mark.parametrize("text,expected", [
    ('{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}',
     "$.mission.items[0].type: only SimpleItem is supported"),
    ('{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0]}]}}',  # noqa: E501
     "$.mission.items[0].params: expected a list of 7 numbers"),
    (('{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, '
      '"frame": 3, "params": [0, 0, 0, 0, "x", 1, 2], "autoContinue": true}]}}'),
     "$.mission.items[0].params[4]: expected a number"),
    ('{"fileType": "Plan", "mission": {"items": []}}', "no NAV_WAYPOINT items in it"),
])
def test_malformed_waypoint_files_give_one_line_errors(tmp_path, capsys, text, expected):
    path = tmp_path / "route.plan"
    path.write_text(text)
    code, _, err = run_plan(tmp_path, capsys, "--waypoints-file", str(path))
    assert code == 2 and err.count("\n") == 1 and f"{path}: {expected}" in err


@pytest.mark.parametrize("extra,expected", [
    (["--home", "37.7,14.9"], "--home '37.7,14.9': expected LAT,LON,ALT"),
    (["--home", "97,14.9,0"], "latitude must be in [-90, 90]"),
    (["--speed", "50"], "--speed must be in [0.2, 20] m/s"),
    (["--battery-s", "-1"], "--battery-s must be a positive number"),
    (["--r-min", "6"], "r_min_m must not exceed r_max_m"),
    (["--altitude", "30"], "rtl_alt_base_m must be above [survey] altitude_m (30)"),
    (["--fence-file", "nowhere.plan"], "--fence-file nowhere.plan: no such file"),
])
def test_bad_flags_give_one_line_errors(tmp_path, capsys, extra, expected):
    code, _, err = run_plan(tmp_path, capsys, *extra)
    assert code == 2 and err.count("\n") == 1 and expected in err, err


# ------------------------------------------------------------------- rally points


def _near_the_end(plan, east_m: float = 20.0) -> tuple[float, float]:
    """A point ``east_m`` east of the end of the search (lat, lon)."""
    x, y = plan.centre_xy_m[-1]
    p = plan.frame.point(float(x) + east_m, float(y))
    return float(p.lat_deg), float(p.lon_deg)


def test_rtl_goes_to_the_nearest_rally_point_within_the_limit():
    base = build_plan(request())
    lat, lon = _near_the_end(base)
    far = base.frame.point(-400, 0)  # beyond RALLY_LIMIT_KM of the search's end
    plan = build_plan(request(rally_points_deg=((float(far.lat_deg), float(far.lon_deg), 30.0),
                                                (lat, lon, 25.0))))
    assert [v.returns_to for v in plan.vehicles] == [1] * 10
    assert [v.return_alt_m for v in plan.vehicles] == [v.rtl_alt_m for v in plan.vehicles]  # 25 <= RTL_ALT
    for a, b in zip(base.vehicles, plan.vehicles, strict=True):
        assert b.times_s["rtl"] < a.times_s["rtl"] - 20  # 20 m instead of ~150 m
        assert b.times_s["route"] == a.times_s["route"]
    only_far = build_plan(request(rally_points_deg=((float(far.lat_deg), float(far.lon_deg), 30.0),)))
    assert [v.returns_to for v in only_far.vehicles] == [None] * 10
    assert [v.times_s["rtl"] for v in only_far.vehicles] == [v.times_s["rtl"] for v in base.vehicles]
    # a rally point above RTL_ALT: that altitude, climbed to and descended from
    high = build_plan(request(rally_points_deg=((lat, lon, 60.0),)))
    assert {v.return_alt_m for v in high.vehicles} == {60.0}
    assert high.vehicles[0].times_s["rtl"] > plan.vehicles[0].times_s["rtl"]


def test_rally_point_warnings():
    base = build_plan(request(fence=Fence(100.0, 50.0), search_radius_m=40.0))
    lat, lon = _near_the_end(base, 10.0)
    outside = base.frame.point(0, 150)
    plan = build_plan(request(fence=Fence(100.0, 50.0), search_radius_m=40.0,
                              rally_points_deg=((lat, lon, 60.0),
                                                (float(outside.lat_deg), float(outside.lon_deg), 20.0))))
    msgs = {w.kind: [] for w in plan.warnings}
    for w in plan.warnings:
        msgs[w.kind].append(w.message)
    assert any("rally point(s) 2 outside the 100 m fence circle" in m for m in msgs["fence"])
    assert any("rally point(s) 1 reach the fence ceiling 50 m" in m for m in msgs["fence_alt"])
    assert msgs["rally"] == [("rally point 1 at 60 m is above the RTL_ALT of 10 vehicles (1,2,3,4,5,6,7,8...): "
                              "returning to it they would fly at the same altitude (give it 25 m or less "
                              "to keep the return altitudes staggered)")]
    quiet = build_plan(request(rally_points_deg=((lat, lon, 25.0),)))
    assert quiet.warnings == []


def test_rally_points_are_exported_and_import_back(tmp_path, capsys):
    base = build_plan(request())
    a = _near_the_end(base)
    b = _near_the_end(base, -30.0)
    code, out, err = run_plan(tmp_path, capsys, "--rally", f"{a[0]:.8f},{a[1]:.8f},30",
                              "--rally", f"{b[0]:.8f},{b[1]:.8f}")
    assert code == 0, err
    assert "rally points: 1: " in out and "RTL goes to rally point" in out
    d = tmp_path / "out"
    want = [(round(a[0], 8), round(a[1], 8), 30.0), (round(b[0], 8), round(b[1], 8), 25.0)]  # default: --rtl-alt
    doc = json.loads((d / "vehicle_01.plan").read_text())
    _check_plan_schema(doc)
    assert doc["rallyPoints"]["points"] == [list(p) for p in want]  # QGC: [lat, lon, alt above home]
    manifest = json.loads((d / "manifest.json").read_text())
    assert manifest["rally_points"] == [{"lat_deg": p[0], "lon_deg": p[1], "alt_m": p[2]} for p in want]
    assert manifest["files"]["rally"] == "rally.waypoints"
    assert all(v["params"]["RALLY_LIMIT_KM"] == 0.3 and v["params"]["RALLY_INCL_HOME"] == 1
               for v in manifest["vehicles"])
    assert {v["returns_to"] for v in manifest["vehicles"]} <= {"rally point 1", "rally point 2"}
    gj = json.loads((d / "plan.geojson").read_text())
    pts = [f["geometry"]["coordinates"] for f in gj["features"] if f["properties"]["role"] == "rally"]
    assert pts == [[p[1], p[0], 2900.0 + p[2]] for p in want]
    # MAVProxy's `rally load` reads rally.waypoints with pymavlink's rally loader
    loader = mavwp.MissionItemProtocol_Rally()
    loader.load(str(d / "rally.waypoints"))
    assert loader.count() == 2
    got = [loader.item(i) for i in range(2)]
    assert {(w.command, w.frame, w.mission_type) for w in got} == {
        (M.MAV_CMD_NAV_RALLY_POINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_MISSION_TYPE_RALLY)}
    assert [(w.x, w.y, w.z) for w in got] == [pytest.approx(p, abs=1e-8) for p in want]
    # and every format imports back, also through --rally-file
    for name in ("vehicle_01.plan", "rally.waypoints"):
        text = (d / name).read_text()
        assert parse_rally(text, name) == [pytest.approx(p, abs=1e-8) for p in want]
    legacy = tmp_path / "mavproxy.rally"  # MAVProxy's older `rally save` format
    legacy.write_text("".join(f"RALLY {p[0]:f}\t{p[1]:f}\t{p[2]:f}\t0\t0\t0\n" for p in want))
    assert parse_rally(legacy.read_text(), "r") == [pytest.approx(p, abs=1e-6) for p in want]
    code, _, err = run_plan(tmp_path, capsys, "--rally-file", str(d / "vehicle_01.plan"), out="again")
    assert code == 0, err
    again = json.loads((tmp_path / "again" / "manifest.json").read_text())
    assert again["rally_points"] == manifest["rally_points"]


def test_fence_file_holds_every_zone_and_imports_back():
    frame = build_plan(request()).frame
    square = tuple((float(p.lat_deg), float(p.lon_deg))
                   for p in (frame.point(x, y) for x, y in ((-200, -200), (200, -200), (200, 200), (-200, 200))))
    hole = frame.point(60, 0)
    zones = (FenceZone("polygon", True, square),
             FenceZone("circle", False, ((float(hole.lat_deg), float(hole.lon_deg)),), 5.0))
    plan = build_plan(request(fence=Fence(300.0, 100.0, zones)))
    items = fence_items(plan)
    assert [i.command for i in items] == [5003, 5001, 5001, 5001, 5001, 5004]
    assert [i.seq for i in items] == list(range(6)) and {i.frame for i in items} == {0}
    text = wpl_text(items)
    back = parse_fence(text, "fence.waypoints")
    assert back[0] == FenceZone("circle", True, ((HOME.lat_deg, HOME.lon_deg),), 300.0)
    assert [(z.kind, z.inclusion, z.radius_m) for z in back[1:]] == [("polygon", True, None), ("circle", False, 5.0)]
    assert np.allclose(back[1].vertices_deg, square, atol=1e-8, rtol=0)
    assert fence_items(build_plan(request(fence=Fence(None, 100.0)))) == []
    assert rally_items(plan) == []


@pytest.mark.parametrize("extra,expected", [
    (["--rally", "37.75,14.99,x"], "--rally '37.75,14.99,x': LAT, LON and ALT must be numbers"),
    (["--rally", "37.75"], "--rally '37.75': expected LAT,LON or LAT,LON,ALT"),
    (["--rally", "95,14.99"], "--rally '95,14.99': latitude must be in [-90, 90]"),
    (["--rally", "37.75,14.99,0"], "--rally '37.75,14.99,0': altitude must be > 0 m above home"),
    (["--rally-file", "nowhere.plan"], "--rally-file nowhere.plan: no such file"),
])
def test_bad_rally_flags_give_one_line_errors(tmp_path, capsys, extra, expected):
    code, _, err = run_plan(tmp_path, capsys, *extra)
    assert code == 2 and err.count("\n") == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name,text,expected", [
    ("a.plan", '{"fileType": "Plan", "rallyPoints": {"points": [[37.7, "x", 10]]}}',
     "a.plan: $.rallyPoints.points[0][1]: expected a number"),
    ("b.plan", '{"fileType": "Plan", "rallyPoints": {"points": []}}', "b.plan: no rally point in it"),
    ("c.plan", '{"fileType": "Plan", "rallyPoints": {"points": [[37.7]]}}',
     "c.plan: $.rallyPoints.points[0]: expected [lat, lon]"),
    ("d.waypoints", "QGC WPL 110\n0\t0\t0\t5100\t0\t0\t0\t0\t37.7\t14.9\t2920\t0\n",
     "d.waypoints: item 0: rally point frame 0: only altitudes above home"),
    ("e.rally", "RALLY 37.7 14.9 20\n", "e.rally: line 1: expected 'RALLY lat lon alt break_alt land_dir flags'"),
    ("f.rally", "RALLY 37.7 x 20 0 0 0\n", "f.rally: line 1: lat, lon and alt must be numbers"),
    ("g.rally", "RALLY 37.7 14.9 -5 0 0 0\n", "rally point 1: altitude must be > 0 m above home, got -5"),
])
def test_malformed_rally_files_give_one_line_errors(tmp_path, capsys, name, text, expected):
    path = tmp_path / name
    path.write_text(text)
    code, out, err = run_plan(tmp_path, capsys, "--rally-file", str(path))
    assert code == 2 and out == "" and err.count("\n") == 1 and expected in err, err
