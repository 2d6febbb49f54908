"""Passive set-position modulation (PSPM) of the master's set position (Sec. 4, after eq. 28).

At each reception the set position moves toward y(k) only as far as an energy reservoir, filled
by what the damping dissipated, can pay, so the master is passive for any delay, loss or value
of y (Theorem 2). Pure functions of an immutable state; `PSPM` is a stateful wrapper.
As implemented: docs/equations.md, section 10.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace

# Shrink factor for the projected point when rounding leaves it just outside the ellipsoid.
_SHRINK = 1.0 - 8.0 * 2.0**-52
_NEWTON_MAX_ITER = 60


_NAN = math.nan
# "No sample yet" range: one shared object, so that two fresh states still compare equal (tuple
# equality tests identity before ==, and nan != nan).
_NAN3: Vec3 = (_NAN, _NAN, _NAN)


class _PSPMFields(NamedTuple):
    """Fields of `PSPMParams`."""

    K: Vec3  # diagonal of the coupling stiffness K that ybar modulates, N/m (> 0)
    B: Vec3  # diagonal of the coupling damping B whose dissipation is reharvested, N s/m (>= 0)
    Ebar: float  # cap of the virtual energy reservoir E, J (> 0)


class PSPMParams(_PSPMFields):
    """Gains and reservoir cap of PSPM; K and B must be the coupling's (28) K and B.

    A NamedTuple (a JIT can type it): validated and normalised to floats here and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, K: Sequence[float], B: Sequence[float], Ebar: float) -> Self:
        k = _vec3("K", K, positive=True)
        b = _vec3("B", B, positive=False)
        cap = float(Ebar)
        if not (math.isfinite(cap) and cap > 0.0):
            raise ValueError(f"Ebar must be finite and > 0, got {cap!r}")
        return super().__new__(cls, k, b, cap)

    _replace = validated_replace  # a copy, validated like the constructor

    # The master tick's passivity method (master/methods.py, PassivityMethod).
    def start(self, E0: float, t0: float) -> PSPMState:
        return pspm_init(self, E0, (0.0, 0.0, 0.0), t0)

    def receive(self, s: PSPMState, t: float, q: Vec3, y: Vec3) -> PSPMState:
        return pspm_receive(self, s, t, q, y)[0]

    def observe(self, s: PSPMState, t: float, q: Vec3) -> PSPMState:
        return pspm_observe(self, s, t, q)

    def damp(self, s: PSPMState, q_dot: Vec3, dt: float) -> tuple[PSPMState, Vec3]:
        return s, (0.0, 0.0, 0.0)

    def limit(self, s: PSPMState, q: Vec3, a: Vec3, limit_N: float) -> PSPMState:
        return pspm_limit(self, s, q, a, limit_N)

    def charge(self, s: PSPMState, shortfall_J: float) -> PSPMState:
        return pspm_charge(s, shortfall_J)

    def set_position(self, s: PSPMState) -> Vec3:
        return s.ybar

    def ledger(self, s: PSPMState) -> float:
        return s.energy

    def activity(self, s: PSPMState) -> int:
        return s.modulated

    def figures(self, s: PSPMState) -> dict[str, float]:
        return {}


class PSPMState(NamedTuple):
    """Reservoir, held set position and the running range of q since the last reception.

    Built positionally by the laws, never validated (hot path). NaN means "not yet":
    `t_start` is NaN until the first interval starts (the first observation, when `pspm_init`
    got no t0), and `q_max`, `q_min` are (nan, nan, nan) until the interval's first sample
    (`pspm_observe`; a reception starts the next interval with q(t_k) as its sample). Test
    them with `math.isnan`, not `==`: states compare equal while they share the sentinel
    objects (`pspm_init`'s), a copy whose NaNs are new objects (a pickle) does not.
    """

    t_start: float  # start of the current interval t_{k-1}, s (NaN: not started yet)
    q_max: Vec3  # per-axis max of q over the current interval, m (NaN: no sample yet)
    q_min: Vec3  # per-axis min of q over the current interval, m (NaN: no sample yet)
    ybar: Vec3  # held modulated set position ybar(k), m
    energy: float  # virtual energy reservoir E(k), J (0 <= E <= Ebar)
    receptions: int  # number of receptions processed
    modulated: int  # number of receptions where ybar(k) != y(k)
    debt_J: float  # energy the held force fell short of absorbing, owed by the next D, J (>= 0)


def pspm_init(
    params: PSPMParams,
    E0: float,
    ybar0: Sequence[float] = (0.0, 0.0, 0.0),
    t0: float | None = None,
) -> PSPMState:
    """Initial state: E(0) = E0, ybar(0) = ybar0; the first interval starts at t0 if given,
    else at the first observation (t_start NaN until then); no sample yet (range NaN)."""
    if not (math.isfinite(E0) and 0.0 <= E0 <= params.Ebar):
        raise ValueError(f"E0 must be finite and in [0, Ebar={params.Ebar}], got {E0!r}")
    _check_vec3("ybar0", ybar0, positive=None)
    if t0 is not None and not math.isfinite(t0):
        raise ValueError(f"t0 must be finite, got {t0!r}")
    y0 = (float(ybar0[0]), float(ybar0[1]), float(ybar0[2]))
    return PSPMState(_NAN if t0 is None else float(t0), _NAN3, _NAN3, y0, float(E0), 0, 0, 0.0)


def pspm_observe(params: PSPMParams, state: PSPMState, t: float, q: Sequence[float]) -> PSPMState:
    """Fold one master sample q(t) into the running max/min that define D (Sec. 4).

    The first sample of an interval (range NaN) becomes its range, and starts the interval at
    t if it has not started yet (t_start NaN).
    """
    q0, q1, q2 = q
    h0, h1, h2 = state.q_max
    l0, l1, l2 = state.q_min
    # Inside the range: nothing to do (never true while the range is NaN).
    if l0 <= q0 <= h0 and l1 <= q1 <= h1 and l2 <= q2 <= h2:
        return state
    if h0 != h0:  # NaN: no sample yet in this interval
        qq = (float(q0), float(q1), float(q2))
        t_start = state.t_start
        if t_start != t_start:  # NaN: the interval starts now
            t_start = float(t)
        return PSPMState(
            t_start,
            qq,
            qq,
            state.ybar,
            state.energy,
            state.receptions,
            state.modulated,
            state.debt_J,
        )
    return PSPMState(
        state.t_start,
        (
            float(q0) if q0 > h0 else h0,
            float(q1) if q1 > h1 else h1,
            float(q2) if q2 > h2 else h2,
        ),
        (
            float(q0) if q0 < l0 else l0,
            float(q1) if q1 < l1 else l1,
            float(q2) if q2 < l2 else l2,
        ),
        state.ybar,
        state.energy,
        state.receptions,
        state.modulated,
        state.debt_J,
    )


def pspm_receive(
    params: PSPMParams, state: PSPMState, t: float, q: Sequence[float], y: Sequence[float]
) -> tuple[PSPMState, Vec3]:
    """Process the reception of y(k) at t_k = t with q(t_k) = q; return (state, ybar(k)).

    ybar(k) = argmin ||y - ybar|| s.t. 1/2 ||q - ybar||_K^2 <= P_old + E(k-1) + D, and
    E(k) = min(E(k-1) + D - (P_new - P_old), Ebar), E(k) >= 0 exactly (Sec. 4, after eq. 28).
    A debt (`pspm_charge`) is paid first: the level is P_old + E(k-1) + D - debt, and what it
    cannot pay (level < 0: ybar(k) = q(t_k)) stays owed.
    """
    q0, q1, q2 = float(q[0]), float(q[1]), float(q[2])
    y0, y1, y2 = float(y[0]), float(y[1]), float(y[2])
    if not (math.isfinite(y0) and math.isfinite(y1) and math.isfinite(y2)):
        raise ValueError("y(k) must be finite")  # (the wire refuses it before: a constant)
    k0, k1, k2 = params.K

    D = 0.0
    h0, h1, h2 = state.q_max
    if h0 == h0:  # not NaN: the interval has a sample (a NaN t_start fails dt > 0 below)
        dt = t - state.t_start
        if dt > 0.0:
            l0, l1, l2 = state.q_min
            # q(t_k) closes the interval: q is continuous, so it belongs to [t_{k-1}, t_k).
            r0 = (q0 if q0 > h0 else h0) - (q0 if q0 < l0 else l0)
            r1 = (q1 if q1 > h1 else h1) - (q1 if q1 < l1 else l1)
            r2 = (q2 if q2 > h2 else h2) - (q2 if q2 < l2 else l2)
            b0, b1, b2 = params.B
            D = (b0 * r0 * r0 + b1 * r1 * r1 + b2 * r2 * r2) / dt

    yb0, yb1, yb2 = state.ybar
    e0, e1, e2 = q0 - yb0, q1 - yb1, q2 - yb2
    P_old = 0.5 * (k0 * e0 * e0 + k1 * e1 * e1 + k2 * e2 * e2)
    level = P_old + state.energy + D - state.debt_J

    z0, z1, z2 = y0 - q0, y1 - q1, y2 - q2
    P_y = 0.5 * (k0 * z0 * z0 + k1 * z1 * z1 + k2 * z2 * z2)
    if P_y <= level:
        ybar: Vec3 = (y0, y1, y2)
        P_new = P_y
        modulated = state.modulated
    else:
        ybar, P_new = _project(k0, k1, k2, q0, q1, q2, z0, z1, z2, P_y, level)
        modulated = state.modulated + 1

    energy = level - P_new
    debt = 0.0
    if energy < 0.0:
        debt = -energy  # owed to the next receptions' D (never forgiven)
        energy = 0.0
    elif energy > params.Ebar:
        energy = params.Ebar
    qq = (q0, q1, q2)
    return (
        PSPMState(float(t), qq, qq, ybar, energy, state.receptions + 1, modulated, debt),
        ybar,
    )


def pspm_charge(state: PSPMState, shortfall_J: float) -> PSPMState:
    """Owe `shortfall_J` (> 0) to the reservoir: energy the force actually applied put into
    the device beyond what (28) with the held ybar would have (an actuator limit that scaled
    the damper or the centring spring down). The next reception pays it from D and E before
    anything is spent on ybar (docs/equations.md, section 10)."""
    return PSPMState(
        state.t_start,
        state.q_max,
        state.q_min,
        state.ybar,
        state.energy,
        state.receptions,
        state.modulated,
        state.debt_J + shortfall_J,
    )


def pspm_limit(
    params: PSPMParams,
    state: PSPMState,
    q: Sequence[float],
    a: Sequence[float],
    limit_N: float,
) -> PSPMState:
    """Keep the coupling force within the actuator's limit without making the master active.

    The force is tau = a - K (q - ybar), with a = -B q' - K1 q the rest of (28). Scaling tau
    down, as a plain saturation does, makes the loop active: the held springs then absorb less
    than their potential counts while the handle moves in and more while it moves out (a hand
    and an adversarial y extract energy, tests/test_ticks.py). Instead ybar is moved toward q,
    ybar' = q + s (ybar - q) with the largest s in [0, 1] for which |a - K (q - ybar')| <= limit:
    a set-position modulation like PSPM's own, in which the spring energy released,
    (1 - s^2) P, goes into the reservoir (capped at Ebar: a loss), so the springs plus the
    reservoir lose no energy and Theorem 2's bound still holds. Where even s = 0 is not enough
    (|a| > limit: the damper and the centring spring alone exceed it) the caller still has to
    saturate what remains.
    """
    k0, k1, k2 = params.K
    q0, q1, q2 = float(q[0]), float(q[1]), float(q[2])
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    y0, y1, y2 = state.ybar
    e0, e1, e2 = q0 - y0, q1 - y1, q2 - y2
    b0, b1, b2 = -k0 * e0, -k1 * e1, -k2 * e2
    L2 = limit_N * limit_N
    f0, f1, f2 = a0 + b0, a1 + b1, a2 + b2
    if f0 * f0 + f1 * f1 + f2 * f2 <= L2:
        return state
    aa = a0 * a0 + a1 * a1 + a2 * a2
    if aa >= L2:
        s = 0.0
    else:
        # |a + s b|^2 = L^2: negative at s = 0, positive at s = 1, one root between.
        bb = b0 * b0 + b1 * b1 + b2 * b2
        ab = a0 * b0 + a1 * b1 + a2 * b2
        s = (-ab + math.sqrt(ab * ab - bb * (aa - L2))) / bb
        s = min(max(s, 0.0), 1.0)
    P = 0.5 * (k0 * e0 * e0 + k1 * e1 * e1 + k2 * e2 * e2)
    energy = state.energy + (1.0 - s * s) * P
    if energy > params.Ebar:
        energy = params.Ebar
    ybar = (q0 - s * e0, q1 - s * e1, q2 - s * e2)
    return PSPMState(
        state.t_start,
        state.q_max,
        state.q_min,
        ybar,
        energy,
        state.receptions,
        state.modulated,
        state.debt_J,
    )


def project_onto_ellipsoid(
    K: Sequence[float], q: Sequence[float], y: Sequence[float], level: float
) -> Vec3:
    """Closest point to y in the ellipsoid {x : 1/2 ||x - q||_K^2 <= level}, K diagonal > 0.

    Inside: y itself. Outside: x - q = (I + mu K)^-1 (y - q) with mu > 0 the root of the
    secular equation 1/2 ||x(mu) - q||_K^2 = level (Lagrange condition of the PSPM program).
    The returned point satisfies the constraint in floating point.
    """
    k0, k1, k2 = (float(k) for k in K)
    q0, q1, q2 = (float(v) for v in q)
    y0, y1, y2 = (float(v) for v in y)
    z0, z1, z2 = y0 - q0, y1 - q1, y2 - q2
    h0 = 0.5 * (k0 * z0 * z0 + k1 * z1 * z1 + k2 * z2 * z2)
    if h0 <= level:
        return (y0, y1, y2)
    return _project(k0, k1, k2, q0, q1, q2, z0, z1, z2, h0, level)[0]


def _project(
    k0: float,
    k1: float,
    k2: float,
    q0: float,
    q1: float,
    q2: float,
    z0: float,
    z1: float,
    z2: float,
    h0: float,
    level: float,
) -> tuple[Vec3, float]:
    """Boundary point of the ellipsoid nearest q + z, given h0 = 1/2 ||z||_K^2 > level.

    Returns (point, its 1/2 ||point - q||_K^2 <= level).
    """
    if not level > 0.0:
        return (q0, q1, q2), 0.0
    ratio = math.sqrt(h0 / level)
    if k0 == k1 == k2:
        s = 1.0 / ratio
        x0, x1, x2 = s * z0, s * z1, s * z2
    else:
        # Newton on sigma(mu) = h(mu)^-1/2 - level^-1/2, h(mu) = 1/2 sum k z^2 / (1 + mu k)^2:
        # sigma is concave, increasing and nearly linear, so Newton started left of the root
        # climbs monotonically to it in a few steps; mu is bracketed by the extreme gains.
        kmin = min(k0, k1, k2)
        kmax = max(k0, k1, k2)
        mu = (ratio - 1.0) / kmax
        mu_hi = (ratio - 1.0) / kmin
        if not math.isfinite(mu_hi):
            return (q0, q1, q2), 0.0
        a0, a1, a2 = k0 * z0 * z0, k1 * z1 * z1, k2 * z2 * z2
        for _ in range(_NEWTON_MAX_ITER):
            d0, d1, d2 = 1.0 / (1.0 + mu * k0), 1.0 / (1.0 + mu * k1), 1.0 / (1.0 + mu * k2)
            s0, s1, s2 = a0 * d0 * d0, a1 * d1 * d1, a2 * d2 * d2
            h = 0.5 * (s0 + s1 + s2)
            if h <= level:
                break
            slope = k0 * s0 * d0 + k1 * s1 * d1 + k2 * s2 * d2
            step = 2.0 * h * (math.sqrt(h / level) - 1.0) / slope
            mu_next = mu + step
            if mu_next > mu_hi:
                mu_next = 0.5 * (mu + mu_hi)
            if mu_next <= mu * (1.0 + 1e-15):
                mu = mu_next
                break
            mu = mu_next
        x0, x1, x2 = z0 / (1.0 + mu * k0), z1 / (1.0 + mu * k1), z2 / (1.0 + mu * k2)
    # The constraint must hold as evaluated for the point actually returned (so that E >= 0),
    # but (q + x) - q != x in floating point when |x| << |q|: shrink by ever larger factors.
    shrink = _SHRINK
    for _ in range(12):
        p0, p1, p2 = q0 + x0, q1 + x1, q2 + x2
        w0, w1, w2 = p0 - q0, p1 - q1, p2 - q2
        P = 0.5 * (k0 * w0 * w0 + k1 * w1 * w1 + k2 * w2 * w2)
        if P <= level:
            return (p0, p1, p2), P
        s = math.sqrt(level / P) * shrink
        x0, x1, x2 = s * x0, s * x1, s * x2
        shrink = 1.0 - 8.0 * (1.0 - shrink)
    return (q0, q1, q2), 0.0


def sampled_derating(
    B: Sequence[float], K1: Sequence[float], K: Sequence[float], mass_kg: float, dt_s: float
) -> float:
    """The largest fraction of B's dissipation that holding (28) over ticks of dt_s loses:
    max_i (dt/2) (K1_i + K_i + B_i^2 / M) / B_i (`sampled_harvest_damping` = B (1 - this));
    inf for a zero B."""
    worst = 0.0
    for b, k1, k in zip(B, K1, K, strict=True):
        if b <= 0.0:
            return math.inf
        worst = max(worst, 0.5 * dt_s * (k1 + k + b * b / mass_kg) / b)
    return worst


def sampled_harvest_damping(
    B: Sequence[float],
    K1: Sequence[float],
    K: Sequence[float],
    mass_kg: float,
    dt_s: float,
) -> Vec3:
    """Damping that PSPM may reharvest when (28) is held over ticks of dt_s on a device of mass
    mass_kg integrated by semi-implicit Euler: B_i - (dt/2) (K1_i + K_i + B_i^2 / M).

    Held springs leak 1/2 dq^T (K1 + K) dq per tick and the damper acts with q'(n), not
    q'(n+1); per tick the loop dissipates at least dt q'^T B_s q' with B_s this value, so
    harvesting with B_s keeps sum f^T dq >= -(E(0) + stored energy) exactly for the sampled
    loop (tau unsaturated), where harvesting with B lets a persistent adversary extract up to
    (dt/2) max((K1 + K)/B + B/M) of B's dissipation (1.6 % at the default gains, 2 kHz).
    """
    if not (math.isfinite(mass_kg) and mass_kg > 0.0):
        raise ValueError(f"mass_kg must be finite and > 0, got {mass_kg!r}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    b = _vec3("B", B, positive=False)
    k1 = _vec3("K1", K1, positive=False)
    k = _vec3("K", K, positive=False)
    o0, o1, o2 = (b[i] - 0.5 * dt_s * (k1[i] + k[i] + b[i] * b[i] / mass_kg) for i in range(3))
    out = (o0, o1, o2)
    if min(out) < 0.0:
        raise ValueError(
            f"B = {b} is too small for K1 + K at dt_s = {dt_s}: the sampled coupling is active"
        )
    return out


def _check_vec3(name: str, v: Sequence[float], positive: bool | None) -> None:
    if len(v) != 3:
        raise ValueError(f"{name} must have 3 components, got {len(v)}")
    for x in v:
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {tuple(v)!r}")
        if positive is True and not x > 0.0:
            raise ValueError(f"{name} must be > 0, got {tuple(v)!r}")
        if positive is False and not x >= 0.0:
            raise ValueError(f"{name} must be >= 0, got {tuple(v)!r}")


def _vec3(name: str, v: Sequence[float], positive: bool | None) -> Vec3:
    _check_vec3(name, v, positive)
    return (float(v[0]), float(v[1]), float(v[2]))


class PSPM:
    """Stateful PSPM for one master loop: `observe` every tick, `receive` at each y(k)."""

    __slots__ = ("_params", "_state")

    def __init__(
        self,
        K: Sequence[float],
        B: Sequence[float],
        E0: float,
        Ebar: float,
        *,
        ybar0: Sequence[float] = (0.0, 0.0, 0.0),
        t0: float | None = None,
    ) -> None:
        self._params = PSPMParams(K=_vec3("K", K, True), B=_vec3("B", B, False), Ebar=Ebar)
        self._state = pspm_init(self._params, float(E0), ybar0, t0)

    def observe(self, t: float, q: Sequence[float]) -> None:
        """Track max/min of q since the last reception (call every master tick)."""
        self._state = pspm_observe(self._params, self._state, t, q)

    def receive(self, t: float, q: Sequence[float], y: Sequence[float]) -> Vec3:
        """Process y(k) received at t with q(t) = q; return and hold ybar(k)."""
        self._state, ybar = pspm_receive(self._params, self._state, t, q, y)
        return ybar

    @property
    def params(self) -> PSPMParams:
        return self._params

    @property
    def state(self) -> PSPMState:
        return self._state

    @property
    def energy(self) -> float:
        """Virtual energy reservoir E(k), J."""
        return self._state.energy

    @property
    def ybar(self) -> Vec3:
        """Held modulated set position ybar(k), m."""
        return self._state.ybar

    @property
    def receptions(self) -> int:
        return self._state.receptions

    @property
    def modulated(self) -> int:
        """Receptions where ybar(k) != y(k)."""
        return self._state.modulated
