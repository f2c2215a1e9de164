"""Tests for missions.gradient: the plane fit, the reading window and the gradient step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import stats

from missions.gradient import FitIssue, PlaneFit, ReadingWindow, fit_plane, gradient_step

pytestmark = pytest.mark.unit

coefficients = st.floats(-100.0, 100.0, allow_nan=False)


def _triangle_area_m2(xy: np.ndarray) -> float:
    """Largest area of a triangle of the points (a non-collinearity measure independent of
    the code's singular values)."""
    best = 0.0
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            u = xy[j] - xy[i]
            cross = u[0] * (xy[:, 1] - xy[i, 1]) - u[1] * (xy[:, 0] - xy[i, 0])
            best = max(best, float(np.abs(cross).max()) / 2)
    return best


# --- plane fit ---------------------------------------------------------------------------


def test_fit_of_three_points_by_hand() -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    fit = fit_plane(xy, np.array([1.0, 3.0, -2.0]))  # c = 1 + 2x - 3y
    assert fit.well_posed and fit.issue is None
    assert fit.coefficients == pytest.approx((1.0, 2.0, -3.0), abs=1e-12)
    assert fit.gradient == pytest.approx((2.0, -3.0), abs=1e-12)
    assert fit.unit_gradient == pytest.approx((2 / math.sqrt(13), -3 / math.sqrt(13)))
    assert fit.value_at(2.0, 2.0) == pytest.approx(1.0 + 4.0 - 6.0)


@given(
    b=st.tuples(coefficients, coefficients, coefficients),
    xy=hnp.arrays(float, st.tuples(st.integers(3, 30), st.just(2)), elements=st.floats(-50, 50)),
)
def test_fit_recovers_random_planes(b: tuple[float, float, float], xy: np.ndarray) -> None:
    spread_m = float(np.ptp(xy, axis=0).max())
    assume(spread_m > 0.1 and _triangle_area_m2(xy) > 1e-3 * spread_m**2)
    assume(math.hypot(b[1], b[2]) > 1e-3)
    values = b[0] + b[1] * xy[:, 0] + b[2] * xy[:, 1]
    fit = fit_plane(xy, values)
    assert fit.well_posed
    assert fit.coefficients == pytest.approx(b, rel=1e-6, abs=1e-6)
    assert fit.n_readings == len(xy)


def test_fit_is_least_squares_on_noisy_readings() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10, 10, size=(40, 2))
    values = 5 + 0.3 * xy[:, 0] - 0.7 * xy[:, 1] + rng.normal(0, 0.5, 40)
    design = np.column_stack([np.ones(40), xy])
    expected, *_ = np.linalg.lstsq(design, values, rcond=None)  # the textbook normal form
    assert fit_plane(xy, values).coefficients == pytest.approx(tuple(expected), rel=1e-9)


@given(
    offset=st.tuples(st.floats(-2e5, 2e5), st.floats(-2e5, 2e5)),
    b=st.tuples(coefficients, coefficients),
)
def test_fit_is_accurate_far_from_the_origin(
    offset: tuple[float, float], b: tuple[float, float]
) -> None:
    assume(math.hypot(*b) > 1e-2)
    # A 3 m formation: the centre and four slots on a circle.
    slots = np.array([[0, 0], [3, 0], [0, 3], [-3, 0], [0, -3]], dtype=float)
    xy = slots + np.asarray(offset)
    values = 420.0 + b[0] * (xy[:, 0] - offset[0]) + b[1] * (xy[:, 1] - offset[1])
    fit = fit_plane(xy, values)
    assert fit.well_posed
    assert fit.gradient == pytest.approx(b, rel=1e-8, abs=1e-8)
    assert fit.value_at(offset[0] + 1, offset[1] + 2) == pytest.approx(
        420.0 + b[0] + 2 * b[1], rel=1e-10
    )


def test_fit_around_1e5_m() -> None:
    xy = np.array([[1e5, 1e5], [1e5 + 3, 1e5], [1e5, 1e5 + 3], [1e5 - 3, 1e5 - 1]])
    values = 0.01 * (xy[:, 0] - 1e5) + 0.02 * (xy[:, 1] - 1e5)
    fit = fit_plane(xy, values)
    assert fit.well_posed
    assert fit.gradient == pytest.approx((0.01, 0.02), rel=1e-9)


@given(
    start=st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5)),
    angle_rad=st.floats(0, 2 * math.pi),
    t=hnp.arrays(float, st.integers(3, 20), elements=st.floats(-10, 10)),
)
# A 10 um spread far from the origin: the rounding of the centroid alone looks like a
# 7e-12 m sideways spread, more than 1e-6 of the spread.
@example(start=(0.0, 52429.58900473287), angle_rad=0.0, t=np.array([1e-5, 0, 0, 0, 0]))
def test_collinear_positions_are_ill_posed(
    start: tuple[float, float], angle_rad: float, t: np.ndarray
) -> None:
    xy = np.column_stack(
        [start[0] + t * math.cos(angle_rad), start[1] + t * math.sin(angle_rad)]
    )
    fit = fit_plane(xy, 1.0 + t)  # increases along the line
    assert not fit.well_posed
    assert fit.issue is FitIssue.COLLINEAR
    assert fit.unit_gradient is None


def test_a_thin_triangle_is_still_well_posed() -> None:
    xy = np.array([[0.0, 0.0], [3.0, 0.0], [1.5, 0.01]])
    assert fit_plane(xy, np.array([0.0, 1.0, 0.5])).well_posed


@pytest.mark.parametrize("n", [0, 1, 2])
def test_fewer_than_three_readings_are_ill_posed(n: int) -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0]])[:n]
    fit = fit_plane(xy, np.arange(n, dtype=float))
    assert fit.issue is FitIssue.TOO_FEW_READINGS
    assert not fit.well_posed and fit.unit_gradient is None
    assert fit.n_readings == n


@pytest.mark.parametrize("level", [0.0, 0.1, 420.0])
def test_flat_field_has_zero_gradient(level: float) -> None:
    xy = np.random.default_rng(1).uniform(-5, 5, size=(10, 2))
    fit = fit_plane(xy, np.full(10, level))
    assert fit.issue is FitIssue.ZERO_GRADIENT
    assert fit.unit_gradient is None


def test_fit_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        fit_plane(np.zeros((3, 2)), np.zeros(4))
    with pytest.raises(ValueError):
        fit_plane(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, math.nan]]), np.zeros(3))


# --- reading window ----------------------------------------------------------------------

readings = st.lists(
    st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(0, 1)), max_size=60
)


@given(capacity=st.integers(1, 40), items=readings)
def test_window_keeps_exactly_the_last_n(
    capacity: int, items: list[tuple[float, float, float]]
) -> None:
    window = ReadingWindow(capacity)
    for x_m, y_m, value in items:
        window.add(x_m, y_m, value)
    kept = items[-capacity:] if items else []
    assert len(window) == len(kept) == min(capacity, len(items))
    assert window.xy_m.shape == (len(kept), 2)
    assert window.xy_m.tolist() == [[x, y] for x, y, _ in kept]
    assert window.values.tolist() == [v for _, _, v in kept]


@given(capacity=st.integers(1, 40), new_capacity=st.integers(1, 40), items=readings)
def test_window_resize_keeps_the_newest(
    capacity: int, new_capacity: int, items: list[tuple[float, float, float]]
) -> None:
    window = ReadingWindow(capacity)
    window.add_many(np.array([i[:2] for i in items]).reshape(-1, 2), [i[2] for i in items])
    window.resize(new_capacity)
    kept = items[-capacity:][-new_capacity:] if items else []
    assert window.capacity == new_capacity
    assert window.values.tolist() == [v for _, _, v in kept]
    window.add(0.0, 0.0, 2.0)
    assert len(window) == min(len(kept) + 1, new_capacity)
    assert window.values[-1] == 2.0


def test_window_copy_is_independent_and_fits() -> None:
    window = ReadingWindow(4)
    window.add_many([[0, 0], [1, 0], [0, 1]], [1.0, 3.0, -2.0])
    snapshot = window.copy()
    window.add(5.0, 5.0, 0.0)
    assert len(snapshot) == 3 and len(window) == 4
    assert snapshot.fit().coefficients == pytest.approx((1.0, 2.0, -3.0))
    window.clear()
    assert len(window) == 0 and window.fit().issue is FitIssue.TOO_FEW_READINGS


def test_window_rejects_bad_capacity_and_shapes() -> None:
    with pytest.raises(ValueError):
        ReadingWindow(0)
    with pytest.raises(ValueError):
        ReadingWindow(3).resize(0)
    with pytest.raises(ValueError):
        ReadingWindow(3).add_many([[0.0, 0.0]], [1.0, 2.0])


# --- gradient step -----------------------------------------------------------------------


def _fit_along(angle_rad: float) -> PlaneFit:
    xy = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [-3.0, 0.0], [0.0, -3.0]])
    values = 0.2 + 0.05 * (math.cos(angle_rad) * xy[:, 0] + math.sin(angle_rad) * xy[:, 1])
    return fit_plane(xy, values)


@given(
    seed=st.integers(0, 2**32 - 1),
    angle_rad=st.floats(0, 2 * math.pi),
    current=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
)
def test_step_is_2_m_up_the_gradient(
    seed: int, angle_rad: float, current: tuple[float, float]
) -> None:
    fit = _fit_along(angle_rad)
    next_m, rotation_rad = gradient_step(current, fit, np.random.default_rng(seed))
    step = np.subtract(next_m, current)
    assert 1.9 - 1e-9 <= np.linalg.norm(step) <= 2.1 + 1e-9
    offset = step - 2.0 * np.array([math.cos(angle_rad), math.sin(angle_rad)])
    assert np.linalg.norm(offset) <= 0.1 + 1e-9
    assert fit.value_at(*next_m) > fit.value_at(*current)
    assert 0.0 <= rotation_rad < math.pi / 4


def test_jitter_is_uniform_over_the_disc_and_rotation_over_45_deg() -> None:
    rng = np.random.default_rng(20240601)
    fit = _fit_along(0.0)
    draws = [gradient_step((0.0, 0.0), fit, rng) for _ in range(20_000)]
    offsets = np.array([d[0] for d in draws]) - np.array([2.0, 0.0])
    rotations_deg = np.degrees([d[1] for d in draws])
    r_m = np.linalg.norm(offsets, axis=1)
    # Area-uniform in a disc of 0.1 m: P(r < s) = (s / 0.1)^2, so (r / 0.1)^2 ~ U[0, 1).
    assert r_m.max() <= 0.1
    assert stats.kstest((r_m / 0.1) ** 2, "uniform").pvalue > 1e-3
    assert np.mean(r_m < 0.05) == pytest.approx(0.25, abs=0.015)
    angles = np.arctan2(offsets[:, 1], offsets[:, 0]) % (2 * math.pi)
    assert stats.kstest(angles, stats.uniform(0, 2 * math.pi).cdf).pvalue > 1e-3
    assert np.abs(offsets.mean(axis=0)).max() < 0.003  # unbiased, unlike the 2020 code
    assert rotations_deg.min() >= 0.0 and rotations_deg.max() < 45.0
    assert stats.kstest(rotations_deg, stats.uniform(0, 45).cdf).pvalue > 1e-3


def test_step_is_reproducible_by_seed() -> None:
    fit = _fit_along(1.0)
    a = gradient_step((1.0, 2.0), fit, np.random.default_rng(42))
    b = gradient_step((1.0, 2.0), fit, np.random.default_rng(42))
    c = gradient_step((1.0, 2.0), fit, np.random.default_rng(43))
    assert a == b
    assert a != c


def test_step_parameters_are_configurable() -> None:
    fit = _fit_along(math.pi / 2)
    next_m, rotation_rad = gradient_step(
        (1.0, 1.0), fit, np.random.default_rng(0), step_m=1.0, jitter_m=0.0, max_rotation_rad=0.0
    )
    assert next_m == pytest.approx((1.0, 2.0), abs=1e-12)
    assert rotation_rad == 0.0
    _, rotation_rad = gradient_step(
        (0.0, 0.0), fit, np.random.default_rng(0), max_rotation_rad=math.radians(22.5)
    )
    assert 0.0 <= rotation_rad < math.radians(22.5)


def test_step_refuses_an_ill_posed_fit() -> None:
    flat = fit_plane(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), np.zeros(3))
    with pytest.raises(ValueError):
        gradient_step((0.0, 0.0), flat, np.random.default_rng(0))
