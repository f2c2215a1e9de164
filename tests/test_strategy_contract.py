"""The strategy contract (missions/protocol.py): both strategies declare it, their status()
says what they are, and two drivers, the batch simulator (mavlink_sim/batch.py) and the live
flight core (gcs/core.py, stepped by a virtual-time scripted fleet), make a strategy see and
do the same in the same scripted scenarios."""

from __future__ import annotations

import numpy as np
import pytest
from support.vtime import ORIGIN, ScriptedFleet

from gcs.core import CoreSettings, FlightCore
from gcs.record import FlightRecord
from mavlink_sim.batch import BatchSim
from mavlink_sim.experiments.trials import SimConfig
from mavlink_sim.failures import TICK_S, FailureModel
from mavlink_sim.plume import NormalisedPlume
from missions.geo import GlobalPoint, LocalFrame
from missions.locus.survey import LocusConfig, LocusSurvey
from missions.mobs import MobsConfig, MobsSurvey
from missions.protocol import (
    Arrivals,
    MissionDone,
    Readings,
    Strategy,
    StrategyStatus,
)
from missions.strategies import StrategyConfig, build_strategy

pytestmark = pytest.mark.unit

N = 5
SOURCE = (14.0, 9.0)
LIMIT_S = 400.0


class Recording:
    """A strategy seen from outside: every observation and command, as (kind, drone ids)
    and, for arrivals, positions; ``after(obs)`` runs once each observation is handled."""

    def __init__(self, strategy, after=None):
        self.strategy, self.after = strategy, after
        self.log: list[tuple] = []
        self.arrivals: list[np.ndarray] = []
        self.contact_at: int | None = None  # log length at the first plume contact

    @property
    def independent_drones(self) -> bool:
        return self.strategy.independent_drones

    def status(self) -> StrategyStatus:
        return self.strategy.status()

    def _commands(self, commands):
        for c in commands:
            drones = () if isinstance(c, MissionDone) else tuple(c.drones.tolist())
            self.log.append(("do", type(c).__name__, drones))
        return commands

    def start(self, t_s):
        return self._commands(self.strategy.start(t_s))

    def handle(self, obs):
        self.log.append(("saw", type(obs).__name__, tuple(obs.drones.tolist())))
        if isinstance(obs, Arrivals):
            self.arrivals.append(np.asarray(obs.xyz_m, float).copy())
        commands = self._commands(self.strategy.handle(obs))
        if self.contact_at is None and self.strategy.status().plume_contact:
            self.contact_at = len(self.log)
        if self.after is not None:
            self.after(obs)
        return commands


def scenario_losses(kind: str):
    """When to lose whom: ``(predicate(rec, obs, readings_seen), drone)`` rules."""
    if kind == "none":
        return []
    if kind == "search":  # the root, at the third waypoint: its heir takes its slot
        return [(lambda rec, obs, k: isinstance(obs, Readings) and k == 3, 0)]
    if kind == "gradient":  # two waypoints after plume contact
        return [(lambda rec, obs, k: isinstance(obs, Readings) and rec.contact_at is not None
                 and k == rec.readings_at_contact + 2, 3)]
    raise ValueError(kind)


class Script:
    """Counts readings and fires the scenario's losses through ``lose(drone, obs)``."""

    def __init__(self, kind, lose):
        self.rules = scenario_losses(kind)
        self.lose = lose
        self.readings = 0
        self.rec: Recording | None = None

    def __call__(self, obs):
        rec = self.rec
        if isinstance(obs, Readings):
            self.readings += 1
        if rec.contact_at is not None and not hasattr(rec, "readings_at_contact"):
            rec.readings_at_contact = self.readings
        for rule in list(self.rules):
            when, drone = rule
            if when(rec, obs, self.readings):
                self.rules.remove(rule)
                self.lose(drone, obs)


def locus(seed):
    return build_strategy(StrategyConfig("locus", locus=LocusConfig()), np.random.default_rng(seed),
                          np.arange(N))


def hybrid(algorithm):
    """A factory of the hybrid ``algorithm`` (missions/hybrid.py), like :func:`locus`."""
    def make(seed):
        return build_strategy(StrategyConfig(algorithm), np.random.default_rng(seed), np.arange(N))
    return make


def fly_batch(kind: str, seed: int, make=locus) -> Recording:
    sim = BatchSim(SimConfig(success_radius_m=0.0, max_ticks=int(LIMIT_S / TICK_S)))
    trial = sim.add_trial(NormalisedPlume(SOURCE), N, FailureModel(0.0, 0.0), np.random.default_rng(0))
    script = Script(kind, lambda d, obs: sim.schedule_loss(trial, [d], round(obs.t_s / TICK_S) + 1))
    rec = script.rec = Recording(make(seed), script)
    sim.attach(rec, [trial])
    sim.run()
    return rec


def fly_core(kind: str, seed: int, make=locus) -> Recording:
    plume = NormalisedPlume(SOURCE)
    frame = LocalFrame(GlobalPoint(*ORIGIN))
    holder = {}
    script = Script(kind, lambda d, obs: holder["fleet"].lose(d))
    rec = script.rec = Recording(make(seed), script)
    core = FlightCore(rec, list(range(N)), frame, CoreSettings(acceptance_m=1e-3),
                      FlightRecord(origin=ORIGIN))
    fleet = holder["fleet"] = ScriptedFleet(core, plume.value)
    fleet.run(limit_s=LIMIT_S)
    return rec


# --- the contract ---------------------------------------------------------------------------


def test_both_strategies_declare_the_protocol():
    assert isinstance(LocusSurvey(LocusConfig(), np.random.default_rng(0), np.arange(3)), Strategy)
    assert isinstance(MobsSurvey(MobsConfig(), np.random.default_rng(0), np.arange(3)), Strategy)

    class NoStatus:
        independent_drones = False

        def start(self, t_s):
            return []

        def handle(self, obs):
            return []

    assert not isinstance(NoStatus(), Strategy)


@pytest.mark.parametrize("kind", ["search", "gradient"])
def test_locus_status_is_what_the_survey_is(kind):
    rec = fly_batch(kind, seed=5)
    s = rec.strategy
    st = s.status()
    assert st.phase == s.phase.value and not st.independent_drones
    assert st.waypoints == s.waypoints and st.heals == s.heals and st.healing_s == s.healing_s
    assert st.spiral is s.spiral and st.spiral_index == s.spiral_index
    assert st.plume_contact == s.plume_contact
    assert st.best_value == s.best_value and st.best_xy_m == s.best_xy_m
    assert st.tree_drones == tuple(s.tree_drones.tolist())
    assert st.waypoint_m == tuple(float(v) for v in s.waypoint_m)
    if kind == "search":  # the root was lost: its heir moved
        assert st.moves >= 1 and st.last_move is not None and st.last_move.reason == "heir"
        assert st.last_move.to_slot == 0 and st.heals >= 1
    else:  # a leaf: nobody replaces it
        assert st.moves == 0 and st.last_move is None
    f, index = s.formation, {v: i for i, v in enumerate(s.vehicle_ids.tolist())}
    for node in st.tree:
        i = index[node.drone]
        assert (node.slot, node.level) == (f.slot_of(i), f.level_of(i))
        p, h = f.parent(i), f.heir(i)
        assert node.parent == (None if p is None else int(s.vehicle_ids[p]))
        assert node.heir == (None if h is None else int(s.vehicle_ids[h]))
    assert 0 not in st.tree_drones if kind == "search" else 3 not in st.tree_drones
    with pytest.raises(AttributeError):
        st.phase = "x"  # frozen


def test_mobs_status_is_the_swarm_s_best():
    from mavlink_sim.batch import run_trials
    from mavlink_sim.experiments.trials import TrialSpec

    survey = MobsSurvey(MobsConfig(), np.random.default_rng(2), np.arange(4))
    sim = BatchSim(SimConfig(max_ticks=4000))
    trial = sim.add_trial(NormalisedPlume((10.0, 5.0)), 4, FailureModel(0.0, 0.0), np.random.default_rng(0))
    sim.attach(survey, [trial])
    sim.run()
    st = survey.status()
    assert st.independent_drones and st.phase == "" and st.tree == ()
    k = int(np.argmax(survey.best_values))
    assert st.best_value == survey.best_values[k]
    assert st.best_xy_m == tuple(survey.best_xy_m[k])
    assert st.plume_contact == (st.best_value >= MobsConfig().contact_threshold)
    del run_trials, TrialSpec


# --- two drivers, one behaviour ---------------------------------------------------------------


@pytest.mark.parametrize("kind", ["none", "search", "gradient"])
def test_the_batch_simulator_and_the_live_core_make_the_strategy_see_and_do_the_same(kind):
    batch, core = fly_batch(kind, seed=7), fly_core(kind, seed=7)
    n = min(len(batch.log), len(core.log))
    assert n >= 150, (len(batch.log), len(core.log))
    assert core.log[:n] == batch.log[:n]
    losses = [e for e in batch.log[:n] if e[1] == "Losses"]
    assert losses == ([] if kind == "none" else [("saw", "Losses", (0,) if kind == "search" else (3,))])
    if kind != "none":
        survivors = sorted(d for d in range(N) if d != losses[0][2][0])
        assert any(e[:2] == ("saw", "Readings") and sorted(e[2]) == survivors for e in batch.log[:n])
    # Positions where both model the same physics: the arrivals before plume contact (the
    # batch simulator reads an exact zero far from the plume, the scripted fleet the field).
    upto = min(x for x in (batch.contact_at, core.contact_at, n) if x is not None)
    k = sum(1 for e in batch.log[:upto] if e[1] == "Arrivals")
    assert k >= 5
    for a, b in zip(batch.arrivals[:k], core.arrivals[:k]):  # within the acceptance radius
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3)


@pytest.mark.parametrize("kind", ["none", "search", "gradient"])
def test_spokes_recruit_sees_and_does_the_same_in_both_drivers(kind):
    make = hybrid("spokes-recruit")
    batch, core = fly_batch(kind, 7, make), fly_core(kind, 7, make)
    n = min(len(batch.log), len(core.log))
    assert n >= 150, (len(batch.log), len(core.log))
    assert core.log[:n] == batch.log[:n]
    assert batch.contact_at is not None and core.contact_at is not None
    losses = [e for e in batch.log[:n] if e[1] == "Losses"]
    assert losses == ([] if kind == "none" else [("saw", "Losses", (0,) if kind == "search" else (3,))])
    upto = min(batch.contact_at, core.contact_at, n)
    k = sum(1 for e in batch.log[:upto] if e[1] == "Arrivals")
    assert k >= 5
    for a, b in zip(batch.arrivals[:k], core.arrivals[:k]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3)


def per_group(rec: Recording, group: set[int]) -> list[tuple]:
    """The story of one sub-swarm: the entries naming its drones, restricted to them (the
    sub-swarms fly independently: a driver may report two formations arriving at the same
    tick in one batch or in two)."""
    out = []
    for way, kind, drones in rec.log:
        mine = tuple(d for d in drones if d in group)
        if mine or (kind == "MissionDone"):
            out.append((way, kind, mine))
    return out


@pytest.mark.parametrize("kind", ["none", "search", "gradient"])
def test_each_sub_swarm_sees_and_does_the_same_in_both_drivers(kind):
    make = hybrid("sub-swarms")
    batch, core = fly_batch(kind, 7, make), fly_core(kind, 7, make)
    groups = [set(g.tolist()) for g in batch.strategy.groups]
    assert len(groups) == 2
    for group in groups:
        b, c = per_group(batch, group), per_group(core, group)
        n = min(len(b), len(c))
        assert n >= 100, (len(b), len(c))
        assert c[:n] == b[:n]
    losses = [e for e in batch.log if e[1] == "Losses"]
    assert losses == ([] if kind == "none" else [("saw", "Losses", (0,) if kind == "search" else (3,))])
    if kind == "search":  # the root of sub-swarm 0: its heir took its slot, in both drivers
        for rec in (batch, core):
            assert rec.strategy.swarms[0].heals >= 1 and rec.strategy.swarms[1].heals == 0


# --- independent drones: each drone's own story is the same ------------------------------------


def mobs(seed):
    from missions.streams import DroneStreams

    streams = DroneStreams(np.random.SeedSequence(seed).spawn(N))  # per drone: batching-proof
    return build_strategy(StrategyConfig("mobs"), streams, np.arange(N))


def per_drone(rec: Recording) -> dict[int, list[tuple[str, str]]]:
    """Each drone's sequence of (saw / do, kind): independent drones may be batched
    differently by different drivers (missions.protocol), never reordered."""
    out: dict[int, list] = {d: [] for d in range(N)}
    for way, kind, drones in rec.log:
        for d in drones:
            out[d].append((way, kind))
    return out


def fly_mobs(driver: str, kind: str, seed: int) -> Recording:
    lose_after = {"none": None, "search": 3}[kind]
    counts = dict.fromkeys(range(N), 0)
    plume = NormalisedPlume(SOURCE)
    holder: dict = {}

    def after(obs):
        if isinstance(obs, Readings) and lose_after is not None:
            for d in obs.drones.tolist():
                counts[d] += 1
                if d == 2 and counts[d] == lose_after:
                    holder["lose"](d, obs)

    rec = Recording(mobs(seed), after)
    if driver == "batch":
        sim = BatchSim(SimConfig(success_radius_m=0.0, max_ticks=int(LIMIT_S / TICK_S)))
        trial = sim.add_trial(plume, N, FailureModel(0.0, 0.0), np.random.default_rng(0))
        holder["lose"] = lambda d, obs: sim.schedule_loss(trial, [d], round(obs.t_s / TICK_S) + 1)
        sim.attach(rec, [trial])
        sim.run()
    else:
        core = FlightCore(rec, list(range(N)), LocalFrame(GlobalPoint(*ORIGIN)), CoreSettings(acceptance_m=1e-3),
                          FlightRecord(origin=ORIGIN))
        fleet = ScriptedFleet(core, plume.value)
        holder["lose"] = lambda d, obs: fleet.lose(d)
        fleet.run(limit_s=LIMIT_S)
    return rec


@pytest.mark.parametrize("kind", ["none", "search"])
def test_mobs_drones_see_and_do_the_same_in_both_drivers(kind):
    batch, core = per_drone(fly_mobs("batch", kind, 4)), per_drone(fly_mobs("core", kind, 4))
    for d in range(N):
        n = min(len(batch[d]), len(core[d]))
        lost = kind == "search" and d == 2
        assert n >= (10 if lost else 40), (d, len(batch[d]), len(core[d]))
        assert core[d][:n] == batch[d][:n], d
        if lost:  # its story ends with its loss, in both
            assert batch[d] == core[d] and batch[d][-1] == ("saw", "Losses")
