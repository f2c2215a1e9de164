"""The flight core (gcs/core.py) alone, in virtual time: no sockets, no asyncio, no clock.

A :class:`support.vtime.ScriptedFleet` steps it; every observation and command passes
its recorder; a fresh strategy fed the recorded observations says the same."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.vtime import ORIGIN, ScriptedFleet

from gcs.core import CoreSettings, Event, FlightCore, SetMode, rebuild
from gcs.record import FlightRecord
from mavlink_sim.plume import NormalisedPlume
from missions.geo import GlobalPoint, LocalFrame
from missions.locus.survey import LocusConfig
from missions.protocol import (
    Arrivals,
    FormationArrivals,
    GoTo,
    Land,
    Losses,
    MissionDone,
    Readings,
    Sample,
    StrategyStatus,
    TakeOff,
    ids,
)
from missions.strategies import StrategyConfig, build_strategy

pytestmark = pytest.mark.unit

SYSIDS = [1, 2, 3, 4, 5]


class Tape:
    """A recorder: what the core gave the strategy and what it got back."""

    def __init__(self):
        self.observations, self.commands = [], []

    def observed(self, obs):
        self.observations.append(obs)

    def commanded(self, commands):
        self.commands.append(list(commands))


def core_for(strategy, *, tape=None, **settings):
    frame = LocalFrame(GlobalPoint(*ORIGIN))
    core = FlightCore(strategy, SYSIDS if strategy is None else list(_ids(strategy)), frame,
                      CoreSettings(**settings), FlightRecord(origin=ORIGIN), tape)
    return core


def _ids(strategy):
    return getattr(strategy, "sysids", SYSIDS)


def locus(seed=3, **kw):
    cfg = StrategyConfig("locus", locus=LocusConfig(**kw))
    return build_strategy(cfg, np.random.default_rng(seed), SYSIDS)


PLUME = NormalisedPlume((14.0, 9.0))


field = PLUME.value


def same(a, b) -> bool:
    """Two command lists are equal (kinds, drones, targets, flags)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if type(x) is not type(y):
            return False
        if isinstance(x, MissionDone):
            if (x.reason, x.best_xy_m, x.best_value) != (y.reason, y.best_xy_m, y.best_value):
                return False
            continue
        for name in x.__slots__:
            u, v = getattr(x, name), getattr(y, name)
            if isinstance(u, np.ndarray):
                if not np.array_equal(u, v):
                    return False
            elif u != v:
                return False
    return True


def test_a_survey_flies_in_virtual_time_and_every_exchange_passes_the_recorder():
    tape = Tape()
    core = core_for(locus(), tape=tape)
    fleet = ScriptedFleet(core, field)
    fleet.run(until=lambda: len(core.record.samples) >= 60)
    kinds = [type(o).__name__ for o in tape.observations]
    assert kinds[0] == "Arrivals" and "Readings" in kinds
    assert len(tape.commands) == len(tape.observations) + 1  # the take-off, then one per observation
    assert isinstance(tape.commands[0][0], TakeOff)
    # every Readings batch answers a Sample of the same drones
    samples = [c for cs in tape.commands for c in cs if isinstance(c, Sample)]
    readings = [o for o in tape.observations if isinstance(o, Readings)]
    assert len(readings) >= 10
    for s, r in zip(samples, readings):
        assert sorted(s.drones.tolist()) == sorted(r.drones.tolist())
    assert len(core.record.samples) == sum(len(r.drones) for r in readings)


def test_a_fresh_strategy_fed_the_recorded_observations_says_the_same():
    tape = Tape()
    core = core_for(locus(seed=11), tape=tape)
    fleet = ScriptedFleet(core, field)
    fleet.run(until=lambda: len(tape.observations) >= 25)
    fleet.lose(3)
    fleet.run(until=lambda: len(tape.observations) >= 60)
    assert any(isinstance(o, Losses) for o in tape.observations)
    fresh, replayed = rebuild(lambda: locus(seed=11), 0.0, tape.observations)
    assert len(replayed) == len(tape.commands)
    assert all(same(a, b) for a, b in zip(replayed, tape.commands))
    assert fresh.status() == core.strategy.status()
    # ... and one that missed the loss would not (the test can fail)
    other = locus(seed=11)
    kept = [(o, c) for o, c in zip(tape.observations, tape.commands[1:]) if not isinstance(o, Losses)]
    other.start(0.0)
    assert not all(same(other.handle(o), c) for o, c in kept)


def test_losses_of_one_step_reach_the_strategy_in_one_batch():
    tape = Tape()
    core = core_for(locus(), tape=tape)
    fleet = ScriptedFleet(core, field)
    fleet.run(until=lambda: sum(isinstance(o, Readings) for o in tape.observations) >= 3)
    fleet.lose(4)
    fleet.lose(2)
    fleet.run(until=lambda: any(isinstance(o, Losses) for o in tape.observations))
    fleet.t_s += fleet.dt_s
    fleet.carry_out(core.step(fleet.snapshot()))
    losses = [o for o in tape.observations if isinstance(o, Losses)]
    assert [sorted(o.drones.tolist()) for o in losses] == [[2, 4]]
    assert sorted(s for _, s in core.record.losses) == [2, 4]
    assert core.lost == {2, 4}


def test_a_missing_reading_sends_the_vehicle_home_and_reports_it_lost():
    tape = Tape()
    core = core_for(locus(), tape=tape, sample_timeout_s=2.0)
    fleet = ScriptedFleet(core, field)
    snapshot = fleet.snapshot

    def deaf():  # vehicle 5's sensor says nothing
        s = snapshot()
        v = s.vehicles[5]
        s.vehicles[5] = type(v)(**{**{k: getattr(v, k) for k in v.__slots__}, "co2_boot_ms": 0})
        return s

    fleet.snapshot = deaf
    fleet.run(until=lambda: 5 in core.lost)
    assert [o.drones.tolist() for o in tape.observations if isinstance(o, Losses)] == [[5]]
    assert SetMode(5, "RTL") in fleet.actions
    assert any(isinstance(a, Event) and "no CO2 reading" in a.text for a in fleet.actions)


def test_land_takes_the_vehicles_out_and_mission_done_ends_the_core():
    class Once:
        independent_drones = True
        sysids = (1, 2)

        def start(self, t_s):
            return [TakeOff(ids([1, 2]), 5.0)]

        def handle(self, obs):
            assert isinstance(obs, Arrivals)
            return [Land(ids([1]), home=True), Land(ids([2])), MissionDone("converged")]

        def status(self):
            return StrategyStatus()

    core = core_for(Once())
    fleet = ScriptedFleet(core, lambda x, y: 0.0)
    fleet.run()
    assert core.done is not None and core.done.reason == "converged"
    assert SetMode(1, "RTL") in fleet.actions and SetMode(2, "LAND") in fleet.actions
    assert 1 in core.sent_home and not core.targets


def test_formation_arrivals_wait_for_the_last_live_member():
    fa = FormationArrivals()
    fa.sent([1, 2, 3], formation=True)
    fa.sent([9], formation=False)
    assert fa.arrived([1, 9], live={1, 2, 3, 9}) == [9]  # a lone drone at once
    assert fa.has_arrived(1) and not fa.has_arrived(9)
    assert fa.arrived([2], live={1, 2, 3, 9}) == []
    # 3 is lost on the way: the formation is complete without it
    assert fa.arrived([], live={1, 2, 9}) == [1, 2]
    # a new GoTo that includes a member takes it out of its old group
    fa.sent([4, 5], formation=True)
    fa.sent([5], formation=True)
    assert fa.arrived([4], live={4, 5}) == [4]
    assert fa.arrived([5], live={4, 5}) == [5]


@pytest.mark.parametrize("lost", [[], [2]])
def test_the_core_reports_an_arrival_within_acceptance_only(lost):
    class Hop:
        independent_drones = False
        sysids = (1, 2)

        def __init__(self):
            self.seen = []

        def start(self, t_s):
            return [GoTo(ids([1, 2]), np.array([[10.0, 0.0, 5.0], [0.0, 10.0, 5.0]]), formation=True)]

        def handle(self, obs):
            self.seen.append(obs)
            return [MissionDone("done")] if isinstance(obs, Arrivals) else []

        def status(self):
            return StrategyStatus()

    hop = Hop()
    core = core_for(hop, acceptance_m=0.5)
    fleet = ScriptedFleet(core, lambda x, y: 0.0)
    for sid in lost:
        core.mark_lost(sid)
        fleet.out.add(sid)
    fleet.run(limit_s=60.0)
    arrivals = [o for o in hop.seen if isinstance(o, Arrivals)]
    assert [a.drones.tolist() for a in arrivals] == [[s for s in (1, 2) if s not in lost]]
    assert all(math.dist(p, t) <= 0.5 for p, t in zip(arrivals[0].xyz_m, [[10, 0, 5], [0, 10, 5]]))


# ------------------------------------------------------------------ settle before sampling
class HopAndSample:
    """One vehicle: fly 20 m, then one reading, then done."""

    independent_drones = True
    sysids = (1,)
    target = np.array([20.0, 0.0, 5.0])

    def __init__(self):
        self.seen = []

    def start(self, t_s):
        return [GoTo(ids([1]), self.target[None, :])]

    def handle(self, obs):
        self.seen.append(obs)
        if isinstance(obs, Arrivals):
            return [Sample(ids([1]))]
        return [MissionDone("done")]

    def status(self):
        return StrategyStatus()


class MovingFleet(ScriptedFleet):
    """A ScriptedFleet that reports each vehicle's ground speed (from its point-mass hop),
    or ``speed_m_s`` when set."""

    def __init__(self, core, field, *, reported_speed=None, **kw):
        super().__init__(core, field, **kw)
        self.reported_speed = reported_speed

    def snapshot(self):
        snap = super().snapshot()
        for sid, v in list(snap.vehicles.items()):
            if self.reported_speed is not None:
                speed = self.reported_speed
            else:
                now = self.where(sid)
                self.t_s -= 1e-3
                before = self.where(sid)
                self.t_s += 1e-3
                speed = float(np.linalg.norm((now - before)[:2]) / 1e-3)
            snap.vehicles[sid] = type(v)(**{**{k: getattr(v, k) for k in v.__slots__}, "speed_m_s": speed})
        return snap


def _hop_end_s(fleet):
    frm, to, t0, d = fleet.hop[1]
    return t0 + float(fleet.body.duration_s(d))


def test_without_settling_the_reading_is_taken_on_the_move():
    core = core_for(HopAndSample(), acceptance_m=0.3)
    fleet = MovingFleet(core, lambda x, y: x)
    fleet.run(limit_s=60.0)
    [sample] = core.record.samples
    assert sample.t_s < _hop_end_s(fleet)  # still flying: the case ArduCopter showed
    assert sample.x_m < 20.0 - 1e-3


def test_the_reading_waits_until_the_vehicle_has_settled_and_the_settle_time():
    core = core_for(HopAndSample(), acceptance_m=0.3, settle_speed_m_s=0.05, settle_s=0.5)
    fleet = MovingFleet(core, lambda x, y: x)
    fleet.run(limit_s=60.0)
    [sample] = core.record.samples
    end = _hop_end_s(fleet)
    assert sample.t_s >= end - 0.1 + 0.5  # slow only in the hop's last moments, then 0.5 s more
    assert sample.x_m == pytest.approx(20.0, abs=0.01)  # where the vehicle stopped
    assert not any(isinstance(a, Event) and a.kind == "settle" for a in fleet.actions)


def test_a_vehicle_that_never_settles_is_sampled_after_the_bound_with_an_event():
    core = core_for(HopAndSample(), acceptance_m=0.3, settle_speed_m_s=0.1, settle_timeout_s=3.0)
    fleet = MovingFleet(core, lambda x, y: x, reported_speed=0.6)
    fleet.run(limit_s=60.0)
    [sample] = core.record.samples
    [event] = [a for a in fleet.actions if isinstance(a, Event) and a.kind == "settle"]
    assert event.sysids == (1,) and "sampling on the move" in event.text and "0.60 m/s" in event.text
    assert core.done is not None and not core.lost  # not sent home: sampled anyway


# ------------------------------------------------------------------ leg arrival time-out
class FencedFleet(ScriptedFleet):
    """A ScriptedFleet whose vehicles drop every GUIDED target beyond ``fence_m`` from the
    origin without a word, as ArduCopter does outside its fence."""

    def __init__(self, core, field, *, fence_m: float, **kw):
        super().__init__(core, field, **kw)
        self.fence_m = fence_m

    def _fly(self, sid, to):
        if math.hypot(float(to[0]), float(to[1])) > self.fence_m:
            return
        super()._fly(sid, to)


class TwoHop:
    independent_drones = False
    sysids = (1, 2)

    def __init__(self):
        self.seen = []

    def start(self, t_s):
        return [GoTo(ids([1, 2]), np.array([[10.0, 0.0, 0.0], [0.0, 40.0, 0.0]]), formation=True)]

    def handle(self, obs):
        self.seen.append(obs)
        return [MissionDone("done")] if isinstance(obs, Arrivals) else []

    def status(self):
        return StrategyStatus()


def test_a_target_the_vehicle_never_reaches_times_out_and_the_vehicle_is_failed():
    hop = TwoHop()
    core = core_for(hop, leg_speed_m_s=1.0, leg_margin_s=10.0)
    fleet = FencedFleet(core, lambda x, y: 0.0, fence_m=30.0)
    fleet.run(limit_s=200.0)
    [event] = [a for a in fleet.actions if isinstance(a, Event) and a.kind == "leg timeout"]
    assert event.sysids == (2,) and event.text.startswith("vehicle 2: did not reach its target")
    assert "40.0 m left" in event.text and "in 50 s" in event.text  # 10 s + 40 m at 1 m/s
    assert SetMode(2, "RTL") in fleet.actions and 2 in core.lost and 2 in core.sent_home
    [loss] = [o for o in hop.seen if isinstance(o, Losses)]
    assert loss.drones.tolist() == [2] and loss.t_s == pytest.approx(50.0, abs=0.1)
    # the formation's arrival no longer waits for it
    assert [o.drones.tolist() for o in hop.seen if isinstance(o, Arrivals)] == [[1]]
    assert core.done is not None


def test_a_leg_flown_in_time_does_not_time_out_and_zero_speed_turns_it_off():
    for settings in ({"leg_speed_m_s": 1.0, "leg_margin_s": 10.0}, {"leg_speed_m_s": 0.0}):
        hop = TwoHop()
        core = core_for(hop, **settings)
        fleet = FencedFleet(core, lambda x, y: 0.0, fence_m=100.0 if settings["leg_speed_m_s"] else 30.0)
        fleet.run(limit_s=120.0)
        assert not core.lost
        assert not any(isinstance(a, Event) and a.kind == "leg timeout" for a in fleet.actions)
