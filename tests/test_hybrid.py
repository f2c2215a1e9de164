"""The hybrid swarms (missions/hybrid.py): spokes then recruit, and LoCUS sub-swarms.

Unit tests of each strategy's logic (through the protocol, by hand and in the batch
simulator), their success on the experiments' plumes at N = 10, healing of recruits and
sub-swarm members, and, in the integration tier, each hybrid flown live in the emulator.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from support.processes import run_locus

from mavlink_sim.batch import BatchSim, run_trials
from mavlink_sim.experiments.trials import SimConfig, TrialSpec
from mavlink_sim.failures import TICK_S, FailureModel
from mavlink_sim.plume import NormalisedPlume
from missions.hybrid import HybridConfig, SpokePath, SpokesRecruit, SubSwarms, split_swarm
from missions.locus.survey import LocusConfig
from missions.mobs import MobsConfig
from missions.protocol import (
    Arrivals,
    GoTo,
    Land,
    Losses,
    MissionDone,
    Readings,
    Returns,
    Sample,
    Strategy,
    TakeOff,
)
from missions.search import SPOKE_TURN_RAD
from missions.strategies import ALGORITHMS, StrategyConfig, build_strategy

HYBRIDS = ("spokes-recruit", "sub-swarms")


def recruit(n=5, seed=0, **kw) -> SpokesRecruit:
    return SpokesRecruit(LocusConfig(**kw), MobsConfig(), np.random.default_rng(seed), np.arange(n))


def subs(n=10, k=2, seed=0, **kw) -> SubSwarms:
    return SubSwarms(LocusConfig(**kw), HybridConfig(sub_swarms=k), np.random.default_rng(seed),
                     np.arange(n))


def goto(commands) -> GoTo:
    (g,) = [c for c in commands if isinstance(c, GoTo)]
    return g


def at(drones, xy, alt=10.0) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack((xy, np.full(len(xy), alt)))


# --- pieces ---------------------------------------------------------------------------------


@pytest.mark.unit
def test_a_spoke_path_walks_each_spoke_outward_then_turns_by_the_golden_angle():
    p = SpokePath((1.0, 2.0), 0.3, inner_m=4.0, outer_m=10.0, step_m=3.0)
    assert p.per_spoke == 3  # 4, 7, 10 m
    pts = p.points(0, 7)
    r = np.hypot(pts[:, 0] - 1.0, pts[:, 1] - 2.0)
    np.testing.assert_allclose(r, [4, 7, 10, 4, 7, 10, 4])
    angles = np.arctan2(pts[:, 1] - 2.0, pts[:, 0] - 1.0)
    np.testing.assert_allclose(angles[:3], 0.3)
    turn = np.mod(angles[3] - angles[0], 2 * math.pi)
    assert turn == pytest.approx(SPOKE_TURN_RAD % (2 * math.pi))
    assert [p.spoke_of(i) for i in range(7)] == [0, 0, 0, 1, 1, 1, 2]
    with pytest.raises(ValueError):
        p.point(-1)


@pytest.mark.unit
def test_every_spoke_ends_at_its_outer_radius_when_the_step_does_not_divide_it():
    # 12 m to 100 m in 15 m steps: 88 / 15 = 5.9 steps. The path used to stop at 87 m,
    # which left a sub-swarm's outer drones 4-9 m short of sources 95-99 m out.
    p = SpokePath((0.0, 0.0), 0.0, inner_m=12.0, outer_m=100.0, step_m=15.0)
    assert p.per_spoke == 7
    r = np.hypot(*p.points(0, 7).T)
    assert r[0] == pytest.approx(12.0) and r[-1] == pytest.approx(100.0)
    assert np.diff(r).max() <= 15.0 and np.diff(r) == pytest.approx(np.full(6, 88.0 / 6))
    assert SpokePath((0.0, 0.0), 0.0, inner_m=5.0, outer_m=5.0, step_m=2.0).per_spoke == 1


@pytest.mark.unit
def test_the_swarm_is_split_in_contiguous_groups_of_near_equal_size():
    groups = split_swarm(np.arange(10), 3)
    assert [g.tolist() for g in groups] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert len(split_swarm(np.arange(2), 5)) == 2  # never an empty sub-swarm
    with pytest.raises(ValueError):
        HybridConfig(sub_swarms=0)
    with pytest.raises(ValueError):
        HybridConfig(spoke_length_m=-1.0)


@pytest.mark.unit
def test_the_factory_builds_both_hybrids_and_they_declare_the_protocol():
    assert set(HYBRIDS) <= set(ALGORITHMS)
    rng = np.random.default_rng(0)
    a = build_strategy(StrategyConfig("spokes-recruit"), rng, np.arange(4))
    b = build_strategy(StrategyConfig("sub-swarms", hybrid=HybridConfig(sub_swarms=2)), rng, np.arange(4))
    assert isinstance(a, SpokesRecruit) and isinstance(b, SubSwarms)
    for s in (a, b):
        assert isinstance(s, Strategy) and not s.independent_drones
    with pytest.raises(ValueError, match="unknown algorithm"):
        StrategyConfig("hybrid")


# --- spokes then recruit --------------------------------------------------------------------


@pytest.mark.unit
def test_spokes_fan_out_evenly_and_walk_golden_spokes_until_contact():
    s = recruit(n=4)
    (take_off,) = s.start(0.0)
    assert isinstance(take_off, TakeOff) and take_off.drones.tolist() == [0, 1, 2, 3]
    gaps = np.mod(np.diff(np.sort(s.headings_rad)), 2 * math.pi)
    np.testing.assert_allclose(gaps, math.pi / 2)  # an even fan
    (sample,) = s.handle(Arrivals(1.0, np.arange(4), at(range(4), np.zeros((4, 2)))))
    assert isinstance(sample, Sample)
    g = goto(s.handle(Readings(1.0, np.arange(4), np.zeros((4, 2)), np.zeros(4))))
    assert not g.formation
    np.testing.assert_allclose(np.hypot(g.xyz_m[:, 0], g.xyz_m[:, 1]), 1.0)  # 1 m out
    np.testing.assert_allclose(np.mod(np.arctan2(g.xyz_m[:, 1], g.xyz_m[:, 0]), 2 * math.pi),
                               s.headings_rad)
    assert s.status().phase == "spokes" and not s.status().plume_contact and not s.recruited


@pytest.mark.unit
def test_the_first_contact_calls_every_live_drone_into_a_formation_around_it():
    s = recruit(n=5)
    s.start(0.0)
    s.handle(Arrivals(1.0, np.arange(5), at(range(5), np.zeros((5, 2)))))
    g = goto(s.handle(Readings(1.0, np.arange(5), np.zeros((5, 2)), np.zeros(5))))
    s.handle(Losses(1.5, np.array([4])))  # lost before the call: not recruited
    s.handle(Arrivals(2.0, np.array([0, 1, 2]), g.xyz_m[:3]))
    here = g.xyz_m[2, :2]
    cmds = s.handle(Readings(2.0, np.array([0, 1, 2]), g.xyz_m[:3, :2], np.array([0.0, 0.0, 0.2])))
    assert s.recruited and s.contact_drone == 2 and s.recruits[0] == 2
    assert sorted(s.recruits) == [0, 1, 2, 3]
    f = goto(cmds)
    assert f.formation and f.drones[0] == 2 and sorted(f.drones.tolist()) == [0, 1, 2, 3]
    np.testing.assert_allclose(f.xyz_m[0, :2], here)  # the contact drone is the root, at the point
    d = np.hypot(*(f.xyz_m[1:, :2] - here).T)
    assert (d > 0).all() and (d <= 3 * LocusConfig().r_max_m + 1e-9).all()
    st = s.status()
    assert st.plume_contact and st.phase == "assemble" and st.tree_drones[0] == 2
    assert st.best_value == pytest.approx(0.2) and st.best_xy_m == tuple(here)
    # the drone lost before the call comes back: sent home; stale reports are ignored
    assert s.handle(Readings(2.1, np.array([4]), np.zeros((1, 2)), np.zeros(1))) == []
    (home,) = s.handle(Returns(3.0, np.array([4]), at([4], [[0.0, 0.0]])))
    assert isinstance(home, Land) and home.home and home.drones.tolist() == [4]


@pytest.mark.unit
def test_a_recruit_lost_on_its_way_to_its_slot_is_healed_as_in_locus():
    s = recruit(n=5)
    s.start(0.0)
    s.handle(Arrivals(1.0, np.arange(5), at(range(5), np.zeros((5, 2)))))
    g = goto(s.handle(Readings(1.0, np.arange(5), np.zeros((5, 2)), np.zeros(5))))
    s.handle(Arrivals(2.0, np.arange(5), g.xyz_m))
    f = goto(s.handle(Readings(2.0, np.arange(5), g.xyz_m[:, :2], np.array([0.3, 0, 0, 0, 0]))))
    assert f.drones[0] == 0
    assert s.handle(Losses(2.5, np.array([0]))) == []  # the root, on its way: heal at the waypoint
    alive = [d for d in f.drones.tolist() if d != 0]
    cmds = s.handle(Arrivals(9.0, np.array(alive), f.xyz_m[1:]))
    heir = goto(cmds)  # the heir descends to fly under the swarm to the root's slot
    assert len(heir.drones) == 1 and s.status().phase == "healing"
    assert s.status().last_move.to_slot == 0 and s.status().heals >= 1


@pytest.mark.unit
def test_spokes_recruit_ends_when_every_drone_is_lost():
    s = recruit(n=2)
    s.start(0.0)
    assert s.handle(Losses(1.0, np.array([0]))) == []
    (done,) = s.handle(Losses(2.0, np.array([1])))
    assert isinstance(done, MissionDone) and done.reason == "all lost"
    assert s.status().done is done and s.handle(Losses(3.0, np.array([1]))) == []


# --- sub-swarms -----------------------------------------------------------------------------


@pytest.mark.unit
def test_sub_swarms_assemble_apart_on_their_own_spokes():
    s = subs(n=10, k=3)
    assert [len(g) for g in s.groups] == [4, 3, 3]
    cmds = s.start(0.0)
    assert all(isinstance(c, TakeOff) for c in cmds) and len(cmds) == 3
    cmds = s.handle(Arrivals(5.0, np.arange(10), at(range(10), np.zeros((10, 2)))))
    forms = [c for c in cmds if isinstance(c, GoTo)]
    assert len(forms) == 3 and all(c.formation for c in forms)
    assert [c.drones.tolist() for c in forms] == [g.tolist() for g in s.groups]
    centres = np.array([c.xyz_m[0, :2] for c in forms])  # each root at its assembly point
    np.testing.assert_allclose(centres, [p.point(0) for p in s.paths])
    headings = np.mod(np.arctan2(centres[:, 1], centres[:, 0]), 2 * math.pi)
    np.testing.assert_allclose(np.mod(np.diff(headings), 2 * math.pi), 2 * math.pi / 3)
    # no two formations overlap: every pair of drones of different sub-swarms >= r_min apart
    for a in range(3):
        for b in range(a + 1, 3):
            d = np.hypot(*(forms[a].xyz_m[:, None, :2] - forms[b].xyz_m[None, :, :2]).transpose(2, 0, 1))
            assert d.min() >= LocusConfig().r_min_m
    assert s.status().phase == "assemble" and len(s.status().tree) == 10


def _to_first_waypoint(s: SubSwarms, n: int):
    s.start(0.0)
    forms = [c for c in s.handle(Arrivals(5.0, np.arange(n), at(range(n), np.zeros((n, 2)))))
             if isinstance(c, GoTo)]
    return forms


@pytest.mark.unit
def test_each_sub_swarm_searches_its_spoke_and_heals_its_own_losses():
    s = subs(n=8, k=2)
    a, b = _to_first_waypoint(s, 8)
    (sample,) = s.handle(Arrivals(20.0, a.drones, a.xyz_m))
    assert sample.drones.tolist() == a.drones.tolist()
    nxt = goto(s.handle(Readings(20.0, a.drones, a.xyz_m[:, :2], np.zeros(len(a.drones)))))
    moved = nxt.xyz_m[0, :2] - a.xyz_m[0, :2]  # no contact: one step out along the spoke
    path = s.paths[0]
    spacing = (path.outer_m - path.inner_m) / (path.per_spoke - 1)  # even, at most step_m
    assert spacing <= path.step_m and np.hypot(*moved) == pytest.approx(spacing)
    assert np.hypot(*nxt.xyz_m[0, :2]) > np.hypot(*a.xyz_m[0, :2])
    # the root of sub-swarm 1 is lost: its own heir replaces it, sub-swarm 0 flies on
    root_b = int(b.drones[0])
    assert s.handle(Losses(21.0, np.array([root_b]))) == []
    heal = goto(s.handle(Arrivals(30.0, b.drones[1:], b.xyz_m[1:])))
    assert len(heal.drones) == 1 and int(heal.drones[0]) in b.drones[1:].tolist()
    assert s.swarms[1].status().phase == "healing" and s.swarms[0].status().phase == "moving"
    assert s.status().phase == "healing" and s.status().heals >= 1
    assert s.swarms[0].heals == 0


@pytest.mark.unit
def test_a_converging_sub_swarm_ends_the_mission_and_sends_the_others_home():
    s = subs(n=6, k=2, stall_waypoints=1, stall_margin=0.0)
    a, b = _to_first_waypoint(s, 6)
    s.handle(Arrivals(20.0, a.drones, a.xyz_m))
    xy = a.xyz_m[:, :2]
    g = goto(s.handle(Readings(20.0, a.drones, xy, np.array([0.5, 0.4, 0.3]))))
    s.handle(Arrivals(25.0, g.drones, g.xyz_m))
    cmds = s.handle(Readings(25.0, g.drones, g.xyz_m[:, :2], np.array([0.1, 0.1, 0.1])))
    lands = [c for c in cmds if isinstance(c, Land)]
    assert sorted(d for c in lands for d in c.drones.tolist()) == list(range(6))
    assert all(c.home for c in lands)
    done = cmds[-1]
    assert isinstance(done, MissionDone) and done.reason == "converged"
    assert done.best_value == pytest.approx(0.5) and done.best_xy_m == tuple(xy[0])
    assert s.status().phase == "done"


@pytest.mark.unit
def test_a_sub_swarm_lost_whole_leaves_the_others_flying():
    s = subs(n=4, k=2)
    a, b = _to_first_waypoint(s, 4)
    assert s.handle(Losses(6.0, a.drones)) == []  # sub-swarm 0 ends alone
    assert s.done is None
    (done,) = s.handle(Losses(7.0, b.drones))
    assert done.reason == "all lost"


# --- in the batch simulator -----------------------------------------------------------------


def specs(algorithm, plume, trials, n=10, p_f=0.0, p_p=0.0):
    return [TrialSpec("hybrid-test", 0, k, 11, algorithm, "heal", n, plume, p_f, p_p)
            for k in range(trials)]


@pytest.mark.unit
@pytest.mark.parametrize("plume", ["smooth", "perturbed"])
@pytest.mark.parametrize("algorithm", HYBRIDS)
def test_each_hybrid_finds_the_maximum_of_the_experiments_plumes_at_n_10(algorithm, plume):
    records = run_trials(specs(algorithm, plume, 3), SimConfig())
    assert [r.found for r in records] == [True, True, True], records
    assert all(r.end_reason == "found" and r.t_max_flux_s > 0 for r in records)
    again = run_trials(specs(algorithm, plume, 3), SimConfig())
    assert again == records  # seeded: the same trials again


@pytest.mark.unit
@pytest.mark.parametrize("algorithm", HYBRIDS)
def test_hybrids_heal_under_generic_and_in_plume_failures(algorithm):
    records = run_trials(specs(algorithm, "perturbed", 4, p_f=2e-4, p_p=2e-3), SimConfig())
    assert sum(r.drones_lost for r in records) > 0
    assert sum(r.heals for r in records) > 0
    assert all(r.end_reason in ("found", "all lost", "time limit") for r in records)


@pytest.mark.unit
def test_recruits_fly_to_a_formation_around_the_first_contact_in_the_simulator():
    sim = BatchSim(SimConfig(success_radius_m=0.0, max_ticks=int(3000 / TICK_S)))
    plume = NormalisedPlume((30.0, -20.0))
    trial = sim.add_trial(plume, 6, FailureModel(0.0, 0.0), np.random.default_rng(0))
    s = recruit(n=6, seed=3)
    sim.attach(s, [trial])
    sim.run()
    assert s.recruited and s.formation is not None
    assert s.formation.waypoints > 10  # it followed the gradient as a formation
    best = s.status().best_xy_m
    assert math.dist(best, plume.max_location_m) < 3.0


# --- live, in the emulator ------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.parametrize("algorithm", HYBRIDS)
def test_each_hybrid_flies_live_in_the_emulator_and_finds_the_maximum(tmp_path, algorithm):
    out = tmp_path / "run"
    res = run_locus("fly", "--sim", "6", "--algorithm", algorithm, "--speedup", "20", "--quiet",
                    "--out", str(out), "--set", "survey.stall_waypoints=40", timeout=1500)
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == algorithm and summary["found"] is True
    assert summary["distance_to_true_max_m"] < 3.0
    # the journal replays: the strategy rebuilt from it takes the same decisions
    from gcs.config import FlyConfig
    from gcs.journal import read_journal, replay_into

    data = read_journal(out / "journal.jsonl")
    h = data.header
    rebuilt = build_strategy(FlyConfig.from_dict(h["config"]).strategy_config(str(h["strategy"])),
                             np.random.default_rng(int(h["seed"])), [int(x) for x in h["roster"]])
    assert replay_into(rebuilt, data, verify=True) > 100
    assert rebuilt.status().done is not None and rebuilt.status().done.reason == "converged"


@pytest.mark.unit
def test_a_flight_configuration_chooses_a_hybrid_and_its_sub_swarms():
    from gcs.config import ConfigError, load_config

    cfg = load_config(None, {"mission.algorithm": "sub-swarms", "mission.sub_swarms": 3})
    sc = cfg.strategy_config()
    assert sc.algorithm == "sub-swarms" and sc.hybrid.sub_swarms == 3
    s = build_strategy(sc, np.random.default_rng(0), np.arange(1, 10))
    assert [g.tolist() for g in s.groups] == [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert isinstance(build_strategy(cfg.strategy_config("spokes-recruit"), np.random.default_rng(0),
                                     np.arange(1, 4)), SpokesRecruit)
    with pytest.raises(ConfigError, match="algorithm"):
        load_config(None, {"mission.algorithm": "hybrid"})
    with pytest.raises(ConfigError, match="sub_swarms"):
        load_config(None, {"mission.sub_swarms": 0})


# --- exp5 -----------------------------------------------------------------------------------


@pytest.mark.unit
def test_exp5_compares_locus_mobs_and_both_hybrids_without_touching_exp1_to_4():
    from mavlink_sim.experiments.grid import define_experiments, parse_experiment_names

    assert parse_experiment_names(["all"]) == ["exp1", "exp2", "exp3", "exp4"]
    assert parse_experiment_names(["exp5,exp1"]) == ["exp1", "exp5"]
    for e in define_experiments(["exp1", "exp2", "exp3", "exp4"], trials=3):
        assert "conditions" not in e.as_config() and not e.conditions
    (e,) = define_experiments(["exp5"], trials=2)
    points = e.points()
    assert len(points) == 2 * 3 * 3 * 4 and [p.index for p in points] == list(range(72))
    assert {p.n_drones for p in points} == {10, 20, 40}
    assert {p.label for p in points} == {"LoCUS-heal", "MoBS", "Spokes-recruit-heal", "Sub-swarms-heal"}
    assert {(p.plume, p.p_f, p.p_p) for p in points} == {
        (plume, pf, pp) for plume in ("smooth", "perturbed")
        for pf, pp in ((0.0, 0.0), (1e-4, 0.0), (0.0, 5e-3))}
    assert len(e.specs(0)) == 144 and e.as_config()["conditions"][1]["failure_model"] == "generic"
    (small,) = define_experiments(["exp5"], trials=1, sizes=(10,), plume="perturbed")
    assert len(small.points()) == 12 and {p.plume for p in small.points()} == {"perturbed"}


@pytest.mark.unit
def test_a_tiny_exp5_runs_every_variant_and_condition():
    from mavlink_sim.experiments.grid import define_experiments

    (e,) = define_experiments(["exp5"], trials=1, sizes=(10,), plume="smooth")
    records = run_trials(e.specs(0), SimConfig())
    assert len(records) == 12
    assert {r.algorithm for r in records} == {"locus", "mobs", "spokes-recruit", "sub-swarms"}
    assert all(r.end_reason in ("found", "all lost", "time limit") for r in records)
    assert sum(r.found for r in records) >= 9
