"""Time-domain passivity (TDPA) at the master's port, on the same energy ledger as PSPM.

The set position takes every y(k) as it comes; a passivity observer W debits the energy its
jumps put into the coupling spring and credits what the damper dissipates, and a variable damper
pays a deficit back once the handle moves. As implemented: docs/equations.md, section 13 (after
Ryu, Kwon and Hannaford, IEEE T-RA 20(2), 2004).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace

ALPHA_MAX_NS_PER_M = 30.0  # the damping an Omega.3 can render, N s/m (default)
V_MIN_MPS = 1e-3  # below this speed the controller does not act (the deficit waits), m/s


class _TDPAFields(NamedTuple):
    K: Vec3  # diagonal of the coupling stiffness K the set position jumps on, N/m (> 0)
    B: Vec3  # the damping whose dissipation is credited (sampled harvest damping), N s/m
    Wbar: float  # cap of the ledger W, J (> 0)
    alpha_max: float  # the largest damping the controller adds, N s/m (> 0)
    v_min: float  # the controller acts only above this speed, m/s (> 0)


class TDPAParams(_TDPAFields):
    """Gains of the observer and controller; validated here and by `_replace`."""

    __slots__ = ()

    def __new__(
        cls,
        K: Vec3,
        B: Vec3,
        Wbar: float,
        alpha_max: float = ALPHA_MAX_NS_PER_M,
        v_min: float = V_MIN_MPS,
    ) -> Self:
        k = (float(K[0]), float(K[1]), float(K[2]))
        b = (float(B[0]), float(B[1]), float(B[2]))
        if not all(math.isfinite(x) and x > 0.0 for x in k):
            raise ValueError(f"TDPA K must be 3 finite values > 0, got {K!r}")
        if not all(math.isfinite(x) and x >= 0.0 for x in b):
            raise ValueError(f"TDPA B must be 3 finite values >= 0, got {B!r}")
        for name, value in (("Wbar", Wbar), ("alpha_max", alpha_max), ("v_min", v_min)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"TDPA {name} must be finite and > 0, got {value!r}")
        return super().__new__(cls, k, b, float(Wbar), float(alpha_max), float(v_min))

    _replace = validated_replace  # a copy, validated like the constructor

    # The master tick's passivity method (master/methods.py, PassivityMethod).
    def start(self, E0: float, t0: float) -> TDPAState:
        return tdpa_init(self, E0)

    def receive(self, s: TDPAState, t: float, q: Vec3, y: Vec3) -> TDPAState:
        return tdpa_receive(self, s, q, y)

    def observe(self, s: TDPAState, t: float, q: Vec3) -> TDPAState:
        return s

    def damp(self, s: TDPAState, q_dot: Vec3, dt: float) -> tuple[TDPAState, Vec3]:
        return tdpa_damp(self, s, q_dot, dt)

    def limit(self, s: TDPAState, q: Vec3, a: Vec3, limit_N: float) -> TDPAState:
        return s  # the set position is y(k): the limit is met by scaling, then charged

    def charge(self, s: TDPAState, shortfall_J: float) -> TDPAState:
        return tdpa_charge(s, shortfall_J)

    def set_position(self, s: TDPAState) -> Vec3:
        return s.ybar

    def ledger(self, s: TDPAState) -> float:
        return s.W

    def activity(self, s: TDPAState) -> int:
        return s.damped_ticks

    def figures(self, s: TDPAState) -> dict[str, float]:
        """Its ledger's minimum within ticks too (between a reception's debit and the
        credit), and the ticks its damper acted and was saturated (the deficit waited)."""
        return {
            "ledger_min_J": s.W_min,
            "tdpa_damped_ticks": s.damped_ticks,
            "tdpa_saturated_ticks": s.saturated_ticks,
        }


class TDPAState(NamedTuple):
    """The ledger and the held set position."""

    W: float  # passivity observer, J (<= Wbar; negative: a deficit)
    ybar: Vec3  # the held set position, the last y(k) taken, m
    alpha: float  # the damping the controller added this tick, N s/m
    W_min: float  # its minimum so far, J
    damped_ticks: int  # ticks with alpha > 0
    saturated_ticks: int  # ticks with alpha = alpha_max (the deficit waits)
    receptions: int  # samples taken


def tdpa_init(p: TDPAParams, W0: float, ybar0: Vec3 = (0.0, 0.0, 0.0)) -> TDPAState:
    """W(0) = W0 (PSPM's E(0)), ybar(0) = ybar0, no damping yet."""
    if not (math.isfinite(W0) and 0.0 <= W0 <= p.Wbar):
        raise ValueError(f"W0 must be finite and in [0, Wbar={p.Wbar}], got {W0!r}")
    return TDPAState(float(W0), ybar0, 0.0, float(W0), 0, 0, 0)


def tdpa_receive(p: TDPAParams, s: TDPAState, q: Vec3, y: Vec3) -> TDPAState:
    """Take y(k) as the set position; debit the energy the jump puts into the K spring."""
    k0, k1, k2 = p.K
    b0, b1, b2 = s.ybar
    e0, e1, e2 = q[0] - b0, q[1] - b1, q[2] - b2
    z0, z1, z2 = q[0] - y[0], q[1] - y[1], q[2] - y[2]
    dP = 0.5 * (k0 * z0 * z0 + k1 * z1 * z1 + k2 * z2 * z2) - 0.5 * (
        k0 * e0 * e0 + k1 * e1 * e1 + k2 * e2 * e2
    )
    W = s.W - dP
    if W > p.Wbar:
        W = p.Wbar
    return TDPAState(
        W,
        (y[0], y[1], y[2]),
        s.alpha,
        W if W < s.W_min else s.W_min,
        s.damped_ticks,
        s.saturated_ticks,
        s.receptions + 1,
    )


def tdpa_damp(p: TDPAParams, s: TDPAState, q_dot: Vec3, dt: float) -> tuple[TDPAState, Vec3]:
    """One tick: credit the damper's dissipation, then pay a deficit with a variable damper.
    Returns the state and the controller's force -alpha q' (zero when it does not act)."""
    v0, v1, v2 = q_dot
    b0, b1, b2 = p.B
    W = s.W + dt * (b0 * v0 * v0 + b1 * v1 * v1 + b2 * v2 * v2)
    if W > p.Wbar:
        W = p.Wbar
    v2n = v0 * v0 + v1 * v1 + v2 * v2
    alpha = 0.0
    damped, saturated = s.damped_ticks, s.saturated_ticks
    if W < 0.0 and v2n > p.v_min * p.v_min:
        alpha = -W / (dt * v2n)
        if alpha >= p.alpha_max:
            alpha = p.alpha_max
            saturated += 1
        W += dt * alpha * v2n
        damped += 1
    force = (-alpha * v0, -alpha * v1, -alpha * v2)
    W_min = W if W < s.W_min else s.W_min
    return TDPAState(W, s.ybar, alpha, W_min, damped, saturated, s.receptions), force


def tdpa_charge(s: TDPAState, shortfall_J: float) -> TDPAState:
    """Debit `shortfall_J` (> 0): energy the applied force put into the device beyond the
    coupling's and the controller's (an actuator limit that cut them)."""
    W = s.W - shortfall_J
    return TDPAState(
        W,
        s.ybar,
        s.alpha,
        W if W < s.W_min else s.W_min,
        s.damped_ticks,
        s.saturated_ticks,
        s.receptions,
    )
