"""MAVLink links chosen by connection string, as pymavlink, MAVProxy and MAVSDK users type
them (every form of :mod:`locus_mavlink.urls`; these are the canonical ones):

``udpin:HOST:PORT``  listen; many vehicles on one socket, told apart by sysid (replies go to
                     the address each vehicle last sent from)
``udpout:HOST:PORT`` send to a fixed address (and hear what comes back)
``udpbcast:HOST:PORT`` send to a broadcast address until a vehicle answers, then to it
``tcp:HOST:PORT``    connect to a TCP server (ArduPilot SITL: 5760 + 10 k)
``tcpin:HOST:PORT``  accept TCP clients
``serial:DEVICE:BAUD`` a telemetry radio or USB autopilot (pyserial, in a reader thread)

A :class:`Link` is one transport plus its MAVLink 2 codec (sysid 255, component 190,
optional signing) and the recorder: every frame in and out goes to the ``.tlog``, stamped
with the wall clock (UNIX time, also in a flight at speed-up, as every other tool stamps
it). Incoming frames that fail signing are rejected and counted (``stats``), so a forged
heartbeat cannot keep a lost vehicle alive; they are not recorded. All callbacks run on the
asyncio loop.
"""

from __future__ import annotations

import asyncio
import logging
import select
import socket
import threading
import time
from collections.abc import Callable

from gcs.clock import Clock
from gcs.tlog import TlogWriter
from locus_mavlink.codec import GCS_COMPONENT, GCS_SYSID, new_codec, pack
from locus_mavlink.parser import FrameParser, LinkStats
from locus_mavlink.urls import LINK_KINDS
from locus_mavlink.urls import parse_link_url as _parse_link_url

__all__ = ["Link", "LinkError", "LinkStats", "parse_link_url"]

log = logging.getLogger("gcs.link")

KINDS = LINK_KINDS
_UDP = ("udpin", "udpout", "udpbcast")
UDP_RECEIVE_BUFFER_BYTES = 4 << 20  # asked for; Linux caps it at net.core.rmem_max


class LinkError(ValueError):
    """A link URL that cannot be used (bad form, or the port/device cannot be opened)."""


def parse_link_url(url: str, *, baud: int | None = None, outbound: bool = False) -> tuple[str, str, int]:
    """A connection string to (canonical kind, host or device, port or baud)
    (:func:`locus_mavlink.urls.parse_link_url`; ``outbound`` for outputs such as ``--forward``,
    where ``udp:HOST:PORT`` sends as MAVProxy's ``--out`` does).

    Raises:
        LinkError: not one of the accepted forms (one line that lists them).
    """
    try:
        return _parse_link_url(url, baud=baud, outbound=outbound)
    except ValueError as exc:
        raise LinkError(str(exc)) from None


MessageHandler = Callable[["Link", object], None]


class Link:
    """One MAVLink link of the ground station.

    Args:
        url: where (see the module docstring).
        clock: the ground station's clock (the tlog is stamped with the wall clock).
        on_message: called with (link, message) for every accepted incoming message.
        tlog: recorder shared by all links, or None.
        key: MAVLink 2 signing key, or None.
        sysid, component: the ground station's identity (255, 190).
        outbound: an output link (``--forward``): ``udp:HOST:PORT`` and ``HOST:PORT`` send.
    """

    def __init__(self, url: str, clock: Clock, on_message: MessageHandler, *,
                 tlog: TlogWriter | None = None, key: bytes | None = None,
                 sysid: int = GCS_SYSID, component: int = GCS_COMPONENT, outbound: bool = False):
        self.url = url
        self.kind, self.where, self.number = parse_link_url(url, outbound=outbound)
        self.clock = clock
        self.on_message = on_message
        self.tlog = tlog
        self.codec = new_codec(sysid, component, key)  # packs (and signs) what we send
        self.key = key
        self.stats = LinkStats()
        self.peers: dict[int, object] = {}  # sysid -> peer (udp address or tcp writer)
        self._udp: asyncio.DatagramTransport | None = None
        self._udp_target: tuple[str, int] | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self._server: asyncio.base_events.Server | None = None
        self._tasks: list[asyncio.Task] = []
        self._serial = None
        self._serial_thread: threading.Thread | None = None
        self._closed = False
        self._parsers: dict[object, object] = {}

    # ------------------------------------------------------------------ opening
    async def open(self) -> None:
        """Open the transport. Raises LinkError when it cannot be opened."""
        loop = asyncio.get_running_loop()
        try:
            if self.kind in _UDP:
                local = (self.where, self.number) if self.kind == "udpin" else ("0.0.0.0", 0)
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.kind == "udpbcast":
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
                # A whole swarm's streams can arrive in one burst (hundreds of datagrams);
                # the default buffer (~200 KB) drops its tail whenever the loop is busy.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
                try:
                    sock.bind(local)
                except OSError:
                    sock.close()
                    raise
                self._udp, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self), sock=sock)
                if self.kind in ("udpout", "udpbcast"):
                    self._udp_target = (self.where, self.number)
            elif self.kind == "tcp":
                reader, writer = await asyncio.wait_for(
                    asyncio.open_connection(self.where, self.number), timeout=10)
                self._add_stream(reader, writer)
            elif self.kind == "tcpin":
                self._server = await asyncio.start_server(self._add_stream, self.where, self.number)
            elif self.kind == "serial":
                self._open_serial(loop)
        except (TimeoutError, OSError) as exc:
            raise LinkError(f"{self.url}: {exc}") from None

    def _add_stream(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        self._tasks.append(asyncio.ensure_future(self._read_stream(reader, writer)))

    async def _read_stream(self, reader, writer) -> None:
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                self._on_bytes(data, writer)
        except (OSError, asyncio.CancelledError):
            pass
        finally:
            if writer in self._writers:
                self._writers.remove(writer)
            writer.close()

    def _open_serial(self, loop: asyncio.AbstractEventLoop) -> None:
        import serial  # pyserial: imported only for serial links

        try:
            self._serial = serial.Serial(self.where, self.number, timeout=0.1)
        except (serial.SerialException, ValueError) as exc:
            raise OSError(str(exc)) from None

        def reader() -> None:
            while not self._closed:
                try:
                    data = self._serial.read(4096)
                except Exception:  # device gone: stop reading, the vehicle will go LOST
                    if not self._closed:  # (not when close() pulled the port away)
                        log.warning("%s: serial read failed; link down", self.url)
                    return
                if data and not self._closed:
                    try:
                        loop.call_soon_threadsafe(self._on_bytes, data, "serial")
                    except RuntimeError:  # the loop is gone
                        return

        self._serial_thread = threading.Thread(target=reader, name=f"serial {self.where}", daemon=True)
        self._serial_thread.start()

    # ------------------------------------------------------------------ receiving
    def _parser_for(self, peer) -> FrameParser:
        # Streams (TCP, serial) keep partial frames between reads; datagrams do not.
        key = "datagrams" if self.kind in _UDP else peer
        p = self._parsers.get(key)
        if p is None:
            p = self._parsers[key] = FrameParser(self.key, datagrams=key == "datagrams")
        return p

    def _on_bytes(self, data: bytes, peer) -> None:
        parser = self._parser_for(peer)
        msgs, counts = parser.feed(data)
        if self.kind == "udpbcast" and msgs and self._udp_target == (self.where, self.number):
            # As mavutil's udpbcast: once a vehicle answers, talk to it rather than to everyone.
            self._udp_target = peer
        self.stats.add(counts)
        if self.key is not None and msgs:
            # As one pymavlink codec that sends and receives does: our signing timestamp
            # never lags the newest one we accepted (a vehicle refuses stamps > 60 s old).
            signing = self.codec.signing
            signing.timestamp = max(signing.timestamp, parser.signing.timestamp)
        for m in msgs:
            # Every sender is a peer, even one with our own sysid: a GCS we forward to over
            # udpin (QGroundControl is 255 too) is only reachable at the address it sent from.
            self.peers[m.get_srcSystem()] = peer
            if self.tlog is not None:  # stamped with the wall clock, as MAVProxy and QGC stamp theirs
                self.tlog.write(bytes(m.get_msgbuf()), time.time(), wall_s=time.monotonic())
            try:
                self.on_message(self, m)
            except Exception:  # a handler bug must not kill the link
                log.exception("%s: error handling %s", self.url, m.get_type())

    def has_unread_input(self) -> bool:
        """Bytes have reached this link's sockets that the loop has not read yet.

        The link watchdog asks before it declares a vehicle STALE or LOST: after the ground
        station itself was stalled (a busy machine), the heartbeat it is missing may be
        waiting in a socket buffer."""
        if self._closed:
            return False
        socks = []
        if self._udp is not None:
            socks.append(self._udp.get_extra_info("socket"))
        for w in self._writers:
            socks.append(w.get_extra_info("socket"))
        fds = [s.fileno() for s in socks if s is not None and s.fileno() >= 0]
        if self._serial is not None:
            try:
                if self._serial.in_waiting:
                    return True
            except (OSError, ValueError, AttributeError):
                pass
        if not fds:
            return False
        try:
            readable, _, _ = select.select(fds, [], [], 0)
        except (OSError, ValueError):
            return False
        return bool(readable)

    # ------------------------------------------------------------------ sending
    def send(self, msg, target_system: int | None = None) -> None:
        """Pack and send ``msg``: to the peer of ``target_system``, or to every peer."""
        if self._closed:
            return
        self.send_raw(pack(msg, self.codec), target_system)

    def send_raw(self, frame: bytes, target_system: int | None = None) -> None:
        """Send an already packed frame as it is (forwarding); recorded like any frame out, so
        the tlog also holds what a forwarded GCS told the vehicles."""
        if self._closed:
            return
        if self.tlog is not None:
            self.tlog.write(frame, time.time(), wall_s=time.monotonic())
        self.stats.frames_out += 1
        if self.kind in _UDP:
            if self._udp is None:
                return
            if self._udp_target is not None:
                self._udp.sendto(frame, self._udp_target)
                return
            if target_system is not None and target_system in self.peers:
                self._udp.sendto(frame, self.peers[target_system])
            else:
                for addr in set(self.peers.values()):
                    self._udp.sendto(frame, addr)
        elif self.kind == "serial":
            if self._serial is not None:
                try:
                    self._serial.write(frame)
                except Exception:
                    log.warning("%s: serial write failed", self.url)
        else:
            writers = self._writers
            if target_system is not None and self.peers.get(target_system) in writers:
                writers = [self.peers[target_system]]
            for w in list(writers):
                try:
                    w.write(frame)
                except (OSError, RuntimeError):
                    pass

    async def close(self) -> None:
        self._closed = True
        for t in self._tasks:
            t.cancel()
        for w in self._writers:
            w.close()
        if self._server is not None:
            self._server.close()
        if self._udp is not None:
            self._udp.close()
        if self._serial is not None:
            if self._serial_thread is not None:  # let the reader stop before the port goes
                self._serial.cancel_read()
                await asyncio.to_thread(self._serial_thread.join, 1.0)
            self._serial.close()
        if self._tasks:
            await asyncio.gather(*self._tasks, return_exceptions=True)


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: Link):
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        self.link._on_bytes(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.
        log.debug("%s: %s", self.link.url, exc)
