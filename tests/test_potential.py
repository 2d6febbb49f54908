"""Obstacle potentials: closed forms, finite-difference checks of every derivative, C^3 at d0,
clearance, validation and the Proposition 1 sizing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from slave.potential import (
    ColumnObstacle,
    PotentialSum,
    SphereObstacle,
    check_proposition1,
    standoff_distance_m,
)
from tests.tiers import examples

C, D0, R = 100.0, 0.65, 0.3

SPHERE = SphereObstacle(centre_m=(0.2, -0.1, -1.0))
COLUMN = ColumnObstacle(axis_xy_m=(-0.3, 0.4))
# A sphere, a column and a smaller, stiffer sphere whose influence regions overlap.
FIELD = PotentialSum(
    (
        SphereObstacle(centre_m=(0.3, 0.0, -1.0)),
        ColumnObstacle(axis_xy_m=(-0.2, 0.1)),
        SphereObstacle(centre_m=(0.0, 0.3, -0.6), radius_m=0.1, influence_m=0.4, gain=300.0),
    )
)

H_GRAD = 1e-6
H_HESS = 1e-5


def fd_gradient(pot, p):
    p = np.asarray(p, dtype=float)
    out = np.zeros(3)
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = H_GRAD
        out[i] = (pot.value(p + dp) - pot.value(p - dp)) / (2 * H_GRAD)
    return out


def fd_hessian(pot, p):
    p = np.asarray(p, dtype=float)
    out = np.zeros((3, 3))
    for j in range(3):
        dp = np.zeros(3)
        dp[j] = H_HESS
        out[:, j] = (np.array(pot.gradient(p + dp)) - np.array(pot.gradient(p - dp))) / (2 * H_HESS)
    return out


def fd_hessian_rate(pot, p, v):
    p, v = np.asarray(p, dtype=float), np.asarray(v, dtype=float)
    hp = np.array(pot.hessian(p + H_HESS * v)).reshape(3, 3)
    hm = np.array(pot.hessian(p - H_HESS * v)).reshape(3, 3)
    return (hp - hm) / (2 * H_HESS)


def assert_close(actual, expected, rtol=1e-6, atol=1e-7):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    scale = 1.0 + np.max(np.abs(expected))
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=atol * scale)


distances = st.floats(0.15, D0 - 1e-3)
angles = st.floats(0.0, 2 * math.pi)
polar = st.floats(0.05, math.pi - 0.05)
velocities = st.tuples(*(st.floats(-2.0, 2.0),) * 3)


@st.composite
def sphere_points(draw):
    d, th, ph = draw(distances), draw(polar), draw(angles)
    c = SPHERE.centre_m
    return (
        c[0] + d * math.sin(th) * math.cos(ph),
        c[1] + d * math.sin(th) * math.sin(ph),
        c[2] + d * math.cos(th),
    )


@st.composite
def column_points(draw):
    d, ph, z = draw(distances), draw(angles), draw(st.floats(-3.0, 0.0))
    a = COLUMN.axis_xy_m
    return (a[0] + d * math.cos(ph), a[1] + d * math.sin(ph), z)


@st.composite
def field_points(draw):
    p = (draw(st.floats(-0.7, 0.8)), draw(st.floats(-0.5, 0.8)), draw(st.floats(-1.6, -0.3)))
    # Keep away from the centres/axes, where derivatives grow like 1/d and FD loses accuracy.
    for ob in FIELD.obstacles:
        assume(ob.clearance(p) + ob.radius_m > 0.15)
    assume(FIELD.value(p) > 0.0)
    return p


CASES = [(SPHERE, sphere_points()), (COLUMN, column_points()), (FIELD, field_points())]


@pytest.mark.parametrize(("pot", "points"), CASES, ids=["sphere", "column", "sum"])
def test_gradient_matches_finite_differences(pot, points):
    @settings(max_examples=examples(150), deadline=None)
    @given(points)
    def check(p):
        assert_close(pot.gradient(p), fd_gradient(pot, p))

    check()


@pytest.mark.parametrize(("pot", "points"), CASES, ids=["sphere", "column", "sum"])
def test_hessian_matches_finite_differences_and_is_symmetric(pot, points):
    @settings(max_examples=examples(150), deadline=None)
    @given(points)
    def check(p):
        h = np.array(pot.hessian(p)).reshape(3, 3)
        assert_close(h, fd_hessian(pot, p))
        np.testing.assert_allclose(h, h.T, rtol=0, atol=1e-12)

    check()


@pytest.mark.parametrize(("pot", "points"), CASES, ids=["sphere", "column", "sum"])
def test_hessian_rate_matches_finite_differences(pot, points):
    @settings(max_examples=examples(150), deadline=None)
    @given(points, velocities)
    def check(p, v):
        dh = np.array(pot.hessian_rate(p, v)).reshape(3, 3)
        assert_close(dh, fd_hessian_rate(pot, p, v), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(dh, dh.T, rtol=0, atol=1e-9)

    check()


def test_sphere_closed_form():
    ob = SphereObstacle(centre_m=(0.0, 0.0, 0.0))
    p, e, d = (0.5, 0.0, 0.0), D0 - 0.5, 0.5
    assert ob.value(p) == pytest.approx(C / 4 * e**4, rel=1e-14)
    assert_close(ob.gradient(p), (-C * e**3, 0.0, 0.0), rtol=1e-14, atol=0)
    g = -C * e**3 / d  # tangential curvature f'/d: the potential is concave sideways
    assert_close(ob.hessian(p), (3 * C * e**2, 0, 0, 0, g, 0, 0, 0, g), rtol=1e-14, atol=0)
    # Moving radially at 1 m/s, only the radial-radial entry changes at f''' = -6 c e, and the
    # tangential ones at d/dd (f'/d) = (f'' - f'/d) / d.
    dh = ob.hessian_rate(p, (1.0, 0.0, 0.0))
    gd = (3 * C * e**2 - g) / d
    assert_close(dh, (-6 * C * e, 0, 0, 0, gd, 0, 0, 0, gd), rtol=1e-13, atol=0)


def test_column_is_vertical_and_closed_form():
    ob = ColumnObstacle(axis_xy_m=(1.0, 2.0))
    e, d = D0 - 0.4, 0.4
    for z in (-7.0, -1.0, 0.0):
        p = (1.0, 2.4, z)
        assert ob.value(p) == pytest.approx(C / 4 * e**4, rel=1e-14)
        assert_close(ob.gradient(p), (0.0, -C * e**3, 0.0), rtol=1e-14, atol=0)
        g = -C * e**3 / d
        assert_close(ob.hessian(p), (g, 0, 0, 0, 3 * C * e**2, 0, 0, 0, 0), rtol=1e-14, atol=0)
        assert ob.clearance(p) == pytest.approx(0.1, abs=1e-15)
    # Vertical motion changes nothing; horizontal motion does.
    assert ob.hessian_rate((1.0, 2.4, -1.0), (0.0, 0.0, 5.0)) == (0.0,) * 9
    assert ob.hessian_rate((1.0, 2.4, -1.0), (0.0, 1.0, 0.0))[4] == pytest.approx(-6 * C * e)


def test_sum_adds_the_obstacles():
    p, v = (0.0, 0.1, -0.9), (0.3, -0.7, 1.1)
    assert FIELD.value(p) == pytest.approx(sum(ob.value(p) for ob in FIELD.obstacles))
    for method, args in (("gradient", (p,)), ("hessian", (p,)), ("hessian_rate", (p, v))):
        parts = np.sum([np.array(getattr(ob, method)(*args)) for ob in FIELD.obstacles], axis=0)
        assert np.linalg.norm(parts) > 0.1
        assert_close(getattr(FIELD, method)(*args), parts, rtol=1e-14, atol=0)


@pytest.mark.parametrize("ob", [SPHERE, COLUMN], ids=["sphere", "column"])
def test_c3_at_influence_distance(ob):
    """Derivative k vanishes like (d0 - d)^(4 - k) as d -> d0 from inside, and is 0 outside:
    a (d0 - d)^3 profile would leave the third derivative with a jump there."""
    if isinstance(ob, SphereObstacle):
        centre, u = np.array(ob.centre_m), np.array([0.6, 0.0, 0.8])
    else:
        centre, u = np.array([*ob.axis_xy_m, -1.0]), np.array([0.6, 0.8, 0.0])
    v = 1.5 * u + np.array([0.0, 0.0, 0.3])
    for eps in (1e-2, 1e-3, 1e-4):
        inside, outside = centre + (D0 - eps) * u, centre + (D0 + eps) * u
        assert ob.value(outside) == 0.0
        assert ob.gradient(outside) == (0.0, 0.0, 0.0)
        assert ob.hessian(outside) == (0.0,) * 9
        assert ob.hessian_rate(outside, v) == (0.0,) * 9
        assert ob.value(inside) == pytest.approx(C / 4 * eps**4, rel=1e-6)
        assert np.linalg.norm(ob.gradient(inside)) == pytest.approx(C * eps**3, rel=1e-6)
        # Radial curvature f'' = 3 c e^2, and its rate f''' (u . v) with f''' = -6 c e.
        h = np.array(ob.hessian(inside)).reshape(3, 3)
        assert u @ h @ u == pytest.approx(3 * C * eps**2, rel=1e-6)
        dh = np.array(ob.hessian_rate(inside, v)).reshape(3, 3)
        assert u @ dh @ u == pytest.approx(-6 * C * eps * (u @ v), rel=1e-6)
        assert np.max(np.abs(dh)) < 2 * 6 * C * eps * np.linalg.norm(v)


def test_clearance():
    sphere = SphereObstacle(centre_m=(1.0, 0.0, -1.0), radius_m=0.5, influence_m=1.0)
    assert sphere.clearance((1.0, 2.0, -1.0)) == pytest.approx(1.5)
    assert sphere.clearance((1.0, 0.0, -1.3)) == pytest.approx(-0.2)
    column = ColumnObstacle(axis_xy_m=(0.0, 0.0))
    assert column.clearance((3.0, 4.0, -100.0)) == pytest.approx(5.0 - R)
    both = PotentialSum((sphere, column))
    assert both.clearance((1.0, 0.9, -1.0)) == pytest.approx(0.4)
    assert both.clearance((0.1, 0.0, -1.0)) == pytest.approx(-0.2)
    assert PotentialSum().clearance((0.0, 0.0, 0.0)) == math.inf


def test_accepts_any_sequence_and_returns_python_floats():
    p = np.array([-0.3, 0.8, -2.0])
    for arg in (p, list(p), tuple(p)):
        for out in (COLUMN.gradient(arg), COLUMN.hessian(arg), FIELD.hessian_rate(arg, p)):
            assert isinstance(out, tuple)
            assert all(type(x) is float for x in out)
        assert COLUMN.gradient(arg) == COLUMN.gradient(tuple(float(x) for x in p))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"radius_m": 0.0}, "radius_m"),
        ({"radius_m": -1.0}, "radius_m"),
        ({"radius_m": math.nan}, "radius_m"),
        ({"influence_m": 0.3}, "influence_m"),
        ({"influence_m": 0.2}, "influence_m"),
        ({"gain": 0.0}, "gain"),
        ({"gain": math.inf}, "gain"),
        ({"gain": "100"}, "gain"),
    ],
)
def test_invalid_fields_are_rejected_by_name(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SphereObstacle(centre_m=(0.0, 0.0, 0.0), **kwargs)
    with pytest.raises(ValueError, match=field):
        ColumnObstacle(axis_xy_m=(0.0, 0.0), **kwargs)


def test_invalid_positions_are_rejected_by_name():
    with pytest.raises(ValueError, match="centre_m"):
        SphereObstacle(centre_m=(0.0, 0.0))
    with pytest.raises(ValueError, match="centre_m"):
        SphereObstacle(centre_m=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="axis_xy_m"):
        ColumnObstacle(axis_xy_m=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"obstacles\[1\]"):
        PotentialSum((COLUMN, "column"))


def test_standoff_closed_form_and_gradient_there():
    column = ColumnObstacle(axis_xy_m=(0.0, 0.0))
    # c (d0 - d)^3 = eta q_max = 0.8  ->  d0 - d = 0.2
    d = standoff_distance_m(column, 10.0, 0.08)
    assert d == pytest.approx(0.45, abs=1e-12)
    assert np.linalg.norm(column.gradient((d, 0.0, -1.0))) == pytest.approx(0.8, rel=1e-9)
    assert np.linalg.norm(column.gradient((d - 1e-3, 0.0, -1.0))) > 0.8
    assert check_proposition1(column, 10.0, 0.08) == pytest.approx(0.15, abs=1e-12)
    assert check_proposition1(PotentialSum((column,)), 10.0, 0.08) == pytest.approx(0.15)
    assert standoff_distance_m(column, 10.0, 0.0) == D0
    assert check_proposition1(PotentialSum(), 10.0, 0.08) == math.inf


def test_check_reports_the_tightest_obstacle():
    loose = SphereObstacle(centre_m=(5.0, 0.0, -1.0), gain=1000.0)
    assert check_proposition1(PotentialSum((COLUMN, loose)), 10.0, 0.08) == pytest.approx(0.15)


@pytest.mark.parametrize(
    ("ob", "eta", "q_max"),
    [
        (ColumnObstacle(axis_xy_m=(0.0, 0.0), gain=10.0), 10.0, 0.08),  # 0.43 m/s < 0.8 m/s
        (ColumnObstacle(axis_xy_m=(0.0, 0.0)), 10.0, 0.5),  # 4.29 m/s < 5 m/s
        (SphereObstacle(centre_m=(0.0, 0.0, -1.0), influence_m=0.4), 10.0, 0.08),
    ],
)
def test_check_rejects_too_weak_potential(ob, eta, q_max):
    with pytest.raises(ValueError, match="Proposition 1") as info:
        check_proposition1(PotentialSum((COLUMN, ob)), eta, q_max)
    assert "\n" not in str(info.value)
    assert standoff_distance_m(ob, eta, q_max) <= ob.radius_m


def test_check_validates_its_arguments():
    with pytest.raises(ValueError, match="eta_per_s"):
        check_proposition1(COLUMN, 0.0, 0.08)
    with pytest.raises(ValueError, match="q_max_m"):
        check_proposition1(COLUMN, 10.0, -0.1)


def test_active_marks_exactly_where_the_derivatives_can_be_nonzero():
    import random

    from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle

    pot = PotentialSum((ColumnObstacle((0.0, 0.0)), SphereObstacle((1.0, 1.0, -1.0))))
    rng = random.Random(4)
    for _ in range(2000):
        p = (rng.uniform(-1.5, 2.5), rng.uniform(-1.5, 2.5), rng.uniform(-2.5, 0.5))
        if not pot.active(p):
            assert pot.gradient(p) == (0.0, 0.0, 0.0)
            assert all(h == 0.0 for h in pot.hessian(p))
            assert all(h == 0.0 for h in pot.hessian_rate(p, (0.3, -0.2, 0.1)))
        else:
            assert pot.value(p) > 0.0


def test_obstacles_are_typed_named_tuples():
    """Obstacles are NamedTuples of floats (a JIT can type them), a sum a tuple of them."""
    sphere = SphereObstacle([1, 0, -1], 0.5, 1, 100)
    column = ColumnObstacle(np.array([0, 1]), gain=50)
    both = PotentialSum([sphere, column])
    assert sphere.centre_m == (1.0, 0.0, -1.0) and column.axis_xy_m == (0.0, 1.0)
    assert both.obstacles == (sphere, column)
    for ob in (sphere, column):
        assert all(type(v) is float for v in (*ob[0], *ob[1:]))
    assert sphere._replace(gain=200).gain == 200.0
    with pytest.raises(ValueError, match="influence_m"):
        column._replace(influence_m=0.1)
    with pytest.raises(ValueError, match=r"obstacles\[0\]"):
        both._replace(obstacles=("column",))
