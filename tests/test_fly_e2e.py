"""End-to-end emulated flights: the ground station flies and heals a survey over real sockets.

The emulator runs as its own process (``locus sim``), the ground station in this one; faults
are injected into the emulator at chosen moments of the mission through its fault channel.
"""

from __future__ import annotations

import asyncio
import io
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.cli.emulator import SimSetup
from gcs.config import load_config
from gcs.display import Display
from gcs.session import run_flight
from mavlink_sim import wire
from missions.locus.survey import Phase

pytestmark = pytest.mark.integration

M = wire.mavlink
SPEEDUP = 10.0


def fly(tmp_path: Path, scenario=None, *, vehicles: int = 10, overrides=None, **sim_kw):
    """Fly one emulated survey; ``scenario(runner, control)`` runs beside the mission."""
    cfg = load_config(None, {"mission.max_duration_s": 1500.0, **(overrides or {})})
    sim = SimSetup(vehicles=vehicles, speedup=SPEEDUP, **sim_kw)
    out = tmp_path / "run"
    out.mkdir()
    tasks = []

    def on_runner(runner, control):
        if scenario is not None:
            tasks.append(asyncio.ensure_future(scenario(runner, control)))

    log = io.StringIO()
    record = asyncio.run(run_flight(cfg, out_dir=out, sim=sim, on_runner=on_runner,
                                    display=Display("plain", stream=log)))
    record.extra["events"] = log.getvalue()  # shown by failing assertions
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            raise t.exception()
    return record, out


async def until(runner, predicate, timeout_s: float = 600.0) -> None:
    end = runner.t() + timeout_s
    while not predicate():
        if runner.t() > end:
            raise AssertionError("scenario condition never came")
        await runner.clock.sleep(0.1)


def vehicle_of(strategy, i: int) -> int:
    return int(strategy._vehicle[i])


def index_of(strategy, sysid: int) -> int:
    return int(np.flatnonzero(strategy._vehicle == sysid)[0])


def guided_targets(tlog: Path) -> list[tuple[float, int, float, float, float]]:
    """(t, target sysid, lat, lon, alt) of every guided target the ground station sent."""
    log = mavutil.mavlink_connection(str(tlog))
    out = []
    while True:
        m = log.recv_match(type="SET_POSITION_TARGET_GLOBAL_INT")
        if m is None:
            return out
        if m.get_srcSystem() == wire.GCS_SYSID:
            out.append((m._timestamp, m.target_system, m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt))


def metres(a: tuple[float, float], b: tuple[float, float]) -> float:
    dlat = (a[0] - b[0]) * 111_132.0
    dlon = (a[1] - b[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dlat, dlon)


def route_to(targets, victim: int, t_kill: float, altitude: float, low: float) -> int | None:
    """The vehicle that flew descend -> transit -> climb into ``victim``'s last slot."""
    before = [t for t in targets if t[1] == victim and t[0] <= t_kill]
    assert before, f"no target was ever sent to vehicle {victim}"
    slot = (before[-1][2], before[-1][3])
    after = [t for t in targets if t[0] > t_kill and t[1] != victim]
    for sysid in sorted({t[1] for t in after}):
        seq = [t for t in after if t[1] == sysid]
        stage = 0
        for _, _, lat, lon, alt in seq:
            at_slot = metres((lat, lon), slot) < 0.05
            if stage == 0 and abs(alt - low) < 1e-3 and not at_slot:
                stage = 1  # descended where it was
            elif stage == 1 and abs(alt - low) < 1e-3 and at_slot:
                stage = 2  # transited under the swarm
            elif stage == 2 and abs(alt - altitude) < 1e-3 and at_slot:
                return sysid  # climbed into the slot
    return None


AT_REST = {"survey.settle_speed_m_s": 0.01, "survey.settle_s": 0.2}
"""Readings taken with the vehicle at rest on its slot. With the default (the first reading
once within acceptance_m, still braking) a reading lands 0-18 cm short of its slot, wherever
this machine's load put the ground station's step; from the first gradient step on, those
centimetres turn the plane fit and the swarm's path diverges (0.3 m within 4 waypoints,
metres later), so the best reading's distance to the maximum varied run to run (0.06-0.40 m
in four runs beside two CPU hogs, once 1.19 m). At rest, every reading is at its slot to the
guided target's 1e-7 deg rounding; with the strategy taking a waypoint's readings in Sample
order however they were split (test_locus_survey), the survey's path is a function of the
seed and of the waypoints at which the kills land, not of the machine."""


def test_survey_heals_an_inner_loss_and_a_vehicle_with_its_heir_and_still_finds_the_maximum(tmp_path):
    events = {}

    async def scenario(runner, control):
        s = runner.strategy
        f = s.formation
        await until(runner, lambda: s.waypoints >= 3 and s.phase is Phase.MOVING
                    and runner.record.first_contact_s is None)
        inner = [i for i in f.drones if f.level_of(i) == 1]
        victim = vehicle_of(s, inner[0])
        events["search"] = (time.time(), victim, runner.core.waypoint)  # wall clock, as the tlog stamps
        control.send(f"kill {victim}")
        await until(runner, lambda: runner.record.first_contact_s is not None and s.phase is Phase.MOVING
                    and len(runner.record.heals) >= 1 and runner.record.heals[0].end_s is not None)
        contact_wp = s.waypoints
        await until(runner, lambda: s.waypoints >= contact_wp + 2 and s.phase is Phase.MOVING)
        pairs = [(i, f.heir(i)) for i in f.drones if f.level_of(i) == 1 and f.heir(i) is not None
                 and f.heir(i) != i]
        i, h = pairs[0]
        v, hv = vehicle_of(s, i), vehicle_of(s, h)
        events["gradient"] = (time.time(), v, hv, runner.core.waypoint)  # wall clock, as the tlog stamps
        control.send(f"kill {v},{hv}")

    # at rest the survey flies the same 473 waypoints every time, ~1600 s on the clock
    record, out = fly(tmp_path, scenario, overrides={**AT_REST, "mission.max_duration_s": 2400.0})
    assert record.end_reason == "converged", record.extra["events"]
    t1, victim, wp1 = events["search"]
    t2, v, hv, wp2 = events["gradient"]
    # each kill landed on the leg it was sent on: the victims took no reading at the next
    # waypoint (a kill that came later would change the path; say so rather than a distance)
    for sid, wp in ((victim, wp1), (v, wp2), (hv, wp2)):
        last = max(s.waypoint for s in record.samples if s.sysid == sid)
        assert last <= wp, f"vehicle {sid} killed after its reading at waypoint {last} (sent at {wp})"
    assert "sampling on the move" not in record.extra["events"]
    est = record.estimate
    dist = math.hypot(est["x_m"] - record.true_max_xy_m[0], est["y_m"] - record.true_max_xy_m[1])
    assert dist < 1.0, f"estimate {dist:.2f} m from the maximum"
    lost = [s for _, s in record.losses]
    assert sorted(lost) == sorted([victim, v, hv])
    assert len([h for h in record.heals if h.end_s is not None]) >= 2
    # the tlog shows the heirs' safe routes into the failed slots
    targets = guided_targets(out / "flight.tlog")
    cfg = load_config(None)
    altitude, low = cfg.survey.altitude_m, cfg.survey.altitude_m - cfg.survey.r_min_m
    assert route_to(targets, victim, t1, altitude, low) is not None
    assert route_to(targets, v, t2, altitude, low) is not None
    # nobody alive left out of the tree
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["found"] is True
    assert summary["distance_to_true_max_m"] < 1.0
    assert set(summary["extra"]["tree_at_end"]) == set(record.sysids) - {victim, v, hv}


def test_a_cut_link_is_lost_replaced_and_rejoins_when_it_returns(tmp_path):
    seen = {}

    async def scenario(runner, control):
        s = runner.strategy
        f = s.formation
        await until(runner, lambda: s.waypoints >= 2 and s.phase is Phase.MOVING)
        inner = [i for i in f.drones if f.level_of(i) == 1]
        seen["victim"] = victim = vehicle_of(s, inner[0])
        control.send(f"cut {victim} 12")
        await until(runner, lambda: any(sid == victim for _, sid in runner.record.returns))
        await until(runner, lambda: s.phase is Phase.MOVING and index_of(s, victim) in f, 120)
        seen["tree"] = sorted(int(x) for x in s.tree_drones)
        runner.abort("test done")

    record, out = fly(tmp_path, scenario, vehicles=6)
    victim = seen["victim"]
    assert [sid for _, sid in record.losses] == [victim]
    assert [sid for _, sid in record.returns] == [victim]
    assert seen["tree"] == sorted(record.sysids)
    assert record.heals and record.heals[0].end_s is not None


def test_ten_percent_packet_loss_gives_no_false_loss_and_the_survey_completes(tmp_path):
    # A lossy radio wants a longer FS_GCS_TIMEOUT: with 5 s, four lost GCS heartbeats in a
    # row (10^-4 each time) start an RTL; the runner then takes the vehicle out (tested below).
    record, out = fly(tmp_path, vehicles=5, loss_pct=10.0,
                      overrides={"survey.stall_waypoints": 20, "preflight.fs_gcs_timeout_s": 10.0})
    assert record.losses == [], record.extra["events"]
    assert record.end_reason == "converged"
    links = record.extra["links"]
    assert sum(v["frames_in"] for v in links.values()) > 1000


def test_unsigned_frames_are_rejected_and_a_forged_heartbeat_cannot_keep_a_lost_vehicle(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    seen = {}

    async def scenario(runner, control):
        s = runner.strategy
        await until(runner, lambda: s.phase is Phase.MOVING)
        victim = runner.sysids[-1]
        port = runner.fleet.links[0].number
        forged = wire.new_codec(victim, 1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        control.send(f"kill {victim}")
        t0 = runner.t()
        try:
            while runner.fleet.vehicles[victim].link_state.value != "LOST" and runner.t() - t0 < 30:
                hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, M.MAV_STATE_ACTIVE, 3)
                sock.sendto(wire.pack(hb, forged), ("127.0.0.1", port))
                await runner.clock.sleep(0.2)
        finally:
            sock.close()
        seen["lost_after_s"] = runner.t() - t0
        seen["rejected"] = runner.fleet.links[0].stats.rejected_unsigned
        runner.abort("test done")

    cfg_over = {"links.signing_key_file": str(key_file)}
    record, out = fly(tmp_path, scenario, vehicles=4, overrides=cfg_over)
    assert seen["lost_after_s"] < 7.0  # LOST after 5 s despite the forged heartbeats
    assert seen["rejected"] >= 10
    assert record.sysids[-1] in [s for _, s in record.losses]


def test_killed_ground_station_the_vehicles_failsafe_brings_them_home_and_the_tlog_replays(tmp_path):
    from support.loopback import free_udp_port

    gcs_port, watch_port = free_udp_port(), free_udp_port()
    watch = mavutil.mavlink_connection(f"udpin:127.0.0.1:{watch_port}", source_system=250)
    locus = [sys.executable, "-m", "gcs.cli"]
    # --ekf-ready-s 0: vehicles armable at the GPS fix (ArduCopter's 42 s wait needs the
    # ground station's pre-arm retries; gcs.cli.emulator.FLY_SIM_EKF_READY_S)
    sim = subprocess.Popen(locus + ["sim", "--vehicles", "3", "--speedup", str(SPEEDUP), "--quiet",
                                    "--ekf-ready-s", "0",
                                    "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                                    "--gcs", f"udpout:127.0.0.1:{watch_port}", "--duration", "2000"])
    out = tmp_path / "run"
    fly_proc = subprocess.Popen(locus + ["fly", "--connect", f"udpin:127.0.0.1:{gcs_port}", "--yes",
                                         "--speedup", str(SPEEDUP), "--out", str(out), "--quiet"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        state: dict[int, tuple[int, bool, int]] = {}
        end = time.monotonic() + 60
        while time.monotonic() < end:
            m = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcComponent() == 1:
                state[m.get_srcSystem()] = (m.custom_mode, bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
                                            m.system_status)
            if len(state) == 3 and all(mode == wire.CopterMode.GUIDED and armed for mode, armed, _ in state.values()):
                break
        else:
            raise AssertionError(f"the swarm never flew: {state}")
        time.sleep(1.0)  # a little flight
        os.kill(fly_proc.pid, signal.SIGKILL)
        fly_proc.wait(timeout=10)
        modes: dict[int, set[int]] = {s: set() for s in state}
        disarmed: set[int] = set()
        end = time.monotonic() + 60
        while time.monotonic() < end and len(disarmed) < 3:
            m = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is None or m.get_srcComponent() != 1:
                continue
            modes[m.get_srcSystem()].add(m.custom_mode)
            if not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                disarmed.add(m.get_srcSystem())
        assert all(wire.CopterMode.RTL in ms for ms in modes.values()), modes
        assert disarmed == set(state)
    finally:
        for p in (fly_proc, sim):
            if p.poll() is None:
                p.kill()
        sim.wait(timeout=10)
        watch.close()
    log = mavutil.mavlink_connection(str(out / "flight.tlog"))
    count, last, types = 0, 0.0, set()
    while True:
        m = log.recv_match()
        if m is None:
            break
        count += 1
        last = m._timestamp
        types.add(m.get_type())
    assert count > 100
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "COMMAND_LONG"} <= types
    assert last > 0


def _drain_the_second_vehicle_mid_survey(seen: dict):
    """A scenario: once the survey moves, the emulator drains the second vehicle's battery to
    5 %; it waits for that vehicle's loss and five more seconds of survey, notes the victim
    and the formation tree in ``seen``, and ends the flight."""

    async def scenario(runner, control):
        s = runner.strategy
        await until(runner, lambda: s.waypoints >= 2 and s.phase is Phase.MOVING)
        victim = runner.sysids[1]
        seen["victim"] = victim
        control.send(f"drain {victim} 5")
        await until(runner, lambda: victim in [sid for _, sid in runner.record.losses], 60)
        t0 = runner.t()
        await until(runner, lambda: s.waypoints >= 2 and s.phase is Phase.MOVING and runner.t() > t0 + 5)
        seen["tree"] = sorted(int(x) for x in s.tree_drones)
        runner.abort("test done")

    return scenario


def test_a_vehicle_whose_battery_will_not_bring_it_home_is_sent_home_and_healed_around(tmp_path):
    """The emulator's battery drops to 5 % mid-survey: the ground station's battery watch
    sends the vehicle home (RTL) before the autopilot's own failsafe, names its charge and
    the charge needed, and the swarm heals around it."""
    seen = {}
    record, out = fly(tmp_path, _drain_the_second_vehicle_mid_survey(seen), vehicles=5)
    victim = seen["victim"]
    assert [sid for _, sid in record.losses] == [victim]
    assert victim not in seen["tree"] and len(seen["tree"]) == 4
    events = record.extra["events"]
    assert f"vehicle {victim}: battery 5 % will not bring it home (needs " in events
    assert f"vehicle {victim} switched to RTL on its own" not in events


def test_a_vehicle_that_leaves_guided_on_its_own_is_taken_out_and_the_survey_goes_on(tmp_path):
    seen = {}
    # its battery drops below the low threshold: its own failsafe starts an RTL (set below:
    # ArduCopter's defaults take no action on a low battery)
    # the ground station's battery watch off: the vehicle's own failsafe is what is tested
    record, out = fly(tmp_path, _drain_the_second_vehicle_mid_survey(seen), vehicles=5,
                      params=["BATT_LOW_MAH=500", "BATT_FS_LOW_ACT=2"],
                      overrides={"battery.enabled": False})
    victim = seen["victim"]
    assert [sid for _, sid in record.losses] == [victim]
    assert victim not in seen["tree"] and len(seen["tree"]) == 4
    assert f"vehicle {victim} switched to RTL on its own: out of the survey" in record.extra["events"]
