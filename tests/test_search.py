"""Tests for missions.search: the LoCUS spiral, MoBS golden spokes and moth steps."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from missions.search import (
    ArchimedeanSpiral,
    GoldenSpokes,
    MothState,
    moth_step,
    spiral_radius_for,
)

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


def test_cursor_walks_centre_then_spokes() -> None:
    spokes = GoldenSpokes((3.0, 4.0), heading_rad=1.0, n_points=5)
    cursor = spokes.cursor()
    assert cursor.next_waypoint() == (3.0, 4.0)
    walked = np.array([cursor.next_waypoint() for _ in range(3 * 10)])
    expected = np.vstack([spokes.spoke_waypoints(k) for k in range(3)])
    np.testing.assert_allclose(walked, expected, atol=1e-12)
    assert cursor.spoke_index == 3


def test_abandon_spoke_goes_to_centre_then_next_spoke() -> None:
    spokes = GoldenSpokes((0.0, 0.0), heading_rad=0.5, n_points=5)
    cursor = spokes.cursor()
    cursor.abandon_spoke()  # still at the start: nothing to give up
    assert cursor.position == 0
    for _ in range(1 + 10 + 3):  # centre, spoke 0, three waypoints into spoke 1
        cursor.next_waypoint()
    assert cursor.spoke_index == 1
    cursor.abandon_spoke()
    assert cursor.next_waypoint() == pytest.approx((0.0, 0.0), abs=1e-12)
    np.testing.assert_allclose(cursor.next_waypoint(), spokes.spoke_waypoints(2)[0], atol=1e-12)
    # On the spoke's final centre already: abandoning changes nothing.
    for _ in range(8):
        cursor.next_waypoint()
    before = cursor.position
    cursor.abandon_spoke()
    assert cursor.position == before
    assert cursor.peek() == pytest.approx((0.0, 0.0), abs=1e-12)


def test_cursor_copy_is_independent() -> None:
    cursor = GoldenSpokes((0.0, 0.0), heading_rad=0.0).cursor()
    cursor.next_waypoint()
    snapshot = copy.copy(cursor)
    cursor.next_waypoint()
    assert snapshot.position == 1
    assert snapshot.next_waypoint() == pytest.approx((1.0, 0.0))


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
    direction = (0.6, 0.8)
    waypoint, new_direction = moth_step((1.0, 2.0), 0.1, 0.2, direction, rng)
    assert new_direction == direction
    assert waypoint == pytest.approx((1.6, 2.8))
    assert rng.random() == np.random.default_rng(1).random()  # nothing was drawn


@pytest.mark.parametrize("reading", [0.3, 0.2999, 0.0])
def test_equal_or_lower_reading_draws_a_new_direction(reading: float) -> None:
    waypoint, direction = moth_step((1.0, 2.0), 0.3, reading, (1.0, 0.0), np.random.default_rng(5))
    angle_rad = np.random.default_rng(5).uniform(0, 2 * math.pi)
    assert direction == pytest.approx((math.cos(angle_rad), math.sin(angle_rad)))
    assert math.dist(waypoint, (1.0, 2.0)) == pytest.approx(1.0)


def test_new_directions_are_uniform() -> None:
    rng = np.random.default_rng(2024)
    angles = []
    for _ in range(5000):
        _, (dx, dy) = moth_step((0.0, 0.0), 1.0, 0.5, (1.0, 0.0), rng)
        assert math.hypot(dx, dy) == pytest.approx(1.0)
        angles.append(math.atan2(dy, dx) % (2 * math.pi))
    assert stats.kstest(angles, stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3


def test_five_consecutive_zeros_revert_to_spokes() -> None:
    rng = np.random.default_rng(3)
    moth = MothState(direction=(1.0, 0.0), previous_reading=0.4)
    position = (0.0, 0.0)
    for _ in range(4):
        position = moth.step(position, 0.0, rng)
        assert position is not None
    assert moth.step(position, 0.0, rng) is None


def test_non_zero_reading_resets_the_zero_count() -> None:
    rng = np.random.default_rng(4)
    moth = MothState(direction=(1.0, 0.0), previous_reading=0.4)
    position: tuple[float, float] | None = (0.0, 0.0)
    readings = [0.0] * 4 + [0.01] + [0.0] * 4 + [0.006, 0.0, 0.0]
    for reading in readings:
        assert position is not None
        position = moth.step(position, reading, rng)
    assert position is not None
    assert moth.zero_readings == 2


def test_readings_below_threshold_count_as_zero() -> None:
    rng = np.random.default_rng(5)
    moth = MothState(direction=(1.0, 0.0), previous_reading=430.0, contact_threshold=425.0)
    position: tuple[float, float] | None = (0.0, 0.0)
    for reading in [421.0, 420.5, 424.9, 420.0]:  # ppm, all below background + 5 ppm
        assert position is not None
        position = moth.step(position, reading, rng)
    assert position is not None
    assert moth.step(position, 422.0, rng) is None


def test_moth_state_follows_an_increasing_field() -> None:
    rng = np.random.default_rng(6)
    moth = MothState.outward((3.0, 4.0), (0.0, 0.0), reading=0.1, rng=rng)
    assert moth.direction == pytest.approx((0.6, 0.8))
    position = (3.0, 4.0)
    for n in range(1, 6):  # a field increasing along the outward direction
        position = moth.step(position, 0.1 + n * 0.01, rng)
        assert position == pytest.approx((3.0 + 0.6 * n, 4.0 + 0.8 * n))


def test_outward_from_the_centre_draws_a_direction() -> None:
    moth = MothState.outward((1.0, 1.0), (1.0, 1.0), 0.5, np.random.default_rng(8), step_m=2.0)
    assert math.hypot(*moth.direction) == pytest.approx(1.0)
    assert moth.step_m == 2.0


def test_moth_runs_are_reproducible_by_seed() -> None:
    def run(seed: int) -> list[tuple[float, float] | None]:
        rng = np.random.default_rng(seed)
        moth = MothState(direction=(0.0, 1.0), previous_reading=0.2)
        out: list[tuple[float, float] | None] = []
        position: tuple[float, float] | None = (0.0, 0.0)
        for reading in [0.1, 0.1, 0.3, 0.2, 0.0, 0.05]:
            assert position is not None
            position = moth.step(position, reading, rng)
            out.append(position)
        return out

    assert run(11) == run(11)
    assert run(11) != run(12)
