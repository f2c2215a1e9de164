"""The emulator's sockets: one shared UDP port to a GCS, or one TCP server per vehicle.

Two topologies, as users already know them:

* :class:`UdpGcsEndpoint` (``udpout:HOST:PORT``): every vehicle sends from one socket to
  one ground-station port, as vehicles behind a telemetry radio or mavlink-router do and
  as QGroundControl (14550) expects. Frames from the GCS are parsed once and offered to
  every vehicle; each vehicle keeps only what is addressed to it (or broadcast).
* :class:`TcpVehicleServer` (``--port-base P``): vehicle ``k`` listens on TCP
  ``P + 10 k``, as ArduPilot SITL instance ``k`` listens on 5760 + 10 k; any number of
  clients may connect, each with its own parser. The same server is a vehicle's
  companion-computer port (``--companion-port-base``), its wired TELEM2.

:class:`Router` is one vehicle's MAVLink routing table, as ArduPilot's
``MAVLink_routing``: it learns on which of the vehicle's links each (system, component)
was heard and says, for each message in, whether the autopilot handles it and to which
other links it is forwarded (so a companion computer on one link reaches the GCS on
another). Sans-IO: links are any hashable key.

:class:`LinkImpairment` is the per-vehicle fault model of a link (drop, delay, duplicate,
reorder, cut), applied in both directions, seeded.

Parsing uses one :class:`locus_mavlink.parser.FrameParser` per stream (the ground
station's links use the same): malformed bytes are counted and never raise. With a signing
key the parser rejects unsigned and badly signed frames and counts them.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import socket
from dataclasses import dataclass, field

import numpy as np

from locus_mavlink.parser import FrameParser, LinkStats

__all__ = [
    "LinkImpairment",
    "LinkStats",
    "MemoryEndpoint",
    "Router",
    "TcpVehicleServer",
    "UdpGcsEndpoint",
]

log = logging.getLogger("mavlink_sim.links")

_MAX_DATAGRAM = 65535
_MAX_TCP_BACKLOG_BYTES = 1 << 20


def parse_frames(parser: FrameParser, data: bytes, stats: LinkStats) -> list:
    """Decode ``data`` with ``parser``, adding what it counted to ``stats`` (which several
    parsers may share, one per TCP client); malformed input is counted, never raised."""
    msgs, counts = parser.feed(data)
    stats.add(counts)
    return msgs


@dataclass
class LinkImpairment:
    """A vehicle's link faults, both directions.

    Attributes:
        drop: probability a frame is lost (0..1).
        delay_s: fixed extra latency, simulated seconds.
        duplicate: probability a frame is delivered twice.
        reorder: probability a frame is held back (0.05-0.25 s more) so later ones pass it.
        cut_until_s: while simulated time is before this, nothing gets through.
    """

    rng: np.random.Generator
    drop: float = 0.0
    delay_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    cut_until_s: float = float("-inf")
    _queue: list = field(default_factory=list)
    _seq: itertools.count = field(default_factory=itertools.count)

    @property
    def active(self) -> bool:
        return bool(self.drop or self.delay_s or self.duplicate or self.reorder)

    def admit(self, now_s: float, item) -> list:
        """Items to deliver now; delayed ones are kept until :meth:`release`."""
        if now_s < self.cut_until_s:
            return []
        if not self.active:
            return [item]
        if self.drop and self.rng.random() < self.drop:
            return []
        copies = 2 if self.duplicate and self.rng.random() < self.duplicate else 1
        out = []
        for _ in range(copies):
            delay = self.delay_s
            if self.reorder and self.rng.random() < self.reorder:
                delay += 0.05 + 0.2 * self.rng.random()
            if delay > 0:
                heapq.heappush(self._queue, (now_s + delay, next(self._seq), item))
            else:
                out.append(item)
        return out

    def release(self, now_s: float) -> list:
        out = []
        q = self._queue
        while q and q[0][0] <= now_s:
            out.append(heapq.heappop(q)[2])
        if now_s < self.cut_until_s:
            return []
        return out

    def next_release_s(self) -> float | None:
        return self._queue[0][0] if self._queue else None


_NOT_FORWARDED = frozenset({"RADIO", "RADIO_STATUS", "ADSB_VEHICLE"})
"""Handled where they arrive, never forwarded (a radio's own status; ADS-B has its own rate)."""


class Router:
    """One vehicle's routing table: which link each (system, component) was heard on.

    The rules are ArduPilot's (``libraries/GCS_MAVLink/MAVLink_routing.cpp``, read, not
    copied):

    * every message in teaches the route (its sender's system and component -> the link it
      came on), except one claiming the autopilot's own ids (a loop-back) and system 0;
      at most ``max_routes`` routes (ArduPilot: 20), later ones are not learned;
    * HEARTBEAT is handled and forwarded to every other link of the vehicle except those on
      which its sender is known (so routes propagate even before anything is learned);
    * RADIO, RADIO_STATUS and ADSB_VEHICLE are handled and never forwarded;
    * a message without a target, or with target_system 0 (a broadcast: NAMED_VALUE_FLOAT,
      STATUSTEXT, ...), is handled and forwarded to every other link on which any route
      was learned;
    * a message for this autopilot (its system and its component) is only handled;
    * any other message with a target is forwarded to the other links on which that
      target was heard: the target component there, any component of the target system
      when the message names no component or component 0, or any component at all of a
      system that is not this vehicle's. It is handled here when it is for this system and
      any component (0 or none), or when it is for this system and went nowhere.

    Nothing is ever sent back on the link it came from.
    """

    def __init__(self, sysid: int, compid: int = 1, max_routes: int = 20):
        self.sysid = sysid
        self.compid = compid
        self.max_routes = max_routes
        self.routes: dict[tuple[int, int, object], None] = {}  # (sysid, compid, link), in order

    def learn(self, link, msg) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src == 0 or (src == self.sysid and comp == self.compid):
            return
        key = (src, comp, link)
        if key not in self.routes and len(self.routes) < self.max_routes:
            self.routes[key] = None

    def links_of(self, sysid: int, compid: int | None = None) -> set:
        """Links on which ``sysid`` (and ``compid``, if given) was heard."""
        return {lk for s, c, lk in self.routes if s == sysid and (compid is None or c == compid)}

    def route(self, link, msg, links) -> tuple[bool, list]:
        """(handle here?, links to forward to) for ``msg`` arriving on ``link``; ``links``
        are all the vehicle's links now (the HEARTBEAT's candidates), in sending order."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src == self.sysid and comp == self.compid:
            return True, []  # our own message looped back (a wiring mistake): never forwarded
        self.learn(link, msg)
        kind = msg.get_type()
        if kind in _NOT_FORWARDED:
            return True, []
        if kind == "HEARTBEAT":
            known = self.links_of(src, comp)
            return True, [lk for lk in links if lk != link and lk not in known]
        fields = msg.fieldnames
        tsys = msg.target_system if "target_system" in fields else -1
        tcomp = msg.target_component if "target_component" in fields else -1
        bcast_sys = tsys in (0, -1)
        bcast_comp = tcomp in (0, -1)
        mine = bcast_sys or tsys == self.sysid
        local = mine and (bcast_comp or tcomp == self.compid)
        if local and not bcast_sys and not bcast_comp:
            return True, []
        out: list = []
        for s, c, lk in self.routes:
            if lk == link or lk in out:
                continue
            if bcast_sys or (s == tsys and (bcast_comp or c == tcomp or not mine)):
                out.append(lk)
        if not out and mine:
            local = True
        return local, out


class UdpGcsEndpoint:
    """One UDP socket that all vehicles share, talking to one GCS address."""

    def __init__(self, host: str, port: int, key: bytes | None, *, bind: tuple[str, int] = ("0.0.0.0", 0)):
        self.address = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.parser = FrameParser(key, datagrams=True)
        self.stats = LinkStats()
        self.name = f"udpout:{host}:{port}"

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, vehicle_index: int, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.address)
            self.stats.frames_out += 1
        except OSError:  # e.g. nobody listening yet (ICMP refused): as a radio, keep going
            pass

    def receive(self) -> list[tuple[int | None, object]]:
        """(vehicle index or None for "offer to all", message) pairs read now."""
        out: list[tuple[int | None, object]] = []
        for _ in range(256):
            try:
                data, _addr = self.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            # (a frame never spans datagrams: the parser drops and counts a truncated tail)
            out.extend((None, m) for m in parse_frames(self.parser, data, self.stats))
        return out

    def close(self) -> None:
        self.sock.close()


class _TcpClient:
    def __init__(self, sock: socket.socket, key: bytes | None):
        self.sock = sock
        self.parser = FrameParser(key)
        self.pending = bytearray()


class TcpVehicleServer:
    """A TCP server for one vehicle (SITL style); each client gets all its frames."""

    def __init__(self, vehicle_index: int, host: str, port: int, key: bytes | None):
        self.vehicle_index = vehicle_index
        self.key = key
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(8)
        self.listener.setblocking(False)
        self.clients: dict[int, _TcpClient] = {}
        self.stats = LinkStats()
        self.name = f"tcp:{host}:{port}"
        self.on_drop = lambda sock: None  # the event loop unregisters the socket

    def accept(self) -> socket.socket | None:
        try:
            sock, _ = self.listener.accept()
        except (BlockingIOError, InterruptedError, OSError):
            return None
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.clients[sock.fileno()] = _TcpClient(sock, self.key)
        return sock

    def receive(self, fd: int) -> tuple[list, bool]:
        """Messages from client ``fd`` and whether it is still connected."""
        client = self.clients.get(fd)
        if client is None:
            return [], False
        try:
            data = client.sock.recv(_MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return [], True
        except OSError:
            data = b""
        if not data:
            self.drop(fd)
            return [], False
        msgs = parse_frames(client.parser, data, self.stats)
        return [(self.vehicle_index, m) for m in msgs], True

    def send(self, vehicle_index: int, frame: bytes) -> None:
        for fd, client in list(self.clients.items()):
            buf = client.pending
            buf += frame
            try:
                sent = client.sock.send(buf)
                del buf[:sent]
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                self.drop(fd)
                continue
            if len(buf) > _MAX_TCP_BACKLOG_BYTES:  # a client that stopped reading
                log.warning("%s: client not reading; disconnecting it", self.name)
                self.drop(fd)
        self.stats.frames_out += 1

    def drop(self, fd: int) -> None:
        client = self.clients.pop(fd, None)
        if client is not None:
            self.on_drop(client.sock)
            try:
                client.sock.close()
            except OSError:
                pass

    def close(self) -> None:
        for fd in list(self.clients):
            self.drop(fd)
        self.listener.close()


class MemoryEndpoint:
    """An in-process endpoint for virtual-time use: keeps every frame the vehicles send.

    ``frames`` holds (vehicle index, frame bytes); :meth:`messages` decodes them.
    """

    def __init__(self, key: bytes | None = None):
        self.frames: list[tuple[int, bytes]] = []
        self.stats = LinkStats()
        self.name = "memory"
        self.parser = FrameParser(key)

    def send(self, vehicle_index: int, frame: bytes) -> None:
        self.frames.append((vehicle_index, frame))
        self.stats.frames_out += 1

    def messages(self, clear: bool = True) -> list:
        """Decode the frames sent so far (and forget them unless ``clear`` is False)."""
        data = b"".join(f for _, f in self.frames)
        if clear:
            self.frames.clear()
        return parse_frames(self.parser, data, self.stats)

    def close(self) -> None:
        pass
