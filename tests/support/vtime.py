"""A fleet and a clock in virtual time, for unit tests of :mod:`gcs.runner` (no sockets).

:func:`run_virtual` runs a coroutine on an event loop whose clock jumps to the next timer
whenever nothing is ready (trio's ``MockClock(autojump_threshold=0)``), so a 300 s flight
takes milliseconds of wall time and nothing depends on this machine's speed.

:class:`FakeFleet` has the parts of :class:`gcs.fleet.Fleet` the runner uses, over point-mass
vehicles: commands answer after ``ack_s`` (or :attr:`FakeFleet.drops` makes the next ones
time out after ``timeout_s``, sent four times as :meth:`Fleet.command` with its retries would),
GUIDED targets are flown at ``speed_m_s``, RTL and LAND descend and disarm, a CO2 reading
comes every 0.2 s, and :meth:`FakeFleet.silence` stops a vehicle's heartbeat so that the real
:class:`gcs.fleet.LinkMonitor` turns it STALE and LOST. Every command sent is logged in
:attr:`FakeFleet.sent` as (t, sysid, name, value).
"""

from __future__ import annotations

import asyncio
import math
import selectors
from collections import defaultdict

import numpy as np

from gcs.fleet import CommandResult, LinkMonitor, LinkState, VehicleState
from mavlink_sim.wire import CopterMode
from mavlink_sim.wire import mavlink as M
from missions.geo import GlobalPoint, LocalFrame

__all__ = ["FakeFleet", "VirtualClock", "run_virtual"]

ORIGIN = (37.7510, 14.9934, 2900.0)


class _JumpingSelector(selectors.DefaultSelector):
    """A selector that never waits: it tells the loop how long it would have slept."""

    def __init__(self):
        super().__init__()
        self.loop = None

    def select(self, timeout=None):
        events = super().select(0)
        if not events and timeout is not None and timeout > 0:
            self.loop.virtual_s += timeout
        elif not events and timeout is None:
            raise RuntimeError("virtual time: deadlock (nothing scheduled, nothing ready)")
        return events


class _VirtualLoop(asyncio.SelectorEventLoop):
    def __init__(self):
        selector = _JumpingSelector()
        super().__init__(selector)
        selector.loop = self
        self.virtual_s = 0.0

    def time(self) -> float:
        return self.virtual_s


def run_virtual(coro, limit_s: float = 10_000.0):
    """Run ``coro`` in virtual time; fail if it needs more than ``limit_s`` virtual seconds."""
    loop = _VirtualLoop()
    try:
        return loop.run_until_complete(asyncio.wait_for(coro, limit_s))
    finally:
        loop.close()


class VirtualClock:
    """The runner's clock on the virtual loop (speed-up 1: clock seconds are loop seconds)."""

    speedup = 1.0

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    def unix_s(self) -> float:
        return 1_700_000_000.0 + self.now()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


class FakeFleet:
    def __init__(self, n: int = 3, *, stale_s: float = 2.5, lost_s: float = 5.0, ack_s: float = 0.05,
                 timeout_s: float = 4.0, speed_m_s: float = 5.0, field=None):
        self.clock = VirtualClock()
        self.frame = LocalFrame(GlobalPoint(*ORIGIN))
        self.stale_s, self.lost_s = stale_s, lost_s
        self.ack_s, self.timeout_s, self.speed_m_s = ack_s, timeout_s, speed_m_s
        self.tries = 4  # one send and 3 retries per Fleet.command
        self.field = field or (lambda x, y: 420.0 + 30.0 * math.exp(-((x - 20) ** 2 + (y - 10) ** 2) / 200.0))
        self.on_link_state: list = []
        self.on_other_gcs: list = []
        self.other_gcs: dict = {}
        self.vehicles: dict[int, VehicleState] = {}
        self.xyz: dict[int, np.ndarray] = {}
        self.target: dict[int, np.ndarray] = {}
        self.sent: list[tuple[float, int, str, object]] = []
        #: (sysid, name) -> how many of the next such commands go unanswered (TIMEOUT)
        self.drops: dict[tuple[int, str], int] = defaultdict(int)
        #: (sysid, name) -> a final answer the vehicle gives every time (e.g. DENIED)
        self.refuse: dict[tuple[int, str], CommandResult] = {}
        self.silent: set[int] = set()
        self.params: dict[int, dict[str, float]] = defaultdict(dict)
        for k in range(n):
            sid = k + 1
            v = VehicleState(sid, None, None, LinkMonitor(0.0, stale_s, lost_s))
            v.mode, v.gps_fix, v.battery_pct = int(CopterMode.STABILIZE), M.GPS_FIX_TYPE_3D_FIX, 100.0
            v.landed_state = M.MAV_LANDED_STATE_ON_GROUND
            self.vehicles[sid] = v
            self.xyz[sid] = np.array([2.0 * k, 0.0, 0.0])
            v.home = self._global(self.xyz[sid])
            self._publish(sid, 0)
        self._task: asyncio.Task | None = None

    # ------------------------------------------------------------------ world
    def _global(self, xyz) -> tuple[float, float, float]:
        lat, lon, alt = self.frame.to_global(float(xyz[0]), float(xyz[1]), 0.0)
        return float(lat), float(lon), float(alt)

    def _publish(self, sid: int, boot_ms: int) -> None:
        v, p = self.vehicles[sid], self.xyz[sid]
        v.lat_deg, v.lon_deg, _ = self._global(p)
        v.alt_rel_m = float(p[2])
        v.position_boot_ms = boot_ms
        v.positions.append((boot_ms, v.lat_deg, v.lon_deg, v.alt_rel_m))

    def start(self) -> None:
        self._task = asyncio.ensure_future(self._tick_loop())

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()

    async def _tick_loop(self, dt: float = 0.1) -> None:
        k = 0
        while True:
            await asyncio.sleep(dt)
            k += 1
            now = self.clock.now()
            boot_ms = int(now * 1000)
            for sid, v in self.vehicles.items():
                self._move(sid, v, dt)
                if sid in self.silent:
                    change = v.monitor.update(now)
                else:
                    change = v.monitor.heartbeat(now) if k % 10 == 0 else v.monitor.update(now)
                self._publish(sid, boot_ms)
                if k % 2 == 0 and sid not in self.silent:
                    x, y, _ = self.xyz[sid]
                    v.co2_ppm, v.co2_boot_ms = self.field(x, y), boot_ms
                if change is not None:
                    for cb in list(self.on_link_state):
                        cb(v, change)

    def _move(self, sid: int, v: VehicleState, dt: float) -> None:
        p = self.xyz[sid]
        if not v.armed:
            return
        if v.mode == CopterMode.RTL:
            home = np.array([p[0], p[1], 0.0]) if math.hypot(p[0], p[1]) < 0.1 else np.array([0.0, 0.0, p[2]])
            goal = home
        elif v.mode == CopterMode.LAND:
            goal = np.array([p[0], p[1], 0.0])
        else:
            goal = self.target.get(sid, p)
        d = goal - p
        dist = float(np.linalg.norm(d))
        step = self.speed_m_s * dt
        self.xyz[sid] = goal.copy() if dist <= step else p + d / dist * step
        if self.xyz[sid][2] > 0.2:
            v.landed_state = M.MAV_LANDED_STATE_IN_AIR
        elif v.mode in (CopterMode.RTL, CopterMode.LAND) and self.xyz[sid][2] <= 0.01:
            v.armed = False
            v.landed_state = M.MAV_LANDED_STATE_ON_GROUND

    # ------------------------------------------------------------------ faults
    def silence(self, sysid: int) -> None:
        self.silent.add(sysid)

    def speak(self, sysid: int) -> None:
        self.silent.discard(sysid)

    # ------------------------------------------------------------------ the Fleet API
    async def _command(self, sysid: int, name: str, value, effect) -> CommandResult:
        v = self.vehicles.get(sysid)
        if v is None or v.link_state is LinkState.LOST:
            return CommandResult.NOT_CONNECTED
        self.sent.append((self.clock.now(), sysid, name, value))
        if sysid in self.silent or self.drops[(sysid, name)] > 0:
            if self.drops[(sysid, name)] > 0:
                self.drops[(sysid, name)] -= 1
            # Fleet.command's own tries: the same command again every timeout_s / tries
            for _ in range(self.tries - 1):
                await asyncio.sleep(self.timeout_s / self.tries)
                self.sent.append((self.clock.now(), sysid, name, value))
            await asyncio.sleep(self.timeout_s / self.tries)
            return CommandResult.TIMEOUT
        await asyncio.sleep(self.ack_s)
        if (sysid, name) in self.refuse:
            return self.refuse[(sysid, name)]
        effect(v)
        return CommandResult.ACCEPTED

    def names(self, name: str, *, after_s: float = -math.inf, sysid: int | None = None) -> list:
        return [(t, s, n, x) for t, s, n, x in self.sent
                if n == name and t >= after_s and (sysid is None or s == sysid)]

    async def set_mode(self, sysid: int, mode) -> CommandResult:
        mode = int(mode)

        def effect(v):
            v.mode = mode
            if mode == CopterMode.GUIDED:
                self.target[sysid] = self.xyz[sysid].copy()
        return await self._command(sysid, "mode", CopterMode(mode).name, effect)

    async def arm(self, sysid: int) -> CommandResult:
        return await self._command(sysid, "arm", 1, lambda v: setattr(v, "armed", True))

    async def disarm(self, sysid: int, *, force: bool = False) -> CommandResult:
        return await self._command(sysid, "disarm", force, lambda v: setattr(v, "armed", False))

    async def takeoff(self, sysid: int, alt_m: float) -> CommandResult:
        def effect(v):
            p = self.xyz[sysid]
            self.target[sysid] = np.array([p[0], p[1], alt_m])
        return await self._command(sysid, "takeoff", alt_m, effect)

    async def set_param(self, sysid: int, name: str, value: float, **_) -> CommandResult:
        return await self._command(sysid, f"param {name}", value,
                                   lambda v: self.params[sysid].__setitem__(name, float(value)))

    def goto_global(self, sysid: int, lat_deg: float, lon_deg: float, alt_rel_m: float) -> bool:
        v = self.vehicles.get(sysid)
        if v is None or sysid in self.silent:
            return False
        x, y, _ = self.frame.to_local(lat_deg, lon_deg, self.frame.origin.alt_amsl_m)
        if v.mode == CopterMode.GUIDED and v.armed:
            self.target[sysid] = np.array([float(x), float(y), float(alt_rel_m)])
        return True

    async def catch_up(self) -> None:
        """Nothing waits in a socket here: every message is delivered when it is made."""

    async def each(self, sysids, op):
        sysids = list(sysids)
        results = await asyncio.gather(*(op(s) for s in sysids))
        return dict(zip(sysids, results))

    async def wait_for(self, predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
        end = self.clock.now() + timeout_s
        while True:
            if predicate():
                return True
            if self.clock.now() >= end:
                return False
            await asyncio.sleep(poll_s)


# --- the flight core without its shell: a synchronous fleet in virtual time ----------------


class ScriptedFleet:
    """Vehicles for :class:`gcs.core.FlightCore` alone: no asyncio, no sockets, no clock.

    :meth:`run` steps the core every ``dt_s`` of virtual time: it builds a
    :class:`~gcs.core.FleetSnapshot`, calls ``core.step`` and carries the actions out at
    once (a take-off goes through, a mode change lands or brings home a vehicle). Hops are
    rest-to-rest point-mass flights (:class:`mavlink_sim.dynamics.PointMass`, the batch
    simulator's physics); a CO2 reading comes every step, ``field(x, y)`` at the position.
    :meth:`lose` makes a vehicle fail now: it stops, and the core is told it is LOST.

    Args:
        core: the core to drive (its ``frame`` converts the targets back to local).
        field: the readings at local ``(x, y)`` (arrays, one per vehicle, or a scalar).
        speed_m_s, accel_m_s2: the point-mass limits.
    """

    def __init__(self, core, field, *, speed_m_s: float = 5.0, accel_m_s2: float = 2.5, dt_s: float = 1 / 16):
        from mavlink_sim.dynamics import PointMass

        self.core, self.field, self.dt_s = core, field, dt_s
        self.body = PointMass(speed_m_s, accel_m_s2)
        self.t_s = 0.0
        self.pos = {s: np.zeros(3) for s in core.sysids}
        self.hop: dict[int, tuple[np.ndarray, np.ndarray, float, float]] = {}  # from, to, t0, d
        self.out: set[int] = set()  # failed, landed or sent home: no more telemetry used
        self.actions: list = []
        self.started = False

    def _target(self, lat: float, lon: float, alt: float) -> np.ndarray:
        x, y, _ = self.core.frame.to_local(lat, lon, self.core.frame.origin.alt_amsl_m)
        return np.array([float(x), float(y), alt])

    def _fly(self, sid: int, to: np.ndarray) -> None:
        if sid in self.out:
            return
        hop = self.hop.get(sid)
        if hop is not None and float(np.abs(hop[1] - to).max()) <= 1e-6:
            return  # a re-send of the same target
        frm = self.where(sid)
        self.pos[sid] = frm
        self.hop[sid] = (frm, to, self.t_s, float(np.linalg.norm(to - frm)))

    def where(self, sid: int) -> np.ndarray:
        hop = self.hop.get(sid)
        if hop is None or sid in self.out:
            return self.pos[sid].copy()
        frm, to, t0, d = hop
        if d == 0:
            return to.copy()
        s = float(self.body.travelled_m(d, self.t_s - t0))
        return frm + (to - frm) * min(1.0, s / d)

    def carry_out(self, actions) -> None:
        from gcs.core import Event, SendTargets, SetMode, StartTakeOff, TakeBack

        for a in actions:
            self.actions.append(a)
            if isinstance(a, SendTargets):
                for sid, lat, lon, alt in a.targets:
                    self._fly(sid, self._target(lat, lon, alt))
            elif isinstance(a, StartTakeOff):
                self._fly(a.sysid, np.array([*self.where(a.sysid)[:2], a.alt_m]))
                self.core.took_off(a.sysid, self.where(a.sysid), self.t_s)
            elif isinstance(a, SetMode):
                self.pos[a.sysid] = self.where(a.sysid)
                self.out.add(a.sysid)
            elif isinstance(a, TakeBack):
                self.carry_out(self.core.rejoined(a.sysid, self.where(a.sysid), self.t_s))
            else:
                assert isinstance(a, Event)

    def lose(self, sid: int) -> None:
        """``sid`` fails now (it stops where it is) and its link is LOST."""
        self.pos[sid] = self.where(sid)
        self.out.add(sid)
        self.core.mark_lost(sid)

    def snapshot(self):
        from gcs.core import FleetSnapshot, VehicleSnapshot

        frame = self.core.frame
        out = {}
        boot_ms = round(self.t_s * 1000) + 1
        sids = list(self.core.sysids)
        xyz = np.array([self.where(sid) for sid in sids])
        values = np.broadcast_to(np.asarray(self.field(xyz[:, 0], xyz[:, 1]), dtype=float), len(sids))
        fixes: dict[int, tuple[float, float, float]] = {}
        awaiting = [k for k, sid in enumerate(sids) if sid in self.core.awaiting_sample]
        if awaiting:  # where the reading was taken: only the core's readings need it
            a = xyz[awaiting]
            lat, lon, _ = frame.to_global(a[:, 0], a[:, 1], np.zeros(len(a)))
            for j, k in enumerate(awaiting):
                fixes[sids[k]] = (float(np.atleast_1d(lat)[j]), float(np.atleast_1d(lon)[j]), float(a[j, 2]))
        for k, sid in enumerate(sids):
            p = xyz[k]
            fix = fixes.get(sid)
            out[sid] = VehicleSnapshot(
                sid, p, connected=sid not in self.out, co2_boot_ms=boot_ms, position_boot_ms=boot_ms,
                co2_ppm=float(values[k]), co2_fix=fix, alt_rel_m=float(p[2]))
        return FleetSnapshot(self.t_s, out)

    def run(self, until=lambda: False, limit_s: float = 3000.0) -> None:
        """Start the mission (the first time) and step it until ``until()``, the
        strategy's end or ``limit_s`` virtual seconds."""
        if not self.started:
            self.started = True
            self.carry_out(self.core.start(0.0))
        while self.core.done is None and not until() and self.t_s < limit_s:
            self.t_s += self.dt_s
            self.carry_out(self.core.step(self.snapshot()))
