"""Virtual stylus: a point mass in an Omega.3-like spherical workspace.

    M q'' = sat(tau) + f + f_wall

The actuator's force limit, and a wall that only pushes inwards, taken implicitly so that it
never injects energy. As implemented: docs/equations.md, section 9.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace


class _StylusFields(NamedTuple):
    """Fields of `StylusParams`."""

    mass_kg: float  # moving mass M, kg (> 0)
    radius_m: float  # workspace sphere radius R about the centre, m (> 0)
    wall_stiffness_N_per_m: float  # radial wall spring on penetration, N/m (>= 0)
    wall_damping_Ns_per_m: float  # radial wall damper on penetration, N s/m (>= 0)
    force_limit_N: float  # actuator force norm limit F_max, N (> 0; inf: none)


class StylusParams(_StylusFields):
    """Mass, workspace wall and force limit of the virtual device (Omega.3: 12 N).

    A NamedTuple of floats (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        mass_kg: float = 0.25,
        radius_m: float = 0.08,
        wall_stiffness_N_per_m: float = 2000.0,
        wall_damping_Ns_per_m: float = 20.0,
        force_limit_N: float = 12.0,
    ) -> Self:
        M = _finite("mass_kg", mass_kg, positive=True)
        R = _finite("radius_m", radius_m, positive=True)
        k = _finite("wall_stiffness_N_per_m", wall_stiffness_N_per_m, positive=False)
        b = _finite("wall_damping_Ns_per_m", wall_damping_Ns_per_m, positive=False)
        limit = float(force_limit_N)
        if not limit > 0.0:
            raise ValueError("force_limit_N must be > 0 (inf for no limit)")
        return super().__new__(cls, M, R, k, b, limit)

    _replace = validated_replace  # a copy, validated like the constructor


def _finite(name: str, value: float, positive: bool) -> float:
    v = float(value)
    if not (math.isfinite(v) and (v > 0.0 if positive else v >= 0.0)):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}")
    return v


class StylusState(NamedTuple):
    """Handle position and velocity (plain NamedTuple: built positionally every tick)."""

    q: Vec3  # handle position about the workspace centre, m
    q_dot: Vec3  # handle velocity, m/s


def saturate_force(tau: Sequence[float], limit_N: float) -> Vec3:
    """Actuator force limit: tau min(1, limit / ||tau||), N (keeps the direction).

    The norm never overflows: when tau . tau is not finite, tau is first divided by its
    largest component, so (1e200, 1e200, 0) keeps its direction and an infinite component
    gives limit along its own axis (never 0 x inf = NaN). A NaN component stays NaN: that is
    no force, and the device's gate (master.devices.gate_force) refuses it.
    """
    t0, t1, t2 = float(tau[0]), float(tau[1]), float(tau[2])
    n2 = t0 * t0 + t1 * t1 + t2 * t2
    if math.isfinite(n2):
        if n2 <= limit_N * limit_N:
            return (t0, t1, t2)
        s = limit_N / math.sqrt(n2)
        return (s * t0, s * t1, s * t2)
    if math.isnan(n2):  # a NaN component (squares of infinities sum to inf, never NaN)
        return (t0, t1, t2)
    m = max(abs(t0), abs(t1), abs(t2))  # overflowed: some component is huge or infinite
    if math.isinf(m):
        u0 = math.copysign(1.0, t0) if math.isinf(t0) else 0.0
        u1 = math.copysign(1.0, t1) if math.isinf(t1) else 0.0
        u2 = math.copysign(1.0, t2) if math.isinf(t2) else 0.0
    else:
        u0, u1, u2 = t0 / m, t1 / m, t2 / m
    if math.isinf(limit_N):  # no limit
        return (t0, t1, t2)
    s = limit_N / math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    return (s * u0, s * u1, s * u2)


def wall_potential(params: StylusParams, q: Sequence[float]) -> float:
    """Energy stored in the wall spring: 1/2 k_w max(0, ||q|| - R)^2, J."""
    d = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) - params.radius_m
    return 0.5 * params.wall_stiffness_N_per_m * d * d if d > 0.0 else 0.0


def stylus_step(
    params: StylusParams,
    state: StylusState,
    tau: Sequence[float],
    f: Sequence[float],
    dt_s: float,
) -> StylusState:
    """Advance M q'' = sat(tau) + f + f_wall by dt_s (forces held, wall implicit, see module)."""
    M = params.mass_kg
    h = dt_s
    t0, t1, t2 = saturate_force(tau, params.force_limit_N)
    a = h / M
    v0 = float(state.q_dot[0] + a * (t0 + f[0]))
    v1 = float(state.q_dot[1] + a * (t1 + f[1]))
    v2 = float(state.q_dot[2] + a * (t2 + f[2]))
    p0, p1, p2 = state.q[0] + h * v0, state.q[1] + h * v1, state.q[2] + h * v2
    r = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    d = r - params.radius_m
    if d > 0.0:
        u0, u1, u2 = p0 / r, p1 / r, p2 / r
        k = params.wall_stiffness_N_per_m
        b = params.wall_damping_Ns_per_m
        v_r = u0 * v0 + u1 * v1 + u2 * v2
        # lambda = k d(n+1) + b r.q'(n+1), with d(n+1) = d - h^2 lambda / M, solved for lambda.
        lam = (k * d + b * v_r) / (1.0 + (k * h * h + b * h) / M)
        if lam > 0.0:  # a wall may push, never pull (no sticky wall)
            # The damper alone would throw the handle back inside the sphere within the step:
            # stop it at the surface instead (no wall force acts without penetration).
            lam = min(lam, M * d / (h * h))
            dv = -a * lam
            v0, v1, v2 = v0 + dv * u0, v1 + dv * u1, v2 + dv * u2
            p0, p1, p2 = p0 + h * dv * u0, p1 + h * dv * u1, p2 + h * dv * u2
    return StylusState((float(p0), float(p1), float(p2)), (v0, v1, v2))


def kinetic_energy(params: StylusParams, state: StylusState) -> float:
    """1/2 M ||q'||^2, J."""
    v0, v1, v2 = state.q_dot
    return 0.5 * params.mass_kg * (v0 * v0 + v1 * v1 + v2 * v2)
