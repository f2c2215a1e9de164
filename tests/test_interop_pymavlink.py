"""pymavlink's own ``mavutil`` connection drives the ArduCopter emulator over real UDP.

Stream rates are measured in the vehicle's simulated time, from the timestamps it puts in
the messages (``time_boot_ms``, ``time_usec``), so the 10x clock does not matter.
"""

from __future__ import annotations

import itertools
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from support.loopback import free_udp_port, running_swarm, wait_for

from mavlink_sim.autopilot import DEFAULT_PARAMS
from mavlink_sim.wire import CopterMode

pytestmark = pytest.mark.interop

M = mavutil.mavlink
SPEEDUP = 10.0
GCS_SYSID, GCS_COMPID = 255, M.MAV_COMP_ID_MISSIONPLANNER


def _connect(port: int, target: int = 1) -> mavutil.mavfile:
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID,
                                      source_component=GCS_COMPID, dialect="ardupilotmega")
    hb = conn.wait_heartbeat(timeout=10)
    assert hb is not None, "no HEARTBEAT from the emulator"
    wait_for(lambda: conn.recv_match(type="HEARTBEAT", condition=f"HEARTBEAT.get_srcSystem()=={target}",
                                     blocking=True, timeout=0.5), 10, f"HEARTBEAT from {target}")
    conn.target_system, conn.target_component = target, 1
    return conn


def _command(conn, command: int, *params: float, timeout_s: float = 5.0, also: list | None = None):
    """Send COMMAND_LONG; the ACK's result (and, with ``also``, messages of those types
    that arrived before the ACK, which pymavlink's recv_match would otherwise drop)."""
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, command, 0, *p)
    seen = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=["COMMAND_ACK", *(also or [])], blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != conn.target_system:
            continue
        if m.get_type() != "COMMAND_ACK":
            seen.append(m)
        elif m.command == command:
            assert (m.target_system, m.target_component) == (GCS_SYSID, GCS_COMPID)
            return (m.result, seen) if also else m.result
    raise AssertionError(f"no COMMAND_ACK for command {command}")


def _collect(conn, types: set[str], sim_s: float, sysid: int = 1) -> dict[str, list]:
    """Messages of ``types`` from ``sysid`` for about ``sim_s`` simulated seconds (the wall
    time that is at the swarm's speed-up; rates are then measured in the messages' own time)."""
    out: dict[str, list] = {t: [] for t in types}
    deadline = time.monotonic() + sim_s / SPEEDUP
    while time.monotonic() < deadline:
        m = conn.recv_match(type=list(types), blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == sysid:
            out[m.get_type()].append(m)
    return out


def _rate_hz(stamps_s: list[float]) -> float:
    assert len(stamps_s) >= 5, f"too few messages to measure a rate: {len(stamps_s)}"
    return (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])


def _boot_s(msgs) -> list[float]:
    return [m.time_boot_ms / 1000.0 for m in msgs]


def test_message_interval_and_data_stream_rates_in_simulated_time():
    port = free_udp_port()
    with running_swarm(udp_gcs_port=port, speedup=SPEEDUP):
        conn = _connect(port)
        try:
            # before any request: HEARTBEAT and the CO2 reading only, as SRn_* = 0
            quiet = _collect(conn, {"GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS"}, 5.0)
            assert not any(quiet.values())

            A = M.MAV_RESULT_ACCEPTED
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000) == A
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 500_000) == A
            # a message ArduCopter cannot schedule: FAILED, as GCS_MAVLINK::set_message_interval
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                            M.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET, 100_000) == M.MAV_RESULT_FAILED
            # a whole group, the old way: EXTENDED_STATUS (SYS_STATUS, GPS_RAW_INT, ...) at 4 Hz
            conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1)
            # and EXTRA3 (SYSTEM_TIME, BATTERY_STATUS, ...) at 1 Hz
            conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA3, 1, 1)
            result, seen = _command(conn, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                    also=["MESSAGE_INTERVAL"])
            assert result == A  # ArduPilot sends MESSAGE_INTERVAL, then the ACK
            assert [(mi.message_id, mi.interval_us) for mi in seen] == [(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000)]

            got = _collect(conn, {"GLOBAL_POSITION_INT", "ATTITUDE", "GPS_RAW_INT", "SYS_STATUS",
                                  "SYSTEM_TIME", "BATTERY_STATUS"}, 40.0)
            pos, att = _boot_s(got["GLOBAL_POSITION_INT"]), _boot_s(got["ATTITUDE"])
            gps = [m.time_usec / 1e6 for m in got["GPS_RAW_INT"]]
            systime = _boot_s(got["SYSTEM_TIME"])
            assert _rate_hz(pos) == pytest.approx(5.0, rel=0.1)
            assert _rate_hz(att) == pytest.approx(2.0, rel=0.1)
            assert _rate_hz(gps) == pytest.approx(4.0, rel=0.1)
            assert _rate_hz(systime) == pytest.approx(1.0, rel=0.1)
            # untimed members of the groups, counted over the span the timed ones cover
            span = gps[-1] - gps[0]
            assert (len(got["SYS_STATUS"]) - 1) / span == pytest.approx(4.0, rel=0.1)
            assert (len(got["BATTERY_STATUS"]) - 1) / span == pytest.approx(1.0, rel=0.15)
            # steady: no gap between two reports is far from the interval
            gaps = [b - a for a, b in itertools.pairwise(pos)]
            assert min(gaps) >= 0.2 - 0.021 and max(gaps) <= 0.2 + 0.021
            assert all(b > a for a, b in itertools.pairwise(att))

            # change one rate, stop another (-1), stop a group (start_stop 0)
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1_000_000) == A
            assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == A
            conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 0, 0)
            _collect(conn, {"ATTITUDE", "GPS_RAW_INT"}, 1.0)  # let in-flight frames drain
            after = _collect(conn, {"GLOBAL_POSITION_INT", "ATTITUDE", "GPS_RAW_INT", "SYSTEM_TIME"}, 20.0)
            assert _rate_hz(_boot_s(after["GLOBAL_POSITION_INT"])) == pytest.approx(1.0, rel=0.1)
            assert after["ATTITUDE"] == [] and after["GPS_RAW_INT"] == []
            assert _rate_hz(_boot_s(after["SYSTEM_TIME"])) == pytest.approx(1.0, rel=0.1)
        finally:
            conn.close()


def test_mavutil_modes_arming_takeoff_params_and_mission_download():
    port = free_udp_port()
    with running_swarm(udp_gcs_port=port, speedup=SPEEDUP, vehicles=2) as swarm:
        v = swarm.vehicles[1]
        conn = _connect(port, target=2)
        try:
            hb = conn.recv_match(type="HEARTBEAT", condition="HEARTBEAT.get_srcSystem()==2",
                                 blocking=True, timeout=5)
            assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
            assert hb.get_srcComponent() == 1
            assert mavutil.mode_string_v10(hb) == "STABILIZE"
            assert "GUIDED" in conn.mode_mapping() and "RTL" in conn.mode_mapping()

            # pymavlink's ArduPilot helpers: set_mode (DO_SET_MODE) and arducopter_arm
            wait_for(lambda: v.gps_ok, 10, "GPS lock")
            conn.set_mode("GUIDED")
            wait_for(lambda: v.mode == CopterMode.GUIDED, 5, "GUIDED")
            conn.arducopter_arm()
            wait_for(lambda: conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2) is not None
                     and conn.motors_armed(), 5, "pymavlink to see vehicle 2 armed")
            assert v.armed and not swarm.vehicles[0].armed
            assert _command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0) == M.MAV_RESULT_ACCEPTED
            wait_for(lambda: v.position_enu_m[2] > 7.9, 10, "take-off to 8 m")

            # parameters: the whole list, then a set answered by PARAM_VALUE
            conn.param_fetch_all()
            names = {}
            deadline = time.monotonic() + 10
            while len(names) < len(DEFAULT_PARAMS) and time.monotonic() < deadline:
                pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
                if pv is not None and pv.get_srcSystem() == 2:
                    names[pv.param_id] = pv
            assert set(names) == set(DEFAULT_PARAMS)
            assert {pv.param_count for pv in names.values()} == {len(DEFAULT_PARAMS)}
            assert names["MAV_SYSID"].param_value == 2.0
            conn.param_set_send("WPNAV_SPEED", 800.0, M.MAV_PARAM_TYPE_REAL32)
            pv = conn.recv_match(type="PARAM_VALUE", condition="PARAM_VALUE.param_id=='WPNAV_SPEED'",
                                 blocking=True, timeout=5)
            assert pv is not None and pv.param_value == 800.0 and v.params["WPNAV_SPEED"] == 800.0

            # mission download after an upload: home at seq 0 in MAV_FRAME_GLOBAL, the user's
            # items after it in the altitude frames ArduPilot stores (not the *_INT ones sent)
            lat, lon, _ = swarm.world.frame.to_global(10.0, 10.0, 0.0)
            upload = [(M.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0),
                      (M.MAV_CMD_NAV_WAYPOINT, float(lat), float(lon), 12.0),
                      (M.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0)]
            conn.mav.mission_count_send(2, 1, len(upload), M.MAV_MISSION_TYPE_MISSION)
            for _ in upload:
                req = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST"], blocking=True, timeout=5)
                assert req is not None and req.get_type() == "MISSION_REQUEST_INT"
                cmd, la, lo, alt = upload[req.seq]
                conn.mav.mission_item_int_send(2, 1, req.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                               0, 0, 0, 0, round(la * 1e7), round(lo * 1e7), alt,
                                               M.MAV_MISSION_TYPE_MISSION)
            ack = conn.recv_match(type="MISSION_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
            assert [it.seq for it in v.mission] == [1, 2]
            conn.mav.mission_request_list_send(2, 1, M.MAV_MISSION_TYPE_MISSION)
            count = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=5)
            assert count is not None and count.count == 3
            items = []
            for seq in range(count.count):
                conn.mav.mission_request_int_send(2, 1, seq, M.MAV_MISSION_TYPE_MISSION)
                items.append(conn.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=5))
            conn.mav.mission_ack_send(2, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
            home_lat, home_lon, home_alt = swarm.world.homes_geo[1]
            assert (items[0].frame, items[0].x, items[0].y) == (
                M.MAV_FRAME_GLOBAL, round(home_lat * 1e7), round(home_lon * 1e7))
            assert items[0].z == pytest.approx(home_alt, abs=0.01)
            assert [(i.seq, i.frame, i.command) for i in items[1:]] == [
                (1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT),
                (2, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_LAND)]

            # AUTO from the air flies the two items; MISSION_CURRENT counts without home
            conn.set_mode("AUTO")
            progress = []
            deadline = time.monotonic() + 20
            while not (v.landed and not v.armed) and time.monotonic() < deadline:
                m = conn.recv_match(type=["MISSION_CURRENT", "MISSION_ITEM_REACHED"], blocking=True, timeout=0.2)
                if m is not None and m.get_srcSystem() == 2:
                    progress.append((m.get_type(), m.seq, getattr(m, "total", None)))
            assert v.landed and not v.armed, "the mission did not end in a landing"
            assert ("MISSION_CURRENT", 1, 2) in progress and ("MISSION_ITEM_REACHED", 1, None) in progress
            assert progress.index(("MISSION_CURRENT", 2, 2)) > progress.index(("MISSION_ITEM_REACHED", 1, None))
            x, y, _ = v.position_enu_m
            assert (x, y) == pytest.approx((10.0, 10.0), abs=2.5)  # landed where WPNAV_RADIUS let it
        finally:
            conn.close()


def test_locus_sim_subprocess_serves_a_pymavlink_client_on_a_shared_port(tmp_path):
    """The CLI, as a user runs it: ``locus sim --vehicles 2 --gcs udpout:...``."""
    import json
    import signal
    import subprocess
    import sys
    from pathlib import Path

    locus = Path(sys.executable).with_name("locus")
    if not locus.exists():
        pytest.skip("the locus entry point is not installed (pip install -e .)")
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSID,
                                      source_component=GCS_COMPID, dialect="ardupilotmega")
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [str(locus), "sim", "--vehicles", "2", "--speedup", str(SPEEDUP), "--gcs",
         f"udpout:127.0.0.1:{port}", "--quiet", "--duration", "600", "--stats-json", str(stats)],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        seen = set()

        def both() -> bool:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None:
                seen.add(m.get_srcSystem())
            return seen >= {1, 2}

        wait_for(both, 20, "HEARTBEATs from vehicles 1 and 2")
        conn.target_system, conn.target_component = 2, 1
        assert _command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                        500_000) == M.MAV_RESULT_ACCEPTED
        got = _collect(conn, {"GLOBAL_POSITION_INT"}, 20.0, sysid=2)
        assert _rate_hz(_boot_s(got["GLOBAL_POSITION_INT"])) == pytest.approx(2.0, rel=0.1)
        quiet = _collect(conn, {"GLOBAL_POSITION_INT"}, 5.0, sysid=1)
        assert quiet["GLOBAL_POSITION_INT"] == []  # vehicle 1 was not asked
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
        conn.close()
    assert proc.returncode == 0, out
    counters = json.loads(stats.read_text())["vehicles"]
    assert counters["2"]["received"] > 0 and counters["2"]["errors"] == 0
