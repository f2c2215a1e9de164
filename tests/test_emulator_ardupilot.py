"""The emulator as strict as ArduCopter (issue 14): boot and EKF convergence, pre-arm checks
and their texts, the battery, fence-checked GUIDED targets, the GCS failsafe's sysid, RTL's
cone and the 4.7 parameter names. Each test names the ArduPilot source it follows.

Unit tests drive the swarm in virtual time through real MAVLink frames (support.vgcs); the
last test talks to a running swarm over a real UDP socket with pymavlink.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from support.loopback import free_udp_port, running_swarm
from support.vgcs import VirtualGcs

from mavlink_sim import wire
from mavlink_sim.boot import BootTimeline

M = wire.mavlink
Mode = wire.CopterMode
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK


def texts_with_times(g: VirtualGcs, prefix: str = "") -> list[tuple[float, int, str]]:
    return [(t, m.severity, m.text) for t, m in g.log
            if m.get_type() == "STATUSTEXT" and m.text.startswith(prefix)]


def sitl(**kw) -> VirtualGcs:
    """A vehicle with ArduCopter SITL's boot timeline (the emulator API's default)."""
    kw.setdefault("ekf_ready_s", 42.0)
    return VirtualGcs(1, **kw)


# ---------------------------------------------------------------- boot and EKF (AP_NavEKF3)
@pytest.mark.unit
def test_boot_gives_gps_fix_then_home_at_20_s_then_the_ekf_uses_gps_at_42_s():
    g = sitl()
    g.request_interval(1, M.MAVLINK_MSG_ID_GPS_RAW_INT, 2)
    g.request_interval(1, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2)
    g.run(45.0)
    gps = [(t, m.fix_type, m.satellites_visible) for t, m in g.log if m.get_type() == "GPS_RAW_INT"]
    assert gps[0][1] == M.GPS_FIX_TYPE_NO_GPS and gps[0][2] == 0
    assert any(f == M.GPS_FIX_TYPE_NO_FIX for _, f, _ in gps)
    first_fix = min(t for t, f, _ in gps if f == M.GPS_FIX_TYPE_3D_FIX)
    assert 1.5 <= first_fix <= 2.6
    assert all(f == M.GPS_FIX_TYPE_3D_FIX and n == 10 for t, f, n in gps if t >= first_fix)
    fixes = [f for _, f, _ in gps]
    assert fixes == sorted(fixes)  # never back

    homes = [t for t, m in g.log if m.get_type() == "HOME_POSITION"]
    assert homes and homes[0] == pytest.approx(20.0, abs=0.05)
    using = [t for t, _, txt in texts_with_times(g) if txt == "EKF3 IMU0 is using GPS"]
    assert using == [pytest.approx(42.0, abs=0.05)]

    # EKF_STATUS_REPORT as NavEKF3_core::getFilterStatus converges
    ekf = [(t, m.flags) for t, m in g.log if m.get_type() == "EKF_STATUS_REPORT"]
    assert ekf[0][1] & M.EKF_UNINITIALIZED
    seen = []
    for _, flags in ekf:
        if not seen or seen[-1] != flags:
            seen.append(flags)
    assert seen == [M.EKF_UNINITIALIZED, 0x00A7, 0x033F]
    at = {flags: min(t for t, f in ekf if f == flags) for flags in seen}
    assert at[0x00A7] <= 1.5 and at[0x033F] == pytest.approx(42.0, abs=0.6)
    assert 0x00A7 & M.EKF_CONST_POS_MODE and not 0x00A7 & M.EKF_PRED_POS_HORIZ_ABS
    assert not 0x033F & M.EKF_CONST_POS_MODE and 0x033F & M.EKF_POS_HORIZ_ABS


@pytest.mark.unit
def test_boot_timeline_scales_with_the_ekf_time_and_zero_means_at_the_gps_fix():
    b = BootTimeline.arducopter(84.0)
    assert (b.gps_fix_s, b.home_s, b.gyros_s, b.ekf_s) == (2.0, 40.0, 50.0, 84.0)
    b0 = BootTimeline.arducopter(0.0, gps_fix_s=2.0)
    assert (b0.home_s, b0.gyros_s, b0.ekf_s) == (2.0, 0.0, 2.0)
    with pytest.raises(ValueError):
        BootTimeline.arducopter(-1.0)
    with pytest.raises(ValueError):
        BootTimeline.arducopter(math.nan)


# ------------------------------------------ pre-arm (AP_Arming.cpp, AP_Arming_Copter.cpp)
@pytest.mark.unit
def test_an_arm_at_home_time_is_refused_with_arducopters_reasons_and_accepted_once_the_ekf_uses_gps():
    g = sitl()
    g.run(20.5)  # HOME is there: what the ground station took for "ready"
    assert g.set_mode(1, Mode.GUIDED) == M.MAV_RESULT_ACCEPTED
    n = len(g.log)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    said = [(m.severity, m.text) for _, m in g.log[n:] if m.get_type() == "STATUSTEXT"]
    assert said == [(M.MAV_SEVERITY_CRITICAL, "Arm: Gyros inconsistent"),
                    (M.MAV_SEVERITY_CRITICAL, "Arm: Need Position Estimate")]
    assert not g.vehicle().armed
    g.run(10.0)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert g.statustexts()[-1] == "Arm: Need Position Estimate"
    assert g.run_until(lambda: g.vehicle().gps_ok, 15)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_ACCEPTED and g.vehicle().armed


@pytest.mark.unit
def test_before_home_guided_reports_the_gps_checks_and_stabilize_needs_no_position():
    g = sitl()
    g.run(1.5)
    g.set_mode(1, Mode.GUIDED)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert g.statustexts()[-2:] == ["Arm: Gyros inconsistent", "Arm: GPS 1: Bad fix"]
    g.run(5.0)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert g.statustexts()[-1] == "Arm: AHRS: waiting for home"
    # STABILIZE needs no position: only the gyros hold it back
    g.set_mode(1, Mode.STABILIZE)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert g.statustexts()[-1] == "Arm: Gyros inconsistent"
    g.run(20.0)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_ACCEPTED  # at 26.5 s, long before the EKF uses GPS


@pytest.mark.unit
def test_sys_status_prearm_bit_is_present_enabled_and_healthy_only_while_the_checks_pass():
    g = sitl()
    g.request_interval(1, M.MAVLINK_MSG_ID_SYS_STATUS, 2)
    g.set_mode(1, Mode.GUIDED)
    g.run(46.0)
    ss = [(t, m) for t, m in g.log if m.get_type() == "SYS_STATUS"]
    assert all(m.onboard_control_sensors_present & PREARM and m.onboard_control_sensors_enabled & PREARM
               for _, m in ss)
    healthy = [t for t, m in ss if m.onboard_control_sensors_health & PREARM]
    assert healthy and all(t >= 42.0 for t in healthy)
    assert min(healthy) <= 43.6  # the 1 Hz checks, then the next report
    assert all(m.onboard_control_sensors_health & PREARM for t, m in ss if t >= min(healthy))
    # ARMING_CHECK=0: not enabled (the mandatory position checks still hold arming back)
    g2 = sitl(params={"ARMING_CHECK": 0})
    g2.request_interval(1, M.MAVLINK_MSG_ID_SYS_STATUS, 1)
    g2.set_mode(1, Mode.GUIDED)
    g2.run(30.0)
    last = g2.received("SYS_STATUS")[-1]
    assert last.onboard_control_sensors_present & PREARM and not last.onboard_control_sensors_enabled & PREARM
    assert g2.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert g2.statustexts()[-1] == "Arm: Need Position Estimate"


@pytest.mark.unit
def test_prearm_failures_are_repeated_every_30_s_while_disarmed_and_failing():
    g = sitl(ekf_ready_s=100.0)  # HOME at 47.6 s, gyros at 59.5 s, EKF at 100 s
    g.set_mode(1, Mode.GUIDED)
    g.run(130.0)
    pre = texts_with_times(g, "PreArm: ")
    assert all(sev == M.MAV_SEVERITY_CRITICAL for _, sev, _ in pre)
    times = sorted({round(t, 3) for t, _, _ in pre})
    assert len(times) == 3  # none after the EKF uses GPS at 100 s
    # AP_Arming::update() at 1 Hz: shown once more than 30 s have passed since the last time
    assert 30.0 < times[0] <= 31.05
    assert all(30.0 < b - a <= 31.05 for a, b in zip(times, times[1:]))
    by_time = [[txt for tt, _, txt in pre if round(tt, 3) == t] for t in times]
    assert by_time[0] == ["PreArm: Gyros inconsistent", "PreArm: AHRS: waiting for home"]
    assert by_time[1] == by_time[2] == ["PreArm: Need Position Estimate"]


@pytest.mark.unit
def test_checks_that_start_failing_are_reported_within_seconds():
    g = sitl(ekf_ready_s=84.0)  # gyros consistent at 50 s
    g.run(52.0)
    assert g.vehicle().prearm_ok  # STABILIZE: passing
    g.set_mode(1, Mode.GUIDED)  # now a position is needed: failing
    t0 = g.t
    g.run(6.0)
    pre = [x for x in texts_with_times(g, "PreArm: ") if x[0] > t0]
    assert pre and pre[0][0] <= t0 + 5.1 and pre[0][2] == "PreArm: Need Position Estimate"
    assert not g.vehicle().prearm_ok


@pytest.mark.unit
def test_ekf_ready_zero_arms_as_soon_as_the_gps_has_its_fix():
    g = VirtualGcs(1, ekf_ready_s=0.0, gps_lock_s=2.0)
    g.run(2.1)
    g.set_mode(1, Mode.GUIDED)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_ACCEPTED


# ------------------------------------------- battery (AP_BattMonitor, ArduCopter/events.cpp)
def _batt_flight(**params) -> VirtualGcs:
    g = VirtualGcs(1, params=params)
    g.request_interval(1, M.MAVLINK_MSG_ID_SYS_STATUS, 2)
    g.request_interval(1, M.MAVLINK_MSG_ID_BATTERY_STATUS, 2)
    g.takeoff()
    return g


@pytest.mark.unit
def test_arducopter_battery_defaults_take_no_action_on_a_nearly_empty_battery():
    g = _batt_flight()
    v = g.vehicle()
    assert (v.params["BATT_FS_LOW_ACT"], v.params["BATT_FS_CRT_ACT"], v.params["BATT_CAPACITY"],
            v.params["BATT_LOW_VOLT"], v.params["BATT_LOW_MAH"], v.params["BATT_CRT_VOLT"],
            v.params["BATT_CRT_MAH"], v.params["BATT_LOW_TIMER"]) == (0, 0, 3300, 10.5, 0, 0, 0, 10)
    g.swarm.drain_battery(1, 2.0)
    g.run(30.0)
    assert v.mode == Mode.GUIDED and v.battery_fs == 0
    assert not any(t.startswith("Battery") for t in g.statustexts())
    ss, bs = g.received("SYS_STATUS")[-1], g.received("BATTERY_STATUS")[-1]
    assert ss.battery_remaining in (1, 2) and bs.battery_remaining in (1, 2)
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert 13.0 < ss.voltage_battery / 1000 < 13.6  # a 4S pack nearly empty, under load
    assert bs.voltages[0] == ss.voltage_battery and list(bs.voltages[1:]) == [65535] * 9
    assert (bs.battery_function, bs.type, bs.temperature) == (
        M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, 32767)
    assert bs.current_battery == ss.current_battery > 0
    assert 3300 * 0.98 < bs.current_consumed < 3300
    assert bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_OK


@pytest.mark.unit
def test_low_capacity_failsafe_fires_at_once_with_arducopters_texts_and_action():
    g = _batt_flight(BATT_LOW_MAH=500, BATT_FS_LOW_ACT=2, BATT_CRT_MAH=200, BATT_FS_CRT_ACT=1)
    v = g.vehicle()
    g.swarm.drain_battery(1, 14.0)  # 462 mAh left
    g.run(0.5)
    texts = texts_with_times(g, "Battery")
    assert [sev for _, sev, _ in texts] == [M.MAV_SEVERITY_WARNING] * 2
    assert texts[0][2].startswith("Battery 1 is low ") and texts[0][2].endswith(" mAh")
    assert " used 28" in texts[0][2] and "V used" in texts[0][2]
    assert texts[1][2] == "Battery Failsafe"
    assert v.mode == Mode.RTL and v.battery_fs == 1
    g.run(1.0)
    assert g.received("BATTERY_STATUS")[-1].charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW
    assert not g.received("SYS_STATUS")[-1].onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    assert g.received("HEARTBEAT")[-1].system_status == M.MAV_STATE_CRITICAL
    g.swarm.drain_battery(1, 5.0)
    g.run(0.5)
    assert v.mode == Mode.LAND and v.battery_fs == 2
    assert any(t.startswith("Battery 1 is critical ") for t in g.statustexts())
    assert g.run_until(lambda: not v.armed, 120)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_FAILED
    assert "Arm: Battery 1 low capacity failsafe" in g.statustexts()
    assert "Arm: Battery failsafe" in g.statustexts()


@pytest.mark.unit
def test_a_battery_failsafe_on_the_ground_disarms():
    g = VirtualGcs(1, params={"BATT_LOW_MAH": 500, "BATT_FS_LOW_ACT": 2})
    g.run(3.0)
    g.set_mode(1, Mode.GUIDED)
    assert g.command(1, ARM, 1) == M.MAV_RESULT_ACCEPTED
    g.swarm.drain_battery(1, 10.0)
    g.run(0.5)
    assert not g.vehicle().armed
    assert "Battery Failsafe - Disarming" in g.statustexts()


@pytest.mark.unit
def test_start_charge_and_fast_drain_for_tests():
    g = VirtualGcs(1, params={"SIM_BATT_START": 30, "SIM_BATT_DRAIN": 60})
    v = g.vehicle()
    g.run(1.0)
    assert v.battery_remaining * 100 == pytest.approx(30, abs=0.5)
    g.takeoff()
    t0 = g.t
    # at 60 times the current an hour's flight takes about a minute: 30 % about 20 s
    assert g.run_until(lambda: v.battery_remaining < 0.01, 60)
    assert 10 < g.t - t0 < 30


# ---------------------------------------------------- GUIDED targets and the fence (AC_Fence)
@pytest.mark.unit
def test_guided_targets_outside_the_fence_are_dropped_silently():
    g = VirtualGcs(1, params={"FENCE_ENABLE": 1, "FENCE_RADIUS": 50, "FENCE_ALT_MAX": 30})
    g.takeoff()
    v = g.vehicle()
    n = len(g.log)
    for north, up in ((80.0, 10.0), (10.0, 40.0)):  # outside the circle; above the ceiling
        g.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, north, 0, -up, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run(5.0)
    assert v.counters["fence_dropped"] == 2
    assert math.hypot(*v.position_enu_m[:2]) < 0.01 and v.position_enu_m[2] == pytest.approx(10.0)
    assert not [m for _, m in g.log[n:] if m.get_type() in ("COMMAND_ACK", "STATUSTEXT")]
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 20, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    assert g.run_until(lambda: v.position_enu_m[1] == pytest.approx(20.0, abs=0.01), 30)
    lat, lon, _ = g.swarm.world.frame.to_global(0.0, 100.0, 0.0)
    assert g.command_int(1, M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, -1, 0, 0,
                         math.nan, wire.deg_e7(float(lat)), wire.deg_e7(float(lon)), 10.0) == M.MAV_RESULT_FAILED


# ------------------------------------------------ the GCS failsafe (GCS_Common.cpp, events.cpp)
@pytest.mark.unit
def test_any_heartbeat_from_the_gcs_sysid_keeps_the_gcs_failsafe_off_and_others_do_not():
    g = VirtualGcs(1, params={"FS_GCS_ENABLE": 1}, heartbeat=True)
    g.takeoff()
    v = g.vehicle()
    g.heartbeat = False
    other = wire.new_codec(255, 190, None)  # MAVProxy, a companion: another program on sysid 255
    stranger = wire.new_codec(254, 190, None)

    def beat(codec, mav_type):
        frame = wire.pack(M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), codec)
        g.send_bytes(frame)

    for _ in range(20):
        beat(other, M.MAV_TYPE_ONBOARD_CONTROLLER)
        g.run(1.0)
    assert not v.gcs_failsafe and v.mode == Mode.GUIDED
    for _ in range(3):
        g.send_bytes(wire.pack(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0), other))
        g.run(2.0)
    assert not v.gcs_failsafe
    for _ in range(8):
        beat(stranger, M.MAV_TYPE_GCS)
        g.run(1.0)
    assert v.gcs_failsafe and v.mode == Mode.RTL


@pytest.mark.unit
def test_on_4_7_mav_gcs_sysid_hi_widens_which_sysids_count_as_our_gcs():
    g = VirtualGcs(1, params={"FS_GCS_ENABLE": 1, "MAV_GCS_SYSID": 250, "MAV_GCS_SYSID_HI": 252})
    v = g.vehicle()
    assert [v.is_our_gcs(s) for s in (249, 250, 251, 252, 253, 255)] == [False, True, True, True, False, False]
    g45 = VirtualGcs(1, firmware="4.5", params={"SYSID_MYGCS": 250})
    assert [g45.vehicle().is_our_gcs(s) for s in (250, 251, 255)] == [True, False, False]


# --------------------------------------------------------------- RTL's cone (mode_rtl.cpp)
@pytest.mark.unit
@pytest.mark.parametrize(("slope", "expected"), [(3.0, 12.0), (0.0, 21.0), (0.4, 21.0), (1.0, 10.0)])
def test_rtl_cone_slope_caps_the_return_altitude_near_home(slope, expected):
    g = VirtualGcs(1, params={"RTL_ALT": 2100, "RTL_CONE_SLOPE": slope})
    g.takeoff(alt=10.0)
    v = g.vehicle()
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 4, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    assert g.run_until(lambda: v.flight.at_target(0), 30)
    assert v.params["RTL_CONE_SLOPE"] == slope
    assert v.rtl_return_alt_m() == pytest.approx(expected, abs=0.01)
    g.set_mode(1, Mode.RTL)
    top = 0.0
    for _ in range(300):
        g.run(0.1)
        top = max(top, v.position_enu_m[2])
        if v._rtl_stage in ("loiter", "land"):
            break
    assert top == pytest.approx(expected, abs=0.05)


@pytest.mark.unit
def test_rtl_cone_default_is_arducopters_3():
    assert VirtualGcs(1).vehicle().params["RTL_CONE_SLOPE"] == 3.0


# -------------------------------------------- firmware generations (GCS_MAVLink/GCS.cpp params)
@pytest.mark.unit
@pytest.mark.parametrize(("firmware", "names", "absent"), [
    ("4.7", ("MAV_SYSID", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI"), ("SYSID_THISMAV", "SYSID_MYGCS")),
    ("4.5", ("SYSID_THISMAV", "SYSID_MYGCS"), ("MAV_SYSID", "MAV_GCS_SYSID", "MAV_GCS_SYSID_HI")),
])
def test_each_firmware_generation_answers_to_its_own_sysid_parameter_names(firmware, names, absent):
    g = VirtualGcs(2, firmware=firmware)
    g.send(M.MAVLink_param_request_list_message(2, 1))
    got = {m.param_id: m.param_value for m in g.received("PARAM_VALUE", 2)}
    assert set(names) <= set(got) and not set(absent) & set(got)
    assert got[names[0]] == 2 and got[names[1]] == 255
    g.log.clear()
    for name in absent:
        g.send(M.MAVLink_param_request_read_message(2, 1, name.encode(), -1))
    assert g.received("PARAM_VALUE") == []  # ArduPilot does not answer for unknown names


@pytest.mark.unit
def test_the_default_generation_is_4_7():
    assert VirtualGcs(1).vehicle().firmware == "4.7"


# --------------------------------------------------------- over a real socket, with pymavlink
@pytest.mark.integration
def test_a_pymavlink_client_sees_the_refusal_the_prearm_bit_and_then_arms(tmp_path):
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        with running_swarm(udp_gcs_port=port, speedup=5.0, ekf_ready_s=12.0) as swarm:
            v = swarm.vehicles[0]
            assert conn.wait_heartbeat(timeout=10) is not None
            conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1)
            deadline = time.monotonic() + 10
            while not v.home_set and time.monotonic() < deadline:
                conn.recv_match(blocking=True, timeout=0.2)
            assert v.home_set and not v.gps_ok
            conn.set_mode("GUIDED")
            conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack, texts = None, []
            deadline = time.monotonic() + 10
            while ack is None and time.monotonic() < deadline:
                m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
                if m is not None and m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif m is not None and m.command == ARM:
                    ack = m
            assert ack is not None and ack.result == M.MAV_RESULT_FAILED
            assert "Arm: Need Position Estimate" in texts
            healthy = None
            deadline = time.monotonic() + 15
            while healthy is None and time.monotonic() < deadline:
                ss = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=0.5)
                if ss is not None and ss.onboard_control_sensors_health & PREARM:
                    healthy = ss
            assert healthy is not None and v.gps_ok
            conn.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", condition=f"COMMAND_ACK.command=={ARM}",
                                  blocking=True, timeout=5)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and v.armed
    finally:
        conn.close()


# ------------------------------------------------------------------ the options that set it
@pytest.mark.unit
def test_locus_sim_options_for_the_boot_and_the_firmware():
    import argparse

    from gcs.cli import sim as sim_cli
    from gcs.cli.common import UsageError

    parser = argparse.ArgumentParser()
    sim_cli.add_parser(parser.add_subparsers())

    def config(*argv):
        return sim_cli.build_config(parser.parse_args(["sim", *argv]))

    c = config()
    assert (c.ekf_ready_s, c.gps_lock_s, c.firmware) == (42.0, 2.0, "4.7")
    c = config("--ekf-ready-s", "0", "--gps-fix-s", "1", "--firmware", "4.5", "--param", "SYSID_MYGCS=250")
    assert (c.ekf_ready_s, c.gps_lock_s, c.firmware, c.params["SYSID_MYGCS"]) == (0.0, 1.0, "4.5", 250.0)
    assert config("--param", "SYSID_MYGCS=250").params["MAV_GCS_SYSID"] == 250.0  # either name
    assert (config().dynamics, config("--dynamics", "arducopter").dynamics) == ("trapezoid", "arducopter")
    for bad in (["--ekf-ready-s", "-1"], ["--ekf-ready-s", "nan"], ["--gps-fix-s", "1e9"],
                ["--firmware", "4.5", "--param", "MAV_GCS_SYSID_HI=3"]):
        with pytest.raises(UsageError):
            config(*bad)


@pytest.mark.unit
def test_locus_fly_sim_passes_its_one_ekf_setting_to_the_emulator():
    from gcs.cli.emulator import FLY_SIM_EKF_READY_S, SimSetup

    cmd = SimSetup(vehicles=2).command(14550, None, 100.0)
    assert cmd[cmd.index("--ekf-ready-s") + 1] == repr(FLY_SIM_EKF_READY_S)
    cmd = SimSetup(vehicles=2, ekf_ready_s=42.0).command(14550, None, 100.0)
    assert cmd[cmd.index("--ekf-ready-s") + 1] == "42.0"


# ------------------------------------------ pace: the jerk-limited model (AC_PosControl)
def _hop(dynamics: str, hop_m: float) -> tuple[float, float, float]:
    g = VirtualGcs(1, dynamics=dynamics)
    g.takeoff()
    v = g.vehicle()
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, hop_m, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    t0, within, over = g.t, None, 0.0
    while not v.flight.at_target(0) and g.t - t0 < 30:
        g.run(g.swarm.dt)
        over = max(over, v.position_enu_m[1] - hop_m)
        if within is None and abs(v.position_enu_m[1] - hop_m) < 0.3:
            within = g.t - t0
    assert v.flight.at_target(0), "never settled on the target"
    return within, g.t - t0, over


@pytest.mark.unit
def test_the_arducopter_dynamics_ease_into_a_hop_slower_than_the_trapezoid_and_settle_on_it():
    w_old, _, over_old = _hop("trapezoid", 1.5)
    w_new, settled, over_new = _hop("arducopter", 1.5)
    # past the target and back, as ArduCopter SITL ran 0.86 m past a 10 m/s hop's end
    # (bench/ardupilot_hops.py); a 1.5 m hop arrives slower and overshoots less
    assert over_old < 0.001 and 0.0 < over_new < 0.4
    assert w_new > w_old * 1.3
    assert settled < 6.0
    v = VirtualGcs(1, dynamics="arducopter").vehicle()
    assert v.params["PSC_JERK_XY"] == 5.0 and v.flight.jerk[0] == 5.0
