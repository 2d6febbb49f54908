"""The one 3-vector type of the project: a tuple of three floats.

Positions (m), velocities (m/s), forces (N) and the like travel as `Vec3` between every package
(master, slave, channel, web UI): plain tuples, because in CPython they are several times
faster than numpy arrays for 3-vectors, and because a JIT types them as UniTuple(float64, 3).
"""

from __future__ import annotations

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
