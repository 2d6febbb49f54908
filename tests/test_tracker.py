"""The adaptive backstepping tracker: API, equilibrium and the decoding law (13).

As implemented: docs/equations.md, section 3.
"""

import numpy as np
import pytest

from slave import so3
from slave.backstepping import ControllerLimits, ControllerState
from slave.plant import G_MPS2, MixedPlant, QuadState
from slave.tracker import BacksteppingTracker, TrackerGains, tracker_step


def test_public_api_shapes_and_hover_equilibrium():
    trk = BacksteppingTracker(mass_init=0.8)
    x = np.array([0.1, 0.2, -1.0])
    zero = np.zeros(3)
    thrust, rates = trk.update(1e-3, x, zero, np.eye(3), x, zero, zero, zero)
    assert isinstance(thrust, float) and rates.shape == (3,)
    assert thrust == pytest.approx(0.8 * G_MPS2)
    np.testing.assert_allclose(rates, 0.0, atol=1e-15)
    for _ in range(100):
        thrust, rates = trk.update(1e-3, x, zero, np.eye(3), x, zero, zero, zero)
    assert trk.thrust == pytest.approx(0.8 * G_MPS2, rel=1e-12)
    assert trk.mass_estimate == pytest.approx(0.8, rel=1e-12)


def test_validation_names_the_parameter():
    with pytest.raises(ValueError, match="eps"):
        BacksteppingTracker(gains=TrackerGains(eps=2.0))  # b / m_max = 1.6
    with pytest.raises(ValueError, match="mass_init"):
        BacksteppingTracker(mass_init=5.0)
    with pytest.raises(ValueError, match="gain k"):
        TrackerGains(k=-1.0)
    with pytest.raises(ValueError, match="mass_bounds"):
        BacksteppingTracker(mass_bounds=(1.0, 0.5))


def test_mass_projection_holds_the_bounds():
    trk = BacksteppingTracker(
        mass_init=0.25, mass_bounds=(0.2, 2.0), gains=TrackerGains(gamma2=50.0)
    )
    x = np.array([0.0, 0.0, -1.0])
    zero = np.zeros(3)
    # Far below the target pushes mhat down (y1 along -e3); it must stop at the bound.
    for _ in range(2000):
        trk.update(1e-3, x, np.array([0, 0, -1.0]), np.eye(3), x + [0, 0, 1.0], zero, zero, zero)
        assert 0.2 <= trk.mass_estimate <= 2.0
    assert trk.mass_estimate == pytest.approx(0.2)


def _nu_e(gains, state, x, v, R, ref, g=G_MPS2):
    """nu_e = -lambda R e3 + mhat g e3 - nu (docs/equations.md, section 3), numpy."""
    xd, xd1, xd2, _ = (np.array(r) for r in ref)
    m = state.mass_kg
    nu = m * xd2 - gains.b * (np.array(v) - xd1) - gains.k * (np.array(x) - xd)
    Rm = so3.to_array(R)
    return -state.thrust_N * Rm[:, 2] + m * g * np.array([0, 0, 1.0]) - nu


def test_decoding_realises_the_backstepping_law_10():
    """With mhat = m (so (15) is exact), nu_e' = -gamma1 y1 - alpha nu_e along the closed loop.

    This checks the whole of nubar (19-20), x_d''' included, against a finite difference of
    nu_e taken on the exactly integrated plant.
    """
    gains = TrackerGains(adapt=False)
    limits = ControllerLimits()
    plant = MixedPlant(mass_kg=0.8, ground=False)
    R = so3.from_euler_zyx(0.1, -0.05, 0.0)
    s = QuadState(x=(0.3, -0.2, -0.9), v=(0.2, 0.1, -0.1), R=R)
    ctrl = ControllerState(thrust_N=7.5, mass_kg=0.8)
    t, h = 0.7, 1e-6
    w = 2 * np.pi / 7

    def ref(t):
        return (
            (0.9 * np.cos(w * t), 0.9 * np.sin(w * t), -1.0 + 0.1 * t**3),
            (-0.9 * w * np.sin(w * t), 0.9 * w * np.cos(w * t), 0.3 * t**2),
            (-0.9 * w**2 * np.cos(w * t), -0.9 * w**2 * np.sin(w * t), 0.6 * t),
            (0.9 * w**3 * np.sin(w * t), -0.9 * w**3 * np.cos(w * t), 0.6),
        )

    r0 = ref(t)
    ne0 = _nu_e(gains, ctrl, s.x, s.v, s.R, r0)
    ctrl1, cmd = tracker_step(gains, limits, ctrl, h, s.x, s.v, s.R, *r0)
    s1 = plant.step(s, cmd.thrust_N, cmd.rates, h)
    ne1 = _nu_e(gains, ctrl1, s1.x, s1.v, s1.R, ref(t + h))
    fd = (ne1 - ne0) / h
    e = np.array(s.x) - r0[0]
    ed = np.array(s.v) - r0[1]
    law = -gains.gamma1 * (ed + gains.eps * e) - gains.alpha * ne0
    np.testing.assert_allclose(fd, law, atol=2e-4 * np.linalg.norm(law) + 1e-6)


def test_acceleration_estimate_is_15():
    trk = BacksteppingTracker(mass_init=0.6)
    R = so3.to_array(so3.from_euler_zyx(0.2, 0.1, 0.0))
    zero = np.zeros(3)
    trk.update(1e-3, zero, zero, R, zero, zero, zero, zero)
    lam = 0.6 * G_MPS2
    np.testing.assert_allclose(
        trk.last.accel_estimate, -(lam / 0.6) * R[:, 2] + [0, 0, G_MPS2], atol=1e-12
    )


def jit_typable(value):
    """A float, int or bool, or a tuple (NamedTuples included) of such values, recursively."""
    if isinstance(value, tuple):
        return all(jit_typable(v) for v in value)
    return type(value) in (float, int, bool)


def test_records_are_typed_named_tuples():
    """Gains, limits, state and command: plain NamedTuples a JIT can type, ints made floats."""
    gains = TrackerGains(b=3, k=6, adapt=1)
    limits = ControllerLimits(mass_bounds_kg=(1, 2), thrust_bounds_N=(1, 30), g_mps2=10)
    assert gains.b == 3.0 and gains.adapt is True and limits.mass_bounds_kg == (1.0, 2.0)
    ctrl = ControllerState(thrust_N=15.0, mass_kg=1.5)
    x = (0.1, 0.0, -1.0)
    z = (0.0, 0.0, 0.0)
    ctrl1, cmd = tracker_step(gains, limits, ctrl, 1e-3, x, z, so3.IDENTITY, z, z, z, z)
    for record in (gains, limits, ctrl, ctrl1, cmd, TrackerGains(), ControllerLimits()):
        assert isinstance(record, tuple) and hasattr(record, "_fields")
        assert jit_typable(record), record
    assert gains._replace(adapt=False).adapt is False
    with pytest.raises(ValueError, match="gain alpha"):
        gains._replace(alpha=0.0)
    with pytest.raises(ValueError, match="thrust_bounds"):
        limits._replace(thrust_bounds_N=(2.0, 1.0))
