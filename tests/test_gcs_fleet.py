"""gcs.fleet over real sockets: discovery, duplicates, link states, commands, forwarding.

Vehicles are the built-in emulator at speed-up 10 (the fleet's clock runs at the same
scale, so its timeouts are simulated seconds) or a scripted :class:`FakeVehicle` for what
the emulator never does.
"""

from __future__ import annotations

import asyncio
import logging
import math

import pytest
from support.fakes import FakeVehicle, M, emulator, fleet_on, run, until
from support.loopback import free_udp_port

from gcs.clock import ScaledClock
from gcs.fleet import RETRY_BACKOFF, CommandResult, Fleet, LinkMonitor, LinkState
from gcs.link import Link
from gcs.tlog import TlogWriter
from mavlink_sim.wire import CopterMode
from missions.geo import GlobalPoint

# isort: split
from pymavlink import mavutil  # after mavlink_sim.wire: it selects MAVLink 2 at import

UNKNOWN_CMD = 31999  # not a command ArduCopter (or the emulator) knows


# ---------------------------------------------------------------------------- LinkMonitor
@pytest.mark.unit
def test_link_monitor_goes_stale_then_lost_and_back():
    mon = LinkMonitor(10.0, stale_s=2.5, lost_s=5.0)
    assert mon.state is LinkState.CONNECTED
    assert mon.update(12.49) is None and mon.state is LinkState.CONNECTED
    assert mon.update(12.5) is LinkState.STALE
    assert mon.update(14.0) is None  # a change is reported once
    assert mon.update(15.0) is LinkState.LOST
    assert mon.update(100.0) is None and mon.state is LinkState.LOST
    assert mon.age_s(100.0) == pytest.approx(90.0)
    assert mon.heartbeat(100.5) is LinkState.CONNECTED
    assert mon.heartbeat(101.0) is None
    assert mon.update(103.0) is None  # measured from the last heartbeat
    assert mon.update(103.5) is LinkState.STALE
    assert mon.heartbeat(103.6) is LinkState.CONNECTED


@pytest.mark.unit
def test_link_monitor_can_skip_straight_to_lost_and_never_revives_without_a_heartbeat():
    mon = LinkMonitor(0.0, stale_s=1.0, lost_s=2.0)
    assert mon.update(7.0) is LinkState.LOST
    assert mon.update(0.5) is None and mon.state is LinkState.LOST  # time alone never reconnects


@pytest.mark.unit
@pytest.mark.parametrize("stale, lost", [(0.0, 5.0), (-1.0, 5.0), (5.0, 5.0), (6.0, 5.0)])
def test_link_monitor_and_fleet_refuse_bad_thresholds(stale, lost):
    with pytest.raises(ValueError):
        LinkMonitor(0.0, stale, lost)
    with pytest.raises(ValueError):
        Fleet(ScaledClock(), stale_s=stale, lost_s=lost)


# ---------------------------------------------------------------------------- discovery
@pytest.mark.integration
def test_discovery_ignores_gcs_heartbeats_and_other_components():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            others = [
                FakeVehicle(250, port, component=190, mav_type=M.MAV_TYPE_GCS,
                            autopilot=M.MAV_AUTOPILOT_INVALID),  # another ground station
                FakeVehicle(7, port, mav_type=M.MAV_TYPE_GCS),  # a GCS that calls itself component 1
                FakeVehicle(8, port, component=M.MAV_COMP_ID_CAMERA, mav_type=M.MAV_TYPE_CAMERA),
                FakeVehicle(8, port, component=M.MAV_COMP_ID_GIMBAL),  # a component, not the autopilot
                FakeVehicle(9, port, autopilot=M.MAV_AUTOPILOT_INVALID),  # e.g. an OSD or companion
            ]
            for f in others:
                await f.start()
            link = fleet.links[0]
            await until(lambda: {250, 7, 8, 9} <= set(link.peers), 5, "all the non-vehicles")
            others[2].send(M.MAVLink_global_position_int_message(1, 0, 0, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.2)
            assert fleet.vehicles == {}
            real = await FakeVehicle(3, port).start()
            await until(lambda: 3 in fleet.vehicles, 5, "the real vehicle")
            await asyncio.sleep(0.1)
            assert set(fleet.vehicles) == {3}
            assert fleet.duplicates == 0
            for f in [*others, real]:
                f.close()

    run(main())


@pytest.mark.integration
def test_duplicate_system_id_from_a_second_emulator_is_refused(caplog):
    far = GlobalPoint(-33.8688, 151.2093, 50.0)  # the impostor stands on another continent

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"]) as fleet:
            with emulator(1, udp_port=port) as first:
                await until(lambda: 1 in fleet.vehicles and fleet.vehicles[1].has_position, 10, "vehicle 1")
                v = fleet.vehicles[1]
                peer = v.peer
                with emulator(1, udp_port=port, home=far) as second:
                    await until(lambda: fleet.duplicates > 0, 10, "the duplicate to be noticed")
                    await asyncio.sleep(0.5)  # 5 simulated seconds of both talking
                    assert fleet.vehicles[1] is v and v.peer == peer
                    assert fleet.links[0].peers[1] == peer  # replies still go to the first
                    assert abs(v.lat_deg - 35.195) < 0.01  # the impostor's messages were ignored
                    assert [p[1] for p in v.positions if abs(p[1] - 35.195) > 0.01] == []
                    ok = await fleet.set_param(1, "WPNAV_SPEED", 777.0)
                    assert ok is CommandResult.ACCEPTED
                    assert first.vehicles[0].params["WPNAV_SPEED"] == 777.0
                    assert second.vehicles[0].params["WPNAV_SPEED"] != 777.0
                    assert second.vehicles[0].counters["received"] == 0  # heard nothing from us
                    assert v.link_state is LinkState.CONNECTED

    with caplog.at_level(logging.ERROR, logger="gcs.fleet"):
        run(main())
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert errors and "duplicate system id 1" in errors[0]


@pytest.mark.integration
def test_duplicate_fake_vehicle_cannot_change_the_first_vehicles_state(caplog):
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            real = await FakeVehicle(1, port, respond=lambda f, m: m.get_type() == "COMMAND_LONG" and f.ack(m)).start()
            await until(lambda: 1 in fleet.vehicles, 5, "vehicle 1")
            impostor = FakeVehicle(1, port)
            impostor.mode, impostor.armed = int(CopterMode.LAND), True
            await impostor.start(beat_wall_s=0.02)
            await until(lambda: fleet.duplicates >= 3, 5, "the duplicate heartbeats")
            impostor.send(M.MAVLink_global_position_int_message(1, -338688000, 1512093000, 0, 0, 0, 0, 0, 0))
            impostor.send(M.MAVLink_sys_status_message(0, 0, 0, 0, 11000, 0, 5, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(0.2)
            v = fleet.vehicles[1]
            assert v.mode == 0 and not v.armed
            assert math.isnan(v.lat_deg) and math.isnan(v.battery_pct) and not v.positions
            assert v.peer == ("127.0.0.1", real.port)
            n_real, n_impostor = len(real.received), len(impostor.received)
            result = await fleet.command(1, M.MAV_CMD_DO_SET_HOME, 1)
            assert result is CommandResult.ACCEPTED
            assert real.commands(M.MAV_CMD_DO_SET_HOME) and not impostor.commands(M.MAV_CMD_DO_SET_HOME)
            await asyncio.sleep(0.3)  # a few GCS heartbeats too
            assert len(real.received) > n_real and len(impostor.received) == n_impostor
            # once the first is LOST, the same sysid on a new address is taken as that vehicle
            real.close()
            await until(lambda: v.peer == ("127.0.0.1", impostor.port), 5, "the new route")
            await until(lambda: v.mode == CopterMode.LAND and v.armed, 5, "its state")
            impostor.close()

    with caplog.at_level(logging.ERROR, logger="gcs.fleet"):
        run(main())
    assert any("duplicate system id 1" in r.getMessage() for r in caplog.records)


# ---------------------------------------------------------------------------- link states
@pytest.mark.integration
def test_link_states_follow_the_injected_clock():
    """Speed-up 10: STALE 2.5 and LOST 5 *simulated* seconds after the last heartbeat."""

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], speedup=10.0) as fleet:
            clock = fleet.clock
            last_hb: dict[int, float] = {}
            changes: list[tuple[int, LinkState, float, float]] = []  # sysid, state, at, since last hb

            def on_msg(v, msg):
                if msg.get_type() == "HEARTBEAT":
                    last_hb[v.sysid] = clock.now()

            def on_state(v, state):
                now = clock.now()
                changes.append((v.sysid, state, now, now - last_hb[v.sysid]))

            fleet.listeners.append(on_msg)
            fleet.on_link_state.append(on_state)
            with emulator(3, udp_port=port, speedup=10.0) as swarm:
                await until(lambda: set(fleet.vehicles) == {1, 2, 3}, 10, "three vehicles")
                await asyncio.sleep(0.2)
                swarm.kill(2)
                swarm.cut(3, 8.0)
                await until(lambda: fleet.vehicles[2].link_state is LinkState.LOST, 2, "vehicle 2 LOST")
                await until(lambda: fleet.vehicles[3].link_state is LinkState.CONNECTED
                            and any(c[:2] == (3, LinkState.LOST) for c in changes), 3, "vehicle 3 back")
                cut_back = next(c for c in changes if c[:2] == (3, LinkState.CONNECTED))
                await asyncio.sleep(0.3)
                assert fleet.vehicles[1].link_state is LinkState.CONNECTED
                assert fleet.vehicles[2].link_state is LinkState.LOST
                assert fleet.vehicles[3].link_state is LinkState.CONNECTED
                assert await fleet.command(2, M.MAV_CMD_DO_SET_HOME, 1) is CommandResult.NOT_CONNECTED
                assert [v.sysid for v in fleet.live()] == [1, 3]
        return changes, cut_back

    changes, cut_back = run(main())
    assert [c for c in changes if c[0] == 1] == []  # the live vehicle never blinked
    for sysid in (2, 3):
        mine = [c for c in changes if c[0] == sysid]
        assert [c[1] for c in mine[:2]] == [LinkState.STALE, LinkState.LOST]
        assert mine[0][3] == pytest.approx(2.5, abs=0.5)
        assert mine[1][3] == pytest.approx(5.0, abs=0.5)
    stale3 = next(c for c in changes if c[0] == 3)
    # 8 simulated s of cut: between the last heartbeat before it and the first after it
    # lie 8 to 10 s (heartbeats at 1 Hz)
    assert 7.5 <= cut_back[2] - (stale3[2] - stale3[3]) <= 10.5


# ---------------------------------------------------------------------------- commands
@pytest.mark.integration
def test_commands_against_the_emulator():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"]) as fleet:
            with emulator(3, udp_port=port) as swarm:
                await until(lambda: len(fleet.vehicles) == 3 and all(
                    v.has_position for v in fleet.vehicles.values()), 10, "three vehicles with a position")
                assert await fleet.command(1, M.MAV_CMD_REQUEST_MESSAGE,
                                           M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) is CommandResult.ACCEPTED
                assert await fleet.command(1, UNKNOWN_CMD) is CommandResult.UNSUPPORTED
                assert await fleet.command(77, M.MAV_CMD_DO_SET_HOME, 1) is CommandResult.NOT_CONNECTED
                assert await fleet.set_mode(77, CopterMode.GUIDED) is CommandResult.NOT_CONNECTED
                assert await fleet.set_param(77, "WPNAV_SPEED", 500) is CommandResult.NOT_CONNECTED
                # an ACK's refusal is reported as such
                assert await fleet.arm(2) is CommandResult.ACCEPTED  # STABILIZE: armable
                assert await fleet.disarm(2) is CommandResult.ACCEPTED
                assert await fleet.set_mode(2, CopterMode.AUTO) is CommandResult.ACCEPTED
                assert await fleet.arm(2) is CommandResult.FAILED  # AUTO with no mission: not armable
                # parameters: verified by the echo
                assert await fleet.set_param(3, "WPNAV_SPEED", 750.0) is CommandResult.ACCEPTED
                assert swarm.vehicles[2].params["WPNAV_SPEED"] == 750.0
                assert fleet.vehicles[3].params["WPNAV_SPEED"] == 750.0
                assert await fleet.get_param(3, "WPNAV_SPEED") == 750.0
                assert await fleet.set_param(3, "WPNAV_SPEED", 1e9) is CommandResult.DENIED  # clamped
                assert await fleet.get_param(3, "NO_SUCH_PARAM", retries=0) is None
                assert await fleet.set_param(3, "NO_SUCH_PARAM", 1, retries=1) is CommandResult.TIMEOUT
                # one result per vehicle, concurrently
                results = await fleet.each([1, 2, 3, 9], lambda s: fleet.set_mode(s, CopterMode.GUIDED))
                assert results == {1: CommandResult.ACCEPTED, 2: CommandResult.ACCEPTED,
                                   3: CommandResult.ACCEPTED, 9: CommandResult.NOT_CONNECTED}
                assert [v.mode for v in swarm.vehicles] == [CopterMode.GUIDED] * 3
                assert all(fleet.vehicles[s].mode == CopterMode.GUIDED for s in (1, 2, 3))
                assert (await fleet.each([1, 3], fleet.arm)) == {1: CommandResult.ACCEPTED,
                                                                 3: CommandResult.ACCEPTED}
                assert [v.armed for v in swarm.vehicles] == [True, False, True]

    run(main())


@pytest.mark.integration
def test_command_times_out_after_every_retry():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            mute = await FakeVehicle(1, port).start()
            await until(lambda: 1 in fleet.vehicles, 5, "the fake vehicle")
            t0 = fleet.clock.now()
            result = await fleet.command(1, M.MAV_CMD_DO_SET_HOME, 1, timeout_s=0.5, retries=3)
            took = fleet.clock.now() - t0
            await asyncio.sleep(0.05)
            tries = mute.commands(M.MAV_CMD_DO_SET_HOME)
            mute.close()
            return result, took, tries

    result, took, tries = run(main())
    assert result is CommandResult.TIMEOUT
    assert [m.confirmation for m in tries] == [0, 1, 2, 3]
    assert all(m.target_system == 1 and m.target_component == 1 and m.param1 == 1 for m in tries)
    # each retry waits RETRY_BACKOFF times longer than the try before: 0.5, 0.75, 1.125, 1.69 s
    # (a lower bound: a busy machine may only make it longer)
    assert took >= sum(0.5 * RETRY_BACKOFF ** k for k in range(4)) - 1e-6


@pytest.mark.integration
def test_command_retried_after_a_lost_first_try_is_accepted():
    def second_time_lucky(fake, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_SET_HOME and msg.confirmation >= 1:
            fake.ack(msg)

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            fake = await FakeVehicle(1, port, respond=second_time_lucky).start()
            await until(lambda: 1 in fleet.vehicles, 5, "the fake vehicle")
            result = await fleet.command(1, M.MAV_CMD_DO_SET_HOME, 1, timeout_s=0.5, retries=3)
            tries = [m.confirmation for m in fake.commands(M.MAV_CMD_DO_SET_HOME)]
            fake.close()
            return result, tries

    result, tries = run(main())
    assert result is CommandResult.ACCEPTED
    assert tries == [0, 1]


@pytest.mark.integration
def test_an_acknowledged_mode_change_that_never_shows_is_not_verified():
    def yes_but_no(fake, msg):
        if msg.get_type() == "COMMAND_LONG":
            fake.ack(msg)  # ... and its heartbeat keeps the old mode

    def honest(fake, msg):
        if msg.get_type() == "COMMAND_LONG":
            if msg.command == M.MAV_CMD_DO_SET_MODE:
                fake.mode = int(msg.param2)
            fake.ack(msg)

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            liar = await FakeVehicle(1, port, respond=yes_but_no).start()
            good = await FakeVehicle(2, port, respond=honest).start()
            await until(lambda: {1, 2} <= set(fleet.vehicles), 5, "the fake vehicles")
            results = await fleet.each([1, 2], lambda s: fleet.set_mode(s, CopterMode.GUIDED))
            assert len(liar.commands(M.MAV_CMD_DO_SET_MODE)) == 1  # acknowledged: not retried
            assert await fleet.arm(1) is CommandResult.NOT_VERIFIED
            liar.close()
            good.close()
            return results

    assert run(main()) == {1: CommandResult.NOT_VERIFIED, 2: CommandResult.ACCEPTED}


# ---------------------------------------------------------------------------- forwarding
@pytest.mark.integration
def test_forwarding_to_another_gcs_and_relaying_its_commands(tmp_path):
    """The wiring of ``run_flight(forward=...)``: vehicle traffic goes raw to the forward
    link, and what the forwarded GCS sends goes back to the vehicle links."""
    # imported here: only this test needs gcs.session (and all it imports)
    from gcs.session import _relay_back

    async def main():
        vport, fport = free_udp_port(), free_udp_port()
        tlog = TlogWriter(tmp_path / "flight.tlog")
        clock = ScaledClock(10.0)
        fleet = Fleet(clock)
        link = Link(f"udpin:127.0.0.1:{vport}", clock, fleet.on_message, tlog=tlog)
        await link.open()
        fleet.add_link(link)
        links = [link]
        fwd = Link(f"udpout:127.0.0.1:{fport}", clock, lambda _l, msg: _relay_back(links, msg))
        await fwd.open()
        fleet.listeners.append(lambda v, msg: fwd.send_raw(bytes(msg.get_msgbuf())))
        qgc = mavutil.mavlink_connection(f"udpin:127.0.0.1:{fport}", source_system=254,
                                         source_component=190)
        task = asyncio.ensure_future(fleet.run())
        try:
            with emulator(2, udp_port=vport):
                seen: set = set()
                while seen != {1, 2}:
                    hb = await asyncio.to_thread(qgc.recv_match, type="HEARTBEAT", blocking=True, timeout=5)
                    assert hb is not None, "no heartbeat forwarded"
                    assert hb.get_srcComponent() == 1 and hb.type != M.MAV_TYPE_GCS
                    seen.add(hb.get_srcSystem())
                qgc.mav.command_long_send(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                          M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)

                def answer():
                    got = {}
                    while len(got) < 2:
                        m = qgc.recv_match(type=["COMMAND_ACK", "AUTOPILOT_VERSION"], blocking=True, timeout=3)
                        if m is None:
                            break
                        if m.get_type() == "AUTOPILOT_VERSION" or m.target_system == 254:
                            got[m.get_type()] = m  # (acks to our own fleet are forwarded too)
                    return got

                got = await asyncio.to_thread(answer)
                ack = got.get("COMMAND_ACK")
                assert ack is not None, "the vehicle's COMMAND_ACK never reached the forwarded GCS"
                assert ack.get_srcSystem() == 2 and ack.target_system == 254
                assert ack.command == M.MAV_CMD_REQUEST_MESSAGE and ack.result == M.MAV_RESULT_ACCEPTED
                assert got["AUTOPILOT_VERSION"].get_srcSystem() == 2
                assert fwd.stats.frames_in >= 1 and link.stats.frames_out >= 1
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            await fleet.close()
            await fwd.close()
            qgc.close()
            tlog.close()

    run(main())
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    relayed = []
    while (m := log.recv_msg()) is not None:
        if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 254:
            relayed.append(m)
    assert [m.command for m in relayed] == [M.MAV_CMD_REQUEST_MESSAGE]  # the relayed command is on record


@pytest.mark.integration
def test_forwarding_to_a_gcs_that_connects_to_us_with_the_same_sysid():
    """``--forward udpin:...``: QGroundControl (sysid 255, like us) connects and is served."""
    from gcs.session import _relay_back

    async def main():
        vport, fport = free_udp_port(), free_udp_port()
        clock = ScaledClock(10.0)
        async with fleet_on([f"udpin:127.0.0.1:{vport}"]) as fleet:
            fwd = Link(f"udpin:127.0.0.1:{fport}", clock, lambda _l, msg: _relay_back(fleet.links, msg))
            await fwd.open()
            fleet.listeners.append(lambda v, msg: fwd.send_raw(bytes(msg.get_msgbuf())))
            qgc = mavutil.mavlink_connection(f"udpout:127.0.0.1:{fport}", source_system=255,
                                             source_component=190)
            try:
                with emulator(1, udp_port=vport) as swarm:
                    await until(lambda: 1 in fleet.vehicles, 10, "vehicle 1")
                    qgc.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
                    hb = await asyncio.to_thread(qgc.recv_match, type="HEARTBEAT", blocking=True, timeout=5)
                    assert hb is not None and hb.get_srcSystem() == 1, "nothing forwarded to the GCS"
                    qgc.mav.param_request_read_send(1, 1, b"MAV_SYSID", -1)
                    pv = await asyncio.to_thread(qgc.recv_match, type="PARAM_VALUE", blocking=True, timeout=5)
                    assert pv is not None and pv.get_srcSystem() == 1 and pv.param_value == 1
                    assert swarm.vehicles[0].counters["received"] > 0
            finally:
                await fwd.close()
                qgc.close()

    run(main())


@pytest.mark.integration
def test_stream_requests_lost_on_a_lossy_radio_are_asked_again_until_acknowledged():
    gps = M.MAVLINK_MSG_ID_GPS_RAW_INT

    def deaf_at_first(fake, msg):
        if msg.get_type() != "COMMAND_LONG":
            return
        if msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and int(msg.param1) == gps:
            fake.gps_asks = getattr(fake, "gps_asks", 0) + 1
            if fake.gps_asks <= 6:  # more than one command's every retry
                return
        fake.ack(msg)

    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={gps: 1.0}) as fleet:
            fake = await FakeVehicle(1, port, respond=deaf_at_first).start()
            await until(lambda: 1 in fleet.vehicles, 5, "the fake vehicle")
            result = await asyncio.wait_for(fleet._stream_tasks[1], 30)
            fake.close()
            return result, fake.gps_asks

    result, asks = run(main(), timeout_s=60)
    assert result == {gps: CommandResult.ACCEPTED}
    assert asks == 7
