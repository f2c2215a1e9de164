"""Plumbing for the ground-station link and fleet tests (real sockets on 127.0.0.1).

Nothing here stands in for our own code. :class:`FakeVehicle` is a scripted vehicle made of
one raw UDP socket and a pymavlink codec, for the misbehaviour the emulator does not do
(never acknowledging, acknowledging without acting, claiming a taken system id).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from gcs.clock import ScaledClock
from gcs.fleet import Fleet
from gcs.link import Link
from mavlink_sim import wire
from support.loopback import running_swarm

M = wire.mavlink

__all__ = ["FakeVehicle", "M", "emulator", "fleet_on", "run", "until"]


def run(coro, timeout_s: float = 30.0):
    """Run one test coroutine on a fresh event loop, with a hard time limit."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def until(predicate: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.01):
    """Poll ``predicate`` (wall time) without blocking the loop; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(poll_s)


def emulator(vehicles: int = 1, *, speedup: float = 10.0, udp_port: int | None = None,
             tcp_base: int | None = None, **config):
    """The built-in emulator running in its thread for the duration."""
    return running_swarm(vehicles=vehicles, speedup=speedup, udp_gcs_port=udp_port,
                         tcp_port_base=tcp_base, **config)


@contextlib.asynccontextmanager
async def fleet_on(urls: list[str], *, speedup: float = 10.0, **fleet_kw):
    """A running Fleet (heartbeat + watchdog) over Links opened on ``urls``."""
    clock = ScaledClock(speedup)
    fleet = Fleet(clock, **fleet_kw)
    for url in urls:
        link = Link(url, clock, fleet.on_message)
        await link.open()
        fleet.add_link(link)
    task = asyncio.ensure_future(fleet.run())
    try:
        yield fleet
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await fleet.close()


class FakeVehicle(asyncio.DatagramProtocol):
    """A scripted vehicle on its own UDP port, talking to a ground station at ``gcs_port``.

    Args:
        respond: called with (fake, message) for every message it receives; default: no
            answer at all.
    """

    def __init__(self, sysid: int, gcs_port: int, *, component: int = wire.COMPONENT_AUTOPILOT,
                 key: bytes | None = None, respond: Callable | None = None,
                 mav_type: int = M.MAV_TYPE_QUADROTOR, autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA):
        self.sysid = sysid
        self.gcs = ("127.0.0.1", gcs_port)
        self.codec = wire.new_codec(sysid, component, key)
        self.parser = wire.new_codec(0, 0, key)
        self.respond = respond
        self.mav_type, self.autopilot = mav_type, autopilot
        self.mode = 0
        self.armed = False
        self.received: list = []
        self.transport: asyncio.DatagramTransport | None = None
        self._beat: asyncio.Task | None = None

    async def start(self, beat_wall_s: float | None = 0.05) -> FakeVehicle:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        if beat_wall_s is not None:
            self._beat = asyncio.ensure_future(self._beat_loop(beat_wall_s))
        return self

    @property
    def port(self) -> int:
        return self.transport.get_extra_info("sockname")[1]

    def datagram_received(self, data: bytes, addr) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                continue
            self.received.append(m)
            if self.respond is not None:
                self.respond(self, m)

    def send(self, msg) -> None:
        self.transport.sendto(wire.pack(msg, self.codec), self.gcs)

    def heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(M.MAVLink_heartbeat_message(self.mav_type, self.autopilot, base, self.mode,
                                              M.MAV_STATE_STANDBY, 3))

    def ack(self, cmd_msg, result: int = M.MAV_RESULT_ACCEPTED) -> None:
        self.send(M.MAVLink_command_ack_message(cmd_msg.command, result, 0, 0, cmd_msg.get_srcSystem(),
                                                cmd_msg.get_srcComponent()))

    def of_type(self, mtype: str) -> list:
        return [m for m in self.received if m.get_type() == mtype]

    def commands(self, command: int) -> list:
        return [m for m in self.of_type("COMMAND_LONG") if m.command == command]

    async def _beat_loop(self, period_s: float) -> None:
        while True:
            self.heartbeat()
            await asyncio.sleep(period_s)

    def close(self) -> None:
        if self._beat is not None:
            self._beat.cancel()
        if self.transport is not None:
            self.transport.close()
