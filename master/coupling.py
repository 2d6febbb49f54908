"""PD coupling of the master device to the modulated set position (eq. 28).

    tau = -B q' - K1 q - K (q - ybar(k)),   B, K1, K diagonal and positive (semi)definite

B's dissipation is what PSPM reharvests, so PSPM's B must not exceed this B.
As implemented: docs/equations.md, section 9.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace


class _CouplingFields(NamedTuple):
    """Fields of `CouplingParams`."""

    B: Vec3  # damping on q', N s/m (>= 0)
    K1: Vec3  # spring to the workspace centre, N/m (>= 0)
    K: Vec3  # spring to the set position ybar, N/m (>= 0)


class CouplingParams(_CouplingFields):
    """Diagonal gains of (28); defaults in docs/equations.md, section 9.

    A NamedTuple (a JIT can type it): built once, validated and normalised to 3-tuples of
    floats here; `_replace` validates too.
    """

    __slots__ = ()

    def __new__(
        cls,
        B: Sequence[float] = (4.0, 4.0, 4.0),
        K1: Sequence[float] = (40.0, 40.0, 40.0),
        K: Sequence[float] = (150.0, 150.0, 150.0),
    ) -> Self:
        return super().__new__(cls, _gain3("B", B), _gain3("K1", K1), _gain3("K", K))

    _replace = validated_replace  # a copy, validated like the constructor


def _gain3(name: str, v: Sequence[float]) -> Vec3:
    if len(v) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in v):
        raise ValueError(f"{name} must be 3 finite values >= 0, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def coupling_force(
    params: CouplingParams,
    q: Sequence[float],
    q_dot: Sequence[float],
    ybar: Sequence[float],
) -> Vec3:
    """Master control force (28): tau = -B q' - K1 q - K (q - ybar), N."""
    b0, b1, b2 = params.B
    c0, c1, c2 = params.K1
    k0, k1, k2 = params.K
    q0, q1, q2 = q
    v0, v1, v2 = q_dot
    y0, y1, y2 = ybar
    return (
        float(-b0 * v0 - c0 * q0 - k0 * (q0 - y0)),
        float(-b1 * v1 - c1 * q1 - k1 * (q1 - y1)),
        float(-b2 * v2 - c2 * q2 - k2 * (q2 - y2)),
    )


def coupling_potential(params: CouplingParams, q: Sequence[float], ybar: Sequence[float]) -> float:
    """Energy stored in the springs of (28): 1/2 q^T K1 q + 1/2 ||q - ybar||_K^2, J."""
    c0, c1, c2 = params.K1
    k0, k1, k2 = params.K
    q0, q1, q2 = q
    e0, e1, e2 = q0 - ybar[0], q1 - ybar[1], q2 - ybar[2]
    return float(
        0.5 * (c0 * q0 * q0 + c1 * q1 * q1 + c2 * q2 * q2)
        + 0.5 * (k0 * e0 * e0 + k1 * e1 * e1 + k2 * e2 * e2)
    )
