"""Virtual point (21), (23), (24) and haptic feedback (27): the closed form in free space,
finite-difference checks of p', p'', p''' near obstacles, and Proposition 1 in simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from quadteleop.compose import build_slave
from slave import smoothing_filter as sf
from slave import virtual_point as vp
from slave.potential import (
    ColumnObstacle,
    PotentialSum,
    SphereObstacle,
    check_proposition1,
    eta_limit,
    guaranteed_clearance_m,
)
from slave.tick import check_slave_params
from tests.tiers import examples
from world.scenario import load_scenario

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

    @settings(max_examples=examples(12), deadline=None)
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


# -- Proposition 1 with neighbours: the pushes of overlapping influence regions add ------------


def test_alone_the_guaranteed_clearance_is_the_standoff_of_25():
    for ob in (COLUMN, SphereObstacle(centre_m=(0.0, 0.0, -2.0), gain=40.0)):
        want = ob.influence_m - math.cbrt(ETA * Q_MAX / ob.gain) - ob.radius_m
        assert guaranteed_clearance_m((ob,), 0, ETA, Q_MAX) == pytest.approx(want, abs=1e-12)
        far = (ob, ColumnObstacle(axis_xy_m=(5.0, 0.0)))  # influence regions 3.7 m apart
        assert guaranteed_clearance_m(far, 0, ETA, Q_MAX) == pytest.approx(want, abs=1e-12)


def test_two_columns_close_together_promise_what_the_red_team_measured_and_are_refused():
    """The red team's layout (two columns 120 mm apart, each inside the other's influence, eta
    10, q_max 0.1 m): the VP came to 40 mm of a surface where each column alone promises 135 mm.
    With the neighbour's push counted the promise is 40.2 mm, and the slave, which needs 120 mm
    for the vehicle's leash, refuses the layout at every eta in one line."""
    pair = PotentialSum(
        (ColumnObstacle(axis_xy_m=(0.0, 0.36)), ColumnObstacle(axis_xy_m=(0.0, -0.36)))
    )
    assert check_proposition1(pair, 10.0, 0.1) == pytest.approx(0.0402, abs=5e-4)
    assert check_proposition1(pair[0][0], 10.0, 0.1) == pytest.approx(0.1346, abs=5e-4)
    assert eta_limit(pair, 0.1, 0.12) == 0.0
    laws = build_slave(load_scenario("paper-task")).laws
    with pytest.raises(ValueError, match="no eta does here: move the obstacles apart") as err:
        check_slave_params(laws._replace(potential=pair), 1e-3)
    assert "\n" not in str(err.value)


def test_a_sphere_whose_influence_reaches_the_ground_is_refused():
    low = SphereObstacle(centre_m=(0.0, 0.0, -0.32))
    with pytest.raises(ValueError, match="reaches the ground"):
        check_proposition1(low, ETA, Q_MAX)
    check_proposition1(low._replace(centre_m=(0.0, 0.0, -0.7)), ETA, Q_MAX)  # 5 cm above it


@settings(max_examples=examples(25), deadline=None)
@given(
    gap=st.floats(0.05, 0.8),
    bearing=st.floats(0.0, 2.0 * math.pi),
    sphere=st.booleans(),
    eta_frac=st.floats(0.3, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_with_a_neighbour_the_vp_keeps_the_guaranteed_clearance(
    gap, bearing, sphere, eta_frac, seed
):
    """Two obstacles `gap` apart (a column and a second column or a sphere high above the
    ground), any layout the check accepts, at an eta up to `eta_limit`: full pushes aimed at
    either obstacle or into the gap between them, changed every 50-300 ms, never take the VP
    closer to a surface than `check_proposition1` promises."""
    a = COLUMN
    d = 2 * a.radius_m + gap
    centre = (d * math.cos(bearing), d * math.sin(bearing))
    b = SphereObstacle(centre_m=(*centre, -2.0)) if sphere else ColumnObstacle(axis_xy_m=centre)
    pot = PotentialSum((a, b))
    eta = eta_frac * eta_limit(pot, Q_MAX)
    if not eta > 0.1:
        return  # nothing is accepted: the refusal above
    params = vp.VirtualPointParams(eta)
    promised = check_proposition1(pot, eta, Q_MAX)
    rng = np.random.default_rng(seed)
    mid = np.array([0.5 * centre[0], 0.5 * centre[1], -2.0])
    start = mid + np.array([-centre[1], centre[0], 0.0]) / d * 1.2  # beside the gap
    hold = int(rng.integers(50, 300))
    targets = [np.zeros(3), np.array([*centre, -2.0]), mid]
    aim = [
        targets[int(rng.integers(0, 3))] - start + rng.normal(scale=0.2, size=3)
        for _ in range(8000 // hold + 1)
    ]
    samples = [Q_MAX * x / np.linalg.norm(x) for x in aim]
    p, _, _, _ = simulate(pot, start, lambda k: tuple(samples[k // hold]), 8000, 1e-3, params)
    closest = min(min(a.clearance(x), b.clearance(x)) for x in p)
    assert closest >= promised - 1e-6
