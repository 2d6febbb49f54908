"""The parts of the passivity-based adaptive backstepping design shared by every controller.

The decoding (13) of nubar into thrust and body rates, the projection of the mass adaptation
(11), the yaw hold and the initial state. As implemented: docs/equations.md, section 3.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace
from slave.so3 import G_MPS2, Mat3

RATE_MAX_RAD_S = 20.0  # body rates (13) asks for, at most, rad/s (about 1150 deg/s)


class _LimitsFields(NamedTuple):
    """Fields of `ControllerLimits`."""

    mass_bounds_kg: tuple[float, float]  # projection interval of mhat, kg
    thrust_bounds_N: tuple[float, float]  # lambda stays inside, N (never 0)
    g_mps2: float  # gravity, m/s^2


class ControllerLimits(_LimitsFields):
    """Bounds every backstepping controller enforces.

    A NamedTuple of floats and float pairs (a JIT can type it), validated here and by
    `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        mass_bounds_kg: tuple[float, float] = (0.2, 2.0),
        thrust_bounds_N: tuple[float, float] = (0.5, 40.0),
        g_mps2: float = G_MPS2,
    ) -> Self:
        lo, hi = mass_bounds_kg
        if not 0.0 < lo < hi:
            raise ValueError(f"mass_bounds must satisfy 0 < lo < hi, got ({lo}, {hi})")
        tlo, thi = thrust_bounds_N
        if not 0.0 < tlo < thi:
            raise ValueError(f"thrust_bounds must satisfy 0 < lo < hi, got ({tlo}, {thi})")
        return super().__new__(cls, (float(lo), float(hi)), (float(tlo), float(thi)), float(g_mps2))

    _replace = validated_replace  # a copy, validated like the constructor


class ControllerState(NamedTuple):
    """The integrated states of a backstepping controller (plain NamedTuple, built per step)."""

    thrust_N: float  # lambda, integrated from the third row of (13), N
    mass_kg: float  # mhat, the adaptive mass estimate (11), kg


class Command(NamedTuple):
    """What a controller sends to the vehicle for the next step, plus what it estimated."""

    thrust_N: float  # lambda to hold over the step, N
    rates: Vec3  # body angular velocity (w1, w2, w3), rad/s
    accel_estimate: Vec3  # xhat'' of (15), NED, m/s^2
    mass_rate: float  # mhat', kg/s


def initial_state(mass_init_kg: float, limits: ControllerLimits) -> ControllerState:
    """Hover: `lambda = mhat g` (docs/equations.md, section 3)."""
    lo, hi = limits.mass_bounds_kg
    if not lo <= mass_init_kg <= hi:
        raise ValueError(f"mass_init {mass_init_kg} kg outside mass_bounds ({lo}, {hi})")
    m = float(mass_init_kg)
    return ControllerState(m * limits.g_mps2, m)


def project_mass_rate(mhat: float, mhat_dot: float, bounds: tuple[float, float]) -> float:
    """Projection of (11): no motion out of `[m_min, m_max]` once on its boundary."""
    if (mhat <= bounds[0] and mhat_dot < 0.0) or (mhat >= bounds[1] and mhat_dot > 0.0):
        return 0.0
    return mhat_dot


def yaw_hold_rate(R: Mat3, w1: float, w2: float) -> float:
    """w3 that makes the yaw psi decay as psi' = -psi (roll phi, pitch theta, ZYX angles)."""
    roll = math.atan2(R[7], R[8])
    pitch = -math.asin(max(-1.0, min(1.0, R[6])))
    yaw = math.atan2(R[3], R[0])
    return (-yaw * math.cos(pitch) - math.sin(roll) * w2) / math.cos(roll)


def decode(
    R: Mat3,
    nubar: Vec3,
    state: ControllerState,
    mhat_dot: float,
    alpha: float,
    dt: float,
    limits: ControllerLimits,
    yaw_hold: bool,
    accel_estimate: Vec3,
) -> tuple[ControllerState, Command]:
    """Eq. (13): rates for this step from `nubar`, then advance `lambda` and `mhat` by dt."""
    lam = state.thrust_N
    # R^T nubar
    r1 = R[0] * nubar[0] + R[3] * nubar[1] + R[6] * nubar[2]
    r2 = R[1] * nubar[0] + R[4] * nubar[1] + R[7] * nubar[2]
    r3 = R[2] * nubar[0] + R[5] * nubar[1] + R[8] * nubar[2]
    # (13), the body rates held within what a vehicle's rate loop takes: where the tracker
    # diverges (a red team's stylus turned a vehicle over), w grew without bound and the
    # rotation's exponential failed on an infinite angle
    w1 = min(max(-r2 / lam, -RATE_MAX_RAD_S), RATE_MAX_RAD_S)
    w2 = min(max(r1 / lam, -RATE_MAX_RAD_S), RATE_MAX_RAD_S)
    w3 = yaw_hold_rate(R, w1, w2) if yaw_hold else 0.0
    tlo, thi = limits.thrust_bounds_N
    lam_next = min(max(lam + dt * (r3 - alpha * lam), tlo), thi)
    mlo, mhi = limits.mass_bounds_kg
    mhat_next = min(max(state.mass_kg + dt * mhat_dot, mlo), mhi)
    command = Command(lam, (w1, w2, w3), accel_estimate, mhat_dot)
    return ControllerState(lam_next, mhat_next), command
