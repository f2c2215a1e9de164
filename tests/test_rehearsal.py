"""Issue 15's rehearsal of the real wiring, with no hardware.

A Dragonfly drone's CO2 comes from its companion computer (component 191, ``locus
co2-bridge``) on a TELEM port of the autopilot, which routes it on to the ground station
as ArduPilot does (``libraries/GCS_MAVLink/MAVLink_routing.cpp``). Here:

* the routing table (:class:`mavlink_sim.links.Router`) against ArduPilot's rules, and the
  swarm's routing between a vehicle's GCS link and its companion link, in virtual time;
* the whole wiring over real sockets: ``locus sim --plume none --companion-port-base P``
  (the autopilots send no CO2), one ``locus co2-bridge --sensor virtual`` per vehicle on
  its companion port, and ``locus fly --connect`` on the GCS port, flown to convergence.
"""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import mavutil
from support.loopback import free_udp_port, wait_for
from support.processes import LOCUS, run_locus, stop_process

from locus_mavlink.codec import mavlink as M
from locus_mavlink.codec import new_codec
from locus_mavlink.parser import FrameParser
from mavlink_sim.links import MemoryEndpoint, Router
from mavlink_sim.plume import GaussianPlume
from mavlink_sim.swarm import Swarm, SwarmConfig
from missions.geo import GlobalPoint, LocalFrame

GCS, COMPANION, TELEM = "gcs", "companion", "telem"  # a vehicle's links, as routing-table keys


def heard(msg, sysid: int, compid: int):
    """``msg`` as a link hears it: packed by (sysid, compid), parsed back (with its frame)."""
    frame = msg.pack(new_codec(sysid, compid))
    msgs, _ = FrameParser().feed(frame)
    assert len(msgs) == 1
    return msgs[0]


def co2(sysid: int = 1, compid: int = 191, ppm: float = 500.0):
    return heard(M.MAVLink_named_value_float_message(1000, b"CO2", ppm), sysid, compid)


def heartbeat(sysid: int, compid: int, mav_type: int = M.MAV_TYPE_GCS):
    return heard(M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), sysid, compid)


def command(target_system: int, target_component: int, sysid: int = 255, compid: int = 190):
    return heard(M.MAVLink_command_long_message(target_system, target_component, M.MAV_CMD_REQUEST_MESSAGE,
                                                0, 0, 0, 0, 0, 0, 0, 0), sysid, compid)


def router_with_gcs_and_companion() -> Router:
    r = Router(1)
    r.route(GCS, heartbeat(255, 190), [GCS, COMPANION])
    r.route(COMPANION, heartbeat(1, 191, M.MAV_TYPE_ONBOARD_CONTROLLER), [GCS, COMPANION])
    return r


# --- the routing table, as ArduPilot's ---------------------------------------------------------


@pytest.mark.unit
def test_routes_are_learned_from_every_sender_but_not_from_a_loop_back_or_system_0():
    r = Router(1)
    links = [GCS, COMPANION]
    r.route(GCS, heartbeat(255, 190), links)
    r.route(COMPANION, co2(), links)  # any message teaches the route, not only a heartbeat
    r.route(COMPANION, heard(M.MAVLink_statustext_message(6, b"x"), 0, 0), links)
    r.route(GCS, heard(M.MAVLink_statustext_message(6, b"x"), 1, 1), links)  # our own ids, looped back
    assert r.links_of(255) == {GCS}
    assert r.links_of(1, 191) == {COMPANION}
    assert r.links_of(1, 1) == set() and r.links_of(0) == set()
    full = Router(1, max_routes=2)
    for comp in (10, 11, 12):
        full.route(COMPANION, co2(compid=comp), links)
    assert full.links_of(1) == {COMPANION} and len(full.routes) == 2  # a full table learns no more


@pytest.mark.unit
def test_a_broadcast_is_handled_and_forwarded_to_every_other_link_with_a_route():
    r = router_with_gcs_and_companion()
    r.route(TELEM, heartbeat(254, 190), [GCS, COMPANION, TELEM])
    assert r.route(COMPANION, co2(), [GCS, COMPANION, TELEM]) == (True, [GCS, TELEM])
    text = heard(M.MAVLink_statustext_message(4, b"CO2 sensor: zeroing"), 1, 191)
    assert r.route(COMPANION, text, [GCS, COMPANION, TELEM]) == (True, [GCS, TELEM])
    # as ArduPilot: a broadcast goes only where someone was heard (not to a silent link)
    quiet = Router(1)
    assert quiet.route(COMPANION, co2(), [GCS, COMPANION]) == (True, [])


@pytest.mark.unit
def test_a_heartbeat_goes_to_every_other_link_except_where_its_sender_lives():
    r = Router(1)
    links = [GCS, COMPANION, TELEM]
    # nothing learned yet: a heartbeat still propagates, so routes can be learned
    assert r.route(COMPANION, heartbeat(1, 191, M.MAV_TYPE_ONBOARD_CONTROLLER), links) == (True, [GCS, TELEM])
    r.route(TELEM, co2(), links)  # (1, 191) heard on TELEM too
    assert r.route(COMPANION, heartbeat(1, 191, M.MAV_TYPE_ONBOARD_CONTROLLER), links) == (True, [GCS])


@pytest.mark.unit
def test_a_targeted_message_goes_only_to_the_link_of_its_target():
    r = router_with_gcs_and_companion()
    links = [GCS, COMPANION, TELEM]
    r.route(TELEM, heartbeat(7, 1, M.MAV_TYPE_QUADROTOR), links)  # another vehicle behind TELEM
    assert r.route(GCS, command(1, 1), links) == (True, [])  # for this autopilot: only handled
    assert r.route(GCS, command(1, 191), links) == (False, [COMPANION])  # for the companion
    assert r.route(GCS, command(1, 0), links) == (True, [COMPANION])  # every component of system 1
    assert r.route(GCS, command(7, 1), links) == (False, [TELEM])  # another system: only forwarded
    # the bridge's requests to its autopilot stay on the vehicle
    assert r.route(COMPANION, command(1, 1, sysid=1, compid=191), links) == (True, [])
    # a target never heard: handled here if it is this system's (ArduPilot's rule 1e), else dropped
    assert r.route(GCS, command(1, 42), links) == (True, [])
    assert r.route(GCS, command(9, 1), links) == (False, [])


@pytest.mark.unit
def test_nothing_is_sent_back_on_the_link_it_came_from_and_radio_status_stays():
    r = router_with_gcs_and_companion()
    links = [GCS, COMPANION]
    # its only route is the link it came on: not sent back; this system's, so handled here (1e)
    assert r.route(COMPANION, command(1, 191, sysid=1, compid=191), links) == (True, [])
    assert r.route(GCS, command(255, 190, sysid=1, compid=191), links) == (False, [])  # GCS only on GCS
    radio = heard(M.MAVLink_radio_status_message(200, 190, 90, 10, 5, 0, 0), 51, 68)
    assert r.route(GCS, radio, links) == (True, [])


# --- the swarm routes between a vehicle's GCS link and its companion, virtual time -------------


def _frames(ep: MemoryEndpoint) -> list:
    return ep.messages()


@pytest.mark.unit
def test_the_swarm_routes_a_companion_to_the_gcs_and_keeps_radio_faults_off_its_wire():
    swarm = Swarm(SwarmConfig(vehicles=2, ekf_ready_s=0.0, params={"SIM_CO2_ENABLE": 0}), boot_unix_s=0.0)
    gcs = MemoryEndpoint()
    swarm.endpoints.append(gcs)
    companions = [MemoryEndpoint(), MemoryEndpoint()]
    swarm.add_companions(companions)
    swarm.deliver(None, heartbeat(255, 190), gcs)  # the GCS on the shared port
    swarm.deliver(0, heartbeat(1, 191, M.MAV_TYPE_ONBOARD_CONTROLLER), companions[0])
    swarm.advance(2.0)
    to_gcs = _frames(gcs)
    # vehicle 1's companion's heartbeat reaches the GCS; no CO2 from any autopilot (disabled)
    assert [(m.get_srcSystem(), m.get_srcComponent()) for m in to_gcs if m.get_type() == "HEARTBEAT"
            ].count((1, 191)) == 1
    assert not [m for m in to_gcs if m.get_type() == "NAMED_VALUE_FLOAT"]
    # each companion hears its own autopilot and the GCS's heartbeat, not the other vehicle
    heard_by_1 = Counter((m.get_srcSystem(), m.get_srcComponent(), m.get_type()) for m in _frames(companions[0]))
    assert heard_by_1[(1, 1, "HEARTBEAT")] >= 2 and heard_by_1[(255, 190, "HEARTBEAT")] == 1
    assert not [k for k in heard_by_1 if k[0] == 2]
    reading = co2(ppm=612.5)
    swarm.deliver(0, reading, companions[0])
    sent = [m for m in _frames(gcs) if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.value) for m in sent] == [(1, 191, 612.5)]
    assert sent[0].get_msgbuf() == reading.get_msgbuf()  # resent as it came
    assert swarm.vehicles[0].counters["forwarded"] >= 2
    # a radio cut: the companion's reading does not reach the GCS, the wire still works
    swarm.cut(1, 10.0)
    swarm.advance(1.0)
    _frames(gcs), _frames(companions[0])
    swarm.deliver(0, co2(ppm=700.0), companions[0])
    swarm.advance(2.0)
    assert not [m for m in _frames(gcs) if m.get_srcSystem() == 1]
    assert [m for m in _frames(companions[0]) if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]


@pytest.mark.integration
@pytest.mark.parametrize("args, message", [
    (["--companion-port-base", "0"], "--companion-port-base 0: ports out of range"),
    (["--vehicles", "3", "--companion-port-base", "65534"], "ports out of range"),
    (["--plume", "none", "--co2-sensor", "sba5"], "the autopilot has no CO2 sensor"),
])
def test_sim_refuses_bad_companion_options_in_one_line(args, message):
    res = run_locus("sim", *args, "--duration", "1")
    assert res.returncode == 2 and message in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


# --- the full rehearsal over real sockets ------------------------------------------------------

SPEEDUP = 20
VEHICLES = 3
HOME = GlobalPoint(35.195006, -106.596133, 1528.0)  # locus sim's default --home
SOURCE_EN_M = (-30.0, 0.0)  # upwind of the launch grid (wind from the west): contact at once


def _consecutive_tcp_ports(n: int, attempts: int = 50) -> int:
    for _ in range(attempts):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n - 1 > 65535:
            continue
        try:
            for k in range(1, n):
                with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                    s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
    raise RuntimeError("no free run of TCP ports")


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def _tlog_sources(path: Path) -> tuple[Counter, set]:
    """(message type, sysid, compid) of every CO2 reading, CO2 state and heartbeat logged,
    and the (sysid, time_boot_ms) of every reading from a component 191."""
    log = mavutil.mavlink_connection(str(path))
    out: Counter = Counter()
    from_bridge: set = set()
    while (m := log.recv_match(type=["NAMED_VALUE_FLOAT", "NAMED_VALUE_INT", "HEARTBEAT"])) is not None:
        out[(m.get_type(), m.get_srcSystem(), m.get_srcComponent())] += 1
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent() == 191:
            from_bridge.add((m.get_srcSystem(), m.time_boot_ms))
    log.close()
    return out, from_bridge


@pytest.mark.integration
def test_rehearsal_sim_with_a_co2_bridge_per_vehicle_flies_to_the_source_on_the_bridges_readings(tmp_path):
    frame = LocalFrame(HOME)
    source = frame.point(*SOURCE_EN_M)
    gcs_port = free_udp_port()
    companion_base = _consecutive_tcp_ports(VEHICLES)
    clock = tmp_path / "sim.clock"
    sim_log = tmp_path / "sim.log"
    procs: list[subprocess.Popen] = []
    out = tmp_path / "run"
    try:
        # the autopilots: no CO2 of their own (--plume none), a companion port each
        sim = subprocess.Popen([LOCUS, "sim", "--vehicles", str(VEHICLES), "--speedup", str(SPEEDUP),
                                "--plume", "none", "--quiet", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                                "--companion-port-base", str(companion_base), "--clock-file", str(clock),
                                "--duration", "4000"],
                               stdin=subprocess.DEVNULL, stderr=sim_log.open("w"))
        procs.append(sim)
        wait_for(lambda: clock.exists() and all(_listening(companion_base + k) for k in range(VEHICLES))
                 or sim.poll() is not None, 60, "locus sim's clock file and companion ports")
        assert sim.poll() is None, sim_log.read_text()[-2000:]
        # one bridge per vehicle, all on one plume: locus sim --plume dragonfly's (q 5000, k 2,
        # u 1 m/s, 2 m, wind from 270, background 420: the bridge's defaults) at one source;
        # its readings a second of wall time: 2 per simulated second, as the emulator's SIM_CO2_HZ
        for k in range(VEHICLES):
            procs.append(subprocess.Popen(
                [LOCUS, "co2-bridge", "--sensor", "virtual", "--connect", f"tcp:127.0.0.1:{companion_base + k}",
                 "--plume-source", f"{source.lat_deg!r},{source.lon_deg!r}", "--wind-from", "270",
                 "--rate", str(2 * SPEEDUP)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        fly = subprocess.run([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{gcs_port}", "--yes",
                              "--speedup", str(SPEEDUP), "--sim-clock", str(clock), "--out", str(out),
                              "--log-style", "json", "--set", "mission.max_duration_s=600",
                              "--set", "survey.stall_waypoints=30"],
                             capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
        alive = [p.poll() is None for p in procs]
    finally:
        for p in reversed(procs):
            stop_process(p)
    assert fly.returncode == 0, fly.stderr[-2000:]
    assert all(alive), alive  # the emulator and every bridge ran through the flight
    summary = json.loads((out / "summary.json").read_text())
    assert summary["losses"] == [], summary["losses"]
    assert summary["end_reason"] == "converged" and summary["found"] is True, summary["outcome_reason"]
    assert sorted(summary["vehicles"]) == [1, 2, 3]
    # near the plume's maximum (0.5 m downwind of the source) and far above the background
    est = summary["estimate"]
    peak_x = SOURCE_EN_M[0] + 0.5
    assert abs(est["x_m"] - peak_x) < 5.0 and abs(est["y_m"] - SOURCE_EN_M[1]) < 5.0, est
    plume = GaussianPlume(source_xy_m=SOURCE_EN_M)
    assert est["co2_ppm"] > 420.0 + 0.5 * float(plume.value(peak_x, 0.0)), est
    # every reading came through the bridges: component 191 of each vehicle, none from an autopilot
    sources, from_bridge = _tlog_sources(out / "flight.tlog")
    readings = {(s, c): n for (t, s, c), n in sources.items() if t == "NAMED_VALUE_FLOAT"}
    assert set(readings) == {(s, 191) for s in (1, 2, 3)}, readings
    assert {(s, c) for (t, s, c) in sources if t == "NAMED_VALUE_INT"} == {(s, 191) for s in (1, 2, 3)}
    assert all(sources[("HEARTBEAT", s, 191)] > 0 for s in (1, 2, 3))  # routed as ArduPilot routes them
    with (out / "samples.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= summary["samples_count"] > 30
    # ... and every sample the ground station kept is one of those bridge readings
    assert {(int(r["sysid"]), int(r["time_boot_ms"])) for r in rows} <= from_bridge


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
