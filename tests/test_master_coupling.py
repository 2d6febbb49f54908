"""PD coupling (28) with the device and a hand: formula, steady state, discrete passivity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from master.coupling import CouplingParams, coupling_force, coupling_potential
from master.hand import HandParams, hand_force
from master.stylus import StylusParams, StylusState, kinetic_energy, stylus_step, wall_potential
from tests.tiers import examples

DT = 0.0005
ZERO = (0.0, 0.0, 0.0)


def test_defaults_are_those_of_equations_section_9() -> None:
    """The defaults listed in docs/equations.md, section 9."""
    c = CouplingParams()
    assert (c.B, c.K1, c.K) == ((4.0,) * 3, (40.0,) * 3, (150.0,) * 3)
    h = HandParams()
    assert (h.K_h, h.B_h) == (200.0, 4.0)


def test_coupling_force_is_eq_28() -> None:
    c = CouplingParams(B=(1.0, 2.0, 3.0), K1=(10.0, 20.0, 30.0), K=(100.0, 200.0, 300.0))
    q, v, ybar = (0.01, -0.02, 0.03), (0.1, 0.2, -0.3), (0.02, 0.0, -0.01)
    tau = coupling_force(c, q, v, ybar)
    # by hand: -b v - k1 q - k (q - ybar), axis by axis
    expected = (
        -0.1 - 0.1 - 100.0 * (-0.01),
        -0.4 + 0.4 - 200.0 * (-0.02),
        0.9 - 0.9 - 300.0 * 0.04,
    )
    np.testing.assert_allclose(tau, expected, rtol=1e-13, atol=1e-15)
    assert coupling_potential(c, q, ybar) == pytest.approx(
        0.5 * (10 * 0.01**2 + 20 * 0.02**2 + 30 * 0.03**2)
        + 0.5 * (100 * 0.01**2 + 200 * 0.02**2 + 300 * 0.04**2),
        rel=1e-13,
    )
    assert all(type(x) is float for x in coupling_force(c, np.array(q), np.array(v), ybar))


def test_steady_state_is_K_y_over_K1_plus_K() -> None:
    """y held, device released: q -> K y / (K1 + K) per axis, q' -> 0."""
    c = CouplingParams(B=(4.0, 3.0, 5.0), K1=(40.0, 10.0, 80.0), K=(150.0, 300.0, 60.0))
    ybar = (0.05, -0.04, 0.03)
    s = StylusState((0.0, 0.02, -0.01), ZERO)
    device = StylusParams()
    for _ in range(12000):
        s = stylus_step(device, s, coupling_force(c, s.q, s.q_dot, ybar), ZERO, DT)
    expected = [k * y / (k1 + k) for k1, k, y in zip(c.K1, c.K, ybar, strict=True)]
    np.testing.assert_allclose(s.q, expected, rtol=0, atol=1e-10)
    assert np.linalg.norm(s.q_dot) < 1e-8
    assert expected[0] == pytest.approx(0.05 * 150 / 190)


@settings(max_examples=examples(40), deadline=None)
@given(
    st.lists(
        st.tuples(
            st.tuples(*(st.floats(-0.05, 0.05),) * 3),  # amplitude per axis, m
            st.floats(0.1, 8.0),  # frequency, Hz
            st.floats(0.0, 2 * math.pi),  # phase
        ),
        min_size=1,
        max_size=4,
    ),
    st.tuples(*(st.floats(-0.05, 0.05),) * 3),
    st.tuples(*(st.floats(-0.5, 0.5),) * 3),
    st.tuples(*(st.floats(-0.05, 0.05),) * 3),
)
def test_sampled_coupling_creates_no_energy(waves, q0, v0, ybar) -> None:
    """ybar held (no PSPM jumps): the sampled loop device + (28) + wall is passive,
    sum f.dq >= S(n) - S(0) at every tick, S = KE + coupling springs + wall. The held forces
    leak 1/2 dq^T (K1 + K) dq per tick, which B's dissipation h q'^T B q' outweighs by
    2 B / (h (K1 + K)) = 84 at 2 kHz with the default gains (with B = 0.01 N s/m this fails)."""
    c = CouplingParams()
    device = StylusParams(force_limit_N=math.inf)
    hand = HandParams()
    s = StylusState(q0, v0)

    def stored(s: StylusState) -> float:
        return (
            kinetic_energy(device, s)
            + coupling_potential(c, s.q, ybar)
            + wall_potential(device, s.q)
        )

    S0 = stored(s)
    work = 0.0
    for n in range(4000):
        t = n * DT
        h = [0.0, 0.0, 0.0]
        hd = [0.0, 0.0, 0.0]
        for amp, freq, phase in waves:
            w = 2 * math.pi * freq
            for i in range(3):
                h[i] += amp[i] * math.sin(w * t + phase)
                hd[i] += amp[i] * w * math.cos(w * t + phase)
        f = hand_force(hand, h, hd, s.q, s.q_dot)
        nxt = stylus_step(device, s, coupling_force(c, s.q, s.q_dot, ybar), f, DT)
        work += float(np.dot(f, np.subtract(nxt.q, s.q)))
        s = nxt
        assert work >= stored(s) - S0 - 1e-13


@pytest.mark.parametrize("field", ["B", "K1", "K"])
def test_coupling_parameters_are_validated(field) -> None:
    with pytest.raises(ValueError, match=field):
        CouplingParams(**{field: (1.0, -1.0, 1.0)})
    with pytest.raises(ValueError, match=field):
        CouplingParams(**{field: (1.0, 1.0)})


def test_hand_force_is_a_spring_damper() -> None:
    p = HandParams(K_h=200.0, B_h=4.0)
    f = hand_force(p, (0.03, 0.0, -0.01), (0.1, 0.0, 0.0), (0.01, 0.01, 0.0), (0.0, 0.2, 0.1))
    np.testing.assert_allclose(f, (200 * 0.02 + 4 * 0.1, -200 * 0.01 - 4 * 0.2, -2.0 - 0.4))


@pytest.mark.parametrize("field", ["K_h", "B_h"])
def test_hand_parameters_are_validated(field) -> None:
    with pytest.raises(ValueError, match=field):
        HandParams(**{field: -1.0})


def jit_typable(value: object) -> bool:
    """A float, int or bool, or a tuple (NamedTuples included) of such values, recursively."""
    if isinstance(value, tuple):
        return all(jit_typable(v) for v in value)
    return type(value) in (float, int, bool)


def test_records_are_typed_named_tuples_normalised_at_construction() -> None:
    """Plain immutable records a JIT can type: ints become floats, sequences 3-tuples."""
    c = CouplingParams(B=[1, 2, 3], K1=np.array([10, 20, 30]), K=(100, 200, 300))
    h = HandParams(K_h=200, B_h=4)
    d = StylusParams(mass_kg=1, force_limit_N=12)
    s = stylus_step(d, StylusState(ZERO, ZERO), (1.0, 0.0, 0.0), ZERO, DT)
    for record in (c, h, d, s, CouplingParams(), HandParams(), StylusParams()):
        assert isinstance(record, tuple) and hasattr(record, "_fields")
        assert jit_typable(record), record
    assert c.K1 == (10.0, 20.0, 30.0) and d.mass_kg == 1.0
    assert c == CouplingParams(B=(1.0, 2.0, 3.0), K1=(10.0, 20.0, 30.0), K=(100.0, 200.0, 300.0))


def test_replace_validates_like_the_constructor() -> None:
    assert StylusParams()._replace(force_limit_N=5) == StylusParams(force_limit_N=5.0)
    assert type(StylusParams()._replace(force_limit_N=5).force_limit_N) is float
    assert CouplingParams()._replace(K=[1, 2, 3]).K == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="force_limit_N"):
        StylusParams()._replace(force_limit_N=0.0)
    with pytest.raises(ValueError, match="K1"):
        CouplingParams()._replace(K1=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="B_h"):
        HandParams()._replace(B_h=math.nan)
