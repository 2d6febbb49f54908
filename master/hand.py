"""Passive human-hand model: an isotropic spring-damper from a hand target to the handle.

    f = K_h (h - q) + B_h (h' - q')

The target h(t) is what the operator's arm does (a script, a browser pointer); f is the force
the hand applies to the device, the f of M q'' = tau + f in (28) and of Theorem 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace


class _HandFields(NamedTuple):
    """Fields of `HandParams`."""

    K_h: float  # grip stiffness, N/m (>= 0)
    B_h: float  # grip damping, N s/m (>= 0)


class HandParams(_HandFields):
    """Grip impedance of the operator's hand (docs/equations.md, section 9).

    A NamedTuple of floats (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, K_h: float = 200.0, B_h: float = 4.0) -> Self:
        return super().__new__(cls, _non_negative("K_h", K_h), _non_negative("B_h", B_h))

    _replace = validated_replace  # a copy, validated like the constructor


def _non_negative(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
    return v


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
