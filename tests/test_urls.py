"""Connection strings (locus_mavlink.urls): every form of the user guide's table parses to
the transport it names, and opens that transport over a real socket or pseudo-terminal."""

from __future__ import annotations

import asyncio
import os
import select
import socket
import time

import pytest
from support.fakes import M, run, until
from support.loopback import free_tcp_port_base, free_udp_port

from gcs.clock import ScaledClock
from gcs.link import Link
from locus_mavlink.urls import ACCEPTED_FORMS, DEFAULT_BAUD, canonical_url, parse_connection
from mavlink_sim import wire


def heartbeat(mav_type=M.MAV_TYPE_QUADROTOR):
    return M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, M.MAV_STATE_STANDBY, 3)


def vehicle_frame(sysid: int = 7) -> bytes:
    return wire.pack(heartbeat(), wire.new_codec(sysid, 1))


class Inbox:
    def __init__(self):
        self.messages: list = []

    def __call__(self, link, msg) -> None:
        self.messages.append(msg)

    def heartbeats(self, sysid: int) -> list:
        return [m for m in self.messages if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid]


# ------------------------------------------------------------------------ parsing (unit)
FORMS = [  # (typed, outbound, canonical)
    ("udp:127.0.0.1:14550", False, "udpin:127.0.0.1:14550"),        # mavutil: udp: listens
    ("udp:127.0.0.1:14550", True, "udpout:127.0.0.1:14550"),        # MAVProxy --out: sends
    ("127.0.0.1:14550", False, "udpin:127.0.0.1:14550"),
    ("localhost:14550", True, "udpout:localhost:14550"),
    ("udpin:0.0.0.0:14550", False, "udpin:0.0.0.0:14550"),
    ("udpin::14550", False, "udpin:0.0.0.0:14550"),
    ("udpout:10.0.0.2:14550", False, "udpout:10.0.0.2:14550"),
    ("udpout::14550", False, "udpout:127.0.0.1:14550"),
    ("udpbcast:192.168.1.255:14550", False, "udpbcast:192.168.1.255:14550"),
    ("tcp:localhost:5760", False, "tcp:localhost:5760"),
    ("tcp::5770", False, "tcp:127.0.0.1:5770"),
    ("tcpin::5760", False, "tcpin:0.0.0.0:5760"),
    ("/dev/ttyUSB0", False, f"serial:/dev/ttyUSB0:{DEFAULT_BAUD}"),
    ("/dev/ttyUSB0,115200", False, "serial:/dev/ttyUSB0:115200"),
    ("COM3", False, f"serial:COM3:{DEFAULT_BAUD}"),
    ("COM3,57600", False, "serial:COM3:57600"),
    ("serial:/dev/ttyUSB0:57600", False, "serial:/dev/ttyUSB0:57600"),
    ("serial:COM3:57600", False, "serial:COM3:57600"),
    ("udp://:14540", False, "udpin:0.0.0.0:14540"),                 # MAVSDK 1.x: listen
    ("udp://:14540", True, "udpin:0.0.0.0:14540"),                  # (always, unlike udp:)
    ("udpin://0.0.0.0:14550", False, "udpin:0.0.0.0:14550"),        # MAVSDK 2.x
    ("udpout://10.0.0.2:14550", False, "udpout:10.0.0.2:14550"),
    ("tcp://127.0.0.1:5760", False, "tcp:127.0.0.1:5760"),
    ("tcpout://127.0.0.1:5760", False, "tcp:127.0.0.1:5760"),
    ("tcpin://:5760", False, "tcpin:0.0.0.0:5760"),
    ("serial:///dev/ttyUSB0:57600", False, "serial:/dev/ttyUSB0:57600"),
    ("serial:///dev/ttyUSB0", False, f"serial:/dev/ttyUSB0:{DEFAULT_BAUD}"),
    ("serial://COM3:57600", False, "serial:COM3:57600"),
]


@pytest.mark.unit
@pytest.mark.parametrize("typed, outbound, canonical", FORMS)
def test_every_form_of_the_table_has_its_canonical_link(typed, outbound, canonical):
    assert canonical_url(typed, outbound=outbound) == canonical
    assert parse_connection(canonical_url(typed, outbound=outbound)).url == canonical  # stable


@pytest.mark.unit
def test_baud_comes_from_the_string_or_the_option_never_both_differently():
    assert parse_connection("/dev/ttyUSB0", baud=921600).number == 921600
    assert parse_connection("/dev/ttyUSB0,921600", baud=921600).number == 921600
    with pytest.raises(ValueError, match="names 57600 baud but --baud is 115200"):
        parse_connection("/dev/ttyUSB0,57600", baud=115200)


@pytest.mark.unit
@pytest.mark.parametrize("typed, says", [
    ("", "not a connection string"),
    ("14550", "not a connection string"),
    ("radio", "not a connection string"),
    ("http://127.0.0.1:14550", "unknown scheme http://"),
    ("UDPIN:127.0.0.1:14550", "write udpin: in lower case"),
    ("udpin:14550", "expected udpin:HOST:PORT"),
    ("udpin:127.0.0.1:0", "out of range"),
    ("tcp://127.0.0.1:65536", "out of range"),
    ("udpout:127.0.0.1: 14550", "' 14550' is not a number"),
    ("udpin:host name:14550", "'host name' is not a host"),
    ("serial::57600", "no device"),
    ("serial:ttyUSB0:57600", "is not a device path"),
    ("/dev/ttyUSB0,fast", "'fast' is not a number"),
    ("/dev/ttyUSB0,0", "baud rate must be > 0"),
    ("udpbcast://1.2.3.4:5", "not a MAVSDK form"),
])
def test_a_malformed_string_is_one_line_listing_the_accepted_forms(typed, says):
    with pytest.raises(ValueError) as err:
        parse_connection(typed)
    text = str(err.value)
    assert says in text and repr(typed) in text and "\n" not in text
    assert text.endswith(ACCEPTED_FORMS)


# ------------------------------------------------------------------- real sockets
async def _send_to(port: int, frame: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(frame, ("127.0.0.1", port))


@pytest.mark.integration
@pytest.mark.parametrize("form", ["udp:127.0.0.1:{p}", "{host}:{p}", "udpin:127.0.0.1:{p}",
                                  "udpin::{p}", "udp://:{p}", "udpin://0.0.0.0:{p}"])
def test_listening_udp_forms_hear_a_vehicle(form):
    async def main():
        port = free_udp_port()
        inbox = Inbox()
        link = Link(form.format(p=port, host="127.0.0.1"), ScaledClock(), inbox)
        assert link.kind == "udpin"
        await link.open()
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
                vehicle.bind(("127.0.0.1", 0))
                vehicle.sendto(vehicle_frame(7), ("127.0.0.1", port))
                await until(lambda: inbox.heartbeats(7), 5, "the vehicle's heartbeat")
                link.send(heartbeat(M.MAV_TYPE_GCS), target_system=7)  # the reply reaches it
                vehicle.settimeout(5)
                data, _ = vehicle.recvfrom(2048)
                assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
        finally:
            await link.close()

    run(main())


@pytest.mark.integration
@pytest.mark.parametrize("form, outbound", [("udpout:127.0.0.1:{p}", False), ("udpout://127.0.0.1:{p}", False),
                                            ("udp:127.0.0.1:{p}", True), ("127.0.0.1:{p}", True)])
def test_sending_udp_forms_reach_their_address(form, outbound):
    async def main():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as far:
            far.bind(("127.0.0.1", 0))
            inbox = Inbox()
            link = Link(form.format(p=far.getsockname()[1]), ScaledClock(), inbox, outbound=outbound)
            assert link.kind == "udpout"
            await link.open()
            try:
                link.send(heartbeat(M.MAV_TYPE_GCS))
                far.settimeout(5)
                data, addr = await asyncio.to_thread(far.recvfrom, 2048)
                assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
                far.sendto(vehicle_frame(9), addr)
                await until(lambda: inbox.heartbeats(9), 5, "the answer")
            finally:
                await link.close()

    run(main())


@pytest.mark.integration
def test_udpbcast_broadcasts_then_talks_to_the_vehicle_that_answered():
    async def main():
        port = free_udp_port()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle:
            vehicle.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            vehicle.bind(("0.0.0.0", port))
            vehicle.settimeout(5)
            inbox = Inbox()
            link = Link(f"udpbcast:127.255.255.255:{port}", ScaledClock(), inbox)
            await link.open()
            try:
                link.send(heartbeat(M.MAV_TYPE_GCS))
                data, gcs_addr = await asyncio.to_thread(vehicle.recvfrom, 2048)
                assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as answer:
                    answer.bind(("127.0.0.1", 0))
                    answer.settimeout(5)
                    answer.sendto(vehicle_frame(4), ("127.0.0.1", gcs_addr[1]))
                    await until(lambda: inbox.heartbeats(4), 5, "the vehicle's answer")
                    link.send(heartbeat(M.MAV_TYPE_GCS))  # now to the vehicle, not the broadcast
                    data, _ = await asyncio.to_thread(answer.recvfrom, 2048)
                    assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
            finally:
                await link.close()

    run(main())


@pytest.mark.integration
@pytest.mark.parametrize("form", ["tcp:127.0.0.1:{p}", "tcp::{p}", "tcp://127.0.0.1:{p}",
                                  "tcpout://127.0.0.1:{p}"])
def test_connecting_tcp_forms_reach_a_server(form):
    async def main():
        port = free_tcp_port_base()
        got: asyncio.Queue = asyncio.Queue()

        async def serve(reader, writer):
            writer.write(vehicle_frame(5))
            await writer.drain()
            await got.put(await reader.read(2048))
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", port)
        inbox = Inbox()
        link = Link(form.format(p=port), ScaledClock(), inbox)
        assert link.kind == "tcp"
        try:
            await link.open()
            await until(lambda: inbox.heartbeats(5), 5, "the server's heartbeat")
            link.send(heartbeat(M.MAV_TYPE_GCS))
            data = await asyncio.wait_for(got.get(), 5)
            assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
        finally:
            await link.close()
            server.close()

    run(main())


@pytest.mark.integration
@pytest.mark.parametrize("form", ["tcpin:127.0.0.1:{p}", "tcpin::{p}", "tcpin://127.0.0.1:{p}",
                                  "tcpin://:{p}"])
def test_listening_tcp_forms_accept_a_client(form):
    async def main():
        port = free_tcp_port_base()
        inbox = Inbox()
        link = Link(form.format(p=port), ScaledClock(), inbox)
        assert link.kind == "tcpin"
        await link.open()
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(vehicle_frame(6))
            await writer.drain()
            await until(lambda: inbox.heartbeats(6), 5, "the client's heartbeat")
            link.send(heartbeat(M.MAV_TYPE_GCS), target_system=6)
            data = await asyncio.wait_for(reader.read(2048), 5)
            assert wire.new_codec(0, 0).parse_buffer(data)[0].get_srcSystem() == 255
            writer.close()
        finally:
            await link.close()

    run(main())


@pytest.mark.integration
@pytest.mark.parametrize("form, baud", [("{dev}", None), ("{dev}", 115200), ("{dev},57600", None),
                                        ("serial:{dev}:57600", None), ("serial://{dev}:57600", None),
                                        ("serial://{dev}", 38400)])
def test_serial_forms_over_a_pseudo_terminal(form, baud):
    async def main():
        master, slave = os.openpty()
        try:
            url = canonical_url(form.format(dev=os.ttyname(slave)), baud=baud)
            assert url.endswith(f":{baud or 57600}")
            inbox = Inbox()
            link = Link(url, ScaledClock(), inbox)
            await link.open()
            try:
                os.write(master, vehicle_frame(3))
                await until(lambda: inbox.heartbeats(3), 5, "the heartbeat via the pty")
                link.send(heartbeat(M.MAV_TYPE_GCS))
                parser = wire.new_codec(0, 0)
                got: list = []
                deadline = time.monotonic() + 5
                while not got and time.monotonic() < deadline:
                    readable, _, _ = await asyncio.to_thread(select.select, [master], [], [], 0.2)
                    if readable:
                        got += parser.parse_buffer(os.read(master, 4096)) or []
                assert [m.get_srcSystem() for m in got] == [255]
            finally:
                await link.close()
        finally:
            os.close(master)
            os.close(slave)

    run(main())


# ------------------------------------------------------------------- the command line
@pytest.mark.integration
@pytest.mark.parametrize("args, flag", [
    (["--connect", "radio"], "--connect"),
    (["--connect", "udpin://0.0.0.0:14550", "--connect", "udp:127.0.0.1:0"], "--connect"),
    (["--connect", "udp:127.0.0.1:14550", "--forward", "qgc:14550x"], "--forward"),
    (["--connect", "/dev/ttyUSB0,57600", "--baud", "115200"], "--connect"),
])
def test_fly_refuses_a_malformed_connection_string_in_one_line_and_makes_no_run_folder(tmp_path, args, flag):
    import subprocess
    import sys
    from pathlib import Path

    locus = Path(sys.executable).with_name("locus")
    proc = subprocess.run([str(locus), "fly", *args], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith(f"locus fly: error: {flag} ")
    if "baud" not in lines[0]:
        assert lines[0].endswith(ACCEPTED_FORMS)
    assert list(tmp_path.iterdir()) == []  # no runs/ folder
