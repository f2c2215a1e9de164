"""Failure models: the per-tick reference and the samplers agree in distribution."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from mavlink_sim.failures import (
    TICK_S,
    FailureModel,
    fails_within,
    fails_within_probability,
    sample_failure_tick,
)

pytestmark = pytest.mark.unit

probabilities = st.floats(0.0, 1.0)
readings = st.floats(0.0, 1.0)


def reference_failure_ticks(model, readings, rng, max_ticks):
    """Tick of failure of each drone hovering at its reading, by stepping the reference."""
    alive = np.ones(np.shape(readings), dtype=bool)
    ticks = np.full(alive.shape, np.inf)
    for tick in range(1, max_ticks + 1):
        failed = model.step(alive, readings, rng)
        ticks[failed] = tick
        alive &= ~failed
        if not alive.any():
            break
    return ticks


def same_distribution_p_value(ticks_a, ticks_b, p_per_tick, bins=12):
    """Chi-square homogeneity test on failure ticks binned at geometric quantiles."""
    quantiles = np.linspace(0, 1, bins + 1)[1:-1]
    edges = np.unique(np.ceil(np.log1p(-quantiles) / math.log1p(-p_per_tick)))
    table = [np.bincount(np.searchsorted(edges, t), minlength=edges.size + 1)
             for t in (ticks_a, ticks_b)]
    return stats.chi2_contingency(table).pvalue


def grouped_p_value(failed_a, failed_b, groups):
    """Pearson test that two samples fail at the same rate in every group (one dof each)."""
    statistic = 0.0
    labels = np.unique(groups)
    for label in labels:
        counts = [np.bincount(f[groups == label], minlength=2) for f in (failed_a, failed_b)]
        statistic += stats.chi2_contingency(counts, correction=False).statistic
    return stats.chi2.sf(statistic, df=labels.size)


def assert_means_agree(a, b, p_per_tick):
    """Sample means within 4 standard errors of each other and of the geometric mean 1/p."""
    sd = math.sqrt(1 - p_per_tick) / p_per_tick
    assert abs(a.mean() - b.mean()) < 4 * sd * math.sqrt(1 / a.size + 1 / b.size)
    for sample in (a, b):
        assert abs(sample.mean() - 1 / p_per_tick) < 4 * sd / math.sqrt(sample.size)


# --- the model ------------------------------------------------------------------------------


def test_tick_is_a_sixteenth_of_a_second():
    assert TICK_S == 0.0625


@given(p_f=probabilities, p_p=probabilities, r=readings)
def test_per_tick_probability_combines_independent_events(p_f, p_p, r):
    p = FailureModel(p_f, p_p).p_per_tick(r)
    assert p == pytest.approx(1 - (1 - p_f) * (1 - p_p * r), abs=1e-15)
    assert 0.0 <= p <= 1.0


@pytest.mark.parametrize("field", ["p_generic_per_tick", "p_plume_per_tick"])
@pytest.mark.parametrize("bad", [-0.1, 1.5, math.nan])
def test_invalid_probabilities_name_their_field(field, bad):
    with pytest.raises(ValueError, match=field):
        FailureModel(**{field: bad})


def test_step_fails_only_live_drones_and_is_seeded():
    model = FailureModel(p_generic_per_tick=0.3, p_plume_per_tick=0.5)
    alive = np.arange(1000) % 3 != 0
    r = np.linspace(0, 1, 1000)
    failed = model.step(alive, r, np.random.default_rng(3))
    assert failed.shape == alive.shape
    assert not failed[~alive].any()
    assert failed.any()
    np.testing.assert_array_equal(failed, model.step(alive, r, np.random.default_rng(3)))


def test_step_extremes():
    rng = np.random.default_rng(0)
    alive = np.ones(100, dtype=bool)
    assert not FailureModel().step(alive, 1.0, rng).any()
    assert not FailureModel(p_plume_per_tick=1.0).step(alive, 0.0, rng).any()
    assert FailureModel(p_plume_per_tick=1.0).step(alive, 1.0, rng).all()
    assert FailureModel(p_generic_per_tick=1.0).step(alive, 0.0, rng).all()
    assert FailureModel(0.5).step(np.ones((2, 1), bool), np.zeros(3), rng).shape == (2, 3)


# --- samplers -------------------------------------------------------------------------------


def test_sample_failure_tick_shapes_and_extremes():
    rng = np.random.default_rng(1)
    assert sample_failure_tick(0.0, rng) == np.inf
    assert sample_failure_tick(1.0, rng) == 1.0
    assert np.ndim(sample_failure_tick(0.5, rng)) == 0
    assert sample_failure_tick(0.5, rng, size=7).shape == (7,)
    ticks = sample_failure_tick(np.array([0.0, 1.0, 0.5]), rng, size=(4, 3))
    assert ticks.shape == (4, 3)
    assert np.all(ticks[:, 0] == np.inf) and np.all(ticks[:, 1] == 1)
    finite = ticks[:, 2]
    assert np.all((finite >= 1) & (finite == np.floor(finite)))
    with pytest.raises(ValueError):
        sample_failure_tick(1.2, rng)


def test_samplers_are_determined_by_seed():
    p = np.linspace(0, 0.2, 50)
    for sampler in (lambda rng: sample_failure_tick(p, rng), lambda rng: fails_within(p, 9, rng)):
        np.testing.assert_array_equal(
            sampler(np.random.default_rng(8)), sampler(np.random.default_rng(8))
        )


@given(p=st.floats(0.0, 0.99), n=st.integers(0, 500))
def test_fails_within_probability_is_one_minus_survival(p, n):
    assert fails_within_probability(p, n) == pytest.approx(1 - (1 - p) ** n, abs=1e-12)


@given(p=probabilities, n=st.integers(0, 10**6))
def test_fails_within_probability_is_monotone_in_n(p, n):
    assert 0.0 <= fails_within_probability(p, n) <= fails_within_probability(p, n + 1) <= 1.0


def test_fails_within_probability_edges_and_precision():
    assert fails_within_probability(0.0, 1000) == 0.0
    assert fails_within_probability(1.0, 1) == 1.0
    assert fails_within_probability(1.0, 0) == 0.0
    assert fails_within_probability(0.3, 0) == 0.0
    # Tiny p: 1 - (1 - p)^n cancels catastrophically; the result must still be ~ n p.
    assert fails_within_probability(1e-15, 1000) == pytest.approx(1e-12, rel=1e-9)
    assert fails_within_probability([[0.1], [0.2]], [1, 2, 3]).shape == (2, 3)
    with pytest.raises(ValueError):
        fails_within_probability(0.1, -1)


# --- statistical equivalence of samplers and reference --------------------------------------

N_DRONES = 20_000


def test_generic_failure_tick_is_geometric():
    model = FailureModel(p_generic_per_tick=0.02)
    reference = reference_failure_ticks(model, np.zeros(N_DRONES), np.random.default_rng(1), 5000)
    sampled = sample_failure_tick(0.02, np.random.default_rng(2), size=N_DRONES)
    assert np.isfinite(reference).all()
    assert_means_agree(reference, sampled, 0.02)
    assert same_distribution_p_value(reference, sampled, 0.02) > 0.001
    # The same test rejects a doubled rate.
    doubled = sample_failure_tick(0.04, np.random.default_rng(2), size=N_DRONES)
    assert same_distribution_p_value(reference, doubled, 0.02) < 1e-6


# Hovering drones at three readings, both failure kinds at once.
MODEL = FailureModel(p_generic_per_tick=0.002, p_plume_per_tick=0.03)
GROUPS = np.arange(N_DRONES) % 3
READINGS = np.array([0.1, 0.5, 1.0])[GROUPS]


def test_in_plume_failure_ticks_match_the_reference():
    reference = reference_failure_ticks(MODEL, READINGS, np.random.default_rng(3), 10_000)
    sampled = sample_failure_tick(MODEL.p_per_tick(READINGS), np.random.default_rng(4))
    doubled_model = FailureModel(MODEL.p_generic_per_tick, 2 * MODEL.p_plume_per_tick)
    doubled = sample_failure_tick(doubled_model.p_per_tick(READINGS), np.random.default_rng(4))
    for group, r in enumerate([0.1, 0.5, 1.0]):
        p = float(MODEL.p_per_tick(r))
        mine = GROUPS == group
        assert np.isfinite(reference[mine]).all()
        assert_means_agree(reference[mine], sampled[mine], p)
        assert same_distribution_p_value(reference[mine], sampled[mine], p) > 0.001
        assert same_distribution_p_value(reference[mine], doubled[mine], p) < 1e-6


@pytest.mark.parametrize("n_ticks", [1, 16, 80])
def test_fails_within_matches_the_reference_over_a_hover(n_ticks):
    reference = np.isfinite(
        reference_failure_ticks(MODEL, READINGS, np.random.default_rng(5), n_ticks)
    )
    p = MODEL.p_per_tick(READINGS)
    sampled = fails_within(p, n_ticks, np.random.default_rng(6))
    assert grouped_p_value(reference, sampled, GROUPS) > 0.001
    for group in range(3):
        mine = GROUPS == group
        expected = fails_within_probability(p[mine][0], n_ticks)
        standard_error = math.sqrt(expected * (1 - expected) / mine.sum())
        for sample in (reference, sampled):
            assert abs(sample[mine].mean() - expected) < 4 * standard_error
    # The same test rejects a doubled in-plume rate, and the 2020 double draw.
    doubled = FailureModel(MODEL.p_generic_per_tick, 2 * MODEL.p_plume_per_tick)
    twice = 1 - (1 - MODEL.p_generic_per_tick) * (1 - MODEL.p_plume_per_tick * READINGS) ** 2
    for p_wrong in (doubled.p_per_tick(READINGS), twice):
        wrong = fails_within(p_wrong, n_ticks, np.random.default_rng(6))
        assert grouped_p_value(reference, wrong, GROUPS) < 1e-6


def test_fails_within_is_the_event_failure_tick_at_most_n():
    p = MODEL.p_per_tick(READINGS)
    by_tick = sample_failure_tick(p, np.random.default_rng(7)) <= 16
    direct = fails_within(p, 16, np.random.default_rng(8))
    assert grouped_p_value(by_tick, direct, GROUPS) > 0.001
