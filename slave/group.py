"""Several VPs, one potential: vehicle-vehicle avoidance and a formation (docs/equations.md 14).

    Phi(p_1..p_N) = sum_i phi(p_i) + sum_{i<j} psi(|p_i - p_j|) + (k_f/2) sum_i |p_i - pbar - r_i|^2
    psi(d) = (c_a/4) (d_a - d)^4 for d < d_a, else 0

This module holds the group's own terms (psi and the formation): their value, gradient per VP,
the Hessian's blocks applied to the VPs' rates and the Hessian's rate. `slave.virtual_point`
adds them to each VP's obstacle terms; with one VP they vanish and nothing is added.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.jit import replaced
from core.modes import MAX_VEHICLES
from core.vec import Vec3, validated_replace
from slave.potential import (
    ZERO3,
    last_positive,
    radial_gradient,
    radial_hessian,
    radial_hessian_rate,
)

Vecs = tuple[Vec3, ...]  # one 3-vector per VP, in the group's order

OFFSET_SUM_TOLERANCE_M = 1e-9  # sum_i r_i must vanish to this, m


class GroupError(ValueError):
    """A group's terms, starts or places refused (the message names the vehicles)."""


class _GroupFields(NamedTuple):
    """Fields of `GroupParams`."""

    avoid_gain: float  # c_a in psi = (c_a/4)(d_a - d)^4, 1/(m^2 s)
    avoid_distance_m: float  # d_a: psi = 0 beyond it, m
    formation_gain: float  # k_f, 1/s (0: no formation)
    offsets_m: Vecs  # r_i: each VP's place about the group's mean, sum zero, m
    separation_m: float  # the least distance two vehicles must keep (checked, not a law), m


class GroupParams(_GroupFields):
    """The group's terms of Phi; validated here and by `_replace` (a JIT can type it)."""

    __slots__ = ()

    def __new__(
        cls,
        avoid_gain: float = 0.0,
        avoid_distance_m: float = 0.0,
        formation_gain: float = 0.0,
        offsets_m: Sequence[Sequence[float]] = ((0.0, 0.0, 0.0),),
        separation_m: float = 0.0,
    ) -> Self:
        for name, value in (
            ("avoid_gain", avoid_gain),
            ("avoid_distance_m", avoid_distance_m),
            ("formation_gain", formation_gain),
            ("separation_m", separation_m),
        ):
            if isinstance(value, bool) or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if avoid_gain > 0.0 and not avoid_distance_m > 0.0:
            raise ValueError("avoid_distance_m must be > 0 where avoid_gain is")
        offsets = tuple((float(r[0]), float(r[1]), float(r[2])) for r in offsets_m)
        if not 1 <= len(offsets) <= MAX_VEHICLES:
            raise ValueError(f"a group holds 1 to {MAX_VEHICLES} vehicles, got {len(offsets)}")
        if not all(math.isfinite(c) for r in offsets for c in r):
            raise ValueError(f"offsets_m must be finite, got {offsets!r}")
        if any(abs(sum(r[k] for r in offsets)) > OFFSET_SUM_TOLERANCE_M for k in range(3)):
            raise ValueError("the formation's offsets must sum to zero (their mean is the centre)")
        return super().__new__(
            cls,
            float(avoid_gain),
            float(avoid_distance_m),
            float(formation_gain),
            offsets,
            float(separation_m),
        )

    _replace = validated_replace  # a copy, validated like the constructor

    @property
    def size(self) -> int:
        """N, the number of VPs."""
        return len(self.offsets_m)


def centred(offsets: Sequence[Sequence[float]]) -> Vecs:
    """The offsets less their mean: a formation given about any point, about its centre."""
    n = len(offsets)
    mean = [sum(float(r[k]) for r in offsets) / n for k in range(3)]
    return tuple(
        (float(r[0]) - mean[0], float(r[1]) - mean[1], float(r[2]) - mean[2]) for r in offsets
    )


def _zeros(like: Vecs) -> Vecs:
    out = like
    for i in range(len(like)):
        out = replaced(out, i, ZERO3)
    return out


def _acc(acc: list[float], i: int, k: float, v: Vec3) -> None:
    """k v added to item i of a flat accumulator (3 floats an item): the same sums, in the
    same order, as `_add`, without copying the whole tuple for each pair (O(N^2) a stage,
    not O(N^3))."""
    acc[3 * i] = acc[3 * i] + k * v[0]
    acc[3 * i + 1] = acc[3 * i + 1] + k * v[1]
    acc[3 * i + 2] = acc[3 * i + 2] + k * v[2]


def _packed(acc: list[float], like: Vecs) -> Vecs:
    """The accumulator as a tuple of 3-vectors (shaped as `like`)."""
    out = like
    for i in range(len(like)):
        out = replaced(out, i, (acc[3 * i], acc[3 * i + 1], acc[3 * i + 2]))
    return out


def _mul(m: tuple[float, ...], v: Vec3) -> Vec3:
    return (
        m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
        m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
        m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
    )


def _mean(vs: Vecs) -> Vec3:
    x = y = z = 0.0
    for v in vs:
        x, y, z = x + v[0], y + v[1], z + v[2]
    n = float(len(vs))
    return (x / n, y / n, z / n)


def _diff(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def group_value(g: GroupParams, ps: Vecs) -> float:
    """Psi + F: the group's share of Phi, m^2/s."""
    total = 0.0
    n = len(ps)
    if g.avoid_gain > 0.0:
        for i in range(n):
            for j in range(i + 1, n):
                u = _diff(ps[i], ps[j])
                d = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
                if d < g.avoid_distance_m:
                    e = g.avoid_distance_m - d
                    total += 0.25 * g.avoid_gain * e * e * e * e
    if g.formation_gain > 0.0 and n > 1:
        c = _mean(ps)
        for i in range(n):
            e3 = _diff(_diff(ps[i], c), g.offsets_m[i])
            total += 0.5 * g.formation_gain * (e3[0] * e3[0] + e3[1] * e3[1] + e3[2] * e3[2])
    return total


def group_gradient(g: GroupParams, ps: Vecs) -> Vecs:
    """dPhi/dp_i of the group's terms, per VP: sum_j psi'(d_ij) u_ij + k_f (p_i - pbar - r_i),
    u_ij = (p_i - p_j)/d_ij, m/s (all zero for one VP)."""
    out = _zeros(ps)
    n = len(ps)
    if n < 2:
        return out
    acc = [0.0] * (3 * n)
    if g.avoid_gain > 0.0:
        for i in range(n):
            for j in range(i + 1, n):
                u = _diff(ps[i], ps[j])
                d2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
                k = radial_gradient(u[0], u[1], u[2], d2, g.avoid_distance_m, g.avoid_gain)
                _acc(acc, i, 1.0, k)
                _acc(acc, j, -1.0, k)
    if g.formation_gain > 0.0:
        c = _mean(ps)
        for i in range(n):
            _acc(acc, i, g.formation_gain, _diff(_diff(ps[i], c), g.offsets_m[i]))
    return _packed(acc, ps)


def group_hessian_times(g: GroupParams, ps: Vecs, ws: Vecs) -> Vecs:
    """sum_j H_ij w_j of the group's terms, per VP (H_ij = d2(Psi + F)/dp_i dp_j): a pair's
    block A(u) on the diagonal and -A(u) off it, the formation's k_f (delta_ij - 1/N) I."""
    out = _zeros(ps)
    n = len(ps)
    if n < 2:
        return out
    acc = [0.0] * (3 * n)
    if g.avoid_gain > 0.0:
        for i in range(n):
            for j in range(i + 1, n):
                u = _diff(ps[i], ps[j])
                d2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
                if d2 >= g.avoid_distance_m * g.avoid_distance_m:
                    continue
                a = radial_hessian(u[0], u[1], u[2], d2, g.avoid_distance_m, g.avoid_gain, 1.0)
                k = _mul(a, _diff(ws[i], ws[j]))
                _acc(acc, i, 1.0, k)
                _acc(acc, j, -1.0, k)
    if g.formation_gain > 0.0:
        c = _mean(ws)
        for i in range(n):
            _acc(acc, i, g.formation_gain, _diff(ws[i], c))
    return _packed(acc, ps)


def group_hessian_rate_times(g: GroupParams, ps: Vecs, vs: Vecs, ws: Vecs) -> Vecs:
    """sum_j (dH_ij/dt) w_j of the group's terms along the VPs' rates vs, per VP: a pair's
    dA/dt along u' = v_i - v_j (the formation's Hessian is constant)."""
    out = _zeros(ps)
    n = len(ps)
    if n < 2 or g.avoid_gain == 0.0:
        return out
    acc = [0.0] * (3 * n)
    da = g.avoid_distance_m
    for i in range(n):
        for j in range(i + 1, n):
            u = _diff(ps[i], ps[j])
            d2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
            if d2 >= da * da:
                continue
            du = _diff(vs[i], vs[j])
            r = radial_hessian_rate(
                u[0], u[1], u[2], du[0], du[1], du[2], d2, da, g.avoid_gain, 1.0
            )
            k = _mul(r, _diff(ws[i], ws[j]))
            _acc(acc, i, 1.0, k)
            _acc(acc, j, -1.0, k)
    return _packed(acc, ps)


def least_pair_distance_m(ps: Sequence[Sequence[float]]) -> float:
    """The least distance between two of the points, m (inf for fewer than two)."""
    least = math.inf
    for i in range(len(ps)):
        for j in range(i + 1, len(ps)):
            a, b = ps[i], ps[j]
            d = math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)
            least = min(least, d)
    return least


def formation_error_m(g: GroupParams, ps: Vecs) -> float:
    """RMS over the VPs of |p_i - pbar - r_i|, m (0 for one VP)."""
    n = len(ps)
    if n < 2:
        return 0.0
    c = _mean(ps)
    s = 0.0
    for i in range(n):
        e = _diff(_diff(ps[i], c), g.offsets_m[i])
        s += e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    return math.sqrt(s / n)


def squeeze_mps(
    g: GroupParams, i: int, j: int, eta_per_s: float, q_max_m: float, d: float
) -> float:
    """What may press VPs i and j together at distance d, m/s: the whole group's command,
    N eta q_max (the formation and chains of neighbours pass the others' commands on, as the
    obstacles stop them; the leash may turn one VP back while the other goes on), and the
    formation's own pull when the two are out of order, k_f (d + |r_i - r_j|)."""
    ri, rj = g.offsets_m[i], g.offsets_m[j]
    r = math.sqrt((ri[0] - rj[0]) ** 2 + (ri[1] - rj[1]) ** 2 + (ri[2] - rj[2]) ** 2)
    return g.size * eta_per_s * q_max_m + g.formation_gain * (d + r)


def pair_distance_m(g: GroupParams, i: int, j: int, eta_per_s: float, q_max_m: float) -> float:
    """The distance VPs i and j keep (docs/equations.md 14, the avoidance condition): where
    psi's push c_a (d_a - d)^3 meets `squeeze_mps`; below it the push wins. -1 if it does not
    win even at d = 0 (or there is no avoidance)."""
    c, da = g.avoid_gain, g.avoid_distance_m

    def margin(d: float) -> float:
        return c * (da - d) ** 3 - squeeze_mps(g, i, j, eta_per_s, q_max_m, d)

    if c == 0.0 or not margin(0.0) > 0.0:
        return -1.0
    return last_positive(margin, 0.0, da)


def check_avoidance(
    g: GroupParams, eta_per_s: float, q_max_m: float, reserve_m: float, separation_m: float
) -> float:
    """The least distance any two vehicles keep, m: each pair's `pair_distance_m` less twice
    `reserve_m` (how far a vehicle may be from its VP). ValueError naming the pair and the
    numbers unless it is at least `separation_m`. inf for one vehicle."""
    least = math.inf
    n = g.size
    for i in range(n):
        for j in range(i + 1, n):
            d = pair_distance_m(g, i, j, eta_per_s, q_max_m)
            need = squeeze_mps(g, i, j, eta_per_s, q_max_m, max(d, 0.0))
            if d < 0.0:
                raise GroupError(
                    f"vehicles[{i}] and vehicles[{j}]: the avoidance's push c_a d_a^3 = "
                    f"{g.avoid_gain * g.avoid_distance_m**3:.3g} m/s does not exceed what may "
                    f"press them together ({need:.3g} m/s: N eta q_max and the formation): "
                    "raise avoid_gain or avoid_distance_m"
                )
            kept = d - 2.0 * reserve_m
            if kept < separation_m:
                raise GroupError(
                    f"vehicles[{i}] and vehicles[{j}]: their VPs keep {1e3 * d:.0f} mm apart "
                    f"(where c_a (d_a - d)^3 = {need:.3g} m/s, N eta q_max and the formation), the "
                    f"vehicles {1e3 * kept:.0f} mm with {1e3 * reserve_m:.0f} mm of leash each, "
                    f"less than separation_m = {1e3 * separation_m:.0f} mm: raise avoid_gain or "
                    "avoid_distance_m"
                )
            least = min(least, kept)
    return least


def check_places(g: GroupParams, starts: Sequence[Vec3], eta_per_s: float, q_max_m: float) -> None:
    """GroupError unless every two vehicles start, and have their places in the formation, no
    closer than the distance their avoidance keeps (`pair_distance_m`: the guarantee holds
    from such starts; places closer than it would have the formation press the pair)."""
    n = g.size
    for i in range(n):
        for j in range(i + 1, n):
            d = pair_distance_m(g, i, j, eta_per_s, q_max_m)
            for what, a, b in (
                ("start", starts[i], starts[j]),
                ("offset", g.offsets_m[i], g.offsets_m[j]),
            ):
                gap = math.dist(a, b)
                if gap < d:
                    raise GroupError(
                        f"vehicles[{i}] and vehicles[{j}]: their {what}s are {1e3 * gap:.0f} mm "
                        f"apart, closer than the {1e3 * d:.0f} mm their avoidance keeps"
                    )
