"""The flight core: what the live ground station decides, as a synchronous step.

Theory of operation
-------------------
:class:`FlightCore` is the live driver of a mission strategy without any I/O: no sockets,
no clock, no asyncio. Its shell (:class:`gcs.runner.MissionRunner`) calls
:meth:`FlightCore.step` with a :class:`FleetSnapshot` (what the fleet knows now: each
vehicle's local position, link state, mode, and latest CO2 reading) and the time, and
carries out the :data:`Action` values returned (guided targets, mode changes, take-offs,
take-backs, events to log). The few things that happen between steps (a heartbeat LOST,
one back, a take-off that went through or failed, a vehicle taken back) are told with
:meth:`mark_lost`, :meth:`mark_back`, :meth:`took_off` and :meth:`rejoined`; losses
reach the strategy at the next step, all of one step in one :class:`Losses` batch, so that
LoCUS applies Outer-Level First.

The path from a heartbeat that stops to the heir's guided target: the shell's link
watchdog calls :meth:`mark_lost`; the next :meth:`step` feeds ``Losses`` to the strategy
(:meth:`_feed`), which answers with the heir's ``GoTo``; :meth:`_execute` turns it into a
:class:`SendTargets` action, which the shell sends as ``SET_POSITION_TARGET_GLOBAL_INT``.

Every observation the strategy is given and every command list it returns passes through
:meth:`FlightCore._feed` (and the take-off's through :meth:`start`), where the optional
``recorder`` sees them (:class:`Recorder`: ``observed(obs)`` and ``commanded(cmds)``).
The strategy is pure and seeded, so a fresh strategy built from the same configuration and
seed, started at the same time and given the recorded observations in order, returns the
same commands (``tests/test_core.py``): this is what the mission journal stores.

Semantics of the commands (the same in every driver, see :mod:`missions.protocol`):

* ``GoTo``: local ENU targets, re-sent every ``retarget_s`` until the drone arrives
  (within ``acceptance_m``); a formation move is reported as one :class:`Arrivals` batch
  when its last live member arrives (:class:`missions.protocol.FormationArrivals`).
* ``Sample``: answered after the whole command list was carried out, with the next CO2
  reading after the request, paired with the position at its ``time_boot_ms``; a drone
  whose reading does not come within ``sample_timeout_s`` is sent home and reported lost.
* ``Hold``: target = where it is. ``Land``: RTL (``home``) or LAND; the drone is out of
  the survey. ``MissionDone``: kept in :attr:`done`.

What the core adds on its own, each a vehicle *failed*: sent home (RTL), reported lost to
the strategy in the step's one ``Losses`` batch (so the formation heals around it, as for
a lost link), with an :class:`Event` naming it:

* **Battery** (:class:`BatterySettings`, :func:`charge_needed_pct`): a flying vehicle whose
  charge is at or below what it needs to fly home from where it is, plus the reserve.
* **Leg time-out** (``leg_speed_m_s``, ``leg_margin_s``): every new target (a ``GoTo``
  leg, the take-off) must be reached within ``leg_margin_s + distance / leg_speed_m_s``;
  ArduCopter drops a GUIDED target outside its fence without a word, and re-sending it
  forever would hold the survey for ever.
* **Settle before sampling** (``settle_speed_m_s``, ``settle_s``, ``settle_timeout_s``): a
  ``Sample`` request waits until the vehicle's ground speed is at or below
  ``settle_speed_m_s`` (0: no speed wait) and then ``settle_s`` more seconds; the reading
  taken is the first after that. One that has not settled after ``settle_timeout_s``
  samples anyway, with an event. The sample time-out runs from then.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gcs.record import Co2Sample, FlightRecord, FormationSnapshot, HealEpisode, TrackPoint
from missions.geo import LocalFrame
from missions.protocol import (
    Arrivals,
    Command,
    FormationArrivals,
    GoTo,
    Hold,
    Land,
    Losses,
    MissionDone,
    Observation,
    Readings,
    Returns,
    Sample,
    Strategy,
    TakeOff,
    ids,
)

__all__ = ["Action", "BatterySettings", "CoreSettings", "Event", "FleetSnapshot", "FlightCore", "NullRecorder",
           "Recorder", "SendTargets", "SetMode", "StartTakeOff", "TakeBack", "VehicleSnapshot",
           "charge_needed_pct", "rebuild"]


# ------------------------------------------------------------------ what the core reads


@dataclass(frozen=True, slots=True)
class VehicleSnapshot:
    """One vehicle as the fleet knows it.

    Attributes:
        sysid: its system id.
        xyz_m: local ENU position (z above its home), metres; ``None`` before a fix.
        connected: its link is CONNECTED (not STALE or LOST).
        guided_armed: in GUIDED and armed.
        mode_name: its flight mode's name (for the events).
        armed: armed.
        co2_boot_ms: ``time_boot_ms`` of its latest CO2 reading (0: none yet).
        position_boot_ms: ``time_boot_ms`` of its latest position.
        co2_ppm: that reading, ppm (NaN: none).
        co2_fix: (lat_deg, lon_deg, alt_rel_m) where the latest reading was taken, or
            ``None`` (then its position now is used).
        lat_deg, lon_deg, alt_rel_m: where it is now.
        speed_m_s: its ground speed (horizontal), m/s (NaN: not known).
        battery_pct: its remaining charge, percent (NaN: not reported).
        home_dist_m: horizontal distance to its home, metres (NaN: no home yet).
    """

    sysid: int
    xyz_m: np.ndarray | None
    connected: bool = True
    guided_armed: bool = True
    armed: bool = True
    mode_name: str = "GUIDED"
    co2_boot_ms: int = 0
    position_boot_ms: int = 0
    co2_ppm: float = math.nan
    co2_fix: tuple[float, float, float] | None = None
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_rel_m: float = math.nan
    speed_m_s: float = math.nan
    battery_pct: float = math.nan
    home_dist_m: float = math.nan
    co2_sensor: str = ""  # its CO2 sensor's state by name (SensorState), "" when never told


SENSOR_WAIT_STATES = frozenset({"WARMING", "ZEROING"})
"""CO2 sensor states that give no reading for a while and then do (issue 15): a sample
waits for them instead of timing out."""
SENSOR_WAIT_MAX_S = 600.0
"""Longest a sample waits for a warming or zeroing sensor before its time-out counts again."""
_SENSOR_WORDS = {"WARMING": "warming up: the survey waits for it",
                 "ZEROING": "zeroing: the survey waits for it"}


@dataclass(frozen=True, slots=True)
class FleetSnapshot:
    """What the fleet knows at time ``t_s`` (mission seconds on the flight's clock)."""

    t_s: float
    vehicles: dict[int, VehicleSnapshot] = field(default_factory=dict)
    commanding: frozenset[int] = frozenset()
    """Vehicles with a mode change of ours under way (not to be taken for leaving GUIDED)."""


# ------------------------------------------------------------------ what the core returns


@dataclass(frozen=True, slots=True)
class SendTargets:
    """Guided targets: ``(sysid, lat_deg, lon_deg, alt_rel_m)`` each."""

    targets: tuple[tuple[int, float, float, float], ...]


@dataclass(frozen=True, slots=True)
class SetMode:
    """Switch ``sysid`` to ``mode`` (``"RTL"``, ``"LAND"``), retried by the shell."""

    sysid: int
    mode: str


@dataclass(frozen=True, slots=True)
class StartTakeOff:
    """GUIDED, arm and NAV_TAKEOFF to ``alt_m``; the shell tells :meth:`FlightCore.took_off`
    or :meth:`FlightCore.mark_lost` when it is done."""

    sysid: int
    alt_m: float


@dataclass(frozen=True, slots=True)
class TakeBack:
    """A LOST vehicle's heartbeat is back: put it in GUIDED (taking it off again if it is on
    the ground); the shell tells :meth:`FlightCore.rejoined`."""

    sysid: int


@dataclass(frozen=True, slots=True)
class Event:
    """A line for the operator (``kind`` for the timeline: takeoff, heir, rebalance, ...)."""

    text: str
    kind: str | None = None
    sysids: tuple[int, ...] = ()


Action = SendTargets | SetMode | StartTakeOff | TakeBack | Event


class Recorder(Protocol):
    """Sees every observation given to the strategy and every command list it returned."""

    def observed(self, obs: Observation) -> None: ...

    def commanded(self, commands: list[Command]) -> None: ...


class NullRecorder:
    """Records nothing."""

    def observed(self, obs: Observation) -> None:
        pass

    def commanded(self, commands: list[Command]) -> None:
        pass


@dataclass(frozen=True)
class BatterySettings:
    """When a flying vehicle is sent home on its battery (see :func:`charge_needed_pct`).

    Attributes:
        enabled: watch the battery at all.
        reserve_pct: charge that must be left on landing, percent.
        cruise_speed_m_s: speed of the flight home, m/s (ArduCopter's RTL_SPEED, 0 =
            WPNAV_SPEED, 10 m/s by default: a slower figure leaves room for a headwind).
        descent_speed_m_s: speed of the descent at home, m/s (ArduCopter's LAND_SPEED, 0.5
            m/s by default, is the slowest part; taken for the whole descent).
        assumed_drain_pct_per_min: consumption used until ``min_span_s`` of readings have
            been seen in flight, percent a minute.
        window_s: the consumption is the drop over the last this many seconds of readings.
        min_span_s: readings must span this long before the observed rate is used.
    """

    enabled: bool = True
    reserve_pct: float = 15.0
    cruise_speed_m_s: float = 5.0
    descent_speed_m_s: float = 0.5
    assumed_drain_pct_per_min: float = 5.0
    window_s: float = 120.0
    min_span_s: float = 30.0


def charge_needed_pct(home_dist_m: float, alt_m: float, drain_pct_per_s: float,
                      settings: BatterySettings) -> float:
    """The charge a vehicle needs to fly home from where it is and land with the reserve.

    Model: the flight home is a straight line of ``home_dist_m`` at ``cruise_speed_m_s``
    followed by a descent of ``alt_m`` at ``descent_speed_m_s``, and the charge is used at
    the rate observed so far (``drain_pct_per_s``, percent a second):

        needed = reserve_pct + drain * (home_dist_m / cruise + max(alt_m, 0) / descent)

    Assumptions (all on the safe side, or covered by the reserve): the current drawn on the
    way home is the current drawn in the survey so far (cruising draws somewhat more than
    hovering: the reserve covers it); the climb to RTL_ALT is not counted (a few metres);
    the battery's percentage is linear in charge, as ArduPilot's coulomb-counting
    ``battery_remaining`` is.

    Returns:
        the charge needed, percent.
    """
    t_home = home_dist_m / settings.cruise_speed_m_s + max(alt_m, 0.0) / settings.descent_speed_m_s
    return settings.reserve_pct + max(drain_pct_per_s, 0.0) * t_home


@dataclass(frozen=True)
class CoreSettings:
    """How the core flies (clock seconds and metres); see :class:`gcs.runner.RunnerSettings`.

    ``settle_*``: a reading waits until the vehicle has settled (module docstring);
    ``leg_*``: the arrival time-out of each leg (0 speed: none); ``battery``: when a vehicle
    is sent home on its battery.
    """

    acceptance_m: float = 0.3
    sample_timeout_s: float = 5.0
    retarget_s: float = 1.0
    contact_ppm: float = 421.0
    track_every_s: float = 1.0
    settle_speed_m_s: float = 0.0
    settle_s: float = 0.0
    settle_timeout_s: float = 10.0
    leg_speed_m_s: float = 0.5
    leg_margin_s: float = 30.0
    battery: BatterySettings = BatterySettings()


class FlightCore:
    """The synchronous flight core (see the module docstring).

    Args:
        strategy: the mission strategy (:class:`missions.protocol.Strategy`).
        sysids: the vehicles flown, launch order.
        frame: the survey's local frame (local targets become global ones here).
        settings: acceptance radius, sample time-out, re-send period, contact threshold.
        record: filled in as the flight goes (samples, losses, heals, snapshots, tracks).
        recorder: sees every observation and command list (default: nothing).
    """

    def __init__(self, strategy: Strategy, sysids: list[int], frame: LocalFrame,
                 settings: CoreSettings, record: FlightRecord, recorder: Recorder | None = None):
        self.strategy = strategy
        self.sysids = list(sysids)
        self.frame = frame
        self.settings = settings
        self.record = record
        self.recorder: Recorder = recorder or NullRecorder()
        self.targets: dict[int, np.ndarray] = {}  # sysid -> local target (x, y, z)
        self.done: MissionDone | None = None
        self.lost: set[int] = set()  # out of the survey (lost link, failed take-off, ...)
        self.sent_home: set[int] = set()
        self._sent_at: dict[int, float] = {}
        self._arrivals = FormationArrivals()
        self._awaiting_sample: dict[int, tuple[int, float]] = {}  # sysid -> (boot ms after, t)
        self._sensor_seen: dict[int, str] = {}  # sysid -> its CO2 sensor state, as last reported
        self._sensor_wait: dict[int, float] = {}  # sysid -> when its sample began waiting for it
        self._new_losses: list[int] = []
        self._new_returns: list[int] = []
        self._guided_seen: set[int] = set()  # flying in GUIDED under our control
        self._out_state: dict[int, str] = {}  # why a vehicle is out, as last reported
        self._waypoint = 0
        self._heal: HealEpisode | None = None
        self._moves = 0
        self._last_track = -math.inf
        self._t = 0.0
        self._vehicles: dict[int, VehicleSnapshot] = {}
        self._actions: list[Action] = []
        self._takeoff_alt_m = 0.0
        # After a resume: drones flown back to their last target without telling the
        # strategy (it believes them there), and those whose reading is taken once there.
        self._reposition: set[int] = set()
        self._resample: set[int] = set()
        self._settling: dict[int, tuple[float, float | None]] = {}  # sysid -> (t asked, t still)
        self._legs: dict[int, tuple[float, float | None]] = {}  # sysid -> (t started, time allowed)
        self._charge: dict[int, list[tuple[float, float]]] = {}  # sysid -> [(t, pct)] in flight
        self._failed_now: list[int] = []  # failed by the core in this step: one Losses batch

    # ------------------------------------------------------------------ queries
    @property
    def waypoint(self) -> int:
        """Sample requests so far (the waypoint number of the record's samples)."""
        return self._waypoint

    def live(self) -> list[int]:
        return [s for s in self.sysids if s not in self.lost]

    def position(self, sysid: int) -> np.ndarray | None:
        """``sysid``'s local position in the latest snapshot, or None."""
        v = self._vehicles.get(sysid)
        return None if v is None else v.xyz_m

    def sample_overdue(self, t_s: float) -> bool:
        return any(t_s - t_req > self.settings.sample_timeout_s for _, t_req in self._awaiting_sample.values())

    @property
    def awaiting_sample(self) -> frozenset[int]:
        return frozenset(self._awaiting_sample)

    @property
    def settling(self) -> frozenset[int]:
        """Vehicles whose reading waits for them to settle."""
        return frozenset(self._settling)

    def drain_pct_per_s(self, sysid: int) -> float:
        """``sysid``'s consumption, percent a second: the drop over the last
        ``battery.window_s`` of readings in flight, or the assumed rate before they span
        ``battery.min_span_s``."""
        b = self.settings.battery
        hist = self._charge.get(sysid) or []
        if len(hist) >= 2 and hist[-1][0] - hist[0][0] >= b.min_span_s:
            (t0, p0), (t1, p1) = hist[0], hist[-1]
            return max(0.0, (p0 - p1) / (t1 - t0))
        return b.assumed_drain_pct_per_min / 60.0

    # ------------------------------------------------------------------ the strategy
    def start(self, t_s: float) -> list[Action]:
        """The strategy's first commands (the take-off)."""
        self._t = t_s
        commands = self.strategy.start(t_s)
        self.recorder.commanded(commands)
        self._execute(commands)
        return self._take_actions()

    def _feed(self, obs: Observation) -> list[Command]:
        """THE way in to the strategy: every observation and the commands it returns pass
        here (and to the recorder); the commands are carried out into pending actions."""
        self.recorder.observed(obs)
        before = self.strategy.status()
        commands = self.strategy.handle(obs)
        self.recorder.commanded(commands)
        after = self.strategy.status()
        self._phase_change(before.phase, after.phase)
        if after.moves != self._moves and after.last_move is not None:
            self._moves = after.moves
            self._move_event(after.last_move)
        self._execute(commands)
        return commands

    def resume(self, t_s: float, *, lost, outstanding: list[Command], last_targets: dict[int, np.ndarray],
               takeoff_alt_m: float) -> list[Action]:
        """Carry on a mission whose strategy was rebuilt from its journal (``locus fly
        --resume``), instead of :meth:`start`.

        Args:
            t_s: the mission time now.
            lost: drones the strategy already knows are lost.
            outstanding: the commands the strategy still waits on (each drone's latest
                ``GoTo``/``TakeOff`` not arrived, readings not given;
                :func:`gcs.journal.resume_point`): carried out again, as if just given.
            last_targets: each drone's latest target (local metres), arrived or not.
            takeoff_alt_m: the survey's take-off altitude.

        Every other live drone is flown back to its latest target (the strategy believes it
        there: its own failsafe may have taken it away), and a reading the strategy waits
        for is taken once the drone is back there, never on the way.
        """
        self._t = t_s
        self.lost |= {int(d) for d in lost}
        self._takeoff_alt_m = takeoff_alt_m
        st = self.strategy.status()
        self._waypoint = st.waypoints
        self._moves = st.moves
        if st.phase == "healing":  # the episode the journal left open goes on
            open_ = [h for h in self.record.heals if h.end_s is None]
            self._heal = open_[-1] if open_ else HealEpisode(t_s)
            if not open_:
                self.record.heals.append(self._heal)
        samples = [c for c in outstanding if isinstance(c, Sample)]
        self._execute([c for c in outstanding if not isinstance(c, Sample)])
        started = {int(a.sysid) for a in self._actions if isinstance(a, StartTakeOff)}
        back = []
        for sid in self.live():
            if sid in self.targets or sid in started or sid not in last_targets:
                continue
            self.targets[sid] = np.asarray(last_targets[sid], dtype=float).copy()
            self._reposition.add(sid)
            p = self.position(sid)
            self._start_leg(sid, None if p is None else float(np.linalg.norm(p - self.targets[sid])), t_s)
            back.append((sid, self.targets[sid]))
        self._send(back)
        for cmd in samples:
            for sid in cmd.drones.tolist():
                if int(sid) not in self.lost:  # read once back (or at the next step: no target)
                    self._resample.add(int(sid))
        return self._take_actions()

    # ------------------------------------------------------------------ between steps
    def mark_lost(self, sysid: int) -> bool:
        """``sysid`` is out (heartbeat LOST, take-off failed): reported to the strategy at
        the next step. False when it was out already."""
        if sysid in self.lost:
            return False
        self.lost.add(sysid)
        self._new_losses.append(sysid)
        return True

    def mark_back(self, sysid: int) -> bool:
        """A LOST vehicle's heartbeat is back: the next step takes it back (unless it was
        sent home). False when nothing is to be done."""
        if sysid in self.lost and sysid not in self.sent_home:
            self._new_returns.append(sysid)
            return True
        return False

    def took_off(self, sysid: int, xyz_m: np.ndarray | None, t_s: float) -> None:
        """``sysid``'s NAV_TAKEOFF went through at ``xyz_m``: its target is the take-off
        altitude above there (NAV_TAKEOFF is the target: it is not re-sent as guided)."""
        p = xyz_m
        x, y = (float(p[0]), float(p[1])) if p is not None else (0.0, 0.0)
        alt = self._takeoff_alt_m
        self.targets[sysid] = np.array([x, y, alt])
        self._arrivals.forget([sysid])
        self._sent_at[sysid] = t_s + self.settings.retarget_s * 10
        z = float(p[2]) if p is not None else 0.0
        self._start_leg(sysid, abs(alt - z), t_s)

    def rejoined(self, sysid: int, xyz_m: np.ndarray, t_s: float) -> list[Action]:
        """``sysid`` is back in GUIDED at ``xyz_m``: hold it and tell the strategy."""
        self._t = t_s
        self._out_state.pop(sysid, None)
        self.lost.discard(sysid)
        self.record.returns.append((t_s, sysid))
        self._actions.append(Event(f"vehicle {sysid} is back: rejoining"))
        self._feed(Returns(t_s, ids([sysid]), np.asarray(xyz_m, float)[None, :]))
        return self._take_actions()

    def report_out(self, sysid: int, state: str, text: str) -> list[Action]:
        """One event per change of a vehicle's out-of-survey state, however often seen."""
        if self._out_state.get(sysid) != state:
            self._out_state[sysid] = state
            return [Event(text)]
        return []

    def hold(self, sysids: list[int]) -> list[Action]:
        """Targets where they are (pause, take-back)."""
        self._hold(sysids)
        return self._take_actions()

    def send(self, sends: list[tuple[int, np.ndarray]], t_s: float) -> list[Action]:
        """Guided targets now (local ``(sysid, xyz)``), outside the strategy's (a take-back
        holds the vehicle where it is)."""
        self._t = t_s
        self._send(sends)
        return self._take_actions()

    def see(self, snapshot: FleetSnapshot) -> None:
        """Take in the fleet's state without a step (while paused: positions for holds and
        tracks)."""
        self._t = snapshot.t_s
        self._vehicles = snapshot.vehicles

    def resend_targets(self) -> list[Action]:
        """Every target again (after a pause): each leg's time starts again from here."""
        for sid, target in self.targets.items():
            p = self.position(sid)
            if sid in self._legs and p is not None:
                self._start_leg(sid, float(np.linalg.norm(p - target)), self._t)
        self._send(list(self.targets.items()))
        return self._take_actions()

    def end(self, t_s: float) -> None:
        """The survey is over: losses not yet reported are recorded (nothing to heal now)."""
        for sid in self._new_losses:
            self.record.losses.append((t_s, sid))
        self._new_losses = []

    def forget_guided(self, sysids=None) -> None:
        """Mode changes from here on are ours (bring-down, return home)."""
        if sysids is None:
            self._guided_seen.clear()
        else:
            self._guided_seen.difference_update(sysids)

    # ------------------------------------------------------------------ the step
    def step(self, snapshot: FleetSnapshot, now: float | None = None) -> list[Action]:
        """One pass: mode checks, losses, returns, arrivals, readings; the actions to take.

        Args:
            snapshot: what the fleet knows now.
            now: mission time, seconds (default ``snapshot.t_s``).
        """
        t = snapshot.t_s if now is None else now
        self._t = t
        self._vehicles = snapshot.vehicles
        self._check_modes(snapshot, t)
        if self._new_losses:
            lost, self._new_losses = self._new_losses, []
            for sid in lost:
                self.targets.pop(sid, None)
                self._awaiting_sample.pop(sid, None)
                self._settling.pop(sid, None)
                self._legs.pop(sid, None)
                self._reposition.discard(sid)
                self._resample.discard(sid)
                self.record.losses.append((t, sid))
            self._actions.append(Event(f"lost: {', '.join(map(str, lost))}"))
            self._feed(Losses(t, ids(lost)))
        if self._new_returns:
            back, self._new_returns = self._new_returns, []
            self._actions.extend(TakeBack(sid) for sid in back)
        self._check_batteries(snapshot, t)
        # arrivals
        arrived_now = []
        resend: list[tuple[int, np.ndarray]] = []
        for sid, target in list(self.targets.items()):
            if self._arrivals.has_arrived(sid) or sid in self.lost:
                continue
            xyz = self.position(sid)
            dist = math.inf if xyz is None else float(np.linalg.norm(xyz - target))
            if dist <= self.settings.acceptance_m:
                self._legs.pop(sid, None)
                if sid in self._reposition:  # back where the strategy believes it: not news
                    self._reposition.discard(sid)
                    del self.targets[sid]
                    continue
                arrived_now.append(sid)
            elif self._leg_overdue(sid, t):
                self._leg_timed_out(sid, target, dist, t)
            elif t - self._sent_at.get(sid, -math.inf) >= self.settings.retarget_s:
                resend.append((sid, target))
        self._send(resend)
        self._report_failed(t)
        ready = self._arrivals.arrived(arrived_now, set(self.live()))
        if ready:
            for sid in ready:
                self.targets.pop(sid, None)
            xyz = np.array([self.position(s) for s in ready])
            self._feed(Arrivals(t, ids(ready), xyz))
        # readings the strategy waited for when the ground station stopped: once back there
        for sid in [d for d in self._resample if d not in self._reposition]:
            self._resample.discard(sid)
            if sid in self._vehicles and sid not in self.lost:
                self._request_sample(sid, t)
        self._settle(snapshot, t)
        self._sensor_events(snapshot)
        # samples
        if self._awaiting_sample:
            got, timed_out = [], []
            for sid, (after_ms, t_req) in list(self._awaiting_sample.items()):
                v = snapshot.vehicles.get(sid)
                if v is not None and v.co2_boot_ms > after_ms and math.isfinite(v.co2_ppm):
                    got.append(sid)
                    self._sensor_wait.pop(sid, None)
                elif v is not None and v.co2_sensor in SENSOR_WAIT_STATES and (
                        t - self._sensor_wait.setdefault(sid, t) <= SENSOR_WAIT_MAX_S):
                    # issue 15: a warming or zeroing sensor sends nothing for a while; the
                    # sample waits (its time-out counts from when the sensor is back)
                    self._awaiting_sample[sid] = (after_ms, t)
                elif t - t_req > self.settings.sample_timeout_s:
                    timed_out.append(sid)
            if got:
                self._readings(got, snapshot, t)
            for sid in timed_out:
                self._sensor_wait.pop(sid, None)
                v = snapshot.vehicles.get(sid)
                why = f" (CO2 sensor {v.co2_sensor})" if v is not None and v.co2_sensor not in ("", "READY") else ""
                self._fail(sid, "no reading", f"vehicle {sid}: no CO2 reading in "
                           f"{self.settings.sample_timeout_s:g} s{why}; sent home")
            self._report_failed(t)
        return self._take_actions()

    def track(self, t_s: float) -> None:
        """A track point per live vehicle, every ``track_every_s``."""
        if t_s - self._last_track < self.settings.track_every_s:
            return
        self._last_track = t_s
        for sid in self.sysids:
            if sid in self.lost:
                continue
            p = self.position(sid)
            if p is not None:
                self.record.tracks.append(TrackPoint(t_s, sid, float(p[0]), float(p[1]), float(p[2])))

    # ------------------------------------------------------------------ inside the step
    def _fail(self, sysid: int, state: str, text: str, kind: str | None = None) -> None:
        """The core takes ``sysid`` out of the survey: home, and lost at the end of the step
        (:meth:`_report_failed`, one ``Losses`` batch)."""
        self._actions += [Event(e.text, kind, (sysid,)) for e in self.report_out(sysid, state, text)]
        self.targets.pop(sysid, None)
        self._awaiting_sample.pop(sysid, None)
        self._settling.pop(sysid, None)
        self._legs.pop(sysid, None)
        self._arrivals.forget([sysid])
        self._send_home(sysid)
        self.lost.add(sysid)
        self._failed_now.append(sysid)

    def _report_failed(self, t: float) -> None:
        if not self._failed_now:
            return
        failed, self._failed_now = self._failed_now, []
        for sid in failed:
            self.record.losses.append((t, sid))
        self._feed(Losses(t, ids(failed)))

    def _start_leg(self, sysid: int, dist_m: float | None, t: float) -> None:
        """A new leg of ``dist_m`` (None: the position is not known yet, the distance is
        taken at the first step that knows it) starts at ``t``."""
        s = self.settings
        if s.leg_speed_m_s > 0:
            self._legs[sysid] = (t, None if dist_m is None else s.leg_margin_s + dist_m / s.leg_speed_m_s)

    def _leg_overdue(self, sysid: int, t: float) -> bool:
        leg = self._legs.get(sysid)
        if leg is None:
            return False
        t0, allowed = leg
        if allowed is None:
            p, target = self.position(sysid), self.targets.get(sysid)
            if p is None or target is None:
                return False
            self._start_leg(sysid, float(np.linalg.norm(p - target)), t0)
            t0, allowed = self._legs[sysid]
        return t - t0 > allowed

    def _leg_timed_out(self, sysid: int, target: np.ndarray, dist_m: float, t: float) -> None:
        t0, allowed = self._legs[sysid]
        lat, lon, _ = self.frame.to_global(float(target[0]), float(target[1]), 0.0)
        left = "position unknown" if not math.isfinite(dist_m) else f"{dist_m:.1f} m left"
        self._fail(sysid, "leg timed out",
                   f"vehicle {sysid}: did not reach its target ({float(lat):.7f}, {float(lon):.7f}, "
                   f"{float(target[2]):.1f} m) in {allowed:.0f} s ({left}; a target outside its fence "
                   f"is dropped by ArduCopter); sent home", "leg timeout")

    def _check_batteries(self, snapshot: FleetSnapshot, t: float) -> None:
        """Send home a flying vehicle whose charge will not bring it home with the reserve."""
        b = self.settings.battery
        if not b.enabled:
            return
        for sid in self.sysids:
            if sid in self.lost or sid not in self._guided_seen:
                continue
            v = snapshot.vehicles.get(sid)
            if v is None or not v.connected or not math.isfinite(v.battery_pct):
                continue
            hist = self._charge.setdefault(sid, [])
            if not hist or t - hist[-1][0] >= 1.0:
                hist.append((t, v.battery_pct))
                while len(hist) > 2 and t - hist[1][0] >= b.window_s:
                    hist.pop(0)
            if not math.isfinite(v.home_dist_m):
                continue
            alt = v.alt_rel_m if math.isfinite(v.alt_rel_m) else (float(v.xyz_m[2]) if v.xyz_m is not None else 0.0)
            rate = self.drain_pct_per_s(sid)
            need = charge_needed_pct(v.home_dist_m, alt, rate, b)
            if v.battery_pct <= need:
                self._fail(sid, "battery", f"vehicle {sid}: battery {v.battery_pct:.0f} % will not bring it home "
                           f"(needs {need:.1f} %: {v.home_dist_m:.0f} m from home, {alt:.0f} m up, "
                           f"using {rate * 60:.1f} %/min, {b.reserve_pct:g} % reserve); sent home", "battery")

    def _request_sample(self, sysid: int, t: float) -> None:
        """A reading of ``sysid`` is wanted: at once, or once it has settled."""
        s = self.settings
        if s.settle_speed_m_s > 0 or s.settle_s > 0:
            self._settling[sysid] = (t, None)
        else:
            self._ask_reading(sysid, t)

    def _ask_reading(self, sysid: int, t: float) -> None:
        v = self._vehicles.get(sysid)
        if v is not None:
            self._awaiting_sample[sysid] = (max(v.co2_boot_ms, v.position_boot_ms), t)

    def _settle(self, snapshot: FleetSnapshot, t: float) -> None:
        """Readings asked of vehicles that have settled (or waited too long for it)."""
        s = self.settings
        for sid, (t_ask, still) in list(self._settling.items()):
            v = snapshot.vehicles.get(sid)
            speed = v.speed_m_s if v is not None else math.nan
            slow = s.settle_speed_m_s <= 0 or not math.isfinite(speed) or speed <= s.settle_speed_m_s
            if slow:
                still = t if still is None else still
                if t - still >= s.settle_s:
                    del self._settling[sid]
                    self._ask_reading(sid, t)
                    continue
            else:
                still = None
            if t - t_ask >= s.settle_timeout_s:
                del self._settling[sid]
                self._actions.append(Event(
                    f"vehicle {sid}: not settled below {s.settle_speed_m_s:g} m/s in {s.settle_timeout_s:g} s "
                    f"(moving at {speed:.2f} m/s); sampling on the move", "settle", (sid,)))
                self._ask_reading(sid, t)
                continue
            self._settling[sid] = (t_ask, still)

    def _take_actions(self) -> list[Action]:
        actions, self._actions = self._actions, []
        return actions

    def _check_modes(self, snapshot: FleetSnapshot, t: float) -> None:
        """A vehicle that leaves GUIDED on its own (its failsafe, a pilot's switch) or
        disarms is out of the survey: reported lost and left alone, never fought over."""
        for sid in self.sysids:
            if sid in self.lost:
                continue
            v = snapshot.vehicles.get(sid)
            if v is None or not v.connected:
                continue
            if v.guided_armed:
                self._guided_seen.add(sid)
                continue
            if sid in self._guided_seen and sid not in snapshot.commanding:
                why = "disarmed" if not v.armed else f"switched to {v.mode_name}"
                self._actions += self.report_out(sid, "left guided",
                                                 f"vehicle {sid} {why} on its own: out of the survey")
                self._guided_seen.discard(sid)
                self.lost.add(sid)
                self.sent_home.add(sid)
                self.targets.pop(sid, None)
                self._awaiting_sample.pop(sid, None)
                self._settling.pop(sid, None)
                self._legs.pop(sid, None)
                self.record.losses.append((t, sid))
                self._feed(Losses(t, ids([sid])))

    def _sensor_events(self, snapshot: FleetSnapshot) -> None:
        """One event per change of a vehicle's CO2 sensor state, by name (issue 15); the
        first READY is not news."""
        for sid, v in snapshot.vehicles.items():
            was = self._sensor_seen.get(sid, "")
            if v.co2_sensor == was or not v.co2_sensor:
                continue
            self._sensor_seen[sid] = v.co2_sensor
            if v.co2_sensor != "READY" or was:
                words = _SENSOR_WORDS.get(v.co2_sensor, v.co2_sensor)
                self._actions.append(Event(f"vehicle {sid}: CO2 sensor {words}"))

    def _readings(self, sysids: list[int], snapshot: FleetSnapshot, t: float) -> None:
        xy, values = [], []
        for sid in sysids:
            v = snapshot.vehicles[sid]
            self._awaiting_sample.pop(sid, None)
            lat, lon, rel = v.co2_fix if v.co2_fix is not None else (v.lat_deg, v.lon_deg, v.alt_rel_m)
            x, y, _ = self.frame.to_local(lat, lon, self.frame.origin.alt_amsl_m)
            xy.append((float(x), float(y)))
            values.append(v.co2_ppm)
            self.record.samples.append(Co2Sample(t, sid, lat, lon, rel, float(x), float(y), v.co2_ppm,
                                                 v.co2_boot_ms, self._waypoint))
            if self.record.first_contact_s is None and v.co2_ppm >= self.settings.contact_ppm:
                self.record.first_contact_s = t
                self._actions.append(Event(f"plume contact: {v.co2_ppm:.1f} ppm at vehicle {sid}"))
        self._feed(Readings(t, ids(sysids), np.array(xy), np.array(values)))

    def _move_event(self, move) -> None:
        """A LoCUS slot change has started: heir dispatched, rebalance or re-insertion."""
        sid = move.drone
        if move.reason == "heir":
            self._actions.append(Event(f"heir {sid} dispatched to slot {move.to_slot}", "heir", (sid,)))
        elif move.reason == "rebalance":
            self._actions.append(Event(f"rebalance: vehicle {sid} to slot {move.to_slot}", "rebalance", (sid,)))
        else:
            self._actions.append(Event(f"re-insertion: vehicle {sid} joins slot {move.to_slot}", "reinsert",
                                       (sid,)))

    def _phase_change(self, before: str, after: str) -> None:
        if before == after:
            return
        t = self._t
        if after == "healing" and self._heal is None:
            last_end = max((h.end_s or 0.0 for h in self.record.heals), default=-math.inf)
            self._heal = HealEpisode(t, lost=tuple(s for ts, s in self.record.losses if ts >= last_end))
            self.record.heals.append(self._heal)
            self._actions.append(Event("healing: the swarm holds while heirs fly to the failed slots"))
        elif self._heal is not None and after != "healing":
            self._heal.end_s = t
            self._actions.append(Event(f"healed in {self._heal.duration_s:.1f} s"))
            self._heal = None

    def _execute(self, commands: list[Command]) -> None:
        for cmd in commands:
            if isinstance(cmd, GoTo):
                self._go_to(cmd)
            elif isinstance(cmd, TakeOff):
                self._takeoff_alt_m = cmd.alt_m
                self._actions.append(Event(f"take-off: {len(cmd.drones)} vehicle(s) to {cmd.alt_m:g} m",
                                           "takeoff", tuple(int(s) for s in cmd.drones.tolist())))
                self._actions.extend(StartTakeOff(int(s), cmd.alt_m) for s in cmd.drones.tolist())
            elif isinstance(cmd, Sample):
                self._waypoint += 1
                self._snapshot(cmd.drones.tolist())
                for sid in cmd.drones.tolist():
                    sid = int(sid)
                    if sid not in self._vehicles or sid in self.lost:
                        continue
                    self._request_sample(sid, self._t)
            elif isinstance(cmd, Hold):
                for sid in cmd.drones.tolist():
                    self.targets.pop(int(sid), None)
                self._hold([int(s) for s in cmd.drones.tolist()])
            elif isinstance(cmd, Land):
                for sid in cmd.drones.tolist():
                    sid = int(sid)
                    self.targets.pop(sid, None)
                    self._awaiting_sample.pop(sid, None)
                    self._settling.pop(sid, None)
                    self._legs.pop(sid, None)
                    self._arrivals.forget([sid])
                    if cmd.home:
                        self._send_home(sid)
                    else:
                        self._actions.append(SetMode(sid, "LAND"))
            elif isinstance(cmd, MissionDone):
                self.done = cmd

    def _go_to(self, cmd: GoTo) -> None:
        group = []
        sends = []
        for sid, xyz in zip(cmd.drones.tolist(), np.asarray(cmd.xyz_m, dtype=float)):
            sid = int(sid)
            if sid in self.lost:
                continue
            self.targets[sid] = xyz.copy()
            p = self.position(sid)
            self._start_leg(sid, None if p is None else float(np.linalg.norm(p - xyz)), self._t)
            sends.append((sid, xyz))
            group.append(sid)
        self._send(sends)
        self._arrivals.sent(group, formation=cmd.formation)

    def _snapshot(self, drones: list[int]) -> None:
        xy = []
        for sid in drones:
            p = self.position(int(sid))
            xy.append((float(p[0]), float(p[1])) if p is not None else (math.nan, math.nan))
        self.record.snapshots.append(FormationSnapshot(self._t, self._waypoint, self.strategy.status().phase,
                                                       tuple(int(s) for s in drones), tuple(xy)))

    def _send(self, sends: list[tuple[int, np.ndarray]]) -> None:
        """Guided targets for several vehicles, converted to global in one pymap3d call
        (a call costs ~0.1 ms whatever its size)."""
        if not sends:
            return
        xyz = np.array([x for _, x in sends], dtype=float).reshape(-1, 3)
        lat, lon, _ = self.frame.to_global(xyz[:, 0], xyz[:, 1], np.zeros(len(xyz)))
        lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
        out = []
        for k, (sysid, _) in enumerate(sends):
            out.append((sysid, float(lat[k]), float(lon[k]), float(xyz[k, 2])))
            self._sent_at[sysid] = self._t
        self._actions.append(SendTargets(tuple(out)))

    def _hold(self, sysids: list[int]) -> None:
        sends = []
        for sid in sysids:
            p = self.position(sid)
            if p is not None:
                sends.append((sid, p))
        self._send(sends)

    def _send_home(self, sysid: int) -> None:
        self.sent_home.add(sysid)
        self._actions.append(SetMode(sysid, "RTL"))


def rebuild(make_strategy: Callable[[], Strategy], t0_s: float,
            observations: list[Observation]) -> tuple[Strategy, list[list[Command]]]:
    """A fresh strategy from ``make_strategy()``, started at ``t0_s`` and given
    ``observations`` in order; returns it and every command list it returned (the start's
    first): what a recorder saw, if the strategy is the same."""
    strategy = make_strategy()
    out = [strategy.start(t0_s)]
    for obs in observations:
        out.append(strategy.handle(obs))
    return strategy, out
