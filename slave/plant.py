"""Simulated quadrotors: the paper's "mixed" model (eqs. 1-2) and a dynamic variant.

The mixed step is exact; the dynamic plant adds a rate loop, motor lag, a thrust limit and drag,
to show that the tracker holds when its inputs lag. As implemented: docs/equations.md, section 2.
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple, Protocol, Self

from core.jit import polymorphic
from core.vec import Vec3, validated_replace
from slave.so3 import G_MPS2, IDENTITY, Mat3, expm_so3, matmul, rotate

_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class QuadState(NamedTuple):
    """State of a simulated quadrotor, NED world frame, FRD body frame.

    A plain NamedTuple (a JIT can type it), built positionally by the plants every step.
    """

    x: Vec3  # position, m
    v: Vec3  # velocity, m/s
    R: Mat3  # R_world_body, row-major (dimensionless)
    w: Vec3 = _ZERO3  # body angular velocity (dynamic plant), rad/s
    thrust_N: float = 0.0  # thrust the motors produce now (dynamic plant), N
    torque_Nm: Vec3 = _ZERO3  # body torque the motors produce now (dynamic plant), N m

    @property
    def on_ground(self) -> bool:
        """True when resting on the ground plane."""
        return self.x[2] >= 0.0


def hover_state(x: Vec3 = (0.0, 0.0, -1.0), mass_kg: float = 0.8) -> QuadState:
    """At rest, level, at x, with the motors producing the hover thrust."""
    return QuadState(x, _ZERO3, IDENTITY, _ZERO3, mass_kg * G_MPS2, _ZERO3)


class Plant(Protocol):
    """A quadrotor simulation: one step with inputs held over dt."""

    mass_kg: float

    def step(
        self,
        state: QuadState,
        thrust_N: float,
        rates: Vec3,
        dt: float,
        disturbance_N: Vec3 = (0.0, 0.0, 0.0),
    ) -> QuadState: ...

    def acceleration(
        self, state: QuadState, thrust_N: float, disturbance_N: Vec3 = (0.0, 0.0, 0.0)
    ) -> Vec3: ...


def _ground(x: Vec3, v: Vec3) -> tuple[Vec3, Vec3]:
    if x[2] < 0.0:
        return x, v
    # On or below the ground: rest on it. Only an upward (negative z) velocity survives.
    return (x[0], x[1], 0.0), (0.0, 0.0, min(v[2], 0.0))


class _MixedFields(NamedTuple):
    """Fields of `MixedPlant`."""

    mass_kg: float  # true mass, kg
    g_mps2: float  # gravity, m/s^2
    ground: bool  # the plane z = 0 is solid


class MixedPlant(_MixedFields):
    """The mixed quadrotor (eqs. 1-2), integrated exactly under zero-order hold.

    Its parameters are a NamedTuple of floats and a bool (a JIT can type them), validated here
    and by `_replace`.
    """

    __slots__ = ()

    def __new__(cls, mass_kg: float = 0.8, g_mps2: float = G_MPS2, ground: bool = True) -> Self:
        if not mass_kg > 0.0:
            raise ValueError(f"plant mass_kg must be > 0, got {mass_kg}")
        return super().__new__(cls, float(mass_kg), float(g_mps2), bool(ground))

    _replace = validated_replace  # a copy, validated like the constructor

    def acceleration(
        self, state: QuadState, thrust_N: float, disturbance_N: Vec3 = (0.0, 0.0, 0.0)
    ) -> Vec3:
        """x'' of eq. (1) for the thrust held now (free flight)."""
        R, m = state.R, self.mass_kg
        return (
            (-thrust_N * R[2] + disturbance_N[0]) / m,
            (-thrust_N * R[5] + disturbance_N[1]) / m,
            (-thrust_N * R[8] + disturbance_N[2]) / m + self.g_mps2,
        )

    def step(
        self,
        state: QuadState,
        thrust_N: float,
        rates: Vec3,
        dt: float,
        disturbance_N: Vec3 = (0.0, 0.0, 0.0),
    ) -> QuadState:
        """Exact solution of (1)-(2) over dt with thrust, rates and disturbance held."""
        w1, w2, w3 = rates
        h = dt
        n2 = w1 * w1 + w2 * w2 + w3 * w3
        th2 = n2 * h * h
        # Single and double integrals of exp(S(w) t) e3 over the step, as coefficients of
        # e3, S(w) e3 = (w2, -w1, 0) and S(w)^2 e3 = (w1 w3, w2 w3, -(w1^2 + w2^2)).
        if th2 < 1e-4:
            a1 = h * h * (0.5 - th2 / 24.0)
            b1 = h * h * h * (1.0 / 6.0 - th2 / 120.0)
            a2 = b1
            b2 = h**4 * (1.0 / 24.0 - th2 / 720.0)
        else:
            n = math.sqrt(n2)
            s, c = math.sin(n * h), math.cos(n * h)
            a1 = (1.0 - c) / n2
            b1 = (h - s / n) / n2
            a2 = b1
            b2 = (0.5 * h * h - a1) / n2
        s1 = (w2, -w1, 0.0)
        s2 = (w1 * w3, w2 * w3, -(w1 * w1 + w2 * w2))
        i1 = (a1 * s1[0] + b1 * s2[0], a1 * s1[1] + b1 * s2[1], h + a1 * s1[2] + b1 * s2[2])
        i2 = (
            a2 * s1[0] + b2 * s2[0],
            a2 * s1[1] + b2 * s2[1],
            0.5 * h * h + a2 * s1[2] + b2 * s2[2],
        )
        R = state.R
        d1 = rotate(R, i1)
        d2 = rotate(R, i2)
        m = self.mass_kg
        c = thrust_N / m
        ax = disturbance_N[0] / m
        ay = disturbance_N[1] / m
        az = disturbance_N[2] / m + self.g_mps2
        x0, v0 = state.x, state.v
        v = (v0[0] - c * d1[0] + ax * h, v0[1] - c * d1[1] + ay * h, v0[2] - c * d1[2] + az * h)
        hh = 0.5 * h * h
        x = (
            x0[0] + v0[0] * h - c * d2[0] + ax * hh,
            x0[1] + v0[1] * h - c * d2[1] + ay * hh,
            x0[2] + v0[2] * h - c * d2[2] + az * hh,
        )
        if self.ground:
            x, v = _ground(x, v)
        R_next = matmul(R, expm_so3(w1 * h, w2 * h, w3 * h))
        return QuadState(x, v, R_next, rates, thrust_N, _ZERO3)


class _DynamicFields(NamedTuple):
    """Fields of `DynamicPlant`."""

    mass_kg: float  # true mass, kg
    inertia_kgm2: Vec3  # principal moments of inertia, kg m^2
    rate_gain: float  # body-rate loop bandwidth k_rate, 1/s
    motor_tau_s: float  # motor (thrust and torque) time constant, s
    drag_Nspm: float  # linear drag coefficient c_drag, N s/m
    max_thrust_N: float  # motor saturation, N
    substeps: int  # integration sub-steps per step
    g_mps2: float  # gravity, m/s^2
    ground: bool  # the plane z = 0 is solid


class DynamicPlant(_DynamicFields):
    """Rigid body with a body-rate inner loop, first-order motor lag and linear drag.

        J w' = tau - w x J w,   tau_cmd = J k_rate (w_cmd - w) + w x J w
        T_motor' = (T_cmd - T_motor) / tau_motor   (thrust and torque alike)
        m x'' = -T R e3 + m g e3 - c_drag x' + delta,   R' = R S(w)

    integrated with `substeps` semi-implicit sub-steps per call (R by the exponential map).
    Its parameters are a NamedTuple of floats, an int, a bool and a 3-tuple (a JIT can type
    them), validated here and by `_replace`.
    """

    __slots__ = ()

    def __new__(
        cls,
        mass_kg: float = 0.8,
        inertia_kgm2: Vec3 = (0.008, 0.008, 0.015),
        rate_gain: float = 40.0,
        motor_tau_s: float = 0.015,
        drag_Nspm: float = 0.0,
        max_thrust_N: float = 40.0,
        substeps: int = 4,
        g_mps2: float = G_MPS2,
        ground: bool = True,
    ) -> Self:
        try:
            n = operator.index(substeps)  # an integer (range() needs one)
        except TypeError:
            n = 0
        checks = {
            "mass_kg": (mass_kg > 0.0, mass_kg),
            "inertia_kgm2": (all(j > 0.0 for j in inertia_kgm2), inertia_kgm2),
            "rate_gain": (rate_gain > 0.0, rate_gain),
            "motor_tau_s": (motor_tau_s > 0.0, motor_tau_s),
            "drag_Nspm": (drag_Nspm >= 0.0, drag_Nspm),
            "max_thrust_N": (max_thrust_N > 0.0, max_thrust_N),
            "substeps": (n >= 1, substeps),
        }
        for name, (ok, value) in checks.items():
            if not ok:
                raise ValueError(f"dynamic plant {name} out of range: {value}")
        Jx, Jy, Jz = inertia_kgm2
        return super().__new__(
            cls,
            float(mass_kg),
            (float(Jx), float(Jy), float(Jz)),
            float(rate_gain),
            float(motor_tau_s),
            float(drag_Nspm),
            float(max_thrust_N),
            int(n),
            float(g_mps2),
            bool(ground),
        )

    _replace = validated_replace  # a copy, validated like the constructor

    def acceleration(
        self, state: QuadState, thrust_N: float, disturbance_N: Vec3 = (0.0, 0.0, 0.0)
    ) -> Vec3:
        """x'' for the thrust the motors produce now (the command only acts through the lag)."""
        R, m, T, c = state.R, self.mass_kg, state.thrust_N, self.drag_Nspm
        v = state.v
        return (
            (-T * R[2] - c * v[0] + disturbance_N[0]) / m,
            (-T * R[5] - c * v[1] + disturbance_N[1]) / m,
            (-T * R[8] - c * v[2] + disturbance_N[2]) / m + self.g_mps2,
        )

    def step(
        self,
        state: QuadState,
        thrust_N: float,
        rates: Vec3,
        dt: float,
        disturbance_N: Vec3 = (0.0, 0.0, 0.0),
    ) -> QuadState:
        n = self.substeps
        h = dt / n
        lag = 1.0 - math.exp(-h / self.motor_tau_s)
        T_cmd = min(max(thrust_N, 0.0), self.max_thrust_N)
        Jx, Jy, Jz = self.inertia_kgm2
        k = self.rate_gain
        m, c, g = self.mass_kg, self.drag_Nspm, self.g_mps2
        x, v, R, w = state.x, state.v, state.R, state.w
        T, tq = state.thrust_N, state.torque_Nm
        for _ in range(n):
            wx, wy, wz = w
            # Gyroscopic term w x J w, cancelled by the inner loop's feed-forward.
            gx = wy * Jz * wz - wz * Jy * wy
            gy = wz * Jx * wx - wx * Jz * wz
            gz = wx * Jy * wy - wy * Jx * wx
            tq_cmd = (
                Jx * k * (rates[0] - wx) + gx,
                Jy * k * (rates[1] - wy) + gy,
                Jz * k * (rates[2] - wz) + gz,
            )
            T += (T_cmd - T) * lag
            tq = (
                tq[0] + (tq_cmd[0] - tq[0]) * lag,
                tq[1] + (tq_cmd[1] - tq[1]) * lag,
                tq[2] + (tq_cmd[2] - tq[2]) * lag,
            )
            w = (wx + h * (tq[0] - gx) / Jx, wy + h * (tq[1] - gy) / Jy, wz + h * (tq[2] - gz) / Jz)
            a = (
                (-T * R[2] - c * v[0] + disturbance_N[0]) / m,
                (-T * R[5] - c * v[1] + disturbance_N[1]) / m,
                (-T * R[8] - c * v[2] + disturbance_N[2]) / m + g,
            )
            v = (v[0] + h * a[0], v[1] + h * a[1], v[2] + h * a[2])
            x = (x[0] + h * v[0], x[1] + h * v[1], x[2] + h * v[2])
            if self.ground:
                x, v = _ground(x, v)
            R = matmul(R, expm_so3(w[0] * h, w[1] * h, w[2] * h))
        return QuadState(x, v, R, w, T, tq)


@polymorphic({MixedPlant: MixedPlant.acceleration, DynamicPlant: DynamicPlant.acceleration})
def plant_acceleration(
    plant: MixedPlant | DynamicPlant, state: QuadState, thrust_N: float, disturbance_N: Vec3
) -> Vec3:
    """`plant.acceleration(...)`, for the compiled loops (core/jit.py)."""
    return plant.acceleration(state, thrust_N, disturbance_N)


@polymorphic({MixedPlant: MixedPlant.step, DynamicPlant: DynamicPlant.step})
def plant_step(
    plant: MixedPlant | DynamicPlant,
    state: QuadState,
    thrust_N: float,
    rates: Vec3,
    dt: float,
    disturbance_N: Vec3,
) -> QuadState:
    """`plant.step(...)`: the call the compiled slave tick can make (core/jit.py)."""
    return plant.step(state, thrust_N, rates, dt, disturbance_N)


def make_plant(kind: str, mass_kg: float, drag_Nspm: float = 0.0) -> MixedPlant | DynamicPlant:
    """The plant named on the command line: `mixed` or `dynamic`."""
    if kind == "mixed":
        return MixedPlant(mass_kg=mass_kg)
    if kind == "dynamic":
        return DynamicPlant(mass_kg=mass_kg, drag_Nspm=drag_Nspm)
    raise ValueError(f"unknown plant {kind!r}: expected 'mixed' or 'dynamic'")
