"""The mission runner in virtual time: what it says at the end, kill, retries on a lossy radio,
the GCS failsafe it sets. A fake fleet (tests/support/vtime.py), no sockets, no wall clock."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from support.vtime import ORIGIN, FakeFleet, run_virtual

from gcs.fleet import CommandResult
from gcs.record import FlightRecord
from gcs.runner import (
    MissionRunner,
    PreflightSettings,
    RetryPolicy,
    RunnerSettings,
    fs_gcs_timeout,
    preflight,
    preflight_params,
)
from missions.protocol import (
    Arrivals,
    GoTo,
    Land,
    Losses,
    MissionDone,
    Readings,
    Returns,
    Sample,
    StrategyStatus,
    TakeOff,
    ids,
)

pytestmark = pytest.mark.unit


class Walk:
    """A stand-in strategy: every drone takes off, then flies ``waypoints`` hops east,
    sampling after each; "converged" once every live drone has done them (or never)."""

    independent_drones = True

    def __init__(self, drones, *, waypoints: int = 4, converge: bool = True, alt_m: float = 10.0):
        self.drones = [int(d) for d in drones]
        self.alive = set(self.drones)
        self.done_wp = dict.fromkeys(self.drones, 0)
        self.waypoints, self.converge, self.alt_m = waypoints, converge, alt_m
        self.best = (-np.inf, None)
        self.finished = False

    def start(self, t_s):
        return [TakeOff(ids(self.drones), self.alt_m)]

    def status(self):
        value, xy = self.best
        return StrategyStatus(phase="done" if self.finished else "walking", independent_drones=True,
                              best_value=value if xy is not None else None, best_xy_m=xy,
                              waypoints=sum(self.done_wp.values()))

    def handle(self, obs):
        if self.finished:
            return []
        if isinstance(obs, Arrivals):
            return [Sample(obs.drones)]
        if isinstance(obs, Readings):
            out = []
            for d, xy, value in zip(obs.drones.tolist(), obs.xy_m, obs.values):
                if value > self.best[0]:
                    self.best = (float(value), (float(xy[0]), float(xy[1])))
                self.done_wp[d] += 1
                out.append(GoTo(ids([d]), np.array([[5.0 * self.done_wp[d], 2.0 * d, self.alt_m]])))
            if self.converge and all(self.done_wp[d] >= self.waypoints for d in self.alive):
                self.finished = True
                return [Land(ids(sorted(self.alive)), home=True),
                        MissionDone("converged", self.best[1], self.best[0])]
            return out
        if isinstance(obs, Losses):
            self.alive -= set(obs.drones.tolist())
            if not self.alive:
                self.finished = True
                return [MissionDone("all lost", self.best[1], self.best[0])]
            return []
        if isinstance(obs, Returns):
            self.alive |= set(obs.drones.tolist())
            return []
        raise TypeError(obs)


def make(n=3, *, strategy=None, events=None, **settings):
    fleet = FakeFleet(n)
    sysids = list(fleet.vehicles)
    record = FlightRecord(origin=ORIGIN)
    runner = MissionRunner(fleet, strategy or Walk(sysids), sysids, fleet.frame,
                           RunnerSettings(**{"max_duration_s": 600.0, **settings}), record,
                           on_event=lambda text, **kw: (events if events is not None else []).append(
                               (fleet.clock.now(), text)))
    return fleet, runner


async def fly(fleet, runner, scenario=None):
    fleet.start()
    side = asyncio.ensure_future(scenario()) if scenario is not None else None
    try:
        record = await runner.fly()
    finally:
        fleet.stop()
    if side is not None:
        await side  # a failed scenario fails the test
    return record


async def until(fleet, predicate, timeout_s=300.0):
    assert await fleet.wait_for(predicate, timeout_s), "condition never came (virtual time)"


# --- what the end says ------------------------------------------------------------------------


def test_convergence_with_a_live_swarm_is_found():
    fleet, runner = make(3)
    record = run_virtual(fly(fleet, runner))
    assert record.end_reason == "converged"
    assert (record.outcome, record.outcome_reason) == ("found", "converged with 3 vehicles live")
    assert record.live_at_end == [1, 2, 3]
    assert record.estimate["sysid"] in (1, 2, 3)


def test_the_time_limit_is_not_found_and_says_so():
    fleet, runner = make(3, strategy=Walk([1, 2, 3], converge=False), max_duration_s=60.0)
    record = run_virtual(fly(fleet, runner))
    assert record.end_reason == "time limit"
    assert record.outcome == "not found" and record.outcome_reason.startswith("time limit")
    assert record.duration_s >= 60.0


def test_a_lone_survivor_that_converged_is_not_found():
    fleet, runner = make(3)

    async def scenario():
        await until(fleet, lambda: all(v.alt_rel_m > 9 for v in fleet.vehicles.values()))
        fleet.silence(2)
        fleet.silence(3)

    record = run_virtual(fly(fleet, runner, scenario))
    assert record.end_reason == "converged"
    assert record.live_at_end == [1]
    assert record.outcome == "not found" and record.outcome_reason.startswith("lone survivor")


def test_operator_abort_is_not_found():
    fleet, runner = make(3, strategy=Walk([1, 2, 3], converge=False))

    async def scenario():
        await until(fleet, lambda: runner.record.samples)
        runner.abort("aborted by operator")

    record = run_virtual(fly(fleet, runner, scenario))
    assert record.end_reason == "aborted by operator" and record.outcome == "not found"
    assert all(not v.armed for v in fleet.vehicles.values())  # brought home and landed


# --- kill ------------------------------------------------------------------------------------


def test_kill_disarms_now_nothing_is_switched_to_rtl_after_and_the_deaf_are_named():
    events = []
    fleet, runner = make(3, strategy=Walk([1, 2, 3], converge=False), events=events)
    killed_at = {}
    results = {}

    async def scenario():
        await until(fleet, lambda: len(runner.record.samples) >= 3)
        fleet.drops[(3, "disarm")] = 10**6  # vehicle 3 never hears the kill
        fleet.drops[(2, "mode")] = 10**6  # a mode change of ours to vehicle 2 is under way...
        runner._send_home(2)
        await asyncio.sleep(1.0)
        killed_at["t"] = fleet.clock.now()
        results.update(await runner.kill())
        runner.abort("aborted by operator")  # what a Ctrl-C after the kill does

    record = run_virtual(fly(fleet, runner, scenario))
    t = killed_at["t"]
    assert runner.phase == "killed"
    assert record.end_reason == "killed" and record.outcome == "killed"
    assert record.kill["disarmed"] == [1, 2]
    assert record.kill["not_acknowledged"] == {3: "TIMEOUT"}
    assert results[1] is CommandResult.ACCEPTED and results[3] is CommandResult.TIMEOUT
    after = [x for x in fleet.sent if x[0] > t and x[2] != "disarm"]
    assert after == [], f"sent after the kill: {after}"  # no RTL, no LAND, no retry of the old RTL
    assert not fleet.vehicles[1].armed and not fleet.vehicles[2].armed
    assert any("no acknowledgement from 3 (TIMEOUT)" in text for _, text in events)
    assert any("ignored: the vehicles were killed" in text for _, text in events)


def test_kill_during_take_off_stops_the_take_off():
    fleet, runner = make(2)
    for _ in range(5):
        fleet.drops[(2, "arm")] += 1  # vehicle 2's arm is being retried when the kill comes

    async def scenario():
        await until(fleet, lambda: fleet.names("arm", sysid=2))
        await runner.kill()

    record = run_virtual(fly(fleet, runner, scenario))
    t = record.kill["t_s"] + runner.t0
    assert not fleet.names("arm", after_s=t + 1e-9) and not fleet.names("takeoff", after_s=t + 1e-9)
    assert not any(v.armed for v in fleet.vehicles.values())
    assert record.outcome == "killed"


# --- a lossy radio ---------------------------------------------------------------------------


def test_lost_take_off_commands_are_retried_and_the_vehicle_stays_in():
    events = []
    fleet, runner = make(3, events=events)
    fleet.drops[(2, "mode")] = 2
    fleet.drops[(2, "arm")] = 1
    fleet.drops[(3, "takeoff")] = 1
    record = run_virtual(fly(fleet, runner))
    assert record.losses == []
    assert record.outcome == "found" and record.live_at_end == [1, 2, 3]
    assert len(fleet.names("arm", sysid=2)) == fleet.tries + 1  # one lost Fleet.command, then one ok
    # the retries wait (backoff), they do not hammer: 1 s, then 2 s between GUIDED operations
    guided = [t for t, _, _, m in fleet.names("mode", sysid=2) if m == "GUIDED"][::fleet.tries]
    assert len(guided) == 3
    assert guided[1] - guided[0] >= fleet.timeout_s + 1.0 - 1e-9
    assert guided[2] - guided[1] >= fleet.timeout_s + 2.0 - 1e-9
    assert not any("out of the survey" in text for _, text in events)


def test_a_mode_change_is_given_up_at_its_deadline_not_before():
    fleet, runner = make(1, retry=RetryPolicy(deadline_s=20.0, backoff_s=1.0, max_backoff_s=2.0))
    fleet.drops[(1, "mode")] = 10**6

    async def scenario():
        pass

    record = run_virtual(fly(fleet, runner, scenario))
    guided = [t for t, _, _, m in fleet.names("mode", sysid=1) if m == "GUIDED"]
    assert len(guided) >= 3  # several operation-level tries...
    assert guided[-1] - guided[0] <= 20.0  # ...none started after the deadline
    assert record.losses and record.losses[0][1] == 1


def test_a_refused_take_off_is_reported_once_however_often_the_link_flaps():
    events = []
    fleet, runner = make(3, strategy=Walk([1, 2, 3], waypoints=40), events=events)
    fleet.refuse[(3, "arm")] = CommandResult.FAILED

    async def scenario():
        await until(fleet, lambda: 3 in runner.lost)
        for _ in range(8):  # a lossy radio: STALE, CONNECTED, STALE, ...
            fleet.silence(3)
            await until(fleet, lambda: fleet.vehicles[3].link_state.value == "STALE")
            fleet.speak(3)
            await until(fleet, lambda: fleet.vehicles[3].link_state.value == "CONNECTED")

    record = run_virtual(fly(fleet, runner, scenario))
    about_3 = [text for _, text in events if "vehicle 3" in text]
    assert about_3 == ["vehicle 3: arm refused (FAILED); trying again for up to 120 s",
                       "vehicle 3: take-off failed (arm FAILED, refused for 120 s); out of the survey"]
    assert [s for _, s in record.losses] == [3]


def test_a_vehicle_that_leaves_guided_is_reported_once():
    events = []
    fleet, runner = make(3, strategy=Walk([1, 2, 3], waypoints=8), events=events)

    async def scenario():
        await until(fleet, lambda: len(runner.record.samples) >= 3)
        fleet.vehicles[2].mode = 5  # LOITER: a pilot's switch
        await asyncio.sleep(10.0)
        fleet.vehicles[2].mode = 4  # and back to GUIDED, then LOITER again
        await asyncio.sleep(1.0)
        fleet.vehicles[2].mode = 5

    run_virtual(fly(fleet, runner, scenario))
    about_2 = [text for _, text in events if text.startswith("vehicle 2")]
    assert about_2 == ["vehicle 2 switched to LOITER on its own: out of the survey"]


def test_a_vehicle_lost_while_taking_off_takes_off_again_when_it_returns_and_rejoins():
    events = []
    fleet, runner = make(3, strategy=Walk([1, 2, 3], waypoints=30), events=events)
    fleet.drops[(3, "arm")] = 10**6

    async def scenario():
        await until(fleet, lambda: fleet.names("arm", sysid=3))
        fleet.silence(3)
        await until(fleet, lambda: 3 in runner.lost)
        fleet.drops[(3, "arm")] = 0
        fleet.speak(3)

    record = run_virtual(fly(fleet, runner, scenario))
    assert [s for _, s in record.losses] == [3] and [s for _, s in record.returns] == [3]
    assert any(text == "vehicle 3 is back on the ground: taking off again" for _, text in events)
    assert any(s.sysid == 3 for s in record.samples)
    assert record.outcome == "found" and record.live_at_end == [1, 2, 3]


# --- pre-flight: the GCS failsafe --------------------------------------------------------------


@pytest.mark.parametrize("lost_s, configured_s, expect_s, why", [
    (5.0, 5.0, 7.0, ("FS_GCS_TIMEOUT 7 s: >= LOST after 5 s + 2 s margin "
                    "(raised from preflight.fs_gcs_timeout_s = 5 s)")),
    (5.0, 10.0, 10.0, "FS_GCS_TIMEOUT 10 s: >= LOST after 5 s + 2 s margin (preflight.fs_gcs_timeout_s)"),
    (5.5, 2.0, 8.0, ("FS_GCS_TIMEOUT 8 s: >= LOST after 5.5 s + 2 s margin "
                    "(raised from preflight.fs_gcs_timeout_s = 2 s)")),
    (0.5, 2.0, 3.0, ("FS_GCS_TIMEOUT 3 s: >= LOST after 0.5 s + 2 s margin "
                    "(raised from preflight.fs_gcs_timeout_s = 2 s)")),
])
def test_fs_gcs_timeout_is_never_shorter_than_lost_plus_margin(lost_s, configured_s, expect_s, why):
    value, text = fs_gcs_timeout(PreflightSettings(gcs_lost_s=lost_s, fs_gcs_timeout_s=configured_s))
    assert value == expect_s and value >= lost_s + 2.0
    assert text == why


def test_fs_gcs_timeout_beyond_arducopter_s_range_fails_the_check():
    settings = PreflightSettings(gcs_lost_s=119.0, fs_gcs_timeout_s=5.0)
    value, why = fs_gcs_timeout(settings)
    assert value is None and "above ArduCopter's 120 s" in why and "links.lost_s" in why
    fleet = FakeFleet(1)
    report = run_virtual(preflight(fleet, [1], settings))
    assert report[1]["gcs_failsafe"] == why
    assert "FS_GCS_TIMEOUT" not in fleet.params[1]


def test_preflight_sets_the_raised_timeout_and_retries_lost_parameter_sets():
    fleet = FakeFleet(2)
    fleet.drops[(1, "param FS_GCS_TIMEOUT")] = 2
    fleet.drops[(2, "param RTL_ALT")] = 1
    settings = PreflightSettings(gcs_lost_s=5.0, fs_gcs_timeout_s=5.0)
    report = run_virtual(preflight(fleet, [1, 2], settings))
    assert all(v == "ok" for r in report.values() for v in r.values()), report
    assert fleet.params[1]["FS_GCS_TIMEOUT"] == 7.0 and fleet.params[2]["FS_GCS_TIMEOUT"] == 7.0
    assert fleet.params[2]["RTL_ALT"] == 1700
    assert len(fleet.names("param FS_GCS_TIMEOUT", sysid=1)) == 2 * fleet.tries + 1
    params = preflight_params(settings)["FS_GCS_TIMEOUT"]
    assert params["value_s"] == 7.0 and params["configured_s"] == 5.0 and params["lost_s"] == 5.0


# --- the exit status ------------------------------------------------------------------------


@pytest.mark.parametrize("end_reason, kill, live, status", [
    ("converged", None, [1, 2, 3], 0),
    ("converged", None, [1], 3),
    ("time limit", None, [1, 2, 3], 3),
    ("all lost", None, [], 3),
    ("aborted by operator", None, [1, 2, 3], 3),
    ("killed", {"t_s": 1.0, "disarmed": [1], "not_acknowledged": {}}, [1, 2, 3], 4),
])
def test_exit_status_of_a_flown_survey(end_reason, kill, live, status):
    from gcs.cli.fly import exit_status
    from gcs.record import Co2Sample, judge

    record = FlightRecord(origin=ORIGIN, sysids=[1, 2, 3], end_reason=end_reason, kill=kill, live_at_end=live,
                          first_contact_s=1.0, estimate={"x_m": 0.0, "y_m": 0.0, "co2_ppm": 450.0})
    record.samples.append(Co2Sample(1.0, 1, ORIGIN[0], ORIGIN[1], 10.0, 0.0, 0.0, 450.0, 1000, 1))
    assert exit_status(record) == status
    record.outcome, record.outcome_reason = judge(record)
    assert exit_status(record) == status


def test_a_crashing_task_ends_the_flight_with_its_exception():
    """Take-offs run in the flight's task group: a bug in one is not swallowed (it was,
    by the fire-and-forget tasks before)."""
    fleet, runner = make(3)
    takeoff = fleet.takeoff

    async def broken(sysid, alt_m):
        if sysid == 2:
            raise RuntimeError(f"bug in the take-off of {sysid}")
        return await takeoff(sysid, alt_m)

    fleet.takeoff = broken

    async def main():
        with pytest.raises(RuntimeError, match="bug in the take-off"):
            await fly(fleet, runner)

    run_virtual(main())
