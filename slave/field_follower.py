"""Adaptive backstepping velocity-field following (paper Sec. 3.1, eq. (17)).

Uses the trajectory tracker's decoding (13), bounds and yaw hold. As implemented, with the
printed paper's signs corrected: docs/equations.md, section 4.
"""

from __future__ import annotations

from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace
from slave.backstepping import Command, ControllerLimits, ControllerState, decode, project_mass_rate
from slave.field import VelocityField, field_jacobian, field_jacobian_rate, field_velocity
from slave.so3 import Mat3


class _FieldGainsFields(NamedTuple):
    b: float  # velocity-error damping, N s/m
    alpha: float  # backstepping gain, 1/s
    gamma1: float  # backstepping coupling gain
    gamma2: float  # adaptation gain
    adapt: bool  # integrate mhat; off: it stays at its initial value
    yaw_hold: bool  # w3 holds the heading at 0


class FieldGains(_FieldGainsFields):
    """Gains of (17); defaults in docs/equations.md, section 4.

    A NamedTuple (the flight loop compiles, core/jit.py), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        b: float = 2.4,
        alpha: float = 6.0,
        gamma1: float = 10.0,
        gamma2: float = 0.05,
        adapt: bool = True,
        yaw_hold: bool = True,
    ) -> Self:
        for name, value in (("b", b), ("alpha", alpha), ("gamma1", gamma1), ("gamma2", gamma2)):
            if not value > 0.0:
                raise ValueError(f"field gain {name} must be > 0, got {value}")
        return super().__new__(
            cls, float(b), float(alpha), float(gamma1), float(gamma2), bool(adapt), bool(yaw_hold)
        )

    _replace = validated_replace  # a copy, validated like the constructor


def field_step(
    gains: FieldGains,
    limits: ControllerLimits,
    state: ControllerState,
    field: VelocityField,
    dt: float,
    x: Vec3,
    v: Vec3,
    R: Mat3,
) -> tuple[ControllerState, Command, Vec3]:
    """One control period; also returns the velocity error e_v (m/s) for logging."""
    b, alpha, g1 = gains.b, gains.alpha, gains.gamma1
    g = limits.g_mps2
    lam, mhat = state.thrust_N, state.mass_kg
    V = field_velocity(field, x)
    J = field_jacobian(field, x)
    Jd = field_jacobian_rate(field, x, v)
    u, w, s = v
    Vd = (
        J[0] * u + J[1] * w + J[2] * s,
        J[3] * u + J[4] * w + J[5] * s,
        J[6] * u + J[7] * w + J[8] * s,
    )
    evx, evy, evz = u - V[0], w - V[1], s - V[2]
    gx, gy, gz = -Vd[0], -Vd[1], g - Vd[2]  # g e3 - V'

    if gains.adapt:
        mdot = project_mass_rate(
            mhat, gains.gamma2 * (evx * gx + evy * gy + evz * gz), limits.mass_bounds_kg
        )
    else:
        mdot = 0.0

    c = lam / mhat
    ax, ay, az = -c * R[2], -c * R[5], -c * R[8] + g  # xhat'' (15)
    # V'' estimate: J' x' + J xhat''
    Vdd = (
        Jd[0] * u + Jd[1] * w + Jd[2] * s + J[0] * ax + J[1] * ay + J[2] * az,
        Jd[3] * u + Jd[4] * w + Jd[5] * s + J[3] * ax + J[4] * ay + J[5] * az,
        Jd[6] * u + Jd[7] * w + Jd[8] * s + J[6] * ax + J[7] * ay + J[8] * az,
    )
    nubar = (
        -mhat * Vdd[0] + b * (ax - Vd[0]) + mdot * gx - alpha * (mhat * Vd[0] - b * evx) + g1 * evx,
        -mhat * Vdd[1] + b * (ay - Vd[1]) + mdot * gy - alpha * (mhat * Vd[1] - b * evy) + g1 * evy,
        -mhat * Vdd[2]
        + b * (az - Vd[2])
        + mdot * gz
        - alpha * (mhat * Vd[2] - b * evz - mhat * g)
        + g1 * evz,
    )
    new_state, command = decode(
        R, nubar, state, mdot, alpha, dt, limits, gains.yaw_hold, accel_estimate=(ax, ay, az)
    )
    return new_state, command, (evx, evy, evz)
