"""CO2 the way a real drone sends it (issue 15), and the position at the reading's time (14.4).

Over real UDP sockets: the autopilot (component 1) on one address, a companion computer
(component 191, the ``locus co2-bridge``) of the same system id on another address or
another link. Its readings are taken for the vehicle and paired with the autopilot's
positions by time_boot_ms; its heartbeat never keeps a silent autopilot alive.
Unit tests: :meth:`VehicleState.position_at` (interpolation and its edges),
:func:`gcs.fleet.co2_not_ready`, and the survey waiting for a warming or zeroing sensor
(the flight core and the runner in virtual time). Over UDP too: the emulator's SBA-5
model (``locus sim --co2-sensor sba5``) followed by the fleet.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest
from support.fakes import FakeVehicle, M, emulator, fleet_on, run, until
from support.loopback import free_udp_port
from support.vtime import ORIGIN, ScriptedFleet

from gcs.core import SENSOR_WAIT_MAX_S, CoreSettings, Event, FlightCore, SetMode
from gcs.fleet import (
    CO2_STATE_STALE_S,
    EXTRAPOLATE_MS,
    INTERPOLATE_GAP_MS,
    LinkMonitor,
    LinkState,
    VehicleState,
    co2_not_ready,
    co2_sensor_name,
)
from gcs.record import FlightRecord
from locus_mavlink.co2 import SensorState, co2_message, co2_state_message
from mavlink_sim.plume import NormalisedPlume
from missions.geo import GlobalPoint, LocalFrame
from missions.locus.survey import LocusConfig
from missions.strategies import StrategyConfig, build_strategy

PLUME = NormalisedPlume((14.0, 9.0))

COMPANION = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


def _position(boot_ms: int, lat_e7: int, lon_e7: int, rel_mm: int = 10_000, vx: int = 0, vy: int = 0):
    return M.MAVLink_global_position_int_message(boot_ms, lat_e7, lon_e7, 2_910_000, rel_mm, vx, vy, 0, 0)


def _companion(sysid: int, port: int) -> FakeVehicle:
    return FakeVehicle(sysid, port, component=COMPANION, mav_type=M.MAV_TYPE_ONBOARD_CONTROLLER,
                       autopilot=M.MAV_AUTOPILOT_INVALID)


# ---------------------------------------------------------------------------- over UDP
@pytest.mark.integration
def test_a_companion_on_another_address_is_taken_for_the_vehicle_and_paired_by_the_autopilot_clock():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            autopilot = await FakeVehicle(5, port).start()
            await until(lambda: 5 in fleet.vehicles, 5, "vehicle 5")
            v = fleet.vehicles[5]
            autopilot.send(_position(10_000, 377_510_000, 149_934_000))
            autopilot.send(_position(10_200, 377_510_200, 149_934_400))
            await until(lambda: len(v.positions) == 2, 5, "two positions")
            companion = await _companion(5, port).start()
            assert companion.port != autopilot.port
            companion.send(co2_state_message(10_050, SensorState.READY))
            companion.send(co2_message(10_050, 612.5))
            await until(lambda: v.co2_boot_ms == 10_050, 5, "the companion's reading")
            assert v.co2_ppm == 612.5 and v.co2_component == COMPANION
            assert v.co2_sensor is SensorState.READY and co2_not_ready(v) is None
            lat, lon, rel = v.position_at(v.co2_boot_ms)  # a quarter of the way, by time_boot_ms
            assert lat == pytest.approx(37.751005, abs=1e-9) and lon == pytest.approx(14.99341, abs=1e-9)
            assert rel == pytest.approx(10.0)
            # replies still go to the autopilot, not to whoever spoke last
            assert v.peer == ("127.0.0.1", autopilot.port)
            assert fleet.links[0].peers[5] == ("127.0.0.1", autopilot.port)
            # a state change, with its words, from the companion's own address
            companion.send(co2_state_message(10_400, SensorState.ZEROING))
            companion.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"CO2 sensor: zeroing"))
            await until(lambda: v.co2_sensor is SensorState.ZEROING, 5, "ZEROING")
            await until(lambda: any("zeroing" in t for _, t in v.statustexts), 5, "the text")
            assert co2_not_ready(v) == "CO2 sensor zeroing"
            companion.close()
            autopilot.close()

    run(main())


@pytest.mark.integration
def test_a_companion_on_its_own_link_is_taken_for_the_vehicle():
    async def main():
        radio, wifi = free_udp_port(), free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{radio}", f"udpin:127.0.0.1:{wifi}"], streams={}) as fleet:
            autopilot = await FakeVehicle(6, radio).start()
            await until(lambda: 6 in fleet.vehicles, 5, "vehicle 6")
            v = fleet.vehicles[6]
            companion = await _companion(6, wifi).start()
            companion.send(co2_state_message(3_000, SensorState.FAULT))
            companion.send(co2_message(3_000, 455.0))
            await until(lambda: v.co2_boot_ms == 3_000, 5, "the reading over the other link")
            assert v.co2_ppm == 455.0 and v.link is fleet.links[0]
            assert co2_not_ready(v) == "CO2 sensor FAULT"
            assert fleet.duplicates == 0
            companion.close()
            autopilot.close()

    run(main())


@pytest.mark.integration
def test_the_autopilots_loss_is_seen_while_its_companion_keeps_talking():
    async def main():
        port = free_udp_port()
        # speed-up 10: STALE after 0.25 s and LOST after 0.5 s of wall time
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}, speedup=10.0) as fleet:
            autopilot = await FakeVehicle(7, port).start()
            await until(lambda: 7 in fleet.vehicles, 5, "vehicle 7")
            v = fleet.vehicles[7]
            companion = await _companion(7, port).start(beat_wall_s=0.02)  # its heartbeat, 50 Hz

            async def readings():
                k = 0
                while True:
                    companion.send(co2_message(20_000 + 20 * k, 500.0 + k))
                    companion.send(co2_state_message(20_000 + 20 * k, SensorState.READY))
                    companion.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"still here"))
                    k += 1
                    await asyncio.sleep(0.02)

            talk = asyncio.ensure_future(readings())
            await until(lambda: v.co2_boot_ms >= 20_000, 5, "the companion's readings")
            assert v.link_state is LinkState.CONNECTED
            autopilot.close()  # the autopilot falls silent; the companion does not
            await until(lambda: v.link_state is LinkState.LOST, 5, "the autopilot LOST")
            before = v.co2_boot_ms
            await until(lambda: v.co2_boot_ms > before, 5, "readings still coming")
            assert v.link_state is LinkState.LOST  # they never revive it
            assert fleet.links[0].peers[7] == ("127.0.0.1", autopilot.port)  # nor take its address
            talk.cancel()
            companion.close()

    run(main())


@pytest.mark.integration
def test_a_second_autopilot_on_another_address_cannot_feed_readings():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            autopilot = await FakeVehicle(8, port).start()
            await until(lambda: 8 in fleet.vehicles, 5, "vehicle 8")
            v = fleet.vehicles[8]
            impostor = await FakeVehicle(8, port).start()  # component 1, another address
            await until(lambda: fleet.duplicates > 0, 5, "the duplicate")
            impostor.send(co2_message(1_000, 9999.0))
            autopilot.send(co2_message(1_001, 420.0))  # the autopilot's own (a Lua script)
            await until(lambda: v.co2_boot_ms == 1_001, 5, "the autopilot's reading")
            await asyncio.sleep(0.1)
            assert v.co2_ppm == 420.0
            impostor.close()
            autopilot.close()

    run(main())


# ---------------------------------------------------------------------------- position_at
def _vehicle(*fixes) -> VehicleState:
    v = VehicleState(1, None, None, LinkMonitor(0.0))
    for f in fixes:
        v.positions.append(f)
    if fixes:
        v.position_boot_ms = fixes[-1][0]
    return v


@pytest.mark.unit
def test_position_is_interpolated_between_the_bracketing_fixes():
    v = _vehicle((1000, 10.0, 20.0, 30.0), (1200, 10.002, 20.004, 32.0), (1400, 10.004, 20.008, 34.0))
    assert v.position_at(1250) == pytest.approx((10.0025, 20.005, 32.5))
    assert v.position_at(1100) == pytest.approx((10.001, 20.002, 31.0))
    assert v.position_at(1200) == pytest.approx((10.002, 20.004, 32.0))  # on a fix: that fix


@pytest.mark.unit
def test_position_edges_no_extrapolation_beyond_the_bound():
    v = _vehicle((1000, 10.0, 20.0, 30.0), (1200, 10.002, 20.004, 32.0))
    v.vel_ned_m_s = (2.0, 0.0, -1.0)  # 2 m/s north, climbing 1 m/s
    lat, lon, rel = v.position_at(1300)  # newer than the newest: on by its velocity, 0.1 s
    assert lat - 10.002 == pytest.approx(math.degrees(0.2 / 6_371_000.0))
    assert lon == 20.004 and rel == pytest.approx(32.1)
    # beyond the bound: the newest as it is
    assert v.position_at(1200 + EXTRAPOLATE_MS + 1) == (10.002, 20.004, 32.0)
    assert v.position_at(500) == (10.0, 20.0, 30.0)  # before the oldest: the oldest
    assert _vehicle().position_at(1000) is None


@pytest.mark.unit
def test_position_across_a_telemetry_gap_or_a_reboot_is_the_nearer_fix():
    gap = INTERPOLATE_GAP_MS + 200
    v = _vehicle((1000, 10.0, 20.0, 30.0), (1000 + gap, 11.0, 21.0, 40.0))
    assert v.position_at(1100) == (10.0, 20.0, 30.0)
    assert v.position_at(1000 + gap - 100) == (11.0, 21.0, 40.0)
    # the autopilot rebooted: its clock went back; a reading is paired within the new boot
    v = _vehicle((90_000, 10.0, 20.0, 30.0), (90_200, 10.1, 20.1, 30.0), (100, 12.0, 22.0, 5.0),
                 (300, 12.2, 22.2, 5.0))
    assert v.position_at(200) == pytest.approx((12.1, 22.1, 5.0))


@pytest.mark.unit
def test_interpolation_is_closer_than_the_nearest_fix_on_the_move():
    """A vehicle flying 0.8 m/s east, fixes at 5 Hz, a reading 90 ms after a fix: the nearest
    fix is 7 cm off (issue 14's median case); the interpolated position is exact."""
    lon0, dlon = 20.0, math.degrees(0.8 * 0.2 / (6_371_000.0 * math.cos(math.radians(10.0))))
    v = _vehicle(*[(1000 + 200 * k, 10.0, lon0 + k * dlon, 10.0) for k in range(5)])
    truth = lon0 + 1.45 * dlon  # 1290 ms
    assert v.position_at(1290)[1] == pytest.approx(truth, abs=1e-12)
    nearest = min(v.positions, key=lambda p: abs(p[0] - 1290))
    assert abs(nearest[2] - truth) > 0.4 * dlon


# ---------------------------------------------------------------------------- co2_not_ready
@pytest.mark.unit
@pytest.mark.parametrize("state, reason", [
    (None, None), (SensorState.READY, None), (SensorState.WARMING, "CO2 sensor warming up"),
    (SensorState.ZEROING, "CO2 sensor zeroing"), (SensorState.FAULT, "CO2 sensor FAULT"),
    (SensorState.NO_SENSOR, "CO2 sensor NO_SENSOR (unplugged or not answering)")])
def test_co2_not_ready_names_the_sensor_state(state, reason):
    v = _vehicle()
    v.co2_sensor, v.co2_sensor_s = state, 10.0
    assert co2_not_ready(v) == reason
    assert co2_not_ready(v, now_s=10.5) == reason


@pytest.mark.unit
def test_co2_not_ready_when_the_sensor_state_is_no_longer_heard():
    v = _vehicle()
    v.co2_sensor, v.co2_sensor_s = SensorState.READY, 10.0
    assert co2_not_ready(v, now_s=10.0 + CO2_STATE_STALE_S - 0.1) is None
    assert co2_not_ready(v, now_s=10.0 + CO2_STATE_STALE_S + 2) == "CO2 sensor state not heard for 7 s"


@pytest.mark.unit
def test_the_survey_is_told_a_sensor_state_only_while_it_is_heard():
    """A reader that went quiet while ZEROING is not waited for (the time-out counts)."""
    v = _vehicle()
    assert co2_sensor_name(v, 0.0) == ""
    v.co2_sensor, v.co2_sensor_s = SensorState.ZEROING, 10.0
    assert co2_sensor_name(v, 12.0) == "ZEROING"
    assert co2_sensor_name(v, 10.0 + CO2_STATE_STALE_S) == ""


# ---------------------------------------------------------------------------- the survey waits
class _SensorFleet(ScriptedFleet):
    """ScriptedFleet whose vehicles' CO2 sensors can be put in a state: while not READY a
    vehicle's readings stop (its co2_boot_ms stays where it was), as the SBA-5's do."""

    def __init__(self, core):
        super().__init__(core, PLUME.value)
        self.sensor: dict[int, str] = {}
        self.frozen: dict[int, tuple[int, float]] = {}

    def snapshot(self):
        snap = super().snapshot()
        out = {}
        for sid, v in snap.vehicles.items():
            state = self.sensor.get(sid, "READY")
            if state == "READY":
                self.frozen.pop(sid, None)
                out[sid] = replace(v, co2_sensor=state)
            else:
                boot_ms, ppm = self.frozen.setdefault(sid, (v.co2_boot_ms, v.co2_ppm))
                out[sid] = replace(v, co2_sensor=state, co2_boot_ms=boot_ms, co2_ppm=ppm)
        return replace(snap, vehicles=out)


def _survey():
    cfg = StrategyConfig("locus", locus=LocusConfig())
    strategy = build_strategy(cfg, np.random.default_rng(3), [1, 2, 3, 4, 5])
    core = FlightCore(strategy, [1, 2, 3, 4, 5], LocalFrame(GlobalPoint(*ORIGIN)), CoreSettings(),
                      FlightRecord(origin=ORIGIN))
    fleet = _SensorFleet(core)
    fleet.run(until=lambda: len(core.record.samples) >= 10)
    return core, fleet


def _texts(fleet) -> list[str]:
    return [a.text for a in fleet.actions if isinstance(a, Event)]


@pytest.mark.unit
@pytest.mark.parametrize("state, words", [("ZEROING", "zeroing"), ("WARMING", "warming up")])
def test_the_survey_waits_for_a_zeroing_or_warming_sensor_instead_of_sending_the_vehicle_home(state, words):
    core, fleet = _survey()
    n = len(core.record.samples)
    fleet.sensor[2] = state
    t0 = fleet.t_s
    fleet.run(until=lambda: fleet.t_s >= t0 + 40.0)  # 8 times the sample time-out
    assert 2 not in core.lost and not [a for a in fleet.actions if isinstance(a, SetMode)]
    assert f"vehicle 2: CO2 sensor {words}: the survey waits for it" in _texts(fleet)
    assert not [t for t in _texts(fleet) if "no CO2 reading" in t]
    during = len(core.record.samples)
    assert during - n <= 5  # at most the one round that had begun: the survey waited
    fleet.sensor[2] = "READY"
    fleet.run(until=lambda: len(core.record.samples) >= during + 20)
    assert "vehicle 2: CO2 sensor READY" in _texts(fleet)
    assert 2 not in core.lost and any(s.sysid == 2 for s in core.record.samples[during:])


@pytest.mark.unit
@pytest.mark.parametrize("state", ["FAULT", "NO_SENSOR"])
def test_a_sensor_in_fault_is_reported_by_name_and_its_vehicle_sent_home(state):
    core, fleet = _survey()
    fleet.sensor[2] = state
    t0 = fleet.t_s
    fleet.run(until=lambda: 2 in core.lost or fleet.t_s >= t0 + 60.0)
    texts = _texts(fleet)
    assert f"vehicle 2: CO2 sensor {state}" in texts
    assert f"vehicle 2: no CO2 reading in 5 s (CO2 sensor {state}); sent home" in texts
    assert 2 in core.lost and any(isinstance(a, SetMode) and a.sysid == 2 for a in fleet.actions)


@pytest.mark.unit
def test_a_sensor_stuck_zeroing_is_waited_for_only_so_long():
    core, fleet = _survey()
    fleet.sensor[2] = "ZEROING"
    t0 = fleet.t_s
    fleet.run(until=lambda: 2 in core.lost or fleet.t_s >= t0 + SENSOR_WAIT_MAX_S + 60.0)
    assert 2 in core.lost
    assert "vehicle 2: no CO2 reading in 5 s (CO2 sensor ZEROING); sent home" in _texts(fleet)
    assert fleet.t_s - t0 >= SENSOR_WAIT_MAX_S


# ---------------------------------------------------------------------------- the runner
def _runner_with_zeroing(state_told: bool):
    """A FakeFleet survey in virtual time whose every CO2 sensor zeroes for 30 s mid-survey
    (as `locus sim --co2-sensor sba5` vehicles do, all booted together): no readings then,
    and CO2_STATE ZEROING told (or not)."""
    from support.vtime import FakeFleet, run_virtual
    from test_runner import Walk

    from gcs.runner import MissionRunner, RunnerSettings

    quiet = {"on": False}
    field = FakeFleet(3).field
    fleet = FakeFleet(3, field=lambda x, y: math.nan if quiet["on"] else field(x, y))
    sysids = list(fleet.vehicles)
    events: list[tuple[float, str]] = []
    runner = MissionRunner(fleet, Walk(sysids, waypoints=8), sysids, fleet.frame,
                           RunnerSettings(max_duration_s=900.0), FlightRecord(origin=ORIGIN),
                           on_event=lambda text, **kw: events.append((fleet.clock.now(), text)))

    async def scenario():
        assert await fleet.wait_for(lambda: len(runner.record.samples) >= 6, 300.0)
        quiet["on"] = True
        for _ in range(30):  # the reader tells the state once a second
            for v in fleet.vehicles.values():
                if state_told:
                    v.co2_sensor, v.co2_sensor_s = SensorState.ZEROING, fleet.clock.now()
            await asyncio.sleep(1.0)
        quiet["on"] = False
        for v in fleet.vehicles.values():
            if state_told:
                v.co2_sensor, v.co2_sensor_s = SensorState.READY, fleet.clock.now()

    async def main():
        fleet.start()
        side = asyncio.ensure_future(scenario())
        try:
            record = await runner.fly()
        finally:
            fleet.stop()
        await side
        return record

    return run_virtual(main()), [t for _, t in events]


@pytest.mark.unit
def test_the_runner_waits_out_a_zeroing_sensor_and_the_survey_goes_on():
    record, events = _runner_with_zeroing(state_told=True)
    assert not [e for e in events if "no CO2 reading" in e]
    assert [e for e in events if e.endswith("CO2 sensor zeroing: the survey waits for it")]
    assert [e for e in events if e.endswith("CO2 sensor READY")]
    assert record.end_reason == "converged" and record.live_at_end == [1, 2, 3]


@pytest.mark.unit
def test_without_the_sensor_state_the_same_silence_sends_the_vehicles_home():
    record, events = _runner_with_zeroing(state_told=False)
    assert [e for e in events if "no CO2 reading in 5 s; sent home" in e]
    assert record.live_at_end != [1, 2, 3]


@pytest.mark.integration
def test_the_ground_station_follows_an_emulated_sba5_over_udp():
    """The emulator's SBA-5 model against gcs.fleet over real sockets: the state and its
    texts arrive, co2_not_ready follows them, readings come only once READY."""
    from mavlink_sim.sensor import Sba5Config, Sba5Sensor

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], speedup=10.0) as fleet:
            with emulator(2, udp_port=port, speedup=10.0) as swarm:
                await until(lambda: set(fleet.vehicles) == {1, 2}, 10, "two vehicles")
                for k, v in enumerate(swarm.vehicles):
                    v.co2_sensor = Sba5Sensor(Sba5Config(warmup_s=4.0, zero_s=3.0, noise_ppm=0.5),
                                              np.random.default_rng(k), start_s=swarm.t)
                v1 = fleet.vehicles[1]
                await until(lambda: co2_not_ready(v1) == "CO2 sensor warming up", 10, "WARMING")
                before = v1.co2_boot_ms
                await until(lambda: co2_not_ready(v1) == "CO2 sensor zeroing", 10, "ZEROING")
                assert v1.co2_boot_ms == before  # no reading while warming
                await until(lambda: v1.co2_sensor is SensorState.READY, 10, "READY")
                await until(lambda: v1.co2_boot_ms > before, 10, "readings again")
                assert co2_not_ready(v1, fleet.clock.now()) is None
                assert v1.co2_ppm == pytest.approx(420.0, abs=3.0)
                texts = [t for _, t in v1.statustexts]
                assert "CO2 sensor: zeroing" in texts and "CO2 sensor: ready" in texts
                await asyncio.sleep(0)

    run(main())
