"""The dashboard in a real headless browser (Debian's Chromium driven by Playwright).

One emulated survey is flown with ``locus fly --dashboard --tiles`` (a PMTiles basemap the
test writes): the page must show the basemap and every
vehicle in its table; the root vehicle is killed and must be marked lost, with the heir's
dispatch and the heal in the timeline; Pause must stop the waypoints (checked in the
flight's own tlog: no guided target leaves the ground station while paused) and Resume
start them again; Abort, confirmed, brings the swarm home. The recorded flight is then
replayed with ``locus replay --dashboard`` and scrubbed to a time.

Screenshots go to the test's folder, and to ``$LOCUS_SCREENSHOT_DIR`` when it is set (the
user guide's pictures come from there). The tests skip when Chromium or Playwright is
missing, unless ``LOCUS_REQUIRE_BROWSER=1`` (set by ``.ci/run``, which installs them).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.browser import chromium, expect, marks

from gcs.flightdata import choose_origin, local_tables, read_run_truth
from gcs.replay import fast_messages, replay_file
from gcs.replay_clock import replay_origin
from missions.geo import GlobalPoint, LocalFrame

pytestmark = marks(pytest.mark.interop)

ROOT = Path(__file__).resolve().parents[1]
LOCUS = [sys.executable, "-m", "gcs.cli"]


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


def _screenshot(page, tmp_path: Path, name: str, down_to: str | None = None) -> Path:
    """The page (down to the bottom of the element ``down_to`` only, if given)."""
    path = tmp_path / name
    clip = None
    if down_to is not None:
        box = page.locator(down_to).bounding_box()
        clip = {"x": 0, "y": 0, "width": page.viewport_size["width"], "height": box["y"] + box["height"] + 8}
    page.screenshot(path=str(path), clip=clip)
    assert path.stat().st_size > 10_000  # a rendered page, not an empty one
    extra = os.environ.get("LOCUS_SCREENSHOT_DIR")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(extra) / name)
    return path


class Process:
    """A ``locus`` command in the background, its stderr read for the dashboard's URL."""

    def __init__(self, args: list[str], log: Path):
        self.log = log
        self._file = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(LOCUS + args, cwd=ROOT, stdout=self._file, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, start_new_session=True)

    def url(self, timeout_s: float = 60.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = re.search(r"dashboard: (http://\S+)", self.log.read_text())
            if m:
                return m.group(1)
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"no dashboard URL; output:\n{self.log.read_text()}")

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"still running after {timeout_s} s; output:\n{self.log.read_text()}") from None

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self._file.close()


def _targets_sent(tlog: Path, t0_unix: float, t1_unix: float) -> int:
    """Guided targets the ground station (sysid 255) sent between two times of its clock."""
    n = 0
    for t, msg in fast_messages(tlog, types=("SET_POSITION_TARGET_GLOBAL_INT",)):
        if (t0_unix <= t <= t1_unix and msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
                and msg.get_srcSystem() == 255):
            n += 1
    return n


@pytest.fixture(scope="module")
def live_flight(browser, tmp_path_factory):
    """Fly the survey with the dashboard open and drive it from the page; returns the run folder
    and what the page showed."""
    from support.tilesets import write_tilesets

    tmp = tmp_path_factory.mktemp("dashboard")
    out = tmp / "run"
    tiles = write_tilesets(tmp / "tiles", 35.195006, -106.596133, zooms=range(15, 19), half_deg=0.004)  # the sim's home
    fly = Process(["fly", "--sim", "6", "--speedup", "8", "--fail", "1@60", "--dashboard", "127.0.0.1:0",
                   "--tiles", str(tiles["pmtiles"]), "--out", str(out), "--log-style", "plain"], tmp / "fly.log")
    seen: dict = {"tmp": tmp}
    try:
        url = fly.url()
        page = browser.new_page(viewport={"width": 1500, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        expect(page.locator("#mode-badge")).to_have_text("live flight", timeout=60_000)
        expect(page.locator("#vehicle-count")).to_have_text("6", timeout=60_000)
        expect(page.locator("#vehicles tbody tr")).to_have_count(6)
        seen["rows"] = page.locator("#vehicles tbody tr").evaluate_all("rs => rs.map(r => +r.dataset.sysid)")
        page.wait_for_function("(window.dashboard.tilesLoaded || 0) >= 1", timeout=30_000)  # the basemap
        # vehicle 1 (the formation's root) is killed at 60 s: lost, a heir flies, healed
        expect(page.locator('#vehicles tr[data-sysid="1"]')).to_have_class(re.compile(r"\blost\b"),
                                                                          timeout=90_000)
        expect(page.locator('#events li[data-kind="heir"]').first).to_be_visible(timeout=30_000)
        expect(page.locator('#events li[data-kind="healed"]').first).to_be_visible(timeout=90_000)
        seen["lost_class"] = page.locator('#vehicles tr[data-sysid="1"]').get_attribute("class")
        # the loss is an alarm banner that stays until acknowledged, with a sound
        expect(page.locator('#alarms .alarm[data-kind="lost"]').first).to_contain_text("vehicle 1 lost")
        seen["beeps"] = page.evaluate("window.dashboard.beeps")
        # clicking an event centres the map where it happened
        loss = page.locator('#events li[data-kind="loss"]').first
        loss.click()
        event = page.evaluate("window.dashboard.events.find(e => e.kind === 'loss')")
        seen["centred"] = (event["x"], event["y"], page.evaluate("[window.dashboardView.cx, window.dashboardView.cy]"))
        seen["lost_count"] = page.locator("#lost-count").inner_text()
        _screenshot(page, tmp, "dashboard-live.png")
        # Pause: the swarm holds, and no waypoint leaves the ground station until Resume
        page.click("#pause")
        expect(page.locator("#action-result")).to_contain_text("paused", timeout=10_000)
        expect(page.locator("#phase")).to_contain_text("(paused)", timeout=10_000)
        seen["result_text"] = page.locator("#action-result").inner_text()
        waypoints = page.locator("#waypoints").inner_text()
        unix = "window.dashboard.state.unix_s"  # UTC of the wall clock: the tlog's stamps
        time.sleep(1.5)  # the hold targets themselves are sent at the pause
        t_a = page.evaluate(unix)
        time.sleep(4.0)
        t_b = page.evaluate(unix)
        seen["waypoints_paused"] = (waypoints, page.locator("#waypoints").inner_text())
        page.click("#resume")
        expect(page.locator("#phase")).not_to_contain_text("(paused)", timeout=10_000)
        t_r = page.evaluate(unix)  # resumed (wall clock, as the tlog's stamps)
        time.sleep(4.0)
        t_c = page.evaluate(unix)
        # Abort asks first; cancelled, nothing happens; confirmed, every vehicle returns home
        page.click("#abort")
        expect(page.locator("#confirm")).to_be_visible()
        page.click("#confirm-no")
        expect(page.locator("#confirm")).to_be_hidden()
        page.click("#abort")
        page.click("#confirm-yes")
        expect(page.locator("#action-result")).to_contain_text("returns home", timeout=20_000)
        seen["abort_text"] = page.locator("#action-result").inner_text()
        # Kill, confirmed: every vehicle is disarmed at once (they fall: the flight ends)
        page.click("#kill")
        expect(page.locator("#confirm-text")).to_contain_text("KILL")
        page.click("#confirm-yes")
        expect(page.locator("#action-result")).to_contain_text("disarmed", timeout=20_000)
        seen["kill_text"] = page.locator("#action-result").inner_text()
        expect(page.locator("#kill-banner")).to_contain_text("Swarm disarmed", timeout=20_000)
        seen["kill_banner"] = page.locator("#kill-banner").inner_text()
        seen["phase_after_kill"] = page.locator("#phase").inner_text()
        # the flight ends: the page keeps its last state and says so
        expect(page.locator("#link-status")).to_have_text("ended", timeout=240_000)
        expect(page.locator("#ended-note")).to_contain_text("the flight has ended")
        expect(page.locator("#pause")).to_be_disabled()
        seen["errors"] = errors
        page.close()
        assert fly.wait(60) == 4  # killed by the operator (docs/user-guide.md, exit status)
        tlog = out / "flight.tlog"
        seen["paused_targets"] = _targets_sent(tlog, t_a, t_b)
        seen["resumed_targets"] = _targets_sent(tlog, t_r, t_c)
        seen["log"] = fly.log.read_text()
    finally:
        fly.stop()
    seen["out"] = out
    return seen


def test_live_dashboard_shows_the_swarm_and_its_heal(live_flight):
    assert sorted(live_flight["rows"]) == [1, 2, 3, 4, 5, 6]
    assert live_flight["lost_class"] == "lost" and live_flight["lost_count"] == "1"
    assert live_flight["errors"] == []
    log = live_flight["log"]
    assert re.search(r"heir \d dispatched to slot 0", log) and "healed in" in log


def test_pause_stops_the_waypoints_and_resume_restarts_them(live_flight):
    before, after = live_flight["waypoints_paused"]
    assert before == after
    assert live_flight["paused_targets"] == 0
    assert live_flight["resumed_targets"] > 0  # the check can see targets when there are some
    assert "holding" in live_flight["result_text"]


def test_abort_and_kill_report_each_vehicle(live_flight):
    assert len(re.findall(r"\b[2-6]: ACCEPTED", live_flight["abort_text"])) == 5
    assert "survey ended: aborted by operator" in live_flight["log"]
    assert len(re.findall(r"\b[1-6]: [A-Z_]+", live_flight["kill_text"])) == 6
    assert len(re.findall(r"\b[2-6]: ACCEPTED", live_flight["kill_text"])) == 5
    assert len(re.findall(r"\b[2-6]: disarmed", live_flight["kill_banner"])) == 5
    assert "disarmed" in live_flight["phase_after_kill"] and "home" not in live_flight["phase_after_kill"]
    assert re.search(r"\aALARM|ALARM  swarm disarmed by the operator", live_flight["log"])


def test_a_lost_vehicle_raises_an_alarm_on_the_page(live_flight):
    assert live_flight["beeps"] >= 1


def test_clicking_an_event_centres_the_map_there(live_flight):
    x, y, (cx, cy) = live_flight["centred"]
    assert x is not None and (cx, cy) == pytest.approx((x, y))


def test_replay_dashboard_scrubs_to_a_time(browser, live_flight):
    tmp = live_flight["tmp"]
    tlog = live_flight["out"] / "flight.tlog"
    rec, _ = replay_file(tlog)
    frame = LocalFrame(GlobalPoint(*choose_origin(rec, read_run_truth(tlog))))
    _samples, tracks = local_tables(rec, frame)
    # the page counts from the mission start, as the live flight did: log time - m0
    m0 = replay_origin(tlog, rec, read_run_truth(tlog)).offset_s
    loss_t = next(t for t, s in rec.losses if s == 1) - m0
    replay = Process(["replay", str(tlog), "--no-fit", "--dashboard", "127.0.0.1:0"], tmp / "replay.log")
    try:
        page = browser.new_page(viewport={"width": 1500, "height": 900})
        page.goto(replay.url())
        expect(page.locator("#mode-badge")).to_have_text("replay", timeout=20_000)
        expect(page.locator("#replay-bar")).to_be_visible()
        expect(page.locator("#clock-label")).to_have_text("T+ (from mission start)")
        assert page.evaluate("window.dashboard.static.clock.source") == "journal"
        for t in (round(loss_t + 10.0, 1), round(loss_t - 10.0, 1)):  # the scrubber's step: 0.1 s
            page.locator("#scrubber").fill(f"{t:.1f}")
            page.locator("#scrubber").dispatch_event("input")
            expect(page.locator("#replay-time")).to_contain_text(f"{t:.1f} s /", timeout=10_000)
            row = page.locator('#vehicles tr[data-sysid="1"]')
            if t > loss_t:
                expect(row).to_have_class(re.compile(r"\blost\b"))
            else:
                expect(row).not_to_have_class(re.compile(r"\blost\b"))
            state = page.evaluate("window.dashboard.state")
            v2 = next(v for v in state["vehicles"] if v["sysid"] == 2)
            mine = np.array([(r[0], r[6], r[7]) for r in tracks if r[1] == 2])
            assert v2["x"] == pytest.approx(np.interp(t + m0, mine[:, 0], mine[:, 1]), abs=0.02)
            assert v2["y"] == pytest.approx(np.interp(t + m0, mine[:, 0], mine[:, 2]), abs=0.02)
        page.locator("#scrubber").fill(f"{loss_t + 10.0:.1f}")
        page.locator("#scrubber").dispatch_event("input")
        # the events are at the live flight's mission times
        page.wait_for_function("window.dashboard.events.some(e => e.kind === 'loss')", timeout=10_000)
        live_loss = float(re.search(r"^\s*([0-9.]+) s  lost: 1\b", live_flight["log"], re.M)[1])
        page_loss = page.evaluate("window.dashboard.events.find(e => e.kind === 'loss')")
        assert page_loss["t_s"] == pytest.approx(live_loss, abs=1.5)
        page.click("#play")
        expect(page.locator("#play")).to_have_text("Pause", timeout=10_000)
        # playing: the replay time moves on from where it was scrubbed (a deadline, not a pace)
        page.wait_for_function(f"window.dashboard.state.replay.t_s > {loss_t + 10.5}", timeout=20_000)
        _screenshot(page, tmp, "dashboard-replay.png")
        page.close()
    finally:
        replay.stop()


# ---------------------------------------------------------------------- a real pre-flight, Go
GO_SPEEDUP = 10
GO_EKF_READY_S = 60.0  # simulated: some 6 s of "ekf: waiting" in the table at 10x (pre-flight gives up at 120)


def test_a_real_connect_preflight_waits_for_the_operators_go_on_the_page(browser, tmp_path):
    """``locus fly --connect`` (no ``--yes``) to a real ``locus sim``: the pre-flight table
    shows each vehicle waiting (its EKF not ready yet) and then ready; nothing is armed
    before Go; the operator clicks Go and the swarm takes off, in the page and in the
    process's own output; the flight ends by its time limit (exit 3)."""
    from pymavlink import mavutil
    from support.loopback import free_udp_port

    port, watch_port = free_udp_port(), free_udp_port()
    clock = tmp_path / "sim.clock"
    watch = mavutil.mavlink_connection(f"udpin:127.0.0.1:{watch_port}", source_system=250)
    # the emulator first (the ground station follows its published clock); its vehicles'
    # EKF takes GO_EKF_READY_S simulated seconds: the page opens well before
    sim = Process(["sim", "--vehicles", "2", "--speedup", str(GO_SPEEDUP), "--quiet",
                   "--ekf-ready-s", f"{GO_EKF_READY_S:g}", "--clock-file", str(clock),
                   "--gcs", f"udpout:127.0.0.1:{port}", "--gcs", f"udpout:127.0.0.1:{watch_port}",
                   "--duration", "3000"], tmp_path / "sim.log")
    end = time.monotonic() + 60
    while not clock.exists() and sim.proc.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    assert clock.exists(), sim.log.read_text()
    fly = Process(["fly", "--connect", f"udpin:127.0.0.1:{port}", "--speedup", str(GO_SPEEDUP),
                   "--sim-clock", str(clock), "--dashboard", "127.0.0.1:0", "--log-style", "plain",
                   "--set", "mission.expect_vehicles=2", "--set", "mission.max_duration_s=30",
                   "--out", str(tmp_path / "run")], tmp_path / "fly.log")
    armed_before_go: set[int] = set()

    def armed_now(until_s: float) -> set[int]:
        """The vehicles heard armed on the watch link until ``until_s`` (monotonic)."""
        armed: set[int] = set()
        while time.monotonic() < until_s:
            m = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcComponent() == 1 and m.base_mode & 128:  # MAV_MODE_FLAG_SAFETY_ARMED
                armed.add(m.get_srcSystem())
        return armed

    try:
        page = browser.new_page(viewport={"width": 1500, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(fly.url())  # the operator's URL: with the token whenever one is required
        expect(page.locator("#link-status")).to_have_text("live", timeout=30_000)
        assert page.evaluate("window.dashboard.hello.can_act")
        expect(page.locator("#preflight")).to_be_visible(timeout=60_000)
        expect(page.locator("#preflight-table tbody tr")).to_have_count(2, timeout=60_000)
        waiting = page.locator("#preflight-table tbody tr.not-ready")
        expect(waiting.first).to_be_visible(timeout=10_000)
        waiting_text = waiting.first.locator("td").nth(3).inner_text()
        _screenshot(page, tmp_path, "dashboard-preflight-connect.png", down_to="#preflight")
        # both ready: the Go button waits for the operator; nothing armed meanwhile
        expect(page.locator("#preflight-table tbody tr.ready")).to_have_count(2, timeout=120_000)
        expect(page.locator("#preflight-summary")).to_contain_text("2 of 2 ready", timeout=60_000)
        expect(page.locator("#go")).to_be_visible()
        expect(page.locator("#go")).to_have_text("Go: take off")
        expect(page.locator("#phase")).to_have_text("awaiting go")
        armed_before_go = armed_now(time.monotonic() + 1.0)
        page.click("#go")
        expect(page.locator("#action-result")).to_contain_text("taking off with", timeout=20_000)
        go_text = page.locator("#action-result").inner_text()
        expect(page.locator("#preflight")).to_be_hidden(timeout=60_000)
        # in the page: both armed, the take-off in the events, the survey's waypoints counting
        page.wait_for_function("(window.dashboard.state.vehicles || []).filter(v => v.armed).length === 2",
                               timeout=60_000)
        expect(page.locator('#events li[data-kind="takeoff"]').first).to_be_visible(timeout=60_000)
        page.wait_for_function("(window.dashboard.state.headline.waypoints || 0) >= 1", timeout=120_000)
        code = fly.wait(300)
        expect(page.locator("#link-status")).to_have_text("ended", timeout=30_000)
        page.close()
    finally:
        fly.stop()
        sim.stop()
        watch.close()
    log = fly.log.read_text()
    assert code == 3, log[-3000:]  # flown to its time limit: no maximum claimed
    assert "ekf" in waiting_text and "✓" not in waiting_text.split("ekf")[1][:3], waiting_text
    assert armed_before_go == set()
    assert "taking off with vehicles 1, 2" in go_text or "taking off with 1, 2" in go_text, go_text
    assert "pre-flight: awaiting go" in log
    assert "go (dashboard): taking off with 1, 2" in log
    assert re.search(r"take-off", log) and "survey ended" in log
    assert errors == []
