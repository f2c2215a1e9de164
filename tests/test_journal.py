"""The mission journal: records round-trip bit for bit, a rebuilt strategy answers as the
flown one did (and a different one is caught), torn and corrupt files are handled, and the
writer syncs without being asked."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from gcs.journal import (
    JournalError,
    JournalRecorder,
    JournalWriter,
    decisions,
    decode_command,
    decode_observation,
    encode_command,
    encode_observation,
    read_journal,
    replay_into,
    resume_point,
)
from missions.locus.survey import LocusConfig, LocusSurvey
from missions.mobs import MobsConfig, MobsSurvey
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


class JournalledStrategy:
    """A strategy driven through the flight core's journal recorder (as the core does:
    ``observed`` before ``handle``, ``commanded`` after)."""

    def __init__(self, strategy, writer):
        self._strategy = strategy
        self._recorder = JournalRecorder(writer)

    def start(self, t_s):
        self._recorder.start_t_s = t_s
        commands = self._strategy.start(t_s)
        self._recorder.commanded(commands)
        return commands

    def handle(self, obs):
        self._recorder.observed(obs)
        commands = self._strategy.handle(obs)
        self._recorder.commanded(commands)
        return commands

    def __getattr__(self, name):
        return getattr(self._strategy, name)

RNG = np.random.default_rng(7)


def _same(a, b) -> None:
    assert type(a) is type(b)
    for name in a.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
        else:
            assert x == y


def test_every_observation_and_command_round_trips_bit_for_bit():
    xyz = RNG.normal(size=(3, 3)) * 1e3  # values with full 53-bit mantissas
    items = [
        Arrivals(12.345678901234567, np.array([1, 5, 9]), xyz),
        Readings(0.1 + 0.2, np.array([2]), RNG.normal(size=(1, 2)), np.array([417.123456789])),
        Losses(99.0, np.array([3, 4])),
        Returns(100.5, np.array([3]), xyz[:1]),
        Arrivals(1.0, np.array([], dtype=np.int64), np.zeros((0, 3))),
    ]
    for obs in items:
        back = decode_observation(json.loads(json.dumps(encode_observation(obs))))
        _same(obs, back)
    cmds = [
        TakeOff(np.array([1, 2]), 15.0),
        GoTo(np.array([1, 2, 3]), xyz, formation=True),
        Sample(np.array([7])),
        Hold(np.array([1])),
        Land(np.array([1, 2]), home=True),
        MissionDone("converged", (1.5, -2.25), 612.5, {"note": [1, 2]}),
        MissionDone("all lost", None, None),
    ]
    for cmd in cmds:
        back = decode_command(json.loads(json.dumps(encode_command(cmd))))
        _same(cmd, back)
    # a non-finite best value is written as a string JSON can hold, and comes back
    inf = decode_command(json.loads(json.dumps(encode_command(MissionDone("x", None, -np.inf)))))
    assert inf.best_value == -np.inf


def _plume(xy: np.ndarray) -> np.ndarray:
    d = xy - np.array([60.0, 40.0])
    return 400.0 + 300.0 * np.exp(-(d**2).sum(axis=1) / (2 * 25.0**2))


def _fly(strategy, *, losses_at=(), steps=400):
    """An ideal driver: drones teleport to their targets, readings come from _plume, the
    listed (step, drone) losses happen on the way. Returns the commands, in order."""
    roster = strategy.drones if hasattr(strategy, "drones") else strategy.vehicle_ids
    pos = {int(d): np.zeros(3) for d in roster}
    dead: set[int] = set()
    t = 0.0
    queue = list(strategy.start(t))
    seen = list(queue)
    losses = dict(losses_at)
    for step in range(steps):
        if step in losses:
            dead.add(losses[step])
            new = strategy.handle(Losses(t, np.array([losses[step]])))
            queue += new
            seen += new
        if not queue:
            break
        cmd = queue.pop(0)
        t += 1.0
        new = []
        if isinstance(cmd, (GoTo, TakeOff)):
            drones = [int(d) for d in cmd.drones if int(d) not in dead]
            for k, d in enumerate(cmd.drones):
                if int(d) in dead:
                    continue
                if isinstance(cmd, GoTo):
                    pos[int(d)] = np.asarray(cmd.xyz_m[k], float)
                else:
                    pos[int(d)][2] = cmd.alt_m
            if drones:
                new = strategy.handle(Arrivals(t, np.array(drones), np.array([pos[d] for d in drones])))
        elif isinstance(cmd, Sample):
            drones = [int(d) for d in cmd.drones if int(d) not in dead]
            if drones:
                xy = np.array([pos[d][:2] for d in drones])
                new = strategy.handle(Readings(t, np.array(drones), xy, _plume(xy)))
        queue += new
        seen += new
    return seen


def _locus(seed=3, **kw):
    kw.setdefault("stall_waypoints", 8)  # as in real flights: the survey ends on its own
    return LocusSurvey(LocusConfig(**kw), np.random.default_rng(seed), [2, 4, 6, 8, 10, 12, 14])


def test_a_rebuilt_locus_survey_answers_as_the_flown_one_did(tmp_path):
    path = tmp_path / "journal.jsonl"
    flown = _locus()
    with JournalWriter(path, {"strategy": "locus", "seed": 3, "roster": [2, 4, 6, 8, 10, 12, 14]}) as w:
        cmds = _fly(JournalledStrategy(flown, w), losses_at=[(60, 2), (150, 8)])
    assert any(isinstance(c, GoTo) for c in cmds) and flown.heals >= 1
    data = read_journal(path)
    assert data.header["strategy"] == "locus" and data.header["roster"][0] == 2
    assert data.entries[0].kind == "start" and len(data.entries) > 50 and not data.torn
    # the recorded commands are the commands the driver got
    assert [encode_command(c) for c in data.commands()] == [encode_command(c) for c in cmds]
    rebuilt = _locus()
    assert replay_into(rebuilt, data) == len(data.entries)
    assert rebuilt.phase == flown.phase and rebuilt.heals == flown.heals
    assert rebuilt.waypoints == flown.waypoints and rebuilt.best_value == flown.best_value
    assert list(rebuilt.tree_drones) == list(flown.tree_drones)
    np.testing.assert_array_equal(rebuilt.waypoint_m, flown.waypoint_m)


def test_a_strategy_that_answers_differently_is_caught(tmp_path):
    path = tmp_path / "journal.jsonl"
    with JournalWriter(path, {"strategy": "locus"}) as w:
        _fly(JournalledStrategy(_locus(), w), losses_at=[(60, 2)])
    data = read_journal(path)
    with pytest.raises(JournalError, match=r"entry \d+ .* does not replay"):
        replay_into(_locus(r_max_m=LocusConfig().r_max_m * 1.5), data)
    # without the check the same journal still feeds (the caller chose not to verify)
    assert replay_into(_locus(r_max_m=LocusConfig().r_max_m * 1.5), data, verify=False) == len(data.entries)


def test_mobs_is_journalled_too(tmp_path):
    path = tmp_path / "journal.jsonl"
    def make():
        return MobsSurvey(MobsConfig(), np.random.default_rng(11), [1, 2, 3])
    with JournalWriter(path, {"strategy": "mobs"}) as w:
        _fly(JournalledStrategy(make(), w), steps=200)
    data = read_journal(path)
    assert replay_into(make(), data) == len(data.entries) > 10


def test_a_torn_last_line_is_ignored_and_a_resumed_writer_continues(tmp_path):
    path = tmp_path / "journal.jsonl"
    with JournalWriter(path, {"strategy": "locus"}) as w:
        _fly(JournalledStrategy(_locus(), w), steps=40)
    whole = read_journal(path)
    with open(path, "ab") as f:
        f.write(b'{"k":"obs","n":999,"obs":{"type":"Arri')  # killed mid-write
    torn = read_journal(path)
    assert torn.torn and len(torn.entries) == len(whole.entries)
    with JournalWriter(path) as w:  # resume: appends after a newline, numbering continues
        w.note(50.0, "ground station restarted")
        w.observed(Losses(51.0, np.array([4])), [Hold(np.array([6]))])
    again = read_journal(path)
    assert not again.torn and again.notes[-1]["what"] == "ground station restarted"
    assert again.entries[-1].n == whole.next_n and again.last_t_s == 51.0


def test_bad_journals_are_one_clear_error(tmp_path):
    with pytest.raises(JournalError, match="no journal at"):
        read_journal(tmp_path / "missing.jsonl")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(JournalError, match="never started"):
        read_journal(empty)
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"k":"header","version":1}\nnot json\n{"k":"end","t_s":1,"reason":"x"}\n')
    with pytest.raises(JournalError, match=r"bad.jsonl:2: not a journal record"):
        read_journal(bad)
    future = tmp_path / "future.jsonl"
    future.write_text('{"k":"header","version":99}\n')
    with pytest.raises(JournalError, match="version 99"):
        read_journal(future)
    headless = tmp_path / "headless.jsonl"
    headless.write_text('{"k":"end","t_s":1,"reason":"x"}\n')
    with pytest.raises(JournalError, match="not a journal header"):
        read_journal(headless)
    # a new journal never overwrites one that exists
    with pytest.raises(JournalError, match="exists already"):
        JournalWriter(bad, {"strategy": "locus"})
    assert bad.read_text().startswith('{"k":"header"')


def test_the_writer_fsyncs_pending_records_by_itself(tmp_path, monkeypatch):
    synced = threading.Event()
    import gcs.journal as journal

    real = journal.os.fsync

    def spy(fd):
        real(fd)
        synced.set()

    monkeypatch.setattr(journal.os, "fsync", spy)
    w = JournalWriter(tmp_path / "j.jsonl", {"strategy": "locus"}, fsync_every_s=0.05)
    try:
        synced.clear()
        w.note(1.0, "something")
        assert synced.wait(30), "a pending record was never fsynced"
        # written and flushed at once: another reader sees it before any sync
        assert read_journal(tmp_path / "j.jsonl").notes[0]["what"] == "something"
    finally:
        w.close()
    w.close()  # idempotent
    with pytest.raises(JournalError, match="closed"):
        w.note(2.0, "late")


class _Driver:
    """The ideal driver of _fly, as an object that can stop and carry on with another
    strategy (the rebuilt one) and another queue (the resume point's outstanding commands)."""

    def __init__(self, strategy):
        roster = strategy.drones if hasattr(strategy, "drones") else strategy.vehicle_ids
        self.pos = {int(d): np.zeros(3) for d in roster}
        self.t = 0.0
        self.strategy = strategy
        self.queue = list(strategy.start(self.t))
        self.done = None

    def steps(self, n):
        for _ in range(n):
            if not self.queue:
                return
            cmd = self.queue.pop(0)
            self.t += 1.0
            if isinstance(cmd, MissionDone):
                self.done = cmd
            elif isinstance(cmd, (GoTo, TakeOff)):
                drones = [int(d) for d in cmd.drones]
                for k, d in enumerate(drones):
                    if isinstance(cmd, GoTo):
                        self.pos[d] = np.asarray(cmd.xyz_m[k], float)
                    else:
                        self.pos[d][2] = cmd.alt_m
                self.queue += self.strategy.handle(
                    Arrivals(self.t, np.array(drones), np.array([self.pos[d] for d in drones])))
            elif isinstance(cmd, Sample):
                xy = np.array([self.pos[int(d)][:2] for d in cmd.drones])
                self.queue += self.strategy.handle(Readings(self.t, cmd.drones.copy(), xy, _plume(xy)))


@pytest.mark.parametrize("cut", [3, 20, 45, 70])
def test_a_mission_resumed_from_its_journal_ends_as_the_uninterrupted_one(tmp_path, cut):
    whole = _Driver(_locus())
    whole.steps(5000)
    assert whole.done is not None and whole.done.reason == "converged"

    path = tmp_path / "journal.jsonl"
    w = JournalWriter(path, {"strategy": "locus"})
    first = _Driver(JournalledStrategy(_locus(), w))
    first.steps(cut)  # ... and the ground station is killed here
    waiting = {(type(c).__name__, int(d)) for c in first.queue
               if isinstance(c, (GoTo, TakeOff, Sample)) for d in c.drones}
    w.close()

    data = read_journal(path)
    rebuilt = _locus()
    replay_into(rebuilt, data)
    point = resume_point(data)
    assert not point.ended and point.done is None and point.lost == set()
    assert point.t_s == pytest.approx(first.t) or cut < 5
    got = {(type(c).__name__, int(d)) for c in point.outstanding for d in c.drones}
    assert got == waiting  # exactly what the strategy was still waiting for
    second = _Driver.__new__(_Driver)
    second.pos, second.t, second.strategy, second.done = first.pos, first.t, rebuilt, None
    second.queue = list(point.outstanding)
    second.steps(5000)
    assert second.done is not None and second.done.reason == whole.done.reason
    assert second.done.best_xy_m == whole.done.best_xy_m
    assert rebuilt.waypoints == whole.strategy.waypoints


def test_the_resume_point_knows_losses_returns_and_the_end(tmp_path):
    path = tmp_path / "journal.jsonl"
    with JournalWriter(path, {"strategy": "locus"}) as w:
        s = JournalledStrategy(_locus(), w)
        _fly(s, losses_at=[(30, 4), (35, 6)], steps=60)
        s.handle(Returns(70.0, np.array([6]), np.array([[0.0, 0.0, 10.0]])))
    point = resume_point(read_journal(path))
    assert point.lost == {4} and not point.ended
    assert all(4 not in c.drones for c in point.outstanding)
    with JournalWriter(path) as w:
        w.ended(80.0, "converged")
    assert resume_point(read_journal(path)).ended


def test_the_decisions_are_the_strategys_own_even_for_simultaneous_losses(tmp_path):
    """Two drones lost at once: the journal says which heir went where (the guided-target
    heuristic of other software's logs got this wrong)."""
    path = tmp_path / "journal.jsonl"
    flown = _locus()
    reported = []
    with JournalWriter(path, {"strategy": "locus"}) as w:
        js = JournalledStrategy(flown, w)
        real = js.handle

        def spy(obs):
            cmds = real(obs)
            st = flown.status()
            if st.moves > len(reported):
                reported.append(st.last_move)
            return cmds

        js.handle = spy  # the driver's view: each move as it starts
        _Driver(js).steps(30)
        spy(Losses(31.0, np.array([2, 8])))  # the root and another, in one batch
        d = _Driver.__new__(_Driver)
        d.pos = {int(v): np.array([0.0, 0.0, 10.0]) for v in flown.vehicle_ids}
        d.t, d.strategy, d.done = 31.0, js, None
        d.queue = list(resume_point(read_journal(path)).outstanding)
        d.steps(200)
    got = decisions(_locus(), read_journal(path))
    assert [(m["sysid"], m["reason"], m["to_slot"]) for m in got["moves"]] == \
        [(m.drone, m.reason, m.to_slot) for m in reported]
    assert got["moves"] and all(m["loss"] is not None for m in got["moves"])
    assert {x["sysid"] for x in got["losses"]} == {2, 8}
    assert got["heals"] and got["heals"][0]["lost"] == [2, 8]
    assert got["heals"][0]["end_s"] is not None and got["heals"][0]["moves"]
    assert flown.status().heals == sum(1 for m in got["moves"] if m["reason"] == "heir")
