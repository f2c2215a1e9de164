"""The dashboard's web server: the page, its assets, and a WebSocket that pushes state.

Theory of operation
-------------------
The server runs in the ground station's own asyncio loop (``locus fly --dashboard``, or
``locus replay --dashboard``), next to the fleet, on aiohttp. It serves one page and its
assets, all shipped in the package (``gcs/dashboard/static``, Leaflet vendored under
``static/vendor``: no CDN, no build step), the operator's offline map tiles when given
(``/tiles/{z}/{x}/{y}``, from :mod:`gcs.dashboard.tiles`), and one WebSocket, ``/ws``.

Every ``1 / rate_hz`` seconds it asks its *source* (:class:`~gcs.dashboard.live.LiveSource`
during a flight, :class:`~gcs.dashboard.replay_source.ReplaySource` in replay) for a
snapshot, once, and sends it to every open page. Samples and events only grow, so each
page is sent the ones it has not seen (a cursor per page); when the source rewinds (a
replay scrubbed backwards) its ``generation`` changes and the pages are sent everything
again. The page only draws what it is sent: nothing is recomputed there.

Actions (pause, resume, abort, kill; play, pause, speed and seek in replay) arrive on the
same WebSocket and are answered there with a per-vehicle result. Security:

* The server binds to loopback by default. Bound to any other address it requires the
  run's token (printed at start, in the operator's URL ``?token=...``) for actions; a page
  opened without it is a read-only viewer, and its actions are refused.
* A request whose ``Host`` is not a name this server answers to (``localhost``,
  ``127.0.0.1``, ``[::1]`` or the bound address, with the bound port) gets no actions
  without the token. That is DNS rebinding: a web site whose name the attacker re-points
  at 127.0.0.1 reaches the loopback port with its *own* name in ``Host`` and ``Origin``,
  so an ``Origin`` check alone (the two headers agree) lets it through.
* A WebSocket whose ``Origin`` is not the page's own host is refused, so another web site
  open in the operator's browser cannot drive the swarm through the loopback port. Both
  rules live in one function (:meth:`DashboardServer._access`) that any route carrying
  actions must ask; today only ``/ws`` does (the HTTP routes serve the page, its
  assets and the basemap tiles, which are the same for everyone). A tile is read from the
  tile set in the event loop: one SQLite row or a small file (about 0.05 ms), or a
  memory-mapped PMTiles range (about 0.5 ms: the reader decodes its directory each time).
* Abort and kill must carry ``confirm: true`` (the page asks the operator first).
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import secrets
import socket
from importlib import resources
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

__all__ = ["DashboardError", "DashboardServer", "is_loopback", "parse_bind"]

log = logging.getLogger("gcs.dashboard")

DEFAULT_PORT = 8765
CONFIRM_ACTIONS = frozenset({"abort", "kill"})
STATIC = Path(str(resources.files("gcs.dashboard") / "static"))


class DashboardError(Exception):
    """The dashboard cannot start (bad address, port in use): one line for the operator."""


def parse_bind(text: str | None) -> tuple[str, int]:
    """``[HOST][:PORT]`` (default 127.0.0.1:8765; port 0 picks a free one)."""
    if not text:
        return "127.0.0.1", DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(DEFAULT_PORT)
    host = host.strip("[]") or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise DashboardError(f"dashboard address {text!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise DashboardError(f"dashboard address {text!r}: port {number} is out of range")
    return host, number


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _finite(obj):
    """JSON has no NaN: floats that are not finite become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _dumps(doc: dict) -> str:
    """Compact JSON; NaN and infinities (not JSON) become null, on the slow path only."""
    try:
        return json.dumps(doc, separators=(",", ":"), default=str, allow_nan=False)
    except ValueError:
        return json.dumps(_finite(doc), separators=(",", ":"), default=str)


class _Page:
    """One open WebSocket: what it may do and what it has been sent."""

    def __init__(self, ws: web.WebSocketResponse, can_act: bool):
        self.ws = ws
        self.can_act = can_act
        self.generation = -1
        self.samples = 0
        self.events = 0


class DashboardServer:
    """Serve ``source`` on ``host:port`` (see the module docstring).

    Args:
        source: what the dashboard shows and what its actions do: ``static()``,
            ``snapshot()``, ``samples()``, ``events()``, ``generation``, ``actions`` and
            ``async act(name, message)``.
        host, port: where to listen (port 0: a free one).
        rate_hz: snapshots pushed per second.
        token: the operator token (default: a fresh random one).
        tiles: the basemap (:class:`~gcs.dashboard.tiles.TileSet`), or None for the grid.
    """

    def __init__(self, source, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 rate_hz: float = 4.0, token: str | None = None, tiles=None):
        self.source = source
        self.tiles = tiles
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self.token = token or secrets.token_urlsafe(18)
        self.requires_token = not is_loopback(host)
        self._pages: set[_Page] = set()
        self._runner: web.AppRunner | None = None
        self._pusher: asyncio.Task | None = None

    # ------------------------------------------------------------------ addresses
    @property
    def url(self) -> str:
        """The viewers' URL (read-only when a token is required)."""
        host = self.host
        if host in ("0.0.0.0", "::"):
            host = socket.gethostname()
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    @property
    def operator_url(self) -> str:
        """The operator's URL: with the token when one is required."""
        return self.url + (f"?token={self.token}" if self.requires_token else "")

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> str:
        """Listen; returns the operator's URL."""
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/favicon.ico", self._no_content)
        app.router.add_get(r"/tiles/{z:\d+}/{x:\d+}/{y:\d+}", self._tile)
        app.router.add_static("/static/", STATIC, show_index=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise DashboardError(f"dashboard cannot listen on {self.host}:{self.port}: "
                                 f"{exc.strerror or exc}") from None
        if self.port == 0:
            self.port = site._server.sockets[0].getsockname()[1]  # aiohttp has no API for it
        self._pusher = asyncio.ensure_future(self._push_loop())
        self._pusher.add_done_callback(_report_crash)  # the server outlives no task group of ours
        return self.operator_url

    async def close(self, reason: str = "the ground station has stopped") -> None:
        """Stop serving; the open pages are sent a last snapshot and told why."""
        if self._pusher is not None:
            self._pusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pusher
        with contextlib.suppress(Exception):
            await self.push_now()
        for page in list(self._pages):
            with contextlib.suppress(Exception):
                await page.ws.send_str(_dumps({"type": "bye", "text": reason}))
                await page.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
        if self.tiles is not None:
            self.tiles.close()

    async def push_now(self) -> None:
        """Send a snapshot to every page now (after an action, a seek)."""
        if self._pages:
            await self._broadcast()

    # ------------------------------------------------------------------ HTTP
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def _no_content(self, request: web.Request) -> web.StreamResponse:
        return web.Response(status=204)

    async def _tile(self, request: web.Request) -> web.StreamResponse:
        """One basemap tile (XYZ numbering); 404 when there is no tile set or no such tile."""
        if self.tiles is None:
            raise web.HTTPNotFound(text="no tile set: start with --tiles PATH")
        m = request.match_info
        data = self.tiles.get(int(m["z"]), int(m["x"]), int(m["y"]))
        if data is None:
            raise web.HTTPNotFound()
        return web.Response(body=data, content_type=self.tiles.mime,
                            headers={"Cache-Control": "max-age=3600"})

    def _known_names(self) -> set[str]:
        """The host names (lower case, IPv6 without brackets) this server answers to."""
        names = {"localhost", "127.0.0.1", "::1"}
        if self.host not in ("0.0.0.0", "::", ""):  # a wildcard is not a name anyone types
            names.add(self.host.lower().strip("[]"))
        return names

    def known_host(self, header: str | None) -> bool:
        """Whether a ``Host`` header names this server: a known name and the bound port.

        A missing port means 80 (what a browser omits). Anything unparsable is unknown.
        """
        if not header:
            return False
        try:
            parts = urlsplit("//" + header.strip())
            port = parts.port if parts.port is not None else 80
        except ValueError:
            return False
        if parts.username is not None or parts.path or parts.query or parts.fragment:
            return False
        return (parts.hostname or "") in self._known_names() and port == self.port

    def _access(self, request: web.Request) -> tuple[bool, bool, str | None]:
        """What a request may do: ``(allowed, can_act, warning)``.

        * ``allowed`` is False for a browser page of another origin (an ``Origin`` header
          whose host and port are not the request's ``Host``): it gets nothing.
        * ``can_act``: the right token, or, when no token is required (loopback), a
          ``Host`` that names this server. The token is compared in constant time.
        """
        host = request.headers.get("Host")
        origin = request.headers.get("Origin")
        if origin is not None:  # None: not a browser (a script on this machine), no cross-site risk
            try:
                netloc = urlsplit(origin).netloc.lower()
            except ValueError:
                netloc = ""
            if not netloc or netloc != (host or "").lower():  # "null" has no netloc
                return False, False, None
        given = request.query.get("token", "")
        if given and secrets.compare_digest(given, self.token):
            return True, True, None
        if given:
            return True, False, "wrong token: this page is a read-only viewer"
        if self.requires_token:
            return True, False, None
        if not self.known_host(host):
            return True, False, (f"this page was opened as {host!r}, not as an address the "
                                 f"dashboard answers to (http://127.0.0.1:{self.port}/): "
                                 "it is a read-only viewer")
        return True, True, None

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        allowed, can_act, warning = self._access(request)
        if not allowed:
            log.warning("dashboard: refused a WebSocket from origin %s", request.headers.get("Origin"))
            return web.Response(status=403, text="cross-origin WebSocket refused")
        if warning and not can_act and not request.query.get("token"):
            log.warning("dashboard: a page opened as Host %r is read-only (DNS rebinding?)",
                        request.headers.get("Host"))
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        page = _Page(ws, can_act)
        hello = {"type": "hello", "can_act": can_act, "token_required": self.requires_token,
                 "actions": sorted(self.source.actions),
                 "tiles": self.tiles.info() if self.tiles is not None else None}
        if warning:
            hello["warning"] = warning
        await ws.send_str(_dumps(hello))
        self._pages.add(page)
        await self._send_state(page, _dumps(self.source.snapshot()))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await self._on_message(page, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._pages.discard(page)
        return ws

    # ------------------------------------------------------------------ actions
    async def _on_message(self, page: _Page, text: str) -> None:
        try:
            msg = json.loads(text)
        except ValueError:
            msg = None
        if not isinstance(msg, dict):
            await page.ws.send_str(_dumps({"type": "result", "ok": False, "error": "not a JSON object"}))
            return
        if msg.get("type") != "action":
            return
        name = str(msg.get("action", ""))
        reply = {"type": "result", "id": msg.get("id"), "action": name}
        if not page.can_act:
            reply.update(ok=False, error="read-only viewer: actions need the operator's token")
        elif name not in self.source.actions:
            reply.update(ok=False, error=f"unknown action {name!r}")
        elif name in CONFIRM_ACTIONS and msg.get("confirm") is not True:
            reply.update(ok=False, error=f"{name} must be confirmed")
        else:
            try:
                result = await self.source.act(name, msg)
            except ValueError as exc:
                reply.update(ok=False, error=str(exc))
            else:
                reply.update(ok=True, **result)
        with contextlib.suppress(ConnectionError):
            await page.ws.send_str(_dumps(reply))
        if reply.get("ok"):
            await self.push_now()

    # ------------------------------------------------------------------ state
    async def _push_loop(self) -> None:
        while True:
            await asyncio.sleep(1.0 / self.rate_hz)
            if self._pages:
                try:
                    await self._broadcast()
                except Exception:  # a snapshot must never end the flight
                    log.exception("dashboard: snapshot failed")

    async def _broadcast(self) -> None:
        snap = _dumps(self.source.snapshot())  # encoded once for every page
        await asyncio.gather(*(self._send_state(p, snap) for p in list(self._pages)))

    async def _send_state(self, page: _Page, snap: str) -> None:
        """The snapshot (JSON, shared by the pages) with this page's increments."""
        gen = self.source.generation
        own: dict = {"type": "state"}
        if page.generation != gen:
            page.generation, page.samples, page.events = gen, 0, 0
            own["reset"] = True
            own["static"] = self.source.static()
        samples, events = self.source.samples(), self.source.events()
        own["samples_add"] = samples[page.samples:]
        own["events_add"] = events[page.events:]
        page.samples, page.events = len(samples), len(events)
        text = _dumps(own)[:-1] + "," + snap[1:] if snap != "{}" else _dumps(own)
        try:
            await page.ws.send_str(text)
        except (ConnectionError, RuntimeError):
            self._pages.discard(page)


def _report_crash(task: asyncio.Task) -> None:
    """The push loop died of a bug: say so at once (close() re-raises it too)."""
    if not task.cancelled() and task.exception() is not None:
        log.error("dashboard push loop failed", exc_info=task.exception())
