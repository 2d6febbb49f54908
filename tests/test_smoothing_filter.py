"""Smoothing filter (22): analytic step response, no overshoot, steady state, consistency of its
derivative outputs, the ||qbar|| <= q_max bound used by Proposition 1, and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slave.smoothing_filter import (
    DEFAULT_FILTER_PARAMS,
    FilterParams,
    FilterState,
    output,
    step,
)
from tests.tiers import examples

A = 10.0  # default b' (1/s)


def simulate(q_of_k, n, dt, state=None, params=DEFAULT_FILTER_PARAMS):
    """Outputs at t_0 .. t_n (the last with the final input held)."""
    state = state or FilterState()
    qbar, qdot, qddot = [], [], []
    for k in range(n + 1):
        q = q_of_k(k)
        if k < n:
            new_state, out = step(state, q, dt, params)
        else:
            out = output(state, q, params)
        qbar.append(out.qbar_m)
        qdot.append(out.qbar_dot_m_s)
        qddot.append(out.qbar_ddot_m_s2)
        if k < n:
            state = new_state
    return np.array(qbar), np.array(qdot), np.array(qddot)


def step_response(t, a):
    return 1.0 - (1.0 + a * t) * np.exp(-a * t)


@pytest.mark.parametrize("dt", [1e-3, 0.02, 0.25])
def test_step_response_is_the_critically_damped_closed_form_at_any_dt(dt):
    q = np.array([1.0, -2.0, 0.05])
    n = int(round(2.0 / dt))
    qbar, qdot, qddot = simulate(lambda k: q, n, dt)
    t = dt * np.arange(n + 1)[:, None]
    np.testing.assert_allclose(qbar, q * step_response(t, A), rtol=0, atol=1e-13)
    np.testing.assert_allclose(qdot, q * A * A * t * np.exp(-A * t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        qddot, q * A * A * (1.0 - A * t) * np.exp(-A * t), rtol=0, atol=1e-11
    )


def test_step_response_with_other_gain():
    params = FilterParams(b_prime_per_s=40.0)
    assert params.k_prime_per_s2 == 1600.0
    qbar, _, _ = simulate(lambda k: (0.08, 0.0, 0.0), 100, 1e-3, params=params)
    t = 1e-3 * np.arange(101)
    np.testing.assert_allclose(qbar[:, 0], 0.08 * step_response(t, 40.0), rtol=0, atol=1e-14)


@settings(max_examples=examples(60), deadline=None)
@given(
    q=st.tuples(*(st.floats(-0.1, 0.1),) * 3),
    start=st.tuples(*(st.floats(-0.1, 0.1),) * 3),
    dt=st.floats(1e-4, 0.05),
    b=st.floats(1.0, 50.0),
)
def test_from_rest_it_never_overshoots(q, start, dt, b):
    params = FilterParams(b_prime_per_s=b)
    q, start = np.array(q), np.array(start)
    n = int(math.ceil(8.0 / (b * dt)))
    qbar, _, _ = simulate(lambda k: q, n, dt, FilterState(qbar_m=tuple(start)), params)
    x = (qbar - q) * np.sign(start - q)  # distance to go, positive if not overshot
    assert np.all(x >= -1e-15)
    assert np.all(np.diff(x, axis=0) <= 1e-15)  # monotone approach


def test_converges_to_the_held_input():
    q = (0.03, -0.05, 0.07)
    state = FilterState(qbar_m=(-0.08, 0.0, 0.02), qbar_dot_m_s=(0.5, -1.0, 0.3))
    x0, v0 = np.array(state.qbar_m) - q, np.array(state.qbar_dot_m_s)
    for k in range(1, 4001):
        state, _ = step(state, q, 1e-3)
        if k == 2000:  # x(t) = (x0 + (v0 + a x0) t) e^{-a t}, about 3e-9 m left at 2 s
            expected = q + (x0 + (v0 + A * x0) * 2.0) * math.exp(-A * 2.0)
            np.testing.assert_allclose(state.qbar_m, expected, rtol=0, atol=1e-16)
    np.testing.assert_allclose(state.qbar_m, q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(state.qbar_dot_m_s, 0.0, rtol=0, atol=1e-14)
    # and stays there exactly: the equilibrium is a fixed point of the step
    out = output(FilterState(qbar_m=q), q)
    assert step(FilterState(qbar_m=q), q, 1e-3)[0] == FilterState(qbar_m=q)
    assert out.qbar_ddot_m_s2 == (0.0, 0.0, 0.0)


def test_outputs_are_the_derivatives_of_qbar_along_a_trajectory():
    """Master samples arrive every 20 ms and are held; within each hold interval qbar is smooth,
    and its central finite differences give qbar' and qbar''."""
    dt, hold = 1e-4, 200
    rng = np.random.default_rng(3)
    samples = rng.uniform(-0.08, 0.08, size=(20, 3))
    start = FilterState(qbar_m=(0.01, -0.02, 0.0), qbar_dot_m_s=(0.2, 0.1, -0.3))
    n = 20 * hold - 1
    qbar, qdot, qddot = simulate(lambda k: samples[k // hold], n, dt, start)
    fd1 = (qbar[2:] - qbar[:-2]) / (2 * dt)
    fd2 = (qdot[2:] - qdot[:-2]) / (2 * dt)
    k = np.arange(1, n)
    interior = (k % hold != 0) & (k % hold != hold - 1)  # both neighbours in the same hold
    np.testing.assert_allclose(fd1[interior], qdot[1:-1][interior], rtol=0, atol=1e-5)
    np.testing.assert_allclose(fd2[interior], qddot[1:-1][interior], rtol=0, atol=2e-4)
    # qbar' is continuous across the switches; qbar'' jumps there by k' (q(k+1) - q(k)).
    switch = np.arange(hold, n, hold)
    np.testing.assert_allclose(qdot[switch], qdot[switch - 1], rtol=0, atol=0.05)
    jump = qddot[switch] - qddot[switch - 1]
    np.testing.assert_allclose(jump, A * A * np.diff(samples, axis=0)[: len(switch)], atol=0.5)
    assert np.max(np.abs(qddot)) > 1.0  # the trajectory is not trivially flat


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), hold=st.integers(1, 60), q_max=st.floats(0.01, 0.1))
def test_filtered_input_is_bounded_by_the_input_bound(seed, hold, q_max):
    """Critical damping: impulse response >= 0 with unit integral, so ||qbar|| <= q_max."""
    rng = np.random.default_rng(seed)
    raw = rng.normal(size=(3000 // hold + 1, 3))
    # full deflections in random directions: the worst case for the bound
    samples = q_max * raw / np.linalg.norm(raw, axis=1, keepdims=True)
    qbar, _, _ = simulate(lambda k: samples[k // hold], 3000, 1e-3)
    assert np.max(np.linalg.norm(qbar, axis=1)) <= q_max * (1 + 1e-12)


def test_accepts_numpy_input_and_returns_python_floats():
    state, out = step(FilterState(), np.array([0.1, 0.2, 0.3]), 1e-3)
    for vec in (state.qbar_m, state.qbar_dot_m_s, out.qbar_m, out.qbar_dot_m_s, out.qbar_ddot_m_s2):
        assert isinstance(vec, tuple)
        assert all(type(x) is float for x in vec)


@pytest.mark.parametrize("b", [0.0, -10.0, math.nan, math.inf, "10"])
def test_rejects_invalid_gain(b):
    with pytest.raises(ValueError, match="b_prime_per_s"):
        FilterParams(b_prime_per_s=b)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan])
def test_rejects_invalid_dt(dt):
    with pytest.raises(ValueError, match="dt_s"):
        step(FilterState(), (0.0, 0.0, 0.0), dt)


def test_params_are_a_float_named_tuple_validated_on_replace():
    params = FilterParams(b_prime_per_s=40)
    assert type(params.b_prime_per_s) is float and params.k_prime_per_s2 == 1600.0
    assert params._replace(b_prime_per_s=5).b_prime_per_s == 5.0
    with pytest.raises(ValueError, match="b_prime_per_s"):
        params._replace(b_prime_per_s=0.0)
