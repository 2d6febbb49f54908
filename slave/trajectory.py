"""Timed reference trajectories x_d(t) with their first three derivatives (for Sec. 3.2)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from channel.vec import Vec3


class Trajectory(Protocol):
    """A C^3 reference: x_d, x_d', x_d'', x_d''' at time t (NED, m and s)."""

    def evaluate(self, t: float) -> tuple[Vec3, Vec3, Vec3, Vec3]: ...


@dataclass(frozen=True, slots=True)
class CircleTrajectory:
    """A horizontal circle flown at constant speed: the paper's Sec. 5.2 reference."""

    radius_m: float = 0.9  # circle radius, m
    height_m: float = 1.0  # altitude (z = -height in NED), m
    period_s: float = 7.0  # time for one lap, s
    centre: tuple[float, float] = (0.0, 0.0)  # (north, east) of the centre, m

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0:
            raise ValueError(f"trajectory radius_m must be > 0, got {self.radius_m}")
        if not self.period_s > 0.0:
            raise ValueError(f"trajectory period_s must be > 0, got {self.period_s}")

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
