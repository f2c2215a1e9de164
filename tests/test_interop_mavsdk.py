"""MAVSDK (native binding, ``pip install mavsdk`` >= 4) drives the ArduCopter emulator.

Real sockets on 127.0.0.1: MAVSDK listens (``udpin://``) and the swarm sends every vehicle
to that port from one socket, as vehicles behind a radio or mavlink-router do. The swarm
runs in-process on a 10x scaled clock.

Interop facts these tests pin down (from MAVSDK's and ArduPilot's sources, and what
MAVSDK 4.1.0 was seen to send):

* MAVSDK's ``Mission`` plugin does *not* insert a home item for ArduPilot; its first item
  goes out as seq 0, which ArduPilot takes as home. ArduPilot users therefore upload with
  ``MissionRaw`` and put home at seq 0 themselves; the emulator then holds exactly the user
  items as seq 1..N.
* ``Telemetry.set_rate_health()`` asks an ArduPilot vehicle for SYS_STATUS and
  EKF_STATUS_REPORT; the call fails unless both are accepted.
"""

from __future__ import annotations

import math
import threading

import pytest

pytestmark = pytest.mark.interop

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.mission.mission import Mission, MissionPlan
from mavsdk.plugins.mission.mission import MissionItem as PlanItem
from mavsdk.plugins.mission_raw.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
from mavsdk.plugins.param.param import Param
from mavsdk.plugins.telemetry.telemetry import Telemetry
from support.loopback import free_udp_port, running_swarm, wait_for

from mavlink_sim.wire import CopterMode
from mavlink_sim.wire import mavlink as M

SPEEDUP = 10.0
WAYPOINTS_ENU = [(25.0, 0.0, 10.0), (25.0, 25.0, 14.0), (0.0, 25.0, 10.0)]  # east, north, up


def _mavsdk_gcs(port: int) -> Mavsdk:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    result = m.add_any_connection(f"udpin://127.0.0.1:{port}")
    assert result == ConnectionResult.SUCCESS, f"MAVSDK could not listen on UDP {port}: {result}"
    return m


def _healthy(tel: Telemetry) -> bool:
    h = tel.health()
    return h.is_global_position_ok and h.is_home_position_ok and h.is_armable


def _request_telemetry(tel: Telemetry, position_hz: float = 10.0) -> None:
    # an ArduPilot vehicle streams nothing a client has not asked for (SRn_* default 0)
    tel.set_rate_position(position_hz)
    tel.set_rate_health(2.0)  # SYS_STATUS and EKF_STATUS_REPORT
    tel.set_rate_in_air(4.0)  # EXTENDED_SYS_STATE
    tel.set_rate_home(1.0)


def test_mavsdk_arms_takes_off_flies_a_raw_mission_returns_and_sets_a_parameter():
    port = free_udp_port()
    with running_swarm(udp_gcs_port=port, speedup=SPEEDUP) as swarm:
        v = swarm.vehicles[0]
        m = _mavsdk_gcs(port)
        try:
            system = m.first_autopilot(10.0)
            assert system is not None, "MAVSDK saw no autopilot (HEARTBEAT from component 1)"
            assert system.get_system_id() == 1
            assert system.autopilot_type().name == "ARDUPILOT"
            tel, action, raw, param = Telemetry(system), Action(system), MissionRaw(system), Param(system)
            _request_telemetry(tel)
            wait_for(lambda: _healthy(tel), 15, "global position, home and armable health")
            home = tel.home()
            assert home.latitude_deg == pytest.approx(swarm.config.home.lat_deg, abs=1e-6)
            assert home.absolute_altitude_m == pytest.approx(swarm.config.home.alt_amsl_m, abs=0.01)

            # parameters: read, write, read back; the emulator's value changes
            assert param.get_param_int("RTL_ALT") == 1500
            param.set_param_int("RTL_ALT", 2000)
            assert v.params["RTL_ALT"] == 2000.0
            assert param.get_param_int("RTL_ALT") == 2000
            param.set_param_float("WPNAV_SPEED", 600.0)
            assert v.params["WPNAV_SPEED"] == 600.0

            # the client's view of the flight: every position MAVSDK reports
            track: list[tuple[float, float, float]] = []
            frame = swarm.world.frame

            def on_position(p, _ud):
                e, n, _ = frame.to_local(p.latitude_deg, p.longitude_deg, frame.origin.alt_amsl_m)
                track.append((float(e), float(n), p.relative_altitude_m))

            tel.subscribe_position(on_position)

            # a mission as ArduPilot users upload it with MAVSDK: home at seq 0, then 3 items
            items = [RawItem(0, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                             round(home.latitude_deg * 1e7), round(home.longitude_deg * 1e7),
                             home.absolute_altitude_m, M.MAV_MISSION_TYPE_MISSION)]
            for seq, (e, n, up) in enumerate(WAYPOINTS_ENU, start=1):
                p = frame.point(e, n)
                items.append(RawItem(seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                     int(seq == 1), 1, 0, 0, 0, math.nan, round(p.lat_deg * 1e7),
                                     round(p.lon_deg * 1e7), up, M.MAV_MISSION_TYPE_MISSION))
            raw.upload_mission(items)
            assert [it.seq for it in v.mission] == [1, 2, 3]
            assert [(it.command, it.x, it.y, it.z) for it in v.mission] == [
                (it.command, it.x, it.y, it.z) for it in items[1:]
            ]

            progress: list[tuple[int, int]] = []
            raw.subscribe_mission_progress(lambda p, _ud: progress.append((p.current, p.total)))

            action.arm()
            assert v.armed
            action.set_takeoff_altitude(10.0)
            action.takeoff()  # MAVSDK switches an ArduPilot vehicle to GUIDED first
            assert v.mode == CopterMode.GUIDED
            wait_for(lambda: tel.position().relative_altitude_m > 9.5, 20, "take-off to 10 m")
            assert tel.in_air()

            raw.start_mission()
            wait_for(raw.is_mission_finished, 30, "MAVSDK to report the mission finished")
            assert v.mode == CopterMode.AUTO
            assert progress[0] == (1, 4) and progress[-1] == (4, 4)
            currents = [c for c, _ in progress]
            assert currents == sorted(currents) and {1, 2, 3, 4} <= set(currents)

            # the vehicle flew to each waypoint, in order (within WPNAV_RADIUS, 2 m)
            visits = []
            for e, n, up in WAYPOINTS_ENU:
                dist = [math.dist((e, n, up), p) for p in track]
                k = min(range(len(dist)), key=dist.__getitem__)
                assert dist[k] < 3.0, f"never came within 3 m of waypoint {(e, n, up)}: {dist[k]:.1f} m"
                visits.append(k)
            assert visits == sorted(visits)

            n_before_rtl = len(track)
            action.return_to_launch()
            wait_for(lambda: not tel.in_air() and not tel.armed(), 40, "RTL to land and disarm")
            assert v.mode == CopterMode.RTL and v.landed and not v.armed
            x, y, z = v.position_enu_m
            assert math.hypot(x, y) < 1.0 and z == pytest.approx(0.0, abs=0.05)
            peak = max(p[2] for p in track[n_before_rtl:])
            assert peak == pytest.approx(20.0, abs=0.5)  # climbed to the RTL_ALT we set
            assert swarm.errors == 0 and v.counters["errors"] == 0
        finally:
            m.destroy()


def test_mavsdk_addresses_the_second_of_two_vehicles_on_one_shared_port():
    port = free_udp_port()
    with running_swarm(vehicles=2, udp_gcs_port=port, speedup=SPEEDUP) as swarm:
        v1, v2 = swarm.vehicles
        m = _mavsdk_gcs(port)
        try:
            wait_for(lambda: m.system_count() >= 2, 10, "MAVSDK to discover both vehicles")
            systems = {s.get_system_id(): s for s in m.get_systems()}
            assert set(systems) == {1, 2}
            assert all(s.has_autopilot() for s in systems.values())
            s2 = systems[2]
            tel = Telemetry(s2)
            _request_telemetry(tel, position_hz=2.0)
            wait_for(lambda: _healthy(tel), 15, "vehicle 2 healthy")
            lat2, lon2, _ = swarm.world.homes_geo[1]
            assert tel.position().longitude_deg == pytest.approx(float(lon2), abs=1e-7)
            assert tel.home().latitude_deg == pytest.approx(float(lat2), abs=1e-7)
            assert v2.streams.keys() - v1.streams.keys()  # the rate requests reached vehicle 2 only

            Param(s2).set_param_int("RTL_ALT", 2500)
            assert (v1.params["RTL_ALT"], v2.params["RTL_ALT"]) == (1500.0, 2500.0)

            # MAVSDK's Mission plugin numbers the first item seq 0 and, for ArduPilot, does
            # not prepend home: like ArduCopter, the emulator takes seq 0 as home, so only
            # the 2nd and 3rd items remain, as seq 1 and 2, on vehicle 2 only.
            frame = swarm.world.frame
            plan = []
            for e, n, up in WAYPOINTS_ENU:
                p = frame.point(e, n)
                plan.append(PlanItem(latitude_deg=p.lat_deg, longitude_deg=p.lon_deg,
                                     relative_altitude_m=up, is_fly_through=True))
            Mission(s2).upload_mission(MissionPlan(plan))
            assert v1.mission == []
            assert [it.seq for it in v2.mission] == [1, 2]
            assert [(round(it.x * 1e-7, 6), round(it.y * 1e-7, 6), it.z) for it in v2.mission] == [
                (round(it.latitude_deg, 6), round(it.longitude_deg, 6), it.relative_altitude_m)
                for it in plan[1:]
            ]

            action = Action(s2)
            action.arm()
            assert v2.armed and not v1.armed
            action.disarm()
            assert not v2.armed
        finally:
            m.destroy()


def test_mavsdk_sees_a_vehicle_that_stops_talking_as_disconnected():
    port = free_udp_port()
    with running_swarm(udp_gcs_port=port, speedup=SPEEDUP) as swarm:
        m = _mavsdk_gcs(port)
        try:
            system = m.first_autopilot(10.0)
            assert system is not None
            wait_for(system.is_connected, 5, "connected")
            changes: list[bool] = []
            lock = threading.Lock()

            def on_connected(connected, _ud):
                with lock:
                    changes.append(connected)

            system.subscribe_is_connected(on_connected)
            swarm.cut(1, duration_s=60.0)  # simulated seconds: 6 s of wall time at 10x
            wait_for(lambda: not system.is_connected(), 8, "MAVSDK to time the vehicle out")
            swarm.cut(1, duration_s=0.0)  # the cut is over
            wait_for(system.is_connected, 8, "MAVSDK to see the vehicle again")
            with lock:
                assert False in changes
        finally:
            m.destroy()
