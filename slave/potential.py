"""Obstacle potentials phi(p) for the kinematic virtual point (paper Sec. 4, (21)-(26)).

Spheres and columns, phi(d) = (c/4)(d0 - d)^4 inside d0; `check_proposition1` and `eta_limit`
check condition (25) and size eta. As implemented: docs/equations.md, sections 6 and 8.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import NamedTuple, Protocol, Self, runtime_checkable

from core.jit import ByType, literal_unroll, polymorphic
from core.vec import Vec3, validated_replace

Mat3 = tuple[float, float, float, float, float, float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)
ZERO33: Mat3 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

DEFAULT_RADIUS_M = 0.3
DEFAULT_INFLUENCE_M = 0.65
DEFAULT_GAIN = 100.0


class Potential(Protocol):
    """An avoidance potential phi(p) and its analytic derivatives, NED world frame."""

    def value(self, p_m: Sequence[float]) -> float:
        """phi(p), m^2/s (its gradient is a velocity in (21))."""
        ...

    def gradient(self, p_m: Sequence[float]) -> Vec3:
        """grad phi(p), m/s."""
        ...

    def hessian(self, p_m: Sequence[float]) -> Mat3:
        """H(p) = [d2 phi / dp_i dp_j], row-major, 1/s."""
        ...

    def hessian_rate(self, p_m: Sequence[float], p_dot_m_s: Sequence[float]) -> Mat3:
        """dH/dt along p' : (dH/dt)_ij = sum_l d3 phi / dp_i dp_j dp_l p'_l, row-major, 1/s^2."""
        ...

    def active(self, p_m: Sequence[float]) -> bool:
        """True where phi may be nonzero (inside an influence distance): outside, the gradient,
        Hessian and its rate are all zero and callers may skip them."""
        ...

    def clearance(self, p_m: Sequence[float]) -> float:
        """Distance from p to the nearest obstacle surface, m (negative inside)."""
        ...


@runtime_checkable
class Obstacle(Potential, Protocol):
    """One obstacle with the radial profile (c/4)(d0 - d)^4; Proposition 1 sizing reads these."""

    @property
    def radius_m(self) -> float:
        """Surface distance from the centre/axis (m)."""
        ...

    @property
    def influence_m(self) -> float:
        """d0: phi = 0 beyond this distance from the centre/axis (m)."""
        ...

    @property
    def gain(self) -> float:
        """c in phi = (c/4)(d0 - d)^4 (1/(m^2 s))."""
        ...


def _check_positive(name: str, value: float) -> None:
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    if not (is_number and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be > 0 and finite, got {value!r}")


def _check_profile(radius_m: float, influence_m: float, gain: float) -> None:
    _check_positive("radius_m", radius_m)
    _check_positive("influence_m", influence_m)
    _check_positive("gain", gain)
    if not influence_m > radius_m:
        raise ValueError(
            f"influence_m must be > radius_m (it is measured from the centre/axis), "
            f"got influence_m={influence_m!r} <= radius_m={radius_m!r}"
        )


def _finite_tuple(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {n} finite numbers, got {values!r}") from exc
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be {n} finite numbers, got {values!r}")
    return out


# The helpers below take the offset r from the centre (sphere) or from the axis (column, with
# rz = 0 and the vertical components dropped: iz = 0), its squared norm d2 and the profile. With
# f(d) = (c/4) e^4, e = d0 - d, u = r/d, g = f'/d and h = f'' - g:
#     grad phi = f' u,     H = g I' + h u u^T     (I' = I for a sphere, diag(1, 1, 0) for a column)
#     dH/dt    = (h/d) s I' + (f''' - h/d) s u u^T + h (w u^T + u w^T),   s = u.v,  w = (v - s u)/d
# using g' = h/d, h' = f''' - h/d, d' = s and u' = w. At d = 0 (deep inside the obstacle) the
# gradient's direction is undefined; zero is returned there.


def radial_gradient(rx: float, ry: float, rz: float, d2: float, d0: float, c: float) -> Vec3:
    if d2 >= d0 * d0 or d2 == 0.0:
        return ZERO3
    d = math.sqrt(d2)
    e = d0 - d
    k = -c * e * e * e / d
    return (k * rx, k * ry, k * rz)


def radial_hessian(
    rx: float, ry: float, rz: float, d2: float, d0: float, c: float, iz: float
) -> Mat3:
    if d2 >= d0 * d0 or d2 == 0.0:
        return ZERO33
    d = math.sqrt(d2)
    e = d0 - d
    g = -c * e * e * e / d
    m = (3.0 * c * e * e - g) / d2
    hxy, hxz, hyz = m * rx * ry, m * rx * rz, m * ry * rz
    return (
        g + m * rx * rx, hxy, hxz,
        hxy, g + m * ry * ry, hyz,
        hxz, hyz, g * iz + m * rz * rz,
    )  # fmt: skip


def radial_hessian_rate(
    rx: float,
    ry: float,
    rz: float,
    vx: float,
    vy: float,
    vz: float,
    d2: float,
    d0: float,
    c: float,
    iz: float,
) -> Mat3:
    if d2 >= d0 * d0 or d2 == 0.0:
        return ZERO33
    d = math.sqrt(d2)
    e = d0 - d
    g = -c * e * e * e / d
    h = 3.0 * c * e * e - g
    f3 = -6.0 * c * e
    sv = rx * vx + ry * vy + rz * vz  # s d
    a = h / d2
    b = (f3 - h / d) * sv / (d2 * d)
    # w d = v - s u, in terms of r: v - (sv / d2) r
    k = sv / d2
    wx, wy, wz = vx - k * rx, vy - k * ry, vz - k * rz
    diag = a * sv
    xy = b * rx * ry + a * (wx * ry + rx * wy)
    xz = b * rx * rz + a * (wx * rz + rx * wz)
    yz = b * ry * rz + a * (wy * rz + ry * wz)
    return (
        diag + b * rx * rx + 2.0 * a * wx * rx, xy, xz,
        xy, diag + b * ry * ry + 2.0 * a * wy * ry, yz,
        xz, yz, diag * iz + b * rz * rz + 2.0 * a * wz * rz,
    )  # fmt: skip


class _SphereFields(NamedTuple):
    """Fields of `SphereObstacle`."""

    centre_m: Vec3  # centre, NED world (m)
    radius_m: float  # surface radius (m)
    influence_m: float  # d0: phi = 0 beyond this distance from the centre (m)
    gain: float  # c in phi = (c/4)(d0 - d)^4 (1/(m^2 s))


class SphereObstacle(_SphereFields):
    """A sphere; phi depends on the distance from its centre.

    A NamedTuple of floats and a 3-tuple (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        centre_m: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        influence_m: float = DEFAULT_INFLUENCE_M,
        gain: float = DEFAULT_GAIN,
    ) -> Self:
        cx, cy, cz = _finite_tuple("centre_m", centre_m, 3)
        _check_profile(radius_m, influence_m, gain)
        return super().__new__(cls, (cx, cy, cz), float(radius_m), float(influence_m), float(gain))

    _replace = validated_replace  # a copy, validated like the constructor

    def value(self, p_m: Sequence[float]) -> float:
        """phi(p) = (c/4)(d0 - ||p - centre||)^4 inside d0, else 0 (m^2/s)."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        d2 = rx * rx + ry * ry + rz * rz
        d0 = self.influence_m
        if d2 >= d0 * d0:
            return 0.0
        e = d0 - math.sqrt(d2)
        return 0.25 * self.gain * e * e * e * e

    def gradient(self, p_m: Sequence[float]) -> Vec3:
        """grad phi(p), the repulsion subtracted from the VP velocity in (21) (m/s)."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        return radial_gradient(rx, ry, rz, rx * rx + ry * ry + rz * rz, self.influence_m, self.gain)

    def hessian(self, p_m: Sequence[float]) -> Mat3:
        """H(p) of (23), row-major (1/s)."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        d2 = rx * rx + ry * ry + rz * rz
        return radial_hessian(rx, ry, rz, d2, self.influence_m, self.gain, 1.0)

    def hessian_rate(self, p_m: Sequence[float], p_dot_m_s: Sequence[float]) -> Mat3:
        """dH/dt of (24) along p', row-major (1/s^2)."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        vx, vy, vz = float(p_dot_m_s[0]), float(p_dot_m_s[1]), float(p_dot_m_s[2])
        d2 = rx * rx + ry * ry + rz * rz
        return radial_hessian_rate(rx, ry, rz, vx, vy, vz, d2, self.influence_m, self.gain, 1.0)

    def clearance(self, p_m: Sequence[float]) -> float:
        """||p - centre|| - radius (m), negative inside."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        return math.sqrt(rx * rx + ry * ry + rz * rz) - self.radius_m

    def active(self, p_m: Sequence[float]) -> bool:
        """Inside the influence distance of the centre."""
        cx, cy, cz = self.centre_m
        rx, ry, rz = float(p_m[0]) - cx, float(p_m[1]) - cy, float(p_m[2]) - cz
        return rx * rx + ry * ry + rz * rz < self.influence_m * self.influence_m


class _ColumnFields(NamedTuple):
    """Fields of `ColumnObstacle`."""

    axis_xy_m: tuple[float, float]  # (north, east) of the vertical axis, NED world (m)
    radius_m: float  # surface radius (m)
    influence_m: float  # d0: phi = 0 beyond this distance from the axis (m)
    gain: float  # c in phi = (c/4)(d0 - d)^4 (1/(m^2 s))


class ColumnObstacle(_ColumnFields):
    """An infinite vertical column; phi depends on the horizontal distance from its axis.

    A NamedTuple of floats and a pair (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        axis_xy_m: Sequence[float],
        radius_m: float = DEFAULT_RADIUS_M,
        influence_m: float = DEFAULT_INFLUENCE_M,
        gain: float = DEFAULT_GAIN,
    ) -> Self:
        ax, ay = _finite_tuple("axis_xy_m", axis_xy_m, 2)
        _check_profile(radius_m, influence_m, gain)
        return super().__new__(cls, (ax, ay), float(radius_m), float(influence_m), float(gain))

    _replace = validated_replace  # a copy, validated like the constructor

    def value(self, p_m: Sequence[float]) -> float:
        """phi(p) = (c/4)(d0 - d)^4 inside d0, d the horizontal distance to the axis (m^2/s)."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        d2 = rx * rx + ry * ry
        d0 = self.influence_m
        if d2 >= d0 * d0:
            return 0.0
        e = d0 - math.sqrt(d2)
        return 0.25 * self.gain * e * e * e * e

    def gradient(self, p_m: Sequence[float]) -> Vec3:
        """grad phi(p), horizontal, the repulsion subtracted in (21) (m/s)."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        return radial_gradient(rx, ry, 0.0, rx * rx + ry * ry, self.influence_m, self.gain)

    def hessian(self, p_m: Sequence[float]) -> Mat3:
        """H(p) of (23), row-major, zero third row and column (1/s)."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        return radial_hessian(rx, ry, 0.0, rx * rx + ry * ry, self.influence_m, self.gain, 0.0)

    def hessian_rate(self, p_m: Sequence[float], p_dot_m_s: Sequence[float]) -> Mat3:
        """dH/dt of (24) along p', row-major (1/s^2); the vertical speed does not enter."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        vx, vy = float(p_dot_m_s[0]), float(p_dot_m_s[1])
        d2 = rx * rx + ry * ry
        return radial_hessian_rate(rx, ry, 0.0, vx, vy, 0.0, d2, self.influence_m, self.gain, 0.0)

    def clearance(self, p_m: Sequence[float]) -> float:
        """Horizontal distance to the axis minus the radius (m), negative inside."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        return math.sqrt(rx * rx + ry * ry) - self.radius_m

    def active(self, p_m: Sequence[float]) -> bool:
        """Inside the influence distance of the axis."""
        ax, ay = self.axis_xy_m
        rx, ry = float(p_m[0]) - ax, float(p_m[1]) - ay
        return rx * rx + ry * ry < self.influence_m * self.influence_m


class _SumFields(NamedTuple):
    """Fields of `PotentialSum`."""

    obstacles: tuple[Obstacle, ...]  # obstacles whose potentials add (SphereObstacle, ...)


class PotentialSum(_SumFields):
    """phi = sum of the obstacles' potentials; empty means free space (phi = 0).

    A NamedTuple holding a tuple of obstacle NamedTuples, validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, obstacles: Iterable[Obstacle] = ()) -> Self:
        obs = tuple(obstacles)
        for i, ob in enumerate(obs):
            if not isinstance(ob, Obstacle):
                raise ValueError(f"obstacles[{i}] must be an obstacle, got {type(ob).__name__}")
        return super().__new__(cls, obs)

    _replace = validated_replace  # a copy, validated like the constructor

    def value(self, p_m: Sequence[float]) -> float:
        """Sum of the obstacles' phi(p) (m^2/s)."""
        p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
        return sum(ob.value(p) for ob in self.obstacles)

    def gradient(self, p_m: Sequence[float]) -> Vec3:
        """Sum of the obstacles' gradients (m/s)."""
        return _sum_gradient(self, (float(p_m[0]), float(p_m[1]), float(p_m[2])))

    def hessian(self, p_m: Sequence[float]) -> Mat3:
        """Sum of the obstacles' Hessians, row-major (1/s)."""
        return _sum_hessian(self, (float(p_m[0]), float(p_m[1]), float(p_m[2])))

    def hessian_rate(self, p_m: Sequence[float], p_dot_m_s: Sequence[float]) -> Mat3:
        """Sum of the obstacles' dH/dt along p', row-major (1/s^2)."""
        p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
        v = (float(p_dot_m_s[0]), float(p_dot_m_s[1]), float(p_dot_m_s[2]))
        return _sum_hessian_rate(self, p, v)

    def clearance(self, p_m: Sequence[float]) -> float:
        """Distance to the nearest obstacle surface (m), negative inside; inf without obstacles."""
        return _sum_clearance(self, (float(p_m[0]), float(p_m[1]), float(p_m[2])))

    def active(self, p_m: Sequence[float]) -> bool:
        """Inside some obstacle's influence distance."""
        return _sum_active(self, (float(p_m[0]), float(p_m[1]), float(p_m[2])))


# The sums over a PotentialSum's obstacles, for CPython and the compiled ticks alike
# (core/jit.py): `literal_unroll` because the obstacles' classes differ, the obstacles'
# own terms through the dispatchers below. An obstacle out of its influence adds zeros,
# skipped (the usual case: one obstacle active, or none).


def _sum_gradient(pot: PotentialSum, p: Vec3) -> Vec3:
    gx = gy = gz = 0.0
    for ob in literal_unroll(pot.obstacles):
        if potential_active(ob, p):
            x, y, z = potential_gradient(ob, p)
            gx += x
            gy += y
            gz += z
    return (gx, gy, gz)


def _add33(a: Mat3, b: Mat3) -> Mat3:
    return (
        a[0] + b[0], a[1] + b[1], a[2] + b[2],
        a[3] + b[3], a[4] + b[4], a[5] + b[5],
        a[6] + b[6], a[7] + b[7], a[8] + b[8],
    )  # fmt: skip


def _sum_hessian(pot: PotentialSum, p: Vec3) -> Mat3:
    total, n = ZERO33, 0
    for ob in literal_unroll(pot.obstacles):
        if potential_active(ob, p):
            h = potential_hessian(ob, p)
            total = h if n == 0 else _add33(total, h)
            n += 1
    return total


def _sum_hessian_rate(pot: PotentialSum, p: Vec3, v: Vec3) -> Mat3:
    total, n = ZERO33, 0
    for ob in literal_unroll(pot.obstacles):
        if potential_active(ob, p):
            h = potential_hessian_rate(ob, p, v)
            total = h if n == 0 else _add33(total, h)
            n += 1
    return total


def _sum_clearance(pot: PotentialSum, p: Vec3) -> float:
    best = math.inf
    for ob in literal_unroll(pot.obstacles):
        c = potential_clearance(ob, p)
        if c < best:
            best = c
    return best


def _sum_active(pot: PotentialSum, p: Vec3) -> bool:
    for ob in literal_unroll(pot.obstacles):
        if potential_active(ob, p):
            return True
    return False


# Free space (a PotentialSum without obstacles): what the sums give, for the compiler, which
# cannot unroll an empty tuple.
def _free_gradient(pot: PotentialSum, p: Vec3) -> Vec3:
    return ZERO3


def _free_hessian(pot: PotentialSum, p: Vec3) -> Mat3:
    return ZERO33


def _free_hessian_rate(pot: PotentialSum, p: Vec3, v: Vec3) -> Mat3:
    return ZERO33


def _free_clearance(pot: PotentialSum, p: Vec3) -> float:
    return math.inf


def _free_active(pot: PotentialSum, p: Vec3) -> bool:
    return False


def _sum_or_free(summed: object, free: object) -> ByType:
    return ByType(lambda t: free if len(t.types[0]) == 0 else summed)


# The potential's terms for the laws (slave/virtual_point.py, slave/tick.py): in CPython the
# record's method; compiled, the twin of that method, chosen by the record's class.
@polymorphic(
    {
        SphereObstacle: SphereObstacle.gradient,
        ColumnObstacle: ColumnObstacle.gradient,
        PotentialSum: _sum_or_free(_sum_gradient, _free_gradient),
    }
)
def potential_gradient(pot: Potential, p: Vec3) -> Vec3:
    return pot.gradient(p)


@polymorphic(
    {
        SphereObstacle: SphereObstacle.hessian,
        ColumnObstacle: ColumnObstacle.hessian,
        PotentialSum: _sum_or_free(_sum_hessian, _free_hessian),
    }
)
def potential_hessian(pot: Potential, p: Vec3) -> Mat3:
    return pot.hessian(p)


@polymorphic(
    {
        SphereObstacle: SphereObstacle.hessian_rate,
        ColumnObstacle: ColumnObstacle.hessian_rate,
        PotentialSum: _sum_or_free(_sum_hessian_rate, _free_hessian_rate),
    }
)
def potential_hessian_rate(pot: Potential, p: Vec3, v: Vec3) -> Mat3:
    return pot.hessian_rate(p, v)


@polymorphic(
    {
        SphereObstacle: SphereObstacle.clearance,
        ColumnObstacle: ColumnObstacle.clearance,
        PotentialSum: _sum_or_free(_sum_clearance, _free_clearance),
    }
)
def potential_clearance(pot: Potential, p: Vec3) -> float:
    return pot.clearance(p)


@polymorphic(
    {
        SphereObstacle: SphereObstacle.active,
        ColumnObstacle: ColumnObstacle.active,
        PotentialSum: _sum_or_free(_sum_active, _free_active),
    }
)
def potential_active(pot: Potential, p: Vec3) -> bool:
    return pot.active(p)


def standoff_distance_m(obstacle: Obstacle, eta_per_s: float, q_max_m: float) -> float:
    """Distance from the centre/axis at which ||grad phi|| = eta q_max (Proposition 1, (25)).

    With ||grad phi|| = c (d0 - d)^3 this is `d0 - (eta q_max / c)^(1/3)`; condition (25) holds
    closer than that, so a VP driven by ||qbar|| <= q_max stays at least this far from the
    centre/axis. A result `<= radius_m` (even negative) means (25) fails before the surface.
    """
    _check_positive("eta_per_s", eta_per_s)
    if not (math.isfinite(q_max_m) and q_max_m >= 0.0):
        raise ValueError(f"q_max_m must be >= 0 and finite, got {q_max_m!r}")
    return obstacle.influence_m - math.cbrt(eta_per_s * q_max_m / obstacle.gain)


def surface_gap_m(a: Obstacle, b: Obstacle) -> float:
    """A lower bound on the distance between two obstacles' surfaces, m (negative: they overlap).

    Columns are infinite and vertical, so a column's distance is horizontal: between two axes,
    or from a sphere's centre to the axis; two spheres, between the centres.
    """
    if isinstance(a, SphereObstacle) and isinstance(b, SphereObstacle):
        ca, cb = a.centre_m, b.centre_m
        d = math.sqrt((ca[0] - cb[0]) ** 2 + (ca[1] - cb[1]) ** 2 + (ca[2] - cb[2]) ** 2)
    else:
        pa = a.centre_m[:2] if isinstance(a, SphereObstacle) else a.axis_xy_m  # type: ignore[attr-defined]
        pb = b.centre_m[:2] if isinstance(b, SphereObstacle) else b.axis_xy_m  # type: ignore[attr-defined]
        d = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
    return d - a.radius_m - b.radius_m


def _push(ob: Obstacle, clearance_m: float) -> float:
    """||grad phi|| of `ob` at `clearance_m` from its surface, m/s (0 beyond its influence)."""
    depth = ob.influence_m - ob.radius_m - max(clearance_m, 0.0)
    return ob.gain * depth**3 if depth > 0.0 else 0.0


def guaranteed_clearance_m(
    obstacles: Sequence[Obstacle], i: int, eta_per_s: float, q_max_m: float
) -> float:
    """The clearance from obstacle i's surface that the VP keeps with its neighbours, m
    (negative: none). docs/equations.md section 8.

    At clearance s from i's surface the VP moves away from it at least as fast as
    G_i(s) - eta q_max - sum_j G_j(gap_ij - s), G(s) = c (d0 - radius - s)^3 the pushes'
    magnitudes: a neighbour j is at least gap_ij - s away (the distances are 1-Lipschitz) and
    can push toward i with at most its own G there. The first term falls with s and the sum
    grows, so the condition holds on [0, s*): no trajectory enters that band from outside, and
    s* (found by bisection) is the guarantee. Alone, s* = d0 - (eta q_max / c)^(1/3) - radius,
    the standoff of (25). -1 when the condition fails even at the surface.
    """
    ob, need = obstacles[i], eta_per_s * q_max_m
    gaps = [surface_gap_m(ob, other) for j, other in enumerate(obstacles) if j != i]
    others = [other for j, other in enumerate(obstacles) if j != i]

    def margin(s: float) -> float:
        return _push(ob, s) - need - sum(_push(o, g - s) for o, g in zip(others, gaps, strict=True))

    if not margin(0.0) > 0.0:
        return -1.0
    return last_positive(margin, 0.0, ob.influence_m - ob.radius_m)


def last_positive(margin: Callable[[float], float], lo: float, hi: float) -> float:
    """The boundary in [lo, hi] below which a decreasing `margin` is positive (bisection to
    the float's precision); `margin(lo)` must be > 0."""
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if margin(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return lo


def _obstacles(potential: PotentialSum | Obstacle) -> tuple[Obstacle, ...]:
    return potential.obstacles if isinstance(potential, PotentialSum) else (potential,)


def check_proposition1(
    potential: PotentialSum | Obstacle, eta_per_s: float, q_max_m: float
) -> float:
    """Check that (25), ||grad phi|| > eta q_max, holds before each obstacle's surface, with the
    neighbours' pushes counted against it.

    Returns the smallest guaranteed clearance (m from a surface; inf without obstacles,
    `guaranteed_clearance_m`): the VP stays at least this far from every surface (Proposition
    1), and the vehicle too if its tracking error stays below it. Raises ValueError, naming the
    obstacle, if the guarantee fails before a surface: the gradient there, c (d0 - radius)^3,
    does not exceed eta q_max and what the neighbours push, or a sphere's influence reaches
    the ground (which holds the VP up, against the sphere's push).
    """
    _check_positive("eta_per_s", eta_per_s)
    if not (math.isfinite(q_max_m) and q_max_m >= 0.0):
        raise ValueError(f"q_max_m must be >= 0 and finite, got {q_max_m!r}")
    obstacles = _obstacles(potential)
    worst = math.inf
    for i, ob in enumerate(obstacles):
        if isinstance(ob, SphereObstacle) and -ob.centre_m[2] - ob.influence_m < 0.0:
            raise ValueError(
                f"obstacle {i + 1} (a sphere at height {-ob.centre_m[2]:g} m): its influence "
                f"({ob.influence_m:g} m from the centre) reaches the ground, where the floor holds "
                f"the VP against the sphere's push and Proposition 1 does not hold; raise it "
                f"above {ob.influence_m:g} m or use a column"
            )
        s = guaranteed_clearance_m(obstacles, i, eta_per_s, q_max_m)
        if not s > 0.0:
            surface = ob.gain * (ob.influence_m - ob.radius_m) ** 3
            near = [
                j + 1
                for j, other in enumerate(obstacles)
                if j != i and surface_gap_m(ob, other) < other.influence_m - other.radius_m
            ]
            beside = f" and obstacles {near} push toward it" if near else ""
            raise ValueError(
                f"Proposition 1 fails for obstacle {i + 1} ({ob!r}): ||grad phi|| at the surface "
                f"is {surface:.4g} m/s, not above eta*q_max = {eta_per_s:g}*{q_max_m:g} = "
                f"{eta_per_s * q_max_m:.4g} m/s{beside}, so the VP can reach it (raise the "
                f"obstacle's gain or influence_m, move the obstacles apart, or lower eta; q_max "
                f"is the stylus workspace's reach)"
            )
        worst = min(worst, s)
    return worst


ETA_SAFETY = 0.9  # live eta changes keep ||grad phi|| at the surface above eta q_max / 0.9


def eta_limit(potential: PotentialSum | Obstacle, q_max_m: float, reserve_m: float = 0.0) -> float:
    """The largest eta (1/s) a live gain change may set: (25) with a 10 % margin, and the
    guaranteed clearance at least `reserve_m` outside every surface.

    Condition (25) at an obstacle's surface reads c (d0 - radius)^3 > eta q_max, so eta must
    stay below the smallest c (d0 - radius)^3 / q_max over the obstacles; `ETA_SAFETY` keeps
    a margin. Alone, the standoff `d0 - (eta q_max / c)^(1/3)` lies `reserve_m` outside the
    surface for eta up to c (d0 - radius - reserve)^3 / q_max: the room the vehicle's leash
    needs (`slave.tick.vehicle_reserve_m`). With neighbours inside an obstacle's influence the
    guaranteed clearance (`guaranteed_clearance_m`) falls with eta, and the largest eta that
    keeps it at `reserve_m` is found by bisection (0 if none does). Without obstacles nothing
    bounds it here (inf): the caller caps it.
    """
    if not (math.isfinite(q_max_m) and q_max_m > 0.0):
        raise ValueError(f"q_max_m must be > 0 and finite, got {q_max_m!r}")
    obstacles = _obstacles(potential)
    limits = []
    for ob in obstacles:
        room = max(ob.influence_m - ob.radius_m - reserve_m, 0.0)
        limits.append(ob.gain * min(ETA_SAFETY * (ob.influence_m - ob.radius_m) ** 3, room**3))
    if not limits:
        return math.inf
    top = min(limits) / q_max_m
    floor = max(reserve_m, 1e-9)

    def kept(eta: float) -> bool:
        return all(
            guaranteed_clearance_m(obstacles, i, eta, q_max_m) >= floor
            for i in range(len(obstacles))
        )

    if len(obstacles) == 1 or kept(top):
        return top
    lo, hi = 0.0, top
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if kept(mid):
            lo = mid
        else:
            hi = mid
    return lo
