"""Virtual point (21), (23), (24) and haptic feedback (27): the closed form in free space,
finite-difference checks of p', p'', p''' near obstacles, and Proposition 1 in simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slave import smoothing_filter as sf
from slave import virtual_point as vp
from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle, check_proposition1

ETA, A, Q_MAX = 10.0, 10.0, 0.08
COLUMN = ColumnObstacle(axis_xy_m=(0.0, 0.0))  # default column (docs/equations.md, sec. 6)


def simulate(potential, p0, q_of_k, n, dt, params=vp.DEFAULT_VP_PARAMS):
    """References (p, p', p'', p''') at t_0 .. t_{n-1}, each an (n, 3) array."""
    fstate, state = sf.FilterState(), vp.VirtualPointState(tuple(p0))
    refs = []
    for k in range(n):
        fstate, fout = sf.step(fstate, q_of_k(k), dt)
        state, ref = vp.step(state, fout, potential, dt, params)
        refs.append((ref.p_m, ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3))
    return tuple(np.array(x) for x in zip(*refs, strict=True))


def test_free_space_is_the_integrated_filter_response():
    """No obstacle: p' = eta qbar with qbar = q (1 - (1 + a t) e^{-a t}), so
    p = p0 + eta q (t - (2 - (2 + a t) e^{-a t}) / a)."""
    q, p0, dt, n = np.array([0.08, -0.03, 0.01]), np.array([1.0, 2.0, -1.0]), 1e-3, 3000
    p, v, a, j = simulate(PotentialSum(), p0, lambda k: q, n, dt)
    t = dt * np.arange(n)[:, None]
    decay = np.exp(-A * t)
    exact = p0 + ETA * q * (t - (2 - (2 + A * t) * decay) / A)
    error = np.max(np.abs(p - exact))
    assert error < 1e-8
    # third-order Taylor: halving the step divides the global error by about 8
    p2, _, _, _ = simulate(PotentialSum(), p0, lambda k: q, n // 2, 2 * dt)
    error2 = np.max(np.abs(p2 - exact[::2]))
    assert 6.0 < error2 / error < 10.0
    np.testing.assert_allclose(v, ETA * q * (1 - (1 + A * t) * decay), rtol=0, atol=1e-13)
    np.testing.assert_allclose(a, ETA * q * A * A * t * decay, rtol=0, atol=1e-12)
    np.testing.assert_allclose(j, ETA * q * A * A * (1 - A * t) * decay, rtol=0, atol=1e-11)


def test_derivatives_match_finite_differences_near_obstacles():
    """Slide obliquely past a column and under a sphere whose influence overlaps it: the
    analytic p', p'', p''' agree with central differences of the simulated p, p', p''."""
    potential = PotentialSum(
        (COLUMN, SphereObstacle(centre_m=(0.1, 0.45, -1.35), radius_m=0.2, influence_m=0.5))
    )
    dt, n = 1e-4, 25000
    q = (0.08, 0.012, -0.006)
    p, v, a, j = simulate(potential, (-1.2, 0.1, -1.0), lambda k: q, n, dt)
    grad = np.array([potential.gradient(x) for x in p])
    assert np.max(np.linalg.norm(grad, axis=1)) > 0.5  # it did meet the obstacles
    # After 1 s the filter has settled, so p'' and p''' come from the potential alone.
    assert np.max(np.linalg.norm(a[10000:], axis=1)) > 1.0
    assert np.max(np.linalg.norm(j[10000:], axis=1)) > 10.0
    assert min(potential.clearance(x) for x in p) > 0.1
    # Where the VP crosses an influence distance d0, the fourth derivative of phi jumps (phi is
    # only C^3), and the central difference of p'' is off by O(dt) there: leave those samples out.
    crossing = np.zeros(n - 2, dtype=bool)
    for ob in potential.obstacles:
        outside = np.array([ob.clearance(x) + ob.radius_m >= ob.influence_m for x in p])
        crossing |= (outside[2:] != outside[1:-1]) | (outside[1:-1] != outside[:-2])
    assert 2 <= crossing.sum() <= 12
    for lower, upper, atol in ((p, v, 1e-6), (v, a, 1.5e-5), (a, j, 2e-4)):
        fd = (lower[2:] - lower[:-2]) / (2 * dt)
        np.testing.assert_allclose(fd[~crossing], upper[1:-1][~crossing], rtol=0, atol=atol)


def test_reference_is_the_vp_law_at_the_current_position():
    p = (0.1, -0.35, -1.2)
    out = sf.FilterOutput((0.05, 0.0, -0.01), (0.3, -0.2, 0.1), (-2.0, 1.0, 0.5))
    ref = vp.derivatives(p, out, COLUMN)
    g = np.array(COLUMN.gradient(p))
    h = np.array(COLUMN.hessian(p)).reshape(3, 3)
    v = ETA * np.array(out.qbar_m) - g
    a = ETA * np.array(out.qbar_dot_m_s) - h @ v
    dh = np.array(COLUMN.hessian_rate(p, v)).reshape(3, 3)
    j = ETA * np.array(out.qbar_ddot_m_s2) - h @ a - dh @ v
    assert np.linalg.norm(g) > 1.0
    for got, want in zip(
        (ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3), (v, a, j), strict=True
    ):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    new_state, same = vp.step(vp.VirtualPointState(p), out, COLUMN, 1e-3)
    assert same == ref
    np.testing.assert_allclose(
        new_state.p_m, p + 1e-3 * v + 0.5e-6 * a + 1e-9 / 6 * j, rtol=0, atol=1e-15
    )


def test_full_push_straight_at_the_column_stops_at_the_standoff():
    """Proposition 1 with the default column, eta = 10 and q_max = 0.08 m: the standoff is where
    c (d0 - d)^3 = eta q_max, 0.45 m from the axis, i.e. 0.15 m from the surface."""
    standoff = check_proposition1(COLUMN, ETA, Q_MAX)
    assert standoff == pytest.approx(0.15)
    dt, n = 1e-3, 20000
    p, v, _, _ = simulate(COLUMN, (-1.5, 0.0, -1.0), lambda k: (Q_MAX, 0.0, 0.0), n, dt)
    clearance = np.array([COLUMN.clearance(x) for x in p])
    assert clearance.min() >= standoff - 1e-9
    assert clearance[-1] == pytest.approx(standoff, abs=1e-9)
    assert np.linalg.norm(v[-1]) < 1e-9
    # At contact x' = 0 and grad phi = eta q: the feedback (27) equals the operator's push.
    y = vp.haptic_feedback((0.0, 0.0, 0.0), p[-1], COLUMN)
    np.testing.assert_allclose(y, (Q_MAX, 0.0, 0.0), rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "obstacle",
    [COLUMN, SphereObstacle(centre_m=(0.0, 0.0, -1.0))],
    ids=["column", "sphere"],
)
def test_random_full_pushes_never_get_past_the_standoff(obstacle):
    """The operator pushes at full deflection in random directions, aimed roughly at the
    obstacle and changed every 20-300 ms: the VP never gets closer than the standoff."""
    standoff = check_proposition1(obstacle, ETA, Q_MAX)
    centre = np.array([0.0, 0.0, -1.0])

    @settings(max_examples=12, deadline=None)
    @given(seed=st.integers(0, 2**32 - 1), hold=st.integers(20, 300))
    def check(seed, hold):
        rng = np.random.default_rng(seed)
        start = centre + rng.uniform(0.6, 1.0) * np.array([-1.0, rng.uniform(-0.5, 0.5), 0.0])
        aim = centre - start + rng.normal(scale=0.3, size=(6000 // hold + 1, 3))
        samples = Q_MAX * aim / np.linalg.norm(aim, axis=1, keepdims=True)
        p, _, _, _ = simulate(obstacle, start, lambda k: samples[k // hold], 6000, 1e-3)
        closest = min(obstacle.clearance(x) for x in p)
        assert closest >= standoff - 1e-6
        assert closest > 0.0

    check()


def test_too_weak_potential_lets_the_vp_into_the_column():
    """The same push against a column with c = 10: (25) fails before the surface, the check
    says so, and the VP does end up inside the column."""
    weak = ColumnObstacle(axis_xy_m=(0.0, 0.0), gain=10.0)
    with pytest.raises(ValueError, match="Proposition 1"):
        check_proposition1(weak, ETA, Q_MAX)
    p, _, _, _ = simulate(weak, (-1.5, 0.0, -1.0), lambda k: (Q_MAX, 0.0, 0.0), 5000, 1e-3)
    assert min(weak.clearance(x) for x in p) < 0.0


def test_haptic_feedback():
    x_dot = np.array([0.5, -0.2, 0.1])
    # free space: y = x' / eta
    assert vp.haptic_feedback(x_dot, (3.0, 0.0, -1.0), COLUMN) == pytest.approx((0.05, -0.02, 0.01))
    p = (0.0, -0.4, -1.0)  # 0.4 m from the axis: grad phi = -c (d0 - d)^3 u, u = (0, -1, 0)
    g = 100.0 * 0.25**3
    y = vp.haptic_feedback(x_dot, p, COLUMN, vp.VirtualPointParams(eta_per_s=5.0))
    np.testing.assert_allclose(y, (0.1, (-0.2 + g) / 5.0, 0.02), rtol=1e-14)
    assert all(type(c) is float for c in y)


def test_accepts_numpy_input_and_returns_python_floats():
    out = sf.FilterOutput((0.05, 0.0, -0.01), (0.3, -0.2, 0.1), (-2.0, 1.0, 0.5))
    state, ref = vp.step(vp.VirtualPointState(np.array([0.1, -0.5, -1.2])), out, COLUMN, 1e-3)
    for vec in (state.p_m, ref.p_m, ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3):
        assert isinstance(vec, tuple)
        assert all(type(c) is float for c in vec)


@pytest.mark.parametrize("eta", [0.0, -10.0, math.nan, "10"])
def test_rejects_invalid_eta(eta):
    with pytest.raises(ValueError, match="eta_per_s"):
        vp.VirtualPointParams(eta_per_s=eta)


def test_rejects_invalid_dt():
    out = sf.FilterOutput((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="dt_s"):
        vp.step(vp.VirtualPointState((0.0, 0.0, 0.0)), out, COLUMN, 0.0)


def test_params_are_a_float_named_tuple_validated_on_replace():
    params = vp.VirtualPointParams(eta_per_s=5)
    assert type(params.eta_per_s) is float and params == (5.0,)
    assert params._replace(eta_per_s=8).eta_per_s == 8.0
    with pytest.raises(ValueError, match="eta_per_s"):
        params._replace(eta_per_s=-1.0)
