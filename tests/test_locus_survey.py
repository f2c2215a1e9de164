"""The LoCUS survey state machine, driven by hand (no simulator): every command is answered
the way an ideal driver would, so each rule can be checked in isolation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from missions.locus.survey import LocusConfig, LocusSurvey, Phase
from missions.protocol import (
    Arrivals,
    GoTo,
    Hold,
    Land,
    Losses,
    MissionDone,
    Readings,
    Returns,
    Sample,
    TakeOff,
)

pytestmark = pytest.mark.unit


class Driver:
    """Answers commands at once: drones teleport to targets, readings come from ``field``."""

    def __init__(self, survey: LocusSurvey, field=lambda xy: np.zeros(len(xy))):
        self.survey = survey
        self.field = field
        self.pos = {int(d): np.zeros(3) for d in survey.alive_drones}
        self.t = 0.0
        self.log: list = []
        self.dead: set[int] = set()

    def run(self, commands, *, max_steps=100_000, until=None):
        queue = list(commands)
        steps = 0
        while queue and steps < max_steps:
            steps += 1
            cmd = queue.pop(0)
            self.log.append(cmd)
            self.t += 1.0
            if isinstance(cmd, (GoTo, TakeOff)):
                drones = [int(d) for d in cmd.drones if int(d) not in self.dead]
                for k, d in enumerate(cmd.drones):
                    if int(d) in self.dead:
                        continue
                    if isinstance(cmd, GoTo):
                        self.pos[int(d)] = np.asarray(cmd.xyz_m[k], float)
                    else:
                        self.pos[int(d)][2] = cmd.alt_m
                if drones:
                    obs = Arrivals(self.t, np.array(drones), np.array([self.pos[d] for d in drones]))
                    queue.extend(self.survey.handle(obs))
            elif isinstance(cmd, Sample):
                drones = [int(d) for d in cmd.drones if int(d) not in self.dead]
                xy = np.array([self.pos[d][:2] for d in drones])
                obs = Readings(self.t, np.array(drones), xy, self.field(xy))
                queue.extend(self.survey.handle(obs))
            if until is not None and until(self):
                return queue
        return queue

    def lose(self, drones):
        self.dead |= set(drones)
        return self.survey.handle(Losses(self.t, np.array(drones)))

    def commands(self, kind):
        return [c for c in self.log if isinstance(c, kind)]


def make(n=20, seed=1, **kw):
    return LocusSurvey(LocusConfig(**kw), np.random.default_rng(seed), np.arange(n))


def test_take_off_then_assemble_in_slots_around_the_start_point():
    s = LocusSurvey(LocusConfig(), np.random.default_rng(0), np.arange(7), centre_m=(50.0, -20.0))
    (take_off,) = s.start(0.0)
    assert isinstance(take_off, TakeOff) and take_off.alt_m == 10.0
    assert list(take_off.drones) == list(range(7))
    (assemble,) = s.handle(Arrivals(1.0, np.arange(7), np.zeros((7, 3))))
    assert isinstance(assemble, GoTo) and assemble.formation
    lay = s.formation.layout
    expected = np.column_stack([50.0 + lay.x_m[:7], -20.0 + lay.y_m[:7], np.full(7, 10.0)])
    np.testing.assert_allclose(assemble.xyz_m, expected)
    assert s.phase is Phase.ASSEMBLE
    # Half the swarm arriving is not enough to move on.
    assert s.handle(Arrivals(2.0, np.arange(3), expected[:3])) == []
    (sample,) = s.handle(Arrivals(3.0, np.arange(3, 7), expected[3:]))
    assert isinstance(sample, Sample) and sorted(sample.drones) == list(range(7))


def test_without_plume_the_swarm_follows_the_archimedean_spiral():
    s = make(20)
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 5)
    # N = 20: levels 0, 1 and 2 are full, so F = 3 and R_s = 15 m, b = R_s / pi.
    b = 15.0 / math.pi
    assert s.spiral_index == 5
    phi = 5 * math.radians(12)
    np.testing.assert_allclose(s.waypoint_m, (b * phi * math.cos(phi), b * phi * math.sin(phi)))
    assert s.rotation_rad == 0.0  # only gradient steps turn the formation


def test_the_golden_spiral_option_flies_the_shifted_spiral():
    from missions.search import ArchimedeanSpiral, spiral_shift_rad

    s = make(20, spiral="golden")
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 35)
    golden = ArchimedeanSpiral((0.0, 0.0), 15.0, shift_rad=spiral_shift_rad("golden"))
    assert s.spiral_index == 35
    np.testing.assert_allclose(s.waypoint_m, golden.point(35))
    paper = ArchimedeanSpiral((0.0, 0.0), 15.0)
    assert np.linalg.norm(np.subtract(golden.point(35), paper.point(35))) > 4.0  # turned


def test_a_gradient_moves_the_swarm_two_metres_uphill_and_turns_it():
    # A plane rising to the north-east; readings are all above the contact threshold.
    slope = np.array([1.0, 1.0]) / math.sqrt(2)
    s = make(20, seed=3)
    d = Driver(s, field=lambda xy: 1.0 + 0.01 * xy @ slope)
    rotations, waypoints = [], []

    def record(d):
        waypoints.append(s.waypoint_m.copy())
        rotations.append(s.rotation_rad)
        return s.waypoints >= 8

    d.run(s.start(0.0), until=record)
    distinct = [waypoints[0]] + [w for prev, w in zip(waypoints, waypoints[1:])
                                 if not np.allclose(prev, w)]
    steps = np.diff(np.array(distinct), axis=0)
    assert len(steps) >= 5
    for step in steps[1:]:
        assert np.linalg.norm(step - 2.0 * slope) <= 0.1 + 1e-9
    # Each gradient step turns the formation by its own U[0, 45 deg) draw: the rotation
    # after each distinct waypoint, less the one before (mod 2 pi), is that draw.
    at_waypoint = [rotations[0]] + [r for prev_w, w, r in zip(waypoints, waypoints[1:],
                                                              rotations[1:])
                                    if not np.allclose(prev_w, w)]
    turns = np.mod(np.diff(at_waypoint), 2 * math.pi)
    assert len(turns) == len(steps)  # one turn per gradient step
    assert np.all((turns >= 0) & (turns < math.radians(45)))
    assert len(set(np.round(turns, 12))) == len(turns)  # drawn afresh each step
    assert s.spiral_index == 0  # the spiral never started


def test_gradient_turns_are_uniform_below_45_degrees():
    slope = np.array([1.0, 0.0])
    s = make(7, seed=5)
    rotations = []

    def record(d):
        rotations.append(s.rotation_rad)
        return s.waypoints >= 150

    Driver(s, field=lambda xy: 1.0 + 0.01 * xy @ slope).run(s.start(0.0), until=record)
    distinct = [rotations[0]] + [b for a, b in zip(rotations, rotations[1:]) if a != b]
    turns_deg = np.degrees(np.mod(np.diff(distinct), 2 * math.pi))
    assert len(turns_deg) >= 100
    assert stats.kstest(turns_deg, stats.uniform(0, 45).cdf).pvalue > 1e-3
    # The same test rejects turns up to 90 degrees, or fixed at the band's middle.
    assert stats.kstest(turns_deg, stats.uniform(0, 90).cdf).pvalue < 1e-3
    assert np.std(turns_deg) > 10.0


@pytest.mark.parametrize("n", [5, 20])
def test_the_gradient_window_holds_the_last_two_waypoints_readings(n):
    # The plume is a plane only at the first waypoint (the assembly point); every later
    # reading is zero. With the spec's window of the last 2 * N_alive readings, the second
    # waypoint still fits the first one's contact and steps up the gradient again; only
    # at the third does the window hold no contact and the spiral start. (A window of N
    # readings would start the spiral at the second waypoint.)
    s = make(n, seed=2)
    calls = []

    def field(xy):
        calls.append(len(xy))
        return 1.0 + 0.01 * xy[:, 0] if len(calls) == 1 else np.zeros(len(xy))

    states = []

    def record(d):
        states.append((s.waypoints, s.spiral_index, s.waypoint_m.copy()))
        return s.waypoints >= 3

    Driver(s, field=field).run(s.start(0.0), until=record)
    assert calls[:3] == [n, n, n]  # one reading per drone per waypoint
    after = {w: (i, xy) for w, i, xy in states}
    index_1, xy_1 = after[1]
    index_2, xy_2 = after[2]
    index_3, xy_3 = after[3]
    assert index_1 == 0 and np.linalg.norm(xy_1 - (2.0, 0.0)) <= 0.1 + 1e-9  # uphill: +x
    assert index_2 == 0 and np.linalg.norm(xy_2 - xy_1) <= 2.0 + 0.1 + 1e-9  # still a step
    assert index_3 == 1  # the window holds no contact any more: the spiral
    assert s.config.contact_threshold > 0


def test_heir_flies_under_the_swarm_while_the_rest_hold():
    s = make(20)
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 2 and s.phase is Phase.MOVING)
    heir = s.formation.heir(2)
    assert heir is not None
    assert d.lose([2]) == []  # taken in, acted on at the waypoint
    # Let the moving swarm arrive (without drone 2).
    goto = d.commands(GoTo)[-1]
    rest = [k for k, x in enumerate(goto.drones) if int(x) != 2]
    for k in rest:
        d.pos[int(goto.drones[k])] = goto.xyz_m[k]
    cmds = s.handle(Arrivals(d.t, goto.drones[rest], goto.xyz_m[rest]))
    assert s.phase is Phase.HEALING
    (leg1,) = cmds
    assert list(leg1.drones) == [heir]
    assert leg1.xyz_m[0, 2] == pytest.approx(10.0 - 3.0)  # down by r_min
    np.testing.assert_allclose(leg1.xyz_m[0, :2], d.pos[heir][:2])  # straight down first
    (leg2,) = s.handle(Arrivals(d.t, np.array([heir]), leg1.xyz_m))
    assert leg2.xyz_m[0, 2] == pytest.approx(7.0)
    (leg3,) = s.handle(Arrivals(d.t, np.array([heir]), leg2.xyz_m))
    np.testing.assert_allclose(leg3.xyz_m[0, :2], leg2.xyz_m[0, :2])
    assert leg3.xyz_m[0, 2] == pytest.approx(10.0)
    # The heir's target is drone 2's old slot at the *current* waypoint.
    slot = s.formation.slot_of(heir)
    assert slot == 2
    lay = s.formation.layout
    c, sn = math.cos(s.rotation_rad), math.sin(s.rotation_rad)
    off = np.array([c * lay.x_m[slot] - sn * lay.y_m[slot], sn * lay.x_m[slot] + c * lay.y_m[slot]])
    np.testing.assert_allclose(leg3.xyz_m[0, :2], s.waypoint_m + off)
    nxt = s.handle(Arrivals(d.t, np.array([heir]), leg3.xyz_m))
    # Then the rebalance move (one drone), still under the swarm; nobody else moves.
    assert all(isinstance(c, GoTo) and len(c.drones) == 1 for c in nxt)
    assert s.heals == 1


def test_simultaneous_loss_of_a_node_and_its_heir_still_heals():
    s = make(20)
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 1 and s.phase is Phase.MOVING)
    root_heir = s.formation.heir(0)
    d.lose([0, root_heir])
    goto = d.commands(GoTo)[-1]
    alive = [int(x) for x in goto.drones if int(x) not in (0, root_heir)]
    idx = [list(goto.drones).index(x) for x in alive]
    d.run(s.handle(Arrivals(d.t, np.array(alive), goto.xyz_m[idx])),
          until=lambda d: s.phase is Phase.MOVING)
    new_root = s.formation.root
    assert new_root not in (0, root_heir) and new_root is not None
    assert len(s.formation) == 18 and s.formation.is_balanced()
    assert s.heal_episodes == 1


def test_freeze_stops_the_swarm_at_the_first_loss():
    s = make(10, healing="freeze")
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 2)
    cmds = d.lose([4])
    assert len(cmds) == 1 and isinstance(cmds[0], Hold)
    assert sorted(cmds[0].drones) == [x for x in range(10) if x != 4]
    assert s.phase is Phase.FROZEN
    assert s.handle(Arrivals(d.t, np.arange(4), np.zeros((4, 3)))) == []
    assert d.lose([5]) == []


def test_no_healing_drops_the_subtree_of_a_lost_node():
    s = make(20, healing="none")
    d = Driver(s)
    pending = d.run(s.start(0.0), until=lambda d: s.waypoints >= 2)
    subtree = s.formation.subtree(1)
    cmds = d.lose([1])
    (hold,) = [c for c in cmds if isinstance(c, Hold)]
    assert sorted(hold.drones) == sorted(x for x in subtree if x != 1)
    assert set(subtree).isdisjoint(s.tree_drones)
    mark = len(d.log)
    d.run(pending + cmds, until=lambda d: s.waypoints >= 5)
    later = [c for c in d.log[mark + 1:] if isinstance(c, GoTo)]
    assert len(later) >= 2
    assert all(set(map(int, c.drones)).isdisjoint(subtree) for c in later[1:])
    cmds = d.lose([0])  # the root: everybody is cut off
    assert isinstance(cmds[-1], MissionDone) and cmds[-1].reason == "no active drones"


def test_all_lost_ends_the_mission():
    s = make(3)
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 1)
    (done,) = d.lose([0, 1, 2])
    assert isinstance(done, MissionDone) and done.reason == "all lost"
    assert s.phase is Phase.DONE and s.handle(Arrivals(9.0, np.array([0]), np.zeros((1, 3)))) == []


def test_a_returning_drone_rejoins_at_the_first_empty_slot():
    s = make(20)
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 2 and s.phase is Phase.MOVING)
    d.lose([19])  # a leaf of the last level
    goto = d.commands(GoTo)[-1]
    alive = [int(x) for x in goto.drones if int(x) != 19]
    idx = [list(goto.drones).index(x) for x in alive]
    d.run(s.handle(Arrivals(d.t, np.array(alive), goto.xyz_m[idx])),
          until=lambda d: s.phase is Phase.MOVING)
    assert 19 not in s.formation
    d.dead.discard(19)
    assert s.handle(Returns(d.t, np.array([19]), np.array([[40.0, 0.0, 10.0]]))) == []
    goto = d.commands(GoTo)[-1]
    d.run(s.handle(Arrivals(d.t, goto.drones, goto.xyz_m)),
          until=lambda d: s.phase is Phase.SAMPLING)
    assert 19 in s.formation and s.formation.slot_of(19) == 19


def test_returning_drones_are_sent_home_when_asked():
    s = make(5, returning="home")
    d = Driver(s)
    d.run(s.start(0.0), until=lambda d: s.waypoints >= 1)
    d.lose([4])
    (land,) = s.handle(Returns(d.t, np.array([4]), np.array([[1.0, 2.0, 10.0]])))
    assert isinstance(land, Land) and land.home and list(land.drones) == [4]


def test_stalled_readings_end_a_real_flight_with_the_best_estimate():
    peak = np.array([30.0, 0.0])

    def bump(xy):  # ppm: background 420 plus a bump, flat far away
        return 420.0 + 80.0 * np.exp(-((xy - peak) ** 2).sum(axis=1) / 200.0)

    s = make(10, contact_threshold=425.0, stall_waypoints=6, stall_margin=1.0)
    d = Driver(s, field=bump)
    rest = d.run(s.start(0.0), until=lambda d: s.phase is Phase.DONE)
    assert s.done is not None and s.done.reason == "converged"
    assert np.hypot(*(np.array(s.done.best_xy_m) - peak)) < 5.0
    assert any(isinstance(c, Land) and c.home for c in d.log + rest)


def test_same_seed_same_commands():
    def trace(seed):
        s = make(12, seed=seed)
        d = Driver(s, field=lambda xy: np.maximum(0, 1 - np.hypot(xy[:, 0] - 20, xy[:, 1]) / 40))
        d.run(s.start(0.0), until=lambda d: s.waypoints >= 30)
        return np.concatenate([c.xyz_m.ravel() for c in d.commands(GoTo)])

    np.testing.assert_array_equal(trace(5), trace(5))
    assert not np.array_equal(trace(5), trace(6))


class SplitReadingsDriver(Driver):
    """Answers a Sample with one Readings batch per drone, last drone first, as a radio and
    the ground station's steps may split and reorder a waypoint's readings."""

    def run(self, commands, *, until=None):
        queue = list(commands)
        while queue:
            cmd = queue.pop(0)
            if not isinstance(cmd, Sample):
                queue = super().run([cmd], max_steps=1) + queue  # that one command
            else:
                self.log.append(cmd)
                self.t += 1.0
                for d in reversed([int(d) for d in cmd.drones if int(d) not in self.dead]):
                    xy = self.pos[d][None, :2]
                    queue.extend(self.survey.handle(Readings(self.t, np.array([d]), xy, self.field(xy))))
            if until is not None and until(self):
                return queue
        return queue


def test_how_a_waypoints_readings_are_split_and_ordered_does_not_change_the_survey():
    # After a loss the window shrinks to 2 * N_alive readings and drops the oldest; which
    # readings of a waypoint are "oldest" must not depend on the order they came in.
    def field(xy):
        return 1.0 + 0.05 * xy[:, 0] + 0.01 * xy[:, 1] ** 2

    def trace(driver_type):
        s = make(10, seed=3)
        d = driver_type(s, field=field)
        queue = d.run(s.start(0.0), until=lambda d: s.waypoints >= 3 and s.phase is Phase.MOVING)
        queue += d.lose([1])
        d.run(queue, until=lambda d: s.waypoints >= 10)
        assert s.heal_episodes == 1
        return np.concatenate([c.xyz_m.ravel() for c in d.commands(GoTo)])

    np.testing.assert_array_equal(trace(Driver), trace(SplitReadingsDriver))


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError):
        LocusConfig(healing="sometimes")
    with pytest.raises(ValueError):
        LocusConfig(descent_m=12.0)
    with pytest.raises(ValueError):
        LocusSurvey(LocusConfig(), np.random.default_rng(0), [1, 1, 2])
