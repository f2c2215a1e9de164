"""Tests for missions.search: the LoCUS spiral, MoBS golden spokes and moth steps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from missions.search import (
    GOLDEN_RATIO,
    SPIRAL_STEP_RAD,
    ArchimedeanSpiral,
    GoldenSpokes,
    end_of_spoke,
    moth_step,
    outward_directions,
    random_directions,
    spiral_radius_for,
    spiral_shift_rad,
    spoke_headings_rad,
    spoke_waypoints_m,
)
from missions.streams import SharedStream

pytestmark = pytest.mark.unit

coordinates = st.floats(-1e4, 1e4, allow_nan=False)
centres = st.tuples(coordinates, coordinates)


def _wrapped_deg(angle_deg: float) -> float:
    """``angle_deg`` wrapped into [-180, 180)."""
    return (angle_deg + 180) % 360 - 180


# --- Archimedean spiral ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("full_levels", "r_s_m", "b_m_per_rad", "arm_spacing_m", "to_100_m"),
    [  # original-implementation.md section 2.3, r_max = 3 m
        (1, 3.0, 0.955, 6.0, 500),
        (2, 9.0, 2.865, 18.0, 167),
        (3, 15.0, 4.775, 30.0, 100),
    ],
)
def test_spiral_matches_the_reference_table(
    full_levels: int, r_s_m: float, b_m_per_rad: float, arm_spacing_m: float, to_100_m: int
) -> None:
    assert spiral_radius_for(full_levels, 3.0) == r_s_m
    spiral = ArchimedeanSpiral.for_formation((0.0, 0.0), full_levels, 3.0)
    assert spiral.r_s_m == r_s_m
    assert spiral.b_m_per_rad == pytest.approx(b_m_per_rad, abs=5e-4)
    assert spiral.arm_spacing_m == arm_spacing_m
    assert spiral.waypoints_to_radius(100.0) == to_100_m
    # Waypoint i lies at i * R_s / 15 (b * 12 deg = (R_s / pi) * (pi / 15)).
    assert math.hypot(*spiral.point(to_100_m)) == pytest.approx(to_100_m * r_s_m / 15)
    assert math.hypot(*spiral.point(to_100_m - 1)) < 100.0


def test_spiral_radius_needs_a_full_level() -> None:
    with pytest.raises(ValueError):
        spiral_radius_for(0, 3.0)
    with pytest.raises(ValueError):
        spiral_radius_for(1, 0.0)
    with pytest.raises(ValueError):
        ArchimedeanSpiral((0.0, 0.0), r_s_m=-1.0)


def test_spiral_first_waypoints_by_hand() -> None:
    spiral = ArchimedeanSpiral((10.0, -5.0), r_s_m=15.0)  # 1 m of radius per waypoint
    assert spiral.point(0) == (10.0, -5.0)
    expected = [
        (10.0 + math.cos(math.radians(12)), -5.0 + math.sin(math.radians(12))),
        (10.0 + 2 * math.cos(math.radians(24)), -5.0 + 2 * math.sin(math.radians(24))),
        (10.0 + 15 * math.cos(math.radians(180)), -5.0),
    ]
    for i, point in zip((1, 2, 15), expected):
        assert spiral.point(i) == pytest.approx(point, abs=1e-12)


@given(
    centre=centres,
    full_levels=st.integers(1, 6),
    r_max_m=st.floats(0.5, 20.0),
    i=st.integers(1, 3000),
)
def test_spiral_radius_and_angle(
    centre: tuple[float, float], full_levels: int, r_max_m: float, i: int
) -> None:
    spiral = ArchimedeanSpiral.for_formation(centre, full_levels, r_max_m)
    dx, dy = spiral.point(i)[0] - centre[0], spiral.point(i)[1] - centre[1]
    expected_r_m = i * (2 * full_levels - 1) * r_max_m / 15
    assert math.hypot(dx, dy) == pytest.approx(expected_r_m, rel=1e-9, abs=1e-7)
    assert abs(_wrapped_deg(math.degrees(math.atan2(dy, dx)) - 12 * i)) < 1e-6


@given(centre=centres, r_s_m=st.floats(1.0, 50.0), i=st.integers(1, 500))
def test_spiral_arms_are_two_r_s_apart(centre: tuple[float, float], r_s_m: float, i: int) -> None:
    spiral = ArchimedeanSpiral(centre, r_s_m)
    inner = np.subtract(spiral.point(i), centre)
    outer = np.subtract(spiral.point(i + 30), centre)  # one turn later, same direction
    r_in, r_out = np.linalg.norm(inner), np.linalg.norm(outer)
    assert r_out - r_in == pytest.approx(2 * r_s_m, rel=1e-9)
    assert inner / r_in == pytest.approx(outer / r_out, abs=1e-9)
    assert spiral.arm_spacing_m == pytest.approx(r_out - r_in, rel=1e-9)


@given(
    centre=centres,
    r_s_m=st.floats(0.5, 50.0),
    i_start=st.integers(0, 2000),
    count=st.integers(0, 200),
)
def test_spiral_points_equal_scalar_points(
    centre: tuple[float, float], r_s_m: float, i_start: int, count: int
) -> None:
    spiral = ArchimedeanSpiral(centre, r_s_m)
    points = spiral.points(i_start, count)
    assert points.shape == (count, 2)
    scalar = np.array([spiral.point(i) for i in range(i_start, i_start + count)]).reshape(-1, 2)
    np.testing.assert_allclose(points, scalar, rtol=1e-12, atol=1e-9)


@given(r_s_m=st.floats(0.5, 50.0), radius_m=st.floats(1e-3, 1e4))
def test_waypoints_to_radius_is_the_first_reaching_it(r_s_m: float, radius_m: float) -> None:
    spiral = ArchimedeanSpiral((0.0, 0.0), r_s_m)
    i = spiral.waypoints_to_radius(radius_m)
    assert i >= 1
    assert math.hypot(*spiral.point(i)) >= radius_m * (1 - 1e-9)
    assert math.hypot(*spiral.point(i - 1)) < radius_m
    assert spiral.waypoints_to_radius(0.0) == 0


def test_negative_spiral_index_is_rejected() -> None:
    spiral = ArchimedeanSpiral((0.0, 0.0), 9.0)
    with pytest.raises(ValueError):
        spiral.point(-1)
    with pytest.raises(ValueError):
        spiral.points(-1, 3)


# --- golden spokes -----------------------------------------------------------------------

# 360 deg / golden ratio, written out: the golden angle 137.50776405003785 deg the other way.
SPOKE_TURN_DEG = 360.0 - 137.50776405003785


def _heading_deg(spokes: GoldenSpokes, k: int) -> float:
    x_m, y_m = spokes.spoke_waypoints(k)[0] - np.asarray(spokes.centre_m)
    return math.degrees(math.atan2(y_m, x_m))


@given(centre=centres, heading_rad=st.floats(0.0, 2 * math.pi, exclude_max=True))
def test_spoke_headings_turn_by_360_over_phi(
    centre: tuple[float, float], heading_rad: float
) -> None:
    spokes = GoldenSpokes(centre, heading_rad)
    assert abs(_wrapped_deg(_heading_deg(spokes, 0) - math.degrees(heading_rad))) < 1e-6
    for k in range(20):
        turn_deg = _heading_deg(spokes, k + 1) - _heading_deg(spokes, k)
        assert abs(_wrapped_deg(turn_deg - SPOKE_TURN_DEG)) < 1e-6
        assert 0 <= spokes.spoke_heading_rad(k) < 2 * math.pi


@given(
    centre=centres,
    heading_rad=st.floats(0.0, 2 * math.pi),
    k=st.integers(0, 50),
    n_points=st.integers(1, 150),
    spacing_m=st.floats(0.1, 5.0),
)
def test_spoke_waypoints_are_evenly_spaced_and_return_to_centre(
    centre: tuple[float, float], heading_rad: float, k: int, n_points: int, spacing_m: float
) -> None:
    spokes = GoldenSpokes(centre, heading_rad, n_points=n_points, spacing_m=spacing_m)
    waypoints = spokes.spoke_waypoints(k)
    assert waypoints.shape == (2 * n_points, 2)
    hops_m = np.linalg.norm(np.diff(np.vstack([centre, waypoints]), axis=0), axis=1)
    np.testing.assert_allclose(hops_m, spacing_m, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(waypoints[-1], centre, atol=1e-9)
    radii_m = np.linalg.norm(waypoints - np.asarray(centre), axis=1)
    assert radii_m.max() == pytest.approx(n_points * spacing_m, rel=1e-9)


def test_default_spoke_goes_out_100_m_and_back() -> None:
    waypoints = GoldenSpokes((0.0, 0.0), heading_rad=0.0).spoke_waypoints(0)
    expected_x = list(range(1, 101)) + list(range(99, 0, -1)) + [0]
    np.testing.assert_allclose(waypoints[:, 0], expected_x, atol=1e-12)
    np.testing.assert_allclose(waypoints[:, 1], 0.0, atol=1e-12)


def test_sequence_walks_centre_then_spokes() -> None:
    spokes = GoldenSpokes((3.0, 4.0), heading_rad=1.0, n_points=5)
    assert spokes.waypoint(0) == (3.0, 4.0)
    walked = np.array([spokes.waypoint(p) for p in range(1, 1 + 3 * 10)])
    expected = np.vstack([spokes.spoke_waypoints(k) for k in range(3)])
    np.testing.assert_allclose(walked, expected, atol=1e-12)
    with pytest.raises(ValueError):
        spokes.waypoint(-1)


@given(
    centre=centres,
    headings_rad=st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=20),
    data=st.data(),
)
def test_batch_waypoints_equal_per_drone_spokes(
    centre: tuple[float, float], headings_rad: list[float], data: st.DataObject
) -> None:
    positions = data.draw(
        st.lists(st.integers(0, 5000), min_size=len(headings_rad), max_size=len(headings_rad))
    )
    batch = spoke_waypoints_m(centre, headings_rad, positions, n_points=7, spacing_m=1.5)
    assert batch.shape == (len(headings_rad), 2)
    for row, heading_rad, position in zip(batch, headings_rad, positions):
        spokes = GoldenSpokes(centre, heading_rad, n_points=7, spacing_m=1.5)
        assert tuple(row) == spokes.waypoint(position)
    np.testing.assert_allclose(
        spoke_headings_rad(headings_rad, 3),
        [GoldenSpokes(centre, h).spoke_heading_rad(3) for h in headings_rad],
    )


def test_end_of_spoke_is_the_centre_closing_it() -> None:
    n = 5
    positions = np.arange(0, 3 * 2 * n + 1)
    ends = end_of_spoke(positions, n)
    assert ends[0] == 0  # the initial centre ends nothing
    np.testing.assert_array_equal(ends[1 : 2 * n + 1], 2 * n)  # spoke 0, final centre included
    np.testing.assert_array_equal(ends[2 * n + 1 : 4 * n + 1], 4 * n)
    waypoints = spoke_waypoints_m((2.0, -1.0), 0.3, ends, n_points=n)
    np.testing.assert_allclose(waypoints, np.broadcast_to((2.0, -1.0), waypoints.shape), atol=1e-12)


def test_random_heading_is_seeded_and_in_range() -> None:
    a = GoldenSpokes.random((0.0, 0.0), np.random.default_rng(7))
    b = GoldenSpokes.random((0.0, 0.0), np.random.default_rng(7))
    assert a == b
    headings = [
        GoldenSpokes.random((0.0, 0.0), np.random.default_rng(seed)).heading_rad
        for seed in range(2000)
    ]
    assert min(headings) >= 0 and max(headings) < 2 * math.pi
    assert stats.kstest(headings, stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3


# --- moth chemotaxis ---------------------------------------------------------------------


def test_strict_increase_keeps_direction_without_drawing() -> None:
    rng = np.random.default_rng(1)
    direction = np.array([[0.6, 0.8], [-1.0, 0.0]])
    waypoints, new_direction = moth_step(
        [[1.0, 2.0], [0.0, 0.0]], [0.1, -np.inf], [0.2, 0.0], direction, SharedStream(rng),
        np.arange(2),
    )
    np.testing.assert_array_equal(new_direction, direction)
    np.testing.assert_allclose(waypoints, [[1.6, 2.8], [-1.0, 0.0]])
    assert rng.random() == np.random.default_rng(1).random()  # nothing was drawn


@pytest.mark.parametrize("reading", [0.3, 0.2999, 0.0])
def test_equal_or_lower_reading_draws_a_new_direction(reading: float) -> None:
    waypoints, direction = moth_step(
        [[1.0, 2.0]], [0.3], [reading], [[1.0, 0.0]], SharedStream(np.random.default_rng(5)),
        np.arange(1),
    )
    angle_rad = np.random.default_rng(5).uniform(0, 2 * math.pi)
    np.testing.assert_allclose(direction, [[math.cos(angle_rad), math.sin(angle_rad)]])
    assert math.dist(waypoints[0], (1.0, 2.0)) == pytest.approx(1.0)


def test_draws_are_one_per_redrawn_row_in_row_order() -> None:
    previous = np.array([0.5, 0.1, 0.5, 0.5, 0.1])
    reading = np.array([0.4, 0.2, 0.5, 0.6, 0.0])
    direction = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [np.nan, np.nan], [0.0, -1.0]])
    _, new = moth_step(np.zeros((5, 2)), previous, reading, direction,
                       SharedStream(np.random.default_rng(9)), np.arange(5))
    expected = random_directions(SharedStream(np.random.default_rng(9)), np.arange(4))
    # rows 0, 2, 3 (NaN) and 4 drew, in row order
    np.testing.assert_array_equal(new[[0, 2, 3, 4]], expected)
    np.testing.assert_array_equal(new[1], direction[1])
    # Drawing in two batches gives the same vectors as one batch.
    shared = SharedStream(np.random.default_rng(9))
    np.testing.assert_array_equal(
        np.vstack([random_directions(shared, [0]), random_directions(shared, [1, 2, 3])]),
        expected,
    )


def test_new_directions_are_uniform() -> None:
    _, direction = moth_step(
        np.zeros((5000, 2)), np.ones(5000), np.full(5000, 0.5), np.tile([1.0, 0.0], (5000, 1)),
        SharedStream(np.random.default_rng(2024)), np.arange(5000),
    )
    np.testing.assert_allclose(np.hypot(direction[:, 0], direction[:, 1]), 1.0)
    angles = np.arctan2(direction[:, 1], direction[:, 0]) % (2 * math.pi)
    assert stats.kstest(angles, stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3


def test_outward_directions() -> None:
    direction = outward_directions([[4.0, 6.0], [1.0, 2.0], [-2.0, 2.0]], (1.0, 2.0))
    np.testing.assert_allclose(direction[0], (0.6, 0.8))
    assert np.isnan(direction[1]).all()  # at the centre: none
    np.testing.assert_allclose(direction[2], (-1.0, 0.0))


# --- the golden-shifted spiral: no blind direction -----------------------------------------


def _max_gap_deg(spiral: ArchimedeanSpiral, n_waypoints: int) -> float:
    """The widest angular gap, degrees, between the directions of waypoints 1..n."""
    angles = np.sort(np.degrees(np.mod([spiral.angle_rad(i) for i in range(1, n_waypoints + 1)],
                                       2 * math.pi)))
    gaps = np.diff(np.concatenate((angles, [angles[0] + 360.0])))
    return float(gaps.max())


def test_the_paper_spiral_has_30_rays_whatever_its_length() -> None:
    paper = ArchimedeanSpiral((0.0, 0.0), 15.0)
    assert _max_gap_deg(paper, 30) == pytest.approx(12.0)
    assert _max_gap_deg(paper, 3000) == pytest.approx(12.0)  # the blind spots stay


def test_golden_spiral_gaps_shrink_with_waypoints() -> None:
    golden = ArchimedeanSpiral.for_formation((0.0, 0.0), 3, 3.0, "golden")
    paper = ArchimedeanSpiral.for_formation((0.0, 0.0), 3, 3.0)
    assert np.array_equal(golden.points(0, 30), paper.points(0, 30))  # the first turn's
    gaps = [_max_gap_deg(golden, 30 * k) for k in (2, 3, 5, 10, 30, 100)]
    assert all(b <= a + 1e-9 for a, b in zip(gaps, gaps[1:]))  # never wider
    assert gaps[2] < 12.0 / 2  # 5 turns: below half a ray gap
    assert gaps[3] < 12.0 / 4  # 10 turns: below a quarter
    assert gaps[-1] < 12.0 / 30  # 100 turns: every direction within 0.2 deg of a waypoint


@given(direction_deg=st.floats(0.0, 360.0, exclude_max=True))
def test_golden_spiral_comes_near_every_direction(direction_deg: float) -> None:
    golden = ArchimedeanSpiral((0.0, 0.0), 15.0, shift_rad=spiral_shift_rad("golden"))
    xy = golden.points(1, 3000)
    heading = np.degrees(np.arctan2(xy[:, 1], xy[:, 0]))
    off = np.abs(_wrapped(heading - direction_deg))
    assert off.min() < 0.25  # the paper's spiral misses by up to 6 deg


def _wrapped(angle_deg: np.ndarray) -> np.ndarray:
    return (angle_deg + 180) % 360 - 180


@given(i=st.integers(1, 10_000), r_s_m=st.floats(1.0, 100.0))
def test_golden_spiral_keeps_the_papers_radii_and_hops(i: int, r_s_m: float) -> None:
    paper = ArchimedeanSpiral((0.0, 0.0), r_s_m)
    golden = ArchimedeanSpiral((0.0, 0.0), r_s_m, shift_rad=spiral_shift_rad("golden"))
    assert math.hypot(*golden.point(i)) == pytest.approx(paper.radius_m(i), rel=1e-9)
    assert golden.radius_m(i) == paper.radius_m(i)
    assert golden.waypoints_to_radius(paper.radius_m(i)) == paper.waypoints_to_radius(
        paper.radius_m(i))
    # The angle from one waypoint to the next is 12 deg, and 12 deg * (1 + 1/phi) where a
    # revolution starts.
    step = golden.angle_rad(i) - golden.angle_rad(i - 1)
    expected = SPIRAL_STEP_RAD * (1 + 1 / GOLDEN_RATIO) if i % 30 == 0 else SPIRAL_STEP_RAD
    assert step == pytest.approx(expected)


def test_golden_points_equal_scalar_points() -> None:
    golden = ArchimedeanSpiral((3.0, -2.0), 9.0, shift_rad=spiral_shift_rad("golden"))
    xy = golden.points(0, 200)
    assert np.allclose(xy, [golden.point(i) for i in range(200)], rtol=0, atol=1e-9)


def test_the_default_spiral_is_the_papers_bit_for_bit() -> None:
    plain = ArchimedeanSpiral((1.0, 2.0), 15.0)
    named = ArchimedeanSpiral.for_formation((1.0, 2.0), 3, 3.0, "12deg")
    assert named == ArchimedeanSpiral((1.0, 2.0), 15.0, shift_rad=0.0)
    for i in (0, 1, 29, 30, 31, 777):
        phi = i * SPIRAL_STEP_RAD
        r = (15.0 / math.pi) * phi
        assert plain.point(i) == named.point(i) == (1.0 + r * math.cos(phi), 2.0 + r * math.sin(phi))


def test_unknown_spiral_angles_and_bad_shifts_are_refused() -> None:
    with pytest.raises(ValueError, match="12deg, golden"):
        spiral_shift_rad("fibonacci")
    with pytest.raises(ValueError, match="divides a turn"):
        ArchimedeanSpiral((0.0, 0.0), 15.0, step_rad=math.radians(7.0), shift_rad=0.1)
    from missions.locus.survey import LocusConfig

    with pytest.raises(ValueError, match="spiral angles"):
        LocusConfig(spiral="spokes")
