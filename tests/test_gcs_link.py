"""gcs.link and gcs.tlog over real sockets, TCP, a pseudo-terminal and files.

Vehicles are the built-in emulator or a scripted :class:`FakeVehicle` (a raw UDP socket and
a pymavlink codec); third-party clients are pymavlink's own ``mavutil`` connections.
"""

from __future__ import annotations

import asyncio
import os
import select
import socket
import time

import pytest
from support.fakes import FakeVehicle, M, emulator, fleet_on, run, until
from support.loopback import free_tcp_port_base, free_udp_port

from gcs.clock import ScaledClock
from gcs.fleet import CommandResult
from gcs.link import Link, LinkError, parse_link_url
from gcs.tlog import TlogWriter
from mavlink_sim import wire
from mavlink_sim.wire import CopterMode

# isort: split
from pymavlink import mavutil  # after mavlink_sim.wire: it selects MAVLink 2 at import

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


class Inbox:
    """on_message callback that keeps what a Link delivered."""

    def __init__(self):
        self.messages: list = []

    def __call__(self, link, msg) -> None:
        self.messages.append(msg)

    def of(self, mtype: str, sysid: int | None = None) -> list:
        return [m for m in self.messages
                if m.get_type() == mtype and (sysid is None or m.get_srcSystem() == sysid)]


def heartbeat(mav_type=M.MAV_TYPE_QUADROTOR):
    return M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_STANDBY, 3)


def param_request(target: int, name: str = "MAV_SYSID"):
    return M.MAVLink_param_request_read_message(target, 1, name.encode(), -1)


# ---------------------------------------------------------------------------- URLs
@pytest.mark.unit
@pytest.mark.parametrize("url, expected", [
    ("udpin:0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
    ("udpin::14550", ("udpin", "0.0.0.0", 14550)),
    ("udpout:10.0.0.2:14550", ("udpout", "10.0.0.2", 14550)),
    ("udpout::14550", ("udpout", "127.0.0.1", 14550)),
    ("tcp:localhost:5760", ("tcp", "localhost", 5760)),
    ("tcp::5770", ("tcp", "127.0.0.1", 5770)),
    ("tcpin::5760", ("tcpin", "0.0.0.0", 5760)),
    ("tcpin:127.0.0.1:65535", ("tcpin", "127.0.0.1", 65535)),
    ("serial:/dev/ttyUSB0:57600", ("serial", "/dev/ttyUSB0", 57600)),
    ("serial:/dev/serial/by-id/usb-ArduPilot_fmuv3-if00:115200",
     ("serial", "/dev/serial/by-id/usb-ArduPilot_fmuv3-if00", 115200)),
])
def test_parse_link_url_accepts_the_pymavlink_forms(url, expected):
    assert parse_link_url(url) == expected


@pytest.mark.unit
@pytest.mark.parametrize("url, says", [
    ("", "not a connection string"),
    ("14550", "not a connection string"),
    ("UDPIN:127.0.0.1:14550", "lower case"),
    ("udpin:14550", "expected udpin:HOST:PORT"),
    ("serial:/dev/ttyUSB0:fast", "is not a number"),
    ("tcp:127.0.0.1:port", "is not a number"),
    ("udpout:127.0.0.1:", "is not a number"),
    ("udpin:127.0.0.1:0", "out of range"),
    ("tcpin:127.0.0.1:65536", "out of range"),
    ("tcp:127.0.0.1:-5", "out of range"),
    ("serial::57600", "no device"),
    ("serial:/dev/ttyUSB0:0", "baud rate"),
])
def test_parse_link_url_rejects_bad_forms_in_one_line(url, says):
    with pytest.raises(LinkError) as err:
        parse_link_url(url)
    text = str(err.value)
    assert says in text and repr(url) in text and "\n" not in text
    with pytest.raises(LinkError):  # the Link refuses it at construction, before any socket
        Link(url, ScaledClock(), lambda *_: None)


@pytest.mark.integration
def test_a_port_in_use_is_a_link_error():
    async def main():
        port = free_udp_port()
        first = Link(f"udpin:127.0.0.1:{port}", ScaledClock(), lambda *_: None)
        await first.open()
        try:
            with pytest.raises(LinkError, match=f"udpin:127.0.0.1:{port}"):
                await Link(f"udpin:127.0.0.1:{port}", ScaledClock(), lambda *_: None).open()
            with pytest.raises(LinkError, match="tcp:127.0.0.1"):  # nobody listening
                await Link(f"tcp:127.0.0.1:{free_tcp_port_base()}", ScaledClock(), lambda *_: None).open()
        finally:
            await first.close()

    run(main())


# ---------------------------------------------------------------------------- UDP
@pytest.mark.integration
def test_udpin_hears_several_emulated_vehicles_on_one_socket():
    async def main():
        port = free_udp_port()
        inbox = Inbox()
        link = Link(f"udpin:127.0.0.1:{port}", ScaledClock(10), inbox)
        await link.open()
        try:
            with emulator(3, udp_port=port) as swarm:
                await until(lambda: set(link.peers) == {1, 2, 3}, 10, "heartbeats of vehicles 1-3")
                # one emulator socket: every sysid maps to the same address
                assert len(set(link.peers.values())) == 1
                assert all(m.get_srcComponent() == 1 for m in inbox.of("HEARTBEAT"))
                link.send(param_request(2), target_system=2)
                pv = await until(lambda: inbox.of("PARAM_VALUE"), 5, "PARAM_VALUE")
                assert [(m.get_srcSystem(), m.param_value) for m in pv] == [(2, 2.0)]
                assert swarm.vehicles[0].counters["received"] == 0
                assert swarm.vehicles[2].counters["received"] == 0
                assert link.stats.frames_in == len(inbox.messages) and link.stats.bad_data == 0
        finally:
            await link.close()

    run(main())


@pytest.mark.integration
def test_udpin_sends_a_targeted_message_only_to_that_peer():
    async def main():
        port = free_udp_port()
        link = Link(f"udpin:127.0.0.1:{port}", ScaledClock(), Inbox())
        await link.open()
        one = await FakeVehicle(1, port).start(beat_wall_s=None)
        two = await FakeVehicle(2, port).start(beat_wall_s=None)
        try:
            one.heartbeat()
            two.heartbeat()
            await until(lambda: set(link.peers) == {1, 2}, 5, "both fakes as peers")
            assert link.peers[1] == ("127.0.0.1", one.port) and link.peers[2] == ("127.0.0.1", two.port)
            link.send(param_request(2), target_system=2)
            await until(lambda: two.of_type("PARAM_REQUEST_READ"), 5, "the request at vehicle 2")
            link.send(heartbeat(M.MAV_TYPE_GCS))  # no target: every peer
            link.send(param_request(0), target_system=0)  # broadcast address: every peer
            await until(lambda: len(one.received) == 2 and len(two.received) == 3, 5, "broadcasts")
            assert [m.get_type() for m in one.received] == ["HEARTBEAT", "PARAM_REQUEST_READ"]
            assert one.received[1].target_system == 0
            assert all(m.get_srcSystem() == 255 and m.get_srcComponent() == 190 for m in two.received)
            # a vehicle that moves to another port is followed
            two.transport.close()
            moved = await FakeVehicle(2, port).start(beat_wall_s=None)
            moved.heartbeat()
            await until(lambda: link.peers[2] == ("127.0.0.1", moved.port), 5, "the new address")
            link.send(param_request(2), target_system=2)
            await until(lambda: moved.of_type("PARAM_REQUEST_READ"), 5, "the request at the new port")
            moved.close()
        finally:
            one.close()
            two.close()
            await link.close()

    run(main())


@pytest.mark.integration
def test_udpout_talks_to_its_fixed_address():
    async def main():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as far:
            far.bind(("127.0.0.1", 0))
            far.setblocking(False)
            inbox = Inbox()
            link = Link(f"udpout:127.0.0.1:{far.getsockname()[1]}", ScaledClock(), inbox)
            await link.open()
            try:
                link.send(heartbeat(M.MAV_TYPE_GCS), target_system=7)  # nobody known yet: still sent
                loop = asyncio.get_running_loop()
                data, addr = await asyncio.wait_for(loop.sock_recvfrom(far, 2048), 5)
                msg = wire.new_codec(0, 0).parse_buffer(data)[0]
                assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 255
                far.sendto(wire.pack(heartbeat(), wire.new_codec(7, 1)), addr)
                await until(lambda: inbox.of("HEARTBEAT", 7), 5, "the answer")
            finally:
                await link.close()

    run(main())


# ---------------------------------------------------------------------------- TCP
@pytest.mark.integration
def test_tcp_one_link_per_emulated_vehicle_like_sitl():
    async def main():
        base = free_tcp_port_base(2)
        with emulator(2, tcp_base=base) as swarm:
            async with fleet_on([f"tcp:127.0.0.1:{base}", f"tcp:127.0.0.1:{base + 10}"]) as fleet:
                a, b = fleet.links
                await until(lambda: set(fleet.vehicles) == {1, 2}, 10, "both vehicles")
                assert fleet.vehicles[1].link is a and fleet.vehicles[2].link is b
                assert set(a.peers) == {1} and set(b.peers) == {2}
                await until(lambda: all(v.has_position for v in fleet.vehicles.values()), 10, "positions")
                modes = await fleet.each([1, 2], lambda s: fleet.set_mode(s, CopterMode.GUIDED))
                assert modes == {1: CommandResult.ACCEPTED, 2: CommandResult.ACCEPTED}
                armed = await fleet.each([1, 2], fleet.arm)
                assert armed == {1: CommandResult.ACCEPTED, 2: CommandResult.ACCEPTED}
                assert all(v.armed and v.mode == CopterMode.GUIDED for v in swarm.vehicles)
                assert fleet.vehicles[1].armed and fleet.vehicles[2].mode_name == "GUIDED"
                assert await fleet.set_mode(2, CopterMode.LOITER) is CommandResult.ACCEPTED
                assert swarm.vehicles[1].mode == CopterMode.LOITER
                assert swarm.vehicles[0].mode == CopterMode.GUIDED  # the other link did not hear it

    run(main())


@pytest.mark.integration
def test_tcpin_accepts_a_pymavlink_client():
    async def main():
        port = free_tcp_port_base()
        inbox = Inbox()
        link = Link(f"tcpin:127.0.0.1:{port}", ScaledClock(), inbox)
        await link.open()
        client = None
        try:
            client = await asyncio.to_thread(mavutil.mavlink_connection, f"tcp:127.0.0.1:{port}",
                                             source_system=42, source_component=1)
            client.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                      M.MAV_STATE_STANDBY)
            await until(lambda: inbox.of("HEARTBEAT", 42), 5, "the client's heartbeat")
            assert 42 in link.peers
            link.send(heartbeat(M.MAV_TYPE_GCS), target_system=42)
            hb = await asyncio.to_thread(client.recv_match, type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb.get_srcSystem() == 255 and hb.type == M.MAV_TYPE_GCS
            # a frame split across TCP segments is reassembled
            frame = wire.pack(param_request(255, "X"), wire.new_codec(42, 1))
            client.write(frame[:5])
            await asyncio.sleep(0.05)
            client.write(frame[5:])
            await until(lambda: inbox.of("PARAM_REQUEST_READ", 42), 5, "the split frame")
            assert link.stats.bad_data == 0
        finally:
            if client is not None:
                client.close()
            await link.close()

    run(main())


# ---------------------------------------------------------------------------- serial
@pytest.mark.integration
def test_serial_over_a_pseudo_terminal(caplog):
    async def main():
        master, slave = os.openpty()
        try:
            inbox = Inbox()
            link = Link(f"serial:{os.ttyname(slave)}:57600", ScaledClock(), inbox)
            await link.open()
            try:
                vehicle = wire.new_codec(3, 1)
                os.write(master, wire.pack(heartbeat(), vehicle) + wire.pack(heartbeat(), vehicle))
                await until(lambda: len(inbox.of("HEARTBEAT", 3)) == 2, 5, "two heartbeats via the pty")
                assert link.peers == {3: "serial"}
                link.send(param_request(3), target_system=3)
                parser = wire.new_codec(0, 0)
                got: list = []
                deadline = time.monotonic() + 5
                while not got and time.monotonic() < deadline:
                    readable, _, _ = await asyncio.to_thread(select.select, [master], [], [], 0.2)
                    if readable:
                        got += parser.parse_buffer(os.read(master, 4096)) or []
                assert [m.get_type() for m in got] == ["PARAM_REQUEST_READ"]
                assert got[0].target_system == 3 and got[0].get_srcSystem() == 255
            finally:
                await link.close()
            assert link._serial_thread is not None and not link._serial_thread.is_alive()
        finally:
            os.close(master)
            os.close(slave)

    with caplog.at_level("WARNING", logger="gcs.link"):
        run(main())
    assert not caplog.records  # a normal close is not a "serial read failed"


@pytest.mark.integration
def test_serial_bad_device_is_a_link_error():
    async def main():
        link = Link("serial:/dev/no-such-radio:57600", ScaledClock(), lambda *_: None)
        with pytest.raises(LinkError, match="serial:/dev/no-such-radio:57600") as err:
            await link.open()
        assert "\n" not in str(err.value)

    run(main())


# ---------------------------------------------------------------------------- signing
@pytest.mark.integration
def test_signing_accepts_signed_frames_and_counts_the_rest(tmp_path):
    async def main():
        port = free_udp_port()
        inbox = Inbox()
        tlog = TlogWriter(tmp_path / "signed.tlog")
        link = Link(f"udpin:127.0.0.1:{port}", ScaledClock(), inbox, key=KEY, tlog=tlog)
        await link.open()
        signed = await FakeVehicle(1, port, key=KEY).start(beat_wall_s=None)
        unsigned = await FakeVehicle(2, port).start(beat_wall_s=None)
        forger = await FakeVehicle(3, port, key=OTHER_KEY).start(beat_wall_s=None)
        try:
            for _ in range(3):
                signed.heartbeat()
                unsigned.heartbeat()
                forger.heartbeat()
            unsigned.heartbeat()
            await until(lambda: link.stats.rejected_bad_signature + link.stats.rejected_unsigned >= 7
                        and len(inbox.messages) == 3, 5, "every frame judged")
            # four unsigned, three forged: each counted once, under its own reason
            assert (link.stats.rejected_unsigned, link.stats.rejected_bad_signature) == (4, 3)
            assert {m.get_srcSystem() for m in inbox.messages} == {1}
            assert set(link.peers) == {1}  # a rejected frame does not make a peer
            assert link.stats.frames_in == 3 and link.stats.bad_data == 0
            # what the link sends is signed with the key
            link.send(param_request(1), target_system=1)
            await until(lambda: signed.of_type("PARAM_REQUEST_READ"), 5, "the request at the signer")
            assert signed.received[0]._signed
        finally:
            for f in (signed, unsigned, forger):
                f.close()
            await link.close()
            tlog.close()
        assert tlog.frames == 4  # three accepted in, one out; rejected frames are not recorded

    run(main())


@pytest.mark.integration
def test_signing_on_tcpin_counts_rejections_of_every_client():
    async def main():
        port = free_tcp_port_base()
        inbox = Inbox()
        link = Link(f"tcpin:127.0.0.1:{port}", ScaledClock(), inbox, key=KEY)
        await link.open()
        clients = []
        try:
            for sysid in (5, 6):
                _r, w = await asyncio.open_connection("127.0.0.1", port)
                clients.append(w)
                w.write(wire.pack(heartbeat(), wire.new_codec(sysid, 1)))  # unsigned
                w.write(wire.pack(heartbeat(), wire.new_codec(sysid, 1, OTHER_KEY)))  # bad signature
                w.write(wire.pack(heartbeat(), wire.new_codec(sysid, 1, KEY)))  # good
                await w.drain()
            await until(lambda: len(inbox.messages) == 2, 5, "the two signed heartbeats")
            assert {m.get_srcSystem() for m in inbox.messages} == {5, 6}
            await until(lambda: link.stats.rejected_bad_signature + link.stats.rejected_unsigned >= 4,
                        5, "the rejections of both clients")
            assert link.stats.rejected_bad_signature == 2
            assert link.stats.bad_data == 0
            assert link.stats.rejected_unsigned == 2  # a bad signature is not also "unsigned"
        finally:
            for w in clients:
                w.close()
            await link.close()

    run(main())


# ---------------------------------------------------------------------------- tlog
@pytest.mark.integration
def test_tlog_records_every_frame_in_and_out(tmp_path):
    path = tmp_path / "flight.tlog"
    start = 1_700_000_000.0  # the flight clock's Unix time: not what the tlog is stamped with

    async def main():
        port = free_udp_port()
        tlog = TlogWriter(path)
        clock = ScaledClock(10.0, start_unix_s=start)
        link = Link(f"udpin:127.0.0.1:{port}", clock, Inbox(), tlog=tlog)
        await link.open()
        fake = await FakeVehicle(4, port).start(beat_wall_s=None)
        try:
            for _ in range(5):
                fake.heartbeat()
            await until(lambda: link.stats.frames_in == 5, 5, "five heartbeats")
            for _ in range(3):
                link.send(heartbeat(M.MAV_TYPE_GCS))
            relayed = wire.pack(param_request(4), wire.new_codec(254, 190))  # from a forwarded GCS
            link.send_raw(relayed, target_system=4)
            await until(lambda: len(fake.received) == 4, 5, "what the link sent")
        finally:
            fake.close()
            await link.close()
            tlog.close()
        return tlog.frames

    before = time.time()
    assert run(main()) == 9
    after = time.time()
    log = mavutil.mavlink_connection(str(path))
    msgs = []
    while (m := log.recv_msg()) is not None:
        msgs.append(m)
    assert [(m.get_type(), m.get_srcSystem()) for m in msgs] == (
        [("HEARTBEAT", 4)] * 5 + [("HEARTBEAT", 255)] * 3 + [("PARAM_REQUEST_READ", 254)])
    stamps = [m._timestamp for m in msgs]
    # the wall clock (UNIX time), as every tool stamps its tlogs, whatever the flight clock
    assert stamps == sorted(stamps) and before <= stamps[0] and stamps[-1] <= after


@pytest.mark.unit
def test_tlog_refuses_an_existing_file(tmp_path):
    path = tmp_path / "old.tlog"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        TlogWriter(path)
    assert path.read_bytes() == b"precious"


@pytest.mark.integration
def test_tlog_flushes_within_a_second(tmp_path):
    path = tmp_path / "live.tlog"
    frame = wire.pack(heartbeat(), wire.new_codec(1, 1))
    record = 8 + len(frame)
    tlog = TlogWriter(path, flush_interval_s=1.0)
    try:
        tlog.write(frame, time.time(), wall_s=time.monotonic())
        first = os.path.getsize(path)
        assert first == record  # the first frame is on disk at once
        tlog.write(frame, time.time(), wall_s=time.monotonic())
        assert os.path.getsize(path) == first  # buffered within the interval
        time.sleep(1.1)
        tlog.write(frame, time.time(), wall_s=time.monotonic())
        assert os.path.getsize(path) == 3 * record  # a second later, everything so far
    finally:
        tlog.close()
    assert os.path.getsize(path) == 3 * record
