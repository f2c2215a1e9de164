"""The batch simulator: event-driven runs against the per-tick reference, reproducibility,
and whole trials."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from mavlink_sim.batch import BatchSim, run_trials
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec
from mavlink_sim.failures import TICK_S, FailureModel
from mavlink_sim.plume import NormalisedPlume
from missions.locus.survey import LocusConfig, LocusSurvey

NO_SUCCESS = SimConfig(success_radius_m=0.0, max_ticks=3_000)  # longer runs are censored


def fly(source_xy, p_f, p_p, seed, *, per_tick, n=5, healing="heal"):
    """One LoCUS swarm; returns (tick of the first loss, tick the last drone was lost)."""
    sim = BatchSim(NO_SUCCESS, per_tick=per_tick)
    rng = np.random.default_rng(seed)
    trial = sim.add_trial(NormalisedPlume(source_xy), n, FailureModel(p_f, p_p), rng)
    survey = LocusSurvey(LocusConfig(healing=healing), np.random.default_rng(seed + 1),
                         np.arange(n))
    sim.attach(survey, [trial])
    first = []
    original = sim._fail

    def spy(lanes, tick):
        first.append(tick)
        original(lanes, tick)

    sim._fail = spy
    sim.run()
    return (first[0] if first else math.inf), trial.end_tick, trial.end_reason


def sample(n_trials, source_xy, p_f, p_p, *, per_tick, healing="heal"):
    out = np.array([fly(source_xy, p_f, p_p, 1000 * k + 7, per_tick=per_tick,
                        healing=healing)[:2] for k in range(n_trials)], dtype=float)
    return out[:, 0], out[:, 1]


@pytest.mark.statistical
def test_generic_failures_match_the_per_tick_reference():
    far = (5000.0, 0.0)  # no plume anywhere near: pure generic failures
    first_e, end_e = sample(150, far, 4e-3, 0.0, per_tick=False)
    first_t, end_t = sample(150, far, 4e-3, 0.0, per_tick=True)
    assert np.median(end_t) < NO_SUCCESS.max_ticks
    assert stats.ks_2samp(first_e, first_t).pvalue > 1e-3
    assert stats.ks_2samp(end_e, end_t).pvalue > 1e-3
    # The same test rejects a model that fails twice as often.
    _, end_2 = sample(150, far, 8e-3, 0.0, per_tick=False)
    assert stats.ks_2samp(end_2, end_t).pvalue < 1e-4


@pytest.mark.statistical
def test_in_plume_failures_match_the_per_tick_reference():
    # The source lies 6 m upwind of the take-off point: the swarm assembles inside the
    # plume and climbs its gradient, so readings change from tick to tick while it flies.
    near = (-6.0, 0.0)
    first_e, end_e = sample(120, near, 0.0, 0.03, per_tick=False)
    first_t, end_t = sample(120, near, 0.0, 0.03, per_tick=True)
    assert np.median(end_t) < NO_SUCCESS.max_ticks
    assert stats.ks_2samp(first_e, first_t).pvalue > 1e-3
    assert stats.ks_2samp(end_e, end_t).pvalue > 1e-3
    # The authors' double draw (about twice the in-plume rate) is rejected.
    _, end_2 = sample(120, near, 0.0, 0.06, per_tick=False)
    assert stats.ks_2samp(end_2, end_t).pvalue < 1e-4


@pytest.mark.statistical
def test_a_hovering_frozen_swarm_matches_the_reference():
    near = (-6.0, 0.0)
    _, end_e = sample(120, near, 0.0, 0.01, per_tick=False, healing="freeze")
    _, end_t = sample(120, near, 0.0, 0.01, per_tick=True, healing="freeze")
    assert stats.ks_2samp(end_e, end_t).pvalue > 1e-3


def locus(trial, **kw):
    base = dict(experiment="t", point=0, trial=trial, seed=11, algorithm="locus",
                healing="heal", n_drones=10, plume="smooth")
    base.update(kw)
    return TrialSpec(**base)


@pytest.mark.unit
def test_trials_are_reproducible_and_independent_of_their_chunk():
    cfg = SimConfig()
    specs = [locus(0), locus(1, p_f=1e-4), locus(2, plume="perturbed")]
    together = run_trials(specs, cfg)
    alone = [run_trials([s], cfg)[0] for s in specs]
    assert together == alone
    assert run_trials(specs[::-1], cfg) == together[::-1]


@pytest.mark.unit
def test_the_same_trial_index_meets_the_same_plume_at_every_point():
    cfg = SimConfig()
    a = run_trials([locus(3, point=0)], cfg)[0]
    b = run_trials([locus(3, point=7, n_drones=5)], cfg)[0]
    c = run_trials([locus(4, point=0)], cfg)[0]
    assert (a.source_x_m, a.source_y_m) == (b.source_x_m, b.source_y_m)
    assert (a.source_x_m, a.source_y_m) != (c.source_x_m, c.source_y_m)
    assert math.hypot(a.source_x_m, a.source_y_m) <= 100.0


@pytest.mark.unit
def test_a_locus_swarm_finds_the_maximum_of_the_smooth_plume():
    cfg = SimConfig()
    records = run_trials([locus(k, n_drones=20) for k in range(5)], cfg)
    for r in records:
        assert r.found and r.end_reason == "found"
        # A pass may come before any contact (a fly-through: no contact time); else the
        # contact came first. Flown on, a reading within 1 m comes at or after the pass.
        assert math.isnan(r.t_contact_s) or 0 <= r.t_contact_s <= r.t_max_flux_s < 3600
        assert r.found_reading and r.t_max_flux_s <= r.t_reading_s
        assert 0 <= r.t_contact_reading_s <= r.t_reading_s
        assert r.drones_lost == 0 and r.heals == 0
        # Every drone flew at least from the take-off point out to the plume.
        assert r.distance_m > 20 * (math.hypot(r.source_x_m, r.source_y_m) - 30)
        assert r.t_max_flux_s % TICK_S == 0


@pytest.mark.unit
def test_losses_end_a_trial_and_are_counted():
    cfg = SimConfig(max_ticks=200_000)
    (r,) = run_trials([locus(0, p_f=5e-2)], cfg)
    assert not r.found and r.end_reason == "all lost" and r.drones_lost == 10
    (r,) = run_trials([locus(0, p_f=2e-4, n_drones=20)], cfg)
    assert r.heals >= 1 and r.healing_s > 0


@pytest.mark.unit
def test_time_limit():
    cfg = SimConfig(max_ticks=160)  # 10 s: not even the assembly finishes
    (r,) = run_trials([locus(0)], cfg)
    assert r.end_reason == "time limit" and not r.found and math.isnan(r.t_max_flux_s)


@pytest.mark.unit
def test_unknown_algorithm_is_refused():
    with pytest.raises(ValueError, match="algorithm"):
        run_trials([locus(0, algorithm="ants")], SimConfig())


def mobs(trial, **kw):
    return locus(trial, algorithm="mobs", healing="-", **kw)


@pytest.mark.statistical
def test_mobs_trials_do_not_depend_on_the_trials_sharing_their_simulator():
    cfg = SimConfig()
    specs = [mobs(k, n_drones=5, plume="perturbed") for k in range(6)]
    together = run_trials(specs, cfg)
    alone = [run_trials([s], cfg)[0] for s in specs]
    for a, b in zip(together, alone):
        # Everything but the distance, which may count one extra hop per drone in a batch.
        assert a.found == b.found and a.end_reason == b.end_reason
        assert a.t_max_flux_s == b.t_max_flux_s
        assert (a.t_contact_s == b.t_contact_s) or (math.isnan(a.t_contact_s)
                                                     and math.isnan(b.t_contact_s))
        assert abs(a.distance_m - b.distance_m) <= 5 * 2.0
    assert sum(r.found for r in together) >= 4


def fly_mobs(p_f, seed, *, per_tick, n=5):
    sim = BatchSim(NO_SUCCESS, per_tick=per_tick)
    trial = sim.add_trial(NormalisedPlume((5000.0, 0.0)), n, FailureModel(p_f, 0.0),
                          np.random.default_rng(seed))
    from missions.mobs import MobsConfig, MobsSurvey

    sim.attach(MobsSurvey(MobsConfig(), np.random.default_rng(seed + 1), np.arange(n)), [trial])
    sim.run()
    return trial.end_tick


@pytest.mark.statistical
def test_mobs_generic_failures_match_the_per_tick_reference():
    events = [fly_mobs(3e-3, 100 * k + 1, per_tick=False) for k in range(150)]
    ticks = [fly_mobs(3e-3, 100 * k + 1, per_tick=True) for k in range(150)]
    assert stats.ks_2samp(events, ticks).pvalue > 1e-3


PASS_COLUMNS = [n for n in TrialRecord.field_names()
                if n not in ("found_reading", "t_reading_s", "t_contact_reading_s")]


def same_value(a, b):
    return (isinstance(a, float) and math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.unit
def test_a_fly_through_passes_before_any_contact_and_flies_on_to_a_reading():
    # Trial 6: the swarm's spiral hop crosses the maximum before any reading touched the
    # plume; flown on, it meets the plume, follows the gradient and reads within 1 m.
    (r,) = run_trials([TrialSpec("exp1", 0, 6, 0, "locus", "heal", 5, "smooth")], SimConfig())
    assert r.found and math.isnan(r.t_contact_s)  # the pass is a fly-through
    assert r.found_reading
    assert r.t_max_flux_s < r.t_contact_reading_s <= r.t_reading_s
    (old,) = run_trials([TrialSpec("exp1", 0, 6, 0, "locus", "heal", 5, "smooth")], SimConfig(),
                        until_reading=False)
    assert old.found_reading is None and math.isnan(old.t_reading_s)  # not flown on: unknown


@pytest.mark.unit
def test_flying_on_to_a_reading_leaves_every_pass_column_as_it_was():
    specs = ([locus(k, n_drones=5) for k in range(6)]
             + [locus(k, n_drones=20, p_p=3e-2) for k in range(3)]
             + [locus(k, n_drones=20, p_f=1e-4, healing="freeze") for k in range(2)]
             + [mobs(k, n_drones=5, plume="perturbed") for k in range(4)]
             + [mobs(k, n_drones=20, p_p=2e-2, point=1) for k in range(3)])
    cfg = SimConfig(max_ticks=40_000)  # 42 min: swarms lost in the plume spiral no longer
    ended = run_trials(specs, cfg, until_reading=False)
    flown_on = run_trials(specs, cfg)
    for a, b in zip(ended, flown_on):
        assert all(same_value(getattr(a, n), getattr(b, n)) for n in PASS_COLUMNS), a.key
        assert b.found_reading is not None
        if b.found_reading:  # a reading within 1 m means a drone was there: a pass
            assert b.found and b.t_max_flux_s <= b.t_reading_s
        else:
            assert math.isnan(b.t_reading_s)
        if not b.found:  # never passed: both definitions end together
            assert not b.found_reading and same_value(b.t_contact_reading_s, b.t_contact_s)
    assert sum(r.found for r in flown_on) > sum(bool(r.found_reading) for r in flown_on) >= 10


READING_COLUMNS = ("found_reading", "t_reading_s", "t_contact_reading_s")


@pytest.mark.unit
def test_mobs_trials_flown_on_in_their_shared_simulator_leave_the_others_as_they_were():
    # A committed exp2 chunk (MoBS, perturbed plume) in which trials flying on after their
    # pass, batched with the others as they come, moved other trials' distances at their
    # pass by a hop (5 of 25 trials). Flown on the way the runner flies them, every pass
    # column is the chunk's run that ends each trial at its pass, and every reading
    # column is the trial's own, flown alone.
    specs = [TrialSpec("exp2", 11, k, 0, "mobs", "-", 7, "perturbed") for k in range(25)]
    cfg = SimConfig()
    ended = run_trials(specs, cfg, until_reading=False)
    flown_on = run_trials(specs, cfg)
    for a, b in zip(ended, flown_on):
        assert all(same_value(getattr(a, n), getattr(b, n)) for n in PASS_COLUMNS), a.key
    checked = 0
    for spec, b in zip(specs, flown_on):
        if checked < 6 and b.found and (not b.found_reading or b.t_reading_s > b.t_max_flux_s):
            (alone,) = run_trials([spec], cfg)  # flew on after its pass
            assert all(same_value(getattr(alone, n), getattr(b, n)) for n in READING_COLUMNS)
            checked += 1
    assert checked >= 5


@pytest.mark.unit
def test_arrivals_flown_on_in_a_batch_of_their_own_leave_every_record_as_one_by_one(monkeypatch):
    # A committed exp3 chunk (generic failures: every candidate drawn once, at take-off,
    # and queued with other drones') and an in-plume chunk. A batch of flown-on arrivals
    # that waited past its ticks, or past a failure of one of its drones, left drones
    # hovering long after they arrived: 4 of the exp3 chunk's trials then never read
    # within the radius.
    specs = ([TrialSpec("exp3", 79, k, 0, "mobs", "-", 20, "smooth", 9e-4) for k in range(25, 50)]
             + [mobs(k, n_drones=20, p_p=2e-2, point=1) for k in range(6)])
    cfg = SimConfig()
    batched = run_trials(specs, cfg)
    monkeypatch.setattr(BatchSim, "flown_on_batches", False)
    one_by_one = run_trials(specs, cfg)
    assert [repr(r) for r in batched] == [repr(r) for r in one_by_one]
    flew_on = [r for r in batched if r.found and (not r.found_reading or r.t_reading_s > r.t_max_flux_s)]
    assert len(flew_on) >= 10 and sum(bool(r.found_reading) for r in flew_on) >= 5


@pytest.mark.unit
def test_a_batch_with_two_readings_within_the_radius_ends_the_trial_at_the_first():
    sim = BatchSim(SimConfig(), until_reading=True)
    plume = NormalisedPlume((30.0, 10.0))
    trial = sim.add_trial(plume, 3, FailureModel(), np.random.default_rng(1))
    sim._allocate()
    sim.passed[:] = True
    sim._any_passed = True
    peak = np.asarray(plume.max_location_m)
    xy = np.array([peak + (0.5, 0.0), peak + (40.0, 0.0), peak + (0.0, -0.5)])
    sim._note_reading_success(trial.lanes, xy, np.array([52, 40, 47]))  # at their own ticks
    assert (trial.reading_tick, trial.end_tick, trial.end_reason) == (47, 47, "found")


@pytest.mark.unit
def test_the_reading_success_is_a_live_drones_reading_within_the_radius():
    cfg = SimConfig(max_ticks=200_000)
    sim = BatchSim(cfg, until_reading=True)
    plume = NormalisedPlume((30.0, 10.0))
    trial = sim.add_trial(plume, 5, FailureModel(), np.random.default_rng(1))
    survey = LocusSurvey(LocusConfig(), np.random.default_rng(2), np.arange(5))
    readings = []
    handle = survey.handle

    def spy(obs):
        if type(obs).__name__ == "Readings":
            readings.append(obs)
        return handle(obs)

    survey.handle = spy
    sim.attach(survey, [trial])
    sim.run()
    assert 0 <= trial.pass_tick <= trial.reading_tick == trial.end_tick
    assert trial.found and trial.at_pass is not None
    peak = np.asarray(plume.max_location_m)
    dist = [np.hypot(*(np.asarray(o.xy_m) - peak).T).min() for o in readings]
    first = next(k for k, d in enumerate(dist) if d <= cfg.success_radius_m)
    assert readings[first].t_s == trial.reading_tick * TICK_S  # the first one ended it
    assert all(o.t_s <= trial.reading_tick * TICK_S for o in readings)
