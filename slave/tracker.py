"""Adaptive backstepping trajectory tracking (paper Sec. 3.2, eqs. (18)-(20), (10), (11), (15)).

`tracker_step` (numpy front: `BacksteppingTracker`) computes nubar of (19)-(20), decoded by
(13) in `slave.backstepping`. As implemented, with the printed paper's typos corrected:
docs/equations.md, section 3.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Self

import numpy as np

from core.vec import Vec3, validated_replace
from slave.backstepping import (
    Command,
    ControllerLimits,
    ControllerState,
    decode,
    initial_state,
    project_mass_rate,
)
from slave.so3 import Mat3, as_mat3, as_vec3


class _TrackerFields(NamedTuple):
    """Fields of `TrackerGains`."""

    b: float  # damping on e', N s/m
    k: float  # stiffness on e, N/m
    alpha: float  # backstepping gain of (10), 1/s
    gamma1: float  # backstepping coupling gain of (10), N/m (nu_e' = -gamma1 y1 - ...)
    gamma2: float  # adaptation gain of (11), kg s^2/m^2 (mhat' = gamma2 y1^T (g e3 - x_d''))
    eps: float  # cross term of y1 = e' + eps e, 1/s; needs 0 < eps < b / m_max
    adapt: bool  # integrate mhat by (11); off: mhat stays at its initial value
    yaw_hold: bool  # w3 holds the heading at 0; off: w3 = 0


class TrackerGains(_TrackerFields):
    """Gains of (18)-(20); defaults in docs/equations.md section 3, results in README.md.

    A NamedTuple of floats and bools (a JIT can type it), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        b: float = 3.2,
        k: float = 6.0,
        alpha: float = 6.0,
        gamma1: float = 10.0,
        gamma2: float = 0.05,
        eps: float = 1.0,
        adapt: bool = True,
        yaw_hold: bool = True,
    ) -> Self:
        gains = {"b": b, "k": k, "alpha": alpha, "gamma1": gamma1, "gamma2": gamma2, "eps": eps}
        for name, value in gains.items():
            if not value > 0.0:
                raise ValueError(f"tracker gain {name} must be > 0, got {value}")
        return super().__new__(
            cls,
            float(b),
            float(k),
            float(alpha),
            float(gamma1),
            float(gamma2),
            float(eps),
            bool(adapt),
            bool(yaw_hold),
        )

    _replace = validated_replace  # a copy, validated like the constructor


def tracker_step(
    gains: TrackerGains,
    limits: ControllerLimits,
    state: ControllerState,
    dt: float,
    x: Vec3,
    v: Vec3,
    R: Mat3,
    xd: Vec3,
    xd1: Vec3,
    xd2: Vec3,
    xd3: Vec3,
    contact: bool = False,
) -> tuple[ControllerState, Command]:
    """One control period: the command for [t, t + dt) and the controller state at t + dt.

    `contact`: the vehicle rests on the ground, whose support force is not in (1): a hard landing
    (the ground stops the vehicle, the reference descends on) reads as a light vehicle, a hop
    (the vehicle held while its reference rises) as a heavy one, so (11) is held in contact and
    adapts again once airborne (docs/equations.md, section 3)."""
    b, k, alpha, g1, eps = gains.b, gains.k, gains.alpha, gains.gamma1, gains.eps
    g = limits.g_mps2
    lam, mhat = state.thrust_N, state.mass_kg

    ex, ey, ez = x[0] - xd[0], x[1] - xd[1], x[2] - xd[2]
    dx, dy, dz = v[0] - xd1[0], v[1] - xd1[1], v[2] - xd1[2]
    y1x, y1y, y1z = dx + eps * ex, dy + eps * ey, dz + eps * ez
    # g e3 - x_d''
    gx, gy, gz = -xd2[0], -xd2[1], g - xd2[2]

    if gains.adapt:
        mdot = gains.gamma2 * (y1x * gx + y1y * gy + y1z * gz)
        if contact:  # (1) does not hold while the ground carries the vehicle
            mdot = 0.0
        mdot = project_mass_rate(mhat, mdot, limits.mass_bounds_kg)
    else:
        mdot = 0.0

    c = lam / mhat
    ax, ay, az = -c * R[2], -c * R[5], -c * R[8] + g  # xhat'' (15)

    nux = mhat * xd2[0] - b * dx - k * ex
    nuy = mhat * xd2[1] - b * dy - k * ey
    nuz = mhat * xd2[2] - b * dz - k * ez
    nubar = (
        -mhat * xd3[0] + b * (ax - xd2[0]) + k * dx + mdot * gx - alpha * nux + g1 * y1x,
        -mhat * xd3[1] + b * (ay - xd2[1]) + k * dy + mdot * gy - alpha * nuy + g1 * y1y,
        -mhat * xd3[2]
        + b * (az - xd2[2])
        + k * dz
        + mdot * gz
        - alpha * (nuz - mhat * g)
        + g1 * y1z,
    )
    return decode(
        R, nubar, state, mdot, alpha, dt, limits, gains.yaw_hold, accel_estimate=(ax, ay, az)
    )


@dataclass
class BacksteppingTracker:
    """Stateful front of `tracker_step` for numpy users (NED, FRD, SI).

    trk = BacksteppingTracker(mass_init=0.55)
    thrust_N, body_rates = trk.update(dt, x, v, R, xd, xd1, xd2, xd3)
    trk.mass_estimate
    """

    mass_init: float = 0.55  # initial mass estimate, kg
    mass_bounds: tuple[float, float] = (0.2, 2.0)  # projection interval of mhat, kg
    gains: TrackerGains = field(default_factory=TrackerGains)  # gains of (18)-(20)
    thrust_bounds: tuple[float, float] = (0.5, 40.0)  # lambda's clamp, N
    limits: ControllerLimits = field(init=False)
    state: ControllerState = field(init=False)
    last: Command | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        m_lo, m_hi = self.mass_bounds
        t_lo, t_hi = self.thrust_bounds
        self.limits = ControllerLimits(mass_bounds_kg=(m_lo, m_hi), thrust_bounds_N=(t_lo, t_hi))
        if not self.gains.eps < self.gains.b / self.limits.mass_bounds_kg[1]:
            raise ValueError(
                f"tracker gain eps={self.gains.eps} must be < b / m_max = "
                f"{self.gains.b / self.limits.mass_bounds_kg[1]:.3g} (Sec. 3.2)"
            )
        self.state = initial_state(self.mass_init, self.limits)

    @property
    def mass_estimate(self) -> float:
        """mhat, kg."""
        return self.state.mass_kg

    @property
    def thrust(self) -> float:
        """lambda the tracker will command next, N."""
        return self.state.thrust_N

    def update(
        self,
        dt: float,
        x: Sequence[float] | np.ndarray,
        v: Sequence[float] | np.ndarray,
        R: Sequence[float] | np.ndarray,
        xd: Sequence[float] | np.ndarray,
        xd1: Sequence[float] | np.ndarray,
        xd2: Sequence[float] | np.ndarray,
        xd3: Sequence[float] | np.ndarray,
    ) -> tuple[float, np.ndarray]:
        """Thrust (N) and body rates (3,) rad/s to hold over the next dt seconds."""
        self.state, self.last = tracker_step(
            self.gains,
            self.limits,
            self.state,
            dt,
            as_vec3(x),
            as_vec3(v),
            as_mat3(R),
            as_vec3(xd),
            as_vec3(xd1),
            as_vec3(xd2),
            as_vec3(xd3),
        )
        return self.last.thrust_N, np.array(self.last.rates)
