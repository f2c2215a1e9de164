"""A swarm of emulated ArduCopters in one process, on one scaled clock.

Theory of operation
-------------------
:class:`Swarm` owns the world (:class:`~mavlink_sim.world.SwarmWorld`), N
:class:`~mavlink_sim.autopilot.Vehicle` state machines, their links and a fault schedule.
Simulated time advances in fixed ticks (``tick_hz``, default 50 Hz); each tick applies
faults that are due, moves every vehicle, runs each vehicle's procedures and streams, and
sends what they produced. Between ticks the loop waits on its sockets; a message that
arrives is handled at once, at the current simulated time, so acknowledgements are prompt.

Time comes from a :class:`EmulatorClock`: simulated seconds = wall seconds x speed-up since
start. Every rate and timeout (heartbeats, failsafes, streams, faults) is in simulated
seconds. When the process cannot keep up, the loop does not run an ever-growing backlog: it
lets simulated time slip behind the requested rate and counts the slip (``stats()``), which
is how the benchmark finds the highest usable speed-up.

Each vehicle routes MAVLink between its links as ArduPilot does
(:class:`~mavlink_sim.links.Router`): its links are the GCS endpoints, its TCP server and its
companion-computer port (:meth:`Swarm.add_companion_servers`, the wired TELEM2 of a
Raspberry Pi running ``locus co2-bridge``). A companion's broadcast messages (its CO2
reading, its heartbeat, its texts) reach the GCS through the autopilot, and the GCS's reach
the companion. Link impairments and cuts model the radio: they apply to the GCS links, not
to the companion's port.

Without sockets, :meth:`Swarm.advance` steps the same loop in virtual time (tests, and the
proof that the same seed, configuration and inputs give the same trajectories).

Faults (kill, link cut, link impairment, CO2 sensor failure, battery drain) can be applied
now or scheduled at a simulated time, from Python or from ``locus sim``. Calls from other
threads are queued and applied by the loop at its next tick.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import queue
import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from locus_mavlink.ardupilot import CURRENT_FIRMWARE, FIRMWARE_GENERATIONS
from mavlink_sim import wire
from mavlink_sim.autopilot import Vehicle
from mavlink_sim.boot import SITL_EKF_READY_S, BootTimeline
from mavlink_sim.links import LinkImpairment, Router, TcpVehicleServer, UdpGcsEndpoint
from mavlink_sim.plume import Co2Sensor
from mavlink_sim.world import DYNAMICS, SwarmWorld
from missions.geo import GlobalPoint, LocalFrame

__all__ = ["Fault", "EmulatorClock", "Swarm", "SwarmConfig"]

log = logging.getLogger("mavlink_sim.swarm")

_MAX_CATCH_UP_S = 0.25  # simulated seconds of backlog before time is allowed to slip...
_MAX_CATCH_UP_WALL_S = 0.05  # ...or this much wall time, whichever is longer (at speed-up)


class EmulatorClock:
    """The emulator's simulated seconds since start: wall time x ``speedup``, less the time
    it let slip when this machine could not keep up (:meth:`slip`). (The ground station's
    own clocks are in :mod:`gcs.clock`.)

    Args:
        speedup: simulated seconds per wall second (> 0).
        monotonic: wall clock (injectable for tests).
    """

    def __init__(self, speedup: float = 1.0, monotonic: Callable[[], float] = time.monotonic):
        if not speedup > 0:
            raise ValueError(f"speed-up must be > 0, got {speedup}")
        self.speedup = speedup
        self._mono = monotonic
        self._start = monotonic()
        self.slip_s = 0.0

    def now(self) -> float:
        return (self._mono() - self._start) * self.speedup - self.slip_s

    def slip(self, sim_s: float) -> None:
        """Let simulated time fall ``sim_s`` behind the requested rate."""
        self.slip_s += sim_s

    def wall_until(self, sim_t: float) -> float:
        """Wall seconds from now until simulated time ``sim_t``."""
        return max(0.0, (sim_t - self.now()) / self.speedup)


@dataclass(frozen=True)
class Fault:
    """One fault for one vehicle, applied at simulated time ``at_s``.

    Attributes:
        kind: "kill", "cut", "impair", "sensor" or "battery".
        sysid: the vehicle.
        at_s: when (simulated seconds); None for now.
        duration_s: "cut": how long the link is down.
        drop_pct, delay_s, duplicate_pct, reorder_pct: "impair".
        remaining_pct: "battery": charge left after the drain.
    """

    kind: str
    sysid: int
    at_s: float | None = None
    duration_s: float = 0.0
    drop_pct: float = 0.0
    delay_s: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    remaining_pct: float = 0.0

    KINDS = ("kill", "cut", "impair", "sensor", "battery")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ValueError(f"unknown fault {self.kind!r}; expected one of {', '.join(self.KINDS)}")
        for name in ("drop_pct", "duplicate_pct", "reorder_pct", "remaining_pct"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise ValueError(f"{name} must be within 0..100, got {v}")
        for name in ("duration_s", "delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.at_s is not None and not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ValueError(f"fault time must be >= 0, got {self.at_s}")


@dataclass
class SwarmConfig:
    """Everything that defines an emulated swarm (and so its reproducibility).

    Attributes:
        vehicles: number of vehicles (1..254).
        home: the swarm's origin on the ground; vehicles stand on a grid around it.
        spacing_m: grid spacing of the launch points, metres.
        first_sysid: system id of vehicle 0; the others follow.
        sensor: CO2 sensor over a plume in the origin's ENU frame (None: background only).
        seed: seeds sensor noise and link impairments.
        tick_hz: physics ticks per simulated second.
        gps_lock_s: simulated seconds until vehicles have a GPS 3D fix.
        ekf_ready_s: simulated seconds after boot until the EKF uses GPS and a vehicle in
            GUIDED can arm (ArduCopter SITL: 42 s, HOME at 20 s; 0: at the GPS fix). See
            :mod:`mavlink_sim.boot`.
        firmware: parameter names of ArduCopter "4.7" (MAV_SYSID, MAV_GCS_SYSID; the
            default) or "4.5" (SYSID_THISMAV, SYSID_MYGCS).
        dynamics: horizontal flight model, "trapezoid" (the default: acceleration changes at
            once) or "arducopter" (jerk-limited at PSC_JERK_XY, as AC_PosControl; slower on
            short hops, see docs/performance.md).
        params: parameter overrides applied to every vehicle.
        signing_key: MAVLink 2 signing key (32 bytes) or None.
    """

    vehicles: int = 1
    home: GlobalPoint = field(default_factory=lambda: GlobalPoint(35.195006, -106.596133, 1528.0))
    spacing_m: float = 3.0
    first_sysid: int = 1
    sensor: Co2Sensor | None = None
    seed: int = 0
    tick_hz: float = 50.0
    gps_lock_s: float = 2.0
    ekf_ready_s: float = SITL_EKF_READY_S
    firmware: str = CURRENT_FIRMWARE
    dynamics: str = "trapezoid"
    params: dict[str, float] = field(default_factory=dict)
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.vehicles:
            raise ValueError(f"need at least one vehicle, got {self.vehicles}")
        if not 1 <= self.first_sysid or self.first_sysid + self.vehicles - 1 > 254:
            raise ValueError(
                f"system ids {self.first_sysid}..{self.first_sysid + self.vehicles - 1} "
                "must lie within 1..254"
            )
        if not self.spacing_m > 0:
            raise ValueError(f"spacing must be > 0, got {self.spacing_m}")
        if not 1 <= self.tick_hz <= 1000:
            raise ValueError(f"tick rate must be within 1..1000 Hz, got {self.tick_hz}")
        if self.firmware not in FIRMWARE_GENERATIONS:
            raise ValueError(f"firmware must be one of {', '.join(FIRMWARE_GENERATIONS)}, got {self.firmware!r}")
        self.boot_timeline()  # raises ValueError for a bad time
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {', '.join(DYNAMICS)}, got {self.dynamics!r}")

    def boot_timeline(self) -> BootTimeline:
        """When each vehicle gets its GPS fix, HOME and a position estimate."""
        return BootTimeline.arducopter(self.ekf_ready_s, self.gps_lock_s)

    def launch_points_enu_m(self) -> np.ndarray:
        """(n, 3) launch points: a square grid, row by row, starting at the origin."""
        n = self.vehicles
        cols = math.ceil(math.sqrt(n))
        k = np.arange(n)
        return np.column_stack(
            [(k % cols) * self.spacing_m, (k // cols) * self.spacing_m, np.zeros(n)]
        )


class Swarm:
    """N emulated vehicles, their links and faults, on one clock."""

    def __init__(self, config: SwarmConfig, *, clock: EmulatorClock | None = None,
                 boot_unix_s: float | None = None):
        self.config = config
        self.clock = clock
        self.dt = 1.0 / config.tick_hz
        self.t = 0.0
        self.ticks = 0
        frame = LocalFrame(config.home)
        self.world = SwarmWorld(frame, config.launch_points_enu_m(), config.sensor,
                                dynamics=config.dynamics)
        seeds = np.random.SeedSequence(config.seed).spawn(2 * config.vehicles)
        boot = time.time() if boot_unix_s is None else boot_unix_s
        self.vehicles: list[Vehicle] = []
        self.codecs: list = []
        self.links: list[LinkImpairment] = []
        timeline = config.boot_timeline()
        for k in range(config.vehicles):
            sysid = config.first_sysid + k
            self.vehicles.append(
                Vehicle(sysid, k, self.world, np.random.default_rng(seeds[2 * k]),
                        boot_unix_s=boot, boot=timeline, firmware=config.firmware,
                        params=config.params)
            )
            self.codecs.append(wire.new_codec(sysid, wire.COMPONENT_AUTOPILOT, config.signing_key))
            self.links.append(LinkImpairment(np.random.default_rng(seeds[2 * k + 1])))
        self.routers = [Router(v.sysid, wire.COMPONENT_AUTOPILOT) for v in self.vehicles]
        self.by_sysid = {v.sysid: v for v in self.vehicles}
        self.alive = [True] * config.vehicles
        self.endpoints: list = []
        self._tcp: list[TcpVehicleServer] = []
        self._companion: list = []  # one per vehicle, or none
        self._faults: list = []
        self._fault_seq = itertools.count()
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._selector: selectors.BaseSelector | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.applied_faults: list[tuple[float, Fault]] = []
        self.errors = 0

    # ------------------------------------------------------------------ links
    def add_udp_gcs(self, host: str, port: int, *, bind: tuple[str, int] = ("0.0.0.0", 0)) -> UdpGcsEndpoint:
        ep = UdpGcsEndpoint(host, port, self.config.signing_key, bind=bind)
        self.endpoints.append(ep)
        return ep

    def add_tcp_servers(self, port_base: int, host: str = "127.0.0.1") -> list[TcpVehicleServer]:
        """One TCP server per vehicle on ``port_base + 10 k`` (SITL's convention)."""
        servers = []
        try:
            for k in range(self.config.vehicles):
                servers.append(TcpVehicleServer(k, host, port_base + 10 * k, self.config.signing_key))
        except OSError:
            for s in servers:
                s.close()
            raise
        self._tcp.extend(servers)
        return servers

    def add_companion_servers(self, port_base: int, host: str = "127.0.0.1") -> list[TcpVehicleServer]:
        """One companion-computer port per vehicle, TCP on ``port_base + k`` (vehicle ``k``
        from 0): the wired TELEM port a Raspberry Pi (``locus co2-bridge``) talks to. The
        vehicle routes between it and its other links; impairments and cuts do not touch it."""
        servers = []
        try:
            for k in range(self.config.vehicles):
                srv = TcpVehicleServer(k, host, port_base + k, self.config.signing_key)
                srv.name = f"companion tcp:{host}:{port_base + k}"
                servers.append(srv)
        except OSError:
            for s in servers:
                s.close()
            raise
        self.add_companions(servers)
        return servers

    def add_companions(self, links: list) -> None:
        """Give each vehicle ``k`` the companion link ``links[k]`` (anything with
        ``send(k, frame)``, e.g. a :class:`~mavlink_sim.links.MemoryEndpoint` in virtual
        time); what it hears is handed in with :meth:`deliver` ``(k, msg, links[k])``."""
        if len(links) != self.config.vehicles or self._companion:
            raise ValueError("one companion link per vehicle, once")
        self._companion.extend(links)

    def links_of(self, k: int) -> list:
        """Vehicle ``k``'s links (the routing table's link keys), in sending order."""
        out = list(self.endpoints)
        if self._tcp:
            out.append(self._tcp[k])
        if self._companion:
            out.append(self._companion[k])
        return out

    # ------------------------------------------------------------------ faults
    def schedule(self, fault: Fault) -> None:
        """Apply ``fault`` at its time (or at the next tick); safe from any thread."""
        self.schedule_many([fault])

    def schedule_many(self, faults: list[Fault]) -> None:
        """Schedule several faults at once: those without a time apply on the same tick."""
        for fault in faults:
            if fault.sysid not in self.by_sysid:
                raise ValueError(f"no vehicle with system id {fault.sysid}")
        self._requests.put(list(faults))

    def kill(self, sysid: int, at_s: float | None = None) -> None:
        """The vehicle goes silent and stops, as a crash."""
        self.schedule(Fault("kill", sysid, at_s))

    def cut(self, sysid: int, duration_s: float, at_s: float | None = None) -> None:
        """Nothing in or out for ``duration_s``; the vehicle keeps flying."""
        self.schedule(Fault("cut", sysid, at_s, duration_s=duration_s))

    def impair(self, sysid: int, *, drop_pct: float = 0.0, delay_s: float = 0.0,
               duplicate_pct: float = 0.0, reorder_pct: float = 0.0, at_s: float | None = None) -> None:
        self.schedule(Fault("impair", sysid, at_s, drop_pct=drop_pct, delay_s=delay_s,
                            duplicate_pct=duplicate_pct, reorder_pct=reorder_pct))

    def fail_sensor(self, sysid: int, at_s: float | None = None) -> None:
        self.schedule(Fault("sensor", sysid, at_s))

    def drain_battery(self, sysid: int, remaining_pct: float, at_s: float | None = None) -> None:
        self.schedule(Fault("battery", sysid, at_s, remaining_pct=remaining_pct))

    def _take_requests(self) -> None:
        while True:
            try:
                batch = self._requests.get_nowait()
            except queue.Empty:
                return
            for fault in batch:
                at = self.t if fault.at_s is None else fault.at_s
                heapq.heappush(self._faults, (at, next(self._fault_seq), fault))

    def _apply_due_faults(self) -> None:
        while self._faults and self._faults[0][0] <= self.t + 1e-9:
            _, _, f = heapq.heappop(self._faults)
            v = self.by_sysid[f.sysid]
            k = v.index
            link = self.links[k]
            log.info("t=%.1f s: %s on vehicle %d", self.t, f.kind, f.sysid)
            self.applied_faults.append((self.t, f))
            if f.kind == "kill":
                self.alive[k] = False
                self.world.flight.stop(k)
            elif f.kind == "cut":
                link.cut_until_s = self.t + f.duration_s
            elif f.kind == "impair":
                link.drop = f.drop_pct / 100.0
                link.delay_s = f.delay_s
                link.duplicate = f.duplicate_pct / 100.0
                link.reorder = f.reorder_pct / 100.0
            elif f.kind == "sensor":
                v.fail_co2_sensor()
            elif f.kind == "battery":
                v.drain_battery(f.remaining_pct)

    # ------------------------------------------------------------------ the loop
    def _tick(self) -> None:
        self._take_requests()
        self.t = (self.ticks + 1) * self.dt
        self.ticks += 1
        self._apply_due_faults()
        self.world.step(self.dt)
        t = self.t
        for k, v in enumerate(self.vehicles):
            if self.alive[k]:
                v.tick(t)
                if v.outbox:
                    self._flush(k)
            link = self.links[k]
            if link._queue:
                for item in link.release(t):
                    self._deliver_or_send(k, item)

    def _flush(self, k: int) -> None:
        v = self.vehicles[k]
        codec = self.codecs[k]
        link = self.links[k]
        out = v.outbox
        v.outbox = []
        for msg in out:
            try:
                frame = wire.pack(msg, codec)
            except Exception:  # a message we built wrongly must not stop the swarm
                self.errors += 1
                log.exception("vehicle %d: cannot pack %s", v.sysid, msg.get_type())
                continue
            if self._companion:  # the wired companion port: no radio faults
                self._companion[k].send(k, frame)
            for item in link.admit(self.t, ("out", frame)):
                self._send(k, item[1])

    def _send(self, k: int, frame: bytes) -> None:
        """To vehicle ``k``'s GCS links (the radio side; not its companion port)."""
        for ep in self.endpoints:
            ep.send(k, frame)
        if self._tcp:
            self._tcp[k].send(k, frame)

    def _deliver_or_send(self, k: int, item) -> None:
        direction, payload = item
        if not self.alive[k]:
            return
        if direction == "out":
            self._send(k, payload)
        elif direction == "fwd":
            frame, to = payload
            to.send(k, frame)
        else:
            self._receive(k, *payload)

    def _receive(self, k: int, link, msg) -> None:
        """Vehicle ``k`` got ``msg`` on ``link`` (past the link's faults): route, handle."""
        v = self.vehicles[k]
        local = True
        # with one link there is nowhere to forward to (the usual case: no routing cost)
        if link is not None and len(self.endpoints) + bool(self._tcp) + bool(self._companion) > 1:
            local, out = self.routers[k].route(link, msg, self.links_of(k))
            if out:
                self._forward(k, msg, out)
        if local:
            v.handle(msg, self.t)
        if v.outbox:
            self._flush(k)

    def _forward(self, k: int, msg, out: list) -> None:
        """Resend ``msg``'s frame as it came (its sender's ids, sequence and signature) on
        vehicle ``k``'s links ``out``; towards the GCS through the radio's faults."""
        frame = msg.get_msgbuf()
        companion = self._companion[k] if self._companion else None
        for to in out:
            if to is companion:
                to.send(k, frame)
            else:
                for item in self.links[k].admit(self.t, ("fwd", (bytes(frame), to))):
                    self._deliver_or_send(k, item)
        self.vehicles[k].counters["forwarded"] += 1

    def deliver(self, k: int | None, msg, link=None) -> None:
        """Hand an incoming message to vehicle ``k`` (None: offer it to every vehicle),
        heard on ``link`` (one of :meth:`links_of`; None: handled, never routed)."""
        targets = range(len(self.vehicles)) if k is None else (k,)
        target_sys = getattr(msg, "target_system", 0)
        for j in targets:
            if not self.alive[j]:
                continue
            v = self.vehicles[j]
            if k is None and target_sys not in (0, v.sysid):
                continue  # addressed to another vehicle on the shared port
            if link is not None and self._companion and link is self._companion[j]:
                self._receive(j, link, msg)  # the wired companion port: no radio faults
                continue
            for item in self.links[j].admit(self.t, ("in", (link, msg))):
                self._receive(j, *item[1])

    def advance(self, duration_s: float) -> None:
        """Step simulated time by ``duration_s`` without waiting (virtual time)."""
        end = self.t + duration_s
        while self.t + self.dt <= end + 1e-9:
            self._tick()

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None,
            on_time: Callable[[float, float], None] | None = None) -> None:
        """Run in real (scaled) time until ``duration_s`` simulated seconds or ``stop``.

        ``on_time(sim_s, mono_s)`` is called after every batch of ticks with the simulated
        time reached and the ``time.monotonic()`` it was reached at (see
        :mod:`mavlink_sim.clockshare`)."""
        if self.clock is None:
            self.clock = EmulatorClock()
        stop = stop or self._stop
        sel = selectors.DefaultSelector()
        self._selector = sel
        for ep in self.endpoints:
            sel.register(ep.sock, selectors.EVENT_READ, ("udp", ep))
        for srv in [*self._tcp, *(c for c in self._companion if isinstance(c, TcpVehicleServer))]:
            sel.register(srv.listener, selectors.EVENT_READ, ("listen", srv))
            srv.on_drop = lambda sock, sel=sel: _unregister(sel, sock)
        clock = self.clock
        start_t = self.t
        # a burst (every 4 Hz stream of every vehicle on one tick) must not count as lag
        backlog = max(_MAX_CATCH_UP_S, _MAX_CATCH_UP_WALL_S * clock.speedup)
        try:
            while not stop.is_set():
                if duration_s is not None and self.t - start_t >= duration_s - 1e-9:
                    break
                now = clock.now() + start_t
                behind = now - self.t
                if behind > backlog:
                    clock.slip(behind - backlog)
                    now = self.t + backlog
                # only the ticks due now, not those falling due meanwhile: a loop that cannot
                # keep up must come back here to slip, serve its sockets and see ``stop``
                ticked = False
                while self.t + self.dt <= now:
                    self._tick()
                    ticked = True
                    if duration_s is not None and self.t - start_t >= duration_s - 1e-9:
                        break
                if ticked and on_time is not None:
                    on_time(self.t, time.monotonic())
                timeout = clock.wall_until(self.t + self.dt - start_t)
                for key, _ in sel.select(min(timeout, 0.05)):
                    self._on_readable(sel, key)
        finally:
            for key in list(sel.get_map().values()):
                sel.unregister(key.fileobj)
            sel.close()
            self._selector = None

    def _on_readable(self, sel, key) -> None:
        kind, obj = key.data
        try:
            if kind == "udp":
                for k, msg in obj.receive():
                    self.deliver(k, msg, obj)
            elif kind == "listen":
                sock = obj.accept()
                if sock is not None:
                    sel.register(sock, selectors.EVENT_READ, ("tcp", obj))
            elif kind == "tcp":
                msgs, connected = obj.receive(key.fileobj.fileno())
                for k, msg in msgs:
                    self.deliver(k, msg, obj)
        except Exception:  # never let one bad input stop the swarm
            self.errors += 1
            log.exception("error handling input on %s", getattr(obj, "name", kind))

    def start(self, duration_s: float | None = None) -> Swarm:
        """Run the loop in a background thread (stop with :meth:`stop`)."""
        if self._thread is not None:
            raise RuntimeError("swarm already running")
        self._stop.clear()
        self._thread = threading.Thread(
            target=self.run, kwargs={"duration_s": duration_s}, name="swarm", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def close(self) -> None:
        self.stop()
        for ep in self.endpoints:
            ep.close()
        for srv in [*self._tcp, *self._companion]:
            srv.close()

    def __enter__(self) -> Swarm:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ reporting
    def stats(self) -> dict:
        """Counters: simulated time, slip, link and vehicle counters."""
        links = {}
        for ep in [*self.endpoints, *self._tcp, *self._companion]:
            links[ep.name] = vars(ep.stats).copy()
        return {
            "sim_time_s": self.t,
            "slip_s": self.clock.slip_s if self.clock else 0.0,
            "errors": self.errors,
            "links": links,
            "vehicles": {v.sysid: dict(v.counters) for v in self.vehicles},
        }


def _unregister(sel: selectors.BaseSelector, sock) -> None:
    try:
        sel.unregister(sock)
    except (KeyError, ValueError):
        pass
