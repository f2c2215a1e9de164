"""The operator's console in Chromium, on a stand-in source: basemap, legend, alarms,
pre-flight and Go, the vehicle table, the mission clock.

The pages are served by the real :class:`~gcs.dashboard.server.DashboardServer` (real
sockets, real WebSocket) from :class:`support.dashfake.FakeConsole`, which answers the
source protocol as the live source does (the pre-flight snapshots included: their producer
is ``gcs.dashboard.live``). The whole-flight browser tests are in test_dashboard_browser.py.
Skipped without Chromium and Playwright, as those are (unless ``LOCUS_REQUIRE_BROWSER=1``).
"""

from __future__ import annotations

import asyncio
import datetime
import os
import shutil
import threading
from pathlib import Path

import pytest
from support.browser import AUTOPLAY, chromium, expect, marks
from support.dashfake import ORIGIN, FakeConsole
from support.tilesets import tile_colour, write_tilesets

from gcs.dashboard.server import DashboardServer
from gcs.dashboard.tiles import open_tiles

pytestmark = marks(pytest.mark.interop)


class Served:
    """A dashboard server on its own event loop in a thread (the test drives a sync browser)."""

    def __init__(self, source, tiles=None):
        self.source = source
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.server = DashboardServer(source, "127.0.0.1", 0, rate_hz=8, tiles=tiles)
        self.url = asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(30)

    def close(self):
        asyncio.run_coroutine_threadsafe(self.server.close(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


@pytest.fixture(scope="module")
def browser():
    with chromium(AUTOPLAY) as b:
        yield b


@pytest.fixture(scope="module")
def tilesets(tmp_path_factory):
    return write_tilesets(tmp_path_factory.mktemp("tiles"), ORIGIN["lat_deg"], ORIGIN["lon_deg"])


def _screenshot(page, tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    page.screenshot(path=str(path))
    extra = os.environ.get("LOCUS_SCREENSHOT_DIR")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(extra) / name)
    return path


def _open(browser, served, requests: list | None = None):
    page = browser.new_page(viewport={"width": 1500, "height": 900})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    if requests is not None:
        page.on("request", lambda r: requests.append(r.url))
    page.goto(served.url)
    expect(page.locator("#link-status")).to_have_text("live", timeout=20_000)
    return page, errors


@pytest.mark.parametrize("kind", ["folder", "mbtiles", "pmtiles"])
def test_basemap_tiles_are_served_and_drawn_and_nothing_external_is_loaded(browser, tilesets, kind, tmp_path):
    served = Served(FakeConsole(6), tiles=open_tiles(tilesets[kind]))
    requests: list[str] = []
    try:
        page, errors = _open(browser, served, requests)
        expect(page.locator("#vehicles tbody tr")).to_have_count(6, timeout=20_000)
        page.wait_for_function("(window.dashboard.tilesLoaded || 0) >= 1", timeout=20_000)
        tiles = page.locator(".leaflet-tile-loaded").evaluate_all("ts => ts.map(t => t.src)")
        assert tiles and all("/tiles/" in t for t in tiles)
        # each tile shown is the one of its address (MBTiles: TMS rows flipped), and it is on
        # screen: its box overlaps the map's
        shown = page.locator(".leaflet-tile-loaded").evaluate_all("""ts => ts.map(t => {
            const c = document.createElement('canvas'); c.width = c.height = 8;
            const g = c.getContext('2d'); g.drawImage(t, 0, 0);
            const r = t.getBoundingClientRect();
            return [t.src, Array.from(g.getImageData(3, 3, 1, 1).data).slice(0, 3), [r.left, r.top, r.right, r.bottom]];
        })""")
        wrap = page.locator("#map-wrap").bounding_box()
        visible = 0
        for src, px, (left, top, right, bottom) in shown:
            z, x, y = (int(v) for v in src.rsplit("/tiles/", 1)[1].split("/"))
            assert tuple(px) == tile_colour(z, x, y), (src, px)
            visible += (left < wrap["x"] + wrap["width"] and right > wrap["x"]
                        and top < wrap["y"] + wrap["height"] and bottom > wrap["y"])
        assert visible >= 1
        _screenshot(page, tmp_path, f"dashboard-basemap-{kind}.png")
        assert errors == []
    finally:
        page.close()
        served.close()
    origin = served.url.rstrip("/")
    assert requests and all(r.startswith(origin) or r.startswith("data:") for r in requests), requests
    assert not [r for r in requests if "/tiles/17/6553" in r]  # no tile asked for at 0°, 0°


def test_without_tiles_the_grid_is_drawn_and_no_tile_is_asked_for(browser):
    served = Served(FakeConsole(6))
    requests: list[str] = []
    try:
        page, errors = _open(browser, served, requests)
        expect(page.locator("#vehicles tbody tr")).to_have_count(6, timeout=20_000)
        page.wait_for_function("window.dashboardPerf.draws > 2")
        assert page.locator(".leaflet-tile").count() == 0
        assert errors == []
    finally:
        page.close()
        served.close()
    assert not [r for r in requests if "/tiles/" in r]


def _box(page, selector: str) -> dict:
    return page.locator(selector).bounding_box()


def _inside(p, b) -> bool:
    return b["x"] <= p[0] <= b["x"] + b["width"] and b["y"] <= p[1] <= b["y"] + b["height"]


def test_the_legend_covers_neither_the_swarm_nor_the_plume_nor_the_true_source(browser, tilesets, tmp_path):
    src = FakeConsole(20)
    served = Served(src, tiles=open_tiles(tilesets["mbtiles"]))
    try:
        page, _ = _open(browser, served)
        expect(page.locator("#vehicles tbody tr")).to_have_count(20, timeout=20_000)
        page.wait_for_function("window.dashboardPerf.draws > 2")
        legend, wrap = _box(page, "#legend"), _box(page, "#map-wrap")
        static = src.static()
        points = [(v["x"], v["y"]) for v in src.snapshot()["vehicles"]]
        points += [tuple(p) for p in static["truth"]["outline_m"][0]] + [tuple(static["truth"]["source_xy_m"])]
        for x, y in points:
            px, py = page.evaluate(f"window.dashboardPoint({x}, {y})")
            at = (wrap["x"] + px, wrap["y"] + py)
            assert _inside(at, wrap), (x, y, at, wrap)  # drawn on the map...
            assert not _inside(at, legend), (x, y, at, legend)  # ...and not under the legend
        # the legend is outside the map's box altogether
        assert legend["y"] + legend["height"] <= wrap["y"] + 0.5
        _screenshot(page, tmp_path, "dashboard-basemap-live.png")
    finally:
        page.close()
        served.close()


def test_vehicle_table_has_the_pilots_columns_and_the_clock_says_its_origin_and_utc(browser):
    served = Served(FakeConsole(3))
    try:
        page, _ = _open(browser, served)
        expect(page.locator("#vehicles tbody tr")).to_have_count(3, timeout=20_000)
        heads = page.locator("#vehicles th").all_inner_texts()
        for col in ("alt m", "gs m/s", "GPS", "batt V", "batt %", "mode", "armed", "link s", "CO2 ppm",
                    "slot", "level", "parent", "heir"):
            assert any(col in h for h in heads), (col, heads)
        row = page.locator('#vehicles tr[data-sysid="2"] td').all_inner_texts()
        assert "3D/14" in row and "15.9" in row and "20.0" in row and "2.5" in row
        assert "mission start" in page.locator(".headline").inner_text()
        expect(page.locator("#clock")).to_have_text("30.0 s")
        utc = datetime.datetime.fromtimestamp(1_797_500_030, datetime.UTC).strftime("%H:%M:%S UTC")
        expect(page.locator("#utc")).to_have_text(utc)
    finally:
        page.close()
        served.close()


def test_alarms_stay_until_acknowledged_each_and_sound(browser, tmp_path):
    src = FakeConsole(6)
    served = Served(src)
    try:
        page, _ = _open(browser, served)
        expect(page.locator("#vehicles tbody tr")).to_have_count(6, timeout=20_000)
        assert page.evaluate("window.dashboard.beeps") == 0
        src.alarms = [{"id": "lost-3-1", "kind": "lost", "sysid": 3, "t_s": 31.0,
                       "text": "vehicle 3 lost: no heartbeat for 5.0 s"},
                      {"id": "battery-4-2", "kind": "battery", "sysid": 4, "t_s": 31.5,
                       "text": "vehicle 4: low battery 22 % (14.1 V)"}]
        expect(page.locator("#alarms .alarm")).to_have_count(2, timeout=10_000)
        assert page.evaluate("window.dashboard.beeps") == 1
        _screenshot(page, tmp_path, "dashboard-alarm.png")
        src.alarms = src.alarms[1:]  # the condition cleared: the banner stays until acknowledged
        page.wait_for_timeout(500)
        expect(page.locator("#alarms .alarm")).to_have_count(2)
        page.locator('#alarms .alarm[data-id="lost-3-1"] .ack').click()
        expect(page.locator("#alarms .alarm")).to_have_count(1)
        expect(page.locator("#alarms .alarm")).to_contain_text("low battery")
        src.alarms = src.alarms + [{"id": "failsafe-5-3", "kind": "failsafe", "sysid": 5, "t_s": 40.0,
                                    "text": "vehicle 5: its own failsafe fired (switched to RTL)"}]
        expect(page.locator("#alarms .alarm")).to_have_count(2, timeout=10_000)
        assert page.evaluate("window.dashboard.beeps") == 2
    finally:
        page.close()
        served.close()


def test_after_a_kill_the_page_says_the_swarm_was_disarmed_with_each_result(browser):
    src = FakeConsole(3)
    served = Served(src)
    try:
        page, _ = _open(browser, served)
        src.kill = {"t_s": 42.0, "vehicles": {"1": "disarmed", "2": "disarmed", "3": "no acknowledgement (TIMEOUT)"}}
        expect(page.locator("#kill-banner")).to_be_visible(timeout=10_000)
        text = page.locator("#kill-banner").inner_text()
        assert "disarmed" in text and "home" not in text
        assert "1: disarmed" in text and "3: no acknowledgement (TIMEOUT)" in text
    finally:
        page.close()
        served.close()


def test_preflight_table_and_go_asks_twice_with_fewer_vehicles(browser, tmp_path):
    src = FakeConsole(4, preflight=True, expected=4)
    src.ready = {1, 2, 4}
    served = Served(src)
    try:
        page, errors = _open(browser, served)
        expect(page.locator("#preflight")).to_be_visible(timeout=10_000)
        expect(page.locator("#preflight-table tbody tr")).to_have_count(4)
        expect(page.locator("#phase")).to_have_text("awaiting go")
        bad = page.locator('#preflight-table tr[data-sysid="3"]')
        expect(bad).to_contain_text("no GPS fix (fix 1, 4 satellites)")
        expect(bad).to_contain_text("battery 41 % < 60 %")
        expect(bad).to_contain_text("PreArm: GPS 1: Bad fix")
        expect(page.locator("#preflight-summary")).to_contain_text("3 of 4 ready")
        expect(page.locator("#go")).to_be_visible()
        _screenshot(page, tmp_path, "dashboard-preflight.png")
        page.click("#go")
        expect(page.locator("#confirm-text")).to_contain_text("Only 3 of 4")
        page.click("#confirm-no")
        assert src.went == []
        page.click("#go")
        page.click("#confirm-yes")
        expect(page.locator("#action-result")).to_contain_text("taking off with 3", timeout=10_000)
        assert src.went == [{"type": "action", "id": src.went[0]["id"], "action": "go", "fewer": True}]
        # a failure names the vehicle and the reason
        src.failure = "vehicle 3: no GPS fix (fix 1, 4 satellites)"
        expect(page.locator("#preflight-failure")).to_contain_text("vehicle 3: no GPS fix", timeout=10_000)
        expect(page.locator("#phase")).to_have_text("pre-flight failed")
        expect(page.locator("#go")).to_be_hidden()
        assert errors == []
    finally:
        page.close()
        served.close()
