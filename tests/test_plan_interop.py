"""Plans written by `locus plan`, uploaded by third-party clients to the emulator.

* MAVProxy, headless (as in test_interop_mavproxy.py), loads a WPL 110 file with
  ``wp load`` (pymavlink's mavwp underneath) and uploads it over TCP: the emulator then
  holds every item after home (ArduPilot stores home as item 0).
* MAVProxy, headless, loads the fleet's fence and rally files with ``fence load`` and
  ``rally load`` (pymavlink's ``MissionItemProtocol_Fence`` / ``_Rally``) and uploads them:
  the emulator then holds every fence zone and rally point.
* MAVSDK's ``MissionRaw.import_qgroundcontrol_mission`` reads a ``.plan`` (it inserts home
  from ``plannedHomePosition`` as item 0 for an ArduPilot vehicle); uploading the mission,
  the geofence and the rally points gives the emulator the plan's items, fence and rally
  points.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from support.loopback import free_tcp_port_base, free_udp_port, running_swarm, wait_for
from support.processes import mavproxy_script as _mavproxy
from support.processes import stop_process

from gcs.cli.plan import write_outputs
from gcs.plan import Fence, FenceZone, PlanRequest, build_plan
from gcs.plan_formats import fence_items, mission_items, rally_items
from mavlink_sim.wire import mavlink as M
from missions.geo import GlobalPoint

pytestmark = pytest.mark.interop


def _plan(tmp_path: Path, home: GlobalPoint, zones: tuple[FenceZone, ...] = ()):
    frame_pt = [GlobalPoint(home.lat_deg + dn * 1e-5, home.lon_deg + de * 1e-5, 0.0)
                for dn, de in ((20, 5), (-15, 25))]
    plan = build_plan(PlanRequest(home=home, drones=4, r_min_m=3.0, r_max_m=5.0, altitude_m=20.0,
                                  search_radius_m=30.0, rtl_alt_base_m=25.0,
                                  fence=Fence(200.0, 80.0, zones),
                                  rally_points_deg=tuple((p.lat_deg, p.lon_deg, 22.0 + k)
                                                         for k, p in enumerate(frame_pt))))
    write_outputs(plan, tmp_path / "plan")
    return plan, tmp_path / "plan"


def _run_mavproxy(tmp_path: Path, base: int, script: str, done, what: str) -> str:
    """MAVProxy, headless, on the emulator at ``base``, running ``script`` until ``done()``."""
    out_txt = tmp_path / "mavproxy.out"
    env = {k: val for k, val in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(MAVLINK20="1", PYTHONUNBUFFERED="1")
    with open(out_txt, "w") as out:
        proc = subprocess.Popen(
            [_mavproxy(), f"--master=tcp:127.0.0.1:{base}", f"--state-basedir={tmp_path}",
             "--non-interactive", "--cmd", script],
            stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
            env=env, start_new_session=True,
        )
    try:
        def finished() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"MAVProxy exited early:\n{out_txt.read_text()}")
            return done()

        wait_for(finished, 40, what)
    finally:
        stop_process(proc)
    return out_txt.read_text()


def test_mavproxy_loads_and_uploads_a_waypoint_file(tmp_path):
    base = free_tcp_port_base(vehicles=1)
    out_txt = tmp_path / "mavproxy.out"
    with running_swarm(vehicles=1, tcp_port_base=base, speedup=5.0) as swarm:
        v = swarm.vehicles[0]
        plan, d = _plan(tmp_path, swarm.config.home)
        items = mission_items(plan, plan.vehicles[2])
        path = d / "vehicle_03.waypoints"
        # --cmd runs before the first heartbeat names the target: repeat until it lands
        text = _run_mavproxy(
            tmp_path, base, f"set param_ftp false; repeat add 3 wp load {path}",
            lambda: len(v.mission) == len(items) - 1 and "Sent all" in out_txt.read_text(),
            "MAVProxy to upload the plan's waypoint file")
        assert f"Loaded {len(items)} waypoints from {path}" in text
        assert "Unable to load" not in text
        assert [it.seq for it in v.mission] == list(range(1, len(items)))
        assert [it.command for it in v.mission] == [it.command for it in items[1:]]
        wps = [it for it in v.mission if it.command == M.MAV_CMD_NAV_WAYPOINT]
        want = [it for it in items[1:] if it.command == M.MAV_CMD_NAV_WAYPOINT]
        assert len(wps) == len(want) == len(plan.vehicles[2].xy_m)
        for got, w in zip(wps, want):  # MISSION_ITEM carries float32 degrees: ~1e-7 deg
            assert abs(got.x - w.params[4] * 1e7) <= 3 and abs(got.y - w.params[5] * 1e7) <= 3
            assert got.z == w.params[6] and got.param1 == w.params[0]


def test_mavsdk_imports_a_plan_file_and_uploads_mission_and_fence():
    pytest.importorskip("mavsdk")
    import tempfile

    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    port = free_udp_port()
    with tempfile.TemporaryDirectory() as tmp, running_swarm(udp_gcs_port=port, speedup=10.0) as swarm:
        v = swarm.vehicles[0]
        plan, d = _plan(Path(tmp), swarm.config.home)
        items = mission_items(plan, plan.vehicles[1])
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert m.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
            system = m.first_autopilot(10.0)
            assert system is not None and system.autopilot_type().name == "ARDUPILOT"
            raw = MissionRaw(system)
            data = raw.import_qgroundcontrol_mission(str(d / "vehicle_02.plan"))
            # home (plannedHomePosition) first, as MAVSDK does for ArduPilot, then our items
            assert len(data.mission_items) == len(items)
            home = data.mission_items[0]
            assert (home.seq, home.command) == (0, M.MAV_CMD_NAV_WAYPOINT)
            assert home.x == round(swarm.config.home.lat_deg * 1e7)
            raw.upload_mission(data.mission_items)
            assert [it.command for it in v.mission] == [it.command for it in items[1:]]
            wps = [it for it in v.mission if it.command == M.MAV_CMD_NAV_WAYPOINT]
            want = [it for it in items[1:] if it.command == M.MAV_CMD_NAV_WAYPOINT]
            assert len(wps) == len(plan.vehicles[1].xy_m)
            assert [(it.x, it.y, it.z, it.param1) for it in wps] == [
                (round(w.params[4] * 1e7), round(w.params[5] * 1e7), w.params[6], w.params[0])
                for w in want]
            assert len(data.geofence_items) == 1
            assert data.geofence_items[0].command == M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
            raw.upload_geofence(data.geofence_items)
            wait_for(lambda: len(v.fence_items) == 1, 5, "the fence on the vehicle")
            assert v.fence_items[0].param1 == pytest.approx(200.0)
            # the rally points of the .plan's rallyPoints
            assert [(it.command, it.x, it.y, it.z) for it in data.rally_items] == [
                (M.MAV_CMD_NAV_RALLY_POINT, round(lat * 1e7), round(lon * 1e7), pytest.approx(alt))
                for lat, lon, alt in plan.request.rally_points_deg]
            raw.upload_rally_points(data.rally_items)
            wait_for(lambda: len(v.rally_items) == 2, 5, "the rally points on the vehicle")
            assert [(it.x, it.y) for it in v.rally_items] == [(it.x, it.y) for it in data.rally_items]
        finally:
            m.destroy()


def test_mavproxy_loads_and_uploads_the_fence_and_rally_files(tmp_path):
    base = free_tcp_port_base(vehicles=1)
    with running_swarm(vehicles=1, tcp_port_base=base, speedup=5.0) as swarm:
        v = swarm.vehicles[0]
        home = swarm.config.home
        square = tuple((home.lat_deg + dn * 1e-4, home.lon_deg + de * 1e-4)
                       for dn, de in ((-5, -5), (-5, 5), (5, 5), (5, -5)))
        hole = ((home.lat_deg + 2e-4, home.lon_deg + 2e-4),)
        plan, d = _plan(tmp_path, home, (FenceZone("polygon", True, square),
                                         FenceZone("circle", False, hole, 8.0)))
        fence, rally = fence_items(plan), rally_items(plan)
        assert len(fence) == 6 and len(rally) == 2
        # one upload at a time (the emulator serves one at a time): fence, then rally
        text = _run_mavproxy(tmp_path, base, f"set param_ftp false; repeat add 3 fence load {d / 'fence.waypoints'}",
                             lambda: len(v.fence_items) == len(fence), "MAVProxy to upload the fence file")
        text += _run_mavproxy(tmp_path, base, f"set param_ftp false; repeat add 3 rally load {d / 'rally.waypoints'}",
                              lambda: len(v.rally_items) == len(rally), "MAVProxy to upload the rally file")
    assert f"Loaded {len(fence)} fence items from {d / 'fence.waypoints'}" in text
    assert f"Loaded {len(rally)} rally items from {d / 'rally.waypoints'}" in text
    assert "Unable to load" not in text
    assert [(it.command, it.param1) for it in v.fence_items] == [
        (w.command, pytest.approx(w.params[0])) for w in fence]
    assert {it.mission_type for it in v.fence_items} == {M.MAV_MISSION_TYPE_FENCE}
    for got, w in zip(v.fence_items, fence, strict=True):  # MISSION_ITEM: float32 degrees
        assert abs(got.x - w.params[4] * 1e7) <= 3 and abs(got.y - w.params[5] * 1e7) <= 3
    assert [(it.command, it.frame, it.z) for it in v.rally_items] == [
        (M.MAV_CMD_NAV_RALLY_POINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, w.params[6]) for w in rally]
    for got, w in zip(v.rally_items, rally, strict=True):
        assert abs(got.x - w.params[4] * 1e7) <= 3 and abs(got.y - w.params[5] * 1e7) <= 3
