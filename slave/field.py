"""Velocity fields V(x) for velocity-field following (paper Sec. 3.1).

`LimitCycleField`: the paper's horizontal circular limit cycle, with its analytic Jacobian J
and J'. As implemented: docs/equations.md, section 4.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, Self

from core.jit import polymorphic
from core.vec import Vec3, validated_replace
from slave.so3 import Mat3


class VelocityField(Protocol):
    """A smooth desired-velocity field with analytic first derivatives."""

    def velocity(self, x: Vec3) -> Vec3: ...

    def jacobian(self, x: Vec3) -> Mat3: ...

    def jacobian_rate(self, x: Vec3, xdot: Vec3) -> Mat3: ...


class _FieldFields(NamedTuple):
    radius_m: float  # limit-cycle radius r, m
    height_m: float  # limit-cycle altitude h (z = -h in NED), m
    omega: float  # circulation rate w, 1/s
    kappa: float  # radial convergence gain kap, 1/s


class LimitCycleField(_FieldFields):
    """The paper's circular limit-cycle field.

    A NamedTuple (the flight loop compiles, core/jit.py), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls, radius_m: float = 0.9, height_m: float = 1.0, omega: float = 1.0, kappa: float = 1.0
    ) -> Self:
        if not radius_m > 0.0:
            raise ValueError(f"field radius_m must be > 0, got {radius_m}")
        return super().__new__(cls, float(radius_m), float(height_m), float(omega), float(kappa))

    _replace = validated_replace  # a copy, validated like the constructor

    def velocity(self, x: Vec3) -> Vec3:
        """V(x), m/s."""
        px, py, pz = x
        kap, w = self.kappa, self.omega
        s = 1.0 - (px * px + py * py) / (self.radius_m * self.radius_m)
        return (-w * py + kap * px * s, w * px + kap * py * s, -(pz + self.height_m))

    def jacobian(self, x: Vec3) -> Mat3:
        """J_ij = dV_i / dx_j, row-major, 1/s."""
        px, py, _ = x
        kap, w = self.kappa, self.omega
        r2 = self.radius_m * self.radius_m
        s = 1.0 - (px * px + py * py) / r2
        cxy = 2.0 * kap * px * py / r2
        return (
            kap * s - 2.0 * kap * px * px / r2,
            -w - cxy,
            0.0,
            w - cxy,
            kap * s - 2.0 * kap * py * py / r2,
            0.0,
            0.0,
            0.0,
            -1.0,
        )

    def jacobian_rate(self, x: Vec3, xdot: Vec3) -> Mat3:
        """dJ/dt along x' (row-major, 1/s^2)."""
        px, py, _ = x
        u, v, _ = xdot
        c = -2.0 * self.kappa / (self.radius_m * self.radius_m)
        off = c * (u * py + px * v)
        return (
            c * (3.0 * px * u + py * v),
            off,
            0.0,
            off,
            c * (px * u + 3.0 * py * v),
            0.0,
            0.0,
            0.0,
            0.0,
        )


# The field's terms for the follower (slave/field_follower.py): the method in CPython, its
# compiled twin in the compiled flight loop (core/jit.py).
@polymorphic({LimitCycleField: LimitCycleField.velocity})
def field_velocity(field: VelocityField, x: Vec3) -> Vec3:
    return field.velocity(x)


@polymorphic({LimitCycleField: LimitCycleField.jacobian})
def field_jacobian(field: VelocityField, x: Vec3) -> Mat3:
    return field.jacobian(x)


@polymorphic({LimitCycleField: LimitCycleField.jacobian_rate})
def field_jacobian_rate(field: VelocityField, x: Vec3, xdot: Vec3) -> Mat3:
    return field.jacobian_rate(x, xdot)
