"""Critically damped smoothing filter of the received master position (paper Sec. 4, (22)).

    qbar'' + 2 b' qbar' + k' qbar = k' q(k),    k' = b'^2

A C^1 signal for the VP with ||qbar|| <= q_max (Proposition 1); the step is exact for an input
held over dt. As implemented: docs/equations.md, section 5.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class _FilterFields(NamedTuple):
    """Fields of `FilterParams`."""

    b_prime_per_s: float  # b': damping rate; the double pole sits at -b' (1/s)


class FilterParams(_FilterFields):
    """Gains of (22); k' is derived from b' so the filter is critically damped by construction.

    A NamedTuple of floats (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, b_prime_per_s: float = 10.0) -> Self:
        b = b_prime_per_s
        is_number = isinstance(b, int | float) and not isinstance(b, bool)
        if not (is_number and math.isfinite(b) and b > 0.0):
            raise ValueError(f"b_prime_per_s must be > 0 and finite, got {b!r}")
        return super().__new__(cls, float(b))

    _replace = validated_replace  # a copy, validated like the constructor

    @property
    def k_prime_per_s2(self) -> float:
        """k' = b'^2 (1/s^2)."""
        return self.b_prime_per_s * self.b_prime_per_s


DEFAULT_FILTER_PARAMS = FilterParams()


class FilterState(NamedTuple):
    """State of (22) (plain NamedTuple: built positionally every period)."""

    qbar_m: Vec3 = _ZERO3  # filtered master position (m)
    qbar_dot_m_s: Vec3 = _ZERO3  # its rate (m/s)


class FilterOutput(NamedTuple):
    """qbar and its first two derivatives at one instant, as the VP (21), (23), (24) needs."""

    qbar_m: Vec3  # filtered master position (m)
    qbar_dot_m_s: Vec3  # qbar' (m/s)
    qbar_ddot_m_s2: Vec3  # qbar'' = k' (q - qbar) - 2 b' qbar' (m/s^2)


def output(
    state: FilterState, q_m: Sequence[float], params: FilterParams = DEFAULT_FILTER_PARAMS
) -> FilterOutput:
    """qbar, qbar', qbar'' = k'(q - qbar) - 2 b' qbar' of (22) at the current instant."""
    b = params.b_prime_per_s
    k = b * b
    qbar, qbar_dot = state.qbar_m, state.qbar_dot_m_s
    qx, qy, qz = float(qbar[0]), float(qbar[1]), float(qbar[2])
    vx, vy, vz = float(qbar_dot[0]), float(qbar_dot[1]), float(qbar_dot[2])
    return FilterOutput(
        (qx, qy, qz),
        (vx, vy, vz),
        (
            k * (float(q_m[0]) - qx) - 2.0 * b * vx,
            k * (float(q_m[1]) - qy) - 2.0 * b * vy,
            k * (float(q_m[2]) - qz) - 2.0 * b * vz,
        ),
    )


def step(
    state: FilterState,
    q_m: Sequence[float],
    dt_s: float,
    params: FilterParams = DEFAULT_FILTER_PARAMS,
) -> tuple[FilterState, FilterOutput]:
    """Advance (22) by dt with q held: returns (state at t + dt, output at t).

    With x = qbar - q and a = b', the exact solution over the step is
    x(dt) = (x0 + (x0' + a x0) dt) e^{-a dt},  x'(dt) = (x0' - a (x0' + a x0) dt) e^{-a dt}.
    """
    if not dt_s > 0.0:
        raise ValueError("dt_s must be > 0")  # (a constant: the step is compiled too)
    out = output(state, q_m, params)
    a = params.b_prime_per_s
    decay = math.exp(-a * dt_s)
    qx, qy, qz = float(q_m[0]), float(q_m[1]), float(q_m[2])
    (px, py, pz), (vx, vy, vz) = out.qbar_m, out.qbar_dot_m_s
    xx, xy, xz = px - qx, py - qy, pz - qz
    cx, cy, cz = vx + a * xx, vy + a * xy, vz + a * xz
    adt = a * dt_s
    new_state = FilterState(
        (
            qx + (xx + cx * dt_s) * decay,
            qy + (xy + cy * dt_s) * decay,
            qz + (xz + cz * dt_s) * decay,
        ),
        ((vx - cx * adt) * decay, (vy - cy * adt) * decay, (vz - cz * adt) * decay),
    )
    return new_state, out
