"""PSPM (Sec. 4, after eq. 28): the projection, the reservoir bookkeeping, the API contract."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import NonlinearConstraint, brentq, minimize

from master.pspm import (
    PSPM,
    PSPMParams,
    PSPMState,
    project_onto_ellipsoid,
    pspm_init,
    pspm_observe,
    pspm_receive,
)
from tests.tiers import examples

coord = st.floats(-0.2, 0.2, allow_nan=False)
far = st.floats(-2.0, 2.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)
far_vec = st.tuples(far, far, far)
log_gain = st.floats(0.0, 3.0)  # K = 10**log_gain, 1 .. 1000 N/m
level_st = st.floats(1e-6, 1.0)


def half_norm_K(K, x) -> float:
    return 0.5 * float(np.dot(np.asarray(K) * x, x))


def feasible(K, x, level) -> bool:
    """1/2 ||x||_K^2 <= level up to the rounding of numpy's (differently ordered) sum."""
    return half_norm_K(K, x) <= level * (1.0 + 1e-12)


def scipy_projection(K, q, y, level) -> np.ndarray:
    """Reference: scipy's trust-constr on min ||x - y||^2 s.t. 1/2 ||x - q||_K^2 <= level.

    Solved for u in x = q + r u, r = sqrt(2 level / max K), with the objective divided by
    r ||y - q||, so that it is well scaled for any level. (SLSQP stalls on a few of these.)
    """
    K = np.asarray(K, float)
    q = np.asarray(q, float)
    z = np.asarray(y, float) - q
    r = math.sqrt(2.0 * level / float(np.max(K)))
    scale = r * float(np.linalg.norm(z))
    Kr = K * r * r / level  # constraint 1/2 u^T Kr u <= 1
    res = minimize(
        lambda u: float(np.dot(r * u - z, r * u - z)) / scale,
        np.zeros(3),
        jac=lambda u: 2.0 * r * (r * u - z) / scale,
        hess=lambda u: 2.0 * r * r * np.eye(3) / scale,
        method="trust-constr",
        constraints=[
            NonlinearConstraint(
                lambda u: 0.5 * float(np.dot(Kr * u, u)),
                -np.inf,
                1.0,
                jac=lambda u: (Kr * u)[None, :],
                hess=lambda u, v: v[0] * np.diag(Kr),
            )
        ],
        options={"gtol": 1e-13, "xtol": 1e-15, "maxiter": 3000},
    )
    assert res.status in (1, 2), res.message
    x = q + r * res.x
    # trust-constr stops at xtol, about 1e-6 from the optimum in degenerate cases (equal
    # gains): polish with the KKT condition x - q = z / (1 + mu K), mu >= 0 found by brentq
    # near trust-constr's own multiplier, an algorithm independent of the code under test.
    if 0.5 * float(np.dot(K * z, z)) > level:

        def gap(mu: float) -> float:
            return 0.5 * float(np.sum(K * (z / (1.0 + mu * K)) ** 2)) - level

        hi = 1.0
        while gap(hi) > 0.0:
            hi *= 2.0
        mu = brentq(gap, 0.0, hi, xtol=1e-300, rtol=4 * np.finfo(float).eps)
        polished = q + z / (1.0 + mu * K)
        assert np.linalg.norm(polished - x) <= 1e-4 * r  # the two references agree
        x = polished
    return x


# Optimisers stall on inputs such as 4e-130 next to 0.1: coordinates on a micrometre grid.
grid = st.floats(-0.2, 0.2).map(lambda x: round(x, 6))
grid_far = st.floats(-2.0, 2.0).map(lambda x: round(x, 6))


@settings(max_examples=examples(150), deadline=None)
@given(
    st.tuples(log_gain, log_gain, log_gain),
    st.tuples(grid, grid, grid),
    st.tuples(grid_far, grid_far, grid_far),
    level_st,
)
def test_projection_matches_scipy(logK, q, y, level) -> None:
    K = tuple(10.0**g for g in logK)
    ybar = np.array(project_onto_ellipsoid(K, q, y, level))
    assert feasible(K, ybar - np.array(q), level)
    if half_norm_K(K, np.subtract(y, q)) <= level:
        assert tuple(ybar) == y
        return
    ref = scipy_projection(K, q, y, level)
    d_ours = float(np.linalg.norm(ybar - np.array(y)))
    d_ref = float(np.linalg.norm(ref - np.array(y)))
    # Ours is exact and feasible: never farther than the reference's optimum.
    assert d_ours <= d_ref * (1.0 + 1e-6) + 1e-12
    radius = math.sqrt(2.0 * level / min(K))
    assert np.linalg.norm(ybar - ref) <= 1e-5 * radius + 1e-9 * d_ref


def test_projection_beats_dense_boundary_sampling() -> None:
    rng = np.random.default_rng(7)
    for _ in range(40):
        K = 10.0 ** rng.uniform(0.0, 3.0, 3)
        q = rng.uniform(-0.1, 0.1, 3)
        y = rng.uniform(-1.0, 1.0, 3)
        level = 10.0 ** rng.uniform(-4.0, 0.0)
        ybar = np.array(project_onto_ellipsoid(K, q, y, level))
        u = rng.normal(size=(20000, 3))
        u *= np.sqrt(2.0 * level / np.einsum("ij,j,ij->i", u, K, u))[:, None]
        samples = q + u  # (20000, 3) points on the ellipsoid's boundary
        d_best = float(np.min(np.linalg.norm(samples - y, axis=1)))
        d_ours = float(np.linalg.norm(ybar - y))
        if half_norm_K(K, y - q) > level:
            assert d_ours <= d_best + 1e-12
            # and the sampling gets close to it, so the comparison is not vacuous
            assert d_best <= d_ours + 0.05 * math.sqrt(2.0 * level / K.min())
        else:
            assert d_ours == 0.0


@settings(max_examples=examples(300), deadline=None)
@given(
    st.tuples(*(st.floats(-3.0, 6.0),) * 3),
    vec,
    st.tuples(*(st.floats(-100.0, 100.0),) * 3),
    st.floats(-14.0, 1.0),
)
def test_projection_kkt_for_ill_conditioned_gains(logK, q, y, log_level) -> None:
    """Optimality y - ybar = mu K (ybar - q), mu >= 0, active constraint, for K up to 1e9 ratio."""
    K = np.array([10.0**g for g in logK])
    level = 10.0**log_level
    qa, ya = np.array(q), np.array(y)
    ybar = np.array(project_onto_ellipsoid(K, q, y, level))
    x = ybar - qa
    P = half_norm_K(K, x)
    assert feasible(K, x, level)
    if half_norm_K(K, ya - qa) <= level:
        assert np.array_equal(ybar, ya)
        return
    # Active constraint, up to where ybar can be represented next to q (x = ybar - q is tiny
    # against q when level is): 8 ulps of error per component in x.
    slack = float(np.sum(K * np.abs(x) * 8.0 * np.finfo(float).eps * (np.abs(qa) + np.abs(ybar))))
    assert P >= level * (1.0 - 1e-9) - slack
    # Lagrange: x = (I + mu K)^-1 z with mu > 0 the root of 1/2 ||x(mu)||_K^2 = level, here
    # found by bracketing (brentq on the log of the constraint) rather than by Newton.
    z = ya - qa

    def log_ratio(mu: float) -> float:
        return math.log(half_norm_K(K, z / (1.0 + mu * K)) / level)

    mu_hi = (math.sqrt(half_norm_K(K, z) / level) - 1.0) / K.min()
    mu_ref = brentq(log_ratio, 0.0, mu_hi * (1.0 + 1e-12), xtol=1e-300, rtol=1e-15)
    x_ref = z / (1.0 + mu_ref * K)
    # ybar can only be represented to an ulp of itself next to q, and the common shrink that
    # then keeps the constraint satisfied scales every component by up to 16 such errors of P.
    ulps = 8.0 * np.finfo(float).eps * (np.abs(qa) + np.abs(ybar))
    rel_P = float(np.sum(K * np.abs(x_ref) * ulps)) / level
    assert np.all(np.abs(x - x_ref) <= ulps + (1e-12 + 16.0 * rel_P) * np.abs(x_ref) + 1e-300)


@given(vec, far_vec, st.floats(1.0, 1000.0), level_st)
def test_ball_projection_closed_form(q, y, k, level) -> None:
    qa, ya = np.array(q), np.array(y)
    radius = math.sqrt(2.0 * level / k)
    z = ya - qa
    expected = ya if np.linalg.norm(z) <= radius else qa + radius * z / np.linalg.norm(z)
    got = np.array(project_onto_ellipsoid((k, k, k), q, y, level))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_projection_degenerate_levels() -> None:
    q, y = (0.01, -0.02, 0.03), (0.5, 0.4, -0.3)
    assert project_onto_ellipsoid((100.0, 200.0, 300.0), q, y, 0.0) == q
    assert project_onto_ellipsoid((100.0, 200.0, 300.0), q, y, 5e-324) == q
    assert project_onto_ellipsoid((100.0, 200.0, 300.0), q, q, 0.0) == q
    huge = project_onto_ellipsoid((100.0, 200.0, 300.0), q, y, 1e300)
    assert huge == y


def test_reservoir_bookkeeping_by_hand() -> None:
    """One interval worked out with explicit numbers: D, P_old, ybar = y, E(1)."""
    K, B = (100.0, 200.0, 300.0), (1.0, 2.0, 3.0)
    pspm = PSPM(K=K, B=B, E0=0.02, Ebar=1.0)
    samples = [(0.0, (0.01, 0.00, -0.01)), (0.01, (0.03, -0.01, -0.01)), (0.02, (0.02, 0.02, 0.0))]
    for t, q in samples:
        pspm.observe(t, q)
    q_k = (0.00, 0.01, 0.005)
    y = (0.01, 0.012, 0.0)
    # ranges over the four samples: x 0.00..0.03, y -0.01..0.02, z -0.01..0.005; dt = 0.03 s
    D = (1.0 * 0.03**2 + 2.0 * 0.03**2 + 3.0 * 0.015**2) / 0.03
    P_old = 0.5 * (100.0 * 0.0**2 + 200.0 * 0.01**2 + 300.0 * 0.005**2)
    P_new = 0.5 * (100.0 * 0.01**2 + 200.0 * 0.002**2 + 300.0 * 0.005**2)
    assert math.isclose(D, 0.1125) and math.isclose(P_old, 0.01375)
    ybar = pspm.receive(0.03, q_k, y)
    assert ybar == y
    assert math.isclose(pspm.energy, 0.02 + D - (P_new - P_old), rel_tol=1e-13)
    assert pspm.receptions == 1 and pspm.modulated == 0
    # The next interval starts at t = 0.03 with q(t_k) as its only sample so far.
    pspm.observe(0.04, (0.00, 0.01, 0.009))
    E1 = pspm.energy
    q2, y2 = (0.002, 0.01, 0.009), (0.002, 0.01, 0.009)
    pspm.receive(0.05, q2, y2)
    D2 = (1.0 * 0.002**2 + 0.0 + 3.0 * 0.004**2) / 0.02
    P_old2 = 0.5 * (100.0 * 0.008**2 + 200.0 * 0.002**2 + 300.0 * 0.009**2)
    assert math.isclose(pspm.energy, E1 + D2 - (0.0 - P_old2), rel_tol=1e-12)


def test_infeasible_y_is_projected_and_drains_the_reservoir() -> None:
    K = (150.0, 150.0, 150.0)
    pspm = PSPM(K=K, B=(4.0, 4.0, 4.0), E0=0.05, Ebar=0.1, t0=0.0)
    q = (0.01, 0.0, 0.0)
    pspm.observe(0.0, q)
    y = (0.2, 0.1, -0.1)
    ybar = pspm.receive(0.002, q, y)  # q did not move: D = 0, P_old = 1/2 150 0.01^2
    level = 0.5 * 150.0 * 0.01**2 + 0.05
    radius = math.sqrt(2.0 * level / 150.0)
    z = np.subtract(y, q)
    np.testing.assert_allclose(ybar, np.add(q, radius * z / np.linalg.norm(z)), atol=1e-12)
    assert 0.0 <= pspm.energy <= 1e-15
    assert pspm.modulated == 1 and pspm.receptions == 1
    assert pspm.ybar == ybar
    # Empty reservoir, no motion: the set position may not move away from q at all.
    ybar2 = pspm.receive(0.004, q, (0.3, 0.3, 0.3))
    assert half_norm_K(K, np.subtract(ybar2, q)) <= half_norm_K(K, np.subtract(ybar, q))


def test_reservoir_is_capped() -> None:
    pspm = PSPM(K=(150.0, 150.0, 150.0), B=(4.0, 4.0, 4.0), E0=0.05, Ebar=0.1, t0=0.0)
    pspm.observe(0.0, (0.0, 0.0, 0.0))
    pspm.observe(0.01, (0.05, 0.0, 0.0))  # D = 4 * 0.05^2 / 0.02 = 0.5 J
    pspm.receive(0.02, (0.05, 0.0, 0.0), (0.05, 0.0, 0.0))
    assert pspm.energy == 0.1


def test_interval_start_and_time_guard() -> None:
    q_path = [(0.5, (0.0, 0.0, 0.0)), (0.9, (0.02, 0.0, 0.0))]

    def energy_after(**kw) -> float:
        p = PSPM(K=(150.0,) * 3, B=(4.0,) * 3, E0=0.0, Ebar=10.0, **kw)
        for t, q in q_path:
            p.observe(t, q)
        p.receive(1.0, (0.02, 0.0, 0.0), (0.0, 0.0, 0.0))  # ybar unchanged: no spring jump
        return p.energy

    # D = B r^2 / dt: from t0 = 0 the interval is 1 s long, from the first observe 0.5 s.
    assert math.isclose(energy_after(t0=0.0), 4.0 * 0.02**2 / 1.0, rel_tol=1e-12)
    assert math.isclose(energy_after(), 4.0 * 0.02**2 / 0.5, rel_tol=1e-12)
    # A second reception at the same instant, or one stamped in the past, harvests nothing.
    p = PSPM(K=(150.0,) * 3, B=(4.0,) * 3, E0=0.0, Ebar=10.0)
    for t, q in q_path:
        p.observe(t, q)
    p.receive(1.0, (0.02, 0.0, 0.0), (0.02, 0.0, 0.0))
    E = p.energy
    p.observe(1.0, (-0.02, 0.0, 0.0))
    p.receive(1.0, (0.02, 0.0, 0.0), (0.02, 0.0, 0.0))
    assert p.energy == E
    p.observe(0.8, (-0.02, 0.0, 0.0))
    p.receive(0.7, (0.02, 0.0, 0.0), (0.02, 0.0, 0.0))
    assert p.energy == E


def test_ybar0_enters_the_first_spring_energy() -> None:
    q = (0.02, 0.0, 0.0)
    p = PSPM(K=(150.0,) * 3, B=(4.0,) * 3, E0=0.01, Ebar=1.0, ybar0=(0.05, 0.0, 0.0))
    p.observe(0.0, q)
    p.receive(0.1, q, q)  # the spring relaxes: its 1/2 150 0.03^2 J go to the reservoir
    assert math.isclose(p.energy, 0.01 + 0.5 * 150.0 * 0.03**2, rel_tol=1e-13)


def test_wrapper_is_the_pure_law_and_accepts_numpy() -> None:
    params = PSPMParams(K=(120.0, 150.0, 200.0), B=(3.0, 4.0, 5.0), Ebar=0.1)
    state: PSPMState = pspm_init(params, 0.05)
    wrapper = PSPM(K=np.array([120.0, 150.0, 200.0]), B=[3, 4, 5], E0=0.05, Ebar=0.1)
    rng = random.Random(3)
    for n in range(2000):
        t = n * 0.0005
        q = np.array([0.03 * math.sin(3.0 * t + i) for i in range(3)])
        state = pspm_observe(params, state, t, q)
        wrapper.observe(t, q)
        if n % 7 == 0:
            y = np.array([rng.uniform(-0.1, 0.1) for _ in range(3)])
            state, ybar = pspm_receive(params, state, t, q, y)
            assert wrapper.receive(t, q, y) == ybar
            assert all(type(c) is float for c in ybar)
    assert wrapper.state == state
    assert type(wrapper.energy) is float
    assert 0 < wrapper.modulated < wrapper.receptions == state.receptions


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"K": (0.0, 1.0, 1.0)}, "K"),
        ({"K": (1.0, 1.0)}, "K"),
        ({"K": (1.0, float("nan"), 1.0)}, "K"),
        ({"B": (1.0, -1.0, 1.0)}, "B"),
        ({"B": (1.0, float("inf"), 1.0)}, "B"),
        ({"Ebar": 0.0}, "Ebar"),
        ({"Ebar": float("inf")}, "Ebar"),
        ({"E0": 0.2}, "E0"),
        ({"E0": -0.01}, "E0"),
        ({"ybar0": (0.0, float("nan"), 0.0)}, "ybar0"),
        ({"t0": float("nan")}, "t0"),
    ],
)
def test_parameters_are_validated(kwargs, field) -> None:
    args = {"K": (150.0,) * 3, "B": (4.0,) * 3, "E0": 0.05, "Ebar": 0.1} | kwargs
    with pytest.raises(ValueError, match=field):
        PSPM(**args)


def test_non_finite_feedback_is_rejected() -> None:
    p = PSPM(K=(150.0,) * 3, B=(4.0,) * 3, E0=0.05, Ebar=0.1)
    p.observe(0.0, (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="y"):
        p.receive(0.002, (0.0, 0.0, 0.0), (0.0, float("nan"), 0.0))
    assert p.receptions == 0


def test_state_marks_not_yet_with_nan_never_none() -> None:
    """PSPMState is a typed NamedTuple: NaN t_start before the interval starts, NaN range
    before its first sample; the shared NaN objects keep two fresh states equal."""
    params = PSPMParams(K=(150, 150, 150), B=[4, 4, 4], Ebar=1)
    assert (params.K, params.B, params.Ebar) == ((150.0,) * 3, (4.0,) * 3, 1.0)
    assert all(type(x) is float for x in (*params.K, *params.B, params.Ebar))
    fresh = pspm_init(params, 0.05)
    assert None not in fresh
    assert math.isnan(fresh.t_start)
    assert all(math.isnan(x) for x in (*fresh.q_max, *fresh.q_min))
    assert fresh == pspm_init(params, 0.05)
    # The first observation starts the interval and the range.
    s = pspm_observe(params, fresh, 0.5, (0.01, 0.0, -0.02))
    assert s.t_start == 0.5 and s.q_max == s.q_min == (0.01, 0.0, -0.02)
    # With t0 the interval has started, but its range is still empty.
    s0 = pspm_init(params, 0.05, t0=0.2)
    assert s0.t_start == 0.2 and all(math.isnan(x) for x in s0.q_max)
    assert pspm_observe(params, s0, 0.5, (0.01, 0.0, 0.0)).t_start == 0.2
    # A reception before any sample harvests no D (there is no range) but restarts the
    # interval at t_k with q(t_k) as its sample: E = E0 + P_old - P_new = 0.05 + 0.0075.
    for start in (fresh, s0):
        s1, ybar = pspm_receive(params, start, 1.0, (0.01, 0.0, 0.0), (0.01, 0.0, 0.0))
        assert ybar == (0.01, 0.0, 0.0) and s1.t_start == 1.0
        assert s1.q_max == s1.q_min == (0.01, 0.0, 0.0)
        assert math.isclose(s1.energy, 0.05 + 0.5 * 150.0 * 0.01**2, rel_tol=1e-14)
    assert all(type(x) in (float, int) for x in (s1.t_start, *s1.q_max, s1.energy, s1.receptions))


def test_params_replace_validates() -> None:
    params = PSPMParams(K=(150.0,) * 3, B=(4.0,) * 3, Ebar=0.1)
    assert params._replace(Ebar=1) == PSPMParams(K=(150.0,) * 3, B=(4.0,) * 3, Ebar=1.0)
    with pytest.raises(ValueError, match="Ebar"):
        params._replace(Ebar=0.0)
    with pytest.raises(ValueError, match="K"):
        params._replace(K=(150.0, 0.0, 150.0))
