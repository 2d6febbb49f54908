"""Kinematic virtual point (VP) and haptic feedback (paper Sec. 4, (21), (23), (24), (27)).

The VP's velocity is p' = eta qbar - grad phi(p) (21), with p'' and p''' by (23) and (24) for
the tracker; the feedback is y = (x' + grad phi(p)) / eta (27). A group's VPs run the same
stages coupled (`group_derivatives`). As implemented: docs/equations.md, sections 6, 7, 14.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.jit import repeated, replaced
from core.vec import Vec3, validated_replace
from slave.group import GroupParams, group_gradient, group_hessian_rate_times, group_hessian_times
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
    p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
    eta = params.eta_per_s
    v = velocity(p, filt, potential, eta, descent, ZERO3)
    a = acceleration(p, filt, potential, eta, descent, descent_decel_mps2, v, ZERO3)
    j = jerk(p, filt, potential, eta, descent, descent_decel_mps2, v, a, ZERO3)
    return VpReference(p, v, a, j)


# The three stages of `derivatives`, each with a coupling term subtracted: the group's share of
# grad Phi, of sum_j H_ij p_j' and of sum_j (H_ij p_j'' + dH_ij/dt p_j') (slave.group). A lone
# VP passes zeros, and x - 0.0 is x to the last bit.


def velocity(
    p: Vec3,
    filt: FilterOutput,
    potential: Potential,
    eta: float,
    descent: DescentCommand,
    coupling: Vec3,
) -> Vec3:
    """p' of (21), less `coupling`."""
    q0, q1, q2 = filt.qbar_m
    c0, c1, c2 = coupling
    active = potential_active(potential, p)
    if descent.command_mps > 0.0:
        g0, g1, g2 = potential_gradient(potential, p) if active else ZERO3
        return (eta * q0 - g0 - c0, eta * q1 - g1 - c1, descent.command_mps - g2 - c2)
    if not active:
        # Free space: grad phi, H and dH/dt vanish and (21), (23), (24) reduce to eta qbar^(n).
        return (eta * q0 - c0, eta * q1 - c1, eta * q2 - c2)
    g0, g1, g2 = potential_gradient(potential, p)
    return (eta * q0 - g0 - c0, eta * q1 - g1 - c1, eta * q2 - g2 - c2)


def acceleration(
    p: Vec3,
    filt: FilterOutput,
    potential: Potential,
    eta: float,
    descent: DescentCommand,
    decel: float,
    v: Vec3,
    coupling: Vec3,
) -> Vec3:
    """p'' of (23) at p' = v, less `coupling` (with the descent limit's V', `derivatives`)."""
    qd0, qd1, qd2 = filt.qbar_dot_m_s
    c0, c1, c2 = coupling
    v0, v1, v2 = v
    active = potential_active(potential, p)
    limited = descent.command_mps > 0.0
    if not active and not limited:
        return (eta * qd0 - c0, eta * qd1 - c1, eta * qd2 - c2)
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = (
        potential_hessian(potential, p) if active else ZERO33
    )
    a0 = eta * qd0 - (h00 * v0 + h01 * v1 + h02 * v2) - c0
    a1 = eta * qd1 - (h10 * v0 + h11 * v1 + h12 * v2) - c1
    if limited:
        s = descent.weight
        l1 = -(decel / descent.limit_mps) * v2  # L'
        a2 = s * (eta * qd2) + (1.0 - s) * l1 - (h20 * v0 + h21 * v1 + h22 * v2) - c2
    else:
        a2 = eta * qd2 - (h20 * v0 + h21 * v1 + h22 * v2) - c2
    return (a0, a1, a2)


def jerk(
    p: Vec3,
    filt: FilterOutput,
    potential: Potential,
    eta: float,
    descent: DescentCommand,
    decel: float,
    v: Vec3,
    a: Vec3,
    coupling: Vec3,
) -> Vec3:
    """p''' of (24) at p' = v and p'' = a, less `coupling` (the descent limit's V'')."""
    qd2 = filt.qbar_dot_m_s[2]
    qa0, qa1, qa2 = filt.qbar_ddot_m_s2
    c0, c1, c2 = coupling
    v0, v1, v2 = v
    a0, a1, a2 = a
    active = potential_active(potential, p)
    limited = descent.command_mps > 0.0
    if not active and not limited:
        return (eta * qa0 - c0, eta * qa1 - c1, eta * qa2 - c2)
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = (
        potential_hessian(potential, p) if active else ZERO33
    )
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        potential_hessian_rate(potential, p, v) if active else ZERO33
    )
    j0 = eta * qa0 - (h00 * a0 + h01 * a1 + h02 * a2) - (r00 * v0 + r01 * v1 + r02 * v2) - c0
    j1 = eta * qa1 - (h10 * a0 + h11 * a1 + h12 * a2) - (r10 * v0 + r11 * v1 + r12 * v2) - c1
    if limited:
        lim, s = descent.limit_mps, descent.weight
        c = decel / lim
        l1 = -c * v2  # L'
        l2 = -c * (a2 - l1 * v2 / lim)  # L''
        e = eta * qd2 - l1
        vz2 = descent.curvature * e * e + s * (eta * qa2) + (1.0 - s) * l2  # V''
        j2 = vz2 - (h20 * a0 + h21 * a1 + h22 * a2) - (r20 * v0 + r21 * v1 + r22 * v2) - c2
    else:
        j2 = eta * qa2 - (h20 * a0 + h21 * a1 + h22 * a2) - (r20 * v0 + r21 * v1 + r22 * v2) - c2
    return (j0, j1, j2)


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
    return taylor_step(ref, dt_s), ref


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


def group_derivatives(
    ps: tuple[Vec3, ...],
    filts: tuple[FilterOutput, ...],
    potential: Potential,
    group: GroupParams,
    params: VirtualPointParams,
    descents: tuple[DescentCommand, ...],
    descent_decel_mps2: float,
) -> tuple[VpReference, ...]:
    """(21), (23), (24) for every VP of a group (docs/equations.md 14): each VP's own terms, as
    `derivatives`, less the group's couplings, which need every VP's previous stage:
    grad_i (Psi + F), then sum_j H_ij p_j', then sum_j (H_ij p_j'' + dH_ij/dt p_j')."""
    eta, decel = params.eta_per_s, descent_decel_mps2
    couple = group_gradient(group, ps)
    vs = ps
    for i in range(len(ps)):
        vs = replaced(vs, i, velocity(ps[i], filts[i], potential, eta, descents[i], couple[i]))
    couple = group_hessian_times(group, ps, vs)
    accs = ps
    for i in range(len(ps)):
        a = acceleration(ps[i], filts[i], potential, eta, descents[i], decel, vs[i], couple[i])
        accs = replaced(accs, i, a)
    h = group_hessian_times(group, ps, accs)
    r = group_hessian_rate_times(group, ps, vs, vs)
    refs = repeated(VpReference(ps[0], vs[0], accs[0], ZERO3), ps)
    for i in range(len(ps)):
        c = (h[i][0] + r[i][0], h[i][1] + r[i][1], h[i][2] + r[i][2])
        j = jerk(ps[i], filts[i], potential, eta, descents[i], decel, vs[i], accs[i], c)
        refs = replaced(refs, i, VpReference(ps[i], vs[i], accs[i], j))
    return refs


def taylor_step(ref: VpReference, dt_s: float) -> VirtualPointState:
    """p(t + dt) = p + dt p' + dt^2/2 p'' + dt^3/6 p''' (`step`)."""
    h2 = 0.5 * dt_s * dt_s
    h3 = h2 * dt_s / 3.0
    (p0, p1, p2), (v0, v1, v2) = ref.p_m, ref.p_dot_m_s
    (a0, a1, a2), (j0, j1, j2) = ref.p_ddot_m_s2, ref.p_dddot_m_s3
    return VirtualPointState(
        (
            p0 + dt_s * v0 + h2 * a0 + h3 * j0,
            p1 + dt_s * v1 + h2 * a1 + h3 * j1,
            p2 + dt_s * v2 + h2 * a2 + h3 * j2,
        )
    )
