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
from gcs.fleet import Fleet, LinkState, co2_not_ready
from gcs.journal import (
    JOURNAL_NAME,
    JournalData,
    JournalError,
    JournalRecorder,
    JournalWriter,
    replay_into,
    resume_point,
)
from gcs.keys import load_signing_key
from gcs.link import Link, LinkError
from gcs.readiness import BASIS_AUTOPILOT, PreflightGate, Readiness, assess
from gcs.record import Co2Sample, FlightRecord, HealEpisode
from gcs.runner import (
    MissionRunner,
    Resumption,
    battery_failsafe,
    gcs_sysid_check,
    preflight,
    preflight_params,
)
from gcs.tlog import TlogWriter
from locus_mavlink.codec import GCS_SYSID
from locus_mavlink.codec import mavlink as M
from missions.geo import GlobalPoint, LocalFrame
from missions.protocol import Readings, Returns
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
                           link=v.link_state.value, age=round(v.monitor.age_s(now), 1), co2=v.co2_ppm,
                           alt_m=v.alt_rel_m, speed_m_s=round(math.hypot(*v.vel_ned_m_s[:2]), 2),
                           gps_fix=v.gps_fix, sats=v.satellites, battery_v=v.battery_v,
                           co2_sensor=co2_not_ready(v, now))  # issue 15: "CO2 sensor zeroing", or None
            rows.append(row)
        return rows


async def run_flight(cfg, *, out_dir: Path, connect: list[str] | None = None, sim=None,
                     display: Display | None = None, signing_key_file: str | None = None,
                     forward: list[str] | None = None, algorithm: str | None = None,
                     on_runner=None, speedup: float | None = None, dashboard: str | None = None,
                     on_dashboard=None, resume_from: JournalData | None = None,
                     clock_factory=None, sim_clock: str | None = None,
                     dashboard_tiles=None, go: str | None = None,
                     allow_fewer: bool = False, on_gate=None) -> FlightRecord:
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
        dashboard_tiles: its basemap (:class:`gcs.dashboard.tiles.TileSet`), or None.
        on_dashboard: called with the dashboard server once it listens (to print its URL).
        resume_from: carry on the mission of this journal (``locus fly --resume``): the
            run folder is the journal's, the vehicles are found where they are and taken
            back; a new tlog segment (``flight.2.tlog``, ...) is written beside the old.
        clock_factory: with ``connect``: makes the flight's clock, given the Unix time at
            its zero (or None): an emulator's shared clock (``--sim-clock``) instead of the
            wall clock at ``speedup``; ``sim_clock`` names that clock's file (journalled).
        go: who decides take-off: ``"auto"`` (default with ``sim``: when every vehicle is
            ready), ``"yes"`` (``--yes``: the same, for scripted flights) or
            ``"operator"`` (default with ``connect``: the terminal's ``go`` or the
            dashboard's Go, through the :class:`gcs.readiness.PreflightGate` given to
            ``on_gate``).
        allow_fewer: with ``go="yes"``: take off with the vehicles ready at the pre-arm
            time-out when fewer than expected are.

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
    tlog_name = TLOG_NAME
    t_resume = 0.0
    if resume_from is not None:
        # The mission clock carries on where the journal stopped plus the time away, and
        # the tlog's Unix stamps continue the first segment's, so the logs read as one.
        # With an emulator's shared clock the time away is read off that clock exactly;
        # otherwise it is the wall time since the journal's last write, at the speed-up.
        start = resume_from.entries[0] if resume_from.entries else None
        unix0 = start.unix_s if start is not None else None
        if clock_factory is not None and start is not None and start.clock_s is not None:
            clock = clock_factory(None if unix0 is None else unix0 - start.clock_s)
            if await wait_real(lambda: clock.now() > 0.0, 10.0):
                t_resume = max(resume_point(resume_from).t_s, clock.now() - start.clock_s)
        if t_resume == 0.0:
            away_s = max(0.0, time.time() - resume_from.path.stat().st_mtime) * speedup
            t_resume = resume_point(resume_from).t_s + away_s
            clock = ScaledClock(speedup, start_unix_s=None if unix0 is None else unix0 + t_resume)
        tlog_name = _next_segment_name(out_dir)
    elif clock_factory is not None:
        clock = clock_factory(None)
    else:
        clock = emulator.clock if emulator is not None else ScaledClock(speedup)
    fleet = Fleet(clock, stale_s=ln.stale_s, lost_s=ln.lost_s)
    tlog = TlogWriter(out_dir / tlog_name)
    urls = [emulator.gcs_url] if emulator is not None else list(connect or [])
    t0_mission = clock.now() - t_resume  # the clock's reading at mission time 0 (resumed: long ago)
    t_start = [clock.now()]  # event times: from the session start, then from the mission's

    live = None
    server = None
    if dashboard is not None:
        from gcs.dashboard.live import LiveSource
        from gcs.dashboard.server import DashboardError, DashboardServer, parse_bind

        live = LiveSource()
        try:
            server = DashboardServer(live, *parse_bind(dashboard), tiles=dashboard_tiles)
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
    from gcs.outputs.summary import clock_origin  # (gcs.outputs draws: imported when flying)

    event(f"pre-flight: {clock_origin(clock.unix_s(), 'the ground station started')}; "
          "the mission clock starts with the mission")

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
            if resume_from is not None:
                record = await _resume(cfg, fleet, resume_from, t0_mission, display, event, hook,
                                       on_start, live, where=", ".join(urls))
            else:
                header = {"links": urls, "speedup": speedup, "emulated": sim is not None,
                          "sim_clock": sim_clock,
                          "signing_key_file": key_file, "forward": list(forward or ln.forward or []),
                          "tlogs": [TLOG_NAME]}
                record = await _fly(cfg, fleet, clock, sim, truth, display, event, algorithm, hook,
                                    on_start, live, outline, where=", ".join(urls), out_dir=out_dir,
                                    header=header, go=go or ("auto" if sim is not None else "operator"),
                                    allow_fewer=allow_fewer, on_gate=on_gate)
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
        t_start.__setitem__(0, clock.now() if resume_from is None else t0_mission)
        if control is not None and resume_from is None:  # --fail/--cut count from here too
            control.send(f"origin {clock.now()!r}")
        # the wall clock's UTC (at speed-up the flight clock's "Unix time" runs ahead of it);
        # a resumed mission started in the journal's past: its time on the flight clock
        started_utc = time.time() if resume_from is None else clock.unix_s() - (clock.now() - t_start[0])
        event(f"mission start: {clock_origin(started_utc)}")

    try:
        try:
            await fleet.run(extra=extra)
        except* _Stop:
            pass
    finally:
        display.stop()
        if server is not None:
            if isinstance(failure, FlightError):
                await server.close(f"the flight did not go: {failure}")
            else:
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
    record.extra.setdefault("links", {link.url: vars(link.stats).copy() for link in links})
    record.extra["tlog"] = tlog_name
    if resume_from is None:
        write_run_folder(record, out_dir, tlog=out_dir / TLOG_NAME)
    else:
        _write_resumed_outputs(record, out_dir, write_run_folder)
    return record


def _next_segment_name(out_dir: Path) -> str:
    """``flight.2.tlog``, ``flight.3.tlog``, ...: the first name not taken."""
    k = 2
    while (out_dir / f"flight.{k}.tlog").exists():
        k += 1
    return f"flight.{k}.tlog"


def _segments(out_dir: Path) -> list[Path]:
    """The run's tlog segments in the order they were written."""
    more = sorted(out_dir.glob("flight.*.tlog"), key=lambda p: int(p.name.split(".")[1])
                  if p.name.split(".")[1].isdigit() else 0)
    return [p for p in [out_dir / TLOG_NAME, *more] if p.is_file()]


def _write_resumed_outputs(record: FlightRecord, out_dir: Path, write_run_folder) -> None:
    """The outputs of a resumed mission cover all of it: the tables are read from every tlog
    segment in order (as one log: the stamps continue), and outputs of an earlier ground
    station of this run (one that ended before its survey did) make way for these."""
    import shutil
    import tempfile

    from gcs.outputs import FILE_NAMES

    for name in FILE_NAMES.values():  # only files this product writes under its own names
        (out_dir / name).unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="locus-resume-") as tmp:
        joined = Path(tmp) / TLOG_NAME
        with open(joined, "wb") as dst:
            for part in _segments(out_dir):
                with open(part, "rb") as src:
                    shutil.copyfileobj(src, dst)
        write_run_folder(record, out_dir, tlog=joined)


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
               on_runner, on_mission_start=lambda: None, live=None, outline=None, where: str = "",
               out_dir: Path | None = None, header: dict | None = None, go: str = "auto",
               allow_fewer: bool = False, on_gate=None):
    m, pf = cfg.mission, cfg.preflight
    expect = m.expect_vehicles or len(m.vehicles) or (sim.vehicles if sim is not None else 0)
    gate = PreflightGate(expect or None)
    if live is not None:
        live.preflight = gate
    if on_gate is not None:
        on_gate(gate)
    passed, report, extra = await _until_go(cfg, fleet, clock, display, event, gate, expect, where,
                                            go=go, allow_fewer=allow_fewer)
    pre = cfg.preflight_settings()
    pre_params = preflight_params(pre)
    origin = tuple(m.origin) if m.origin else fleet.vehicles[passed[0]].home
    frame = LocalFrame(GlobalPoint(*origin))
    record = FlightRecord(origin=tuple(float(x) for x in origin), preflight=report,
                          preflight_params=pre_params)
    record.extra["preflight"] = extra
    record.algorithm = algorithm or m.algorithm
    if sim is not None:
        record.true_max_xy_m = _sim_truth(sim, truth, frame)
    rng = np.random.default_rng(m.seed)
    strategy = build_strategy(cfg.strategy_config(record.algorithm), rng, passed)
    settings = cfg.runner_settings()
    journal = recorder = None
    if out_dir is not None:  # the mission journal: what a restarted ground station resumes from
        try:
            journal = JournalWriter(out_dir / JOURNAL_NAME, {
                "strategy": record.algorithm, "seed": m.seed, "roster": passed,
                "origin": list(record.origin), "config": cfg.to_dict(), **(header or {})})
        except JournalError as exc:
            raise FlightError(str(exc)) from None
        # the journal keeps the flight clock (simulated at speed-up); the tlog is stamped
        # with the wall clock, as every other tool stamps its own: wall_unix_s joins the two
        recorder = JournalRecorder(journal, start_t_s=0.0, unix_s=clock.unix_s, clock_s=clock.now,
                                   wall_unix_s=time.time, speedup=clock.speedup)
    runner = MissionRunner(fleet, strategy, passed, frame, settings, record, on_event=event,
                           recorder=recorder)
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
    await _run_mission(runner, display, journal)
    if not runner.lifted and runner.takeoff_failures and not runner.killed:
        raise FlightError("no vehicle took off:" + "".join(
            f"\n  vehicle {s}: {why}" for s, why in sorted(runner.takeoff_failures.items())))
    st = strategy.status()
    record.extra["tree_at_end"] = sorted(st.tree_drones)
    record.extra["heals_done"] = st.heals
    record.extra["waypoints"] = st.waypoints
    return record


#: Wall seconds between two looks at the vehicles' readiness while waiting for the go.
PREFLIGHT_POLL_S = 0.25


def _why(r: Readiness) -> str:
    return "; ".join(f"{k}: {v}" for k, v in r.checks.items() if v != "ok")


async def _until_go(cfg, fleet: Fleet, clock, display: Display, event, gate: PreflightGate, expect: int,
                    where: str, *, go: str, allow_fewer: bool) -> tuple[list[int], dict, dict]:
    """Discovery, pre-flight and the go (see docs/user-guide.md, "The go").

    Waits (real seconds, ``mission.discover_timeout_s``) for the expected vehicles, sets
    their parameters (:func:`gcs.runner.preflight`), reads their battery failsafe and GCS
    system id, then shows their readiness (:func:`gcs.readiness.assess`) until the go:
    ``go="auto"`` (``--sim``) and ``"yes"`` (``--yes``) give it when every expected vehicle
    is ready; ``"operator"`` waits for the operator's (the terminal's ``go``, the
    dashboard's Go). After ``preflight.prearm_timeout_s`` (clock seconds) with no vehicle
    ready, or with ``--yes`` and fewer than expected ready (unless ``allow_fewer``), the
    pre-flight fails (FlightError, one line per vehicle). Returns the vehicles to fly,
    the pre-flight report (check -> "ok" or reason, per vehicle) and what it found out
    (battery failsafe, waits, who said go).
    """
    m, pf = cfg.mission, cfg.preflight
    pre = cfg.preflight_settings()

    def mine() -> list[int]:
        return sorted(s for s in fleet.vehicles if not m.vehicles or s in m.vehicles)

    def rows(sysids, extra) -> list[Readiness]:
        now = clock.now()
        return [assess(fleet.vehicles.get(s), s, now, pf.min_battery_pct, extra.get(s)) for s in sysids]

    def waited_for() -> list[int]:  # the listed vehicles are shown while they are not heard
        return sorted(set(mine()) | set(m.vehicles))

    event("waiting for vehicles")
    end = time.monotonic() + m.discover_timeout_s
    while True:
        heard = mine()
        gate.update(rows(waited_for(), {}), clock.now())
        display.preflight(gate.phase, gate.state())
        if expect and len(heard) >= expect:
            break
        if not expect and heard and all(r.ready for r in rows(heard, {})):
            break
        if time.monotonic() >= end:
            break
        await asyncio.sleep(PREFLIGHT_POLL_S)
    sysids = mine()
    if not sysids:
        heard = sorted(fleet.vehicles)
        also = f" (heard {', '.join(map(str, heard))}, not in mission.vehicles)" if heard else ""
        text = f"no vehicle heard in {m.discover_timeout_s:g} s of real time on {where}{also}"
        gate.fail(text)
        raise FlightError(text)
    if expect and len(sysids) < expect:
        missing = [s for s in m.vehicles if s not in sysids]
        event(f"only {len(sysids)} of {expect} vehicles heard in {m.discover_timeout_s:g} s of real time"
              + (f" (not heard: {', '.join(map(str, missing))})" if missing else ""))
    gate.phase = "pre-flight"
    event("pre-flight: " + preflight_params(pre)["FS_GCS_TIMEOUT"]["why"])
    extra: dict[int, dict[str, str]] = {}
    params: dict[int, dict[str, str]] = {}
    info: dict = {"battery_failsafe": {}, "waiting_s": {}, "basis": {}}
    setting = {"parameters": "being set"}

    async def prepare(s: int, k: int) -> None:
        """Vehicle ``s``'s parameters (its RTL_ALT the ``k``-th), battery failsafe, GCS id."""
        report, batt, gid = await asyncio.gather(preflight(fleet, [s], pre, first_k=k),
                                                 battery_failsafe(fleet, s),
                                                 gcs_sysid_check(fleet, s, GCS_SYSID))
        params[s] = report[s]
        checks = {key: v for key, v in report[s].items() if key != "link"}
        if gid is not None:
            checks["gcs_sysid"] = gid
        extra[s] = checks
        info["battery_failsafe"][str(s)] = batt
        event(f"vehicle {s} battery failsafe: {batt}")

    def start(s: int, k: int) -> asyncio.Task:
        extra[s] = setting  # not ready until its parameters are set
        return asyncio.ensure_future(prepare(s, k))

    tasks = [start(s, k) for k, s in enumerate(sysids)]
    t_pre = clock.now()
    shown: dict[int, tuple] = {}
    announced = timed_out = False
    try:
        while gate.go_sysids is None:
            for task in tasks:
                if task.done() and task.exception() is not None:
                    raise task.exception()
            for s in mine():  # a vehicle powered up late joins the table until the go
                if s not in sysids:
                    event(f"vehicle {s} heard: pre-flight")
                    tasks.append(start(s, len(sysids)))
                    sysids = sorted([*sysids, s])
            rs = rows(sysids, extra)
            gate.update(rs, clock.now())
            for r in rs:
                key = (r.ready, _why(r), r.basis)
                if r.checks.get("parameters") == setting["parameters"] and len(r.reasons()) == 1:
                    continue  # being set up and nothing else wrong: no news for the operator yet
                if shown.get(r.sysid) != key:
                    if (r.sysid not in shown or shown[r.sysid][2] != r.basis) and r.basis != BASIS_AUTOPILOT:
                        event(f"vehicle {r.sysid}: {r.basis}")
                    shown[r.sysid] = key
                    event(f"pre-flight vehicle {r.sysid}: " + ("ok" if r.ready else "waiting: " + _why(r)))
            display.preflight(gate.phase, gate.state())
            ready = gate.ready_sysids()
            if gate.failure is not None:  # e.g. nobody is left to say go
                raise FlightError(gate.failure)
            if ready and len(ready) >= gate.want:
                if go != "operator":
                    gate.go(by="--sim" if go == "auto" else "--yes")
                    break
                if not announced:
                    announced = True
                    event(f"all {len(ready)} vehicles ready: type go to take off (or press Go on the dashboard)")
            elif not timed_out and clock.now() - t_pre >= pre.prearm_timeout_s:
                timed_out = True
                waits = "".join(f"\n  vehicle {r.sysid}: {_why(r)}" for r in rs if not r.ready)
                if not ready:
                    text = f"no vehicle ready after {pre.prearm_timeout_s:g} s of pre-flight:{waits}"
                    gate.fail(text)
                    display.preflight(gate.phase, gate.state())
                    raise FlightError(text)
                k, n = len(ready), gate.want
                if go == "auto":
                    event(f"only {k} of {n} vehicles ready after {pre.prearm_timeout_s:g} s; flying those")
                    gate.go(fewer=True, by="--sim")
                    break
                if go == "yes":
                    if allow_fewer:
                        event(f"only {k} of {n} vehicles ready after {pre.prearm_timeout_s:g} s; flying those "
                              f"(--allow-fewer)")
                        gate.go(fewer=True, by="--yes --allow-fewer")
                        break
                    text = (f"only {k} of {n} vehicles ready after {pre.prearm_timeout_s:g} s of pre-flight "
                            f"(--allow-fewer takes off with those):{waits}")
                    gate.fail(text)
                    raise FlightError(text)
                event(f"only {k} of {n} vehicles ready after {pre.prearm_timeout_s:g} s: type go fewer to take "
                      f"off with {', '.join(map(str, ready))} (or Go with fewer on the dashboard)")
            await gate.wait_go(PREFLIGHT_POLL_S)
    finally:
        for task in tasks:  # a vehicle still being set up is not flown (it was not ready)
            task.cancel()
    passed = list(gate.go_sysids)
    rs = {r.sysid: r for r in gate.rows}
    event(f"go ({gate.go_by}): taking off with {', '.join(map(str, passed))}"
          + (f" ({len(passed)} of {gate.want} expected)" if gate.go_fewer else ""))
    for s in sysids:
        if s not in passed:
            event(f"vehicle {s} left out: {_why(rs[s]) or 'not ready at the go'}")
    report = {s: {**params.get(s, {}), **rs[s].checks} for s in sysids}
    for s in sysids:
        info["waiting_s"][str(s)] = round(gate.waiting_s(s), 1)
        info["basis"][str(s)] = rs[s].basis
    info["go"] = {"by": gate.go_by, "fewer": gate.go_fewer, "sysids": passed}
    return passed, report, info


async def _run_mission(runner: MissionRunner, display: Display, journal: JournalWriter | None,
                       resume: Resumption | None = None) -> None:
    """The runner's flight beside the display's refresh; the journal ends when the survey
    does (a crash leaves it open: that flight can be resumed)."""
    try:
        try:
            async with asyncio.TaskGroup() as group:  # a crash of the display's refresh is seen
                refresher = group.create_task(_refresh(display))
                try:
                    await runner.fly(resume)
                finally:
                    refresher.cancel()
        except ExceptionGroup as eg:
            if len(eg.exceptions) == 1:
                raise eg.exceptions[0] from None
            raise
        if journal is not None:
            journal.ended(runner.t(), runner.record.end_reason or "ended")
    finally:
        if journal is not None:
            journal.close()


async def _resume(cfg, fleet: Fleet, data: JournalData, t0_mission: float, display: Display, event,
                  on_runner, on_mission_start=lambda: None, live=None, where: str = ""):
    """Carry on the journalled mission ``data`` (``locus fly --resume``; see
    docs/field-guide.md, "If the ground station dies")."""
    h = data.header
    roster = [int(s) for s in h["roster"]]
    algorithm = str(h["strategy"])
    point = resume_point(data)
    event(f"resuming {data.path.parent}: {len(data.entries)} journal entries, mission time "
          f"{point.t_s:.1f} s, {len(roster)} vehicles")
    m = cfg.mission
    # Machine time: the vehicles are already up; give each a few heartbeats to be heard.
    first_heard: list[float] = []

    expected = [s for s in roster if s not in point.lost]  # the journal's lost are not waited for

    def all_heard() -> bool:
        heard = [s for s in expected if s in fleet.vehicles and fleet.vehicles[s].has_position]
        if heard and not first_heard:
            first_heard.append(time.monotonic())
        return len(heard) == len(expected) or bool(first_heard and time.monotonic() - first_heard[0] > 5.0)

    await wait_real(all_heard, m.discover_timeout_s)
    if not any(s in fleet.vehicles for s in roster):
        raise FlightError(f"no vehicle of the survey ({', '.join(map(str, roster))}) heard in "
                          f"{m.discover_timeout_s:g} s of real time on {where}")
    strategy = build_strategy(cfg.strategy_config(algorithm), np.random.default_rng(int(h["seed"])), roster)
    try:
        replay_into(strategy, data)
    except JournalError as exc:
        raise FlightError(str(exc)) from None
    origin = tuple(float(x) for x in h["origin"])
    frame = LocalFrame(GlobalPoint(*origin))
    record = FlightRecord(origin=origin, preflight={}, preflight_params={})
    record.algorithm = algorithm
    _history(record, data, frame, cfg)
    missing: dict[int, str] = {}
    for sid in roster:
        if sid in point.lost:
            continue
        v = fleet.vehicles.get(sid)
        if v is None or not v.has_position or v.link_state is LinkState.LOST:
            missing[sid] = "not heard since the restart"
        elif not v.armed or v.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
            missing[sid] = f"on the ground ({v.mode_name}, {'armed' if v.armed else 'disarmed'})"
    settings = cfg.runner_settings()
    try:
        journal = JournalWriter(data.path)
    except JournalError as exc:
        raise FlightError(str(exc)) from None
    t_resume = fleet.clock.now() - t0_mission
    journal.note(t_resume, "resumed", lost=sorted(point.lost), missing=missing,
                 modes={str(s): fleet.vehicles[s].mode_name for s in roster if s in fleet.vehicles})
    runner = MissionRunner(fleet, strategy, roster, frame, settings, record, on_event=event,
                           recorder=JournalRecorder(journal))
    record.extra["config"] = cfg.to_dict()
    record.extra["resumed"] = {"t_s": t_resume, "journal_t_s": point.t_s, "missing": missing,
                               "segments": [str(x) for x in h.get("tlogs", [TLOG_NAME])]}
    if on_runner is not None:
        on_runner(runner)
    view = _View(fleet, roster, strategy, runner)
    display.start(view)
    if live is not None:
        pf = cfg.preflight
        live.attach(view, frame, algorithm=algorithm, fence=(
            {"radius_m": pf.fence_radius_m, "alt_max_m": pf.fence_alt_max_m} if pf.fence_enable else None),
            truth=None)
    on_mission_start()
    event(f"resumed at mission time {fleet.clock.now() - t0_mission:.1f} s"
          + (f"; out: {', '.join(map(str, sorted(missing)))}" if missing else ""))
    resume = Resumption(t0_clock=t0_mission, lost=set(point.lost), outstanding=point.outstanding,
                        last_targets=point.last_targets,
                        takeoff_alt_m=_altitude(cfg.strategy_config(algorithm)), missing=missing)
    await _run_mission(runner, display, journal, resume)
    st = strategy.status()
    record.extra["tree_at_end"] = sorted(st.tree_drones)
    record.extra["heals_done"] = st.heals
    record.extra["waypoints"] = st.waypoints
    return record


def _altitude(sc) -> float:
    """The survey altitude of a strategy configuration (its take-off altitude)."""
    return float((sc.mobs if sc.algorithm == "mobs" else sc.locus).altitude_m)


def _history(record: FlightRecord, data: JournalData, frame: LocalFrame, cfg) -> None:
    """What the journal says of the mission before the restart, into the record (so the
    summary covers the whole mission): the survey's readings, losses, returns, first
    contact, and the healing episodes."""
    from gcs.journal import decisions

    contact = cfg.survey.background_ppm + cfg.survey.contact_ppm
    waypoint = 0
    for e in data.entries:
        for c in e.commands:
            if c.get("type") == "Sample":
                waypoint += 1
        obs = e.obs
        if isinstance(obs, Readings):
            for sid, (x, y), value in zip(obs.drones.tolist(), obs.xy_m.tolist(), obs.values.tolist()):
                lat, lon, _ = frame.to_global(x, y, 0.0)
                record.samples.append(Co2Sample(obs.t_s, int(sid), float(lat), float(lon), math.nan,
                                                float(x), float(y), float(value), 0, waypoint))
                if record.first_contact_s is None and value >= contact:
                    record.first_contact_s = obs.t_s
        elif isinstance(obs, Returns):
            record.returns.extend((obs.t_s, int(s)) for s in obs.drones.tolist())
    h = data.header
    rebuilt = build_strategy(cfg.strategy_config(str(h["strategy"])), np.random.default_rng(int(h["seed"])),
                             [int(s) for s in h["roster"]])
    story = decisions(rebuilt, data)
    record.losses.extend((x["t_s"], x["sysid"]) for x in story["losses"])
    for heal in story["heals"]:
        record.heals.append(HealEpisode(heal["start_s"], heal["end_s"], tuple(heal["lost"])))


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

