"""The experiment plume, the Dragonfly plume and the ppm sensor."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats

from mavlink_sim.plume import THRESHOLD, Co2Sensor, GaussianPlume, NormalisedPlume

pytestmark = pytest.mark.unit

SMOOTH = NormalisedPlume()
PERTURBED = NormalisedPlume(perturbed=True)

# Smooth centreline in closed form: with x' = d/5 the field is exp(-a/x')/x' times a
# constant, a = u H^2 / (4 K), maximal at x' = a.
A = 50_000 * 0.15**2 / (4 * 1000)
SMOOTH_MAX_D_M = 5 * A  # 1.40625 m


def reference_smooth(d_m: float, c_m: float) -> float:
    """The smooth field, normalised but neither cut nor thresholded, written out by hand."""
    if d_m <= 0:
        return 0.0
    x, y = d_m / 5, c_m / 5
    return (A / x) * math.exp(1 - (A + 12.5 * y**2) / x)


metres = st.floats(-300, 300, allow_nan=False)
angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)


# --- maximum -------------------------------------------------------------------------------


def test_smooth_maximum_is_about_1_4_m_downwind_on_the_centreline():
    x, y = SMOOTH.max_location_m
    assert x == pytest.approx(SMOOTH_MAX_D_M, abs=1e-6)
    assert round(x, 1) == 1.4
    assert y == 0.0
    assert SMOOTH.value(x, y) == pytest.approx(1.0, abs=1e-12)


def test_perturbed_maximum_is_about_1_9_m_downwind_and_is_the_global_maximum():
    x, y = PERTURBED.max_location_m
    assert round(x, 1) == 1.9
    assert y == 0.0
    assert PERTURBED.value(x, y) == pytest.approx(1.0, abs=1e-12)
    d = np.linspace(0, 10, 100_001)[1:]  # 0.1 mm brute force
    assert d[np.argmax(PERTURBED.value(d, 0.0))] == pytest.approx(x, abs=1e-4)


@pytest.mark.parametrize("plume", [SMOOTH, PERTURBED], ids=["smooth", "perturbed"])
def test_values_lie_in_unit_interval_with_one_at_the_maximum_only(plume):
    x, y = np.meshgrid(np.linspace(-5, 210, 1101), np.linspace(-25, 25, 501))
    values = plume.value(x, y)
    assert values.min() == 0.0
    assert values.max() <= 1.0
    assert plume.value(*plume.max_location_m) == pytest.approx(1.0, abs=1e-12)


def test_maximum_moves_with_source_and_wind():
    plume = NormalisedPlume(source_xy_m=(10.0, -20.0), wind_dir_rad=math.pi / 2)
    x, y = plume.max_location_m
    assert x == pytest.approx(10.0, abs=1e-12)
    assert y == pytest.approx(-20.0 + SMOOTH_MAX_D_M, abs=1e-6)
    assert plume.value(x, y) == pytest.approx(1.0, abs=1e-12)


# --- shape of the field ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("d_m", "doc_value"), [(10.0, 0.33), (50.0, 0.07), (100.0, 0.04)]
)
def test_centreline_values_match_reference_doc(d_m, doc_value):
    value = SMOOTH.value(d_m, 0.0)
    assert value == pytest.approx(reference_smooth(d_m, 0.0), rel=1e-9)
    assert round(float(value), 2) == doc_value


@pytest.mark.parametrize(
    ("d_m", "doc_width_m"), [(SMOOTH_MAX_D_M, 3.5), (10, 8), (50, 15), (100, 18), (200, 21)]
)
def test_width_of_the_nonzero_region_matches_reference_doc(d_m, doc_width_m):
    c = np.linspace(-20, 20, 40_001)  # 1 mm
    nonzero = c[SMOOTH.value(d_m, c) > 0]
    assert nonzero.max() - nonzero.min() == pytest.approx(doc_width_m, abs=0.5)


def test_off_centre_values_follow_the_formula_and_threshold():
    for d_m in (0.5, 1.40625, 7.0, 60.0, 150.0):
        c = np.linspace(-20, 20, 801)
        expected = np.array([reference_smooth(d_m, ci) for ci in c])
        expected[expected < THRESHOLD] = 0.0
        np.testing.assert_allclose(SMOOTH.value(d_m, c), expected, rtol=1e-9, atol=0)
        assert (expected == 0).any() and (expected > 0).any()


def test_values_below_threshold_are_zero():
    # Crosswind offset at 100 m downwind where the unthresholded value is 0.004, and 0.006.
    x = 100 / 5
    for target, expected in [(0.004, 0.0), (0.006, 0.006)]:
        y = math.sqrt(x / 12.5 * (1 - A / x - math.log(target * x / A)))
        assert reference_smooth(100.0, 5 * y) == pytest.approx(target)
        assert SMOOTH.value(100.0, 5 * y) == pytest.approx(expected)


def test_zero_beyond_200_m_downwind():
    assert SMOOTH.value(199.9, 0.0) > THRESHOLD  # the cut, not the threshold, ends it
    assert SMOOTH.value(200.01, 0.0) == 0.0
    assert PERTURBED.value(np.linspace(200.01, 400, 1000), 0.0).max() == 0.0


@given(d=st.floats(-300, 0), c=metres, perturbed=st.booleans())
def test_zero_upwind(d, c, perturbed):
    assert NormalisedPlume(perturbed=perturbed).value(d, c) == 0.0


@given(d=metres, c=st.floats(20.0, 1e6, exclude_min=True), sign=st.sampled_from([-1, 1]))
def test_zero_beyond_20_m_crosswind(d, c, sign):
    assert SMOOTH.value(d, sign * c) == 0.0
    assert PERTURBED.value(d, sign * c) == 0.0


@given(d=metres, c=metres)
def test_symmetric_across_the_centreline(d, c):
    assert SMOOTH.value(d, c) == SMOOTH.value(d, -c)


@given(x=metres, y=metres, angle=angles, perturbed=st.booleans())
def test_values_are_finite_and_normalised(x, y, angle, perturbed):
    value = NormalisedPlume((3.0, -4.0), angle, perturbed).value(x, y)
    assert value == 0.0 or THRESHOLD <= value <= 1.0


def test_perturbed_field_is_rippled_smooth_field_renormalised():
    d = np.linspace(0.3, 199, 5000)
    ratio = PERTURBED.value(d, 0.0) / SMOOTH.value(d, 0.0)
    ripple = 0.8 + 0.2 * np.sin(4 * d)
    np.testing.assert_allclose(ratio / ripple, ratio[0] / ripple[0], rtol=1e-9)


# --- frames ---------------------------------------------------------------------------------


def rotate(x, y, angle):
    return x * math.cos(angle) - y * math.sin(angle), x * math.sin(angle) + y * math.cos(angle)


@pytest.mark.parametrize("perturbed", [False, True])
def test_wind_at_90_degrees_is_the_plus_x_field_rotated(perturbed):
    rng = np.random.default_rng(90)
    x, y = rng.uniform(-30, 220, 200_000), rng.uniform(-30, 30, 200_000)
    east = NormalisedPlume(perturbed=perturbed)
    north = NormalisedPlume(wind_dir_rad=math.pi / 2, perturbed=perturbed)
    np.testing.assert_allclose(north.value(-y, x), east.value(x, y), rtol=1e-9, atol=1e-15)
    assert (east.value(x, y) > 0).sum() > 1000


@pytest.mark.parametrize("angle", [0.3, 2.0, -2.5, 4.0])
def test_any_wind_direction_and_source_is_a_rigid_motion(angle):
    rng = np.random.default_rng(7)
    x, y = rng.uniform(-30, 220, 100_000), rng.uniform(-30, 30, 100_000)
    source = (12.0, -34.0)
    plume = NormalisedPlume(source_xy_m=source, wind_dir_rad=angle, perturbed=True)
    wx, wy = rotate(x, y, angle)
    np.testing.assert_allclose(
        plume.value(wx + source[0], wy + source[1]), PERTURBED.value(x, y), rtol=1e-9, atol=1e-15
    )


def test_broadcasting():
    assert SMOOTH.value(np.zeros((3, 1)), np.zeros((1, 4))).shape == (3, 4)
    assert SMOOTH.value(np.linspace(1, 5, 5), 0.0).shape == (5,)
    scalar = SMOOTH.value(2.0, 0.0)
    assert np.ndim(scalar) == 0 and isinstance(scalar, float)
    assert GaussianPlume().value(np.ones((2, 1)), np.ones(3)).shape == (2, 3)


# --- random plumes --------------------------------------------------------------------------


def test_random_plume_is_determined_by_seed():
    a = NormalisedPlume.random(np.random.default_rng(11), perturbed=True)
    b = NormalisedPlume.random(np.random.default_rng(11), perturbed=True)
    c = NormalisedPlume.random(np.random.default_rng(12), perturbed=True)
    assert a == b
    assert a != c
    assert a.perturbed and a.wind_dir_rad == 0.0


def test_random_source_is_uniform_in_the_disc():
    rng = np.random.default_rng(2024)
    centre = (5.0, -3.0)
    sources = np.array(
        [NormalisedPlume.random(rng, 100.0, centre_m=centre).source_xy_m for _ in range(4000)]
    )
    dx, dy = (sources - centre).T
    r = np.hypot(dx, dy)
    assert r.max() <= 100.0
    # Uniform in area: (r/R)^2 and the bearing are uniform on [0, 1).
    assert stats.kstest((r / 100.0) ** 2, "uniform").pvalue > 0.001
    assert stats.kstest(np.arctan2(dy, dx) / (2 * np.pi) % 1.0, "uniform").pvalue > 0.001


# --- ppm sensor -----------------------------------------------------------------------------


def test_dragonfly_plume_peak_and_downwind_only():
    plume = GaussianPlume()
    # Centreline maximum at d = u h^2 / (4 k) = 0.5 m: q / (2 pi k d) / e.
    assert plume.value(0.5, 0.0) == pytest.approx(5000 / (2 * math.pi * 2 * 0.5) / math.e)
    d = np.linspace(0.01, 5, 5000)
    assert d[np.argmax(plume.value(d, 0.0))] == pytest.approx(0.5, abs=1e-3)
    assert plume.value(-0.5, 0.0) == 0.0
    rotated = GaussianPlume(source_xy_m=(1.0, 1.0), wind_dir_rad=math.pi)
    assert rotated.value(0.5, 1.0) == pytest.approx(plume.value(0.5, 0.0))


def test_sensor_reads_background_far_from_the_plume():
    for field, ppm_per_unit in [(GaussianPlume(), 1.0), (NormalisedPlume(), 800.0)]:
        sensor = Co2Sensor(field, ppm_per_unit=ppm_per_unit)
        np.testing.assert_array_equal(sensor.co2_ppm(np.full(4, -50.0), 0.0), 420.0)
        assert sensor.co2_ppm(300.0, 200.0) == pytest.approx(420.0, abs=1e-6)
    assert Co2Sensor(NormalisedPlume(), ppm_per_unit=800.0).co2_ppm(300.0, 0.0) == 420.0
    assert Co2Sensor(GaussianPlume(), background_ppm=415.0).co2_ppm(-1.0, 3.0) == 415.0


def test_sensor_scales_the_normalised_plume_to_ppm():
    plume = NormalisedPlume(source_xy_m=(3.0, 4.0))
    sensor = Co2Sensor(plume, ppm_per_unit=800.0)
    assert sensor.co2_ppm(*plume.max_location_m) == pytest.approx(1220.0)
    assert sensor.co2_ppm(13.0, 4.0) == pytest.approx(420.0 + 800.0 * plume.value(13.0, 4.0))


def test_sensor_adds_gaussian_plume_to_background():
    sensor = Co2Sensor(GaussianPlume())
    assert sensor.co2_ppm(0.5, 0.0) == pytest.approx(420.0 + GaussianPlume().value(0.5, 0.0))


def test_sensor_noise_statistics_and_seed():
    sensor = Co2Sensor(GaussianPlume(), noise_std_ppm=2.5)
    x = np.full(100_000, -10.0)  # upwind: pure background
    reads = sensor.co2_ppm(x, 0.0, np.random.default_rng(5))
    assert reads.shape == x.shape
    standard_error = 2.5 / math.sqrt(x.size)
    assert abs(reads.mean() - 420.0) < 4 * standard_error
    assert reads.std() == pytest.approx(2.5, rel=0.02)
    assert stats.normaltest(reads).pvalue > 0.001
    np.testing.assert_array_equal(reads, sensor.co2_ppm(x, 0.0, np.random.default_rng(5)))
    assert np.ndim(sensor.co2_ppm(0.0, 0.0, np.random.default_rng(5))) == 0


def test_sensor_noise_needs_a_generator_and_a_valid_std():
    with pytest.raises(ValueError, match="Generator"):
        Co2Sensor(GaussianPlume(), noise_std_ppm=1.0).co2_ppm(0.0, 0.0)
    with pytest.raises(ValueError, match="noise_std_ppm"):
        Co2Sensor(GaussianPlume(), noise_std_ppm=-1.0)
