"""The one 3-vector type of the project: a tuple of three floats.

Positions (m), velocities (m/s), forces (N) and the like travel as `Vec3` between every package
(master, slave, channel, web UI): plain tuples, because in CPython they are several times
faster than numpy arrays for 3-vectors, and because a JIT types them as UniTuple(float64, 3).
"""

from __future__ import annotations

import math
from typing import Any, Protocol, TypeAlias, TypeVar

Vec3: TypeAlias = tuple[float, float, float]


def vec3_of(values: tuple[float, ...]) -> Vec3:
    """A 3-vector stream's payload as a Vec3 (the wire decoders only pass 3 values on)."""
    return (values[0], values[1], values[2])


class _Record(Protocol):
    def _asdict(self) -> dict[str, Any]: ...


R = TypeVar("R", bound=_Record)


def validated_replace(self: R, **changes: Any) -> R:
    """`_replace` for the laws' parameter records: a copy with `changes` that goes through the
    record's validating constructor (NamedTuple's own `_replace` would bypass it). Each record
    class binds it as `_replace = validated_replace`."""
    return type(self)(**(self._asdict() | changes))


def clamp_norm(
    v: tuple[float, float, float], limit: float
) -> tuple[tuple[float, float, float], bool]:
    """(`v` scaled back onto the ball of radius `limit` if it lies outside, whether it did).

    What a receiver does with a vector that is valid on the wire but outside what it can
    safely act on (a q(k) beyond the stylus workspace, a hand target beyond reach). A
    non-finite vector, which the wire decoders never pass, becomes zero.
    """
    x, y, z = v
    n2 = x * x + y * y + z * z
    if n2 <= limit * limit:
        return v, False
    if not math.isfinite(n2):
        return (0.0, 0.0, 0.0), True
    s = limit / math.sqrt(n2)
    return (x * s, y * s, z * s), True
