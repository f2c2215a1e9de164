"""The batch simulator: mission strategies flown by in-process point-mass drones, fast.

Theory of operation
-------------------
A :class:`BatchSim` holds *lanes*, one per simulated drone, in flat numpy arrays, and
*trials*, each with its own lanes, plume and failure streams. Strategies (LoCUS, MoBS,
unchanged from what the live ground station flies) are attached to lanes: a LoCUS survey
drives the lanes of one trial; a MoBS survey, whose drones never communicate, may drive the
lanes of many trials at once, so one numpy call serves thousands of drones.

Time is an integer count of ticks of 1/16 s. The simulator never steps tick by tick: it
jumps from event to event through a priority queue, with events ordered failure, then
success, then arrival within a tick.

* **Arrivals.** Every hop is a rest-to-rest straight flight (:class:`PointMass`), so its
  duration is closed form; the arrival tick is the first tick at or after the end of the
  flight. A :class:`~missions.protocol.GoTo` of a whole formation is reported as one batch
  when the last drone has arrived (the LoCUS barrier); other GoTos per tick.
* **Success.** When a hop is scheduled, the first tick at which the drone lies within
  ``success_radius_m`` (horizontally) of its trial's plume maximum is solved for on the
  segment (a quadratic in the flown fraction) and queued; a new plan invalidates it.
* **Failures.** A drone fails on a tick with probability ``p = 1 - (1 - p_f)(1 - p_p r)``,
  ``r`` the reading where it is on that tick. Rather than a draw per tick, the simulator
  *thins* a bound ``q >= p``: candidate ticks come at rate ``q`` (geometric gaps) and a
  candidate at tick ``k`` is a failure with probability ``p_k / q``, reading the plume only
  there. A tick is then a failure with probability ``q * p_k / q = p_k``, independently of
  every other tick: the per-tick model exactly, at a cost proportional to ``q``. During a
  hop the bound is ``p_f`` when the hop stays out of the plume's box, else
  ``1 - (1 - p_f)(1 - p_p)``; hovering, the reading is constant and the rate is ``p``
  itself. The rate is chosen anew, and the pending candidate redrawn from that tick on
  (geometric gaps forget the past), whenever a plan changes or a hop ends. Each drone
  draws from its own stream, so a trial's failures do not depend on the trials sharing
  its simulator. ``per_tick=True`` instead draws
  :meth:`FailureModel.step` every tick and checks success on every tick: the slow
  reference the tests compare against.

A trial ends when a live drone reaches the maximum (found), when all its drones are lost,
when its strategy declares the mission done, or at ``max_ticks``.

**Two success definitions.** The success event above is a *pass*. With
``until_reading`` (what :func:`run_trials` does) a pass only notes the trial's state then
(:meth:`BatchSim._pass`: contact, losses, distance with the hops in flight cut short, the
strategy's status: what ending there would have left) and the trial flies on until a live
drone *takes a reading* within the success radius (checked where readings are taken), or
until it ends otherwise. Nothing before the pass changes, so the record's pass columns are
those of a run that ends at the pass (``until_reading=False``, the committed records').
"""

from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from mavlink_sim import kernels
from mavlink_sim.experiments.trials import (
    SimConfig,
    TrialRecord,
    TrialSpec,
    plume_seed,
    trial_seeds,
)
from mavlink_sim.failures import TICK_S, FailureModel
from mavlink_sim.plume import (
    PLUME_HALF_WIDTH_M,
    PLUME_LENGTH_M,
    THRESHOLD,
    NormalisedPlume,
    _normalised_in_box,
    normalised_value_at,
)
from mavlink_sim.sensor import Sba5Config, lagged_after_hop
from missions._numpy import count_nonzero
from missions.dynamics import PointMass
from missions.locus.survey import LocusConfig
from missions.mobs import MobsConfig
from missions.protocol import (
    Arrivals,
    GoTo,
    Hold,
    Land,
    Losses,
    MissionDone,
    Readings,
    Sample,
    Strategy,
    StrategyStatus,
    TakeOff,
)
from missions.strategies import FORMATION_ALGORITHMS, StrategyConfig, build_strategy
from missions.streams import DroneStreams

__all__ = ["BatchSim", "run_trials"]

_LOSS, _FAIL, _SUCCESS, _ARRIVE = -1, 0, 1, 2  # _LOSS: a scripted loss (schedule_loss)
_BATCH_TICKS = 64  # how far apart arrivals of independent drones may be handled together
_NEVER = np.iinfo(np.int64).max // 4
_EPS = 1e-9
_FAILURE_BLOCK = 128  # failure numbers generated per lane at a time (the same numbers)
_FEW = 4  # draws for at most this many drones go one by one (see _draw_candidates)
_count = count_nonzero  # cheaper than ndarray.any() on small arrays
_max = np.maximum.reduce  # ndarray.max without its Python wrapper
_min = np.minimum.reduce
_add = np.add.reduce
_CLEARANCE_SLACK_M = 1e-6  # taken off clearances: far more than their rounding errors
_RECHECK_M = 20.0  # flown before clearances found at the plume are worked out again
SENSOR_PPM_PER_UNIT = 200.0  # ppm of a normalised reading of 1 (locus sim --peak-ppm's default): noise


def _ticks(n: int, tick: int) -> np.ndarray:
    """``np.full(n, tick)`` for an integer tick, without its Python wrapper."""
    out = np.empty(n, dtype=np.int64)
    out.fill(tick)
    return out


@dataclass(eq=False)
class _Trial:
    spec: TrialSpec | None
    lanes: np.ndarray
    plume: NormalisedPlume
    failure_rng: np.random.Generator | np.random.SeedSequence
    p_f: float = 0.0
    p_p: float = 0.0
    strategy: Any = None
    mission_seed: Any = None
    contact_tick: int = -1
    end_tick: int = -1
    end_reason: str = ""
    found: bool = False
    # Both success definitions (see BatchSim): the tick a live drone first passed within
    # the success radius, and what the trial looked like then (its record's columns of
    # the "pass" definition); the tick a live drone first took a reading there.
    pass_tick: int = -1
    pass_seq: int = -1  # the last event sequence number queued before the pass
    at_pass: dict | None = None
    reading_tick: int = -1
    # Clearances (a trial alone in its simulator, event mode): lower bounds on the
    # horizontal distance from any point of any lane's plan (its hop, or where it
    # hovers) to the plume's maximum and to the plume's box, less the longest hops
    # planned since they were worked out (see BatchSim._fly).
    peak_clear_m: float = -math.inf
    box_clear_m: float = -math.inf
    flown_m: float = 0.0  # longest hops planned, summed
    recheck_m: float = 0.0  # flown_m from which the clearances may be worked out again

    @property
    def running(self) -> bool:
        return self.end_tick < 0


@dataclass(eq=False, slots=True)
class _SwitchChain:
    """A failure event's lanes whose candidates are all switches to a zero rate (see
    :meth:`BatchSim._push_chain`)."""

    entries: list[tuple[int, int, int]]
    start: int


@dataclass(eq=False)
class _Group:
    """A strategy and the lanes it drives; vehicle id ``v`` of the strategy is lane
    ``lanes[v]``."""

    strategy: Any
    lanes: np.ndarray
    trials: list[_Trial] = field(default_factory=list)
    independent: bool = field(init=False)
    """Its drones never interact (MoBS): their events may be batched across ticks.
    Otherwise they share one clock, ``clock`` (ticks; ``BatchSim.now`` of its lanes)."""
    clock: int = 0

    def __post_init__(self) -> None:
        self.independent = bool(self.strategy.independent_drones)


class BatchSim:
    """An in-process fleet of point-mass drones driving mission strategies.

    Args:
        config: physics, limits and success radius.
        per_tick: step every tick with per-tick failure draws and success checks (the
            reference model; slow).
        until_reading: keep flying a trial after a live drone has passed within the
            success radius (the "pass" success: its state then is kept in
            ``trial.at_pass``) until a live drone *takes a reading* within it (the
            "reading" success, the paper's text), or the trial ends otherwise. False:
            end at the pass, as the committed records were made.
    """

    # Fast paths of the failure model, each giving the records of the plain array code
    # (tests/test_speed_equivalence.py turns them off): switch chains (_push_chain),
    # one-lane events and plans in plain floats, draws one by one for a few lanes.
    switch_chains = True
    switches_at_once = True  # a chain's switches made at once where nothing can come between
    scalar_paths = True
    few_draws = _FEW
    # Arrivals of trials flown on after their pass gathered in a batch of their own, as
    # the other independent arrivals are (see _flown_on); off: each handled at once.
    flown_on_batches = True
    # Compiled kernels (mavlink_sim/kernels.py) for the array work of hops, failure plans,
    # draws and events, and plume readings, each leaving every bit as the numpy code
    # does (windless plumes, event mode); off: the numpy code.
    compiled_paths = True

    def __init__(self, config: SimConfig, *, per_tick: bool = False, settle_s: float = 0.0,
                 sensor: Sba5Config | None = None, sensor_rng: np.random.Generator | None = None,
                 until_reading: bool = False) -> None:
        self.config = config
        self.per_tick = per_tick
        self.until_reading = until_reading
        # Issue 15, off by default (every result unchanged): a hover of settle_s after each
        # arrival before the reading, and the sensor's response lag (and noise) on readings.
        if (settle_s or sensor is not None) and per_tick:
            raise ValueError("settle_s and a sensor model need the event engine (per_tick=False)")
        if not (math.isfinite(settle_s) and settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0, got {settle_s!r}")
        self.settle_ticks = round(settle_s / TICK_S)
        self.sensor = sensor
        self.sensor_rng = sensor_rng if sensor_rng is not None else np.random.default_rng(0)
        self.body = PointMass(config.max_speed_m_s, config.max_accel_m_s2)
        self._trials: list[_Trial] = []
        self._groups: list[_Group] = []
        self._n = 0
        self._events: list[tuple] = []
        self._seq = 0
        self._scripted = False  # schedule_loss was called (see _switch_at_once)
        self._at_once = False  # the plan being drawn may switch at once (see _fly)

    # -------------------------------------------------------------- building

    def add_trial(
        self,
        plume: NormalisedPlume,
        n_drones: int,
        failures: FailureModel,
        failure_rng: np.random.Generator | np.random.SeedSequence,
        spec: TrialSpec | None = None,
    ) -> _Trial:
        """Add a trial with ``n_drones`` lanes at the take-off point; returns its handle.

        ``failure_rng`` is the trial's source of failures: a generator, or the seed
        sequence to make one from (only the per-tick reference draws from it; events
        draw from per-drone streams spawned from its seed sequence)."""
        lanes = np.arange(self._n, self._n + n_drones)
        self._n += n_drones
        trial = _Trial(spec, lanes, plume, failure_rng,
                       failures.p_generic_per_tick, failures.p_plume_per_tick)
        self._trials.append(trial)
        return trial

    def attach(self, strategy: Any, trials: list[_Trial]) -> None:
        """Let ``strategy`` drive the lanes of ``trials`` (vehicle ids 0, 1, ... in order)."""
        lanes = np.concatenate([t.lanes for t in trials])
        group = _Group(strategy, lanes, trials)
        for t in trials:
            t.strategy = strategy
        self._groups.append(group)

    def schedule_loss(self, trial: _Trial, drones, tick: int) -> None:
        """Scripted faults (tests): ``trial``'s vehicles ``drones`` fail at ``tick`` (at
        most one batch of losses per call, before anything else of that tick); call after
        :meth:`run` has started (from a strategy's ``handle``) or before it."""
        lanes = trial.lanes[np.asarray(drones, dtype=np.int64)]
        self._scripted = True
        self._push(int(tick), _LOSS, lanes, np.zeros(len(lanes), dtype=np.int64))

    # --------------------------------------------------------------- running

    def run(self) -> list[_Trial]:
        """Fly every trial to its end; returns the trials in the order added."""
        self._allocate()
        for g in self._groups:
            self._execute(g, g.strategy.start(0.0))
        if self.per_tick:
            self._run_per_tick()
        else:
            self._run_events()
        for trial in self._trials:
            if trial.running:
                self._end(trial, self.config.max_ticks, "time limit")
        return self._trials

    def _allocate(self) -> None:
        n = self._n
        self._running = len(self._trials)
        self._all = np.arange(n)  # every lane, in order: index arrays equal to it become it
        self._all_list = self._all.tolist()
        self._all_live = True  # no lane has failed or ended yet
        self._invalidations = 0  # holds, failures, ends and re-flights in flight (_push)
        # The per-lane state the compiled kernels read: rows of a few matrices (one
        # argument each, see kernels.LANE_*), each row an array of its own here.
        self._lane_xyz = np.zeros((2, n, 3))
        self._lane_f = np.zeros((len(kernels.LANE_FLOATS), n))
        self._lane_i = np.zeros((len(kernels.LANE_INTS), n), dtype=np.int64)
        self._lane_b = np.zeros((len(kernels.LANE_FLAGS), n), dtype=bool)
        self.pos, self.to = self._lane_xyz  # where a lane is, or where its hop started if
        # moving; the end of its latest hop
        (self.hop_m, self.distance_m, self.p_f, self.p_p,
         self.q,  # candidate rate bound in the plume: 1 - (1 - p_f)(1 - p_p)
         self.bound,  # candidate rate now
         self.hover_p,  # failure probability per tick hovering after the hop
         ) = self._lane_f
        (self.t0, self.t1, self.ver,
         self.bound_end,  # tick the hop's bound ends
         self.fail_ver,
         self.fail_tick,  # next failure candidate
         ) = self._lane_i
        (self.moving, self.alive, self.active, self.perturbed,
         self.switching,  # the queued tick ends the rate's span
         ) = self._lane_b
        self.alive.fill(True)
        self.active.fill(True)
        self.bound_end.fill(_NEVER)
        self.fail_tick.fill(_NEVER)
        self.now = np.zeros(n, dtype=np.int64)  # each lane's clock, ticks
        self.trial_of = np.zeros(n, dtype=np.int64)
        self.group_of = np.zeros(n, dtype=np.int64)
        self.vehicle_of = np.zeros(n, dtype=np.int64)
        self.src = np.zeros((n, 2))
        self.peak = np.zeros((n, 2))
        self.wind = np.zeros(n)
        if self.sensor is not None:  # the sensor model: the air and its reading at the last one
            self.sense_x, self.sense_y = np.zeros(n), np.zeros(n)  # take-off: the background
            self.sense_tick = np.zeros(n, dtype=np.int64)
        self.passed = np.zeros(n, dtype=bool)  # the lane's trial has passed (until_reading)
        self._any_passed = False
        for k, trial in enumerate(self._trials):
            lanes = trial.lanes
            self.trial_of[lanes] = k
            self.src[lanes] = trial.plume.source_xy_m
            self.peak[lanes] = trial.plume.max_location_m
            self.perturbed[lanes] = trial.plume.perturbed
            self.wind[lanes] = trial.plume.wind_dir_rad
            self.p_f[lanes] = trial.p_f
            self.p_p[lanes] = trial.p_p
            self.q[lanes] = 1.0 - (1.0 - trial.p_f) * (1.0 - trial.p_p)
        for g_index, g in enumerate(self._groups):
            if len(g.lanes) == n and g.lanes.tolist() == self._all_list:
                g.lanes = self._all
            self.group_of[g.lanes] = g_index
            self.vehicle_of[g.lanes] = np.arange(len(g.lanes))
        # Constant from here on: shortcuts for the common cases.
        trials = self._trials
        self._windless = not any(t.plume.wind_dir_rad for t in trials)  # no frame to turn
        flags = {t.plume.perturbed for t in trials}
        self._one_plume = flags.pop() if len(flags) == 1 else None  # every lane's variant
        self._any_p_p = any(t.p_p > 0 for t in trials)  # any rate that changes with the plan
        self._all_drawn = False  # every lane has drawn its first candidate
        # Switch chains (see _queue_candidates) where no arrivals are batched across ticks.
        self._chains = (self.switch_chains and not self.per_tick
                        and not any(g.independent for g in self._groups))
        self._scalar = self.scalar_paths and self._windless  # one-lane failure paths in floats
        self._few = self.few_draws  # draws for this many lanes or fewer one by one
        self._kernels = None  # the compiled kernels, when used (windless plumes only)
        if self.compiled_paths and self._windless and not self.per_tick:
            self._kernels = kernels
            self._peaks = kernels.plume_constants()
            self._lane_buf = np.empty(n, dtype=np.int64)
        # A trial alone in an event-mode simulator keeps clearances (see _fly).
        self._solo = self._trials[0] if len(self._trials) == 1 and not self.per_tick else None
        if self._solo is not None:
            self._work_out_clearances(self._solo)
        self._can_fail = self._any_p_p or any(t.p_f > 0 for t in trials)
        if self._can_fail and self.settle_ticks:
            raise ValueError("settle_s needs p_f = p_p = 0 (failures while settling are not modelled)")
        if not self._can_fail:
            self._all_drawn = True  # no lane can fail: no candidates, no streams
        elif not self.per_tick:
            self._fail_random = DroneStreams(
                [s for t in trials for s in _seed_sequence(t.failure_rng).spawn(len(t.lanes))],
                block=_FAILURE_BLOCK)
            self._replan_failures(np.arange(n), self.now)
            self._all_drawn = True

    def _push(self, tick: int, kind: int, lanes: np.ndarray, versions: np.ndarray) -> None:
        """Queue an event on lanes that are live, active and of ``versions`` now.

        An arrival or success event turns invalid only when one of its drones stops
        flying that hop first: it is held, fails or ends, or is sent elsewhere while in
        flight (a drone is given a new hop only after arriving otherwise). Each of those
        counts in :attr:`_invalidations`; the event carries the count, and if it has not
        moved by the time the event is taken, the lanes need no look."""
        if tick > self.config.max_ticks:
            return
        self._seq += 1
        heapq.heappush(self._events,
                       (int(tick), kind, self._seq, lanes, versions, self._invalidations))

    def _run_events(self) -> None:
        events = self._events
        independent = [g.independent for g in self._groups]
        one_group = len(independent) == 1
        in_batch = np.zeros(self._n, dtype=bool)  # (kept only where failure events come)
        track = self._can_fail
        batch: list[np.ndarray] = []  # lanes of the arrivals gathered, and their ticks
        batch_ticks: list[int] = []
        batch_start = 0

        # Trials flown on after their pass share the simulator with trials that have not
        # passed (MoBS: one simulator a chunk). What the others see must be what they
        # would see had the passed trials ended at their pass, as in a run that ends every
        # trial there: an event queued after a trial's pass is invisible to the batch
        # (``_after_pass``) and is handled on its own (_flown_on); an event queued before
        # it is judged for the batch as it was, and its lanes of passed trials are handled
        # on their own.
        split = self.until_reading and len(self._trials) > 1
        # Their arrivals wait in a batch of their own (sensor noise, drawn from one stream
        # in the order readings are taken, keeps them one by one).
        self._fo_batching = split and self.flown_on_batches and self.sensor is None
        self._fo_lanes: list[np.ndarray] = []
        self._fo_ticks: list[int] = []
        self._fo_start = 0
        self._fo_in = np.zeros(self._n, dtype=bool) if self._fo_batching else None

        def passes_batch(event: tuple) -> bool:
            """May this event be taken while independent arrivals wait in the batch?"""
            tick, kind, _, lanes, _, _ = event
            if split and self._any_passed and self._after_pass(event):
                return True
            if not independent[0 if one_group else self.group_of[lanes[0]]]:
                return False
            if kind == _ARRIVE:
                return tick < batch_start + _BATCH_TICKS
            return kind == _FAIL and not _count(in_batch[lanes])

        while True:
            if batch and not (events and passes_batch(events[0])):
                lanes = np.concatenate(batch)
                if track:
                    in_batch[lanes] = False
                self._arrive(lanes, np.array(batch_ticks).repeat([len(b) for b in batch]))
                batch.clear()
                batch_ticks.clear()
            if self._fo_lanes and not (events and self._running and self._fo_may_wait(events[0])):
                self._flush_flown_on()  # (may queue events: look again)
                continue
            if not events or self._running == 0:
                return
            tick, kind, _, lanes, versions, stamp = heapq.heappop(events)
            if split and self._any_passed and versions is not None:
                passed = self.passed[lanes]
                n_passed = _count(passed)
                if n_passed:
                    if n_passed < len(lanes):  # queued before a pass: the rest as it was
                        self._flown_on(tick, kind, lanes[passed], versions[passed])
                        lanes, versions = lanes[~passed], versions[~passed]
                        stamp = -1  # (look at the lanes)
                    else:
                        self._flown_on(tick, kind, lanes, versions)
                        continue
            if kind <= _FAIL:
                if versions is None:  # (a _SwitchChain: see _queue_candidates)
                    self._switch_chain(tick, lanes)
                elif kind == _FAIL:
                    self._failure_event(tick, lanes, versions)
                else:
                    live = lanes[self.alive[lanes] & self.active[lanes]]
                    if len(live):
                        self._fail(live, tick)
                continue
            if stamp == self._invalidations:  # nothing invalidated since it was queued
                ok, n_ok = None, len(lanes)
            else:
                ok = self.alive[lanes] & self.active[lanes] & (self.ver[lanes] == versions)
                n_ok = _count(ok)
            if n_ok == 0:
                continue
            if n_ok < len(lanes):
                lanes = lanes[ok]
            if kind == _SUCCESS:
                trial = self._trials[self.trial_of[lanes[0]]]
                if trial.running and trial.pass_tick < 0:
                    self._pass(trial, tick)
            elif independent[0 if one_group else self.group_of[lanes[0]]]:
                # Independent drones: gather the arrivals of the next few ticks and handle
                # them in one call, each drone at its own tick. A success, or a failure of
                # a drone in the batch, ends the batch first, so every drone still sees
                # its own events in order.
                if not batch:
                    batch_start = tick
                batch.append(lanes)
                batch_ticks.append(tick)
                if track:
                    in_batch[lanes] = True
            else:
                self._arrive(lanes, tick)

    def _after_pass(self, event: tuple) -> bool:
        """Was ``event`` queued after its trial's pass (its lanes all of that trial)?"""
        if event[4] is None:  # a switch chain (never with batched arrivals)
            return False
        trial = self._trials[self.trial_of[event[3][0]]]
        return 0 <= trial.pass_seq < event[2]

    def _flown_on(self, tick: int, kind: int, lanes: np.ndarray, versions: np.ndarray) -> None:
        """An event of lanes of trials flown on after their pass, taken outside the batch
        of the others' arrivals. Arrivals of independent drones wait in a batch of their
        own, under the same rules (the next few ticks, each drone at its own tick; a
        failure or loss of one of them handles the batch first); the rest at once."""
        if kind == _FAIL:
            self._failure_event(tick, lanes, versions)
            return
        ok = self.alive[lanes] & self.active[lanes]
        if kind != _LOSS:
            ok &= self.ver[lanes] == versions
        if not _count(ok):
            return
        lanes = lanes[ok]
        if kind == _LOSS:
            self._fail(lanes, tick)
        elif kind == _ARRIVE:
            if not (self._fo_batching and self._groups[self.group_of[lanes[0]]].independent):
                self._arrive(lanes, _ticks(len(lanes), tick))
                return
            if not self._fo_lanes:
                self._fo_start = tick
            self._fo_lanes.append(lanes)
            self._fo_ticks.append(tick)
            self._fo_in[lanes] = True
        # (_SUCCESS: the trial has passed already)

    def _fo_may_wait(self, event: tuple) -> bool:
        """May ``event`` be taken while flown-on arrivals wait in their batch? Not once it
        lies past the batch's ticks, nor a failure or loss of one of its drones (their
        arrivals, and what they queue, come first)."""
        tick, kind, _, lanes, versions, _ = event
        if tick >= self._fo_start + _BATCH_TICKS:
            return False
        if kind <= _FAIL and versions is not None:
            return not _count(self._fo_in[lanes])
        return True

    def _flush_flown_on(self) -> None:
        """Handle the batch of flown-on arrivals (lanes of trials that ended since they
        joined it, at a reading within the radius in an earlier batch, are dropped)."""
        lanes = np.concatenate(self._fo_lanes)
        ticks = np.array(self._fo_ticks).repeat([len(b) for b in self._fo_lanes])
        self._fo_lanes.clear()
        self._fo_ticks.clear()
        self._fo_in[lanes] = False
        ok = self.active[lanes]
        if _count(ok) < len(lanes):
            lanes, ticks = lanes[ok], ticks[ok]
        if len(lanes):
            self._arrive(lanes, ticks)

    def _run_per_tick(self) -> None:
        """Reference: every tick, per-tick failure draws and success checks."""
        events = self._events
        models = [FailureModel(t.p_f, t.p_p) for t in self._trials]
        generators = [_generator(t.failure_rng) for t in self._trials]
        radius = self.config.success_radius_m
        for tick in range(1, self.config.max_ticks + 1):
            if self._running == 0:
                return
            running = [k for k, t in enumerate(self._trials) if t.running]
            self.now[:] = tick
            for g in self._groups:
                g.clock = tick
            for k in running:
                trial = self._trials[k]
                lanes = trial.lanes[self.alive[trial.lanes]]
                if len(lanes) == 0:
                    continue
                here = self._position_at(lanes, tick)
                readings = self._reading(lanes, here[:, :2])
                failed = models[k].step(np.ones(len(lanes), bool), readings, generators[k])
                if failed.any():
                    self._fail(lanes[failed], tick)
                near = np.hypot(*(here[:, :2] - self.peak[lanes]).T) <= radius
                if trial.running and trial.pass_tick < 0 and (near & self.alive[lanes]).any():
                    self._pass(trial, tick)
            while events and events[0][0] <= tick:
                _, kind, _, lanes, versions, _ = heapq.heappop(events)
                if kind != _ARRIVE:
                    continue
                ok = self.alive[lanes] & self.active[lanes] & (self.ver[lanes] == versions)
                if ok.any():
                    self._arrive(lanes[ok], _ticks(int(ok.sum()), tick))

    # ---------------------------------------------------------------- events

    def _set_clock(self, g: _Group, lanes: np.ndarray, ticks: int | np.ndarray) -> None:
        """Advance the clocks of an event's lanes (``ticks``: one per lane, or one for
        all); a formation's drones share one clock."""
        if g.independent:
            self.now[lanes] = ticks
            return
        tick = int(_max(ticks)) if isinstance(ticks, np.ndarray) else ticks
        g.clock = tick
        if g.lanes is self._all:
            self.now.fill(tick)
        else:
            self.now[g.lanes] = tick

    def _clock(self, g: _Group, lanes: np.ndarray) -> int | np.ndarray:
        """The clocks of ``lanes`` of ``g``: one tick for a formation, else one per lane."""
        return self.now[lanes] if g.independent else g.clock

    def _vehicles(self, g: _Group, lanes: np.ndarray) -> np.ndarray:
        """The vehicle ids of ``lanes`` of ``g`` (the lanes themselves when ``g`` drives
        every lane in order; the simulator never changes an index array it made)."""
        return lanes if g.lanes is self._all else self.vehicle_of[lanes]

    def _by_group(self, lanes: np.ndarray):
        """``(group, its lanes among lanes, their selector)`` for each group there."""
        if len(self._groups) == 1:
            yield self._groups[0], lanes, slice(None)
            return
        groups = self.group_of[lanes]
        for g_index in np.unique(groups):
            sel = groups == g_index
            yield self._groups[g_index], lanes[sel], sel

    def _fail(self, lanes: np.ndarray, tick: int) -> None:
        self._stop(lanes, tick)
        self.alive[lanes] = False
        self.moving[lanes] = False
        self._invalidations += 1
        self._all_live = False
        for g, mine, _ in self._by_group(lanes):
            self._set_clock(g, mine, tick)
            self._execute(g, g.strategy.handle(Losses(tick * TICK_S, self.vehicle_of[mine])))
        for t_index in np.unique(self.trial_of[lanes]):
            trial = self._trials[t_index]
            if trial.running and not self.alive[trial.lanes].any():
                self._end(trial, tick, "all lost")

    def _arrive(self, lanes: np.ndarray, ticks: int | np.ndarray) -> None:
        """``lanes`` reached their targets, each at its tick of ``ticks`` (or all at one)."""
        if lanes is self._all:
            np.copyto(self.pos, self.to)
            self.distance_m += self.hop_m
            self.moving.fill(False)
        elif len(lanes) == 1:
            lane = int(lanes[0])
            self.pos[lane] = self.to[lane]
            self.distance_m[lane] += self.hop_m[lane]
            self.moving[lane] = False
        else:
            self.pos[lanes] = self.to.take(lanes, axis=0)
            self.distance_m[lanes] += self.hop_m[lanes]
            self.moving[lanes] = False
        if len(self._groups) == 1:
            self._arrive_group(self._groups[0], lanes, ticks)
            return
        one_tick = not isinstance(ticks, np.ndarray)
        for g, mine, sel in self._by_group(lanes):
            self._arrive_group(g, mine, ticks if one_tick else ticks[sel])

    def _arrive_group(self, g: _Group, lanes: np.ndarray, ticks: int | np.ndarray) -> None:
        self._set_clock(g, lanes, ticks)
        t_s = (_max(ticks) if isinstance(ticks, np.ndarray) else ticks) * TICK_S
        obs = Arrivals(t_s, self._vehicles(g, lanes), self.pos.take(lanes, axis=0))
        self._execute(g, g.strategy.handle(obs))

    def _pass(self, trial: _Trial, tick: int) -> None:
        """A live drone of ``trial`` lies within the success radius at ``tick``: keep what
        the trial's record says under the "pass" definition, and end it there unless it
        flies on to a reading (``until_reading``)."""
        trial.pass_tick = tick
        trial.pass_seq = self._seq
        if not self.until_reading:
            self._end(trial, tick, "found")
            return
        # What _end would leave: the hops in flight cut short at tick (their distance so
        # far counted, in the same operations), a contact read after tick dropped.
        lanes = trial.lanes
        distance = self.distance_m[lanes].copy()
        moving = self.moving[lanes] & self.alive[lanes]
        if _count(moving):
            lm = lanes[moving]
            distance[moving] += self._along_hops(lm, _ticks(len(lm), tick))[0]
        trial.at_pass = dict(
            contact_tick=trial.contact_tick if trial.contact_tick <= tick else -1,
            drones_lost=int((~self.alive[lanes]).sum()),
            distance_m=float(distance.sum()),
            status=trial.strategy.status() if trial.strategy is not None else None,
        )
        self.passed[lanes] = True
        self._any_passed = True

    def _note_reading_success(self, lanes: np.ndarray, xy: np.ndarray,
                              ticks: int | np.ndarray) -> None:
        """End the trials (already passed) of which a live drone of ``lanes`` read within
        the success radius of the maximum, at the tick of that reading."""
        mine = self.passed[lanes]
        if not _count(mine):
            return
        off = xy[mine] - self.peak.take(lanes[mine], axis=0)
        near = np.hypot(off[:, 0], off[:, 1]) <= self.config.success_radius_m
        if not _count(near):
            return
        t = np.broadcast_to(np.asarray(ticks), lanes.shape)[mine][near]
        hits = lanes[mine][near]
        if len(t) > 1:  # a batch's drones at their own ticks: each trial's first reading
            order = np.argsort(t, kind="stable")
            hits, t = hits[order], t[order]
        for lane, tick in zip(hits.tolist(), t.tolist()):
            trial = self._trials[self.trial_of[lane]]
            if trial.running:
                trial.reading_tick = int(tick)
                self._end(trial, int(tick), "found")

    def _end(self, trial: _Trial, tick: int, reason: str) -> None:
        self._running -= 1
        self._invalidations += 1
        self._all_live = False
        trial.end_tick = tick
        trial.end_reason = reason
        trial.found = reason == "found"
        if trial.contact_tick > tick:  # read by a batched drone after the end
            trial.contact_tick = -1
        lanes = trial.lanes
        moving = lanes[self.moving[lanes] & self.alive[lanes]]
        if len(moving):
            self._stop(moving, tick)
            self.moving[moving] = False
        self.active[lanes] = False

    # ------------------------------------------------------------- commands

    def _execute(self, g: _Group, commands: list) -> None:
        """Carry out a strategy's commands, each drone at its own clock (a Sample is
        answered at the same tick, after the rest of the batch: see missions.protocol)."""
        todo = list(commands)
        while todo:
            cmd = todo.pop(0)
            if isinstance(cmd, GoTo):
                lanes, ok = self._commanded(g, cmd.drones)
                target = np.asarray(cmd.xyz_m, float)
                if ok is not None:
                    lanes, target = lanes[ok], target[ok]
                self._fly(g, lanes, target, together=cmd.formation)
            elif isinstance(cmd, Sample):
                lanes, ok = self._commanded(g, cmd.drones)
                if ok is not None:
                    lanes = lanes[ok]
                if len(lanes) == 0:
                    continue
                tick = self._clock(g, lanes)
                arrived = tick
                if self.settle_ticks:  # hover settle_s where it arrived, then read
                    tick = tick + self.settle_ticks
                    self._set_clock(g, lanes, tick)
                xy = self._position_at(lanes, tick)[:, :2]
                if self._any_passed:
                    self._note_reading_success(lanes, xy, tick)
                if self.sensor is not None:
                    values = self._sensed(lanes, self._reading(lanes, xy), arrived, tick)
                    self._note_contact(lanes, values, tick)
                elif self._solo is not None and self._solo.box_clear_m > 0:
                    values = np.zeros(len(lanes))  # every drone is clear of the plume's box
                else:
                    values = self._reading(lanes, xy)
                    self._note_contact(lanes, values, tick)
                t_s = (_max(tick) if g.independent else tick) * TICK_S
                obs = Readings(t_s, self._vehicles(g, lanes), xy, values)
                todo.extend(g.strategy.handle(obs))  # after the rest of this batch
            elif isinstance(cmd, TakeOff):
                lanes, ok = self._commanded(g, cmd.drones)
                if ok is not None:
                    lanes = lanes[ok]
                target = self.pos.take(lanes, axis=0)
                target[:, 2] = cmd.alt_m
                self._fly(g, lanes, target, together=False)
            elif isinstance(cmd, Hold):
                lanes = g.lanes[cmd.drones]
                self._hold(lanes[self.alive[lanes] & self.active[lanes]])
            elif isinstance(cmd, Land):  # out of the survey: no more events of theirs
                lanes = g.lanes[cmd.drones]
                lanes = lanes[self.alive[lanes] & self.active[lanes]]
                self._hold(lanes)
                if len(lanes):
                    self.active[lanes] = False
                    self._invalidations += 1
                    self._all_live = False
            elif isinstance(cmd, MissionDone):
                for trial in g.trials:
                    if trial.running:
                        self._end(trial, int(self.now[trial.lanes].max()), cmd.reason)

    def _sensed(self, lanes: np.ndarray, air: np.ndarray, arrived, tick) -> np.ndarray:
        """The sensor model's readings (issue 15): the lag over the hop since the lane's
        last reading and the settle (:func:`mavlink_sim.sensor.lagged_after_hop`), plus
        noise (``noise_ppm`` over ``SENSOR_PPM_PER_UNIT``)."""
        cfg = self.sensor
        last = self.sense_tick[lanes]
        hop_s = (np.broadcast_to(arrived, lanes.shape) - last) * TICK_S
        settle_s = self.settle_ticks * TICK_S
        y = lagged_after_hop(self.sense_y[lanes], self.sense_x[lanes], air, hop_s, settle_s, cfg.tau_s)
        self.sense_x[lanes], self.sense_y[lanes] = air, y
        self.sense_tick[lanes] = tick
        if cfg.noise_ppm > 0:
            y = y + self.sensor_rng.normal(0.0, cfg.noise_ppm / SENSOR_PPM_PER_UNIT, len(lanes))
        return y

    def _commanded(self, g: _Group, drones: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The lanes of a command's ``drones`` and which of them are live and active
        (``None``: all of them). Lanes listing every lane in order are :attr:`_all`, so
        that whole-array shortcuts can tell by identity."""
        # (Commands carry fresh arrays: the drones of a strategy driving every lane in
        # order are their lanes.)
        lanes = drones if g.lanes is self._all and type(drones) is np.ndarray else g.lanes[drones]
        if len(lanes) == self._n and lanes.tolist() == self._all_list:
            lanes = self._all
        if self._all_live:
            return lanes, None
        ok = self.alive[lanes] & self.active[lanes]
        return lanes, (None if _count(ok) == len(lanes) else ok)

    def _note_contact(self, lanes: np.ndarray, values: np.ndarray,
                      ticks: int | np.ndarray) -> None:
        """Keep each trial's first tick of a reading at or above the threshold."""
        hit = values >= THRESHOLD
        if not _count(hit):
            return
        if len(self._trials) == 1:
            trial = self._trials[0]
            first = ticks if not isinstance(ticks, np.ndarray) else int(_min(ticks[hit]))
            if trial.contact_tick < 0 or first < trial.contact_tick:
                trial.contact_tick = first
            return
        if not isinstance(ticks, np.ndarray):
            ticks = _ticks(len(lanes), ticks)
        if self._kernels is not None:
            found = np.empty((2, len(lanes)), dtype=np.int64)
            k = self._kernels.first_hits(lanes, values, ticks, self.trial_of, THRESHOLD,
                                         found[0], found[1])
            for t_index, tick in zip(found[0, :k].tolist(), found[1, :k].tolist()):
                trial = self._trials[t_index]
                if trial.contact_tick < 0 or tick < trial.contact_tick:
                    trial.contact_tick = tick
            return
        # Each trial's earliest tick among the hits.
        trial_of, first = self.trial_of[lanes[hit]], ticks[hit]
        order = np.lexsort((first, trial_of))
        trial_of, first = trial_of[order], first[order]
        lead = np.concatenate(([True], trial_of[1:] != trial_of[:-1])).nonzero()[0]
        for k, tick in zip(trial_of[lead].tolist(), first[lead].tolist()):
            trial = self._trials[k]
            if trial.contact_tick < 0 or tick < trial.contact_tick:
                trial.contact_tick = tick

    def _fly(self, g: _Group, lanes: np.ndarray, target: np.ndarray, *, together: bool
             ) -> None:
        if len(lanes) == 0:
            return
        if (len(lanes) == 1 and self._solo is not None and self._scalar and not g.independent
                and target.shape == (1, 3) and not self.moving[lanes[0]]):
            self._fly_one(g, lanes, target, together)
            return
        tick = self.now[lanes] if g.independent else g.clock
        busy = self.moving if lanes is self._all else self.moving[lanes]
        if _count(busy):  # retargeted in flight
            self._invalidations += 1
            t_busy = tick[busy] if isinstance(tick, np.ndarray) else tick
            self._stop(lanes[busy], t_busy)
        if self._kernels is not None:
            self._fly_compiled(lanes, target, tick, together)
            return
        frm = self.pos.take(lanes, axis=0)
        diff = target - frm
        d = np.sqrt(_add(np.multiply(diff, diff, out=diff), axis=1))  # |target - frm|
        # Arrival ticks: the first tick at or after each hop's end. A formation that needs
        # only the last of them gets it from the longest hop (the rounding is monotonic).
        ticks = None
        if self._any_p_p or not together or isinstance(tick, np.ndarray):
            ticks = np.ceil(self.body.duration_s(d) / TICK_S - _EPS).astype(np.int64)
        if lanes is self._all:
            np.copyto(self.to, target)
            np.copyto(self.hop_m, d)
            if isinstance(tick, np.ndarray):
                self.t0[:] = tick
            else:
                self.t0.fill(tick)
            self.moving.fill(True)
            self.ver += 1
            versions = self.ver.copy()
        else:
            self.to[lanes] = target
            self.hop_m[lanes] = d
            self.t0[lanes] = tick
            self.moving[lanes] = True
            versions = self.ver[lanes] + 1
            self.ver[lanes] = versions
        if ticks is not None and self._any_p_p:
            self.t1[lanes] = tick + ticks  # read by the in-plume failure model only
        longest = None
        if ticks is None:
            longest = float(_max(d))
            last_s = self.body.longest_duration_s(d, longest)
            self._push(tick + math.ceil(last_s / TICK_S - _EPS), _ARRIVE, lanes, versions)
        elif together:
            self._push(int(_max(tick + ticks)), _ARRIVE, lanes, versions)
        else:  # one event per arrival tick, in tick order, lanes in their order
            at = tick + ticks
            by_tick, ver_by_tick = lanes, versions
            if _count(at[1:] < at[:-1]):  # (in order already when the hops are alike)
                order = np.argsort(at, kind="stable")
                at, by_tick, ver_by_tick = at[order], lanes[order], versions[order]
            cuts = [] if at[0] == at[-1] else ((at[1:] != at[:-1]).nonzero()[0] + 1).tolist()
            for lo, hi in zip([0, *cuts], [*cuts, len(at)]):
                self._push(int(at[lo]), _ARRIVE, by_tick[lo:hi], ver_by_tick[lo:hi])
        if not self.per_tick:
            self._planned(lanes, tick, together, longest, frm, d)

    def _fly_compiled(self, lanes: np.ndarray, target: np.ndarray, tick: int | np.ndarray,
                      together: bool) -> None:
        """The rest of :meth:`_fly` (the lanes at rest now) in one compiled call
        (:func:`mavlink_sim.kernels.fly_hops`): the same hops, plans, versions and events."""
        n = len(lanes)
        ticks = tick if isinstance(tick, np.ndarray) else _ticks(n, tick)
        d, at, versions = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        body = self.body
        longest, last, near = self._kernels.fly_hops_packed(
            lanes, target, ticks, self._lane_xyz, self._lane_f, self._lane_i, self._lane_b,
            self._any_p_p, self.peak, self.config.success_radius_m, body.max_speed_m_s,
            body.max_accel_m_s2, TICK_S, _EPS, d, at, versions)
        if together or n == 1:
            self._push(int(last), _ARRIVE, lanes, versions)
        else:  # one event per arrival tick, in tick order, lanes in their order
            by_tick, ver_by_tick = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
            run_ticks, starts = np.empty(n, dtype=np.int64), np.empty(n + 1, dtype=np.int64)
            runs = self._kernels.by_arrival_tick(lanes, at, versions, by_tick, ver_by_tick,
                                                 run_ticks, starts)
            bounds = starts[:runs + 1].tolist()
            for t_run, lo, hi in zip(run_ticks[:runs].tolist(), bounds, bounds[1:]):
                self._push(t_run, _ARRIVE, by_tick[lo:hi], ver_by_tick[lo:hi])
        self._planned(lanes, tick, together, longest, None, d, may_hit=near)

    def _planned(self, lanes: np.ndarray, tick: int | np.ndarray, together: bool,
                 longest: float | None, frm: np.ndarray | None = None,
                 hop_m: np.ndarray | None = None, may_hit: bool = True) -> None:
        """What new hops of ``lanes`` from ``tick`` change besides their arrivals: the
        success events they may bring, a solo trial's clearances, the failure plans
        (``longest``: the longest hop, or None to take it from ``hop_m``; ``frm`` and
        ``hop_m``: the lanes' rows of ``self.pos`` and ``self.hop_m``, or None;
        ``may_hit``: False when no hop comes near its maximum, known already)."""
        solo = self._solo
        if solo is None:
            if may_hit:
                self._predict_success(lanes, tick, frm, hop_m)
        else:
            # Every new hop starts on the old plan and stays within its length of there.
            longest = float(_max(hop_m)) if longest is None else longest
            solo.peak_clear_m -= longest
            solo.box_clear_m -= longest
            solo.flown_m += longest
            if may_hit and solo.peak_clear_m <= self.config.success_radius_m:
                self._predict_success(lanes, tick, frm, hop_m)  # a hop may come near
            if ((solo.peak_clear_m <= self.config.success_radius_m or solo.box_clear_m <= 0)
                    and solo.flown_m >= solo.recheck_m):
                self._work_out_clearances(solo)
        # The hops end in one arrival event (see _switch_at_once).
        self._at_once = (self._chains and self.switches_at_once and solo is not None
                         and (together or len(lanes) == 1) and not self._scripted)
        self._replan_failures(lanes, tick)
        self._at_once = False

    def _fly_one(self, g: _Group, lanes: np.ndarray, target: np.ndarray, together: bool) -> None:
        """:meth:`_fly` of one lane at rest, of a trial alone in its simulator (a lone
        survivor's hops), in plain floats: the same operations on the same numbers
        (``+ - * /``, ``sqrt`` and ``ceil``, each correctly rounded; the squares summed
        in numpy's order), without the cost of one-element arrays."""
        lane = int(lanes[0])
        tick = g.clock
        fx, fy, fz = self.pos[lane].tolist()
        tx, ty, tz = target[0].tolist()
        dx, dy, dz = tx - fx, ty - fy, tz - fz
        d = math.sqrt((dx * dx + dy * dy) + dz * dz)
        body = self.body
        v, a = body.max_speed_m_s, body.max_accel_m_s2
        # PointMass.duration_s (and longest_duration_s, which times one hop the same way)
        duration_s = 2.0 * math.sqrt(d / a) if d < v * v / a else d / v + v / a
        ticks = math.ceil(duration_s / TICK_S - _EPS)
        self.to[lane] = (tx, ty, tz)
        self.hop_m[lane] = d
        self.t0[lane] = tick
        self.moving[lane] = True
        version = int(self.ver[lane]) + 1
        self.ver[lane] = version
        if self._any_p_p:
            self.t1[lane] = tick + ticks  # read by the in-plume failure model only
        self._push(tick + ticks, _ARRIVE, lanes, np.array([version]))
        self._planned(lanes, tick, together, d)  # (its rows of pos and hop_m are set)

    def _work_out_clearances(self, trial: _Trial) -> None:
        """Set the trial's clearances from the lanes' plans now. Where the plans touch
        the plume's box (inside it, following the gradient) the next try waits until
        the drones have flown on a while. (Lost drones are left out: they fly no more.)"""
        lanes = trial.lanes if self._all_live else trial.lanes[self.alive[trial.lanes]]
        if len(lanes) == 0:
            return
        # Every point of a lane's plan (where it is and where it is going) lies on its
        # latest hop, from pos (moving) to to: bound those ends in the plume's frame.
        frm, to = self.pos.take(lanes, axis=0), self.to.take(lanes, axis=0)
        plume = trial.plume
        if plume.wind_dir_rad:
            rel = _plume_frame(np.concatenate((frm, to))[:, :2] - plume.source_xy_m,
                               plume.wind_dir_rad)
            (x_lo, y_lo), (x_hi, y_hi) = _min(rel, axis=0).tolist(), _max(rel, axis=0).tolist()
        else:  # the frame is the world's, shifted (and the shift keeps the order)
            x_lo, y_lo, _ = _min(np.minimum(frm, to), axis=0).tolist()
            x_hi, y_hi, _ = _max(np.maximum(frm, to), axis=0).tolist()
            x_src, y_src = plume.source_xy_m
            x_lo, x_hi, y_lo, y_hi = x_lo - x_src, x_hi - x_src, y_lo - y_src, y_hi - y_src
        peak_x = plume.max_downwind_m  # on the centreline
        trial.peak_clear_m = math.hypot(max(x_lo - peak_x, peak_x - x_hi, 0.0),
                                        max(y_lo, -y_hi, 0.0)) - _CLEARANCE_SLACK_M
        trial.box_clear_m = math.hypot(max(-x_hi, x_lo - PLUME_LENGTH_M, 0.0),
                                       max(y_lo - PLUME_HALF_WIDTH_M,
                                           -PLUME_HALF_WIDTH_M - y_hi, 0.0)
                                       ) - _CLEARANCE_SLACK_M
        touching = (trial.peak_clear_m <= self.config.success_radius_m
                    or trial.box_clear_m <= 0)
        trial.recheck_m = trial.flown_m + (_RECHECK_M if touching else 0.0)

    def _hold(self, lanes: np.ndarray) -> None:
        busy = lanes[self.moving[lanes]]
        if len(busy) == 0:
            return
        self._invalidations += 1
        tick = self.now[busy]
        self._stop(busy, tick)
        self.moving[busy] = False
        self.ver[busy] += 1
        if not self.per_tick:
            self._replan_failures(busy, tick)

    # --------------------------------------------------------------- physics

    def _position_at(self, lanes: np.ndarray, tick) -> np.ndarray:
        """Positions at ``tick`` (scalar or per lane), metres."""
        out = self.pos.take(lanes, axis=0)  # a copy
        busy = self.moving if lanes is self._all else self.moving[lanes]
        if _count(busy):
            lb = lanes[busy]
            out[busy] = self._along_hops(lb, np.broadcast_to(np.asarray(tick), lanes.shape)[busy])[1]
        return out

    def _stop(self, lanes: np.ndarray, tick) -> None:
        """Cut the hops of the moving ``lanes`` short at ``tick`` (scalar or per lane): they
        stay where they are then, and the distance flown so far counts."""
        if self._kernels is not None:
            ticks = tick if isinstance(tick, np.ndarray) else _ticks(len(lanes), tick)
            body = self.body
            self._kernels.stop_hops(lanes, ticks, self.moving, self.t0, self.hop_m, self.pos,
                                    self.to, self.distance_m, body.max_speed_m_s,
                                    body.max_accel_m_s2, TICK_S)
            return
        busy = self.moving if lanes is self._all else self.moving[lanes]
        if _count(busy):
            lb = lanes[busy]
            flown_m, here = self._along_hops(lb, np.broadcast_to(np.asarray(tick),
                                                                 lanes.shape)[busy])
            self.pos[lb] = here
            self.distance_m[lb] += flown_m

    def _along_hops(self, lanes: np.ndarray, ticks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance flown and position at ``ticks`` on the hops of the moving ``lanes``."""
        elapsed = (ticks - self.t0[lanes]) * TICK_S
        d = self.hop_m[lanes]
        flown_m = self.body.travelled_m(d, elapsed)
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(d > 0, flown_m / d, 1.0)
        start = self.pos[lanes]  # (a moving lane's pos is where its hop started)
        return flown_m, start + frac[:, None] * (self.to[lanes] - start)

    def _reading(self, lanes: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Normalised plume readings of ``lanes`` at ``xy`` (each lane's own trial plume)."""
        if self._kernels is not None:  # (windless)
            out = np.empty(len(lanes))
            self._kernels.readings(lanes, xy, self.src, self.perturbed, self._peaks, out)
            return out
        rel = xy - self.src.take(lanes, axis=0)
        if not self._windless:
            rel = _plume_frame(rel, self.wind[lanes])
        if self._one_plume is not None:  # one plume variant: no selection
            return normalised_value_at(rel, self._one_plume)
        out = np.empty(len(lanes))
        pert = self.perturbed[lanes]
        for flag in (False, True):
            sel = pert == flag
            if sel.any():
                out[sel] = normalised_value_at(rel[sel], flag)
        return out

    def _predict_success(self, lanes: np.ndarray, tick: int | np.ndarray,
                         frm: np.ndarray | None = None, hop_m: np.ndarray | None = None) -> None:
        """Queue the first tick each new hop (or the hover after it) lies within the
        success radius of the lane's trial maximum (``frm`` and ``hop_m``: the lanes'
        rows of ``self.pos`` and ``self.hop_m``, when the caller has them)."""
        r = self.config.success_radius_m
        if frm is None:
            frm = self.pos.take(lanes, axis=0)
        p0 = frm[:, :2] - self.peak.take(lanes, axis=0)
        p0_sq = _add(p0 * p0, axis=1)
        if _count(p0_sq > ((self.hop_m[lanes] if hop_m is None else hop_m) + r) ** 2
                  ) == len(lanes):
            return  # no hop comes near its maximum (the usual case)
        u = self.to.take(lanes, axis=0)[:, :2] - frm[:, :2]
        a = (u * u).sum(axis=1)
        b = 2.0 * (u * p0).sum(axis=1)
        c = p0_sq - r * r
        disc = b * b - 4.0 * a * c
        inside_now = c <= 0
        reach = inside_now | ((a > 0) & (disc >= 0))
        if not reach.any():
            return
        with np.errstate(invalid="ignore", divide="ignore"):
            root = np.sqrt(np.maximum(disc, 0.0))
            f_in = np.where(inside_now, 0.0, (-b - root) / (2.0 * a))
            f_out = np.where(a > 0, (-b + root) / (2.0 * a), np.inf)
        hit = reach & (f_in <= 1.0) & (f_out >= 0.0)
        if not hit.any():
            return
        lh = lanes[hit]
        start = tick[hit] if isinstance(tick, np.ndarray) else _ticks(len(lh), tick)
        d = self.hop_m[lh]
        t_in = self.body.time_to_travel_s(d, np.clip(f_in[hit], 0, 1) * d)
        t_out = np.where(f_out[hit] >= 1.0, np.inf,
                         self.body.time_to_travel_s(d, np.clip(f_out[hit], 0, 1) * d))
        k_in = np.ceil(t_in / TICK_S - _EPS)
        ok = k_in * TICK_S <= t_out + _EPS  # a tick falls inside the disc
        for lane, t_hit in zip(lh[ok], start[ok] + k_in[ok].astype(np.int64)):
            self._push(int(t_hit), _SUCCESS, np.array([lane]), self.ver[[lane]])

    def _replan_failures(self, lanes: np.ndarray, tick: np.ndarray) -> None:
        """Set the candidate rates of each lane's new plan and redraw its next candidate
        from ``tick``. Lanes without in-plume failures draw once: their rate never changes.

        A hop's rate is ``p_f`` when it stays out of the plume's box, else the bound
        ``1 - (1 - p_f)(1 - p_p)``; from the hop's last tick on, the drone hovers where the
        reading is constant, so its rate there is its failure probability itself.
        """
        if self._all_drawn and not self._any_p_p:
            return  # no lane is fresh (see below)
        if len(lanes) == 1 and self._scalar:  # most plans are one drone's (a lone survivor)
            self._replan_one(lanes, int(tick if not isinstance(tick, np.ndarray) else tick[0]))
            return
        if self._kernels is not None:
            self._replan_compiled(lanes, tick)
            return
        fresh = (self.p_p[lanes] > 0) | (self.fail_ver[lanes] == 0)
        n_fresh = _count(fresh)
        if not n_fresh:
            return
        if n_fresh < len(lanes):
            lanes, tick = lanes[fresh], np.broadcast_to(tick, fresh.shape)[fresh]
        elif not isinstance(tick, np.ndarray):
            tick = _ticks(len(lanes), tick)
        moving = self.moving[lanes]
        solo = self._solo
        if solo is not None and solo.box_clear_m > 0:  # every plan is clear of the box: 0
            r = np.zeros(len(lanes))
        else:
            rest = np.where(moving[:, None], self.to.take(lanes, axis=0)[:, :2],
                            self.pos.take(lanes, axis=0)[:, :2])
            r = self._reading(lanes, rest)
        self.hover_p[lanes] = 1.0 - (1.0 - self.p_f[lanes]) * (1.0 - self.p_p[lanes] * r)
        hop_bound = np.where(self._plan_near_plume(lanes), self.q[lanes], self.p_f[lanes])
        self.bound[lanes] = np.where(moving, hop_bound, self.hover_p[lanes])
        self.bound_end[lanes] = np.where(moving, self.t1[lanes], _NEVER)
        self._next_candidates(lanes, tick)

    def _replan_compiled(self, lanes: np.ndarray, tick: int | np.ndarray) -> None:
        """The rest of :meth:`_replan_failures` in one compiled call
        (:func:`mavlink_sim.kernels.plan_failures`): the plans and draws, and the
        candidates queued as :meth:`_queue_drawn` queues them (a chain, or its switches
        made at once as :meth:`_switch_at_once` makes them)."""
        n = len(lanes)
        ticks = tick if isinstance(tick, np.ndarray) else _ticks(n, tick)
        solo = self._solo
        streams = self._fail_random
        out = np.empty((3, n), dtype=np.int64)  # lanes, versions and ticks (rows: views
        starts = np.empty(n + 1, dtype=np.int64)  # taken only where used, as they cost)
        while True:
            outcome, k = self._kernels.plan_failures_packed(
                lanes, ticks, solo is not None and solo.box_clear_m > 0, self._lane_xyz,
                self._lane_f, self._lane_i, self._lane_b, self.src, self._peaks, streams.pool,
                streams.cursor, _NEVER, self.config.max_ticks, self._chains, self._at_once,
                self._all_live, out, starts)
            if outcome >= 0:
                break
            streams.top_up(out[0, :k], 2)  # the same numbers, the blocks refilled early
        if outcome == kernels.PLAN_EVENT:
            self._push(int(out[2, 0]), _FAIL, out[0, :k], out[1, :k])
        elif outcome == kernels.PLAN_CHAIN:
            self._push_chain(list(zip(out[2, :k].tolist(), out[0, :k].tolist(),
                                      out[1, :k].tolist())))
        elif outcome == kernels.PLAN_AT_ONCE:
            out_lanes, out_ver = out[0], out[1]
            bounds = starts[:k + 1].tolist()
            for t_step, lo, hi in zip(out[2, :k].tolist(), bounds, bounds[1:]):
                self._push(t_step, _FAIL, out_lanes[lo:hi], out_ver[lo:hi])

    def _next_candidates(self, lanes: np.ndarray, tick: np.ndarray) -> None:
        """Draw each lane's next failure candidate after its ``tick`` at its current rate
        and queue one event, at the earliest, for the batch (it queues the rest again
        when it fires). A candidate past the end of the rate's span becomes a switch to
        the next rate at that end (geometric gaps forget the past)."""
        if len(lanes) == 1:  # most draws are one drone's (a rate switch, a rejection)
            self._next_candidate(lanes, int(tick[0]))
        else:
            self._draw_candidates(lanes, tick)

    def _next_candidate(self, lanes: np.ndarray, tick: int) -> None:
        """:meth:`_draw_candidates` for one lane in plain floats: the same operations on
        the same numbers (``log`` and ``log1p`` still numpy's, whose last bit may differ
        from ``math``'s), without the cost of one-element arrays."""
        lane = int(lanes[0])
        fail_tick = self._candidate_one(lane, tick)
        if fail_tick <= self.config.max_ticks:
            if self._at_once and self.switching[lane] and self._switch_at_once(lanes):
                return
            self._push(fail_tick, _FAIL, lanes, self.fail_ver[lanes])

    def _candidate_one(self, lane: int, tick: int) -> int:
        """Draw one lane's next candidate (see :meth:`_next_candidate`); returns its tick
        (``fail_tick``) without queueing it."""
        if self._kernels is not None:
            args = (lane, tick, self.bound, self.bound_end, self.fail_ver, self.switching,
                    self.fail_tick, self._fail_random.pool, self._fail_random.cursor, _NEVER)
            fail_tick = self._kernels.draw_one(*args)
            if fail_tick < 0:  # the block is spent: refilled, as random_one would
                self._fail_random.refill(np.array([lane]))
                fail_tick = self._kernels.draw_one(*args)
            return int(fail_tick)
        u = 1.0 - self._fail_random.random_one(lane)  # in (0, 1]
        bound = float(self.bound[lane])
        gaps = float(_NEVER)  # (as the vector path's where() makes it: a float)
        if bound > 0:  # then log1p(-bound) < 0: no division by zero
            log_stay = (float(np.log1p(-bound)) if bound < 1.0  # (log1p(-1) = -inf)
                        else -math.inf if bound == 1.0 else math.nan)
            ratio = float(np.log(u)) / log_stay
            if math.isfinite(ratio):
                gaps = math.floor(ratio) + 1.0
        ticks = tick + int(min(gaps, float(_NEVER - tick)))
        self.fail_ver[lane] += 1
        bound_end = int(self.bound_end[lane])
        self.switching[lane] = ticks > bound_end
        self.fail_tick[lane] = fail_tick = min(ticks, bound_end)
        return fail_tick

    def _draw_candidates(self, lanes: np.ndarray, tick: np.ndarray) -> None:
        if len(lanes) <= self._few and self._kernels is None:  # a few: one by one in floats
            for lane, t in zip(lanes.tolist(), tick.tolist()):
                self._candidate_one(lane, t)
            self._queue_candidates(lanes)
            return
        if self._kernels is not None:
            streams = self._fail_random
            while (spent := self._kernels.draw_candidates(
                    lanes, tick, self.bound, self.bound_end, self.fail_ver, self.switching,
                    self.fail_tick, streams.pool, streams.cursor, _NEVER, self._lane_buf)) < 0:
                streams.refill(self._lane_buf[:-spent])
            self._queue_candidates(lanes)
            return
        u = 1.0 - self._fail_random.random(lanes)  # in (0, 1]
        bound = self.bound[lanes]
        if _count(bound):
            with np.errstate(divide="ignore", invalid="ignore"):
                gaps = np.floor(np.log(u) / np.log1p(-bound)) + 1.0
            gaps = np.where(np.isfinite(gaps) & (bound > 0), gaps, _NEVER)
            ticks = tick + np.minimum(gaps, _NEVER - tick).astype(np.int64)
        else:  # no lane can fail at this rate (out of the plume, no generic failures)
            ticks = tick + (_NEVER - tick).astype(np.float64).astype(np.int64)  # (as above)
        self.fail_ver[lanes] += 1
        bound_end = self.bound_end[lanes]
        self.switching[lanes] = ticks > bound_end
        self.fail_tick[lanes] = np.minimum(ticks, bound_end)
        self._queue_candidates(lanes)

    def _queue_candidates(self, lanes: np.ndarray) -> None:
        if self._kernels is not None:
            k, all_switching, first = self._kernels.soon_candidates(
                lanes, self.fail_tick, self.switching, self.config.max_ticks, self._lane_buf)
            if k == 0:
                return
            if k < len(lanes):
                lanes = self._lane_buf[:k].copy()
            if self._chains and k > 1 and all_switching:
                self._queue_chain(lanes)
            else:
                self._push(int(first), _FAIL, lanes, self.fail_ver[lanes])
            return
        soon = self.fail_tick[lanes] <= self.config.max_ticks
        if _count(soon):
            lanes = lanes[soon]
            if self._chains and len(lanes) > 1 and _count(self.switching[lanes]) == len(lanes):
                self._queue_chain(lanes)
                return
            self._push(int(self.fail_tick[lanes].min()), _FAIL, lanes, self.fail_ver[lanes])

    def _queue_chain(self, lanes: np.ndarray) -> None:
        """Queue candidates of ``lanes`` that are all switches to the hover rate (a
        formation's hop ends): made at once if they can be, else the same event as a
        cheap chain."""
        if self._at_once and self._switch_at_once(lanes):
            return
        ticks = self.fail_tick[lanes]
        order = np.argsort(ticks, kind="stable")
        self._push_chain(list(zip(ticks[order].tolist(), lanes[order].tolist(),
                                  self.fail_ver[lanes][order].tolist())))

    def _switch_at_once(self, lanes: np.ndarray) -> bool:
        """Make now, if nothing could come between, the switches to the hover rate that
        the lanes' queued candidates are (each at its hop's end): True if made.

        A switch draws one number from the lane's stream, its next candidate at the hover
        rate from the switch's tick, and queues that candidate (the chain's step: one
        failure event of the lanes switching at that tick, at the earliest of their
        candidates within ``max_ticks``; at a hover rate of 0, out of the plume's box with
        no generic failures, none). Made at once, each draws the same number and leaves
        the lane as its step would, and the same events are queued in the same order,
        provided nothing touches the lanes before the last of the switches: the lanes'
        hops end in one arrival event (the caller's), no other live lane of the trial
        (alone in its simulator) is flying or has a candidate due by the last switch, no
        loss is scripted, and no new candidate comes by the last switch either (a switch's
        candidate comes after its own tick; one that comes before a later lane's switch
        leaves the chain to it). Then no failure, arrival or strategy decision can come
        first, and no other event is queued before the last switch: sequence numbers, which
        only order events of the same tick and kind, keep every order. Records, state and
        every lane's stream stay as they were; the chain's events are saved."""
        if len(lanes) == 1 and self._scalar:
            return self._switch_at_once_one(int(lanes[0]))
        ticks = self.fail_tick[lanes]  # each lane's switch: where its hop ends
        last = int(_max(ticks))
        if not (self._all_live and len(lanes) == self._n):  # other live lanes?
            live = self.alive & self.active  # (a trial alone: its lanes are all the lanes)
            live[lanes] = False
            others = live.nonzero()[0]
            if len(others) and (_count(self.moving[others])
                                or int(_min(self.fail_tick[others])) <= last):
                return False
        # (With the kernels a plan's switches are made in kernels.plan_failures.)
        # Each switch's candidate at its hover rate from its tick, as _draw_candidates
        # draws it (the numbers looked at first, and taken only if the switches are made).
        streams = self._fail_random
        streams.top_up(lanes, 1)
        u = 1.0 - streams.pool[lanes, streams.cursor[lanes]]  # in (0, 1]
        bound = self.hover_p[lanes]
        with np.errstate(divide="ignore", invalid="ignore"):
            gaps = np.floor(np.log(u) / np.log1p(-bound)) + 1.0
        gaps = np.where(np.isfinite(gaps) & (bound > 0), gaps, _NEVER)
        at = ticks + np.minimum(gaps, _NEVER - ticks).astype(np.int64)
        if _count(at <= last):
            return False  # a loss could come before a later switch: the chain
        streams.random(lanes)  # the numbers taken
        self.bound[lanes] = bound
        self.bound_end[lanes] = _NEVER
        self.fail_ver[lanes] += 1
        self.switching[lanes] = at > _NEVER
        self.fail_tick[lanes] = np.minimum(at, _NEVER)
        # The chain's steps' events: lanes by switch tick (in their order within one).
        order = np.argsort(ticks, kind="stable")
        by_tick, step_ticks = lanes[order], ticks[order]
        cuts = ((step_ticks[1:] != step_ticks[:-1]).nonzero()[0] + 1).tolist()
        for lo, hi in zip([0, *cuts], [*cuts, len(lanes)]):
            step = by_tick[lo:hi]
            soon = step[self.fail_tick[step] <= self.config.max_ticks]
            if len(soon):
                self._push(int(self.fail_tick[soon].min()), _FAIL, soon, self.fail_ver[soon])
        return True

    def _switch_at_once_one(self, lane: int) -> bool:
        """:meth:`_switch_at_once` of one lane in plain ints and floats (its candidate
        always comes after its switch)."""
        last = int(self.fail_tick[lane])
        if not (self._all_live and self._n == 1):  # other live lanes?
            live = self.alive & self.active  # (a trial alone: its lanes are all the lanes)
            if _count(live) > 1 or not live[lane]:
                live[lane] = False
                others = live.nonzero()[0]
                if len(others) and (_count(self.moving[others])
                                    or int(_min(self.fail_tick[others])) <= last):
                    return False
        # The switch's step, as _switch_chain and _next_candidate make it.
        self.bound[lane] = self.hover_p[lane]
        self.bound_end[lane] = _NEVER
        fail_tick = self._candidate_one(lane, last)
        if fail_tick <= self.config.max_ticks:
            self._push(fail_tick, _FAIL, np.array([lane]), self.fail_ver[[lane]])
        return True

    def _push_chain(self, entries: list[tuple[int, int, int]], start: int = 0) -> None:
        """Queue, as one failure event of the lanes of ``entries[start:]`` (``(tick, lane,
        version)`` sorted by tick; every tick within ``max_ticks``), candidates that are
        all switches to the hover rate at the end of each lane's hop (no candidate came
        during the hop: with in-plume failures, most hops)."""
        self._seq += 1
        heapq.heappush(self._events, (entries[start][0], _FAIL, self._seq,
                                      _SwitchChain(entries, start), None, self._invalidations))

    def _switch_chain(self, tick: int, chain: _SwitchChain) -> None:
        """:meth:`_failure_event` of a chain's event, without its array operations: the
        valid lanes not due at ``tick`` are queued again at the earliest of their ticks
        (the rest of the chain: lanes turn invalid for good, dead, inactive or redrawn),
        then the valid lanes due switch to their hover rate and draw their next candidate,
        as :meth:`_failure_event` and :meth:`_queue_candidates` do."""
        entries, i = chain.entries, chain.start
        alive, active, fail_ver = self.alive, self.active, self.fail_ver
        n = len(entries)
        due = []
        while i < n and entries[i][0] == tick:
            _, lane, ver = entries[i]
            if alive[lane] and active[lane] and fail_ver[lane] == ver:
                due.append(lane)
            i += 1
        while i < n:
            _, lane, ver = entries[i]
            if alive[lane] and active[lane] and fail_ver[lane] == ver:
                self._push_chain(entries, i)
                break
            i += 1
        if due:
            ls = np.array(due, dtype=np.int64)
            self.bound[ls] = self.hover_p[ls]
            self.bound_end[ls] = _NEVER
            if len(due) == 1:
                self._next_candidate(ls, tick)
            else:
                self._draw_candidates(ls, _ticks(len(due), tick))

    def _failure_event(self, tick: int, lanes: np.ndarray, versions: np.ndarray) -> None:
        if len(lanes) == 1 and self._scalar:  # most candidates are one drone's
            self._failure_event_one(tick, lanes, int(versions[0]))
            return
        if self._kernels is not None:
            self._failure_event_compiled(tick, lanes, versions)
            return
        valid = self.alive[lanes] & self.active[lanes] & (self.fail_ver[lanes] == versions)
        n_valid = _count(valid)
        if n_valid == 0:
            return
        if n_valid < len(lanes):
            lanes = lanes[valid]
        due = self.fail_tick[lanes] == tick
        n_due = _count(due)
        if n_due < len(lanes):
            self._queue_candidates(lanes[~due])
        if n_due == 0:
            return
        cand = lanes[due] if n_due < len(lanes) else lanes
        if n_due == 1 and self._scalar:
            self._due_one(tick, cand)
            return
        switch = self.switching[cand]  # the hop ended without a candidate: hover rate now
        if _count(switch):
            ls = cand[switch]
            self.bound[ls] = self.hover_p[ls]
            self.bound_end[ls] = _NEVER
            self._next_candidates(ls, _ticks(len(ls), tick))
            cand = cand[~switch]
            if len(cand) == 0:
                return
        # Accept with probability p / bound, p from the reading where each drone is now.
        bound = self.bound[cand]
        accept = np.ones(len(cand), dtype=bool)
        # In a hop near the plume the rate is a bound: thin it. Out of the plume's box the
        # rate is p_f, and hovering it is the failure probability itself: no thinning.
        thin = (self.bound_end[cand] != _NEVER) & (bound > self.p_f[cand])
        if _count(thin):
            lt = cand[thin]
            r = self._reading(lt, self._position_at(lt, _ticks(len(lt), tick))[:, :2])
            p = 1.0 - (1.0 - self.p_f[lt]) * (1.0 - self.p_p[lt] * r)
            accept[thin] = self._fail_random.random(lt) * bound[thin] < p
        n_accept = _count(accept)
        if n_accept < len(cand):
            self._next_candidates(cand[~accept], _ticks(len(cand) - n_accept, tick))
        if n_accept:
            self._fail(cand[accept], tick)

    def _failure_event_compiled(self, tick: int, lanes: np.ndarray, versions: np.ndarray
                                ) -> None:
        """:meth:`_failure_event` with its array work in one compiled call
        (:func:`mavlink_sim.kernels.failure_event`): the same draws, events and losses,
        queued and made in the same order."""
        n = len(lanes)
        out = np.empty(4 * n, dtype=np.int64)
        streams = self._fail_random
        body = self.body
        while True:
            k_wait, k_switch, k_reject, k_accept = self._kernels.failure_event_packed(
                tick, lanes, versions, self._lane_xyz, self._lane_f, self._lane_i,
                self._lane_b, self.src, self._peaks, streams.pool, streams.cursor, _NEVER,
                body.max_speed_m_s, body.max_accel_m_s2, TICK_S, out)
            if k_wait >= 0:
                break
            streams.top_up(out[:-k_wait], 2)  # the same numbers, the block refilled early
        if k_wait:
            self._queue_candidates(out[:k_wait].copy())
        if k_switch:
            self._queue_drawn(out[n:n + k_switch].copy())
        if k_reject:
            self._queue_drawn(out[2 * n:2 * n + k_reject].copy())
        if k_accept:
            self._fail(out[3 * n:3 * n + k_accept].copy(), tick)

    def _queue_drawn(self, lanes: np.ndarray) -> None:
        """Queue the candidates just drawn for ``lanes`` as :meth:`_next_candidates`
        queues them (one lane: as :meth:`_next_candidate` does after its draw)."""
        if len(lanes) > 1:
            self._queue_candidates(lanes)
            return
        lane = int(lanes[0])
        fail_tick = int(self.fail_tick[lane])
        if fail_tick <= self.config.max_ticks:
            if self._at_once and self.switching[lane] and self._switch_at_once(lanes):
                return
            self._push(fail_tick, _FAIL, lanes, self.fail_ver[lanes])

    def _failure_event_one(self, tick: int, lanes: np.ndarray, version: int) -> None:
        """:meth:`_failure_event` of one lane in plain floats: the same operations on the
        same numbers, in the same order (the plume's field, with its ``exp`` and ``log``,
        still numpy's), without the cost of one-element arrays. Windless plumes only."""
        lane = int(lanes[0])
        if not (self.alive[lane] and self.active[lane]
                and int(self.fail_ver[lane]) == version):
            return
        if int(self.fail_tick[lane]) != tick:
            self._queue_candidates(lanes)
            return
        self._due_one(tick, lanes)

    def _due_one(self, tick: int, lanes: np.ndarray) -> None:
        """The rest of :meth:`_failure_event` for one valid lane whose candidate is due."""
        lane = int(lanes[0])
        if self.switching[lane]:  # the hop ended without a candidate: hover rate now
            self.bound[lane] = self.hover_p[lane]
            self.bound_end[lane] = _NEVER
            self._next_candidate(lanes, tick)
            return
        bound = float(self.bound[lane])
        p_f = float(self.p_f[lane])
        if int(self.bound_end[lane]) != _NEVER and bound > p_f:  # a bound: thin it
            r = self._reading_one(lane, tick)
            p = 1.0 - (1.0 - p_f) * (1.0 - float(self.p_p[lane]) * r)
            if not self._fail_random.random_one(lane) * bound < p:
                self._next_candidate(lanes, tick)
                return
        self._fail(lanes, tick)

    def _replan_one(self, lanes: np.ndarray, tick: int) -> None:
        """:meth:`_replan_failures` of one lane (windless) in plain floats: the same
        operations on the same numbers (the plume's field still numpy's)."""
        lane = int(lanes[0])
        p_p = float(self.p_p[lane])
        if not (p_p > 0 or self.fail_ver[lane] == 0):
            return
        p_f = float(self.p_f[lane])
        moving = bool(self.moving[lane])
        pos, to, src = self.pos, self.to, self.src
        ax, ay = float(pos[lane, 0]), float(pos[lane, 1])
        bx, by = (float(to[lane, 0]), float(to[lane, 1])) if moving else (ax, ay)
        sx, sy = float(src[lane, 0]), float(src[lane, 1])
        r = self._box_reading(lane, bx - sx, by - sy)  # where the plan ends: it hovers there
        hover_p = 1.0 - (1.0 - p_f) * (1.0 - p_p * r)
        self.hover_p[lane] = hover_p
        if moving:  # _plan_near_plume
            a0, a1, b0, b1 = ax - sx, ay - sy, bx - sx, by - sy
            length, half_width = PLUME_LENGTH_M, PLUME_HALF_WIDTH_M
            near = not ((a0 <= 0 and b0 <= 0) or (a0 > length and b0 > length)
                        or (a1 > half_width and b1 > half_width)
                        or (a1 < -half_width and b1 < -half_width))
            self.bound[lane] = self.q[lane] if near else p_f
            self.bound_end[lane] = self.t1[lane]
        else:
            self.bound[lane] = hover_p
            self.bound_end[lane] = _NEVER
        self._next_candidate(lanes, tick)

    def _box_reading(self, lane: int, dx: float, dy: float) -> float:
        """``normalised_value_at`` of one plume-frame offset of ``lane``'s trial."""
        if not (0 < dx <= PLUME_LENGTH_M and abs(dy) <= PLUME_HALF_WIDTH_M):
            return 0.0  # outside the plume's box (normalised_value_at's zeros)
        if self._kernels is not None:
            perturbed = bool(self.perturbed[lane])
            return self._kernels.box_reading(dx, dy, perturbed, self._peaks[int(perturbed)])
        rel = np.array(((dx, dy),))
        return float(_normalised_in_box(rel[:, 0], rel[:, 1], bool(self.perturbed[lane]), rel)[0])

    def _reading_one(self, lane: int, tick: int) -> float:
        """``_reading([lane], _position_at([lane], tick)[:, :2])[0]`` (windless) in plain
        floats (:meth:`_along_hops` and :meth:`PointMass.travelled_m` written out for one
        hop: ``+ - * /``, ``sqrt``, ``min`` and comparisons, each correctly rounded)."""
        pos = self.pos
        x, y = float(pos[lane, 0]), float(pos[lane, 1])
        if self.moving[lane]:
            elapsed = (tick - int(self.t0[lane])) * TICK_S
            d = float(self.hop_m[lane])
            flown = kernels.hop_travelled_m(d, elapsed, self.body.max_speed_m_s,
                                            self.body.max_accel_m_s2)
            frac = flown / d if d > 0 else 1.0
            to = self.to
            x = x + frac * (float(to[lane, 0]) - x)
            y = y + frac * (float(to[lane, 1]) - y)
        src = self.src
        return self._box_reading(lane, x - float(src[lane, 0]), y - float(src[lane, 1]))

    def _plan_near_plume(self, lanes: np.ndarray) -> np.ndarray:
        """False where a lane's plan (its hop, or its hover) lies wholly on the far side of
        one edge of its plume's box (upwind, past its length, beyond its width): there
        it reads zero."""
        moving = self.moving[lanes][:, None]
        a = self.pos.take(lanes, axis=0)[:, :2]  # where each hop starts (or the drone hovers)
        b = np.where(moving, self.to.take(lanes, axis=0)[:, :2], a)
        src = self.src.take(lanes, axis=0)
        a, b = a - src, b - src
        if not self._windless:
            wind = self.wind[lanes]
            a, b = _plume_frame(a, wind), _plume_frame(b, wind)
        length, half_width = PLUME_LENGTH_M, PLUME_HALF_WIDTH_M
        return ~(((a[:, 0] <= 0) & (b[:, 0] <= 0)) | ((a[:, 0] > length) & (b[:, 0] > length))
                 | ((a[:, 1] > half_width) & (b[:, 1] > half_width))
                 | ((a[:, 1] < -half_width) & (b[:, 1] < -half_width)))


def _seed_sequence(rng: np.random.Generator | np.random.SeedSequence
                   ) -> np.random.SeedSequence:
    return rng if isinstance(rng, np.random.SeedSequence) else rng.bit_generator.seed_seq


def _generator(rng: np.random.Generator | np.random.SeedSequence) -> np.random.Generator:
    return np.random.default_rng(rng) if isinstance(rng, np.random.SeedSequence) else rng


def _plume_frame(rel: np.ndarray, wind_rad: float | np.ndarray) -> np.ndarray:
    """Offsets from the source turned into a frame whose +x is downwind (``wind_rad``: the
    wind's direction, one or one per row)."""
    if not (_count(wind_rad) if isinstance(wind_rad, np.ndarray) else wind_rad):
        return rel
    c, s = np.cos(wind_rad), np.sin(wind_rad)
    out = np.empty_like(rel)
    out[..., 0] = c * rel[..., 0] + s * rel[..., 1]
    out[..., 1] = -s * rel[..., 0] + c * rel[..., 1]
    return out


_SPEC_FIELDS = tuple(f.name for f in fields(TrialSpec))

_PLUMES = {False: NormalisedPlume((0.0, 0.0), 0.0, False), True: NormalisedPlume((0.0, 0.0), 0.0, True)}


# ------------------------------------------------------------------ trials


def run_trials(specs: list[TrialSpec], config: SimConfig, *, per_tick: bool = False,
               settle_s: float = 0.0, sensor: Sba5Config | None = None,
               until_reading: bool = True) -> list[TrialRecord]:
    """Run a chunk of trials; records in the order of ``specs``.

    Every record has both success definitions (see :class:`TrialRecord`);
    ``until_reading=False`` ends every trial at its pass, as the committed records were
    made, and leaves the "reading" columns unknown (``found_reading = None``): the
    reference that shows the "pass" columns do not depend on flying on.

    LoCUS trials run one simulator each; the MoBS trials of a chunk share one simulator
    and one vectorised strategy (their drones never interact). Every trial's randomness
    comes from its own seeds, so its record does not depend on the chunk it ran in.
    ``settle_s`` and ``sensor`` (issue 15, off by default): see :class:`BatchSim`; the
    sensor's noise comes from one stream per simulator, seeded from its first trial's
    plume seed: a LoCUS trial's from its own, a MoBS trial's readings from its chunk's
    (so they depend on the chunk, and on its trials that fly on after their pass).
    """
    records: list[TrialRecord | None] = [None] * len(specs)
    mobs = [k for k, spec in enumerate(specs) if spec.algorithm == "mobs"]
    for k, spec in enumerate(specs):
        if spec.algorithm in FORMATION_ALGORITHMS:  # LoCUS and the hybrids: one trial each
            # Alone in its simulator: flying on after the pass changes nothing before it.
            sim = BatchSim(config, per_tick=per_tick, settle_s=settle_s, sensor=sensor,
                           sensor_rng=_sensor_rng(spec),
                           until_reading=until_reading)
            (trial,) = _add_trials(sim, [spec], config)
            sim.attach(_locus_strategy(spec, config, trial), [trial])
            sim.run()
            records[k] = (_record_at_pass(sim, trial) if until_reading
                          else _record(sim, trial, trial.strategy.status(), unknown=True))
        elif spec.algorithm != "mobs":
            raise ValueError(f"unknown algorithm {spec.algorithm!r}")
    if mobs:
        # One simulator for the chunk's MoBS trials; a trial that passes flies on to a
        # reading (until_reading) without changing what the others see (see _run_events).
        sim = BatchSim(config, per_tick=per_tick, settle_s=settle_s, sensor=sensor,
                       sensor_rng=_sensor_rng(specs[mobs[0]]), until_reading=until_reading)
        trials = _add_trials(sim, [specs[k] for k in mobs], config)
        strategy = _mobs_strategy(config, trials)
        sim.attach(strategy, trials)
        sim.run()
        status = strategy.status()  # one strategy flew them all: read it once
        for k, trial in zip(mobs, trials):
            records[k] = (_record_at_pass(sim, trial, status) if until_reading
                          else _record(sim, trial, status, unknown=True))
    return records  # type: ignore[return-value]


def _sensor_rng(spec: TrialSpec) -> np.random.Generator:
    """The sensor model's noise stream of a simulator led by ``spec``: from its plume seed."""
    return np.random.default_rng(plume_seed(spec).spawn(1)[0])


def _add_trials(sim: BatchSim, specs: list[TrialSpec], config: SimConfig) -> list[_Trial]:
    trials = []
    for spec in specs:
        mission_seed, failure_seed = trial_seeds(spec)
        plume = NormalisedPlume.random(
            np.random.default_rng(plume_seed(spec)),
            radius_m=config.source_radius_m,
            perturbed=spec.plume == "perturbed",
        )
        trial = sim.add_trial(plume, spec.n_drones, FailureModel(spec.p_f, spec.p_p),
                              failure_seed, spec)
        trial.mission_seed = mission_seed
        trials.append(trial)
    return trials


def _locus_strategy(spec: TrialSpec, config: SimConfig, trial: _Trial) -> Strategy:
    return build_strategy(strategy_config(config, spec.algorithm, spec.healing),
                          np.random.default_rng(trial.mission_seed), np.arange(spec.n_drones))


@functools.lru_cache(maxsize=16)
def strategy_config(config: SimConfig, algorithm: str, healing: str = "heal") -> StrategyConfig:
    """The strategy configuration of the experiments' ``config`` (immutable: one serves
    every trial); everything not in ``SimConfig`` at the domain defaults."""
    return StrategyConfig(
        algorithm,
        locus=LocusConfig(r_min_m=config.r_min_m, r_max_m=config.r_max_m,
                          altitude_m=config.altitude_m,
                          healing=healing if algorithm in FORMATION_ALGORITHMS else "heal",
                          spiral=config.spiral),
        mobs=MobsConfig(altitude_m=config.altitude_m))


def _mobs_strategy(config: SimConfig, trials: list[_Trial]) -> Strategy:
    streams = DroneStreams([s for t in trials for s in t.mission_seed.spawn(t.spec.n_drones)])
    n = sum(t.spec.n_drones for t in trials)
    return build_strategy(strategy_config(config, "mobs"), streams, np.arange(n))


def _record(sim: BatchSim, trial: _Trial, status: StrategyStatus, *, unknown: bool = False
            ) -> TrialRecord:
    """The record of ``trial`` flown to its end under the "pass" definition (``status``:
    its strategy's then), with its "reading" columns (``unknown``: a run that ended every
    trial at its pass; they are left unknown)."""
    spec = trial.spec
    lanes = trial.lanes
    return TrialRecord(
        **{name: getattr(spec, name) for name in _SPEC_FIELDS},
        found=trial.found,
        t_contact_s=trial.contact_tick * TICK_S if trial.contact_tick >= 0 else math.nan,
        t_max_flux_s=trial.end_tick * TICK_S if trial.found else math.nan,
        drones_lost=int((~sim.alive[lanes]).sum()),
        heals=status.heals,
        healing_s=status.healing_s,
        distance_m=float(sim.distance_m[lanes].sum()),
        end_reason=trial.end_reason,
        source_x_m=float(trial.plume.source_xy_m[0]),
        source_y_m=float(trial.plume.source_xy_m[1]),
        **({} if unknown else _reading_columns(trial)),
    )


def _reading_columns(trial: _Trial) -> dict:
    """The "reading" columns of a trial flown with ``until_reading`` (or of one that
    never passed, in either mode: then it never read within the radius either)."""
    found = trial.reading_tick >= 0
    contact = trial.contact_tick
    return dict(
        found_reading=found,
        t_reading_s=trial.reading_tick * TICK_S if found else math.nan,
        t_contact_reading_s=contact * TICK_S if contact >= 0 else math.nan,
    )


def _record_at_pass(sim: BatchSim, trial: _Trial, status: StrategyStatus | None = None
                    ) -> TrialRecord:
    """The record of a trial flown with ``until_reading``: the "pass" columns from what
    it was when it passed (as a run ending there writes them), the rest from its end
    (``status``: its strategy's at the end, when the caller has read it)."""
    at = trial.at_pass
    if at is None:  # never passed: both definitions end together
        return _record(sim, trial, trial.strategy.status() if status is None else status)
    spec = trial.spec
    status = at["status"]
    return TrialRecord(
        **{name: getattr(spec, name) for name in _SPEC_FIELDS},
        found=True,
        t_contact_s=at["contact_tick"] * TICK_S if at["contact_tick"] >= 0 else math.nan,
        t_max_flux_s=trial.pass_tick * TICK_S,
        drones_lost=at["drones_lost"],
        heals=status.heals,
        healing_s=status.healing_s,
        distance_m=at["distance_m"],
        end_reason="found",
        source_x_m=float(trial.plume.source_xy_m[0]),
        source_y_m=float(trial.plume.source_xy_m[1]),
        **_reading_columns(trial),
    )
