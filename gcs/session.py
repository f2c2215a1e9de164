"""One survey flight, end to end: links, fleet, pre-flight, the mission, outputs.

:func:`run_flight` is what ``locus fly`` does, as a coroutine the tests drive too. With a
:class:`SimSetup` it first starts the built-in emulator as a separate process (``locus
sim``: its own interpreter, so neither side's load stalls the other's heartbeats) that
sends to a fresh loopback UDP port the ground station listens on; without one it connects
to the URLs given. Everything runs in one asyncio task group (the fleet's), so the GCS
heartbeat stops when the ground station stops.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.clock import FollowingClock, ScaledClock
from gcs.display import Display
from gcs.fleet import Fleet
from gcs.link import Link, LinkError
from gcs.record import FlightRecord
from gcs.runner import MissionRunner, PreflightSettings, RunnerSettings, preflight, preflight_params
from gcs.tlog import TlogWriter
from mavlink_sim import wire
from missions.geo import GlobalPoint, LocalFrame
from missions.locus.survey import LocusSurvey
from missions.mobs import MobsSurvey

__all__ = ["FlightError", "SimSetup", "run_flight", "stop_emulator"]

log = logging.getLogger("gcs.session")

TLOG_NAME = "flight.tlog"
EMULATOR_LOG = "emulator.log"

EMULATOR_START_TIMEOUT_S = 120.0
"""Real seconds the emulator child may take to open its links and say it is ready (it
starts a Python interpreter and imports numpy and scipy: seconds on a busy laptop)."""

EMULATOR_CLOCK_LEAD_S = 0.5
"""How far (simulated seconds) the ground station's clock may run ahead of the last time
the emulator published: the emulator's own catch-up allowance at speed-up 10."""


class FlightError(Exception):
    """The flight could not start or went wrong in a way the operator must see (one line)."""


@dataclass
class SimSetup:
    """The built-in emulator for ``locus fly --sim``.

    Attributes:
        vehicles: how many.
        speedup: simulated seconds per wall second (the ground station runs on the same
            scale).
        seed: emulator seed (sensor noise, link impairments).
        faults: ``locus sim`` fault options, e.g. ``["--kill", "3@120"]``.
        source_m: plume source east, north of the home, metres.
        wind_from_deg: meteorological wind direction.
        peak_ppm, background_ppm: the plume's scale.
        plume: "smooth" or "perturbed".
        home: the swarm's origin.
        loss_pct: random frame loss on every vehicle's link (both ways).
        params: ``NAME=VALUE`` parameters for every vehicle.
    """

    vehicles: int = 10
    speedup: float = 10.0
    seed: int = 0
    faults: list[str] = field(default_factory=list)
    source_m: tuple[float, float] = (40.0, 30.0)
    wind_from_deg: float = 270.0
    peak_ppm: float = 200.0
    background_ppm: float = 420.0
    plume: str = "smooth"
    home: tuple[float, float, float] = (35.195006, -106.596133, 1528.0)
    loss_pct: float = 0.0
    params: list[str] = field(default_factory=list)

    def _plume(self):
        from gcs.cli.sim import wind_towards_rad
        from mavlink_sim.plume import NormalisedPlume

        return NormalisedPlume(source_xy_m=self.source_m, wind_dir_rad=wind_towards_rad(self.wind_from_deg),
                               perturbed=self.plume == "perturbed")

    def true_max_xy_m(self) -> tuple[float, float]:
        return self._plume().max_location_m

    def plume_outline_m(self, level: float = 0.1, extent_m: float = 400.0, cells: int = 240) -> list[list]:
        """Outlines of the plume where it is ``level`` of its peak (emulator frame, metres)."""
        import contourpy

        plume = self._plume()
        cx, cy = plume.max_location_m
        x = np.linspace(cx - extent_m, cx + extent_m, cells)
        y = np.linspace(cy - extent_m, cy + extent_m, cells)
        xx, yy = np.meshgrid(x, y)
        field = np.asarray(plume.value(xx, yy), dtype=float)
        lines = contourpy.contour_generator(xx, yy, field / np.nanmax(field)).lines(level)
        return [np.round(line, 1).tolist() for line in lines if len(line) > 2]

    def validate(self) -> None:
        """Raise ValueError naming the option for a value the emulator would refuse."""
        if not 1 <= self.vehicles <= 254:
            raise ValueError(f"--sim {self.vehicles}: between 1 and 254 vehicles")
        if not (math.isfinite(self.speedup) and 0 < self.speedup <= 100):
            raise ValueError(f"--speedup must be within (0, 100], got {self.speedup:g}")
        if not all(math.isfinite(x) for x in self.source_m):
            raise ValueError(f"--source {self.source_m[0]:g},{self.source_m[1]:g}: expected finite E,N in metres")
        if max(abs(x) for x in self.source_m) > 10_000:
            raise ValueError(f"--source {self.source_m[0]:g},{self.source_m[1]:g}: at most 10 km from home "
                             "(the emulated swarm flies within a few km)")
        if not math.isfinite(self.wind_from_deg):
            raise ValueError(f"--wind-from {self.wind_from_deg:g}: expected degrees from north")
        if not 0 <= self.loss_pct < 100:
            raise ValueError(f"--loss must be within 0..100, got {self.loss_pct:g}")
        for name in ("peak_ppm", "background_ppm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v:g}")
        lat, lon, alt = self.home
        if not (math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"home {lat:g},{lon:g},{alt:g}: latitude -90..90, longitude -180..180")

    def command(self, port: int, signing_key: str | None, duration_s: float) -> list[str]:
        lat, lon, alt = self.home
        cmd = [sys.executable, "-m", "gcs.cli", "sim", "--vehicles", str(self.vehicles),
               "--speedup", repr(self.speedup), "--gcs", f"udpout:127.0.0.1:{port}", "--seed", str(self.seed),
               "--source", f"{self.source_m[0]!r},{self.source_m[1]!r}", "--wind-from", repr(self.wind_from_deg),
               "--peak-ppm", repr(self.peak_ppm), "--background-ppm", repr(self.background_ppm),
               "--plume", self.plume, "--home", f"{lat!r},{lon!r},{alt!r}", "--quiet",
               "--duration", repr(duration_s)]
        if self.loss_pct:
            for k in range(self.vehicles):
                cmd += ["--impair", f"{k + 1}:drop={self.loss_pct!r}"]
        for p in self.params:
            cmd += ["--param", p]
        if signing_key:
            cmd += ["--signing-key", signing_key]
        return cmd + list(self.faults)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _View:
    """What the display shows, read from the live session."""

    def __init__(self, fleet: Fleet, sysids: list[int], strategy, runner: MissionRunner):
        self.fleet, self.sysids, self.strategy, self.runner = fleet, sysids, strategy, runner

    def headline(self) -> dict:
        s = self.strategy
        return {
            "t_s": self.runner.t(),
            "phase": self.runner.phase,
            "waypoints": getattr(s, "waypoints", 0),
            "best_ppm": getattr(s, "best_value", None),
            "losses": len(self.runner.record.losses),
            "heals": getattr(s, "heals", 0),
        }

    def vehicle_rows(self) -> list[dict]:
        now = self.fleet.clock.now()
        s = self.strategy
        f = getattr(s, "formation", None)
        index = {int(v): i for i, v in enumerate(getattr(s, "_vehicle", []))}
        vehicle_of = {i: v for v, i in index.items()}
        rows = []
        for sid in self.sysids:
            v = self.fleet.vehicles.get(sid)
            row: dict = {"sysid": sid}
            i = index.get(sid)
            if f is not None and i is not None and i in f:
                row["slot"] = f.slot_of(i)
                row["level"] = f.level_of(i)
                p, h = f.parent(i), f.heir(i)
                row["parent"] = vehicle_of.get(p) if p is not None else None
                row["heir"] = vehicle_of.get(h) if h is not None else None
            if v is not None:
                row.update(mode=v.mode_name, armed=v.armed, battery=v.battery_pct,
                           link=v.link_state.value, age=round(v.monitor.age_s(now), 1), co2=v.co2_ppm)
            rows.append(row)
        return rows


async def run_flight(cfg, *, out_dir: Path, connect: list[str] | None = None, sim: SimSetup | None = None,
                     display: Display | None = None, signing_key_file: str | None = None,
                     forward: list[str] | None = None, algorithm: str | None = None,
                     on_runner=None, speedup: float | None = None, dashboard: str | None = None,
                     on_dashboard=None) -> FlightRecord:
    """Fly one survey; returns its record (outputs already written to ``out_dir``).

    Args:
        cfg: the flight's configuration (:class:`gcs.config.FlyConfig`).
        out_dir: the run folder (exists, empty).
        connect: link URLs to real vehicles or a separately started emulator.
        sim: start the built-in emulator instead.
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
            key = wire.load_signing_key(key_file)
        except (OSError, ValueError) as exc:
            raise FlightError(f"signing key: {exc}") from None
    # Anything slow to compute or import happens here, before the links open: a stall of
    # the event loop at speed-up 10 would look like lost heartbeats.
    truth = sim.true_max_xy_m() if sim is not None else None
    outline = sim.plume_outline_m() if sim is not None and dashboard is not None else None
    speedup = sim.speedup if sim is not None else (speedup or 1.0)
    clock_fd = clock_reader = None
    if sim is not None:
        from mavlink_sim.clockshare import ClockReader, new_clock_file

        clock_fd = new_clock_file()
        clock_reader = ClockReader(clock_fd)
        clock = FollowingClock(speedup, clock_reader, max_lead_s=EMULATOR_CLOCK_LEAD_S)
    else:
        clock = ScaledClock(speedup)
    fleet = Fleet(clock, stale_s=ln.stale_s, lost_s=ln.lost_s)
    tlog = TlogWriter(out_dir / TLOG_NAME)
    emulator: subprocess.Popen | None = None
    urls = list(connect or [])
    if sim is not None:
        port = free_udp_port()
        urls = [f"udpin:127.0.0.1:{port}"]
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
    control: EmulatorControl | None = None
    watch: EmulatorWatch | None = None
    emulator_log = None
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
        if sim is not None:
            duration = m.max_duration_s + 600.0
            ready_r, ready_w = os.pipe()
            cmd = sim.command(port, key_file, duration) + [
                "--faults-from-stdin", "--ready-fd", str(ready_w), "--clock-fd", str(clock_fd),
                "--parent-pid", str(os.getpid())]
            emulator_log = open(out_dir / EMULATOR_LOG, "x")  # noqa: SIM115 - closed below
            try:
                emulator = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=emulator_log,
                                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                            pass_fds=(ready_w, clock_fd))
            finally:
                os.close(ready_w)
            watch = EmulatorWatch(emulator, ready_r, out_dir / EMULATOR_LOG)
            control = EmulatorControl(emulator)
            await watch.wait_ready(EMULATOR_START_TIMEOUT_S)
            event(f"emulator started: {sim.vehicles} vehicles at speed-up {sim.speedup:g}")
    except (LinkError, FlightError) as exc:
        tlog.close()
        if server is not None:
            await server.close()
        if emulator is not None:
            stop_emulator(emulator)
        if emulator_log is not None:
            emulator_log.close()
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
            stop_emulator(emulator)
            watch.close()
            emulator_log.close()
            if emulator.returncode not in (0, -signal.SIGTERM):
                log.warning("emulator exited with status %s; see %s", emulator.returncode,
                            out_dir / EMULATOR_LOG)
        if clock_reader is not None:
            clock_reader.close()
            os.close(clock_fd)
    if failure is not None:
        raise failure
    assert record is not None
    record.extra.setdefault("links", {l.url: vars(l.stats).copy() for l in links})
    record.extra["tlog"] = TLOG_NAME
    write_run_folder(record, out_dir, tlog=out_dir / TLOG_NAME)
    return record


def stop_emulator(emulator: subprocess.Popen) -> None:
    """SIGTERM the emulator child, wait up to 10 s, then kill it."""
    if emulator.poll() is None:
        emulator.send_signal(signal.SIGTERM)
    try:
        emulator.wait(timeout=10)
    except subprocess.TimeoutExpired:
        emulator.kill()
        emulator.wait()


def last_line(path: Path) -> str:
    """The last non-empty line of a log file ("" if none)."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


class EmulatorWatch:
    """The readiness handshake with the emulator child, and its end.

    The child inherits the write end of a pipe (``locus sim --ready-fd``), writes ``ready``
    once its links are open, and holds it until it exits: end of file on the read end means
    the child is gone, whenever that happens. All waits are real seconds (machine time)."""

    def __init__(self, process: subprocess.Popen, ready_fd: int, log_path: Path):
        self.process = process
        self.log_path = log_path
        self._fd = ready_fd
        self._buf = b""
        self._eof = asyncio.Event()
        self._ready = asyncio.Event()
        os.set_blocking(ready_fd, False)
        asyncio.get_running_loop().add_reader(ready_fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, 256)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            asyncio.get_running_loop().remove_reader(self._fd)
            self._eof.set()
            return
        self._buf += data
        if b"ready\n" in self._buf:
            self._ready.set()

    def exit_line(self) -> str:
        try:
            status = self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            status = None
        said = last_line(self.log_path)
        head = f"the emulator exited (status {status})" if status is not None else "the emulator closed its pipe"
        return f"{head}: {said}" if said else f"{head}; see {self.log_path}"

    async def wait_ready(self, timeout_s: float) -> None:
        """Until the child says it is ready; FlightError with its own last line if it dies
        first, or after ``timeout_s`` real seconds."""
        ready = asyncio.ensure_future(self._ready.wait())
        gone = asyncio.ensure_future(self._eof.wait())
        try:
            await asyncio.wait({ready, gone}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
        finally:
            ready.cancel()
            gone.cancel()
        if self._ready.is_set():
            return
        if self._eof.is_set():
            raise FlightError(self.exit_line())
        raise FlightError(f"the emulator did not report ready in {timeout_s:g} s of real time; "
                          f"see {self.log_path}")

    async def wait_exit(self) -> str:
        """Until the child exits; returns the line that says so."""
        await self._eof.wait()
        return self.exit_line()

    def close(self) -> None:
        if not self._eof.is_set():
            try:
                asyncio.get_running_loop().remove_reader(self._fd)
            except RuntimeError:
                pass
        try:
            os.close(self._fd)
        except OSError:
            pass


class EmulatorControl:
    """Faults for the running emulator, applied now: ``send("kill 3")``, ``send("kill 5,6")``
    (same tick), ``send("cut 2 30")`` (see ``locus sim --faults-from-stdin``)."""

    def __init__(self, process: subprocess.Popen):
        self._process = process

    def send(self, line: str) -> None:
        if self._process.stdin is not None and self._process.poll() is None:
            try:
                self._process.stdin.write(line.strip() + "\n")
                self._process.stdin.flush()
            except (BrokenPipeError, OSError):
                log.warning("emulator gone: fault %r not sent", line)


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


async def _fly(cfg, fleet: Fleet, clock, sim: SimSetup | None, truth, display: Display, event, algorithm,
               on_runner, on_mission_start=lambda: None, live=None, outline=None, where: str = ""):
    m, sv, pf = cfg.mission, cfg.survey, cfg.preflight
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
    pre = PreflightSettings(
        min_battery_pct=pf.min_battery_pct, fs_gcs_enable=pf.fs_gcs_enable, fs_gcs_timeout_s=pf.fs_gcs_timeout_s,
        gcs_lost_s=cfg.links.lost_s,  # FS_GCS_TIMEOUT >= LOST + margin (runner.fs_gcs_timeout)
        fence_enable=pf.fence_enable, fence_radius_m=pf.fence_radius_m, fence_alt_max_m=pf.fence_alt_max_m,
        rtl_alt_base_m=pf.rtl_alt_base_m, rtl_alt_step_m=pf.rtl_alt_step_m)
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
    strategy = _strategy(cfg, record.algorithm, rng, passed)
    settings = RunnerSettings(acceptance_m=sv.acceptance_m, sample_timeout_s=sv.sample_timeout_s,
                              end=m.end, max_duration_s=m.max_duration_s,
                              contact_ppm=sv.background_ppm + sv.contact_ppm)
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
    refresher = asyncio.ensure_future(_refresh(display))
    on_mission_start()  # event times from here on match the summary's
    try:
        await runner.fly()
    finally:
        refresher.cancel()
    record.extra["tree_at_end"] = sorted(int(x) for x in getattr(strategy, "tree_drones", []))
    record.extra["heals_done"] = int(getattr(strategy, "heals", 0))
    record.extra["waypoints"] = int(getattr(strategy, "waypoints", 0))
    return record


def _dashboard_truth(sim: SimSetup | None, record: FlightRecord, outline) -> dict | None:
    """The true maximum and the plume's outline in the survey's frame (emulated flights)."""
    if sim is None or record.true_max_xy_m is None:
        return None
    tx, ty = record.true_max_xy_m
    ex, ey = sim.true_max_xy_m()  # the same point in the emulator's frame: shift the outline
    dx, dy = tx - ex, ty - ey
    shifted = [[[round(x + dx, 1), round(y + dy, 1)] for x, y in line] for line in outline or []]
    sx, sy = sim.source_m
    return {"max_xy_m": [tx, ty], "source_xy_m": [sx + dx, sy + dy], "outline_m": shifted}


def _sim_truth(sim: SimSetup, truth: tuple[float, float], frame: LocalFrame) -> tuple[float, float]:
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


def _strategy(cfg, algorithm: str, rng: np.random.Generator, sysids: list[int]):
    if algorithm == "mobs":
        return MobsSurvey(cfg.mobs_config(), rng, sysids)
    return LocusSurvey(cfg.locus_config(), rng, sysids)
