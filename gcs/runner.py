"""The mission runner: flies an unchanged ``missions/`` strategy over a MAVLink fleet.

Theory of operation
-------------------
The runner is the live driver of a mission strategy (LoCUS or MoBS), in two parts: the
decisions are :class:`gcs.core.FlightCore`'s, a synchronous ``step(snapshot) -> actions``
with no I/O; :class:`MissionRunner` is its async shell, which builds the snapshots from the
:class:`~gcs.fleet.Fleet`, carries the actions out as MAVLink, and runs everything it starts
(take-offs, mode changes and their retries, take-backs, the bring-down) in one
:class:`asyncio.TaskGroup`, so no task's crash goes unseen. Together they turn telemetry
into the strategy's observations and its commands into MAVLink, on the fleet's clock:

* ``TakeOff``: GUIDED, arm, NAV_TAKEOFF for each drone (concurrently); a drone that
  cannot take off is reported lost. An arm the autopilot refuses (ArduCopter answers
  FAILED and says why in an "Arm: ..." text while its pre-arm checks fail) is tried again
  every ``arm_retry_s`` until ``prearm_timeout_s``; the failure names the autopilot's
  reason.
* Commands on a lossy radio: every take-off step, mode change and parameter set is
  retried at the operation level (:func:`retry`: backoff, bounded by a deadline in
  vehicle-clock seconds) on top of :meth:`Fleet.command`'s own per-try retries, for as
  long as the vehicle's heartbeat lives. A vehicle is left out of the survey only when it
  says no, its heartbeat is LOST, or the deadline passes; it is reported once per change
  of its state, never once per poll.
* ``GoTo``: local ENU targets become ``SET_POSITION_TARGET_GLOBAL_INT`` (pymap3d,
  altitude above each vehicle's home), re-sent every ``retarget_s`` until the drone
  arrives, so a lost packet never strands it. A drone has *arrived* when its reported
  position is within ``acceptance_m`` of the target; a formation move is reported as one
  :class:`~missions.protocol.Arrivals` batch when its last live member arrives.
* ``Sample``: the next ``NAMED_VALUE_FLOAT "CO2"`` reported after the request, paired with
  the position at the nearest ``time_boot_ms``. A drone whose reading does not come within
  ``sample_timeout_s`` is taken out of the survey (reported lost, sent home).
* ``Hold``: target = where it is. ``Land``: RTL (staggered RTL_ALT set in pre-flight) or
  LAND in place. ``MissionDone``: the estimate is recorded and the swarm brought down.
* Link state LOST becomes :class:`~missions.protocol.Losses` (every vehicle that went LOST
  in the same watchdog pass in one batch, so LoCUS applies Outer-Level First); a LOST
  vehicle whose heartbeat returns while flying is put back in GUIDED and reported in
  :class:`~missions.protocol.Returns` (one that never got off the ground is taken off
  first).
* The end: :func:`gcs.record.judge` says whether the maximum was found (the strategy's
  convergence rule with two or more vehicles live) or why not. ``kill`` disarms every
  vehicle at once and cancels everything of ours under way: nothing is switched to RTL
  after it, and the record says which vehicles acknowledged the disarm.

The strategy itself never sees MAVLink, the clock or the sockets, so the same strategy
object also runs in the batch simulator and in replay.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np

from gcs.core import (
    Action,
    BatterySettings,
    CoreSettings,
    Event,
    FleetSnapshot,
    FlightCore,
    Recorder,
    SendTargets,
    SetMode,
    StartTakeOff,
    TakeBack,
    VehicleSnapshot,
)
from gcs.fleet import CommandResult, Fleet, LinkState, VehicleState, co2_sensor_name
from gcs.record import FlightRecord, judge
from locus_mavlink.ardupilot import BATT_FS_ACTIONS, CopterMode, param_spellings
from locus_mavlink.codec import mavlink as M
from missions.geo import LocalFrame
from missions.protocol import Strategy

__all__ = ["FS_GCS_TIMEOUT_MAX_S", "FS_GCS_TIMEOUT_MIN_S", "RETRYABLE", "MissionRunner", "Resumption",
           "PreflightSettings", "RetryPolicy", "RunnerSettings", "battery_failsafe", "fs_gcs_timeout",
           "gcs_sysid_check", "preflight", "preflight_params", "read_param", "retry"]

log = logging.getLogger("gcs.runner")


#: Answers worth asking again: nothing came back, or the vehicle said "not now". A refusal
#: (DENIED, FAILED, UNSUPPORTED) is final, and NOT_CONNECTED means the heartbeat is LOST.
RETRYABLE = frozenset({CommandResult.TIMEOUT, CommandResult.NOT_VERIFIED,
                       CommandResult.TEMPORARILY_REJECTED, CommandResult.IN_PROGRESS})


@dataclass(frozen=True)
class RetryPolicy:
    """Operation-level retries, vehicle-clock seconds.

    Each try is a whole :meth:`Fleet.command` (itself up to ``links.command_retries`` + 1
    sends); between tries the runner waits ``backoff_s``, doubling up to ``max_backoff_s``,
    and gives up once the next try would start after ``deadline_s``.
    """

    deadline_s: float = 30.0
    backoff_s: float = 1.0
    max_backoff_s: float = 8.0


async def retry(fleet: Fleet, sysid: int, op: Callable[[], Awaitable[CommandResult]], policy: RetryPolicy,
                *, stop: Callable[[], bool] = lambda: False) -> CommandResult:
    """``op()`` until it is ok, gets a final answer, the vehicle's link is LOST, ``stop()``
    holds, or ``policy.deadline_s`` (vehicle clock) has passed; returns the last result.

    ``stop`` is checked before every try, so nothing is sent once it holds (after a kill).
    """
    end = fleet.clock.now() + policy.deadline_s
    delay = policy.backoff_s
    while True:
        if stop():
            return CommandResult.CANCELLED
        res = await op()
        if res.ok or res not in RETRYABLE:
            return res
        v = fleet.vehicles.get(sysid)
        if v is None or v.link_state is LinkState.LOST or fleet.clock.now() + delay > end:
            return res
        log.info("vehicle %d: %s; trying again in %g s", sysid, res.value, delay)
        await fleet.clock.sleep(delay)
        delay = min(2 * delay, policy.max_backoff_s)


@dataclass(frozen=True)
class RunnerSettings:
    """How the runner flies (clock seconds and metres)."""

    acceptance_m: float = 0.3
    sample_timeout_s: float = 5.0
    retarget_s: float = 1.0
    end: str = "home"  # "home": RTL with staggered altitudes; "land": land in place
    max_duration_s: float = 3000.0
    land_timeout_s: float = 300.0
    contact_ppm: float = 421.0  # readings at or above this are plume contact
    poll_s: float = 0.05
    track_every_s: float = 1.0
    retry: RetryPolicy = RetryPolicy()  # take-off steps and mode changes
    prearm_timeout_s: float = 120.0  # a refused arm is tried again until this long after the first
    arm_retry_s: float = 2.0  # between tries of a refused arm
    kill_retry: RetryPolicy = RetryPolicy(deadline_s=10.0, backoff_s=0.5, max_backoff_s=2.0)
    # settle before sampling, leg time-outs, battery: see gcs.core.CoreSettings
    settle_speed_m_s: float = CoreSettings.settle_speed_m_s
    settle_s: float = CoreSettings.settle_s
    settle_timeout_s: float = CoreSettings.settle_timeout_s
    leg_speed_m_s: float = CoreSettings.leg_speed_m_s
    leg_margin_s: float = CoreSettings.leg_margin_s
    battery: BatterySettings = BatterySettings()


#: ArduCopter's range for FS_GCS_TIMEOUT, seconds.
FS_GCS_TIMEOUT_MIN_S = 2.0
FS_GCS_TIMEOUT_MAX_S = 120.0


@dataclass(frozen=True)
class PreflightSettings:
    """What pre-flight checks and sets.

    ``fs_gcs_timeout_s`` is the configured FS_GCS_TIMEOUT; :func:`fs_gcs_timeout` raises it
    to at least ``gcs_lost_s + fs_gcs_margin_s`` (whole seconds), so that a vehicle's own GCS
    failsafe cannot fire before the ground station declares it LOST (``links.lost_s``).
    """

    min_battery_pct: float = 60.0
    fs_gcs_enable: int = 1
    fs_gcs_timeout_s: float = 5.0
    gcs_lost_s: float = 5.0
    fs_gcs_margin_s: float = 2.0
    retry: RetryPolicy = RetryPolicy()
    fence_enable: bool = True
    fence_radius_m: float = 300.0
    fence_alt_max_m: float = 100.0
    rtl_alt_base_m: float = 15.0
    rtl_alt_step_m: float = 2.0
    rtl_cone_slope: float = 0.0
    prearm_timeout_s: float = 120.0


def fs_gcs_timeout(settings: PreflightSettings) -> tuple[float | None, str]:
    """The FS_GCS_TIMEOUT to set (seconds, or None when no legal value is safe) and why.

    The ground station declares a vehicle LOST ``gcs_lost_s`` after its last heartbeat; the
    vehicle starts its own failsafe FS_GCS_TIMEOUT after the last GCS heartbeat it heard.
    After a link cut, the vehicle's last GCS heartbeat can be up to one GCS heartbeat
    period (1 s) older than the ground station's last vehicle heartbeat, and the watchdog
    and the radio add their latency: the margin (2 s by default) covers both. A configured
    value below ``gcs_lost_s + margin`` is raised to it (rounded up to whole seconds, as
    ArduCopter's parameter steps), never lowered.
    """
    lost, margin, conf = settings.gcs_lost_s, settings.fs_gcs_margin_s, settings.fs_gcs_timeout_s
    need = max(FS_GCS_TIMEOUT_MIN_S, float(math.ceil(lost + margin - 1e-9)))
    rule = f">= LOST after {lost:g} s + {margin:g} s margin"
    if need > FS_GCS_TIMEOUT_MAX_S and conf < need:
        return None, (f"FS_GCS_TIMEOUT would have to be {need:g} s ({rule}), above ArduCopter's "
                      f"{FS_GCS_TIMEOUT_MAX_S:g} s: lower links.lost_s")
    if conf >= need:
        return conf, f"FS_GCS_TIMEOUT {conf:g} s: {rule} (preflight.fs_gcs_timeout_s)"
    return need, (f"FS_GCS_TIMEOUT {need:g} s: {rule} (raised from preflight.fs_gcs_timeout_s = "
                  f"{conf:g} s)")


def preflight_params(settings: PreflightSettings) -> dict[str, dict]:
    """What pre-flight sets on every vehicle beyond the configuration's own values, and why
    (for the events and the summary's preflight section)."""
    value, why = fs_gcs_timeout(settings)
    return {"FS_GCS_TIMEOUT": {"value_s": value, "configured_s": settings.fs_gcs_timeout_s,
                               "lost_s": settings.gcs_lost_s, "margin_s": settings.fs_gcs_margin_s,
                               "why": why}}


async def preflight(fleet: Fleet, sysids: list[int], settings: PreflightSettings, *,
                    first_k: int = 0) -> dict[int, dict[str, str]]:
    """Check (and set) each vehicle before take-off; one report per vehicle.

    Each report maps a check to ``"ok"`` or the reason it failed: link, gcs_failsafe
    (FS_GCS_ENABLE / FS_GCS_TIMEOUT set, the timeout from :func:`fs_gcs_timeout`), fence
    (FENCE_*), rtl_alt (RTL_ALT staggered: vehicle k of ``sysids`` gets base + (first_k + k)
    * step),
    rtl_cone (RTL_CONE_SLOPE: 0 by default, which turns ArduCopter's RTL cone off, so a
    return that starts near home still climbs to its own staggered RTL_ALT; mode_rtl.cpp
    caps the climb at distance x slope otherwise; a negative setting leaves it alone). Every parameter set is retried by
    ``settings.retry`` while the vehicle's heartbeat lives. Whether the vehicle is ready
    to fly (position, battery, the autopilot's own pre-arm checks) is
    :func:`gcs.readiness.assess`'s to say.
    """
    timeout_s, timeout_why = fs_gcs_timeout(settings)

    async def one(k: int, sysid: int) -> dict[str, str]:
        v = fleet.vehicles.get(sysid)
        report: dict[str, str] = {}
        if v is None or v.link_state is not LinkState.CONNECTED:
            return {"link": "not connected"}
        report["link"] = "ok"

        async def params(pairs) -> str:
            for name, value in pairs:
                res = await retry(fleet, sysid, lambda n=name, x=value: fleet.set_param(sysid, n, x),
                                  settings.retry)
                if res is not CommandResult.ACCEPTED:
                    return f"{name} not set ({res.value})"
            return "ok"

        if timeout_s is None:
            report["gcs_failsafe"] = timeout_why
        else:
            report["gcs_failsafe"] = await params([("FS_GCS_ENABLE", settings.fs_gcs_enable),
                                                   ("FS_GCS_TIMEOUT", timeout_s)])
        fence = [("FENCE_ENABLE", 1 if settings.fence_enable else 0)]
        if settings.fence_enable:
            fence += [("FENCE_RADIUS", settings.fence_radius_m), ("FENCE_ALT_MAX", settings.fence_alt_max_m)]
        report["fence"] = await params(fence)
        rtl_cm = round((settings.rtl_alt_base_m + k * settings.rtl_alt_step_m) * 100)
        report["rtl_alt"] = await params([("RTL_ALT", rtl_cm)])
        if settings.rtl_cone_slope >= 0:  # negative: left as it is
            report["rtl_cone"] = await params([("RTL_CONE_SLOPE", settings.rtl_cone_slope)])
        return report

    results = await asyncio.gather(*(one(first_k + k, s) for k, s in enumerate(sysids)))
    return dict(zip(sysids, results))


async def read_param(fleet: Fleet, sysid: int, name: str) -> tuple[str, float] | None:
    """A parameter under whichever spelling the vehicle knows (ArduPilot 4.7 renamed some:
    :func:`locus_mavlink.ardupilot.param_spellings`), as (spelling, value); None if the
    vehicle answers to none. The spellings are asked at once: an autopilot does not answer
    a name it does not have, so each one missing costs a read's whole time-out."""
    names = param_spellings(name)
    values = await asyncio.gather(*(fleet.get_param(sysid, n, retries=1) for n in names))
    for n, value in zip(names, values):
        if value is not None:
            return n, value
    return None


def _threshold(value: float | None, unit: str) -> str | None:
    return None if value is None or value <= 0 else f"{value:g} {unit}"


async def battery_failsafe(fleet: Fleet, sysid: int) -> str:
    """Which battery failsafe the vehicle has, in one line, from its BATT_FS_LOW_ACT,
    BATT_FS_CRT_ACT and their thresholds (BATT_LOW_VOLT / BATT_LOW_MAH, BATT_CRT_VOLT /
    BATT_CRT_MAH; a threshold of 0 is off). ArduCopter's default is no action on either."""
    names = ("BATT_FS_LOW_ACT", "BATT_LOW_VOLT", "BATT_LOW_MAH", "BATT_FS_CRT_ACT", "BATT_CRT_VOLT",
             "BATT_CRT_MAH")
    got = await asyncio.gather(*(fleet.get_param(sysid, n, retries=2) for n in names))
    p = dict(zip(names, got))

    def stage(label: str, act: str, volt: str, mah: str) -> str:
        if p[act] is None:
            return f"{label}: {act} not read"
        action = BATT_FS_ACTIONS.get(int(p[act]), f"action {int(p[act])}")
        when = [x for x in (_threshold(p[volt], "V"), _threshold(p[mah], "mAh left")) if x]
        if int(p[act]) == 0:
            return f"{label}: no action ({act} = 0)"
        if not when:
            return f"{label}: {action}, but no threshold set ({volt} and {mah} are 0): never triggers"
        return f"{label}: {action} at {' or '.join(when)}"

    low = stage("low", "BATT_FS_LOW_ACT", "BATT_LOW_VOLT", "BATT_LOW_MAH")
    crt = stage("critical", "BATT_FS_CRT_ACT", "BATT_CRT_VOLT", "BATT_CRT_MAH")
    text = f"{low}; {crt}"
    if p["BATT_FS_LOW_ACT"] is not None and p["BATT_FS_CRT_ACT"] is not None and (
            int(p["BATT_FS_LOW_ACT"]) == 0 and int(p["BATT_FS_CRT_ACT"]) == 0):
        text += " (ArduCopter's default: the vehicle does nothing on a low battery)"
    return text


async def gcs_sysid_check(fleet: Fleet, sysid: int, gcs_sysid: int) -> str | None:
    """``"ok"`` when the vehicle's SYSID_MYGCS (MAV_GCS_SYSID from ArduPilot 4.7) is this
    ground station's system id, else why it matters; None when the vehicle reports neither
    spelling. ArduPilot's GCS failsafe counts only heartbeats from that system id
    (GCS_Common.cpp, handle_heartbeat), so with another there the vehicle would not
    notice this ground station going."""
    got = await read_param(fleet, sysid, "SYSID_MYGCS")
    if got is None:
        return None
    name, value = got
    if int(value) == gcs_sysid:
        return "ok"
    return (f"{name} = {int(value)}, not this ground station's {gcs_sysid}: its GCS failsafe would not "
            f"hear us (set {name} = {gcs_sysid})")


@dataclass
class Resumption:
    """How a restarted ground station carries on a journalled mission (``fly --resume``).

    Attributes:
        t0_clock: the flight clock's reading at mission time 0 (the mission time carries
            on: the journal's last time plus the time the ground station was away).
        lost: drones the strategy already knows are lost.
        outstanding: the commands the strategy still waits on (:func:`gcs.journal.resume_point`).
        last_targets: each drone's latest target, local metres.
        takeoff_alt_m: the survey's take-off altitude.
        missing: vehicles of the survey found out of it at the restart (not heard, landed),
            with the reason: reported to the strategy as lost, so the swarm heals around them.
    """

    t0_clock: float
    lost: set[int]
    outstanding: list
    last_targets: dict[int, np.ndarray]
    takeoff_alt_m: float
    missing: dict[int, str]


class MissionRunner:
    """Drive ``strategy`` with ``fleet``'s vehicles ``sysids`` (the strategy's drone ids):
    the async shell around :class:`gcs.core.FlightCore`.

    The shell owns what takes time: the poll loop, take-offs, mode changes and their
    retries, take-backs, the bring-down and the kill. They all run in one
    :class:`asyncio.TaskGroup` for the length of :meth:`fly`, so a task that crashes ends
    the flight with its exception instead of vanishing. Every decision (arrivals, readings,
    losses, what the strategy is told and what it answers) is the core's.

    Args:
        fleet: the connected fleet.
        strategy: a mission strategy (:class:`missions.protocol.Strategy`) over these ids.
        sysids: the vehicles flown, in the strategy's order.
        frame: local frame of the survey (origin = start point).
        settings: how to fly.
        record: filled in as the flight goes.
        on_event: called with one-line event descriptions (for the display or a log), and
            for the timeline's events a ``kind`` keyword (takeoff, heir, rebalance, reinsert).
        recorder: sees every observation given to the strategy and every command list it
            returned (:class:`gcs.core.Recorder`; the mission journal).
    """

    def __init__(self, fleet: Fleet, strategy: Strategy, sysids: list[int], frame: LocalFrame,
                 settings: RunnerSettings, record: FlightRecord,
                 on_event: Callable[..., None] | None = None, recorder: Recorder | None = None):
        self.fleet = fleet
        self.clock = fleet.clock
        self.strategy = strategy
        self.sysids = list(sysids)
        self.frame = frame
        self.settings = settings
        self.record = record
        self.on_event = on_event or (lambda text, **fields: None)
        self.core = FlightCore(strategy, self.sysids, frame, CoreSettings(
            acceptance_m=settings.acceptance_m, sample_timeout_s=settings.sample_timeout_s,
            retarget_s=settings.retarget_s, contact_ppm=settings.contact_ppm,
            track_every_s=settings.track_every_s, settle_speed_m_s=settings.settle_speed_m_s,
            settle_s=settings.settle_s, settle_timeout_s=settings.settle_timeout_s,
            leg_speed_m_s=settings.leg_speed_m_s, leg_margin_s=settings.leg_margin_s,
            battery=settings.battery), record, recorder)
        self.t0 = 0.0
        self._aborted: str | None = None
        self._paused = False
        self._tasks: set[asyncio.Task] = set()
        self._group: asyncio.TaskGroup | None = None
        self._wake = asyncio.Event()  # set by link changes: act on a loss at once
        self._commanding: dict[int, int] = {}  # mode changes we have under way, per vehicle
        self._link_lost: set[int] = set()  # LOST by heartbeat and not heard since
        self._grounded: set[int] = set()  # never got off the ground under us
        self._takeoff_alt_m: float | None = None
        self.lifted: set[int] = set()  # took off under this runner
        self.takeoff_failures: dict[int, str] = {}  # why a vehicle never took off
        self._ended = False  # the survey is over (bring-down, or killed)
        self._killed = False
        self._kill_done = asyncio.Event()
        fleet.on_link_state.append(self._on_link_state)
        fleet.on_other_gcs.append(self._on_other_gcs)

    @property
    def targets(self) -> dict[int, np.ndarray]:
        """sysid -> local target (x, y, z) not reached yet."""
        return self.core.targets

    @property
    def lost(self) -> frozenset[int]:
        """Vehicles out of the survey (lost link, failed take-off, left GUIDED...)."""
        return frozenset(self.core.lost)

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def killed(self) -> bool:
        return self._killed

    @property
    def phase(self) -> str:
        """The mission phase as the operator should see it: ``"killed"`` after a kill, else
        the strategy's phase (``"-"`` when it has none)."""
        if self._killed:
            return "killed"
        return self.strategy.status().phase or "-"

    # ------------------------------------------------------------------ time
    def t(self) -> float:
        return self.clock.now() - self.t0

    # ------------------------------------------------------------------ link events
    def _on_link_state(self, v: VehicleState, state: LinkState) -> None:
        if v.sysid not in self.sysids:
            return
        if state is LinkState.LOST:
            self._link_lost.add(v.sysid)
            if self.core.mark_lost(v.sysid):
                self._wake.set()
        elif state is LinkState.CONNECTED and v.sysid in self._link_lost:
            # Only a vehicle that went LOST comes back: a STALE -> CONNECTED flap of one we
            # left out ourselves (refused GUIDED, left GUIDED) changes nothing.
            self._link_lost.discard(v.sysid)
            if not self._ended and self.core.mark_back(v.sysid):
                self._wake.set()

    def _on_other_gcs(self, v: VehicleState, text: str) -> None:
        if v.sysid in self.sysids:
            self.on_event(text, kind="other gcs", sysids=[v.sysid])

    def _report_out(self, sysid: int, state: str, text: str) -> None:
        self._run(self.core.report_out(sysid, state, text))

    # ------------------------------------------------------------------ control
    def pause(self) -> None:
        """Hold every vehicle where it is; no new observations reach the strategy."""
        if not self._paused:
            self._paused = True
            self._run(self.core.hold(self._live()))
            self.on_event("paused: all holding")

    def resume(self) -> None:
        if self._paused:
            self._paused = False
            self._run(self.core.resend_targets())
            self.on_event("resumed")

    def abort(self, reason: str = "aborted") -> None:
        """End the survey now: every live vehicle returns home (nothing after a kill)."""
        if self._killed:
            self.on_event(f"{reason} ignored: the vehicles were killed")
            return
        if self._aborted is None and self.core.done is None:
            self._aborted = reason
        self._wake.set()

    async def return_home(self, reason: str = "aborted") -> dict[int, CommandResult]:
        """End the survey now and send every live vehicle home (RTL); one result per vehicle.
        After a kill nothing is sent and the result is empty."""
        if self._killed:
            self.on_event(f"{reason} ignored: the vehicles were killed")
            return {}
        if self._aborted is None and self.core.done is None:
            self._aborted = reason
        self._wake.set()
        live = [s for s in self._live() if s not in self.core.sent_home]
        self.core.forget_guided(live)
        self.core.sent_home.update(live)
        return await self.fleet.each(live, lambda s: self._set_mode(s, CopterMode.RTL))

    async def kill(self) -> dict[int, CommandResult]:
        """Disarm every vehicle now (they fall): the operator's last resort.

        Everything of ours under way (take-offs, mode changes, RTLs) is cancelled first, and
        nothing is switched to RTL or LAND afterwards. The disarm is retried
        (``settings.kill_retry``) until each vehicle acknowledges it, its heartbeat is LOST,
        or the deadline passes; ``record.kill`` says who acknowledged and who did not.
        """
        if self._killed:
            await self._kill_done.wait()
            return {}
        self._killed = True
        if not self._ended:
            self._aborted = "killed"
        t = self.t()
        for task in list(self._tasks):
            task.cancel()
        self._wake.set()
        self.on_event("KILL: disarming every vehicle", kind="kill", sysids=list(self.sysids))
        try:
            results = await self.fleet.each(self.sysids, lambda s: retry(
                self.fleet, s, lambda: self.fleet.disarm(s, force=True), self.settings.kill_retry))
            disarmed = [s for s, r in results.items() if r.ok]
            missing = {s: r.value for s, r in results.items() if not r.ok}
            self.record.kill = {"t_s": t, "disarmed": disarmed, "not_acknowledged": missing}
            text = "killed: disarmed " + (", ".join(map(str, disarmed)) or "none")
            if missing:
                text += "; no acknowledgement from " + ", ".join(f"{s} ({r})" for s, r in missing.items())
            self.on_event(text, kind="kill", sysids=disarmed)
            return results
        finally:
            self._kill_done.set()

    # ------------------------------------------------------------------ flying
    async def fly(self, resume: Resumption | None = None) -> FlightRecord:
        """Fly the survey to its end and bring the swarm down; returns the record. With
        ``resume``, carry on a mission rebuilt from its journal instead of starting one.

        Everything the flight starts runs in one task group: a task that crashes cancels
        the flight and its exception comes out of here (several at once: an ExceptionGroup)."""
        try:
            async with asyncio.TaskGroup() as group:
                self._group = group
                try:
                    return await self._fly(resume)
                finally:
                    for t in list(self._tasks):
                        t.cancel()
                    self._group = None
        except ExceptionGroup as eg:  # one failure (the usual case) comes out as itself
            if len(eg.exceptions) == 1:
                raise eg.exceptions[0] from None
            raise

    async def _fly(self, resume: Resumption | None) -> FlightRecord:
        rec = self.record
        rec.sysids = list(self.sysids)
        for (sid, _, _), text in list(self.fleet.other_gcs.items()):  # heard before the flight
            if sid in self.sysids:
                self.on_event(text, kind="other gcs", sysids=[sid])
        if resume is None:
            rec.started_unix_s = time.time()  # wall clock, as the tlog's stamps
            self.t0 = self.clock.now()
            self.core.see(self._snapshot(0.0))
            self._run(self.core.start(0.0))
        else:
            self._take_over(resume)
        s = self.settings
        while self.core.done is None and self._aborted is None:
            try:
                await asyncio.wait_for(self._wake.wait(), s.poll_s / self.clock.speedup)
            except TimeoutError:
                pass
            self._wake.clear()
            if self._aborted is not None:
                break
            if self.t() > s.max_duration_s:
                self._aborted = "time limit"
                break
            t = self.t()
            snapshot = self._snapshot(t)
            self.core.see(snapshot)
            self.core.track(t)
            if self._paused:
                continue
            if self.core.sample_overdue(t):
                await self.fleet.catch_up()  # the reading may be waiting in a socket
                t = self.t()
                snapshot = self._snapshot(t)
            self._run(self.core.step(snapshot))
            if all(x in self.core.lost for x in self.sysids) and self.core.done is None:
                self._aborted = "all lost"
        self._ended = True
        self.core.end(self.t())
        # A strategy's MissionDone wins unless the operator stopped the survey first.
        rec.end_reason = self._aborted if self._aborted is not None else self.core.done.reason
        rec.live_at_end = self._live()
        self.on_event(f"survey ended: {rec.end_reason}")
        self._finish_estimate()
        if not self._killed:
            await self._bring_down(home=(self.settings.end == "home") or self._aborted is not None)
        if self._killed:
            await self._kill_done.wait()
        rec.duration_s = self.t()
        rec.outcome, rec.outcome_reason = judge(rec)
        self.on_event(f"outcome: {rec.outcome} ({rec.outcome_reason})")
        return rec

    def _take_over(self, r: Resumption) -> None:
        """The restart: the mission clock carries on from ``r.t0_clock``; the vehicles found out
        are reported lost; every other live one is put back in GUIDED and flown to where
        the strategy believes it (see :meth:`FlightCore.resume`)."""
        self.t0 = r.t0_clock
        t = self.t()
        self.record.started_unix_s = time.time() - t / self.clock.speedup  # wall clock, as the tlog's
        self._takeoff_alt_m = r.takeoff_alt_m
        self.core.see(self._snapshot(t))
        self._run(self.core.resume(t, lost=r.lost, outstanding=r.outstanding,
                                   last_targets=r.last_targets, takeoff_alt_m=r.takeoff_alt_m))
        for sid, why in sorted(r.missing.items()):
            self._report_out(sid, "out at resume", f"vehicle {sid}: {why}; the swarm heals around it")
            self.core.mark_lost(sid)
        for sid in self._live():
            self._spawn(self._reclaim(sid))
        self._wake.set()

    async def _reclaim(self, sysid: int) -> None:
        """GUIDED again after a restart (from RTL or LOITER if its failsafe fired; a vehicle
        still in GUIDED gets the same command, harmlessly)."""
        v = self.fleet.vehicles.get(sysid)
        was = v.mode_name if v is not None else "?"
        res = await self._set_mode(sysid, CopterMode.GUIDED)
        if self._ended or sysid in self.core.lost:
            return
        if not res.ok:
            self._report_out(sysid, "refused guided", f"vehicle {sysid} refused GUIDED at the restart "
                             f"({res.value}); out of the survey")
            if self.core.mark_lost(sysid):
                self._wake.set()
            return
        self.on_event(f"vehicle {sysid} taken back ({was} -> GUIDED)")

    def _snapshot(self, t: float) -> FleetSnapshot:
        """What the fleet knows now, for the core: one local conversion for every vehicle."""
        vs = [(sid, self.fleet.vehicles.get(sid)) for sid in self.sysids]
        have = [(sid, v) for sid, v in vs if v is not None and math.isfinite(v.lat_deg)]
        homed = [(sid, v) for sid, v in have if v.home is not None]
        xyz: dict[int, np.ndarray] = {}
        home_m: dict[int, float] = {}
        if have:
            # positions and homes in one conversion (a call costs ~0.1 ms whatever its size)
            lat = np.array([v.lat_deg for _, v in have] + [v.home[0] for _, v in homed])
            lon = np.array([v.lon_deg for _, v in have] + [v.home[1] for _, v in homed])
            x, y, _ = self.frame.to_local(lat, lon, np.full(len(lat), self.frame.origin.alt_amsl_m))
            x, y = np.atleast_1d(x), np.atleast_1d(y)
            for k, (sid, v) in enumerate(have):
                xyz[sid] = np.array([float(x[k]), float(y[k]), v.alt_rel_m])
            n = len(have)
            for j, (sid, _) in enumerate(homed):
                home_m[sid] = math.hypot(float(x[n + j]) - xyz[sid][0], float(y[n + j]) - xyz[sid][1])
        awaiting = self.core.awaiting_sample
        out = {}
        for sid, v in vs:
            if v is None:
                continue
            out[sid] = VehicleSnapshot(
                sid, xyz.get(sid), connected=v.link_state is LinkState.CONNECTED,
                guided_armed=v.mode == CopterMode.GUIDED and v.armed, armed=v.armed,
                mode_name=v.mode_name, co2_boot_ms=v.co2_boot_ms, position_boot_ms=v.position_boot_ms,
                co2_ppm=v.co2_ppm, co2_fix=v.position_at(v.co2_boot_ms) if sid in awaiting else None,
                lat_deg=v.lat_deg, lon_deg=v.lon_deg, alt_rel_m=v.alt_rel_m,
                co2_sensor=co2_sensor_name(v, self.fleet.clock.now()),  # issue 15
                speed_m_s=math.hypot(v.vel_ned_m_s[0], v.vel_ned_m_s[1]) if v.position_boot_ms >= 0 else math.nan,
                battery_pct=v.battery_pct, home_dist_m=home_m.get(sid, math.nan))
        return FleetSnapshot(t, out, frozenset(s for s, n in self._commanding.items() if n))

    def _run(self, actions: list[Action]) -> None:
        """Carry out the core's actions, in order."""
        for a in actions:
            if isinstance(a, SendTargets):
                for sysid, lat, lon, alt in a.targets:
                    self.fleet.goto_global(sysid, lat, lon, alt)
            elif isinstance(a, Event):
                if a.kind is None:
                    self.on_event(a.text)
                else:
                    self.on_event(a.text, kind=a.kind, sysids=list(a.sysids))
            elif isinstance(a, SetMode):
                self._spawn(self._set_mode(a.sysid, CopterMode[a.mode]))
            elif isinstance(a, StartTakeOff):
                self._spawn(self._take_off(a.sysid, a.alt_m))
            elif isinstance(a, TakeBack):
                self._spawn(self._take_back(a.sysid))

    # ------------------------------------------------------------------ vehicle actions
    def _spawn(self, coro) -> asyncio.Task:
        """A task of the flight's task group (a crash ends the flight, never unseen); after
        the flight, a task whose failure is logged."""
        if self._group is not None:
            task = self._group.create_task(coro)
        else:
            task = asyncio.ensure_future(coro)
            task.add_done_callback(_log_failure)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def position(self, sysid: int) -> np.ndarray | None:
        """Vehicle ``sysid``'s local ENU position (z above its home), or None."""
        v = self.fleet.vehicles.get(sysid)
        if v is None or not math.isfinite(v.lat_deg):
            return None
        x, y, _ = self.frame.to_local(v.lat_deg, v.lon_deg, self.frame.origin.alt_amsl_m)
        return np.array([float(x), float(y), v.alt_rel_m])

    def _send_home(self, sysid: int) -> None:
        self.core.sent_home.add(sysid)
        self._spawn(self._set_mode(sysid, CopterMode.RTL))

    def _retry(self, sysid: int, op: Callable[[], Awaitable[CommandResult]]) -> Awaitable[CommandResult]:
        """``op`` retried by ``settings.retry``; nothing is sent after a kill."""
        return retry(self.fleet, sysid, op, self.settings.retry, stop=lambda: self._killed)

    async def _set_mode(self, sysid: int, mode: CopterMode) -> CommandResult:
        """A mode change of ours (not to be mistaken for the vehicle leaving on its own),
        retried while the vehicle's heartbeat lives."""
        self.core.forget_guided([sysid])
        self._commanding[sysid] = self._commanding.get(sysid, 0) + 1
        try:
            return await self._retry(sysid, lambda: self.fleet.set_mode(sysid, mode))
        finally:
            self._commanding[sysid] -= 1

    async def _lift(self, sysid: int, alt_m: float) -> tuple[str, CommandResult] | None:
        """GUIDED, arm and NAV_TAKEOFF, each retried; None when all went through, else the
        step that failed and its result."""
        f = self.fleet
        for name, step in (("GUIDED", lambda: self._set_mode(sysid, CopterMode.GUIDED)),
                           ("arm", lambda: self._arm(sysid)),
                           ("take-off", lambda: self._retry(sysid, lambda: f.takeoff(sysid, alt_m)))):
            res = await step()
            if not res.ok:
                return name, res
        self._grounded.discard(sysid)
        return None

    async def _arm(self, sysid: int) -> CommandResult:
        """Arm, and while the autopilot refuses (its pre-arm checks fail: ArduCopter answers
        FAILED, or DENIED), arm again every ``arm_retry_s`` until ``prearm_timeout_s``
        after the first try; lost acknowledgements are retried as every step's are."""
        s = self.settings
        end = self.clock.now() + s.prearm_timeout_s
        tries = 0
        while True:
            res = await self._retry(sysid, lambda: self.fleet.arm(sysid))
            tries += 1
            refused = res in (CommandResult.FAILED, CommandResult.DENIED, CommandResult.TEMPORARILY_REJECTED)
            if res.ok or not refused or self._killed or self._ended:
                return res
            if self.clock.now() + s.arm_retry_s > end:
                return res
            if tries == 1:
                why = self._autopilot_reason(sysid)
                self.on_event(f"vehicle {sysid}: arm refused ({res.value}{': ' + why if why else ''}); "
                              f"trying again for up to {s.prearm_timeout_s:g} s")
            await self.clock.sleep(s.arm_retry_s)

    def _autopilot_reason(self, sysid: int) -> str | None:
        """The autopilot's latest "Arm:" or "PreArm:" text, if it said one."""
        v = self.fleet.vehicles.get(sysid)
        says = v.autopilot_says if v is not None else {}
        if not says:
            return None
        return max(says.items(), key=lambda kv: kv[1])[0]

    async def _take_off(self, sysid: int, alt_m: float) -> None:
        self._takeoff_alt_m = alt_m
        self._grounded.add(sysid)
        failed = await self._lift(sysid, alt_m)
        if failed is not None:
            if self._killed:
                return
            name, res = failed
            if sysid in self._link_lost:  # LOST while taking off: already reported as a loss
                self.takeoff_failures[sysid] = "link LOST while taking off"
                return
            why = self._autopilot_reason(sysid) if name == "arm" else None
            detail = f"{name} {res.value}" + (f": {why}" if why else "")
            if name == "arm" and res in (CommandResult.FAILED, CommandResult.DENIED):
                detail += f", refused for {self.settings.prearm_timeout_s:g} s"
            self.takeoff_failures[sysid] = f"take-off failed ({detail})"
            self._report_out(sysid, "take-off failed",
                             f"vehicle {sysid}: take-off failed ({detail}); out of the survey")
            if self.core.mark_lost(sysid):
                self._wake.set()
            return
        self.lifted.add(sysid)
        self.core.took_off(sysid, self.position(sysid), self.t())

    async def _take_back(self, sysid: int) -> None:
        v = self.fleet.vehicles.get(sysid)
        if v is None or self._ended:
            return
        if not v.armed or v.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
            alt = self._takeoff_alt_m
            if sysid not in self._grounded or alt is None:
                self._report_out(sysid, "back on the ground",
                                 f"vehicle {sysid} is back but not flying; left out")
                return
            # Its link went while it was taking off: take it off again, then it rejoins.
            self.on_event(f"vehicle {sysid} is back on the ground: taking off again")
            failed = await self._lift(sysid, alt)
            if failed is not None:
                self._report_out(sysid, "take-off failed", f"vehicle {sysid} is back but its take-off "
                                 f"failed ({failed[0]} {failed[1].value}); left out")
                return
            await self.fleet.wait_for(lambda: v.alt_rel_m >= alt - max(self.settings.acceptance_m, 0.5)
                                      or v.link_state is LinkState.LOST or self._ended,
                                      self.settings.land_timeout_s, poll_s=0.2)
            if self._ended or v.link_state is LinkState.LOST:
                return
        res = await self._set_mode(sysid, CopterMode.GUIDED)
        if not res.ok:
            self._report_out(sysid, "refused guided",
                             f"vehicle {sysid} is back but refused GUIDED ({res.value}); left out")
            return
        p = self.position(sysid)
        if p is not None:
            self._run(self.core.send([(sysid, p)], self.t()))
        if p is None or sysid not in self.core.lost or self._ended:
            return
        self._run(self.core.rejoined(sysid, p, self.t()))

    def _live(self) -> list[int]:
        return self.core.live()

    def _finish_estimate(self) -> None:
        rec = self.record
        if not rec.samples:
            return
        best = max(rec.samples, key=lambda s: s.co2_ppm)
        done = self.core.done
        if done is not None and done.best_xy_m is not None:
            x, y = done.best_xy_m
            ppm = float(done.best_value)
        else:
            x, y, ppm = best.x_m, best.y_m, best.co2_ppm
        lat, lon, _ = self.frame.to_global(x, y, 0.0)
        rec.estimate = {"x_m": float(x), "y_m": float(y), "lat_deg": float(lat), "lon_deg": float(lon),
                        "co2_ppm": ppm, "t_s": best.t_s, "sysid": best.sysid}

    async def _bring_down(self, *, home: bool) -> None:
        """RTL (or LAND) every live vehicle and wait until they have disarmed. The mode
        changes run as tasks of ours, so a kill cancels them (nothing is switched after)."""
        self.core.forget_guided()  # from here on modes change by our own hand
        sent_home = self.core.sent_home
        live = [s for s in self._live() if s not in sent_home]
        mode = CopterMode.RTL if home else CopterMode.LAND
        tasks = [self._spawn(self._set_mode(sid, mode)) for sid in live]
        results = await asyncio.gather(*tasks, return_exceptions=True)
        if self._killed:
            return
        for sid, res in zip(live, results):
            if isinstance(res, CommandResult) and not res.ok:
                self.on_event(f"vehicle {sid}: {'RTL' if home else 'LAND'} {res.value}")
        flying = [s for s in self.sysids if s not in self.core.lost or s in sent_home]
        self.on_event("bringing the swarm " + ("home" if home else "down"))
        await self.fleet.wait_for(
            lambda: self._killed or all(
                not self.fleet.vehicles[s].armed for s in flying if s in self.fleet.vehicles
                and self.fleet.vehicles[s].link_state is not LinkState.LOST),
            self.settings.land_timeout_s, poll_s=0.5)


def _log_failure(task: asyncio.Task) -> None:
    if not task.cancelled() and task.exception() is not None:
        log.error("task %s failed", task.get_name(), exc_info=task.exception())
