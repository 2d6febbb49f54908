"""One period of the slave: filter, virtual point, tracker and simulated vehicle.

As implemented: docs/equations.md, sections 2-8.

    q(k) --(22)--> qbar --(21), (23), (24)--> p, p', p'', p''' = x_d --(18)-(20), (13)--> lambda, w
    --(1), (2)--> x, and back  y = (x' + grad phi(p)) / eta   (27)

`slave_step` is pure: the same code runs in the 1 kHz real-time slave process and in the
virtual-time co-simulation. It enforces Proposition 1's premise itself: q(k) is clamped to the
ball of radius `SlaveParams.q_max_m` (the stylus workspace for which condition (25) was
checked) before it enters the filter, so no q(k) from any peer can push the VP, and with it
the vehicle, into an obstacle; `SlaveOutput.q_clamped` tells the node to count it. The ground
bounds the virtual point from below (z <= 0 in NED): an operator who keeps pushing down after
touchdown does not bury the reference in the floor, so the vehicle can take off as soon as the
operator asks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from channel.messages import clamp_norm
from slave import smoothing_filter, virtual_point
from slave.backstepping import Command, ControllerLimits, ControllerState, initial_state
from slave.plant import DynamicPlant, MixedPlant, QuadState
from slave.potential import PotentialSum
from slave.smoothing_filter import FilterParams, FilterState
from slave.so3 import IDENTITY, Vec3
from slave.tracker import TrackerGains, tracker_step
from slave.virtual_point import VirtualPointParams, VirtualPointState, VpReference


@dataclass(frozen=True, slots=True)
class SlaveParams:
    """Everything the slave's control laws need."""

    potential: PotentialSum = field(default_factory=PotentialSum)  # obstacles, (21)
    vp: VirtualPointParams = field(default_factory=VirtualPointParams)  # eta
    filt: FilterParams = field(default_factory=FilterParams)  # b' (k' = b'^2)
    tracker: TrackerGains = field(default_factory=TrackerGains)  # (18)-(20)
    limits: ControllerLimits = field(default_factory=ControllerLimits)  # mass, thrust bounds
    plant: MixedPlant | DynamicPlant = field(default_factory=MixedPlant)  # simulated vehicle
    q_max_m: float = 0.1  # Prop. 1's q_max: |q| beyond this is clamped to it, m


@dataclass(frozen=True, slots=True)
class SlaveState:
    """The slave's integrated states."""

    filt: FilterState  # (22)
    vp: VirtualPointState  # (21)
    ctrl: ControllerState  # lambda, mhat
    vehicle: QuadState  # the simulated quadrotor


@dataclass(frozen=True, slots=True)
class SlaveOutput:
    """What one slave period produced (at its start time)."""

    ref: VpReference  # x_d = p and its derivatives
    command: Command  # thrust and rates sent to the vehicle
    y: Vec3  # haptic feedback (27), m
    q_clamped: bool = False  # q(k) lay outside the ball of radius q_max_m and was clamped


def slave_init(params: SlaveParams, start: Vec3, mass_init_kg: float) -> SlaveState:
    """At rest at `start`: VP on the vehicle, filter at zero, controller at hover."""
    ctrl = initial_state(mass_init_kg, params.limits)
    vehicle = QuadState(x=start, v=(0.0, 0.0, 0.0), R=IDENTITY, thrust_N=ctrl.thrust_N)
    return SlaveState(FilterState(), VirtualPointState(start), ctrl, vehicle)


def _floor(ref: VpReference) -> VpReference:
    p = ref.p_m
    if p[2] < 0.0 or ref.p_dot_m_s[2] < 0.0:
        return ref
    v, a, j = ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3
    return VpReference((p[0], p[1], 0.0), (v[0], v[1], 0.0), (a[0], a[1], 0.0), (j[0], j[1], 0.0))


def slave_step(
    params: SlaveParams,
    state: SlaveState,
    q_held: Vec3,
    dt: float,
    disturbance_N: Vec3 = (0.0, 0.0, 0.0),
) -> tuple[SlaveState, SlaveOutput]:
    """One period: reference, command and feedback at t; the state at t + dt."""
    q_held, clamped = clamp_norm(q_held, params.q_max_m)
    filt_next, fout = smoothing_filter.step(state.filt, q_held, dt, params.filt)
    vp_next, ref = virtual_point.step(state.vp, fout, params.potential, dt, params.vp)
    ref = _floor(ref)
    p = vp_next.p_m
    if p[2] > 0.0:
        vp_next = VirtualPointState((p[0], p[1], 0.0))
    veh = state.vehicle
    ctrl_next, cmd = tracker_step(
        params.tracker,
        params.limits,
        state.ctrl,
        dt,
        veh.x,
        veh.v,
        veh.R,
        ref.p_m,
        ref.p_dot_m_s,
        ref.p_ddot_m_s2,
        ref.p_dddot_m_s3,
    )
    # (27) with grad phi(p) = eta qbar - p' from (21): the same y without evaluating phi again.
    inv_eta = 1.0 / params.vp.eta_per_s
    qb, pd, v = fout.qbar_m, ref.p_dot_m_s, veh.v
    y = (
        (v[0] - pd[0]) * inv_eta + qb[0],
        (v[1] - pd[1]) * inv_eta + qb[1],
        (v[2] - pd[2]) * inv_eta + qb[2],
    )
    veh_next = params.plant.step(veh, cmd.thrust_N, cmd.rates, dt, disturbance_N)
    return SlaveState(filt_next, vp_next, ctrl_next, veh_next), SlaveOutput(ref, cmd, y, clamped)
