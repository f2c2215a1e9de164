"""Tests for missions.mobs: the MoBS strategy driven by a tiny loop against known fields."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from missions.mobs import MobsConfig, MobsSurvey, Mode
from missions.protocol import Arrivals, GoTo, Losses, Readings, Returns, Sample, TakeOff
from missions.search import SPOKE_TURN_RAD, GoldenSpokes, random_directions
from missions.streams import SharedStream

Field = Callable[[np.ndarray], np.ndarray]


def zero_field(xy_m: np.ndarray) -> np.ndarray:
    return np.zeros(len(xy_m))


def ring_field(xy_m: np.ndarray) -> np.ndarray:
    """A plume ring 5 m from the origin, stronger towards +x, zeroed below 0.005 like the
    normalised field: every spoke meets it, moth steps climb it, lose it and revert."""
    r_m = np.hypot(xy_m[:, 0], xy_m[:, 1])
    angle_rad = np.arctan2(xy_m[:, 1], xy_m[:, 0])
    value = np.exp(-((r_m - 5.0) ** 2) / 2.0) * (1.0 + 0.5 * np.cos(angle_rad)) / 1.5
    return np.where(value < 0.005, 0.0, value)


def _row(obs, i: int):
    """Row ``i`` of an observation batch, as a batch of one."""
    fields = [f.name for f in dataclasses.fields(obs) if f.name != "t_s"]
    return dataclasses.replace(obs, **{name: getattr(obs, name)[i : i + 1] for name in fields})


def _feed(survey: MobsSurvey, obs, split: bool) -> list:
    if not split:
        return survey.handle(obs)
    return [command for i in range(len(obs.drones)) for command in survey.handle(_row(obs, i))]


def run(
    survey: MobsSurvey,
    field: Field,
    cycles: int,
    split: bool = False,
    lose_at: dict[int, list[int]] | None = None,
) -> np.ndarray:
    """Fly ``survey`` for ``cycles`` waypoint cycles in lockstep.

    Drones take off at the origin and reach every target exactly; each ``Arrivals`` is
    answered with ``Sample``, each ``Sample`` with ``Readings`` of ``field`` at the
    target. With ``split`` every observation is fed as batches of one, in row order.
    ``lose_at`` maps a cycle to the drones lost before it.

    Returns:
        The GoTo targets answering each cycle's readings, shape ``(cycles, N, 2)`` in the
        survey's row order, NaN where a drone got none.
    """
    n = survey.drones.size
    xy_m = np.zeros((n, 2))
    trace = np.full((cycles, n, 2), np.nan)
    commands = survey.start(0.0)
    for cycle in range(cycles):
        t_s = float(cycle)
        if lose_at and cycle in lose_at:
            assert _feed(survey, Losses(t_s, np.array(lose_at[cycle])), split) == []
        flying = np.concatenate([c.drones for c in commands]).astype(np.int64)
        xyz_m = np.column_stack((xy_m[survey.rows_of(flying)], np.full(flying.size, 10.0)))
        samples = _feed(survey, Arrivals(t_s, flying, xyz_m), split)
        sampled = np.concatenate([s.drones for s in samples]).astype(np.int64)
        assert all(isinstance(s, Sample) for s in samples)
        here_m = xy_m[survey.rows_of(sampled)]
        commands = _feed(survey, Readings(t_s, sampled, here_m, field(here_m)), split)
        for goto in commands:
            assert isinstance(goto, GoTo)
            rows = survey.rows_of(goto.drones)
            xy_m[rows] = trace[cycle, rows] = goto.xyz_m[:, :2]
    return trace


def cycle(survey: MobsSurvey, drone: int, value: float) -> np.ndarray:
    """One waypoint cycle of one drone read ``value`` at its latest target; the next
    target, local metres."""
    row = survey.rows_of([drone])
    here_m = survey.targets_xy_m[row].copy()
    assert len(survey.handle(Arrivals(0.0, np.array([drone]), np.zeros((1, 3))))) == 1
    (goto,) = survey.handle(Readings(0.0, np.array([drone]), here_m, np.array([value])))
    assert isinstance(goto, GoTo) and goto.drones.tolist() == [drone]
    assert goto.xyz_m[0, 2] == survey.config.altitude_m
    return goto.xyz_m[0, :2]


def one_drone(heading_rad: float = 0.0, seed: int = 0, **config) -> MobsSurvey:
    survey = MobsSurvey(
        MobsConfig(**config), np.random.default_rng(seed), [7], headings_rad=[heading_rad]
    )
    survey.start(0.0)
    return survey


def mode(survey: MobsSurvey) -> Mode:
    return Mode(survey.modes[0])


# --- spokes ------------------------------------------------------------------------------


@pytest.mark.unit
def test_start_takes_off_every_drone() -> None:
    survey = MobsSurvey(MobsConfig(altitude_m=12.0), np.random.default_rng(0), [4, 2, 9])
    (takeoff,) = survey.start(0.0)
    assert isinstance(takeoff, TakeOff)
    assert takeoff.drones.tolist() == [4, 2, 9] and takeoff.alt_m == 12.0
    with pytest.raises(RuntimeError):
        survey.start(1.0)


@pytest.mark.unit
def test_arrivals_are_answered_with_sample() -> None:
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(0), [4, 2, 9])
    survey.start(0.0)
    (sample,) = survey.handle(Arrivals(1.0, np.array([9, 4]), np.zeros((2, 3))))
    assert isinstance(sample, Sample) and sample.drones.tolist() == [9, 4]


@pytest.mark.unit
def test_spokes_are_1_m_hops_at_golden_headings() -> None:
    headings_rad = np.array([0.0, 1.0, 4.0])
    survey = MobsSurvey(
        MobsConfig(spoke_points=5), np.random.default_rng(0), [0, 1, 2], headings_rad=headings_rad
    )
    trace = run(survey, zero_field, cycles=3 * 10)
    for drone, heading_rad in enumerate(headings_rad):
        path_m = np.vstack([(0.0, 0.0), trace[:, drone]])
        np.testing.assert_allclose(np.linalg.norm(np.diff(path_m, axis=0), axis=1), 1.0)
        spokes = GoldenSpokes((0.0, 0.0), heading_rad, n_points=5)
        for k in range(3):
            spoke_m = trace[10 * k : 10 * (k + 1), drone]
            np.testing.assert_allclose(spoke_m, spokes.spoke_waypoints(k))
            x_m, y_m = trace[10 * k, drone]
            turned_rad = math.atan2(y_m, x_m) - heading_rad - k * SPOKE_TURN_RAD
            assert math.remainder(turned_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert (survey.modes == Mode.SPOKE).all()
    np.testing.assert_array_equal(survey.spoke_positions, 30)


@pytest.mark.unit
def test_default_headings_are_seeded_and_uniform() -> None:
    a = MobsSurvey(MobsConfig(), np.random.default_rng(3), np.arange(2000))
    b = MobsSurvey(MobsConfig(), np.random.default_rng(3), np.arange(2000))
    np.testing.assert_array_equal(a.headings_rad, b.headings_rad)
    np.testing.assert_array_equal(
        a.headings_rad, np.random.default_rng(3).uniform(0, 2 * math.pi, 2000)
    )
    assert stats.kstest(a.headings_rad, stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3


# --- moth mode ---------------------------------------------------------------------------


@pytest.mark.unit
def test_contact_switches_to_moth_and_climbs_a_monotone_field_straight() -> None:
    heading_rad = math.atan2(4.0, 3.0)
    unit = np.array([0.6, 0.8])

    def rising(xy_m: np.ndarray) -> np.ndarray:  # 0 before 3.5 m along the heading
        along_m = xy_m @ unit
        return np.where(along_m >= 3.5, 0.01 * along_m, 0.0)

    rng = np.random.default_rng(11)
    survey = MobsSurvey(MobsConfig(spoke_points=5), rng, [0], headings_rad=[heading_rad])
    trace = run(survey, rising, cycles=20)
    # Spoke waypoints at 1..4 m; contact at 4 m; moth steps on outward past the spoke's 5 m.
    np.testing.assert_allclose(trace[:, 0], np.arange(1, 21)[:, None] * unit, atol=1e-12)
    assert mode(survey) is Mode.MOTH
    assert survey.spoke_positions[0] == 4  # the spoke position is kept in moth mode
    assert rng.random() == np.random.default_rng(11).random()  # not a single draw


@pytest.mark.unit
def test_equal_reading_draws_a_new_direction() -> None:
    survey = one_drone(seed=5)
    for value in (0.0, 0.0):
        cycle(survey, 7, value)
    here_m = survey.targets_xy_m[0].copy()  # (2, 0)
    np.testing.assert_array_equal(cycle(survey, 7, 0.3), here_m + (1.0, 0.0))  # outward
    target_m = cycle(survey, 7, 0.3)  # no increase
    expected = random_directions(SharedStream(np.random.default_rng(5)), [0])[0]
    np.testing.assert_allclose(target_m - (here_m + (1.0, 0.0)), expected)


@pytest.mark.unit
def test_contact_at_the_centre_draws_a_direction() -> None:
    survey = one_drone(seed=8, moth_step_m=2.0)
    target_m = cycle(survey, 7, 0.5)  # the take-off reading, at the centre
    assert mode(survey) is Mode.MOTH
    np.testing.assert_allclose(target_m, 2.0 * random_directions(SharedStream(np.random.default_rng(8)), [0])[0])


@pytest.mark.unit
def test_five_consecutive_zeros_revert_to_the_centre_then_the_next_spoke() -> None:
    survey = one_drone(heading_rad=0.5, spoke_points=10)
    spokes = GoldenSpokes((0.0, 0.0), 0.5, n_points=10)
    for value in (0.0, 0.0, 0.0):  # take-off, 1 m, 2 m
        cycle(survey, 7, value)
    # Contact at 3 m: moth mode, outward to 4 m.
    outward = np.array([math.cos(0.5), math.sin(0.5)])
    np.testing.assert_allclose(cycle(survey, 7, 0.2), 4.0 * outward)
    for zeros in range(1, 5):
        cycle(survey, 7, 0.0)
        assert mode(survey) is Mode.MOTH and survey.zero_readings[0] == zeros
    np.testing.assert_allclose(cycle(survey, 7, 0.0), (0.0, 0.0))  # fifth: to the centre
    assert mode(survey) is Mode.SPOKE and survey.zero_readings[0] == 0
    assert survey.spoke_positions[0] == 20  # the centre ending spoke 0
    np.testing.assert_allclose(cycle(survey, 7, 0.0), spokes.spoke_waypoints(1)[0])
    np.testing.assert_allclose(cycle(survey, 7, 0.0), spokes.spoke_waypoints(1)[1])


@pytest.mark.unit
def test_a_later_contact_enters_moth_mode_again() -> None:
    survey = one_drone(heading_rad=0.0, spoke_points=10)
    cycle(survey, 7, 0.0)
    cycle(survey, 7, 0.1)  # contact at 1 m
    for _ in range(5):
        cycle(survey, 7, 0.0)
    assert mode(survey) is Mode.SPOKE
    cycle(survey, 7, 0.0)  # at the centre: on to spoke 1, 1 m out
    here_m = survey.targets_xy_m[0].copy()
    target_m = cycle(survey, 7, 0.05)  # second contact
    assert mode(survey) is Mode.MOTH
    np.testing.assert_allclose(target_m, 2 * here_m)  # outward again: 1 m on from 1 m out


@pytest.mark.unit
def test_non_zero_reading_resets_the_zero_count() -> None:
    survey = one_drone()
    cycle(survey, 7, 0.4)
    for value in [0.0] * 4 + [0.01] + [0.0] * 4 + [0.006, 0.0, 0.0]:
        cycle(survey, 7, value)
        assert mode(survey) is Mode.MOTH
    assert survey.zero_readings[0] == 2
    for _ in range(3):
        cycle(survey, 7, 0.0)
    assert mode(survey) is Mode.SPOKE


@pytest.mark.unit
def test_threshold_in_ppm() -> None:
    survey = one_drone(contact_threshold=425.0)
    for value in (421.0, 424.9):  # background: spoke search goes on
        cycle(survey, 7, value)
        assert mode(survey) is Mode.SPOKE
    cycle(survey, 7, 430.0)
    for value in (421.0, 420.5, 424.9, 420.0):  # below background + 5 ppm: zeros
        cycle(survey, 7, value)
        assert mode(survey) is Mode.MOTH
    cycle(survey, 7, 422.0)
    assert mode(survey) is Mode.SPOKE


@pytest.mark.unit
@given(
    values=st.lists(st.sampled_from([0.0, 0.001, 0.005, 0.01, 0.2, 0.2, 0.5]), max_size=60),
    seed=st.integers(0, 2**32),
)
def test_modes_follow_the_rules(values: list[float], seed: int) -> None:
    survey = one_drone(seed=seed, spoke_points=4)
    expected, zeros, previous, direction = Mode.SPOKE, 0, 0.0, None
    for value in values:
        here_m = survey.targets_xy_m[0].copy()
        position = survey.spoke_positions[0]
        target_m = cycle(survey, 7, value)
        value = value if value >= 0.005 else 0.0
        step_m = target_m - here_m
        if expected is Mode.SPOKE and value:
            expected, zeros = Mode.MOTH, 0
            if np.hypot(*here_m) > 0:
                np.testing.assert_allclose(step_m, here_m / np.hypot(*here_m))
        elif expected is Mode.MOTH:
            zeros = 0 if value else zeros + 1
            if zeros > 4:
                expected, zeros = Mode.SPOKE, 0
                np.testing.assert_allclose(target_m, (0.0, 0.0), atol=1e-12)
            elif value > previous:
                np.testing.assert_allclose(step_m, direction, atol=1e-12)
        else:
            assert survey.spoke_positions[0] == position + 1
        assert mode(survey) is expected and survey.zero_readings[0] == zeros
        if expected is Mode.MOTH:
            assert np.hypot(*step_m) == pytest.approx(1.0)
            previous, direction = value, step_m


# --- losses, returns, bad input ----------------------------------------------------------


@pytest.mark.unit
def test_lost_drones_get_no_further_commands() -> None:
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(1), np.arange(6))
    trace = run(survey, ring_field, cycles=30, lose_at={10: [1, 4]})
    assert np.isnan(trace[10:, [1, 4]]).all()
    assert not np.isnan(trace[:, [0, 2, 3, 5]]).any()
    np.testing.assert_array_equal(survey.alive, [True, False, True, True, False, True])
    # Their late reports are ignored.
    assert survey.handle(Arrivals(31.0, np.array([1]), np.zeros((1, 3)))) == []
    assert survey.handle(Readings(31.0, np.array([4]), np.zeros((1, 2)), np.ones(1))) == []


@pytest.mark.unit
def test_returns_resume_where_the_drone_left_off() -> None:
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(1), [1, 2, 3])
    survey.handle(Losses(0.0, np.array([3])))  # lost before take-off
    assert survey.start(0.0)[0].drones.tolist() == [1, 2]
    survey.handle(Arrivals(1.0, np.array([1, 2]), np.zeros((2, 3))))
    (goto,) = survey.handle(Readings(2.0, np.array([1, 2]), np.zeros((2, 2)), np.zeros(2)))
    survey.handle(Losses(3.0, np.array([2])))
    takeoff, back = survey.handle(Returns(4.0, np.array([3, 2, 1]), np.zeros((3, 3))))
    assert isinstance(takeoff, TakeOff) and takeoff.drones.tolist() == [3]
    assert isinstance(back, GoTo) and back.drones.tolist() == [2]
    np.testing.assert_array_equal(back.xyz_m, goto.xyz_m[1:])
    assert survey.alive.all()


@pytest.mark.unit
def test_out_of_turn_observations_are_ignored() -> None:
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(1), [1, 2])
    assert survey.handle(Arrivals(0.0, np.array([1]), np.zeros((1, 3)))) == []  # not started
    survey.start(0.0)
    assert survey.handle(Readings(0.0, np.array([1]), np.zeros((1, 2)), np.ones(1))) == []
    assert len(survey.handle(Arrivals(1.0, np.array([1, 2]), np.zeros((2, 3))))) == 1
    assert survey.handle(Arrivals(1.0, np.array([1, 2]), np.zeros((2, 3)))) == []  # again
    assert survey.handle(Returns(1.0, np.array([2]), np.zeros((1, 3)))) == []  # not lost
    assert len(survey.handle(Readings(2.0, np.array([2]), np.zeros((1, 2)), np.zeros(1)))) == 1
    assert survey.handle(Readings(2.0, np.array([2]), np.zeros((1, 2)), np.zeros(1))) == []


@pytest.mark.unit
def test_unknown_or_repeated_ids_raise() -> None:
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(1), [10, 20, 30])
    survey.start(0.0)
    with pytest.raises(ValueError, match="unknown"):
        survey.handle(Arrivals(0.0, np.array([20, 25]), np.zeros((2, 3))))
    with pytest.raises(ValueError, match="repeated"):
        survey.handle(Losses(0.0, np.array([30, 10, 30])))
    with pytest.raises(ValueError, match="repeated"):
        MobsSurvey(MobsConfig(), np.random.default_rng(1), [1, 2, 1])
    with pytest.raises(ValueError):
        MobsSurvey(MobsConfig(), np.random.default_rng(1), [])
    with pytest.raises(ValueError, match="spoke_points"):
        MobsConfig(spoke_points=0)
    assert survey.alive.all()  # a rejected observation changes nothing


@pytest.mark.unit
@pytest.mark.parametrize("n", [5, 300], ids=["few ids", "many ids"])
def test_ids_that_are_rows_are_checked_for_range_and_repeats(n) -> None:
    # Ids 0 .. n-1 are their own rows; a batch of up to 100 is checked in plain ints,
    # a bigger one with numpy.
    survey = MobsSurvey(MobsConfig(), np.random.default_rng(1), np.arange(n))
    survey.start(0.0)
    batch = np.arange(n - 1, -1, -1) if n > 100 else np.array([3, 0, 4])
    assert survey.rows_of(batch).tolist() == batch.tolist()
    for bad, words in (([*batch.tolist(), int(batch[0])], "repeated"), ([-1, 0], "unknown"),
                       ([0, n], "unknown")):
        with pytest.raises(ValueError, match=words):
            survey.rows_of(np.array(bad))
    assert survey.alive.all()


# --- determinism and batching ------------------------------------------------------------


@pytest.mark.unit
def test_runs_are_reproducible_by_seed() -> None:
    def trace(seed: int) -> np.ndarray:
        survey = MobsSurvey(MobsConfig(), np.random.default_rng(seed), np.arange(50))
        return run(survey, ring_field, cycles=60)

    np.testing.assert_array_equal(trace(11), trace(11))
    assert not np.array_equal(trace(11), trace(12), equal_nan=True)


@pytest.mark.statistical
def test_a_batch_of_2000_decides_as_batches_of_one() -> None:
    def survey() -> MobsSurvey:
        return MobsSurvey(MobsConfig(spoke_points=8), np.random.default_rng(2020), np.arange(2000))

    losses = {15: [3, 1999, 500]}
    batched_survey = survey()
    batched = run(batched_survey, ring_field, cycles=30, lose_at=losses)
    single = run(survey(), ring_field, cycles=30, split=True, lose_at=losses)
    np.testing.assert_array_equal(batched, single)
    # The run exercised what matters: contacts, redraws and reverts.
    hop_m = np.linalg.norm(np.diff(batched, axis=0), axis=2)
    assert (batched_survey.modes == Mode.MOTH).sum() > 100
    assert (hop_m > 1.5).sum() > 100  # reverts to the centre
