"""Failure models: the per-tick reference, and the batch simulator's failure draws (the
production path: geometric candidate gaps, thinned during hops) agree in distribution."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from mavlink_sim.batch import BatchSim
from mavlink_sim.experiments.trials import SimConfig
from mavlink_sim.failures import TICK_S, FailureModel
from mavlink_sim.plume import NormalisedPlume, normalised_value_at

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


@pytest.mark.unit
def test_tick_is_a_sixteenth_of_a_second():
    assert TICK_S == 0.0625


@pytest.mark.unit
@given(p_f=probabilities, p_p=probabilities, r=readings)
def test_per_tick_probability_combines_independent_events(p_f, p_p, r):
    p = FailureModel(p_f, p_p).p_per_tick(r)
    assert p == pytest.approx(1 - (1 - p_f) * (1 - p_p * r), abs=1e-15)
    assert 0.0 <= p <= 1.0


@pytest.mark.unit
@pytest.mark.parametrize("field", ["p_generic_per_tick", "p_plume_per_tick"])
@pytest.mark.parametrize("bad", [-0.1, 1.5, math.nan])
def test_invalid_probabilities_name_their_field(field, bad):
    with pytest.raises(ValueError, match=field):
        FailureModel(**{field: bad})


@pytest.mark.unit
def test_step_fails_only_live_drones_and_is_seeded():
    model = FailureModel(p_generic_per_tick=0.3, p_plume_per_tick=0.5)
    alive = np.arange(1000) % 3 != 0
    r = np.linspace(0, 1, 1000)
    failed = model.step(alive, r, np.random.default_rng(3))
    assert failed.shape == alive.shape
    assert not failed[~alive].any()
    assert failed.any()
    np.testing.assert_array_equal(failed, model.step(alive, r, np.random.default_rng(3)))


@pytest.mark.unit
def test_step_extremes():
    rng = np.random.default_rng(0)
    alive = np.ones(100, dtype=bool)
    assert not FailureModel().step(alive, 1.0, rng).any()
    assert not FailureModel(p_plume_per_tick=1.0).step(alive, 0.0, rng).any()
    assert FailureModel(p_plume_per_tick=1.0).step(alive, 1.0, rng).all()
    assert FailureModel(p_generic_per_tick=1.0).step(alive, 0.0, rng).all()
    assert FailureModel(0.5).step(np.ones((2, 1), bool), np.zeros(3), rng).shape == (2, 3)


# --- the batch simulator's failure draws against the reference ------------------------------

N_DRONES = 6000


class Hover:
    """A strategy that never moves its drones: they hover at the take-off point."""

    independent_drones = True

    def start(self, t_s):
        return []

    def handle(self, observation):
        return []


def simulated_failure_ticks(model, plume, n, seed, max_ticks=100_000):
    """Tick of failure of each of ``n`` drones hovering at the take-off point, flown by the
    batch simulator in event mode (inf: never, within ``max_ticks``)."""
    sim = BatchSim(SimConfig(max_ticks=max_ticks, success_radius_m=0.0))
    trial = sim.add_trial(plume, n, model, np.random.SeedSequence(seed))
    sim.attach(Hover(), [trial])
    ticks = np.full(n, np.inf)
    original = sim._fail

    def spy(lanes, tick):
        ticks[lanes] = tick
        original(lanes, tick)

    sim._fail = spy
    sim.run()
    return ticks


FAR = NormalisedPlume((5000.0, 0.0))  # reads 0 at the take-off point
NEAR = NormalisedPlume((-6.0, 0.0))  # the take-off point lies in the plume
R_NEAR = float(normalised_value_at(np.array([[6.0, 0.0]]), False)[0])


@pytest.mark.unit
def test_the_take_off_point_reads_the_plume():
    assert 0.05 < R_NEAR <= 1.0


@pytest.mark.statistical
def test_generic_failure_ticks_of_the_simulator_are_the_references():
    model = FailureModel(p_generic_per_tick=0.02)
    reference = reference_failure_ticks(model, np.zeros(N_DRONES), np.random.default_rng(1), 5000)
    simulated = simulated_failure_ticks(model, FAR, N_DRONES, 2)
    assert np.isfinite(reference).all() and np.isfinite(simulated).all()
    assert_means_agree(reference, simulated, 0.02)
    assert same_distribution_p_value(reference, simulated, 0.02) > 0.001
    # The same test rejects a doubled rate.
    doubled = simulated_failure_ticks(FailureModel(0.04), FAR, N_DRONES, 2)
    assert same_distribution_p_value(reference, doubled, 0.02) < 1e-6


@pytest.mark.statistical
def test_in_plume_failure_ticks_of_the_simulator_are_the_references():
    model = FailureModel(p_generic_per_tick=0.002, p_plume_per_tick=0.03)
    p = float(model.p_per_tick(R_NEAR))
    reference = reference_failure_ticks(model, np.full(N_DRONES, R_NEAR),
                                        np.random.default_rng(3), 20_000)
    simulated = simulated_failure_ticks(model, NEAR, N_DRONES, 4)
    assert np.isfinite(reference).all() and np.isfinite(simulated).all()
    assert_means_agree(reference, simulated, p)
    assert same_distribution_p_value(reference, simulated, p) > 0.001
    # A doubled in-plume rate and the 2020 code's double draw are rejected.
    doubled = simulated_failure_ticks(FailureModel(0.002, 0.06), NEAR, N_DRONES, 4)
    assert same_distribution_p_value(reference, doubled, p) < 1e-6
    p_twice = 1 - (1 - 0.002) * (1 - 0.03 * R_NEAR) ** 2
    twice = simulated_failure_ticks(FailureModel(p_twice), FAR, N_DRONES, 4)
    assert same_distribution_p_value(reference, twice, p) < 1e-6


@pytest.mark.unit
def test_simulator_failure_draws_are_determined_by_the_seed():
    model = FailureModel(0.01, 0.02)
    a = simulated_failure_ticks(model, NEAR, 50, 8)
    assert np.array_equal(a, simulated_failure_ticks(model, NEAR, 50, 8))
    assert not np.array_equal(a, simulated_failure_ticks(model, NEAR, 50, 9))
    assert np.all(a == np.floor(a)) and np.all(a >= 1)
