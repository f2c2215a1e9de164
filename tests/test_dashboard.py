"""The dashboard's server, its security and its replay source, without a browser.

A short emulated flight is recorded once (3 vehicles, the root fails so a heir flies); the
replay source is built from it exactly as ``locus replay --dashboard`` builds it, and served
on real sockets; a real WebSocket client (aiohttp's) plays the page.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

import aiohttp
import numpy as np
import pytest
from support.processes import fly_short_survey

from gcs.cli import main
from gcs.dashboard.live import LiveSource, event_kind
from gcs.dashboard.replay_source import ReplaySource, contact_threshold_ppm
from gcs.dashboard.server import DashboardError, DashboardServer, is_loopback, parse_bind
from gcs.flightdata import choose_origin, local_tables, read_run_truth
from gcs.replay import heir_moves, replay_file
from missions.geo import GlobalPoint, LocalFrame


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    return fly_short_survey(tmp_path_factory.mktemp("dash") / "run")


class FakeWallClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def replay_source(tlog: Path, clock=None) -> tuple[ReplaySource, object, list, list]:
    rec, _stats = replay_file(tlog)
    truth = read_run_truth(tlog)
    frame = LocalFrame(GlobalPoint(*choose_origin(rec, truth)))
    samples, tracks = local_tables(rec, frame)
    moves, heals = heir_moves(rec)
    kw = {"clock": clock} if clock is not None else {}
    src = ReplaySource(rec, frame, samples, tracks, moves, heals, truth=truth,
                       contact_ppm=contact_threshold_ppm(truth), **kw)
    return src, rec, samples, tracks


# --------------------------------------------------------------------------- addresses


@pytest.mark.unit
def test_bind_addresses():
    assert parse_bind(None) == ("127.0.0.1", 8765)
    assert parse_bind("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_bind(":0") == ("127.0.0.1", 0)
    assert parse_bind("[::1]:8000") == ("::1", 8000)
    for bad in ("host:port", "127.0.0.1:70000"):
        with pytest.raises(DashboardError):
            parse_bind(bad)
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")


@pytest.mark.integration
def test_bad_dashboard_address_is_one_line_and_exit_2(capsys):
    assert main(["fly", "--sim", "2", "--dashboard", "nowhere:port"]) == 2
    err = capsys.readouterr().err
    assert "port 'port' is not a number" in err and "Traceback" not in err
    assert main(["replay", "missing.tlog", "--dashboard"]) == 2


@pytest.mark.unit
def test_event_kinds_of_the_flight_log():
    assert event_kind("lost: 3, 4") == "loss"
    assert event_kind("healed in 12.3 s") == "healed"
    assert event_kind("heir 4 dispatched to slot 0") == "heir"
    assert event_kind("vehicle 3 is back: rejoining") == "reinsert"
    assert event_kind("survey ended: converged") == "done"
    assert event_kind("plume contact: 431.0 ppm at vehicle 1") == "contact"
    assert event_kind("waiting for vehicles") == "info"


# --------------------------------------------------------------------------- replay source


@pytest.mark.integration
def test_replay_source_follows_the_reconstruction(flight):
    clock = FakeWallClock()
    src, rec, samples, tracks = replay_source(flight, clock)
    assert src.duration_s == pytest.approx(rec.end_s)
    assert sorted(src.static()["sysids"]) == sorted(rec.vehicles)
    # at t = 0 nothing has been sampled yet; seek to the loss of vehicle 1 plus 5 s
    loss_t = next(t for t, s in rec.losses if s == 1)
    asyncio.run(src.act("seek", {"t_s": loss_t + 5}))
    snap = src.snapshot()
    assert snap["replay"]["t_s"] == pytest.approx(loss_t + 5, abs=0.01)
    by = {v["sysid"]: v for v in snap["vehicles"]}
    assert by[1]["lost"] and by[1]["link"] == "LOST"
    assert not by[2]["lost"]
    assert len(src.samples()) == sum(1 for r in samples if r[0] <= loss_t + 5)
    # vehicle 2's position is its track interpolated at that time
    mine = np.array([(r[0], r[6], r[7]) for r in tracks if r[1] == 2])
    assert by[2]["x"] == pytest.approx(np.interp(loss_t + 5, mine[:, 0], mine[:, 1]), abs=0.01)
    assert by[2]["y"] == pytest.approx(np.interp(loss_t + 5, mine[:, 0], mine[:, 2]), abs=0.01)
    kinds = [e["kind"] for e in src.events()]
    assert "loss" in kinds and "takeoff" in kinds and "heir" in kinds
    assert "healed" not in kinds or src.events()[kinds.index("healed")]["t_s"] <= loss_t + 5
    # playing advances the replay clock by wall time x speed; rewinding starts a new generation
    gen = src.generation
    asyncio.run(src.act("speed", {"speed": 4}))
    asyncio.run(src.act("play", {}))
    clock.t += 2.5
    assert src.snapshot()["replay"]["t_s"] == pytest.approx(loss_t + 15, abs=0.01)
    assert src.generation == gen
    asyncio.run(src.act("seek", {"t_s": 1.0}))
    src.snapshot()
    assert src.generation == gen + 1 and len(src.samples()) == sum(1 for r in samples if r[0] <= 1.0)
    # the clock stops at the end of the log
    clock.t += 10_000
    snap = src.snapshot()
    assert snap["replay"]["t_s"] == pytest.approx(src.duration_s, abs=0.01) and not snap["replay"]["playing"]
    with pytest.raises(ValueError):
        asyncio.run(src.act("speed", {"speed": -1}))
    with pytest.raises(ValueError):
        asyncio.run(src.act("seek", {"t_s": "soon"}))


# --------------------------------------------------------------------------- server


async def _session(url: str, *, origin: str | None = None):
    session = aiohttp.ClientSession()
    headers = {"Origin": origin} if origin else {}
    try:
        ws = await session.ws_connect(url, headers=headers)
    except BaseException:
        await session.close()
        raise
    return session, ws


@contextlib.asynccontextmanager
async def _served(source, **server_kw):
    """A DashboardServer on loopback (port 0) and a websocket to it from its own origin:
    yields ``(base_url, session, ws)``; closes all three afterwards."""
    server = DashboardServer(source, "127.0.0.1", 0, rate_hz=20, **server_kw)
    await server.start()
    base = f"http://127.0.0.1:{server.port}"
    try:
        session, ws = await _session(f"ws://127.0.0.1:{server.port}/ws", origin=base)
        try:
            yield base, session, ws
        finally:
            await ws.close()
            await session.close()
    finally:
        await server.close()


async def _messages(ws, *, within_s: float = 30.0):
    """The server's messages, decoded, for at most ``within_s`` real seconds (the server
    pushes states at its own rate, so a wait for one kind must have an end)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + within_s
    while (left := deadline - loop.time()) > 0:
        raw = await ws.receive(timeout=min(left, 10.0))
        assert raw.type == aiohttp.WSMsgType.TEXT, f"the server closed the WebSocket: {raw!r}"
        yield json.loads(raw.data)
    raise AssertionError(f"nothing conclusive from the server in {within_s:.0f} s")


async def _recv(ws, type_: str) -> dict:
    async for msg in _messages(ws):
        if msg["type"] == type_:
            return msg
    raise AssertionError("unreachable")


@pytest.mark.integration
def test_loopback_page_acts_and_gets_increments(flight):
    src, _rec, samples, _ = replay_source(flight)

    async def go():
        server = DashboardServer(src, "127.0.0.1", 0, rate_hz=20)
        url = await server.start()
        assert not server.requires_token and "token" not in url
        session, ws = await _session(f"ws://127.0.0.1:{server.port}/ws")
        try:
            hello = await _recv(ws, "hello")
            assert hello["can_act"] and set(hello["actions"]) == {"play", "pause", "speed", "seek"}
            first = await _recv(ws, "state")
            assert first["reset"] and first["static"]["mode"] == "replay"
            await ws.send_str(json.dumps({"type": "action", "id": 7, "action": "seek", "t_s": src.duration_s}))
            # the samples arrive once each, in increments; a state pushed by the server's
            # own loop may come before or after the action's result
            got, result = len(first["samples_add"]), None
            async for msg in _messages(ws, within_s=60):
                if msg["type"] == "result":
                    result = msg
                elif msg["type"] == "state":
                    assert not msg.get("reset"), "a forward seek must not restart the increments"
                    got += len(msg["samples_add"])
                if result is not None and got >= len(samples):
                    break
            assert result is not None and result["ok"] and result["id"] == 7
            assert got == len(samples)
            await ws.send_str(json.dumps({"type": "action", "action": "warp"}))
            assert "unknown action" in (await _recv(ws, "result"))["error"]
            # the page and its assets are served from the package
            async with session.get(f"http://127.0.0.1:{server.port}/") as r:
                assert r.status == 200 and "LoCUS dashboard" in await r.text()
            async with session.get(f"http://127.0.0.1:{server.port}/static/app.js") as r:
                assert r.status == 200 and "WebSocket" in await r.text()
        finally:
            await ws.close()
            await session.close()
            await server.close()

    asyncio.run(go())


@pytest.mark.integration
def test_other_address_needs_the_token_and_viewers_are_read_only(flight):
    src, *_ = replay_source(flight)

    async def go():
        server = DashboardServer(src, "0.0.0.0", 0, rate_hz=20)
        url = await server.start()
        assert server.requires_token and url.endswith(f"?token={server.token}")
        base = f"ws://127.0.0.1:{server.port}/ws"
        try:
            for query, can_act in (("", False), ("?token=wrong", False), (f"?token={server.token}", True)):
                session, ws = await _session(base + query)
                try:
                    hello = await _recv(ws, "hello")
                    assert hello["can_act"] is can_act and hello["token_required"]
                    await ws.send_str(json.dumps({"type": "action", "action": "seek", "t_s": 5}))
                    result = await _recv(ws, "result")
                    assert result["ok"] is can_act
                    if not can_act:
                        assert "read-only" in result["error"]
                finally:
                    await ws.close()
                    await session.close()
            # a page of another web site cannot open the WebSocket
            with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
                await _session(base + f"?token={server.token}", origin="http://evil.example")
            assert exc.value.status == 403
        finally:
            await server.close()

    asyncio.run(go())


@pytest.mark.integration
def test_abort_and_kill_must_be_confirmed():
    async def go():
        async with _served(LiveSource()) as (_, _, ws):
            state = await _recv(ws, "state")
            assert state["headline"]["phase"] == "waiting for vehicles" and state["vehicles"] == []
            await ws.send_str(json.dumps({"type": "action", "action": "kill"}))
            assert (await _recv(ws, "result"))["error"] == "kill must be confirmed"
            await ws.send_str(json.dumps({"type": "action", "action": "kill", "confirm": True}))
            assert "not started" in (await _recv(ws, "result"))["error"]

    asyncio.run(go())


@pytest.mark.integration
def test_port_in_use_is_one_clear_error():
    async def go():
        first = DashboardServer(LiveSource(), "127.0.0.1", 0)
        await first.start()
        try:
            second = DashboardServer(LiveSource(), "127.0.0.1", first.port)
            second_error = None
            try:
                await second.start()
            except DashboardError as exc:
                second_error = str(exc)
            assert second_error and f"127.0.0.1:{first.port}" in second_error
        finally:
            await first.close()

    asyncio.run(go())


@pytest.mark.integration
def test_a_huge_log_shows_every_kth_reading_but_estimates_from_all(flight, monkeypatch):
    import gcs.dashboard.replay_source as rs

    monkeypatch.setattr(rs, "MAX_SAMPLES_SHOWN", 50)
    src, _rec, samples, _ = replay_source(flight)
    samples = np.asarray(samples)
    assert len(samples) > 200 and src.samples_stride == -(-len(samples) // 50)
    asyncio.run(src.act("seek", {"t_s": src.duration_s - 1}))
    snap = src.snapshot()
    shown = src.samples()
    assert 40 <= len(shown) <= 50
    upto = samples[(samples[:, 0] <= src.duration_s - 1) & np.isfinite(samples[:, [5, 6, 7]]).all(axis=1)]
    best = upto[np.argmax(upto[:, 7])]
    assert snap["estimate"]["ppm"] == pytest.approx(best[7], abs=0.01)
    assert (snap["estimate"]["x"], snap["estimate"]["y"]) == pytest.approx((best[5], best[6]), abs=0.01)


# --------------------------------------------------------------------------- DNS rebinding


class RecordingLiveSource(LiveSource):
    """The live source, its actions recorded instead of sent to a fleet."""

    def __init__(self) -> None:
        super().__init__()
        self.done: list[str] = []

    async def act(self, name: str, msg: dict) -> dict:
        self.done.append(name)
        return {"results": {}}


async def _raw_ws(port: int, headers: dict, query: str = ""):
    """A WebSocket to 127.0.0.1:port sending exactly these Host/Origin headers."""
    session = aiohttp.ClientSession()
    try:
        ws = await session.ws_connect(f"ws://127.0.0.1:{port}/ws{query}", headers=headers)
    except BaseException:
        await session.close()
        raise
    return session, ws


async def _try_pause(port: int, headers: dict, query: str = "") -> tuple[dict, dict]:
    session, ws = await _raw_ws(port, headers, query)
    try:
        hello = await _recv(ws, "hello")
        await ws.send_str(json.dumps({"type": "action", "action": "pause"}))
        return hello, await _recv(ws, "result")
    finally:
        await ws.close()
        await session.close()


@pytest.mark.integration
def test_dns_rebinding_host_gets_no_actions_on_loopback():
    """A page of evil.example re-pointed at 127.0.0.1 sends its own name as Host and Origin."""

    async def go():
        src = RecordingLiveSource()
        server = DashboardServer(src, "127.0.0.1", 0, rate_hz=20)
        await server.start()
        port = server.port
        try:
            for host in (f"evil.example:{port}", f"127.0.0.1.nip.io:{port}",
                         f"localhost.evil.example:{port}", f"127.0.0.1:{port + 1}",
                         "localhost", f"user@localhost:{port}", f"[::2]:{port}"):
                hello, result = await _try_pause(port, {"Host": host, "Origin": f"http://{host}"})
                assert hello["can_act"] is False, host
                assert "read-only" in hello["warning"] and not result["ok"], host
                assert "read-only" in result["error"], host
                # without an Origin (no browser) the Host rule holds all the same
                hello, result = await _try_pause(port, {"Host": host})
                assert hello["can_act"] is False and not result["ok"], host
            assert src.done == []
            # the names the server really answers to, with the bound port, act
            for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
                hello, result = await _try_pause(port, {"Host": host, "Origin": f"http://{host}"})
                assert hello["can_act"] and result["ok"], host
            assert src.done == ["pause"] * 4
            # the token still opens actions to a page opened under another name
            hello, result = await _try_pause(port, {"Host": f"tunnel.example:{port}",
                                                    "Origin": f"http://tunnel.example:{port}"},
                                             f"?token={server.token}")
            assert hello["can_act"] and result["ok"] and len(src.done) == 5
        finally:
            await server.close()

    asyncio.run(go())


@pytest.mark.integration
def test_origin_must_match_host_on_the_websocket():
    async def go():
        src = RecordingLiveSource()
        server = DashboardServer(src, "127.0.0.1", 0, rate_hz=20)
        await server.start()
        port = server.port
        try:
            for origin in (f"http://evil.example:{port}", "null", f"http://localhost:{port}",
                           f"http://127.0.0.1:{port + 1}", "http://127.0.0.1"):
                with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
                    await _raw_ws(port, {"Host": f"127.0.0.1:{port}", "Origin": origin})
                assert exc.value.status == 403, origin
            # a wrong Origin is refused even with the token
            with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
                await _raw_ws(port, {"Host": f"127.0.0.1:{port}", "Origin": "http://evil.example"},
                              f"?token={server.token}")
            assert exc.value.status == 403
            assert src.done == []
        finally:
            await server.close()

    asyncio.run(go())


@pytest.mark.integration
def test_a_specific_bound_address_is_a_known_name_but_needs_the_token():
    server = DashboardServer(LiveSource(), "192.168.1.10", 8000)
    assert server.known_host("192.168.1.10:8000") and server.known_host("localhost:8000")
    assert not server.known_host("192.168.1.10:8001") and not server.known_host(None)
    assert not server.known_host("evil.example:8000") and not server.known_host("::1:8000")
    assert server.requires_token
    wildcard = DashboardServer(LiveSource(), "0.0.0.0", 8000)
    assert not wildcard.known_host("0.0.0.0:8000") and wildcard.known_host("[::1]:8000")


@pytest.mark.unit
def test_a_reading_just_before_the_end_is_shown_at_the_end():
    """Times are compared unrounded: a reading 4 ms before the end of the log (or before a
    seek) is on the page then (a rounded 10.00 > 9.996 once hid it, and a page waiting for
    every reading waited forever)."""
    from types import SimpleNamespace

    vehicle = SimpleNamespace(sysid=1, modes=[], arming=[], first_s=0.0, gaps=[], statustexts=[])
    rec = SimpleNamespace(end_s=9.996, vehicles={1: vehicle}, losses=[], returns=[])
    rows = [[t, 1, 0.0, 0.0, 10.0, 1.0, 2.0, 430.0, int(t * 1000), 1] for t in (1.0, 5.0045, 9.996)]
    src = ReplaySource(rec, None, rows, np.zeros((0, 9)), [], [], clock=FakeWallClock())
    asyncio.run(src.act("seek", {"t_s": 5.0045}))
    src.snapshot()
    assert len(src.samples()) == 2
    asyncio.run(src.act("seek", {"t_s": src.duration_s}))
    src.snapshot()
    assert len(src.samples()) == 3


# ---------------------------------------------------------------------- basemap tiles
@pytest.fixture(scope="module")
def tilesets(tmp_path_factory):
    from support.dashfake import ORIGIN
    from support.tilesets import write_tilesets

    return write_tilesets(tmp_path_factory.mktemp("tiles"), ORIGIN["lat_deg"], ORIGIN["lon_deg"], zooms=(15, 16))


@pytest.mark.unit
@pytest.mark.parametrize("kind", ["folder", "mbtiles", "pmtiles"])
def test_each_tile_container_answers_xyz_addresses(tilesets, kind):
    from support.dashfake import ORIGIN
    from support.tilesets import lonlat_to_tile, png, tile_colour

    from gcs.dashboard.tiles import open_tiles

    ts = open_tiles(tilesets[kind])
    try:
        assert (ts.kind, ts.format, ts.min_zoom, ts.max_zoom) == (kind, "png", 15, 16)
        x, y = lonlat_to_tile(ORIGIN["lon_deg"], ORIGIN["lat_deg"], 16)
        assert ts.get(16, x, y) == png(tile_colour(16, x, y))  # XYZ row: MBTiles' TMS row flipped
        assert ts.get(16, x, y + 50) is None and ts.get(3, 9, 0) is None and ts.get(2, 4, 0) is None
        assert ts.info()["url"] == "/tiles/{z}/{x}/{y}" and ts.mime == "image/png"
    finally:
        ts.close()


@pytest.mark.unit
def test_unusable_tile_sets_are_one_line(tmp_path):
    from gcs.dashboard.tiles import TilesError, open_tiles

    (tmp_path / "notes.txt").write_text("hello")
    vec = tmp_path / "vector.mbtiles"
    import sqlite3

    db = sqlite3.connect(vec)
    db.execute("CREATE TABLE metadata (name TEXT, value TEXT)")
    db.execute("CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB)")
    db.execute("INSERT INTO metadata VALUES ('format', 'pbf')")
    db.execute("INSERT INTO tiles VALUES (1, 0, 0, x'1f8b')")
    db.commit()
    db.close()
    (tmp_path / "empty").mkdir()
    for path, words in [(tmp_path / "missing.mbtiles", "no such file"), (tmp_path / "notes.txt", "not an MBTiles"),
                        (vec, "vector tiles"), (tmp_path / "empty", "no z/x/y")]:
        with pytest.raises(TilesError, match=words) as err:
            open_tiles(path)
        assert "\n" not in str(err.value)


@pytest.mark.unit
def test_a_bad_tiles_option_is_exit_2_and_makes_no_run_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["fly", "--sim", "2", "--dashboard", "127.0.0.1:0", "--tiles", str(tmp_path / "nope.pmtiles"),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--tiles" in err and "no such file" in err and "Traceback" not in err and not out.exists()
    assert main(["fly", "--sim", "2", "--tiles", str(tmp_path), "--out", str(out)]) == 2
    assert "needs --dashboard" in capsys.readouterr().err and not out.exists()


@pytest.mark.integration
@pytest.mark.parametrize("kind", ["folder", "mbtiles", "pmtiles"])
def test_the_server_serves_the_tiles_and_names_them_in_its_hello(tilesets, kind):
    from support.dashfake import ORIGIN
    from support.tilesets import lonlat_to_tile, png, tile_colour

    from gcs.dashboard.tiles import open_tiles

    x, y = lonlat_to_tile(ORIGIN["lon_deg"], ORIGIN["lat_deg"], 15)

    async def go():
        async with _served(LiveSource(), tiles=open_tiles(tilesets[kind])) as (base, session, ws):
            hello = await _recv(ws, "hello")
            assert hello["tiles"]["url"] == "/tiles/{z}/{x}/{y}" and hello["tiles"]["max_zoom"] == 16
            async with session.get(f"{base}/tiles/15/{x}/{y}") as r:
                assert r.status == 200 and r.content_type == "image/png"
                assert await r.read() == png(tile_colour(15, x, y))
            async with session.get(f"{base}/tiles/15/{x}/{y + 40}") as r:
                assert r.status == 404
            async with session.get(f"{base}/tiles/15/{x}/..%2F..%2Fetc") as r:
                assert r.status == 404

    asyncio.run(go())


@pytest.mark.integration
def test_without_tiles_there_is_no_basemap():
    async def go():
        async with _served(LiveSource()) as (base, session, ws):
            assert (await _recv(ws, "hello"))["tiles"] is None
            async with session.get(f"{base}/tiles/1/0/0") as r:
                assert r.status == 404

    asyncio.run(go())


@pytest.mark.unit
def test_the_page_and_its_vendored_leaflet_are_package_data_and_load_nothing_external():
    import re as _re
    import tomllib

    from gcs.dashboard.server import STATIC

    html = (STATIC / "index.html").read_text()
    assert (STATIC / "vendor/leaflet/leaflet.js").stat().st_size > 100_000
    assert "BSD" in (STATIC / "vendor/leaflet/LICENSE").read_text()
    assets = _re.findall(r'(?:src|href)="([^"]+)"', html)
    assert assets and all(a.startswith("/static/") for a in assets), assets
    for a in assets:
        assert (STATIC / a.removeprefix("/static/")).exists()
    data = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    globs = data["tool"]["setuptools"]["package-data"]["gcs.dashboard"]
    assert "static/vendor/leaflet/*" in globs and "static/vendor/leaflet/images/*" in globs


# ---------------------------------------------------------------------- alarms
@pytest.mark.unit
def test_alarms_are_raised_once_per_condition_and_again_when_it_comes_back():
    from gcs.alarms import AlarmWatch

    w = AlarmWatch()
    ok = {"sysid": 1, "link": "CONNECTED", "battery": 80.0, "armed": True, "mode": "GUIDED", "age": 0.1}
    assert w.look(1.0, [ok]) == []
    stale = dict(ok, link="STALE", age=3.0)
    new = w.look(2.0, [stale])
    assert [a["kind"] for a in new] == ["link"] and "GCS link in trouble" in new[0]["text"]
    assert w.look(2.5, [stale]) == []  # still the same alarm
    lost = dict(ok, link="LOST", age=6.0)
    assert [a["kind"] for a in w.look(3.0, [lost])] == ["lost"]
    assert w.look(4.0, [ok]) == []
    assert [a["kind"] for a in w.look(5.0, [stale])] == ["link"]  # back: a new alarm, a new id
    assert len({a["id"] for a in w.public()}) == 3
    low = dict(ok, battery=20.0, battery_v=14.2)
    (a,) = w.look(6.0, [low])
    assert a["kind"] == "battery" and "20 %" in a["text"] and "14.2 V" in a["text"]
    assert w.look(7.0, [dict(low, armed=False, sysid=2)]) == []  # on the ground: no alarm


@pytest.mark.unit
def test_a_failsafe_is_an_alarm_and_our_own_rtl_is_not():
    from gcs.alarms import AlarmWatch

    w = AlarmWatch()
    rows = [{"sysid": s, "link": "CONNECTED", "battery": 80.0, "armed": True, "mode": "GUIDED"} for s in (1, 2)]
    w.look(1.0, rows)
    w.commanded = {2}  # the ground station sent 2 home
    rtl = [dict(r, mode="RTL") for r in rows]
    new = w.look(2.0, rtl)
    assert [(a["kind"], a["sysid"]) for a in new] == [("failsafe", 1)] and "switched to RTL" in new[0]["text"]
    texts = {2: [(0.5, "EKF3 IMU0 is using GPS"), (2.5, "Battery Failsafe")]}
    new = w.look(3.0, rtl, texts)
    assert [(a["kind"], a["sysid"]) for a in new] == [("failsafe", 2)] and "Battery Failsafe" in new[0]["text"]
    assert w.look(4.0, rtl, texts) == []  # each text once


@pytest.mark.unit
def test_the_terminal_rings_the_bell_for_an_alarm_and_says_the_swarm_was_disarmed():
    import io

    from gcs.display import Display

    class Runner:
        core = None

        def t(self):
            return 12.0

    class Source:
        runner, fleet = Runner(), None
        rows = [{"sysid": 3, "link": "LOST", "age": 5.2}]

        def vehicle_rows(self):
            return self.rows

        def headline(self):
            return {}

    out = io.StringIO()
    d = Display("plain", out)
    d.start(Source())
    d.refresh()
    d.refresh()
    d.event(13.0, "killed: disarmed 1, 2; no acknowledgement from 3 (TIMEOUT)", kind="kill", sysids=[1, 2])
    lines = out.getvalue().splitlines()
    assert lines[0] == "\a    12.0 s  ALARM  vehicle 3 lost: no heartbeat for 5.2 s"
    assert len(lines) == 2 and lines[1].startswith("\a") and "swarm disarmed by the operator" in lines[1]
    assert "1, 2; no acknowledgement from 3 (TIMEOUT)" in lines[1] and "home" not in lines[1]
    out = io.StringIO()
    d = Display("json", out)
    d.start(Source())
    d.refresh()
    doc = json.loads(out.getvalue())
    assert doc["event"] == "alarm" and doc["alarm"].startswith("vehicle 3 lost")
    assert doc["kind"] == "lost" and doc["sysid"] == 3


# ---------------------------------------------------------------------- replay: the table as live
@pytest.mark.integration
def test_replay_table_fills_role_battery_and_link_from_the_journal_and_the_log(flight):
    from gcs.dashboard.replay_source import battery_series, journal_roles
    from gcs.journal import JOURNAL_NAME

    rec, _stats = replay_file(flight)
    truth = read_run_truth(flight)
    frame = LocalFrame(GlobalPoint(*choose_origin(rec, truth)))
    samples, tracks = local_tables(rec, frame)
    moves, heals = heir_moves(rec)
    roles = journal_roles(flight.parent / JOURNAL_NAME, rec.start_unix_s, rec.time_scale)
    battery = battery_series(flight, rec.start_unix_s, rec.time_scale)
    assert roles and len(roles) >= 2  # the start's tree, and the tree after the heal
    assert sorted(battery) == [1, 2, 3] and all(b[1] is not None for rows in battery.values() for b in rows)
    src = ReplaySource(rec, frame, samples, tracks, moves, heals, truth=truth, roles=roles, battery=battery,
                       clock=FakeWallClock())
    loss_t = next(t for t, s in rec.losses if s == 1)
    for t, slots in ((loss_t - 5.0, {1, 2, 3}), (rec.end_s - 1.0, {2, 3})):
        src._set_time(t)
        snap = src.snapshot()
        # UTC on the page: the wall clock's, as the log's stamps (a sped-up flight's log
        # seconds are simulated: time_scale of them per stamp second)
        assert snap["unix_s"] == pytest.approx(rec.start_unix_s + t / rec.time_scale, abs=0.01)
        rows = {r["sysid"]: r for r in snap["vehicles"]}
        with_slot = {s for s, r in rows.items() if r["slot"] is not None}
        assert with_slot == slots, (t, rows)
        root = next(r for r in rows.values() if r["slot"] == 0)
        assert root["level"] == 0 and root["parent"] is None and root["heir"] in rows
        assert all(r["battery"] is not None and r["battery_v"] > 5.0 for r in rows.values())
        assert all(r["link"] in ("CONNECTED", "STALE", "LOST") for r in rows.values())
    assert root["sysid"] != 1  # the root was lost: its heir holds slot 0


@pytest.mark.integration
def test_replay_without_a_journal_has_no_roles_but_its_battery(flight, tmp_path):
    import shutil

    from gcs.dashboard.replay_source import battery_series, journal_roles

    lone = tmp_path / "flight.tlog"
    shutil.copy(flight, lone)
    rec, _ = replay_file(lone)
    assert journal_roles(tmp_path / "journal.jsonl", rec.start_unix_s) is None
    assert battery_series(lone, rec.start_unix_s)
