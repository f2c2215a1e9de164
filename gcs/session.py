"""One survey flight, end to end: links, fleet, pre-flight, the mission, outputs.

:func:`run_flight` is what ``locus fly`` does, as a coroutine the tests drive too. Given an
emulator setup (``sim``: :class:`gcs.cli.emulator.SimSetup`, which the command line wires
in; this module never imports the emulator) it first starts the built-in emulator as a
separate process (``locus sim``: its own interpreter, so neither side's load stalls the
other's heartbeats) that sends to a fresh loopback UDP port the ground station listens on;
without one it connects to the URLs given. Everything runs in one asyncio task group (the
fleet's), so the GCS heartbeat stops when the ground station stops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from pathlib import Path

import numpy as np

from gcs.clock import ScaledClock
from gcs.display import Display
from gcs.fleet import Fleet
from gcs.keys import load_signing_key
from gcs.link import Link, LinkError
from gcs.record import FlightRecord
from gcs.runner import MissionRunner, preflight, preflight_params
from gcs.tlog import TlogWriter
from missions.geo import GlobalPoint, LocalFrame
from missions.strategies import build_strategy

__all__ = ["FlightError", "run_flight"]

log = logging.getLogger("gcs.session")

TLOG_NAME = "flight.tlog"


class FlightError(Exception):
    """The flight could not start or went wrong in a way the operator must see (one line)."""


class _View:
    """What the display shows, read from the live session."""

    def __init__(self, fleet: Fleet, sysids: list[int], strategy, runner: MissionRunner):
        self.fleet, self.sysids, self.strategy, self.runner = fleet, sysids, strategy, runner

    def headline(self) -> dict:
        st = self.strategy.status()
        return {
            "t_s": self.runner.t(),
            "phase": self.runner.phase,
            "waypoints": st.waypoints,
            "best_ppm": st.best_value,
            "losses": len(self.runner.record.losses),
            "heals": st.heals,
        }

    def vehicle_rows(self) -> list[dict]:
        now = self.fleet.clock.now()
        tree = {n.drone: n for n in self.strategy.status().tree}
        rows = []
        for sid in self.sysids:
            v = self.fleet.vehicles.get(sid)
            row: dict = {"sysid": sid}
            node = tree.get(sid)
            if node is not None:
                row.update(slot=node.slot, level=node.level, parent=node.parent, heir=node.heir)
            if v is not None:
                row.update(mode=v.mode_name, armed=v.armed, battery=v.battery_pct,
                           link=v.link_state.value, age=round(v.monitor.age_s(now), 1), co2=v.co2_ppm)
            rows.append(row)
        return rows


async def run_flight(cfg, *, out_dir: Path, connect: list[str] | None = None, sim=None,
                     display: Display | None = None, signing_key_file: str | None = None,
                     forward: list[str] | None = None, algorithm: str | None = None,
                     on_runner=None, speedup: float | None = None, dashboard: str | None = None,
                     on_dashboard=None) -> FlightRecord:
    """Fly one survey; returns its record (outputs already written to ``out_dir``).

    Args:
        cfg: the flight's configuration (:class:`gcs.config.FlyConfig`).
        out_dir: the run folder (exists, empty).
        connect: link URLs to real vehicles or a separately started emulator.
        sim: start the built-in emulator instead (:class:`gcs.cli.emulator.SimSetup`).
        speedup: with ``connect``: the speed-up of a separately started emulator (the
            ground station's clock runs at the same scale); 1 for real vehicles.
        display: the operator's view.
        on_runner: hook called with (runner, emulator control or None) once the mission
            starts (tests time their faults with it).
        dashboard: serve the web dashboard on this ``HOST:PORT`` (see :mod:`gcs.dashboard`).
        on_dashboard: called with the dashboard server once it listens (to print its URL).

    Raises:
        FlightError: nothing to fly (no vehicle, all failed pre-flight, links that
            cannot be opened).
    """
    from gcs.outputs import write_run_folder  # matplotlib: imported only to draw, after the flight

    display = display or Display("quiet")
    m, ln = cfg.mission, cfg.links
    key_file = signing_key_file or ln.signing_key_file
    key = None
    if key_file:
        try:
            key = load_signing_key(key_file)
        except (OSError, ValueError) as exc:
            raise FlightError(f"signing key: {exc}") from None
    # Anything slow to compute or import happens here, before the links open: a stall of
    # the event loop at speed-up 10 would look like lost heartbeats.
    truth = sim.true_max_xy_m() if sim is not None else None
    outline = sim.plume_outline_m() if sim is not None and dashboard is not None else None
    speedup = sim.speedup if sim is not None else (speedup or 1.0)
    emulator = sim.emulator() if sim is not None else None  # not started yet
    clock = emulator.clock if emulator is not None else ScaledClock(speedup)
    fleet = Fleet(clock, stale_s=ln.stale_s, lost_s=ln.lost_s)
    tlog = TlogWriter(out_dir / TLOG_NAME)
    urls = [emulator.gcs_url] if emulator is not None else list(connect or [])
    t_start = [clock.now()]  # event times: from the session start, then from the mission's

    live = None
    server = None
    if dashboard is not None:
        from gcs.dashboard.live import LiveSource
        from gcs.dashboard.server import DashboardError, DashboardServer, parse_bind

        live = LiveSource()
        try:
            server = DashboardServer(live, *parse_bind(dashboard))
            await server.start()
        except DashboardError as exc:
            raise FlightError(str(exc)) from None
        if on_dashboard is not None:
            on_dashboard(server)

    def event(text: str, **fields) -> None:
        t = clock.now() - t_start[0]
        display.event(t, text, **fields)
        if live is not None:
            live.add_event(t, text, **fields)
        log.info(text)

    fleet.on_link_state.append(lambda v, state: event(f"vehicle {v.sysid} link {state.value}"))

    links: list[Link] = []
    forwards: list[Link] = []
    control = watch = None  # the emulator's fault control and exit watch, once it runs
    try:
        for url in urls:
            link = Link(url, clock, fleet.on_message, tlog=tlog, key=key)
            await link.open()
            fleet.add_link(link)
            links.append(link)
        for url in forward or list(ln.forward or []):
            fwd = Link(url, clock, lambda _l, msg: _relay_back(links, msg), tlog=None)
            await fwd.open()
            forwards.append(fwd)
        if forwards:
            fleet.listeners.append(lambda v, msg: [f.send_raw(bytes(msg.get_msgbuf())) for f in forwards])
        if emulator is not None:
            watch, control = await emulator.start(out_dir, key_file, m.max_duration_s + 600.0)
            event(f"emulator started: {sim.vehicles} vehicles at speed-up {sim.speedup:g}")
    except (LinkError, FlightError) as exc:
        tlog.close()
        if server is not None:
            await server.close()
        if emulator is not None:
            emulator.stop()
        raise FlightError(str(exc)) from None

    record: FlightRecord | None = None
    failure: BaseException | None = None

    async def mission() -> None:
        nonlocal record, failure
        try:
            hook = (lambda runner: on_runner(runner, control)) if on_runner is not None else None
            record = await _fly(cfg, fleet, clock, sim, truth, display, event, algorithm, hook,
                                on_start, live, outline, where=", ".join(urls))
        except Exception as exc:  # re-raised below, outside the task group
            failure = exc
        raise _Stop()

    async def flush_tlog() -> None:  # at least once a wall second, even on a silent link
        while True:
            await asyncio.sleep(1.0)
            tlog.flush(time.monotonic())

    started = {"mission": False}

    async def emulator_exit() -> None:
        """The emulator child died: before the mission, the flight cannot start; during
        it, vehicle time runs on freely so its vehicles go LOST as a crash would."""
        nonlocal failure
        line = await watch.wait_exit()
        clock.release()
        if not started["mission"]:
            failure = FlightError(line)
            raise _Stop()
        event(line)
        log.error("%s", line)
        await asyncio.Event().wait()

    extra = [mission, flush_tlog]
    if watch is not None:
        extra.append(emulator_exit)

    def on_start() -> None:
        started["mission"] = True
        t_start.__setitem__(0, clock.now())

    try:
        try:
            await fleet.run(extra=extra)
        except* _Stop:
            pass
    finally:
        display.stop()
        if server is not None:
            await server.close(f"the flight has ended; its run folder is {out_dir}")
        await fleet.close()
        for f in forwards:
            await f.close()
        tlog.close()
        if emulator is not None:
            emulator.stop()
    if failure is not None:
        raise failure
    assert record is not None
    record.extra.setdefault("links", {l.url: vars(l.stats).copy() for l in links})
    record.extra["tlog"] = TLOG_NAME
    write_run_folder(record, out_dir, tlog=out_dir / TLOG_NAME)
    return record


class _Stop(Exception):
    """Ends the fleet's task group once the mission is over."""


def _relay_back(links: list[Link], msg) -> None:
    """A message from a forwarded GCS (e.g. QGroundControl) goes to the vehicles as is."""
    for link in links:
        link.send_raw(bytes(msg.get_msgbuf()), getattr(msg, "target_system", None))


async def wait_real(predicate, timeout_s: float, poll_s: float = 0.1) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` real seconds pass (machine time: how
    long discovery takes depends on this computer and its links, not on vehicle time)."""
    end = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        await asyncio.sleep(poll_s)


async def _fly(cfg, fleet: Fleet, clock, sim, truth, display: Display, event, algorithm,
               on_runner, on_mission_start=lambda: None, live=None, outline=None, where: str = ""):
    m, pf = cfg.mission, cfg.preflight
    expect = m.expect_vehicles or len(m.vehicles) or (sim.vehicles if sim is not None else 0)

    def ready() -> bool:
        vs = [v for v in fleet.vehicles.values() if not m.vehicles or v.sysid in m.vehicles]
        if expect and len(vs) < expect:
            return False
        return bool(vs) and all(v.has_position and v.home is not None and math.isfinite(v.battery_pct)
                                for v in vs)

    event("waiting for vehicles")
    ok = await wait_real(ready, m.discover_timeout_s)
    sysids = sorted(s for s in fleet.vehicles if not m.vehicles or s in m.vehicles)
    if not sysids:
        heard = sorted(fleet.vehicles)
        also = f" (heard {', '.join(map(str, heard))}, not in mission.vehicles)" if heard else ""
        raise FlightError(f"no vehicle heard in {m.discover_timeout_s:g} s of real time on {where}{also}")
    if not ok:
        event(f"only {len(sysids)} vehicle(s) ready of {expect}; flying those with a position")
        sysids = [s for s in sysids if fleet.vehicles[s].has_position and fleet.vehicles[s].home is not None]
    pre = cfg.preflight_settings()  # FS_GCS_TIMEOUT >= links.lost_s + margin (runner.fs_gcs_timeout)
    pre_params = preflight_params(pre)
    event("pre-flight: " + pre_params["FS_GCS_TIMEOUT"]["why"])
    report = await preflight(fleet, sysids, pre)
    passed = [s for s in sysids if all(v == "ok" for v in report[s].values())]
    for s in sysids:
        bad = {k: v for k, v in report[s].items() if v != "ok"}
        event(f"pre-flight vehicle {s}: " + ("ok" if not bad else "; ".join(f"{k}: {v}" for k, v in bad.items())))
    if not passed:
        raise FlightError("no vehicle passed the pre-flight checks")
    origin = tuple(m.origin) if m.origin else fleet.vehicles[passed[0]].home
    frame = LocalFrame(GlobalPoint(*origin))
    record = FlightRecord(origin=tuple(float(x) for x in origin), preflight=report,
                          preflight_params=pre_params)
    record.algorithm = algorithm or m.algorithm
    if sim is not None:
        record.true_max_xy_m = _sim_truth(sim, truth, frame)
    rng = np.random.default_rng(m.seed)
    strategy = build_strategy(cfg.strategy_config(record.algorithm), rng, passed)
    settings = cfg.runner_settings()
    runner = MissionRunner(fleet, strategy, passed, frame, settings, record, on_event=event)
    record.extra["config"] = cfg.to_dict()
    if on_runner is not None:
        on_runner(runner)
    view = _View(fleet, passed, strategy, runner)
    display.start(view)
    if live is not None:
        live.attach(view, frame, algorithm=record.algorithm, fence=(
            {"radius_m": pf.fence_radius_m, "alt_max_m": pf.fence_alt_max_m} if pf.fence_enable else None),
            truth=_dashboard_truth(sim, record, outline))
    on_mission_start()  # event times from here on match the summary's
    try:
        async with asyncio.TaskGroup() as group:  # a crash of the display's refresh is seen
            refresher = group.create_task(_refresh(display))
            try:
                await runner.fly()
            finally:
                refresher.cancel()
    except ExceptionGroup as eg:
        if len(eg.exceptions) == 1:
            raise eg.exceptions[0] from None
        raise
    st = strategy.status()
    record.extra["tree_at_end"] = sorted(st.tree_drones)
    record.extra["heals_done"] = st.heals
    record.extra["waypoints"] = st.waypoints
    return record


def _dashboard_truth(sim, record: FlightRecord, outline) -> dict | None:
    """The true maximum and the plume's outline in the survey's frame (emulated flights)."""
    if sim is None or record.true_max_xy_m is None:
        return None
    tx, ty = record.true_max_xy_m
    ex, ey = sim.true_max_xy_m()  # the same point in the emulator's frame: shift the outline
    dx, dy = tx - ex, ty - ey
    shifted = [[[round(x + dx, 1), round(y + dy, 1)] for x, y in line] for line in outline or []]
    sx, sy = sim.source_m
    return {"max_xy_m": [tx, ty], "source_xy_m": [sx + dx, sy + dy], "outline_m": shifted}


def _sim_truth(sim, truth: tuple[float, float], frame: LocalFrame) -> tuple[float, float]:
    """The plume maximum (emulator frame: around ``sim.home``) in the survey's frame."""
    sx, sy = truth
    emu = LocalFrame(GlobalPoint(*sim.home))
    lat, lon, alt = emu.to_global(sx, sy, 0.0)
    x, y, _ = frame.to_local(lat, lon, alt)
    return float(x), float(y)


async def _refresh(display: Display) -> None:
    while True:
        display.refresh()
        await asyncio.sleep(0.5)

