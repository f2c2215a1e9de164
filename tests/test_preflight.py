"""Pre-flight: readiness from the autopilot's own pre-arm state, the operator's go, arming
retried while the autopilot refuses, the battery failsafe and GCS system id read, and a
flight that never takes off ending non-zero with the reason per vehicle.

Unit tests run in virtual time over the fake fleet (tests/support/vtime.py); the
integration tests talk to a small scripted ArduCopter over a real UDP socket (pymavlink),
which reports not-ready ("PreArm: Need Position Estimate", arm refused with FAILED and an
"Arm: ..." text) and then ready, as ArduCopter does while its EKF converges.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest
from support.loopback import free_udp_port
from support.processes import LOCUS, ROOT
from support.vtime import FakeFleet, run_virtual

from gcs.config import load_config
from gcs.dashboard.live import LiveSource
from gcs.display import Display
from gcs.fleet import PREARM_CHECK_BIT, CommandResult, Fleet, LinkMonitor, VehicleState
from gcs.readiness import (
    BASIS_AUTOPILOT,
    BASIS_FALLBACK,
    BASIS_NO_CHECKS,
    PreflightGate,
    assess,
    ekf_reason,
)
from gcs.runner import battery_failsafe, gcs_sysid_check, read_param
from locus_mavlink.ardupilot import param_spellings
from mavlink_sim import wire

M = wire.mavlink
EKF_OK = 0x33F  # attitude, velocities, relative and absolute positions, predicted ones


# ---------------------------------------------------------------- helpers
def _vehicle(sysid: int = 1) -> VehicleState:
    v = VehicleState(sysid, None, None, LinkMonitor(0.0))
    v.lat_deg, v.lon_deg, v.gps_fix, v.satellites = 37.75, 14.99, M.GPS_FIX_TYPE_3D_FIX, 12
    v.home, v.battery_pct = (37.75, 14.99, 2900.0), 95.0
    return v


class _StubLink:
    """What Fleet.on_message reads of a link (no socket)."""

    url = "memory"

    def __init__(self):
        self.peers = {1: ("127.0.0.1", 1)}
        self.codec = SimpleNamespace(srcSystem=255)

    def send(self, *_a, **_k):
        pass


def _frames(*msgs, sysid: int = 1):
    """Real MAVLink 2 frames from ``sysid``'s autopilot, parsed back (with their header)."""
    codec, parser = wire.new_codec(sysid, 1), wire.new_codec(0, 0)
    out = []
    for m in msgs:
        out += [x for x in parser.parse_buffer(wire.pack(m, codec)) or [] if x.get_type() != "BAD_DATA"]
    return out


def _sys_status(healthy: bool, present: bool = True, enabled: bool = True):
    bit = PREARM_CHECK_BIT
    return M.MAVLink_sys_status_message(bit if present else 0, bit if enabled else 0,
                                        bit if healthy else 0, 0, 12600, 0, 90, 0, 0, 0, 0, 0, 0)


def _text(text: str, severity: int = M.MAV_SEVERITY_CRITICAL):
    return M.MAVLink_statustext_message(severity, text.encode())


class PreflightFleet(FakeFleet):
    """The fake fleet with parameters to read (an unknown name is never answered, as
    ArduPilot does) and ArduCopter's pre-arm state on every vehicle."""

    def __init__(self, n: int = 2, **kw):
        super().__init__(n, **kw)
        self.known = {s: {"BATT_FS_LOW_ACT": 0, "BATT_FS_CRT_ACT": 0, "BATT_LOW_VOLT": 10.5, "BATT_LOW_MAH": 0,
                          "BATT_CRT_VOLT": 0, "BATT_CRT_MAH": 0, "SYSID_MYGCS": 255}
                      for s in self.vehicles}
        self.complaints: dict[int, str] = {}
        for v in self.vehicles.values():
            v.prearm_reported = v.prearm_enabled = v.prearm_healthy = True
            v.ekf_flags = EKF_OK

    async def get_param(self, sysid, name, *, timeout_s: float = 1.0, retries: int = 3):
        self.sent.append((self.clock.now(), sysid, f"read {name}", None))
        if name in self.known[sysid]:
            await asyncio.sleep(self.ack_s)
            return float(self.known[sysid][name])
        await asyncio.sleep(timeout_s * (retries + 1))
        return None

    def not_ready(self, sysid: int, text: str = "PreArm: Need Position Estimate") -> None:
        v = self.vehicles[sysid]
        v.prearm_healthy = False
        v.ekf_flags = 0x0A7  # no absolute position, constant position mode
        self.complaints[sysid] = text

    def start(self) -> None:
        super().start()
        self._texts = asyncio.ensure_future(self._repeat())

    def stop(self) -> None:
        super().stop()
        self._texts.cancel()

    async def _repeat(self) -> None:
        """ArduCopter repeats a failing pre-arm check every 30 s while disarmed."""
        while True:
            for sid, text in self.complaints.items():
                v = self.vehicles[sid]
                if not v.prearm_healthy:
                    v.autopilot_says[text] = self.clock.now()
            await asyncio.sleep(30.0)


def _cfg(**over):
    return load_config(None, {"mission.discover_timeout_s": 5, **over})


async def _until_go(fleet, cfg, *, go: str, expect: int, gate=None, allow_fewer=False, events=None,
                    scenario=None):
    from gcs.session import _until_go as until_go

    gate = gate or PreflightGate(expect or None)
    log = events if events is not None else []
    fleet.start()
    side = asyncio.ensure_future(scenario(gate)) if scenario is not None else None
    try:
        return await until_go(cfg, fleet, fleet.clock, Display("quiet"), lambda text, **_: log.append(text),
                              gate, expect, "test", go=go, allow_fewer=allow_fewer)
    finally:
        fleet.stop()
        if side is not None:
            side.cancel()


# ---------------------------------------------------------------- readiness (pure)
@pytest.mark.unit
def test_readiness_follows_the_prearm_bit_and_shows_the_autopilot_s_reason():
    v = _vehicle()
    v.prearm_reported = v.prearm_enabled = True
    v.prearm_healthy = False
    v.ekf_flags = 0x0A7
    v.autopilot_says["PreArm: Need Position Estimate"] = 10.0
    r = assess(v, 1, 12.0, 60.0)
    assert not r.ready and r.basis == BASIS_AUTOPILOT
    assert r.checks["prearm"] == "PreArm: Need Position Estimate"
    assert r.checks["ekf"] == "EKF: no absolute horizontal position; constant position mode (flags 0x00a7)"
    assert r.checks["gps"] == r.checks["home"] == r.checks["battery"] == "ok"
    assert r.autopilot_says == ("PreArm: Need Position Estimate",)
    # the text is repeated every 30 s while it lasts: one older than 35 s is no longer current
    r = assess(v, 1, 50.0, 60.0)
    assert r.autopilot_says == () and r.checks["prearm"].startswith("the autopilot's pre-arm checks fail")
    v.prearm_healthy, v.ekf_flags = True, EKF_OK
    assert assess(v, 1, 50.0, 60.0).ready


@pytest.mark.unit
def test_readiness_reasons_name_the_numbers():
    v = _vehicle()
    v.gps_fix, v.satellites, v.battery_pct = 1, 4, 41.0
    r = assess(v, 1, 0.0, 60.0)
    assert r.checks["gps"] == "no GPS fix (fix 1, 4 satellites)"
    assert r.checks["battery"] == "battery 41 % < 60 %"
    assert r.basis == BASIS_FALLBACK and "prearm" not in r.checks
    assert assess(None, 7, 0.0, 60.0).checks == {"link": "not heard"}
    assert ekf_reason(0x400).startswith("EKF not initialised")
    assert ekf_reason(EKF_OK) == "ok"


@pytest.mark.unit
def test_a_warming_or_zeroing_co2_sensor_holds_the_vehicle_not_ready():
    from locus_mavlink.co2 import SensorState
    v = _vehicle()
    assert "co2_sensor" not in assess(v, 1, 0.0, 60.0).checks  # no state ever heard: an ideal sensor
    v.co2_sensor, v.co2_sensor_s = SensorState.WARMING, 10.0
    r = assess(v, 1, 11.0, 60.0)
    assert not r.ready and r.checks["co2_sensor"] == "CO2 sensor warming up"
    v.co2_sensor = SensorState.ZEROING
    assert "zeroing" in assess(v, 1, 11.0, 60.0).checks["co2_sensor"]
    v.co2_sensor = SensorState.READY
    assert assess(v, 1, 11.0, 60.0).ready
    # the reader itself gone quiet is a reason too
    assert "not heard" in assess(v, 1, 60.0, 60.0).checks["co2_sensor"]


@pytest.mark.unit
def test_an_autopilot_without_prearm_state_falls_back_to_gps_home_battery_and_says_so():
    v = _vehicle()
    r = assess(v, 1, 0.0, 60.0)
    assert r.ready and r.basis == BASIS_FALLBACK
    v.prearm_reported = True  # present but not enabled: ARMING_CHECK = 0
    r = assess(v, 1, 0.0, 60.0)
    assert r.ready and r.basis == BASIS_NO_CHECKS and "prearm" not in r.checks


@pytest.mark.unit
def test_fleet_reads_the_prearm_bit_ekf_flags_and_prearm_texts_off_the_wire():
    fleet = Fleet(SimpleNamespace(now=lambda: 5.0), passive=True)
    link = _StubLink()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                     M.MAV_STATE_STANDBY, 3)
    ekf = M.MAVLink_ekf_status_report_message(0x0A7, 0, 0, 0, 0, 0)
    for m in _frames(hb, _sys_status(False), ekf, _text("PreArm: Need Position Estimate"),
                     _text("EKF3 IMU0 is using GPS", M.MAV_SEVERITY_INFO)):
        fleet.on_message(link, m)
    v = fleet.vehicles[1]
    assert v.prearm_reported and v.prearm_enabled and not v.prearm_healthy
    assert v.ekf_flags == 0x0A7
    assert v.autopilot_says == {"PreArm: Need Position Estimate": 5.0}
    for m in _frames(_sys_status(True)):
        fleet.on_message(link, m)
    assert v.prearm_healthy and v.autopilot_says == {}  # what it complained of is over


# ---------------------------------------------------------------- the gate and the dashboard
def _ready_rows(n_ready: int, n: int):
    rows = []
    for s in range(1, n + 1):
        v = _vehicle(s)
        if s > n_ready:
            v.gps_fix = 1
        rows.append(assess(v, s, 0.0, 60.0))
    return rows


@pytest.mark.unit
def test_go_with_fewer_than_expected_needs_its_own_confirmation():
    early = PreflightGate(3)  # discovery: no parameter is set yet, so no go
    early.update(_ready_rows(3, 3), 1.0)
    with pytest.raises(ValueError, match="still waiting for the vehicles"):
        early.go()
    gate = PreflightGate(3, phase="pre-flight")
    gate.update(_ready_rows(2, 3), 4.0)
    assert gate.phase == "awaiting go" and gate.fewer_than_expected
    with pytest.raises(ValueError, match=r"^only 2 of 3 vehicles are ready: confirm taking off with fewer$"):
        gate.go()
    result = gate.go(fewer=True)
    assert result == {"text": "go: taking off with vehicles 1, 2", "vehicles": {"1": "go", "2": "go"}}
    assert gate.go_sysids == [1, 2] and gate.go_fewer
    with pytest.raises(ValueError, match="already given"):
        gate.go()


@pytest.mark.unit
def test_the_dashboard_shows_the_preflight_and_its_go_needs_the_confirmation():
    live = LiveSource()
    assert "go" in live.actions
    snap = live.snapshot()
    assert snap["headline"]["phase"] == "waiting for vehicles" and snap["preflight"]["vehicles"] == []
    gate = PreflightGate(2, phase="pre-flight")
    live.preflight = gate
    gate.update(_ready_rows(1, 2), 3.0)
    snap = live.snapshot()
    assert snap["headline"]["phase"] == "awaiting go"
    pf = snap["preflight"]
    assert pf["expected"] == 2 and pf["awaiting_go"] and pf["fewer_than_expected"] and pf["failure"] is None
    row = pf["vehicles"][1]
    assert row["sysid"] == 2 and row["ready"] is False and row["checks"]["gps"].startswith("no GPS fix (fix 1")
    assert isinstance(row["waiting_s"], float) and row["autopilot_says"] == []

    async def act():
        with pytest.raises(ValueError, match="only 1 of 2 vehicles are ready"):
            await live.act("go", {"name": "go", "fewer": False})
        return await live.act("go", {"name": "go", "fewer": True})

    assert asyncio.run(act()) == {"text": "go: taking off with vehicle 1", "vehicles": {"1": "go"}}
    gate.fail("no vehicle ready after 120 s of pre-flight")
    snap = live.snapshot()
    assert snap["headline"]["phase"] == "pre-flight failed"
    assert snap["preflight"]["failure"] == "no vehicle ready after 120 s of pre-flight"


# ---------------------------------------------------------------- the pre-flight in virtual time
@pytest.mark.unit
def test_sim_flights_go_once_every_vehicle_is_ready_and_the_wait_is_reported():
    fleet = PreflightFleet(2)
    fleet.not_ready(2)
    events: list[str] = []

    async def scenario(gate):
        await asyncio.sleep(42.0)  # its EKF uses GPS 42 s after boot
        fleet.vehicles[2].prearm_healthy, fleet.vehicles[2].ekf_flags = True, EKF_OK

    passed, report, info = run_virtual(_until_go(fleet, _cfg(), go="auto", expect=2, events=events,
                                                 scenario=scenario))
    assert passed == [1, 2]
    assert info["waiting_s"]["2"] >= 42.0 and info["waiting_s"]["1"] < 42.0
    assert info["go"] == {"by": "--sim", "fewer": False, "sysids": [1, 2]}
    assert any(e.startswith("pre-flight vehicle 2: waiting: ekf: EKF: no absolute horizontal position")
               and "prearm: PreArm: Need Position Estimate" in e for e in events)
    assert "pre-flight vehicle 2: ok" in events
    assert all(v == "ok" for r in report.values() for v in r.values()), report
    assert fleet.params[1]["RTL_CONE_SLOPE"] == 0.0  # the cone off: staggered returns hold near home
    assert info["battery_failsafe"]["1"] == ("low: no action (BATT_FS_LOW_ACT = 0); critical: no action "
                                             "(BATT_FS_CRT_ACT = 0) (ArduCopter's default: the vehicle does "
                                             "nothing on a low battery)")


@pytest.mark.unit
def test_the_operator_says_go_and_nothing_takes_off_before():
    fleet = PreflightFleet(2)
    seen: dict = {}

    async def scenario(gate):
        while gate.phase != "awaiting go":
            await asyncio.sleep(0.5)
        await asyncio.sleep(100.0)  # the operator looks at the table for a while
        seen["sent_before_go"] = [n for _, _, n, _ in fleet.sent if n in ("arm", "takeoff", "mode")]
        seen["at"] = fleet.clock.now()
        gate.go(by="terminal")

    passed, _, info = run_virtual(_until_go(fleet, _cfg(), go="operator", expect=2, scenario=scenario))
    assert passed == [1, 2] and info["go"]["by"] == "terminal"
    assert seen["sent_before_go"] == [] and seen["at"] >= 100.0


@pytest.mark.unit
def test_a_vehicle_powered_up_late_joins_the_table_before_the_go():
    fleet = PreflightFleet(2)
    late = fleet.vehicles.pop(2)
    events: list[str] = []

    async def scenario(gate):
        # discovery ends (0.1 s of real time) before it is heard: wait for that, not for a
        # virtual time that may pass before or after 0.1 real seconds on this machine
        while gate.phase == "waiting for vehicles":
            await asyncio.sleep(0.5)
        await asyncio.sleep(30.0)  # its battery went in half a minute after the others
        late.monitor = LinkMonitor(fleet.clock.now())  # its first heartbeat
        fleet.vehicles[2] = late

    passed, _, info = run_virtual(_until_go(fleet, _cfg(**{"mission.discover_timeout_s": 0.1}), go="auto",
                                            expect=2, events=events, scenario=scenario))
    assert passed == [1, 2] and not info["go"]["fewer"], events
    assert "only 1 of 2 vehicles heard in 0.1 s of real time" in events
    assert "vehicle 2 heard: pre-flight" in events
    assert fleet.params[1]["RTL_ALT"] == 1500 and fleet.params[2]["RTL_ALT"] == 1700  # apart


@pytest.mark.unit
def test_no_vehicle_ready_by_the_prearm_timeout_fails_naming_each_vehicle_and_reason():
    from gcs.session import FlightError

    fleet = PreflightFleet(2)
    fleet.not_ready(1)
    fleet.vehicles[2].gps_fix, fleet.vehicles[2].satellites = 1, 4
    gate = PreflightGate(2)
    with pytest.raises(FlightError) as err:
        run_virtual(_until_go(fleet, _cfg(**{"preflight.prearm_timeout_s": 60}), go="operator", expect=2,
                              gate=gate))
    lines = str(err.value).splitlines()
    assert lines[0] == "no vehicle ready after 60 s of pre-flight:"
    assert lines[1].startswith("  vehicle 1: ") and "prearm: PreArm: Need Position Estimate" in lines[1]
    assert lines[2] == "  vehicle 2: gps: no GPS fix (fix 1, 4 satellites)"
    assert gate.phase == "pre-flight failed" and gate.failure == str(err.value)


@pytest.mark.unit
def test_yes_with_fewer_ready_fails_unless_allowed():
    from gcs.session import FlightError

    cfg = _cfg(**{"preflight.prearm_timeout_s": 30})
    fleet = PreflightFleet(3)
    fleet.not_ready(3)
    with pytest.raises(FlightError, match=r"^only 2 of 3 vehicles ready after 30 s of pre-flight \(--allow-fewer"):
        run_virtual(_until_go(fleet, cfg, go="yes", expect=3))
    fleet = PreflightFleet(3)
    fleet.not_ready(3)
    events: list[str] = []
    passed, _, info = run_virtual(_until_go(fleet, cfg, go="yes", expect=3, allow_fewer=True, events=events))
    assert passed == [1, 2] and info["go"]["fewer"]
    assert any(e.startswith("vehicle 3 left out: ") and "PreArm: Need Position Estimate" in e for e in events)


@pytest.mark.unit
def test_arm_refused_is_retried_until_ready_then_the_vehicle_flies():
    """ArduCopter answers FAILED ("Arm: Need Position Estimate") until its EKF is ready:
    the runner arms again instead of giving the vehicle up."""
    from support.vtime import ORIGIN
    from test_runner import Walk, fly

    from gcs.record import FlightRecord
    from gcs.runner import MissionRunner, RunnerSettings

    fleet = FakeFleet(2)
    fleet.refuse[(2, "arm")] = CommandResult.FAILED
    fleet.vehicles[2].autopilot_says["Arm: Need Position Estimate"] = 0.0
    events: list[str] = []
    runner = MissionRunner(fleet, Walk([1, 2], waypoints=2), [1, 2], fleet.frame,
                           RunnerSettings(max_duration_s=600.0, prearm_timeout_s=60.0), FlightRecord(origin=ORIGIN),
                           on_event=lambda text, **kw: events.append(text))

    async def scenario():
        await asyncio.sleep(20.0)
        del fleet.refuse[(2, "arm")]

    record = run_virtual(fly(fleet, runner, scenario))
    assert runner.lifted == {1, 2} and record.losses == []
    assert "vehicle 2: arm refused (FAILED: Arm: Need Position Estimate); trying again for up to 60 s" in events
    arms = fleet.names("arm", sysid=2)
    assert len(arms) >= 5 and arms[-1][0] >= 20.0


@pytest.mark.unit
def test_a_flight_that_never_takes_off_fails_with_the_reason_per_vehicle():
    from gcs.session import FlightError, _fly

    fleet = PreflightFleet(2)
    for s in (1, 2):
        fleet.refuse[(s, "arm")] = CommandResult.FAILED
        fleet.vehicles[s].autopilot_says["Arm: Gyros inconsistent"] = 0.0
    cfg = _cfg(**{"preflight.prearm_timeout_s": 20})

    async def main():
        fleet.start()
        try:
            await _fly(cfg, fleet, fleet.clock, None, None, Display("quiet"), lambda text, **_: None, None,
                       None, go="yes")
        finally:
            fleet.stop()

    with pytest.raises(FlightError) as err:
        run_virtual(main())
    assert str(err.value).splitlines() == [
        "no vehicle took off:",
        "  vehicle 1: take-off failed (arm FAILED: Arm: Gyros inconsistent, refused for 20 s)",
        "  vehicle 2: take-off failed (arm FAILED: Arm: Gyros inconsistent, refused for 20 s)"]


# ---------------------------------------------------------------- parameters
@pytest.mark.unit
def test_battery_failsafe_says_what_the_vehicle_will_do():
    fleet = PreflightFleet(1)
    fleet.known[1].update(BATT_FS_LOW_ACT=2, BATT_LOW_VOLT=14.4, BATT_LOW_MAH=1500, BATT_FS_CRT_ACT=1,
                          BATT_CRT_VOLT=0, BATT_CRT_MAH=0)
    text = run_virtual(battery_failsafe(fleet, 1))
    assert text == ("low: RTL at 14.4 V or 1500 mAh left; critical: Land, but no threshold set "
                    "(BATT_CRT_VOLT and BATT_CRT_MAH are 0): never triggers")


@pytest.mark.unit
def test_the_sysid_parameters_are_read_under_either_spelling():
    assert param_spellings("SYSID_MYGCS") == ("MAV_GCS_SYSID", "SYSID_MYGCS")
    assert param_spellings("SYSID_THISMAV") == ("MAV_SYSID", "SYSID_THISMAV")
    assert param_spellings("RTL_ALT") == ("RTL_ALT",)
    fleet = PreflightFleet(2)
    del fleet.known[1]["SYSID_MYGCS"]
    fleet.known[1]["MAV_GCS_SYSID"] = 254  # ArduPilot 4.7, another GCS's id
    assert run_virtual(read_param(fleet, 1, "SYSID_MYGCS")) == ("MAV_GCS_SYSID", 254.0)
    assert run_virtual(gcs_sysid_check(fleet, 1, 255)).startswith(
        "MAV_GCS_SYSID = 254, not this ground station's 255: its GCS failsafe would not hear us")
    assert run_virtual(gcs_sysid_check(fleet, 2, 255)) == "ok"
    del fleet.known[2]["SYSID_MYGCS"]
    assert run_virtual(gcs_sysid_check(fleet, 2, 255)) is None


# ---------------------------------------------------------------- over a real socket
class ScriptedCopter:
    """A scripted ArduCopter over real UDP (pymavlink): not ready (pre-arm bit unhealthy,
    "PreArm: Need Position Estimate" every few seconds, an arm refused with FAILED and
    "Arm: Need Position Estimate") until :meth:`become_ready`, then ready."""

    def __init__(self, gcs_port: int, sysid: int = 1):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=sysid,
                                               source_component=1)
        self.ready = False
        self.armed = False
        self.arm_requests = 0
        self.params = {"SYSID_MYGCS": 255.0, "BATT_FS_LOW_ACT": 0.0, "BATT_FS_CRT_ACT": 0.0,
                       "BATT_LOW_VOLT": 10.5, "BATT_LOW_MAH": 0.0, "BATT_CRT_VOLT": 0.0, "BATT_CRT_MAH": 0.0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> ScriptedCopter:
        self._thread.start()
        return self

    def become_ready(self) -> None:
        self.ready = True

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()

    def _run(self) -> None:
        mav = self.conn.mav
        next_s = 0.0
        next_text = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_s:
                next_s = now + 0.2
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 4,
                                   M.MAV_STATE_STANDBY)
                bit = PREARM_CHECK_BIT
                mav.sys_status_send(bit, bit, bit if self.ready else 0, 0, 12600, 0, 90, 0, 0, 0, 0, 0, 0)
                mav.gps_raw_int_send(0, 3, 377510000, 149934000, 2900000, 100, 100, 0, 0, 12)
                mav.global_position_int_send(0, 377510000, 149934000, 2900000, 0, 0, 0, 0, 0)
                mav.home_position_send(377510000, 149934000, 2900000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                mav.ekf_status_report_send(EKF_OK if self.ready else 0x0A7, 0, 0, 0, 0, 0)
            if not self.ready and now >= next_text:
                next_text = now + 3.0  # ArduCopter: every 30 s; sooner here to keep the test short
                mav.statustext_send(M.MAV_SEVERITY_CRITICAL, b"PreArm: Need Position Estimate")
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() in ("PARAM_SET", "PARAM_REQUEST_READ"):
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                name = name.rstrip("\x00")
                if msg.get_type() == "PARAM_SET":
                    self.params[name] = msg.param_value
                if name in self.params:  # an unknown name is not answered, as ArduPilot does
                    mav.param_value_send(name.encode(), self.params[name], M.MAV_PARAM_TYPE_REAL32,
                                         len(self.params), 0)
                continue
            if msg is None or msg.get_type() != "COMMAND_LONG":
                continue
            if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1:
                self.arm_requests += 1
                if self.ready:
                    self.armed = True
                    mav.command_ack_send(msg.command, M.MAV_RESULT_ACCEPTED)
                else:
                    mav.statustext_send(M.MAV_SEVERITY_CRITICAL, b"Arm: Need Position Estimate")
                    mav.command_ack_send(msg.command, M.MAV_RESULT_FAILED)
            else:
                mav.command_ack_send(msg.command, M.MAV_RESULT_ACCEPTED)


@pytest.mark.integration
def test_a_scripted_arducopter_is_not_ready_then_ready_and_its_refusal_is_heard():
    from support.fakes import fleet_on, run, until

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], speedup=1.0) as fleet:
            copter = ScriptedCopter(port).start()
            try:
                v = await until(lambda: fleet.vehicles.get(1), 10, "the scripted copter")
                await until(lambda: v.ekf_flags is not None and v.autopilot_says, 10, "its pre-arm state")
                r = assess(v, 1, fleet.clock.now(), 60.0)
                assert not r.ready and r.checks["prearm"] == "PreArm: Need Position Estimate"
                assert r.checks["gps"] == r.checks["home"] == r.checks["battery"] == "ok"
                assert await fleet.arm(1) is CommandResult.FAILED
                await until(lambda: "Arm: Need Position Estimate" in v.autopilot_says, 5, "the Arm: text")
                copter.become_ready()
                await until(lambda: assess(v, 1, fleet.clock.now(), 60.0).ready, 10, "ready")
                assert await fleet.arm(1) is CommandResult.ACCEPTED
            finally:
                copter.stop()

    run(main(), 60)


@pytest.mark.integration
def test_locus_fly_waits_for_the_prearm_checks_and_fails_naming_the_autopilot_s_reason(tmp_path):
    """Over a real socket, a vehicle that never becomes ready: ``locus fly --connect --yes``
    ends non-zero at the pre-arm time-out with the autopilot's own text, and nothing flew."""
    port = free_udp_port()
    copter = ScriptedCopter(port).start()
    try:
        res = subprocess.run([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--yes", "--quiet",
                              "--set", "preflight.prearm_timeout_s=6", "--set", "mission.expect_vehicles=1",
                              "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True,
                             timeout=120, stdin=subprocess.DEVNULL)
    finally:
        copter.stop()
    assert res.returncode == 1, res.stderr
    lines = res.stderr.strip().splitlines()
    assert lines[0] == "locus fly: no vehicle ready after 6 s of pre-flight:"
    assert lines[1].startswith("  vehicle 1: ") and "prearm: PreArm: Need Position Estimate" in lines[1]
    assert not copter.armed


@pytest.mark.integration
def test_nobody_to_say_go_is_refused_before_anything_flies(tmp_path):
    res = subprocess.run([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--out",
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "locus fly: error: nobody can say go: stdin is not a terminal and there is no --dashboard; "
        "give --yes for a scripted flight"]
    assert not (tmp_path / "run").exists()
    res = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", "--sim", "1", "--allow-fewer"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert res.returncode == 2 and "--allow-fewer goes with --yes" in res.stderr


@pytest.mark.integration
def test_the_dashboard_go_over_the_websocket_needs_the_operator_and_the_fewer_confirmation():
    import json

    import aiohttp

    from gcs.dashboard.server import DashboardServer

    live = LiveSource()
    gate = PreflightGate(2, phase="pre-flight")
    gate.update(_ready_rows(1, 2), 3.0)
    live.preflight = gate

    async def ask(ws, **action) -> dict:
        await ws.send_str(json.dumps({"type": "action", "id": 1, "action": "go", **action}))
        while True:
            raw = await ws.receive(timeout=10)
            msg = json.loads(raw.data)
            if msg["type"] == "result":
                return msg

    async def main():
        server = DashboardServer(live, "127.0.0.1", 0, rate_hz=20)
        await server.start()
        base = f"ws://127.0.0.1:{server.port}/ws"
        try:
            async with aiohttp.ClientSession() as session:
                async with session.ws_connect(base + "?token=wrong") as viewer:
                    refused = await ask(viewer, fewer=True)
                    assert not refused["ok"] and "read-only viewer" in refused["error"]
                async with session.ws_connect(base) as ws:
                    while True:
                        msg = json.loads((await ws.receive(timeout=10)).data)
                        if msg["type"] == "state" and "preflight" in json.dumps(msg):
                            break
                    assert "awaiting go" in json.dumps(msg)
                    first = await ask(ws, fewer=False)
                    assert not first["ok"]
                    assert first["error"] == "only 1 of 2 vehicles are ready: confirm taking off with fewer"
                    assert gate.go_sysids is None
                    done = await ask(ws, fewer=True)
                    assert done["ok"] and done["vehicles"] == {"1": "go"}
        finally:
            await server.close()

    asyncio.run(asyncio.wait_for(main(), 60))
    assert gate.go_sysids == [1] and gate.go_by == "dashboard"


@pytest.mark.integration
def test_go_typed_in_a_terminal_takes_off_and_nothing_is_armed_before(tmp_path):
    """``locus fly --connect`` on a real pseudo-terminal: the table, then "type go"; the
    vehicle is asked to arm only after ``go`` is typed."""
    import os
    import pty
    import selectors

    port = free_udp_port()
    copter = ScriptedCopter(port)
    copter.become_ready()
    copter.start()
    master, slave = pty.openpty()
    proc = subprocess.Popen([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--log-style", "plain",
                             "--set", "mission.expect_vehicles=1", "--out", str(tmp_path / "run")],
                            cwd=ROOT, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    os.close(slave)
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    seen: list[str] = []
    buf = [b""]

    def read_until(fragment: str, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not any(fragment in line for line in seen):
            assert time.monotonic() < end and proc.poll() is None, f"never saw {fragment!r}: {seen[-20:]}"
            if sel.select(0.5):  # raw reads: a buffered reader would hide lines from select
                buf[0] += os.read(proc.stdout.fileno(), 65536)
                *lines, buf[0] = buf[0].split(b"\n")
                seen.extend(x.decode("utf-8", "replace") for x in lines)

    try:
        read_until("type go to take off", 60)
        time.sleep(0.5)  # a moment of "awaiting go": nothing may be armed yet
        assert not copter.armed and not copter.arm_requests
        os.write(master, b"go\n")
        end = time.monotonic() + 30
        while not copter.armed and time.monotonic() < end:
            time.sleep(0.05)
        assert copter.armed, seen[-20:]
        read_until("go (terminal): taking off with 1", 10)
    finally:
        proc.kill()  # the scripted copter does not fly: this flight ends here
        proc.wait()
        proc.stdout.close()
        os.close(master)
        copter.stop()
    assert any("pre-flight: awaiting go" in line for line in seen)
