"""The leash: the command that drives the virtual point, limited by where the vehicle is.

Turns the horizontal command back toward the vehicle as the VP's lead grows, slows a VP above
its vehicle, limits the descent near the ground, and bounds the vehicle's own touchdown and
takeoff, so that the vehicle, not only its VP, keeps Proposition 1's clearance (25).
As implemented, with the measurements: docs/equations.md, section 8.1.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Self

from core.vec import Vec3, validated_replace
from slave.smoothing_filter import FilterOutput
from slave.so3 import Mat3

SLACK_M = 0.015  # |x - p| up to this: no effect, m (the tracker's error in flight is ~1 mm)
LENGTH_M = 0.04  # |x - p| from this on: the command points back to the vehicle, m
TOUCHDOWN_MPS = 0.5  # the vehicle's touchdown speed, at most, m/s
# The VP reaches the ground at this fraction of touchdown_mps, decelerating at descent_decel:
# the vehicle lags a decelerating reference a little (measured: bench/bench_vehicle_clearance.py,
# 0.34 m/s at eta 10 and at the ceiling for 0.5 m/s).
VP_TOUCHDOWN_FRACTION = 0.7
DESCENT_DECEL_MPS2 = 0.5  # the VP's deceleration toward the ground, at most, m/s^2
# The limit's blend: the vertical command eases onto v_lim over eta qbar_z in v_lim +- w, with w
# this fraction of the VP's touchdown speed, so that the VP's acceleration is continuous where
# the limit takes hold (narrow: the paper task's landings are unchanged to the last digit)
DESCENT_BAND_FRACTION = 0.1
# The touchdown guard (`touchdown_guard_N`): the vehicle's own speed is held to this fraction of
# touchdown_mps at the ground, decelerating at GUARD_DECEL_MPS2 once outside its curve (the VP's
# limit alone let a vehicle that trailed its VP through a reversal land at 0.69 m/s).
GUARD_FRACTION = 0.7
GUARD_DECEL_MPS2 = 3.0
GUARD_GAIN_PER_S = 120.0  # the guard's thrust per m/s of speed above its curve, per kg, 1/s
# The guard reads the curve at the height the vehicle will have after this lead: motors lag
# (the dynamic plant's 15 ms), and a guard read at the present height acted late (0.53 m/s)
GUARD_LEAD_S = 0.03
# Taking off (`takeoff_cap_N`, `liftoff_mass_kg`). A vehicle that starts on the ground starts
# with its motors at this fraction of the hover thrust of the least mass the tracker admits
# (below the weight of any vehicle the slave accepts)...
TAKEOFF_IDLE_FRACTION = 0.5
# ... and, asked to climb, its thrust ramps at this fraction of mhat g per second, so that it
# crosses the weight slowly and the lift-off measures the mass (a 25 % high estimate lifted the
# vehicle at once, and it overshot its VP by 0.2 m toward a sphere above)
TAKEOFF_RAMP_PER_S = 1.0
# The operator asks to take off with an upward q beyond this fraction of q_max (below it, a hand
# resting on the stylus). Until the lift-off the command is kept out of the filter, so that the
# VP leaves the ground with its vehicle (a VP that waited 40 mm up led the vehicle, once
# airborne, to overshoot it by 116 mm where a sphere's potential stopped it)
TAKEOFF_ASK_FRACTION = 0.1
# On the ground with no climb asked, the thrust is held at most at this fraction of the
# estimated weight (a touchdown's braking thrust, held, bounced the vehicle up to 70 mm)
TAKEOFF_HOLD_FRACTION = 0.98
# The lift-off's measure replaces the estimate when they differ by more than this fraction (the
# measure: within 0.2 % on the mixed plant, 1.5-3.6 % high on the dynamic one, whose motors lag
# the ramp); also how close a start in the air near obstacles must have its estimate
LIFTOFF_TOLERANCE = 0.01
# On the ground the tracker's rates are replaced by these, which level the vehicle at this rate
# (a vehicle held on the plane by a VP beyond it was tilted 31 degrees before it lifted off, was
# thrown back 27 mm, and overshot its VP by 116 mm when the tracker caught up), 1/s
LEVEL_GAIN_PER_S = 10.0
# What the vehicle may trail beyond the leash's length (the tracker's overshoot when the leash
# turns the VP back; about 110 mm was measured at eta 18.6, so the ceiling is sized for 60 mm;
# tests/test_leash.py holds it under hostile stylus sequences), m.
TRAIL_M = 0.06
# The clearance the vehicle keeps beyond the leash and its trail: a slave's eta is accepted only
# if the VP's standoff is at least length_m + TRAIL_M + CLEARANCE_MARGIN_M from every surface.
CLEARANCE_MARGIN_M = 0.02


class _LeashFields(NamedTuple):
    """Fields of `LeashParams`."""

    slack_m: float  # |x - p| below which the leash is slack, m
    length_m: float  # |x - p| at which the command away from the vehicle is gone, m
    touchdown_mps: float  # the vehicle's touchdown speed, at most, m/s
    descent_decel_mps2: float  # the VP's deceleration toward the ground, at most, m/s^2


class LeashParams(_LeashFields):
    """The leash and the ground's descent limit; validated here and by `_replace`."""

    __slots__ = ()

    def __new__(
        cls,
        slack_m: float = SLACK_M,
        length_m: float = LENGTH_M,
        touchdown_mps: float = TOUCHDOWN_MPS,
        descent_decel_mps2: float = DESCENT_DECEL_MPS2,
    ) -> Self:
        values = {
            "slack_m": slack_m,
            "length_m": length_m,
            "touchdown_mps": touchdown_mps,
            "descent_decel_mps2": descent_decel_mps2,
        }
        for name, value in values.items():
            is_number = isinstance(value, int | float) and not isinstance(value, bool)
            if not (is_number and math.isfinite(value) and value > 0.0):
                raise ValueError(f"leash {name} must be > 0 and finite, got {value!r}")
        if not slack_m < length_m:
            raise ValueError(f"leash slack_m ({slack_m:g}) must be < length_m ({length_m:g})")
        return super().__new__(
            cls,
            float(slack_m),
            float(length_m),
            float(touchdown_mps),
            float(descent_decel_mps2),
        )

    _replace = validated_replace  # a copy, validated like the constructor


class DescentCommand(NamedTuple):
    """The vertical command under the descent limit, and what its rates need."""

    command_mps: float  # V = L + g(u), the VP's downward command, m/s (0: the limit is slack)
    limit_mps: float  # L = v_lim(h), m/s
    weight: float  # g'(u): V' = g' (eta qbar_z)' + (1 - g') L'
    curvature: float  # g''(u), 1/(m/s)


NO_DESCENT = DescentCommand(0.0, 0.0, 1.0, 0.0)  # the limit slack: eta qbar_z is the command


class LeashOutput(NamedTuple):
    """The command after the leash, and how much the leash took."""

    filt: FilterOutput  # qbar_L, qbar_L', qbar_L''
    sigma: float  # horizontally, 1: slack; 0: nothing more away from the vehicle
    sigma_z: float  # vertically, 1: slack; 0: the VP waits for the vehicle below it
    descent: DescentCommand  # the descent limit at the VP's height (command 0: slack)
    back: FilterOutput  # the turned-back part of filt and its rates (zero when slack)


def descent_speeds(params: LeashParams) -> tuple[float, float]:
    """The VP's speed as it reaches the ground under the limit, v0, and the blend's half-width
    w (below v0, so the blended command stays downward), m/s."""
    v0 = VP_TOUCHDOWN_FRACTION * params.touchdown_mps
    return v0, DESCENT_BAND_FRACTION * v0


def descent_command(
    down_mps: float, h_m: float, v0_mps: float, decel_mps2: float, band_mps: float
) -> DescentCommand:
    """V for the downward command `down` = eta qbar_z at the VP's height h (module docstring).

    With L = sqrt(v0^2 + 2 a h) and u = down - L: V = down below the band (u <= -w, the limit is
    slack: command 0 is returned), V = L above it (u >= w), and V = L - (u - w)^2 / (4 w) between,
    which is C1 in down and L and never more than min(down, L) nor less than L - w > 0.
    """
    h = h_m if h_m > 0.0 else 0.0
    lim = math.sqrt(v0_mps * v0_mps + 2.0 * decel_mps2 * h)
    u = down_mps - lim
    w = band_mps
    if u <= -w:
        return DescentCommand(0.0, lim, 1.0, 0.0)
    if u >= w:
        return DescentCommand(lim, lim, 0.0, 0.0)
    e = u - w
    return DescentCommand(lim - e * e / (4.0 * w), lim, -e / (2.0 * w), -1.0 / (2.0 * w))


def _sigma(r: float, slack: float, length: float) -> float:
    if r <= slack:
        return 1.0
    if r >= length:
        return 0.0
    t = (r - slack) / (length - slack)
    return 1.0 - t * t * (3.0 - 2.0 * t)


def leash(
    params: LeashParams,
    filt: FilterOutput,
    p_m: Vec3,
    x_m: Vec3,
    eta_per_s: float,
) -> LeashOutput:
    """qbar_L and its derivatives for the VP at p and the vehicle at x (module docstring)."""
    q, qd, qa = filt.qbar_m, filt.qbar_dot_m_s, filt.qbar_ddot_m_s2
    d0, d1 = p_m[0] - x_m[0], p_m[1] - x_m[1]
    r = math.sqrt(d0 * d0 + d1 * d1)
    sigma = _sigma(r, params.slack_m, params.length_m)
    n2 = q[0] * q[0] + q[1] * q[1]
    zero = (0.0, 0.0, 0.0)
    back = FilterOutput(zero, zero, zero)
    if sigma < 1.0 and n2 > 1e-20:  # below 1e-10 m the horizontal command is nil
        # horizontally: qbar_L = sigma qbar - (1 - sigma) |qbar| u, sigma and u held
        u0, u1 = d0 / r, d1 / r
        c = 1.0 - sigma
        n = math.sqrt(n2)
        qq = q[0] * qd[0] + q[1] * qd[1]
        n1 = qq / n  # |qbar|'
        dd = qd[0] * qd[0] + qd[1] * qd[1]
        qa_q = q[0] * qa[0] + q[1] * qa[1]
        n_2 = (dd + qa_q) / n - qq * qq / (n * n2)  # |qbar|''
        back = FilterOutput(
            (-c * n * u0, -c * n * u1, 0.0),
            (-c * n1 * u0, -c * n1 * u1, 0.0),
            (-c * n_2 * u0, -c * n_2 * u1, 0.0),
        )
        q = (sigma * q[0] - c * n * u0, sigma * q[1] - c * n * u1, q[2])
        qd = (sigma * qd[0] - c * n1 * u0, sigma * qd[1] - c * n1 * u1, qd[2])
        qa = (sigma * qa[0] - c * n_2 * u0, sigma * qa[1] - c * n_2 * u1, qa[2])
    # vertically, the VP waits for a vehicle below it: qbar_L,z = sigma_z qbar_z, sigma_z held
    sigma_z = _sigma(x_m[2] - p_m[2], params.slack_m, params.length_m)
    if sigma_z < 1.0:
        q = (q[0], q[1], sigma_z * q[2])
        qd = (qd[0], qd[1], sigma_z * qd[2])
        qa = (qa[0], qa[1], sigma_z * qa[2])
    v0, band = descent_speeds(params)
    descent = descent_command(eta_per_s * q[2], -p_m[2], v0, params.descent_decel_mps2, band)
    return LeashOutput(FilterOutput(q, qd, qa), sigma, sigma_z, descent, back)


def touchdown_guard_N(
    params: LeashParams, mass_kg: float, g_mps2: float, x_z_m: float, v_z_mps: float, r_zz: float
) -> float:
    """The least thrust that keeps the vehicle's own touchdown below `touchdown_mps`, N (0: none).

    The descent limit bounds the VP's speed, not the vehicle's: a vehicle that trails its VP by
    the tracker's transient (a reversal near the ground, a hop) can reach the ground faster. On
    the vehicle's own state, w = x'_z (down) and the height it will have after the motors' lag,
    h = -x_z - GUARD_LEAD_S w, with the curve w_c(h) = sqrt((GUARD_FRACTION touchdown)^2 + 2 a h),
    a = GUARD_DECEL_MPS2: above it (e = w - w_c > 0) the thrust is at least
    mhat (g + a + GUARD_GAIN e) / R_zz. With mhat the mass, the vehicle decelerates at a or more
    and w^2 - 2 a h does not grow, so it meets the ground at GUARD_FRACTION touchdown; with
    mhat low by a fraction f, at the speed where GUARD_GAIN e makes up f (g + a): e = 0.027 m/s
    for f = 0.25. Tilted past 60 degrees (R_zz < 0.5) the guard gives up.
    """
    if x_z_m >= 0.0 or v_z_mps <= 0.0 or r_zz < 0.5:
        return 0.0
    vg = GUARD_FRACTION * params.touchdown_mps
    h = -x_z_m - GUARD_LEAD_S * v_z_mps  # the height a lagging thrust acts from
    e = v_z_mps - math.sqrt(vg * vg + 2.0 * GUARD_DECEL_MPS2 * (h if h > 0.0 else 0.0))
    if e <= 0.0:
        return 0.0
    return mass_kg * (g_mps2 + GUARD_DECEL_MPS2 + GUARD_GAIN_PER_S * e) / r_zz


def level_rates(R: Mat3, gain_per_s: float) -> tuple[float, float]:
    """Body rates (w1, w2) that turn the thrust axis b3 = R e3 back to the vertical, rad/s.

    With the world rate k (b3 x e3) = k (b3_y, -b3_x, 0), b3' = k (e3 - (b3 . e3) b3): the tilt
    decays at k (small angles) and the heading is left to w3. Used on the ground (`slave_step`),
    where the ground holds the vehicle and the tracker's tilt toward its VP would only be thrown
    sideways at the lift-off.
    """
    wx, wy = gain_per_s * R[5], -gain_per_s * R[2]
    return R[0] * wx + R[3] * wy, R[1] * wx + R[4] * wy


def takeoff_cap_N(mass_kg: float, g_mps2: float, thrust_N: float, dt_s: float) -> float:
    """lambda after a period of the takeoff ramp: lambda + TAKEOFF_RAMP mhat g dt, N."""
    return thrust_N + TAKEOFF_RAMP_PER_S * mass_kg * g_mps2 * dt_s


def liftoff_mass_kg(
    mass_kg: float,
    rest_N: float,
    lift_N: float,
    r_zz: float,
    g_mps2: float,
    bounds_kg: tuple[float, float],
) -> float:
    """The mass estimate once the vehicle has left the ground from rest, kg.

    The period before, at rest, `rest_N` did not lift it and this period's `lift_N` did:
    rest_N R_zz <= m g < lift_N R_zz, and the ramp keeps the two within TAKEOFF_RAMP mhat g dt.
    The midpoint replaces `mass_kg` if they differ by more than LIFTOFF_TOLERANCE (within it the
    measure is no better, and (11) refines the estimate in flight); it is kept in `bounds_kg`.
    """
    m = 0.5 * (rest_N + lift_N) * r_zz / g_mps2
    if abs(m - mass_kg) <= LIFTOFF_TOLERANCE * mass_kg:
        return mass_kg
    return min(max(m, bounds_kg[0]), bounds_kg[1])
