"""The emulated ArduCopter, driven tick by tick in virtual time with real MAVLink frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.vgcs import VirtualGcs

from mavlink_sim import wire
from mavlink_sim.plume import Co2Sensor, NormalisedPlume

pytestmark = pytest.mark.unit

M = wire.mavlink
Mode = wire.CopterMode


def test_heartbeat_identifies_an_arducopter_at_one_hertz():
    g = VirtualGcs(2)
    g.run(10.0)
    for sysid in (1, 2):
        hbs = g.received("HEARTBEAT", sysid)
        assert 9 <= len(hbs) <= 11
        hb = hbs[-1]
        assert hb.type == M.MAV_TYPE_QUADROTOR
        assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.get_srcComponent() == 1
        assert hb.custom_mode == Mode.STABILIZE
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == M.MAV_STATE_STANDBY
    seqs = [m.get_seq() for _, m in g.log if m.get_srcSystem() == 1]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))  # no gaps, no repeats


def test_streams_nothing_but_heartbeat_and_co2_until_asked():
    g = VirtualGcs(1)
    g.run(10.0)
    types = {m.get_type() for _, m in g.log}
    assert types <= {"HEARTBEAT", "NAMED_VALUE_FLOAT", "STATUSTEXT", "HOME_POSITION"}
    co2 = g.received("NAMED_VALUE_FLOAT")
    assert 19 <= len(co2) <= 21  # 2 Hz default
    assert all(m.name == wire.CO2_NAME and m.value == pytest.approx(420.0) for m in co2)
    assert g.request_interval(1, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5) == M.MAV_RESULT_ACCEPTED
    t0 = g.t
    g.run(10.0)
    gpi = g.received("GLOBAL_POSITION_INT", since=t0 + 1e-9)
    assert 49 <= len(gpi) <= 51
    times = np.diff([m.time_boot_ms for m in gpi])
    assert np.all(np.abs(times - 200) <= 20)


def test_request_data_stream_groups_and_stop():
    g = VirtualGcs(1)
    g.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
    g.run(5.0)
    types = {m.get_type() for _, m in g.log}
    for t in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "GPS_RAW_INT",
              "SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "SYSTEM_TIME", "MISSION_CURRENT"):
        assert t in types
    assert 19 <= len(g.received("ATTITUDE")) <= 21
    g.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))
    t0 = g.t
    g.run(3.0)
    assert not g.received("ATTITUDE", since=t0 + 0.05)


def test_system_time_and_time_boot_follow_simulated_time():
    g = VirtualGcs(1)
    g.request_interval(1, M.MAVLINK_MSG_ID_SYSTEM_TIME, 1)
    g.run(30.0)
    st = g.received("SYSTEM_TIME")[-1]
    assert st.time_boot_ms == pytest.approx(30_000, abs=1000)
    assert st.time_unix_usec == pytest.approx((1_700_000_000.0 + st.time_boot_ms / 1000) * 1e6, abs=1e3)


def test_arming_needs_a_position_in_guided_unless_forced_and_an_armable_mode():
    g = VirtualGcs(1, gps_lock_s=5.0)
    g.run(1.0)
    # STABILIZE needs no position (AP_Arming_Copter::gps_checks): it arms without a fix
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    assert g.set_mode(1, Mode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert "Arm: GPS 1: Bad fix" in g.statustexts()
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, wire.FORCE_ARM_MAGIC) == M.MAV_RESULT_ACCEPTED
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    g.run(5.0)
    assert g.set_mode(1, Mode.RTL) == M.MAV_RESULT_ACCEPTED  # disarmed: mode changes are free
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert "Arm: RTL mode not armable" in g.statustexts()
    assert g.set_mode(1, Mode.GUIDED) == M.MAV_RESULT_ACCEPTED
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.vehicle().armed


def test_takeoff_rules_and_climb():
    g = VirtualGcs(1)
    g.run(3.0)
    takeoff = (M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    assert g.command(1, *takeoff) == M.MAV_RESULT_FAILED  # not armed, not GUIDED
    g.set_mode(1, Mode.GUIDED)
    assert g.command(1, *takeoff) == M.MAV_RESULT_FAILED  # not armed
    g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert g.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, math.nan) == M.MAV_RESULT_DENIED
    assert g.command(1, *takeoff) == M.MAV_RESULT_ACCEPTED
    v = g.vehicle()
    g.run(1.0)
    assert 0 < v.position_enu_m[2] < 10
    assert v.flight.vel[0, 2] <= 2.5 + 1e-9  # WPNAV_SPEED_UP
    assert g.run_until(lambda: v.position_enu_m[2] == 10.0, 30)
    assert g.command(1, *takeoff) == M.MAV_RESULT_FAILED  # already flying


def test_unknown_command_is_unsupported_and_wrong_target_ignored():
    g = VirtualGcs(2)
    g.run(0.5)
    assert g.command(1, 31999) == M.MAV_RESULT_UNSUPPORTED
    g.send(M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert not g.vehicle(1).armed and not g.vehicle(2).armed
    # to vehicle 2 only: vehicle 1 must not answer
    start = len(g.log)
    g.send(M.MAVLink_command_long_message(2, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0))
    acks = [m for _, m in g.log[start:] if m.get_type() == "COMMAND_ACK"]
    assert [a.get_srcSystem() for a in acks] == [2]
    assert acks[0].target_system == wire.GCS_SYSID and acks[0].target_component == wire.GCS_COMPONENT


def test_guided_global_target_is_reached_exactly_and_reported_in_global_position():
    g = VirtualGcs(1)
    g.takeoff()
    v = g.vehicle()
    frame = g.swarm.world.frame
    lat, lon, _ = frame.to_global(30.0, 40.0, 0.0)
    g.send(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
        wire.deg_e7(float(lat)), wire.deg_e7(float(lon)), 12.0, 0, 0, 0, 0, 0, 0, 0, 0))
    max_speed = 0.0
    for _ in range(40 * 50):
        g.run(0.02)
        max_speed = max(max_speed, v.flight.horizontal_speed(0))
    assert v.position_enu_m == pytest.approx((30.0, 40.0, 12.0), abs=0.01)
    assert max_speed <= 5.0 + 1e-9  # WPNAV_SPEED 500 cm/s
    assert max_speed > 4.9
    g.request_interval(1, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 2)
    g.run(1.0)
    gpi = g.received("GLOBAL_POSITION_INT")[-1]
    assert gpi.lat == wire.deg_e7(float(lat)) and abs(gpi.lon - wire.deg_e7(float(lon))) <= 1
    assert gpi.relative_alt == 12_000
    assert gpi.alt == pytest.approx((1528.0 + 12.0) * 1000, abs=5)


def test_guided_local_velocity_target_times_out_after_three_seconds():
    g = VirtualGcs(1)
    g.takeoff()
    v = g.vehicle()
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0))
    g.run(2.0)
    assert v.flight.vel[0, 1] == pytest.approx(2.0)  # north
    g.run(4.0)
    assert np.allclose(v.flight.vel[0], 0.0)  # stopped after the 3 s timeout
    north = v.position_enu_m[1]
    g.run(2.0)
    assert v.position_enu_m[1] == pytest.approx(north)


def test_guided_targets_are_ignored_outside_guided():
    g = VirtualGcs(1)
    g.takeoff()
    g.set_mode(1, Mode.LOITER)
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 50, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run(5.0)
    assert g.vehicle().position_enu_m[1] == pytest.approx(0.0, abs=1e-6)


def test_speed_parameter_and_change_speed_limit_horizontal_speed():
    g = VirtualGcs(1)
    g.takeoff()
    v = g.vehicle()
    g.send(M.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 300.0, M.MAV_PARAM_TYPE_REAL32))
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 0, 60, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    peak = 0.0
    for _ in range(500):
        g.run(0.02)
        peak = max(peak, v.flight.horizontal_speed(0))
    assert peak == pytest.approx(3.0, abs=1e-6)
    assert g.command(1, M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.5) == M.MAV_RESULT_ACCEPTED
    g.run(3.0)
    assert v.flight.horizontal_speed(0) == pytest.approx(1.5, abs=1e-6)


def test_disarm_in_flight_needs_force_and_then_the_vehicle_falls():
    g = VirtualGcs(1)
    g.takeoff(alt=20)
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, wire.FORCE_DISARM_MAGIC) == M.MAV_RESULT_ACCEPTED
    v = g.vehicle()
    assert g.run_until(lambda: v.landed, 5)
    assert v.crashed and not v.armed
    g.run(1.5)
    assert g.received("HEARTBEAT")[-1].system_status == M.MAV_STATE_EMERGENCY


def test_rtl_climbs_to_rtl_alt_returns_home_lands_and_disarms():
    g = VirtualGcs(1)
    g.takeoff(alt=5)
    v = g.vehicle()
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 40, 30, -5, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run_until(lambda: v.flight.at_target(0), 60)
    assert g.command(1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    g.run(3.0)
    x, y, z = v.position_enu_m
    assert (x, y) == pytest.approx((30.0, 40.0), abs=0.5)  # climbs first, in place
    assert z > 5.5
    peak = 0.0
    while not v.landed and g.t < 300:
        g.run(0.5)
        peak = max(peak, v.position_enu_m[2])
    assert peak == pytest.approx(15.0)  # RTL_ALT 1500 cm
    assert v.landed and not v.armed
    assert v.position_enu_m == pytest.approx(v.home_enu_m, abs=0.05)
    assert g.received("HEARTBEAT")[-1].custom_mode == Mode.RTL


def test_land_descends_in_place_and_disarms_on_touchdown():
    g = VirtualGcs(1)
    g.takeoff(alt=15)
    v = g.vehicle()
    assert g.command(1, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    g.run(2.0)
    assert v.flight.vel[0, 2] == pytest.approx(-1.5)  # WPNAV_SPEED_DN above 10 m
    g.run_until(lambda: v.position_enu_m[2] < 5, 30)
    g.run(1.0)
    assert v.flight.vel[0, 2] == pytest.approx(-0.5)  # LAND_SPEED below 10 m
    assert g.run_until(lambda: v.landed, 30)
    assert not v.armed and "Landed" in g.statustexts()


def _upload(g: VirtualGcs, items: list[tuple], sysid: int = 1) -> int:
    """Upload (command, frame, p1, x_deg, y_deg, z) items ArduPilot-style (seq 0 = home)."""
    g.send(M.MAVLink_mission_count_message(sysid, 1, len(items) + 1, M.MAV_MISSION_TYPE_MISSION))
    lat0, lon0, alt0 = g.swarm.world.homes_geo[sysid - 1]
    rows = [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_INT, 0, lat0, lon0, alt0), *items]
    for _ in range(len(rows) + 2):
        reqs = [m for _, m in g.log if m.get_type() == "MISSION_REQUEST_INT"]
        acks = [m for _, m in g.log if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1].type
        seq = reqs[-1].seq
        cmd, frame, p1, x, y, z = rows[seq]
        g.send(M.MAVLink_mission_item_int_message(
            sysid, 1, seq, frame, cmd, 0, 1, p1, 0, 0, 0, wire.deg_e7(x), wire.deg_e7(y), z,
            M.MAV_MISSION_TYPE_MISSION))
    acks = [m for _, m in g.log if m.get_type() == "MISSION_ACK"]
    return acks[-1].type


def _ll(g: VirtualGcs, x: float, y: float) -> tuple[float, float]:
    lat, lon, _ = g.swarm.world.frame.to_global(x, y, 0.0)
    return float(lat), float(lon)


def test_mission_upload_download_and_auto_flight_with_item_zero_home():
    g = VirtualGcs(1)
    g.run(3.0)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        (M.MAV_CMD_NAV_TAKEOFF, rel, 0, 0.0, 0.0, 10.0),
        (M.MAV_CMD_NAV_WAYPOINT, rel, 2.0, *_ll(g, 20, 0), 10.0),
        (M.MAV_CMD_NAV_WAYPOINT, rel, 0, *_ll(g, 20, 20), 12.0),
        (M.MAV_CMD_NAV_LAND, rel, 0, 0.0, 0.0, 0.0),
    ]
    assert _upload(g, items) == M.MAV_MISSION_ACCEPTED
    v = g.vehicle()
    assert [it.seq for it in v.mission] == [1, 2, 3, 4]
    # download: count includes home at seq 0, which is the real home
    g.log.clear()
    g.send(M.MAVLink_mission_request_list_message(1, 1, M.MAV_MISSION_TYPE_MISSION))
    assert g.received("MISSION_COUNT")[-1].count == 5
    g.send(M.MAVLink_mission_request_int_message(1, 1, 0, M.MAV_MISSION_TYPE_MISSION))
    home = g.received("MISSION_ITEM_INT")[-1]
    assert (home.seq, home.x) == (0, wire.deg_e7(float(g.swarm.world.homes_geo[0][0])))
    g.send(M.MAVLink_mission_request_int_message(1, 1, 2, M.MAV_MISSION_TYPE_MISSION))
    assert g.received("MISSION_ITEM_INT")[-1].param1 == 2.0
    # AUTO from the ground, armed: starts with the take-off item
    g.set_mode(1, Mode.GUIDED)
    assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.set_mode(1, Mode.AUTO) == M.MAV_RESULT_ACCEPTED
    assert g.run_until(lambda: v.landed and not v.armed, 200)
    reached = [m.seq for m in g.received("MISSION_ITEM_REACHED")]
    assert reached[:3] == [1, 2, 3]
    x, y, _ = v.position_enu_m
    assert (x, y) == pytest.approx((20.0, 20.0), abs=2.1)  # landed near the last waypoint


def test_auto_is_refused_without_a_mission_or_without_a_takeoff_item_on_the_ground():
    g = VirtualGcs(1)
    g.run(3.0)
    g.set_mode(1, Mode.GUIDED)
    g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert g.set_mode(1, Mode.AUTO) == M.MAV_RESULT_FAILED
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert _upload(g, [(M.MAV_CMD_NAV_WAYPOINT, rel, 0, *_ll(g, 5, 5), 10.0)]) == M.MAV_MISSION_ACCEPTED
    assert g.set_mode(1, Mode.AUTO) == M.MAV_RESULT_FAILED
    assert any("Missing Takeoff" in t for t in g.statustexts())


def test_mission_upload_rejects_unsupported_items_and_frames():
    g = VirtualGcs(1)
    g.run(3.0)
    assert _upload(g, [(M.MAV_CMD_DO_DIGICAM_CONTROL, 0, 0, 0.0, 0.0, 0.0)]) == M.MAV_MISSION_UNSUPPORTED
    g.log.clear()
    assert _upload(g, [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_BODY_NED, 0, 0.0, 0.0, 5.0)]) == (
        M.MAV_MISSION_UNSUPPORTED_FRAME)
    assert g.vehicle().mission == []


def test_mission_clear_and_set_current():
    g = VirtualGcs(1)
    g.run(3.0)
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    _upload(g, [(M.MAV_CMD_NAV_WAYPOINT, rel, 0, *_ll(g, 5, 5), 10.0),
                (M.MAV_CMD_NAV_WAYPOINT, rel, 0, *_ll(g, 9, 5), 10.0)])
    g.send(M.MAVLink_mission_set_current_message(1, 1, 2))
    assert g.received("MISSION_CURRENT")[-1].seq == 2
    g.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_MISSION))
    assert g.received("MISSION_ACK")[-1].type == M.MAV_MISSION_ACCEPTED
    assert g.vehicle().mission == []


def test_parameters_list_read_set_echo_and_bad_values():
    g = VirtualGcs(1)
    g.send(M.MAVLink_param_request_list_message(1, 1))
    values = g.received("PARAM_VALUE")
    names = {m.param_id for m in values}
    for name in ("MAV_SYSID", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "RTL_ALT", "WPNAV_SPEED",
                 "WPNAV_ACCEL", "FENCE_ENABLE", "FENCE_RADIUS", "FENCE_ALT_MAX", "BATT_CAPACITY"):
        assert name in names
    assert all(m.param_count == len(values) for m in values)
    assert sorted(m.param_index for m in values) == list(range(len(values)))
    g.log.clear()
    g.send(M.MAVLink_param_set_message(1, 1, b"RTL_ALT", 2500.0, M.MAV_PARAM_TYPE_INT32))
    echo = g.received("PARAM_VALUE")[-1]
    assert (echo.param_id, echo.param_value) == ("RTL_ALT", 2500.0)
    g.log.clear()
    g.send(M.MAVLink_param_request_read_message(1, 1, b"RTL_ALT", -1))
    assert g.received("PARAM_VALUE")[-1].param_value == 2500.0
    g.log.clear()
    g.send(M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
    g.send(M.MAVLink_param_set_message(1, 1, b"RTL_ALT", math.nan, M.MAV_PARAM_TYPE_INT32))
    assert g.received("PARAM_VALUE") == []
    assert g.vehicle().params["RTL_ALT"] == 2500.0


def test_gcs_failsafe_arms_only_after_a_gcs_heartbeat_and_fires_after_the_timeout():
    g = VirtualGcs(1, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5}, heartbeat=False)
    g.run(3.0)
    g.set_mode(1, Mode.GUIDED)
    g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    g.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    g.run(20.0)  # no GCS heartbeat ever: no failsafe
    v = g.vehicle()
    assert v.mode == Mode.GUIDED and not v.gcs_failsafe
    g.heartbeat = True
    g._next_hb = g.t
    g.run(3.0)
    g.heartbeat = False
    t_last = max(t for t, m in g.log) if g.log else g.t
    assert g.run_until(lambda: v.gcs_failsafe, 10)
    assert 5.0 <= g.t - (t_last - 1.0) <= 6.5
    assert v.mode == Mode.RTL
    assert "GCS Failsafe" in g.statustexts()
    g.run(1.5)
    assert g.received("HEARTBEAT")[-1].system_status == M.MAV_STATE_CRITICAL


def test_geofence_breach_switches_to_rtl():
    g = VirtualGcs(1, params={"FENCE_ENABLE": 1, "FENCE_RADIUS": 30})
    g.takeoff()
    v = g.vehicle()
    # a position target outside the fence is dropped (ModeGuided::set_destination), so fly
    # out on velocity targets, which ArduCopter does not check against the fence
    for _ in range(30):
        g.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0))
        if g.run_until(lambda: v.mode == Mode.RTL, 1.0):
            break
    assert v.mode == Mode.RTL
    assert math.hypot(*v.position_enu_m[:2]) == pytest.approx(30, abs=1.0)
    assert any("Fence Breached" in t for t in g.statustexts())


def test_low_battery_voltage_triggers_the_set_action_after_the_timer():
    g = VirtualGcs(1, params={"BATT_LOW_VOLT": 14.0, "BATT_FS_LOW_ACT": 2})
    g.takeoff()
    v = g.vehicle()
    g.swarm.drain_battery(1, 3.0)
    g.run(1.0)
    assert v.mode == Mode.GUIDED  # BATT_LOW_TIMER: 10 s below the threshold first
    assert g.run_until(lambda: v.mode == Mode.RTL, 15)
    assert any(t.startswith("Battery 1 is low ") for t in g.statustexts())


def test_battery_lasts_about_an_hour_of_hover():
    g = VirtualGcs(1, tick_hz=5, params={"BATT_CRT_MAH": 1})
    g.takeoff()
    v = g.vehicle()
    start = g.t
    assert g.run_until(lambda: v.battery_fs > 0, 5000)
    minutes = (g.t - start) / 60
    assert 55 <= minutes <= 70


def test_co2_reading_follows_the_plume():
    sensor = Co2Sensor(NormalisedPlume(source_xy_m=(10.0, 0.0)), ppm_per_unit=200.0)
    g = VirtualGcs(1, sensor=sensor)
    g.takeoff()
    g.run(1.0)
    assert g.received("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(420.0)
    mx, my = sensor.field.max_location_m
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, my, mx, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run(15.0)
    assert g.received("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(620.0, abs=0.01)


def test_same_seed_and_inputs_give_the_same_trajectories_and_readings():
    def fly(seed: int):
        sensor = Co2Sensor(NormalisedPlume(source_xy_m=(5.0, 0.0)), ppm_per_unit=100.0)
        g = VirtualGcs(3, sensor=sensor, seed=seed, params={"SIM_CO2_NOISE": 2.0})
        for sysid in (1, 2, 3):
            g.takeoff(sysid, alt=5 + sysid)
        g.swarm.impair(2, drop_pct=30)
        for k in range(10):
            for sysid in (1, 2, 3):
                g.send(M.MAVLink_set_position_target_local_ned_message(
                    0, sysid, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                    k * 2.0, sysid * 3.0 + k, -6, 0, 0, 0, 0, 0, 0, 0, 0))
            g.run(1.3)
        co2 = [(m.get_srcSystem(), m.time_boot_ms, m.value) for m in g.received("NAMED_VALUE_FLOAT")]
        return g.swarm.world.flight.pos.copy(), co2

    pos_a, co2_a = fly(7)
    pos_b, co2_b = fly(7)
    pos_c, co2_c = fly(8)
    assert np.array_equal(pos_a, pos_b)
    assert co2_a == co2_b
    assert co2_a != co2_c  # the seed matters (noise and dropped frames)


def test_kill_cut_sensor_and_impair_faults_in_virtual_time():
    g = VirtualGcs(4)
    g.run(2.0)
    g.swarm.kill(1)
    g.swarm.cut(2, duration_s=5.0)
    g.swarm.fail_sensor(3)
    g.swarm.impair(4, drop_pct=50)
    t0 = g.t
    g.run(4.0)
    since = t0 + 0.05
    assert g.received("HEARTBEAT", 1, since) == []
    assert g.received("HEARTBEAT", 2, since) == []
    assert g.received("NAMED_VALUE_FLOAT", 3, since) == []
    assert len(g.received("HEARTBEAT", 3, since)) >= 3
    assert "CO2 sensor failed" in g.statustexts(3)
    g.run(16.0)
    assert g.received("HEARTBEAT", 1, since) == []  # killed stays silent
    assert len(g.received("HEARTBEAT", 2, t0 + 5.5)) >= 13  # the cut is over
    co2_4 = len(g.received("NAMED_VALUE_FLOAT", 4, since))
    assert 10 <= co2_4 <= 30  # about half of 40
    assert g.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) is not None


def test_scheduled_faults_apply_at_their_simulated_time():
    g = VirtualGcs(2)
    g.swarm.kill(2, at_s=3.0)
    g.swarm.drain_battery(1, 50.0, at_s=2.0)
    g.run(5.0)
    hb = g.received("HEARTBEAT", 2)
    assert max(m.get_header().seq for m in hb) >= 0
    last = max(t for t, m in g.log if m.get_srcSystem() == 2)
    assert 2.49 <= last < 3.0  # nothing from the tick of the kill on
    assert g.vehicle(1).battery_remaining == pytest.approx(0.5, abs=0.01)
    assert [f.kind for _, f in g.swarm.applied_faults] == ["battery", "kill"]


def test_cut_link_keeps_flying_and_its_own_gcs_failsafe_reacts():
    g = VirtualGcs(1, params={"FS_GCS_ENABLE": 1})
    g.takeoff()
    v = g.vehicle()
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 20, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    g.swarm.cut(1, duration_s=12.0)
    t0 = g.t
    g.run(3.0)
    assert v.position_enu_m[1] > 5  # flying on towards its target
    assert g.received("HEARTBEAT", since=t0 + 0.05) == []
    assert g.run_until(lambda: v.mode == Mode.RTL, 5.0)
    assert v.last_gcs_heartbeat_s <= t0  # nothing got through the cut
    assert 5.0 <= g.t - v.last_gcs_heartbeat_s <= 5.15  # FS_GCS_TIMEOUT after the last one
    g.run(10.0)
    assert g.received("HEARTBEAT", since=t0 + 12.05)  # the link is back
    assert "GCS Failsafe Cleared" in g.statustexts()


def test_impaired_link_delays_duplicates_and_reorders_frames():
    g = VirtualGcs(2)
    g.swarm.impair(1, delay_s=0.5)
    g.request_interval(2, M.MAVLINK_MSG_ID_ATTITUDE, 20)
    g.swarm.impair(2, duplicate_pct=50, reorder_pct=50)
    g.run(20.0)
    co2 = [(t, m) for t, m in g.log if m.get_type() == "NAMED_VALUE_FLOAT"]
    late = [t - m.time_boot_ms / 1000 for t, m in co2 if m.get_srcSystem() == 1]
    assert min(late) >= 0.5 - 1e-6 and max(late) <= 0.5 + 0.03
    seqs = [m.get_seq() for _, m in g.log if m.get_srcSystem() == 2]
    assert len(seqs) > len(set(seqs)) + 5  # duplicates
    assert any(b < a for a, b in zip(seqs, seqs[1:]) if a - b < 200)  # out of order


def test_reposition_by_command_int_and_message_interval_query():
    g = VirtualGcs(1)
    g.takeoff()
    v = g.vehicle()
    lat, lon, _ = g.swarm.world.frame.to_global(-15.0, 25.0, 0.0)
    res = g.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        -1, 0, 0, math.nan, wire.deg_e7(float(lat)), wire.deg_e7(float(lon)), 8.0)
    assert res == M.MAV_RESULT_ACCEPTED
    g.run(20.0)
    assert v.position_enu_m == pytest.approx((-15.0, 25.0, 8.0), abs=0.02)
    g.set_mode(1, Mode.LOITER)
    res = g.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        -1, 0, 0, 0, wire.deg_e7(float(lat)), wire.deg_e7(float(lon)), 8.0)
    assert res == M.MAV_RESULT_DENIED  # not GUIDED and no change-mode flag
    g.request_interval(1, M.MAVLINK_MSG_ID_ATTITUDE, 4)
    assert g.command(1, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE) == M.MAV_RESULT_ACCEPTED
    assert g.received("MESSAGE_INTERVAL")[-1].interval_us == 250_000
    assert g.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == M.MAV_RESULT_ACCEPTED
    g.command(1, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    assert g.received("MESSAGE_INTERVAL")[-1].interval_us == -1
    assert g.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == M.MAV_RESULT_FAILED


def test_nan_and_out_of_range_command_fields_are_denied_and_the_vehicle_keeps_flying():
    g = VirtualGcs(1)
    g.takeoff()
    v = g.vehicle()
    for cmd, params in [
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan,)),
        (M.MAV_CMD_DO_SET_MODE, (math.nan, 4)),
        (M.MAV_CMD_DO_CHANGE_SPEED, (1, math.inf)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (math.nan, 1e5)),
        (M.MAV_CMD_REQUEST_MESSAGE, (math.nan,)),
        (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, -5)),
    ]:
        assert g.command(1, cmd, *params) in (M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED)
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, math.nan, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    assert g.set_mode(1, 99) == M.MAV_RESULT_FAILED
    g.run(2.0)
    assert v.armed and v.mode == Mode.GUIDED
    assert v.position_enu_m == pytest.approx((0.0, 0.0, 10.0))
    assert v.counters["refused"] >= 7
