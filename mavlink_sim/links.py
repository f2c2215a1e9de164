"""The emulator's sockets: one shared UDP port to a GCS, or one TCP server per vehicle.

Two topologies, as users already know them:

* :class:`UdpGcsEndpoint` (``udpout:HOST:PORT``): every vehicle sends from one socket to
  one ground-station port, as vehicles behind a telemetry radio or mavlink-router do and
  as QGroundControl (14550) expects. Frames from the GCS are parsed once and offered to
  every vehicle; each vehicle keeps only what is addressed to it (or broadcast).
* :class:`TcpVehicleServer` (``--port-base P``): vehicle ``k`` listens on TCP
  ``P + 10 k``, as ArduPilot SITL instance ``k`` listens on 5760 + 10 k; any number of
  clients may connect, each with its own parser.

:class:`LinkImpairment` is the per-vehicle fault model of a link (drop, delay, duplicate,
reorder, cut), applied in both directions, seeded.

Parsing uses one pymavlink codec per stream with robust parsing: malformed bytes become
counted ``BAD_DATA`` and never raise. With a signing key the codec rejects unsigned and
badly signed frames and counts them.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import socket
from dataclasses import dataclass, field

import numpy as np

from mavlink_sim import wire

__all__ = [
    "LinkImpairment",
    "LinkStats",
    "MemoryEndpoint",
    "TcpVehicleServer",
    "UdpGcsEndpoint",
]

log = logging.getLogger("mavlink_sim.links")

_MAX_DATAGRAM = 65535
_MAX_TCP_BACKLOG_BYTES = 1 << 20


@dataclass
class LinkStats:
    """Counters of one endpoint (frames and messages, since start)."""

    frames_in: int = 0
    frames_out: int = 0
    bad_data: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0


def _new_parser(key: bytes | None) -> wire.mavlink.MAVLink:
    codec = wire.new_codec(0, 0, key)
    if key is not None:
        codec.signing.sign_outgoing = False
        codec.signing.allow_unsigned_callback = lambda _mav, _msg_id: False  # count rejects
    return codec


def _reset_parser(codec) -> None:
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = wire.mavlink.HEADER_LEN_V1 + 2
    codec.have_prefix_error = False


def parse_frames(codec, data: bytes, stats: LinkStats) -> list:
    """Decode ``data`` with ``codec``; malformed input is counted, never raised.

    Frames refused for signing are counted as such, not as bad data. ``stats`` may be
    shared by several codecs (one per TCP client), so this read's rejections are added.
    """
    unsigned0, badsig0 = wire.signing_rejections(codec)
    try:
        msgs = codec.parse_buffer(data) or []
    except Exception:  # pymavlink can still raise on pathological input
        msgs = None
    unsigned1, badsig1 = wire.signing_rejections(codec)
    stats.rejected_unsigned += unsigned1 - unsigned0
    stats.rejected_bad_signature += badsig1 - badsig0
    if msgs is None:
        stats.bad_data += 1
        _reset_parser(codec)
        return []
    rejected = (unsigned1 - unsigned0) + (badsig1 - badsig0)
    good = []
    for m in msgs:
        if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_msgId() < 0:
            if rejected > 0:  # pymavlink hands a rejected frame back as BAD_DATA
                rejected -= 1
            else:
                stats.bad_data += 1
        else:
            good.append(m)
    stats.frames_in += len(good)
    return good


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


class UdpGcsEndpoint:
    """One UDP socket that all vehicles share, talking to one GCS address."""

    def __init__(self, host: str, port: int, key: bytes | None, *, bind: tuple[str, int] = ("0.0.0.0", 0)):
        self.address = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.codec = _new_parser(key)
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
            out.extend((None, m) for m in parse_frames(self.codec, data, self.stats))
            if self.codec.buf_len():  # a frame never spans datagrams: drop a truncated tail
                self.stats.bad_data += 1
                _reset_parser(self.codec)
        return out

    def close(self) -> None:
        self.sock.close()


class _TcpClient:
    def __init__(self, sock: socket.socket, key: bytes | None):
        self.sock = sock
        self.codec = _new_parser(key)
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
        msgs = parse_frames(client.codec, data, self.stats)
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
        self.codec = _new_parser(key)

    def send(self, vehicle_index: int, frame: bytes) -> None:
        self.frames.append((vehicle_index, frame))
        self.stats.frames_out += 1

    def messages(self, clear: bool = True) -> list:
        """Decode the frames sent so far (and forget them unless ``clear`` is False)."""
        data = b"".join(f for _, f in self.frames)
        if clear:
            self.frames.clear()
        return parse_frames(self.codec, data, self.stats)

    def close(self) -> None:
        pass
