"""Virtual stylus: force limit, workspace wall (holding, passive, not sticky), integration."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from master.stylus import (
    StylusParams,
    StylusState,
    kinetic_energy,
    saturate_force,
    stylus_step,
    wall_potential,
)
from tests.tiers import examples

DT = 0.0005  # master period, s (2 kHz)
ZERO = (0.0, 0.0, 0.0)
P = StylusParams()


def unit(rng: random.Random) -> np.ndarray:
    u = np.array([rng.gauss(0.0, 1.0) for _ in range(3)])
    return u / np.linalg.norm(u)


def stored(params: StylusParams, s: StylusState) -> float:
    return kinetic_energy(params, s) + wall_potential(params, s.q)


def test_defaults_are_the_omega3_like_device() -> None:
    assert (P.mass_kg, P.radius_m, P.force_limit_N) == (0.25, 0.08, 12.0)
    assert (P.wall_stiffness_N_per_m, P.wall_damping_Ns_per_m) == (2000.0, 20.0)


@given(st.tuples(*(st.floats(-100.0, 100.0),) * 3), st.floats(0.1, 50.0))
def test_saturation_keeps_direction_and_caps_norm(tau, limit) -> None:
    out = np.array(saturate_force(tau, limit))
    t = np.array(tau)
    n = float(np.linalg.norm(t))
    if n <= limit:
        assert np.array_equal(out, t)
    else:
        assert np.linalg.norm(out) == pytest.approx(limit, rel=1e-14)
        np.testing.assert_allclose(out * n / limit, t, rtol=1e-12, atol=1e-12)


def test_force_limit_is_applied_in_the_step() -> None:
    s = StylusState((0.01, 0.0, 0.0), ZERO)
    out = stylus_step(P, s, (300.0, 400.0, 0.0), ZERO, DT)  # 500 N commanded
    dv = np.array(out.q_dot)
    np.testing.assert_allclose(dv * P.mass_kg / DT, (7.2, 9.6, 0.0), rtol=1e-12)
    # The hand's force is not the actuator's: it is not limited.
    out = stylus_step(P, s, ZERO, (300.0, 400.0, 0.0), DT)
    np.testing.assert_allclose(np.array(out.q_dot) * P.mass_kg / DT, (300.0, 400.0, 0.0))


def test_free_motion_matches_semi_implicit_euler_closed_form() -> None:
    """Constant force from rest: v_n = n a h, q_n = a h^2 n (n + 1) / 2 (and -> a t^2 / 2)."""
    F = np.array([0.3, -0.2, 0.1])
    a = F / P.mass_kg
    s = StylusState(ZERO, ZERO)
    n = 400
    for _ in range(n):
        s = stylus_step(P, s, ZERO, tuple(F), DT)
    np.testing.assert_allclose(s.q_dot, a * n * DT, rtol=1e-12)
    np.testing.assert_allclose(s.q, a * DT**2 * n * (n + 1) / 2, rtol=1e-12)
    t = n * DT
    np.testing.assert_allclose(s.q, a * t**2 / 2, rtol=2.0 / n)


def test_wall_holds_a_12_N_push() -> None:
    """A steady 12 N outward push: penetration settles at F / k_w, overshoot within the
    undamped energy bound F/k + sqrt((F/k)^2 + M v_in^2 / k)."""
    rng = random.Random(5)
    for _ in range(5):
        u = unit(rng)
        F = 12.0
        s = StylusState(tuple(0.07 * u), ZERO)
        v_in, r_max = 0.0, 0.0
        for _ in range(4000):
            if np.linalg.norm(s.q) <= P.radius_m:
                v_in = max(v_in, float(np.dot(s.q_dot, u)))
            s = stylus_step(P, s, ZERO, tuple(F * u), DT)
            r_max = max(r_max, float(np.linalg.norm(s.q)))
        k = P.wall_stiffness_N_per_m
        assert np.linalg.norm(s.q) == pytest.approx(P.radius_m + F / k, abs=1e-9)
        assert np.linalg.norm(s.q_dot) < 1e-6
        bound = F / k + math.sqrt((F / k) ** 2 + P.mass_kg * v_in**2 / k)
        assert P.radius_m + F / k < r_max <= P.radius_m + bound
        assert r_max < 0.1  # about 1 cm of overshoot from a 1 cm run-up at full force


@settings(max_examples=examples(60), deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(0.05, 3.0),
    st.floats(0.0, 1.0),
    st.sampled_from([(2000.0, 20.0), (2000.0, 0.0), (1e6, 20.0), (0.0, 20.0)]),
)
def test_free_bounce_never_gains_energy(seed, speed, tangential, wall) -> None:
    """No force but the wall's: KE + wall energy never increases, step by step, whatever the
    wall stiffness (1e6 N/m would make an explicit wall unstable at 2 kHz)."""
    params = StylusParams(wall_stiffness_N_per_m=wall[0], wall_damping_Ns_per_m=wall[1])
    rng = random.Random(seed)
    u = unit(rng)
    w = unit(rng)
    w -= np.dot(w, u) * u
    w /= np.linalg.norm(w)
    v = speed * (u + tangential * w) / math.hypot(1.0, tangential)
    s = StylusState(tuple(0.075 * u), tuple(v))
    E_prev = stored(params, s)
    E_start = E_prev
    for _ in range(3000):
        s = stylus_step(params, s, ZERO, ZERO, DT)
        E = stored(params, s)
        assert E <= E_prev + 1e-15 * E_start
        E_prev = E
    if params.wall_stiffness_N_per_m > 0.0:
        assert np.linalg.norm(s.q) < P.radius_m + 0.05  # bounced back, not through
    if params.wall_damping_Ns_per_m > 0.0 or params.wall_stiffness_N_per_m == 0.0:
        assert E_prev < E_start


@settings(max_examples=examples(60), deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([(2000.0, 20.0), (2000.0, 0.0), (1e5, 5.0)]),
)
def test_wall_is_passive_under_random_forcing(seed, wall) -> None:
    """Random piecewise-constant pushes, pulls and slides at the wall:
    sum f.dq >= (KE + wall energy)(n) - (KE + wall energy)(0) at every step."""
    params = StylusParams(wall_stiffness_N_per_m=wall[0], wall_damping_Ns_per_m=wall[1])
    rng = random.Random(seed)
    u = unit(rng)
    s = StylusState(tuple(0.078 * u), tuple(rng.uniform(-0.3, 0.3) for _ in range(3)))
    E0 = stored(params, s)
    work = 0.0
    f = ZERO
    hold = 0
    contact_steps = 0
    for _ in range(4000):
        if hold == 0:
            # mostly outward (into the wall) with a random tangential part, sometimes inward
            radial = rng.uniform(-5.0, 20.0)
            f = tuple(radial * u + rng.uniform(0.0, 10.0) * unit(rng))
            hold = rng.randint(1, 100)
        hold -= 1
        nxt = stylus_step(params, s, ZERO, f, DT)
        work += float(np.dot(f, np.subtract(nxt.q, s.q)))
        s = nxt
        contact_steps += wall_potential(params, s.q) > 0.0
        assert work >= stored(params, s) - E0 - 1e-12 * (1.0 + abs(work))
    assert contact_steps > 100  # the wall was actually worked


def test_wall_is_not_sticky() -> None:
    """Leaving the wall faster than it relaxes, the handle feels no force at all."""
    u = np.array([0.0, 0.6, 0.8])
    s = StylusState(tuple((P.radius_m + 0.002) * u), tuple(-2.0 * u))  # k d = 4 < b |v| = 40
    out = stylus_step(P, s, ZERO, ZERO, DT)
    assert out.q_dot == s.q_dot
    # Penetrated and still pushing in: the wall pushes back.
    s = StylusState(tuple((P.radius_m + 0.002) * u), tuple(0.1 * u))
    out = stylus_step(P, s, ZERO, ZERO, DT)
    assert np.dot(out.q_dot, u) < 0.1
    # Inside the workspace nothing acts.
    s = StylusState(tuple(0.05 * u), tuple(0.3 * u))
    assert stylus_step(P, s, ZERO, ZERO, DT).q_dot == s.q_dot


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass_kg", 0.0),
        ("radius_m", -0.1),
        ("wall_stiffness_N_per_m", -1.0),
        ("wall_damping_Ns_per_m", float("nan")),
        ("force_limit_N", 0.0),
        ("force_limit_N", float("nan")),
        ("mass_kg", float("inf")),
    ],
)
def test_parameters_are_validated(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        StylusParams(**{field: value})


def test_force_limit_may_be_infinite() -> None:
    params = StylusParams(force_limit_N=math.inf)
    out = stylus_step(params, StylusState(ZERO, ZERO), (1e3, 0.0, 0.0), ZERO, DT)
    assert out.q_dot[0] == pytest.approx(1e3 * DT / params.mass_kg)


def test_a_device_registered_in_a_test_is_offered_and_made_by_the_master() -> None:
    """The device registry: a kind registered here is a `--device` choice and the master's
    make_device builds it (with the stylus' force limit); a name taken is refused."""
    from master.devices import (
        DEVICES,
        DeviceKind,
        VirtualStylusDevice,
        device_kinds,
        register_device,
    )
    from master.node import device_choices

    class HalfLimitStylus(VirtualStylusDevice):
        name = "half-test"

        def __init__(self, params: StylusParams) -> None:
            super().__init__(params._replace(force_limit_N=0.5 * params.force_limit_N))

    if "half-test" not in DEVICES:
        register_device(DeviceKind("half-test", "a stylus at half the force", HalfLimitStylus))
    assert {"stylus", "omega3", "half-test", "replay"} <= set(device_choices())
    made = device_kinds()["half-test"].make(StylusParams(force_limit_N=12.0))
    assert isinstance(made, HalfLimitStylus) and made.force_limit_N == 6.0
    with pytest.raises(ValueError, match="registered already"):
        register_device(DeviceKind("stylus", "again", VirtualStylusDevice))
