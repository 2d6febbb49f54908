"""The limit-cycle velocity field: analytic J and J' against finite differences."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from slave.field import LimitCycleField
from tests.tiers import examples

coord = st.floats(-1.5, 1.5, allow_nan=False)


@given(coord, coord, coord)
@settings(max_examples=examples(50))
def test_jacobian_matches_central_differences(x, y, z):
    f = LimitCycleField()
    p = np.array([x, y, z])
    h = 1e-6
    fd = np.column_stack(
        [
            (np.array(f.velocity(tuple(p + h * e))) - np.array(f.velocity(tuple(p - h * e))))
            / (2 * h)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(np.array(f.jacobian(tuple(p))).reshape(3, 3), fd, atol=1e-7)


@given(coord, coord, coord, coord, coord, coord)
@settings(max_examples=examples(50))
def test_jacobian_rate_matches_central_differences(x, y, z, u, v, w):
    f = LimitCycleField(radius_m=0.7, omega=1.3, kappa=0.8)
    p, pd = np.array([x, y, z]), np.array([u, v, w])
    h = 1e-6
    fd = (np.array(f.jacobian(tuple(p + h * pd))) - np.array(f.jacobian(tuple(p - h * pd)))) / (
        2 * h
    )
    np.testing.assert_allclose(f.jacobian_rate(tuple(p), tuple(pd)), fd, atol=1e-7)


def test_the_circle_is_the_limit_cycle():
    f = LimitCycleField()
    for th in np.linspace(0, 2 * np.pi, 13):
        p = (0.9 * math.cos(th), 0.9 * math.sin(th), -1.0)
        v = np.array(f.velocity(p))
        assert abs(v @ np.array(p[:2] + (0.0,))) < 1e-12  # tangent
        assert abs(np.linalg.norm(v) - 0.9) < 1e-12  # speed w r
    inside, outside = f.velocity((0.3, 0.0, -1.0)), f.velocity((1.5, 0.0, -1.0))
    assert inside[0] > 0 and outside[0] < 0  # both flow toward the circle
    assert f.velocity((0.0, 0.0, -0.4))[2] < 0  # too low: climb (z' < 0 in NED)
