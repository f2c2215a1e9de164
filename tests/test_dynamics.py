"""Point-mass hops: closed-form durations and positions."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from missions.dynamics import PointMass

pytestmark = pytest.mark.unit

body = PointMass(5.0, 2.5)


def test_durations_of_short_and_long_hops():
    # 1 m never reaches 5 m/s: triangle, 2 sqrt(d / a).
    assert body.duration_s(1.0) == pytest.approx(2 * np.sqrt(1 / 2.5))
    # 10 m is exactly enough to reach and shed full speed: d/v + v/a = 2 + 2.
    assert body.duration_s(10.0) == pytest.approx(4.0)
    assert body.duration_s(100.0) == pytest.approx(100 / 5 + 5 / 2.5)
    assert body.duration_s(0.0) == 0.0


@pytest.mark.parametrize("d", [0.5, 2.0, 9.0, 10.0, 25.0])
def test_profile_respects_the_limits_and_starts_and_ends_at_rest(d):
    total = float(body.duration_s(d))
    t = np.linspace(0.0, total, 20001)
    s = body.travelled_m(d, t)
    v = np.gradient(s, t)
    a = np.gradient(v, t)
    assert s[0] == 0.0 and s[-1] == pytest.approx(d)
    assert v.max() <= body.max_speed_m_s * (1 + 1e-3)
    assert np.abs(a[5:-5]).max() <= body.max_accel_m_s2 * 1.01
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3
    # Bang-bang optimal: it reaches full speed whenever the hop is long enough.
    assert v.max() == pytest.approx(min(body.max_speed_m_s, np.sqrt(d * body.max_accel_m_s2)),
                                    rel=1e-3)


@given(st.floats(0.01, 500.0), st.floats(0.0, 1.0))
def test_travelled_is_monotone_and_inverts(d, frac):
    total = float(body.duration_s(d))
    t = frac * total
    s = float(body.travelled_m(d, t))
    assert 0.0 <= s <= d + 1e-9
    assert float(body.time_to_travel_s(d, s)) == pytest.approx(t, abs=1e-6 * max(total, 1))
    assert float(body.travelled_m(d, min(t + 1e-3, total))) >= s - 1e-12
    assert float(body.travelled_m(d, total)) == pytest.approx(d)


def test_limits_are_checked():
    with pytest.raises(ValueError):
        PointMass(0.0, 1.0)
    with pytest.raises(ValueError):
        PointMass(1.0, float("nan"))
