"""Kinematic virtual point (VP) and haptic feedback (paper Sec. 4, (21), (23), (24), (27)).

The VP's velocity is p' = eta qbar - grad phi(p) (21), with p'' and p''' by (23) and (24) for
the tracker; the feedback is y = (x' + grad phi(p)) / eta (27). As implemented:
docs/equations.md, sections 6 and 7.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace
from slave.leash import NO_DESCENT, DescentCommand
from slave.potential import (
    ZERO3,
    ZERO33,
    Potential,
    potential_active,
    potential_gradient,
    potential_hessian,
    potential_hessian_rate,
)
from slave.smoothing_filter import FilterOutput


class _VirtualPointFields(NamedTuple):
    """Fields of `VirtualPointParams`."""

    eta_per_s: float  # eta: VP speed per metre of master deflection (1/s)


class VirtualPointParams(_VirtualPointFields):
    """Scale of (21).

    A NamedTuple of floats (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, eta_per_s: float = 10.0) -> Self:
        eta = eta_per_s
        is_number = isinstance(eta, int | float) and not isinstance(eta, bool)
        if not (is_number and math.isfinite(eta) and eta > 0.0):
            raise ValueError(f"eta_per_s must be > 0 and finite, got {eta!r}")
        return super().__new__(cls, float(eta))

    _replace = validated_replace  # a copy, validated like the constructor


DEFAULT_VP_PARAMS = VirtualPointParams()


class VirtualPointState(NamedTuple):
    """State of (21) (plain NamedTuple: built positionally every period)."""

    p_m: Vec3  # VP position, NED world (m)


class VpReference(NamedTuple):
    """The VP and its derivatives at one instant: x_d, x_d', x_d'', x_d''' for the tracker."""

    p_m: Vec3  # VP position, NED world (m)
    p_dot_m_s: Vec3  # p' of (21) (m/s)
    p_ddot_m_s2: Vec3  # p'' of (23) (m/s^2)
    p_dddot_m_s3: Vec3  # p''' of (24) (m/s^3)


def derivatives(
    p_m: Sequence[float],
    filt: FilterOutput,
    potential: Potential,
    params: VirtualPointParams = DEFAULT_VP_PARAMS,
    descent: DescentCommand = NO_DESCENT,
    descent_decel_mps2: float = 0.0,
) -> VpReference:
    """p', p'', p''' of (21), (23), (24) at position p for the filter output qbar, qbar', qbar''.

    `descent` is the leash's ground limit at p (`slave.leash.descent_command`): where it binds
    (its command > 0), the vertical command d = eta qbar_z is V = L + g(d - L) instead, with
    L = sqrt(v0^2 + 2 a h) of the VP's height h = -p_z. L's rates follow the VP,
    L' = -(a / L) p'_z and L'' = -(a / L) (p''_z - L' p'_z / L), and V' = g' d' + (1 - g') L',
    V'' = g'' (d' - L')^2 + g' d'' + (1 - g') L'': p'' and p''' tell the tracker of the
    deceleration (a = `descent_decel_mps2`).
    """
    eta = params.eta_per_s
    p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
    q0, q1, q2 = filt.qbar_m
    qd0, qd1, qd2 = filt.qbar_dot_m_s
    qa0, qa1, qa2 = filt.qbar_ddot_m_s2
    if descent.command_mps > 0.0:
        return _limited(
            p,
            (q0, q1, qd0, qd1, qa0, qa1),
            (eta * qd2, eta * qa2),
            descent,
            potential,
            eta,
            descent_decel_mps2,
        )

    if not potential_active(potential, p):
        # Free space: grad phi, H and dH/dt vanish and (21), (23), (24) reduce to eta qbar^(n).
        return VpReference(
            p,
            (eta * q0, eta * q1, eta * q2),
            (eta * qd0, eta * qd1, eta * qd2),
            (eta * qa0, eta * qa1, eta * qa2),
        )
    g0, g1, g2 = potential_gradient(potential, p)
    v0, v1, v2 = eta * q0 - g0, eta * q1 - g1, eta * q2 - g2

    h00, h01, h02, h10, h11, h12, h20, h21, h22 = potential_hessian(potential, p)
    a0 = eta * qd0 - (h00 * v0 + h01 * v1 + h02 * v2)
    a1 = eta * qd1 - (h10 * v0 + h11 * v1 + h12 * v2)
    a2 = eta * qd2 - (h20 * v0 + h21 * v1 + h22 * v2)

    r00, r01, r02, r10, r11, r12, r20, r21, r22 = potential_hessian_rate(potential, p, (v0, v1, v2))
    j0 = eta * qa0 - (h00 * a0 + h01 * a1 + h02 * a2) - (r00 * v0 + r01 * v1 + r02 * v2)
    j1 = eta * qa1 - (h10 * a0 + h11 * a1 + h12 * a2) - (r10 * v0 + r11 * v1 + r12 * v2)
    j2 = eta * qa2 - (h20 * a0 + h21 * a1 + h22 * a2) - (r20 * v0 + r21 * v1 + r22 * v2)
    return VpReference(p, (v0, v1, v2), (a0, a1, a2), (j0, j1, j2))


def _limited(
    p: Vec3,
    qh: tuple[float, float, float, float, float, float],
    dz: tuple[float, float],
    cmd: DescentCommand,
    potential: Potential,
    eta: float,
    decel: float,
) -> VpReference:
    """`derivatives` with the vertical command V of the descent limit (see there).

    `qh` holds qbar, qbar', qbar'' in x and y; `dz` holds d' and d'' of d = eta qbar_z.
    """
    q0, q1, qd0, qd1, qa0, qa1 = qh
    d1, d2 = dz
    lim, s = cmd.limit_mps, cmd.weight
    c = decel / lim
    active = potential_active(potential, p)
    g0, g1, g2 = potential_gradient(potential, p) if active else ZERO3
    v0, v1, v2 = eta * q0 - g0, eta * q1 - g1, cmd.command_mps - g2
    l1 = -c * v2  # L'
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = (
        potential_hessian(potential, p) if active else ZERO33
    )
    a0 = eta * qd0 - (h00 * v0 + h01 * v1 + h02 * v2)
    a1 = eta * qd1 - (h10 * v0 + h11 * v1 + h12 * v2)
    a2 = s * d1 + (1.0 - s) * l1 - (h20 * v0 + h21 * v1 + h22 * v2)
    l2 = -c * (a2 - l1 * v2 / lim)  # L''
    e = d1 - l1
    vz2 = cmd.curvature * e * e + s * d2 + (1.0 - s) * l2  # V''
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        potential_hessian_rate(potential, p, (v0, v1, v2)) if active else ZERO33
    )
    j0 = eta * qa0 - (h00 * a0 + h01 * a1 + h02 * a2) - (r00 * v0 + r01 * v1 + r02 * v2)
    j1 = eta * qa1 - (h10 * a0 + h11 * a1 + h12 * a2) - (r10 * v0 + r11 * v1 + r12 * v2)
    j2 = vz2 - (h20 * a0 + h21 * a1 + h22 * a2) - (r20 * v0 + r21 * v1 + r22 * v2)
    return VpReference(p, (v0, v1, v2), (a0, a1, a2), (j0, j1, j2))


def step(
    state: VirtualPointState,
    filt: FilterOutput,
    potential: Potential,
    dt_s: float,
    params: VirtualPointParams = DEFAULT_VP_PARAMS,
    descent: DescentCommand = NO_DESCENT,
    descent_decel_mps2: float = 0.0,
) -> tuple[VirtualPointState, VpReference]:
    """Advance (21) by dt: returns (state at t + dt, reference at t).

    `filt` is the filter's output at t. Third-order Taylor step
    p(t + dt) = p + dt p' + dt^2/2 p'' + dt^3/6 p''', whose local error is O(dt^4); it is stable
    while dt times the largest Hessian eigenvalue (3 c (d0 - radius)^2 = 37 1/s at the defaults)
    stays well below 2.5. The descent limit: see `derivatives`.
    """
    if not dt_s > 0.0:
        raise ValueError("dt_s must be > 0")  # (a constant: the step is compiled too)
    ref = derivatives(state.p_m, filt, potential, params, descent, descent_decel_mps2)
    h2 = 0.5 * dt_s * dt_s
    h3 = h2 * dt_s / 3.0
    (p0, p1, p2), (v0, v1, v2) = ref.p_m, ref.p_dot_m_s
    (a0, a1, a2), (j0, j1, j2) = ref.p_ddot_m_s2, ref.p_dddot_m_s3
    new_p = (
        p0 + dt_s * v0 + h2 * a0 + h3 * j0,
        p1 + dt_s * v1 + h2 * a1 + h3 * j1,
        p2 + dt_s * v2 + h2 * a2 + h3 * j2,
    )
    return VirtualPointState(new_p), ref


def haptic_feedback(
    x_dot_m_s: Sequence[float],
    p_m: Sequence[float],
    potential: Potential,
    params: VirtualPointParams = DEFAULT_VP_PARAMS,
) -> Vec3:
    """y = (x' + grad phi(p)) / eta of (27), in metres of master position (m).

    x' is the vehicle's velocity, p the VP position at the same instant.
    """
    inv_eta = 1.0 / params.eta_per_s
    g0, g1, g2 = potential.gradient(p_m)
    return (
        (float(x_dot_m_s[0]) + g0) * inv_eta,
        (float(x_dot_m_s[1]) + g1) * inv_eta,
        (float(x_dot_m_s[2]) + g2) * inv_eta,
    )
