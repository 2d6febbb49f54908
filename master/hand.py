"""Passive human-hand model: an isotropic spring-damper from a hand target to the handle.

    f = K_h (h - q) + B_h (h' - q')

The target h(t) is what the operator's arm does (a script, a browser pointer); f is the force
the hand applies to the device, the f of M q'' = tau + f in (28) and of Theorem 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class HandParams:
    """Grip impedance of the operator's hand (docs/equations.md, section 9)."""

    K_h: float = 200.0  # grip stiffness, N/m (>= 0)
    B_h: float = 4.0  # grip damping, N s/m (>= 0)

    def __post_init__(self) -> None:
        for name in ("K_h", "B_h"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, v)


def hand_force(
    params: HandParams,
    h: Sequence[float],
    h_dot: Sequence[float],
    q: Sequence[float],
    q_dot: Sequence[float],
) -> Vec3:
    """Force of the hand on the handle: f = K_h (h - q) + B_h (h' - q'), N."""
    k = params.K_h
    b = params.B_h
    return (
        float(k * (h[0] - q[0]) + b * (h_dot[0] - q_dot[0])),
        float(k * (h[1] - q[1]) + b * (h_dot[1] - q_dot[1])),
        float(k * (h[2] - q[2]) + b * (h_dot[2] - q_dot[2])),
    )
