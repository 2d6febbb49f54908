"""Timed reference trajectories x_d(t) with their first three derivatives (for Sec. 3.2)."""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, Self

from core.jit import polymorphic
from core.vec import Vec3, validated_replace


class Trajectory(Protocol):
    """A C^3 reference: x_d, x_d', x_d'', x_d''' at time t (NED, m and s)."""

    def evaluate(self, t: float) -> tuple[Vec3, Vec3, Vec3, Vec3]: ...


class _CircleFields(NamedTuple):
    radius_m: float  # circle radius, m
    height_m: float  # altitude (z = -height in NED), m
    period_s: float  # time for one lap, s
    centre: tuple[float, float]  # (north, east) of the centre, m


class CircleTrajectory(_CircleFields):
    """A horizontal circle flown at constant speed: the paper's Sec. 5.2 reference.

    A NamedTuple (the flight loop compiles, core/jit.py), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        radius_m: float = 0.9,
        height_m: float = 1.0,
        period_s: float = 7.0,
        centre: tuple[float, float] = (0.0, 0.0),
    ) -> Self:
        if not radius_m > 0.0:
            raise ValueError(f"trajectory radius_m must be > 0, got {radius_m}")
        if not period_s > 0.0:
            raise ValueError(f"trajectory period_s must be > 0, got {period_s}")
        c = (float(centre[0]), float(centre[1]))
        return super().__new__(cls, float(radius_m), float(height_m), float(period_s), c)

    _replace = validated_replace  # a copy, validated like the constructor

    def evaluate(self, t: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        w = 2.0 * math.pi / self.period_s
        r = self.radius_m
        c, s = math.cos(w * t), math.sin(w * t)
        rw, rw2, rw3 = r * w, r * w * w, r * w * w * w
        return (
            (self.centre[0] + r * c, self.centre[1] + r * s, -self.height_m),
            (-rw * s, rw * c, 0.0),
            (-rw2 * c, -rw2 * s, 0.0),
            (rw3 * s, -rw3 * c, 0.0),
        )


@polymorphic({CircleTrajectory: CircleTrajectory.evaluate})
def trajectory_evaluate(traj: Trajectory, t: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """`traj.evaluate(t)`: the call the compiled flight loop can make (core/jit.py)."""
    return traj.evaluate(t)
