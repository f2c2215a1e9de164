"""The bridge's MAVLink link to the autopilot, chosen by URL (asyncio, no thread).

``serial:DEVICE:BAUD`` the autopilot's TELEM port wired to the Pi's UART or a USB cable
``udpin:HOST:PORT``   listen, answer the address last heard from (mavlink-router's or
                      MAVProxy's ``udpout``/``--out`` endpoint pointing at the Pi)
``udpout:HOST:PORT``  send to a fixed address and hear what comes back (mavlink-router's
                      UDP server endpoint)
``tcp:HOST:PORT``     connect to a TCP server (mavlink-router's TCP port 5760, SITL)
``tcpin:HOST:PORT``   accept one TCP client at a time

The URL is checked by :func:`locus_mavlink.urls.parse_link_url`. A stream (TCP, serial) that
closes is reopened every second, and the log says when it went and when it came back;
frames sent while it is down are dropped (a reading is worth nothing later).
"""

from __future__ import annotations

import asyncio
import logging
import socket

from locus_mavlink.urls import parse_link_url

__all__ = ["Link"]

log = logging.getLogger("co2bridge.link")

RETRY_S = 1.0


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, link: Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        if self.link.kind == "udpin":
            self.link._peer = addr
        self.link.incoming.put_nowait(data)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP refused on udpout
        pass


class Link:
    """One MAVLink link: bytes in (:attr:`incoming`), bytes out (:meth:`send`).

    Args:
        url: a link URL (see the module docstring).

    Raises:
        ValueError: the URL is not one of the forms (one line).
    """

    def __init__(self, url: str) -> None:
        self.url = url
        self.kind, self.where, self.number = parse_link_url(url)
        self.incoming: asyncio.Queue[bytes] = asyncio.Queue()
        self.datagrams = self.kind in ("udpin", "udpout")
        self.up = asyncio.Event()
        self._peer = None
        self._udp: asyncio.DatagramTransport | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._serial = None
        self.frames_out = 0

    # --- sending --------------------------------------------------------------------------

    def send(self, frame: bytes) -> None:
        """Send one frame now, or drop it when the link is down."""
        try:
            if self._udp is not None:
                if self.kind == "udpout":
                    self._udp.sendto(frame)
                elif self._peer is not None:
                    self._udp.sendto(frame, self._peer)
                else:
                    return  # udpin: nobody heard yet
            elif self._writer is not None:
                self._writer.write(frame)
            elif self._serial is not None:
                self._serial.write(frame)
            else:
                return
            self.frames_out += 1
        except (OSError, RuntimeError) as exc:
            log.debug("%s: send failed: %s", self.url, exc)
        except Exception as exc:  # pyserial's SerialException and its kin
            log.debug("%s: send failed: %s", self.url, exc)

    # --- the link's life ------------------------------------------------------------------

    async def run(self) -> None:
        """Open the link and keep it open (reopening streams) until cancelled.

        Raises:
            OSError: a UDP address cannot be bound or resolved (the user's URL is wrong).
        """
        if self.datagrams:
            await self._run_udp()
        elif self.kind == "tcp":
            await self._run_stream(self._open_tcp)
        elif self.kind == "tcpin":
            await self._run_tcpin()
        else:
            await self._run_stream(self._open_serial)

    async def _run_udp(self) -> None:
        loop = asyncio.get_running_loop()
        if self.kind == "udpin":
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), local_addr=(self.where, self.number), family=socket.AF_INET)
        else:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), remote_addr=(self.where, self.number), family=socket.AF_INET)
        self._udp = transport
        self.up.set()
        log.info("%s: open", self.url)
        try:
            await asyncio.Future()
        finally:
            transport.close()
            self._udp = None

    async def _run_stream(self, open_once) -> None:
        down_logged = False
        while True:
            try:
                reader = await open_once()
            except (OSError, ValueError) as exc:
                if not down_logged:
                    log.warning("%s: cannot open (%s); retrying every %g s", self.url, exc, RETRY_S)
                    down_logged = True
                await asyncio.sleep(RETRY_S)
                continue
            except Exception as exc:  # pyserial's SerialException
                if not down_logged:
                    log.warning("%s: cannot open (%s); retrying every %g s", self.url, exc, RETRY_S)
                    down_logged = True
                await asyncio.sleep(RETRY_S)
                continue
            log.log(logging.WARNING if down_logged else logging.INFO, "%s: open", self.url)
            down_logged = False
            self.up.set()
            try:
                await reader()
            finally:
                self.up.clear()
                self._close_stream()
            log.warning("%s: closed; reopening every %g s", self.url, RETRY_S)
            down_logged = True
            await asyncio.sleep(RETRY_S)

    async def _open_tcp(self):
        reader, writer = await asyncio.open_connection(self.where, self.number)
        self._writer = writer

        async def read() -> None:
            while True:
                data = await reader.read(4096)
                if not data:
                    return
                self.incoming.put_nowait(data)

        return read

    async def _open_serial(self):
        import serial  # pyserial

        port = serial.Serial(self.where, self.number, timeout=0, write_timeout=0)
        self._serial = port
        loop = asyncio.get_running_loop()
        gone = loop.create_future()

        def readable() -> None:
            try:
                data = port.read(4096)
            except Exception as exc:  # unplugged: SerialException / OSError
                if not gone.done():
                    gone.set_result(str(exc))
                return
            if data:
                self.incoming.put_nowait(data)

        loop.add_reader(port.fileno(), readable)

        async def read() -> None:
            try:
                await gone
            finally:
                loop.remove_reader(port.fileno())

        return read

    async def _run_tcpin(self) -> None:
        async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            if self._writer is not None:
                self._writer.close()  # the newest client wins
            self._writer = writer
            self.up.set()
            log.info("%s: client %s", self.url, writer.get_extra_info("peername"))
            try:
                while data := await reader.read(4096):
                    self.incoming.put_nowait(data)
            finally:
                if self._writer is writer:
                    self._writer = None
                    self.up.clear()
                writer.close()

        server = await asyncio.start_server(client, self.where, self.number, family=socket.AF_INET)
        async with server:
            await server.serve_forever()

    def _close_stream(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._serial is not None:
            try:
                self._serial.close()
            except (OSError, Exception):
                pass
            self._serial = None

