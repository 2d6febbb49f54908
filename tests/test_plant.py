"""The simulated quadrotors: equilibria, exactness of the mixed plant, SO(3), ground contact."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from slave import so3
from slave.plant import G_MPS2, DynamicPlant, MixedPlant, QuadState, hover_state, make_plant
from tests.tiers import examples

rate = st.floats(-3.0, 3.0, allow_nan=False)


@pytest.mark.parametrize("plant", [MixedPlant(), DynamicPlant()])
def test_hover_is_an_equilibrium(plant):
    s = hover_state((0.3, -0.2, -1.0), plant.mass_kg)
    for _ in range(2000):
        s = plant.step(s, plant.mass_kg * G_MPS2, (0.0, 0.0, 0.0), 1e-3)
    np.testing.assert_allclose(s.x, (0.3, -0.2, -1.0), atol=1e-12)
    np.testing.assert_allclose(s.v, (0.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(s.R, so3.IDENTITY, atol=1e-15)


def _ode(t, y, m, lam, w, delta):
    R = y[6:].reshape(3, 3)
    S = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    acc = (-lam * R[:, 2] + delta) / m + np.array([0, 0, G_MPS2])
    return np.concatenate([y[3:6], acc, (R @ S).ravel()])


@given(rate, rate, rate, st.floats(2.0, 20.0), st.floats(-2.0, 2.0))
@settings(max_examples=examples(25), deadline=None)
def test_mixed_step_is_the_exact_zero_order_hold_solution(w1, w2, w3, lam, push):
    plant = MixedPlant(mass_kg=0.8, ground=False)
    R0 = so3.from_euler_zyx(0.2, -0.1, 0.4)
    s0 = QuadState(x=(0.1, 0.2, -1.0), v=(0.5, -0.3, 0.1), R=R0)
    h = 0.05
    delta = (push, 0.5 * push, 0.0)
    s1 = plant.step(s0, lam, (w1, w2, w3), h, delta)
    y0 = np.concatenate([s0.x, s0.v, np.array(R0)])
    ref = solve_ivp(
        _ode,
        (0, h),
        y0,
        args=(0.8, lam, (w1, w2, w3), np.array(delta)),
        rtol=1e-12,
        atol=1e-13,
        method="DOP853",
    ).y[:, -1]
    np.testing.assert_allclose(s1.x, ref[0:3], atol=1e-10)
    np.testing.assert_allclose(s1.v, ref[3:6], atol=1e-9)
    np.testing.assert_allclose(s1.R, ref[6:], atol=1e-9)


@given(st.lists(st.tuples(rate, rate, rate), min_size=1, max_size=50))
@settings(max_examples=examples(30), deadline=None)
def test_R_stays_on_SO3(rate_sequence):
    for plant in (MixedPlant(ground=False), DynamicPlant(ground=False)):
        s = hover_state(mass_kg=plant.mass_kg)
        for _ in range(20):
            for w in rate_sequence:
                s = plant.step(s, 7.0, w, 1e-2)
        R = so3.to_array(s.R)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(R) - 1.0) < 1e-12


@pytest.mark.parametrize("kind", ["mixed", "dynamic"])
def test_ground_is_solid_and_the_vehicle_takes_off_again(kind):
    plant = make_plant(kind, 0.8)
    s = QuadState(x=(0.0, 0.0, -0.5), v=(0.4, 0.0, 0.0), R=so3.IDENTITY)
    for _ in range(3000):  # motors off: falls and lands
        s = plant.step(s, 0.0, (0.0, 0.0, 0.0), 1e-3)
        assert s.x[2] <= 0.0
    assert s.on_ground and s.v == (0.0, 0.0, 0.0)
    for _ in range(500):  # weight-level thrust: stays put, no sliding
        s = plant.step(s, 0.8 * G_MPS2 * 0.99, (0.0, 0.0, 0.0), 1e-3)
    assert s.x[2] == 0.0 and s.v == (0.0, 0.0, 0.0)
    for _ in range(1000):  # 1.5 g of thrust: lifts off
        s = plant.step(s, 1.5 * 0.8 * G_MPS2, (0.0, 0.0, 0.0), 1e-3)
    assert s.x[2] < -0.1


def test_dynamic_rate_loop_tracks_commanded_rates_with_lag():
    plant = DynamicPlant(ground=False)
    s = hover_state(mass_kg=plant.mass_kg)
    cmd = (0.5, -0.3, 0.2)
    s = plant.step(s, 0.8 * G_MPS2, cmd, 1e-3)
    assert np.linalg.norm(s.w) < 0.05 * np.linalg.norm(cmd)  # not instantaneous
    for _ in range(500):
        s = plant.step(s, 0.8 * G_MPS2, cmd, 1e-3)
    np.testing.assert_allclose(s.w, cmd, rtol=1e-3)


def test_dynamic_drag_sets_a_terminal_velocity():
    plant = DynamicPlant(drag_Nspm=0.4, ground=False)
    s = hover_state(mass_kg=0.8)
    s = QuadState(x=s.x, v=s.v, R=so3.from_euler_zyx(0.0, -0.1, 0.0), thrust_N=0.8 * G_MPS2)
    thrust = 0.8 * G_MPS2 / np.cos(0.1)  # holds altitude at this pitch
    for _ in range(20000):
        s = plant.step(s, thrust, (0.0, 0.0, 0.0), 1e-3)
    expected = thrust * np.sin(0.1) / 0.4  # forward thrust balances drag
    assert s.v[0] == pytest.approx(expected, rel=1e-3)


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="mass_kg"):
        MixedPlant(mass_kg=0.0)
    with pytest.raises(ValueError, match="motor_tau_s"):
        DynamicPlant(motor_tau_s=-1.0)
    with pytest.raises(ValueError, match="unknown plant"):
        make_plant("rocket", 0.8)


def jit_typable(value):
    """A float, int or bool, or a tuple (NamedTuples included) of such values, recursively."""
    if isinstance(value, tuple):
        return all(jit_typable(v) for v in value)
    return type(value) in (float, int, bool)


@pytest.mark.parametrize("plant", [MixedPlant(mass_kg=1), DynamicPlant(mass_kg=1, max_thrust_N=30)])
def test_plants_and_states_are_typed_named_tuples(plant):
    assert plant.mass_kg == 1.0 and jit_typable(plant)
    s = plant.step(hover_state((0.0, 0.0, -1.0), 1.0), 9.0, (0.1, 0.0, 0.0), 1e-3)
    assert isinstance(s, QuadState) and jit_typable(s) and len(s.R) == 9
    assert plant._replace(mass_kg=2).mass_kg == 2.0
    with pytest.raises(ValueError, match="mass_kg"):
        plant._replace(mass_kg=-1.0)


def test_dynamic_plant_substeps_must_be_an_integer():
    assert DynamicPlant(substeps=np.int64(3)).substeps == 3
    for bad in (0, 2.5, "4"):
        with pytest.raises(ValueError, match="substeps"):
            DynamicPlant(substeps=bad)
