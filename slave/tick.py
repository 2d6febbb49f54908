"""One slave tick: failsafe, filter, virtual point, tracker, simulated vehicle, monitors.

    q(k) --(22)--> qbar --(21), (23), (24)--> p, p', p'', p''' = x_d --(18)-(20), (13)--> lambda, w
    --(1), (2)--> x, and back  y = (x' + grad phi(p)) / eta   (27)

`slave_tick` is the only slave period, for every caller and any number of vehicles (one is a
group of one, `group_step`); q(k) is clamped to q_max (Proposition 1's premise). As
implemented: docs/equations.md, sections 2-8, 12 and 14.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from core.jit import repeated, replaced
from core.modes import Failsafe
from core.rates import ticks_per
from core.vec import Vec3, clamp_norm
from slave.backstepping import (
    Command,
    ControllerLimits,
    ControllerState,
    initial_state,
    yaw_hold_rate,
)
from slave.group import GroupParams, check_avoidance, formation_error_m, least_pair_distance_m
from slave.leash import (
    CLEARANCE_MARGIN_M,
    LEVEL_GAIN_PER_S,
    TAKEOFF_ASK_FRACTION,
    TAKEOFF_HOLD_FRACTION,
    TAKEOFF_IDLE_FRACTION,
    TRAIL_M,
    LeashOutput,
    LeashParams,
    leash,
    level_rates,
    liftoff_mass_kg,
    takeoff_cap_N,
    touchdown_guard_N,
)
from slave.plant import DynamicPlant, MixedPlant, QuadState, plant_step
from slave.potential import PotentialSum, check_proposition1, eta_limit, potential_clearance
from slave.smoothing_filter import FilterParams, FilterState
from slave.smoothing_filter import step as filter_step
from slave.so3 import IDENTITY
from slave.tracker import TrackerGains, tracker_step
from slave.virtual_point import (
    VirtualPointParams,
    VirtualPointState,
    VpReference,
    group_derivatives,
    taylor_step,
)

HOVER_AFTER_S = 1.5  # no fresh q(k) for this long: hover, s (default)
LAND_AFTER_S = 6.0  # no fresh q(k) for this long: land, s (default)
LAND_SPEED_MPS = 0.3  # the failsafe's descent, m/s (default)
LAND_Q_FRACTION = 0.9  # the descent's q is at most this fraction of q_max
MAX_FAILSAFE_S = 3600.0  # longest failsafe delay one may set, s
ETA_MIN_PER_S = 0.5  # least eta, for a scenario and for a live change, 1/s
ETA_MAX_PER_S = 50.0  # most eta (the VP at eta q_max m/s), also without obstacles, 1/s
MAX_FILTER_B_DT = 0.05  # the filter's b' dt at most: its double pole well inside the period
MIN_RATE_HZ = 1.0  # slowest slave loop, Hz
# The failsafe's states as plain ints (the tick is compiled: core/jit.py).
_NOMINAL, _HOVER, _LAND = int(Failsafe.NOMINAL), int(Failsafe.HOVER), int(Failsafe.LAND)
LONE = GroupParams()  # a group of one vehicle: no avoidance, no formation

Plant = MixedPlant | DynamicPlant


class SlaveParams(NamedTuple):
    """Everything the slave's control laws need."""

    potential: PotentialSum = PotentialSum()  # obstacles, (21)
    vp: VirtualPointParams = VirtualPointParams()  # eta
    filt: FilterParams = FilterParams()  # b' (k' = b'^2)
    tracker: TrackerGains = TrackerGains()  # (18)-(20)
    limits: ControllerLimits = ControllerLimits()  # mass, thrust bounds
    plant: MixedPlant | DynamicPlant = MixedPlant()  # simulated vehicle
    q_max_m: float = 0.1  # Prop. 1's q_max: |q| beyond this is clamped to it, m
    leash: LeashParams = LeashParams()  # the VP's lead on the vehicle, the descent's limit


class SlaveState(NamedTuple):
    """The slave's integrated states."""

    filt: FilterState  # (22)
    vp: VirtualPointState  # (21)
    ctrl: ControllerState  # lambda, mhat
    vehicle: QuadState  # the simulated quadrotor
    rest_N: float = 0.0  # the thrust the last period applied at rest on the ground (0: none), N


class SlaveOutput(NamedTuple):
    """What one slave period produced (at its start time)."""

    ref: VpReference  # x_d = p and its derivatives
    command: Command  # thrust and rates sent to the vehicle
    y: Vec3  # haptic feedback (27), m
    q_clamped: bool  # q(k) lay outside the ball of radius q_max_m and was clamped


def check_slave_params(p: SlaveParams, dt_s: float, vehicles: int = 1, who: str = "") -> None:
    """ValueError (one line, after `who`) unless the laws' conditions hold: eta in [ETA_MIN,
    ETA_MAX], Proposition 1's (25) for q_max (for a group, with its whole command, N eta q_max:
    docs/equations.md 14), the tracker's 0 < eps < b / m_max (Sec. 3), the vehicle's mass
    within the tracker's projection bounds, and the filter's pole well inside the period
    (b' dt <= MAX_FILTER_B_DT)."""
    try:
        _check_laws(p, dt_s, vehicles)
    except ValueError as exc:
        raise ValueError(f"{who}{exc}") from None


def _check_laws(p: SlaveParams, dt_s: float, vehicles: int) -> None:
    eta = p.vp.eta_per_s
    if not ETA_MIN_PER_S <= eta <= ETA_MAX_PER_S:
        raise ValueError(f"eta = {eta:g} 1/s is outside [{ETA_MIN_PER_S:g}, {ETA_MAX_PER_S:g}]")
    lo, hi = p.limits.mass_bounds_kg
    if not lo <= p.plant.mass_kg <= hi:
        raise ValueError(
            f"the vehicle's mass {p.plant.mass_kg:g} kg is outside the tracker's mass bounds "
            f"[{lo:g}, {hi:g}] kg"
        )
    if p.filt.b_prime_per_s * dt_s > MAX_FILTER_B_DT:
        raise ValueError(
            f"the filter's b' = {p.filt.b_prime_per_s:g} 1/s is too fast for a "
            f"{1.0 / dt_s:g} Hz slave (at most {MAX_FILTER_B_DT / dt_s:g} 1/s)"
        )
    if not (math.isfinite(p.q_max_m) and p.q_max_m > 0.0):
        raise ValueError(f"q_max_m must be finite and > 0, got {p.q_max_m!r}")
    cap = vehicle_eta_cap(p)
    if eta > cap * (1.0 + 1e-12):
        raise ValueError(
            f"eta = {eta:g} 1/s drives the virtual point at {eta * p.q_max_m:.3g} m/s toward "
            f"obstacles stiff enough to stop it faster than the vehicle's trail was measured "
            f"for (at most {VP_SPEED_MAX_MPS:g} m/s, {VP_SPEED_MAX_LAGGING_MPS:g} m/s with the "
            f"dynamic plant, and {VP_STOP_MAX_MPS2:g} m/s^2): at most "
            f"{cap:.4g} 1/s here"
        )
    push_q = vehicles * p.q_max_m  # the command that may press one VP into an obstacle
    standoff = check_proposition1(p.potential, eta, push_q)
    reserve = vehicle_reserve_m(p)
    if standoff < reserve - 1e-9:
        top = eta_limit(p.potential, push_q, reserve)
        fix = (
            f"at most {top:.4g} 1/s here"
            if top > 0.0
            else "no eta does here: move the obstacles apart (their pushes add)"
        )
        raise ValueError(
            f"eta = {eta:g} 1/s puts the virtual point's standoff {1e3 * standoff:.1f} mm from "
            f"an obstacle, within the vehicle's leash and margin ({1e3 * reserve:.0f} mm): {fix}"
        )
    g, m_max = p.tracker, p.limits.mass_bounds_kg[1]
    if not 0.0 < g.eps < g.b / m_max:
        raise ValueError(f"tracker gain eps={g.eps} must be < b / m_max = {g.b / m_max:.4g}")


def vehicle_reserve_m(p: SlaveParams) -> float:
    """How far outside every surface the VP's standoff must lie: the leash's length and the
    tracker's trail beyond it, by which the vehicle may be closer than its VP, and the clearance
    the vehicle keeps beyond both, m (docs/equations.md section 8.1)."""
    return p.leash.length_m + TRAIL_M + CLEARANCE_MARGIN_M


# Where an obstacle is, the vehicle's trail (TRAIL_M) holds only as far as it was measured
# (tests/test_leash.py, bench/bench_vehicle_clearance.py): the VP at most this fast, and stopped
# by the potential at most this hard (3 (eta q_max)^2 / (d0 - d*) with d* the standoff: 19.3 at
# the paper's column and the eta ceiling; a column of c = 1000 at eta = 50 stopped the VP at
# 700 m/s^2 and the vehicle flew on through it).
VP_SPEED_MAX_MPS = 1.25
VP_STOP_MAX_MPS2 = 20.0
# A plant whose motors and rate loop lag (the dynamic plant) follows a slower VP only: at 1.22 m/s
# a red team's full-reach stylus reversals at 4-6 Hz made it sink 0.4 m below its VP (the mass
# estimate rose to 1.5 kg) and turned it over when the stylus then went down (R33 -0.95); at
# 1.0 m/s it stayed upright (R33 >= 0.68 at 3-8 Hz)
VP_SPEED_MAX_LAGGING_MPS = 1.0


def vehicle_eta_cap(p: SlaveParams) -> float:
    """The largest eta at which the vehicle is known to follow its VP: eta q_max at most
    VP_SPEED_MAX_MPS (also in free space: at 5 m/s a red team's stylus reversals turned the
    vehicle over; VP_SPEED_MAX_LAGGING_MPS for a plant whose motors lag), and for every
    obstacle 3 (eta q_max)^(5/3) c^(1/3), the VP's deceleration where (25) stops it, at most
    VP_STOP_MAX_MPS2."""
    speed = VP_SPEED_MAX_LAGGING_MPS if isinstance(p.plant, DynamicPlant) else VP_SPEED_MAX_MPS
    obstacles = p.potential.obstacles
    if not obstacles:
        return speed / p.q_max_m
    c = max(ob.gain for ob in obstacles)
    stop = (VP_STOP_MAX_MPS2 / (3.0 * math.cbrt(c))) ** 0.6
    return min(speed, stop) / p.q_max_m


def eta_ceiling(p: SlaveParams, vehicles: int = 1) -> float:
    """The largest eta these laws accept (a live change): (25) with its margin (for a group,
    its whole command), the VP's standoff outside the vehicle's reserve, the speed and stop the
    vehicle's trail was measured at (`vehicle_eta_cap`), and ETA_MAX_PER_S."""
    reserve = eta_limit(p.potential, vehicles * p.q_max_m, vehicle_reserve_m(p))
    return min(ETA_MAX_PER_S, reserve, vehicle_eta_cap(p))


def slave_init(params: SlaveParams, start: Vec3, mass_init_kg: float) -> SlaveState:
    """At rest at `start`: VP on the vehicle, filter at zero, controller at hover (on the
    ground, its motors at TAKEOFF_IDLE_FRACTION of it: slave.leash, taking off)."""
    ctrl = initial_state(mass_init_kg, params.limits)
    if start[2] >= 0.0 and params.plant.ground:
        lim = params.limits
        idle = TAKEOFF_IDLE_FRACTION * lim.mass_bounds_kg[0] * lim.g_mps2
        ctrl = ControllerState(max(idle, lim.thrust_bounds_N[0]), ctrl.mass_kg)
    vehicle = QuadState(x=start, v=(0.0, 0.0, 0.0), R=IDENTITY, thrust_N=ctrl.thrust_N)
    return SlaveState(FilterState(), VirtualPointState(start), ctrl, vehicle, 0.0)


def _floor(ref: VpReference) -> VpReference:
    p = ref.p_m
    if p[2] < 0.0 or ref.p_dot_m_s[2] < 0.0:
        return ref
    v, a, j = ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3
    return VpReference((p[0], p[1], 0.0), (v[0], v[1], 0.0), (a[0], a[1], 0.0), (j[0], j[1], 0.0))


def _without(rate: Vec3, eta: float, back: Vec3) -> Vec3:
    """rate - eta back: a rate of the VP without the leash's turned-back part, as the tracker
    gets it (docs/equations.md section 8.1, the tracker's reference). The tracker follows its
    reference's rates whatever its error: told of the VP's turn back toward it, it copied that
    motion instead of closing the lead, and hops walked the vehicle 300 mm into a column."""
    return (rate[0] - eta * back[0], rate[1] - eta * back[1], rate[2] - eta * back[2])


class _Led(NamedTuple):
    """One vehicle's period up to its VP: the filter, the leash and what they decided."""

    filt_next: FilterState  # the filter at t + dt
    led: LeashOutput  # the command after the leash, at t
    grounded: bool  # the vehicle rests on the ground
    climb: bool  # the operator asks it to climb
    clamped: bool  # q(k) lay outside the ball of radius q_max_m


def _lead(params: SlaveParams, plant: Plant, state: SlaveState, q_held: Vec3, dt: float) -> _Led:
    """The filter and the leash of one vehicle, as far as its VP."""
    q_held, clamped = clamp_norm(q_held, params.q_max_m)
    veh = state.vehicle
    grounded = veh.x[2] >= 0.0 and plant.ground
    climb = grounded and q_held[2] < -TAKEOFF_ASK_FRACTION * params.q_max_m
    # on the ground the VP waits for its vehicle: the filter is at rest and the command enters
    # it at the lift-off (on touchdown the filter's momentum carried the VP 20-25 mm past a
    # vehicle the ground had stopped, a lead the tracker's eps takes seconds to close)
    q_in, filt = q_held, state.filt
    if grounded:
        q_in, filt = (0.0, 0.0, 0.0), FilterState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    filt_next, fout = filter_step(filt, q_in, dt, params.filt)
    led = leash(params.leash, fout, state.vp.p_m, veh.x, params.vp.eta_per_s)
    return _Led(filt_next, led, grounded, climb, clamped)


def _follow(
    params: SlaveParams,
    plant: Plant,
    state: SlaveState,
    lead: _Led,
    ref: VpReference,
    dt: float,
    disturbance_N: Vec3,
) -> tuple[SlaveState, SlaveOutput]:
    """One vehicle's period from its VP's reference at t: feedback, tracker, vehicle."""
    led, grounded, climb = lead.led, lead.grounded, lead.climb
    veh = state.vehicle
    eta = params.vp.eta_per_s
    # (27) with grad Phi = eta qbar - p' from (21), p' before the ground bound: the same y
    # as `virtual_point.haptic_feedback` without evaluating phi again.
    inv_eta = 1.0 / eta
    qb, pd, v = led.filt.qbar_m, ref.p_dot_m_s, veh.v
    if led.descent.command_mps > 0.0:  # the vertical command is the descent limit
        qb = (qb[0], qb[1], led.descent.command_mps * inv_eta)
    y = (
        (v[0] - pd[0]) * inv_eta + qb[0],
        (v[1] - pd[1]) * inv_eta + qb[1],
        (v[2] - pd[2]) * inv_eta + qb[2],
    )
    vp_next = taylor_step(ref, dt)
    ref = _floor(ref)
    p = vp_next.p_m
    if p[2] > 0.0:
        vp_next = VirtualPointState((p[0], p[1], 0.0))
    guard = touchdown_guard_N(
        params.leash, state.ctrl.mass_kg, params.limits.g_mps2, veh.x[2], veh.v[2], veh.R[8]
    )
    xd1, xd2, xd3 = ref.p_dot_m_s, ref.p_ddot_m_s2, ref.p_dddot_m_s3
    if led.sigma < 1.0:  # the leash turns the VP back (slack in flight: nothing to take off)
        xd1 = _without(xd1, eta, led.back.qbar_m)
        xd2 = _without(xd2, eta, led.back.qbar_dot_m_s)
        xd3 = _without(xd3, eta, led.back.qbar_ddot_m_s2)
    ctrl_next, cmd = tracker_step(
        params.tracker,
        params.limits,
        state.ctrl,
        dt,
        veh.x,
        veh.v,
        veh.R,
        ref.p_m,  # the VP; its rates without the leash's turn back (_without)
        xd1,
        xd2,
        xd3,
        # (11) is held on the ground plane (QuadState.on_ground) and while the guard may lift
        veh.x[2] >= 0.0 or guard > 0.0,
    )
    if cmd.thrust_N < guard:  # the vehicle's own touchdown (slave.leash.touchdown_guard_N)
        cmd = Command(guard, cmd.rates, cmd.accel_estimate, cmd.mass_rate)
        if ctrl_next.thrust_N < guard:
            ctrl_next = ControllerState(guard, ctrl_next.mass_kg)
    if grounded:  # taking off: lambda ramps, so that the lift-off measures the mass
        ctrl_next, cmd = _grounded(params, state, ctrl_next, cmd, climb, dt)
    veh_next = plant_step(plant, veh, cmd.thrust_N, cmd.rates, dt, disturbance_N)
    rest = 0.0
    if grounded:
        if veh_next.x[2] >= 0.0:
            rest = cmd.thrust_N
        elif state.rest_N > 0.0:  # lifted from rest: the weight lies between the two thrusts
            mass = liftoff_mass_kg(
                ctrl_next.mass_kg,
                state.rest_N,
                cmd.thrust_N,
                veh.R[8],
                params.limits.g_mps2,
                params.limits.mass_bounds_kg,
            )
            ctrl_next = ControllerState(ctrl_next.thrust_N, mass)
    laws = SlaveState(lead.filt_next, vp_next, ctrl_next, veh_next, rest)
    return laws, SlaveOutput(ref, cmd, y, lead.clamped)


def _grounded(
    params: SlaveParams,
    state: SlaveState,
    ctrl_next: ControllerState,
    cmd: Command,
    climb: bool,
    dt: float,
) -> tuple[ControllerState, Command]:
    """A vehicle on the ground: lambda ramps while the operator asks it to climb (so that the
    lift-off measures the mass), else is held below the estimated weight; held level."""
    veh = state.vehicle
    lam = state.ctrl.thrust_N
    if climb:  # whatever the tracker asks (its VP waits on the ground)
        lam = takeoff_cap_N(state.ctrl.mass_kg, params.limits.g_mps2, lam, dt)
        lam = min(lam, params.limits.thrust_bounds_N[1])
    elif state.rest_N == 0.0:  # just down: below the estimated weight (a touchdown's
        # braking thrust, held, bounced the vehicle up to 70 mm); then held (the ramp's
        # progress is kept between climb asks)
        rest_cap = TAKEOFF_HOLD_FRACTION * state.ctrl.mass_kg * params.limits.g_mps2 * veh.R[8]
        if lam > rest_cap:
            lam = max(rest_cap, params.limits.thrust_bounds_N[0])
            cmd = Command(lam, cmd.rates, cmd.accel_estimate, cmd.mass_rate)
    ctrl_next = ControllerState(lam, ctrl_next.mass_kg)
    # held level on the ground (slave.leash.level_rates): the tracker tilted a vehicle the
    # ground held toward a VP beyond it, and the lift-off threw it sideways
    w1, w2 = level_rates(veh.R, LEVEL_GAIN_PER_S)
    w3 = yaw_hold_rate(veh.R, w1, w2) if params.tracker.yaw_hold else 0.0
    return ctrl_next, Command(cmd.thrust_N, (w1, w2, w3), cmd.accel_estimate, cmd.mass_rate)


def group_step(
    params: SlaveParams,
    group: GroupParams,
    plants: tuple[Plant, ...],
    states: tuple[SlaveState, ...],
    q_held: Vec3,
    dt: float,
    disturbance_N: Vec3 = (0.0, 0.0, 0.0),
) -> tuple[tuple[SlaveState, ...], tuple[SlaveOutput, ...]]:
    """The laws' period for every vehicle of a group (docs/equations.md 14): each vehicle's
    filter and leash, the VPs' (21), (23), (24) together (the group's potential couples them),
    then each vehicle's feedback, tracker and plant. A group of one is `slave_step`."""
    leads = repeated(_lead(params, plants[0], states[0], q_held, dt), states)
    for i in range(1, len(states)):
        leads = replaced(leads, i, _lead(params, plants[i], states[i], q_held, dt))
    ps = repeated(states[0].vp.p_m, states)
    filts = repeated(leads[0].led.filt, states)
    descents = repeated(leads[0].led.descent, states)
    for i in range(1, len(states)):
        ps = replaced(ps, i, states[i].vp.p_m)
        filts = replaced(filts, i, leads[i].led.filt)
        descents = replaced(descents, i, leads[i].led.descent)
    decel = params.leash.descent_decel_mps2
    refs = group_derivatives(ps, filts, params.potential, group, params.vp, descents, decel)
    first, out = _follow(params, plants[0], states[0], leads[0], refs[0], dt, disturbance_N)
    nexts, outs = repeated(first, states), repeated(out, states)
    for i in range(1, len(states)):
        s, o = _follow(params, plants[i], states[i], leads[i], refs[i], dt, disturbance_N)
        nexts, outs = replaced(nexts, i, s), replaced(outs, i, o)
    return nexts, outs


def slave_step(
    params: SlaveParams,
    state: SlaveState,
    q_held: Vec3,
    dt: float,
    disturbance_N: Vec3 = (0.0, 0.0, 0.0),
) -> tuple[SlaveState, SlaveOutput]:
    """The laws' period of one vehicle: reference, command and feedback at t; the state at
    t + dt (`group_step` for a group of one)."""
    states, outs = group_step(params, LONE, (params.plant,), (state,), q_held, dt, disturbance_N)
    return states[0], outs[0]


class SlaveTickParams(NamedTuple):
    """Everything `slave_tick` reads; build it with `slave_tick_params`."""

    laws: SlaveParams
    dt_s: float  # slave period, s
    y_every: int  # ticks per y(k) sent
    state_every: int  # ticks per vehicle state for the UI (0: never)
    hover_after_s: float  # no fresh q(k) for this long: hover, s
    land_after_s: float  # no fresh q(k) for this long: land, s
    land_speed_mps: float  # failsafe descent speed, m/s (slower if eta q_max is less)
    land_q_m: float  # derived: the q of the descent, land_speed / eta capped below q_max, m
    has_obstacles: bool  # whether to evaluate the clearance monitor
    group: GroupParams = LONE  # the group's avoidance and formation (one vehicle: none)
    plants: tuple[Plant, ...] = ()  # each vehicle's plant (set by slave_tick_params)


def slave_tick_params(
    laws: SlaveParams,
    *,
    rate_hz: float,
    y_send_hz: float,
    state_hz: float = 0.0,
    hover_after_s: float = HOVER_AFTER_S,
    land_after_s: float = LAND_AFTER_S,
    land_speed_mps: float = LAND_SPEED_MPS,
    group: GroupParams = LONE,
    masses_kg: tuple[float, ...] = (),
) -> SlaveTickParams:
    """The tick's parameters; ValueError (one line) if the laws, the rates, the failsafe or the
    group are bad. `state_hz` = 0: no vehicle state for a UI (virtual time). A group's vehicles
    are `laws.plant` with each its mass from `masses_kg` (default: the plant's)."""
    if not (math.isfinite(rate_hz) and MIN_RATE_HZ <= rate_hz):
        raise ValueError(f"slave rate must be a finite number >= {MIN_RATE_HZ:g} Hz")
    dt = 1.0 / rate_hz
    plants = _checked_group(laws, dt, group, masses_kg)
    if not (math.isfinite(land_speed_mps) and land_speed_mps > 0.0):
        raise ValueError(f"land_speed_mps must be finite and > 0, got {land_speed_mps!r}")
    p = SlaveTickParams(
        laws=laws,
        dt_s=dt,
        y_every=ticks_per(y_send_hz, rate_hz, "y_send_hz"),
        # The UI's rate need not divide the loop's: the nearest whole number of ticks.
        state_every=max(1, round(rate_hz / state_hz)) if state_hz > 0.0 else 0,
        hover_after_s=HOVER_AFTER_S,
        land_after_s=LAND_AFTER_S,
        land_speed_mps=float(land_speed_mps),
        land_q_m=_land_q(laws, land_speed_mps),
        has_obstacles=bool(laws.potential.obstacles),
        group=group,
        plants=plants,
    )
    return with_failsafe(p, hover_after_s, land_after_s)


def _checked_group(
    laws: SlaveParams, dt: float, group: GroupParams, masses_kg: tuple[float, ...]
) -> tuple[Plant, ...]:
    """Each vehicle's plant (`laws.plant` with its mass), its laws checked, and the avoidance
    condition (docs/equations.md 14) for the group; ValueError naming the vehicle or pair."""
    n = group.size
    masses = masses_kg or (laws.plant.mass_kg,) * n
    if len(masses) != n:
        raise ValueError(f"{len(masses)} vehicle masses for a group of {n}")
    plants = tuple(
        laws.plant if m == laws.plant.mass_kg else laws.plant._replace(mass_kg=m) for m in masses
    )
    for k, plant in enumerate(plants):
        who = f"vehicle {k + 1}: " if n > 1 else ""
        check_slave_params(laws if plant is laws.plant else laws._replace(plant=plant), dt, n, who)
    if n > 1:
        lag = vehicle_reserve_m(laws) - CLEARANCE_MARGIN_M  # how far a vehicle may be off its VP
        check_avoidance(group, laws.vp.eta_per_s, laws.q_max_m, lag, group.separation_m)
    return plants


def _land_q(laws: SlaveParams, land_speed_mps: float) -> float:
    """The q that makes the VP descend at land_speed_mps: land_speed / eta, but no more than
    90 % of q_max (the clamp in slave_step), so with a small eta the landing is slower."""
    return min(land_speed_mps / laws.vp.eta_per_s, LAND_Q_FRACTION * laws.q_max_m)


def with_failsafe(p: SlaveTickParams, hover_after_s: float, land_after_s: float) -> SlaveTickParams:
    """The same tick with other failsafe delays; ValueError unless 0 < hover < land <= 1 h."""
    if not 0.0 < hover_after_s < land_after_s <= MAX_FAILSAFE_S:
        raise ValueError(
            f"the failsafe needs 0 < hover after ({hover_after_s:g} s) < land after "
            f"({land_after_s:g} s) <= {MAX_FAILSAFE_S:g} s"
        )
    return p._replace(hover_after_s=float(hover_after_s), land_after_s=float(land_after_s))


def with_laws(p: SlaveTickParams, laws: SlaveParams) -> SlaveTickParams:
    """The same tick with other laws (a live gain change); ValueError if they are bad."""
    plants = _checked_group(laws, p.dt_s, p.group, tuple(v.mass_kg for v in p.plants))
    return p._replace(
        laws=laws,
        plants=plants,
        land_q_m=_land_q(laws, p.land_speed_mps),
        has_obstacles=bool(laws.potential.obstacles),
    )


class SlaveMonitors(NamedTuple):
    """Tracking, clearance, clamps and the failsafe timeline, on the code that flies."""

    track_sq_sum_m2: float  # sum over ticks of |x - p|^2 (a group: its vehicles' mean), m^2
    ticks: int  # ticks so far
    clearance_min_m: float  # least distance of a vehicle to an obstacle surface, m (inf: none)
    q_clamped: int  # q(k) beyond q_max_m, clamped
    y_sent: int  # y(k) due so far
    hover_at_s: float  # when the failsafe last entered hover, s (nan: never)
    land_at_s: float  # when it last entered land, s (nan: never)
    resume_at_s: float  # when it last came back to nominal from hover or land, s (nan: never)
    pair_min_m: float = math.inf  # least distance between two vehicles, m (inf: one vehicle)
    formation_sq_sum_m2: float = 0.0  # sum over ticks of the VPs' formation error^2, m^2


class SlaveTickState(NamedTuple):
    laws: tuple[SlaveState, ...]  # each vehicle's filter, VP, controller and vehicle
    q_m: Vec3  # the held q(k), m
    q_t_s: float  # when the newest fresh q(k) was taken, s (the start counts as fresh)
    failsafe: int  # Failsafe
    mon: SlaveMonitors
    operator: int  # the operator's own failsafe (LAND, HOLD = HOVER, or NOMINAL: none)


class SlaveTickOutput(NamedTuple):
    """What one tick produced, at its start time t = k dt."""

    t_s: float  # tick time, s
    vehicles: tuple[QuadState, ...]  # each vehicle at t (before the step)
    refs: tuple[VpReference, ...]  # each x_d at t
    commands: tuple[Command, ...]  # each thrust and rates applied over the step
    y: Vec3  # haptic feedback (27) at t (a group: its mean), m
    y_due: bool  # publish y now
    state_due: bool  # publish the vehicle state now
    tracking_error_m: float  # |x - p| at t (a group: the largest), m
    failsafe_changed: bool  # state.failsafe differs from the previous tick's


def slave_tick_init(
    p: SlaveTickParams,
    start: Vec3 | tuple[Vec3, ...],
    mass_init_kg: float | tuple[float, ...],
    t0_s: float = 0.0,
) -> SlaveTickState:
    """At rest at `start` (a group: a start and an initial mass estimate per vehicle); the
    start counts as a fresh q = 0 (the failsafe clock starts)."""
    n = len(p.plants)
    starts = (start,) if isinstance(start[0], float | int) else start
    masses = mass_init_kg if isinstance(mass_init_kg, tuple) else (mass_init_kg,) * n
    if not len(starts) == len(masses) == n:
        raise ValueError(f"{len(starts)} starts and {len(masses)} mass estimates for {n} vehicles")
    laws = tuple(
        slave_init(p.laws._replace(plant=plant), s, m)
        for plant, s, m in zip(p.plants, starts, masses, strict=True)
    )
    mon = SlaveMonitors(0.0, 0, math.inf, 0, 0, math.nan, math.nan, math.nan, math.inf, 0.0)
    zero, nominal = (0.0, 0.0, 0.0), int(Failsafe.NOMINAL)
    return SlaveTickState(laws, zero, t0_s, nominal, mon, operator=nominal)


def failsafe_of(p: SlaveTickParams, age_s: float) -> int:
    """The failsafe state for a stream whose newest fresh sample is `age_s` old."""
    if age_s < p.hover_after_s:
        return _NOMINAL
    if age_s < p.land_after_s:
        return _HOVER
    return _LAND


def slave_tick(
    p: SlaveTickParams,
    s: SlaveTickState,
    k: int,
    q_fresh: bool,
    q: Vec3,
    disturbance_N: Vec3 = (0.0, 0.0, 0.0),
) -> tuple[SlaveTickState, SlaveTickOutput]:
    """Tick k: q is taken if fresh; the failsafe decides what the VP follows: the link's
    (`failsafe_of` the age of the newest q) or the operator's (`s.operator`, set by the
    operator's LAND or HOLD until released), whichever is graver (LAND > HOVER > NOMINAL)."""
    t = k * p.dt_s
    q_held, q_t = s.q_m, s.q_t_s
    if q_fresh:
        q_held, q_t = q, t
    mode = failsafe_of(p, t - q_t)
    if s.operator > mode:  # the operator's LAND or HOLD, unless the link's own is graver
        mode = s.operator
    if mode == _NOMINAL:
        q_cmd = q_held
    elif mode == _HOVER:
        q_cmd = (0.0, 0.0, 0.0)
    else:
        q_cmd = (0.0, 0.0, p.land_q_m)  # the VP descends at eta land_q_m (<= land speed)
    laws, outs = group_step(p.laws, p.group, p.plants, s.laws, q_cmd, p.dt_s, disturbance_N)
    m = s.mon
    w = _watch(p, s.laws, outs, m)
    hover_at, land_at, resume_at = m.hover_at_s, m.land_at_s, m.resume_at_s
    changed = mode != s.failsafe
    if changed:
        if mode == _HOVER:
            hover_at = t
        elif mode == _LAND:
            land_at = t
        else:
            resume_at = t
    y_due = k % p.y_every == 0
    clamped = outs[0].q_clamped
    mon = SlaveMonitors(
        m.track_sq_sum_m2 + w.e2,
        m.ticks + 1,
        w.clearance_min,
        m.q_clamped + 1 if clamped else m.q_clamped,
        m.y_sent + 1 if y_due else m.y_sent,
        hover_at,
        land_at,
        resume_at,
        w.pair_min,
        w.formation2,
    )
    se = p.state_every
    state = SlaveTickState(laws, q_held, q_t, mode, mon, s.operator)
    return state, _output(t, s.laws, outs, w, y_due, se > 0 and k % se == 0, changed)


def _output(
    t: float,
    before: tuple[SlaveState, ...],
    outs: tuple[SlaveOutput, ...],
    w: _Watched,
    y_due: bool,
    state_due: bool,
    changed: bool,
) -> SlaveTickOutput:
    vehicles = repeated(before[0].vehicle, before)
    refs = repeated(outs[0].ref, before)
    commands = repeated(outs[0].command, before)
    for i in range(1, len(before)):
        vehicles = replaced(vehicles, i, before[i].vehicle)
        refs = replaced(refs, i, outs[i].ref)
        commands = replaced(commands, i, outs[i].command)
    return SlaveTickOutput(
        t, vehicles, refs, commands, w.y, y_due, state_due, math.sqrt(w.e2_max), changed
    )


class _Watched(NamedTuple):
    """What the monitors saw in one tick, over the vehicles."""

    e2: float  # |x - p|^2 (a group: the mean over its vehicles), m^2
    e2_max: float  # the largest |x - p|^2, m^2
    y: Vec3  # the feedback (27) (a group: the mean), m
    clearance_min: float  # the least clearance so far, m
    pair_min: float  # the least vehicle-vehicle distance so far, m
    formation2: float  # the formation error^2 summed so far, m^2


def _watch(
    p: SlaveTickParams,
    before: tuple[SlaveState, ...],
    outs: tuple[SlaveOutput, ...],
    m: SlaveMonitors,
) -> _Watched:
    """Tracking, feedback, clearance and the group's distances at the tick's time (one
    vehicle: its own figures, as they are)."""
    n = len(before)
    x, pp = before[0].vehicle.x, outs[0].ref.p_m
    ex, ey, ez = x[0] - pp[0], x[1] - pp[1], x[2] - pp[2]
    e2 = e2_max = ex * ex + ey * ey + ez * ez
    y = outs[0].y
    clearance_min, pair_min, formation2 = m.clearance_min_m, m.pair_min_m, m.formation_sq_sum_m2
    if p.has_obstacles:
        c = potential_clearance(p.laws.potential, x)
        if c < clearance_min:
            clearance_min = c
    if n > 1:
        xs, ps = repeated(x, before), repeated(pp, before)
        for i in range(1, n):
            x, pp = before[i].vehicle.x, outs[i].ref.p_m
            xs, ps = replaced(xs, i, x), replaced(ps, i, pp)
            ex, ey, ez = x[0] - pp[0], x[1] - pp[1], x[2] - pp[2]
            ei = ex * ex + ey * ey + ez * ez
            e2 += ei
            if ei > e2_max:
                e2_max = ei
            yi = outs[i].y
            y = (y[0] + yi[0], y[1] + yi[1], y[2] + yi[2])
            if p.has_obstacles:
                c = potential_clearance(p.laws.potential, x)
                if c < clearance_min:
                    clearance_min = c
        inv_n = 1.0 / n
        e2 *= inv_n
        y = (y[0] * inv_n, y[1] * inv_n, y[2] * inv_n)
        d = least_pair_distance_m(xs)
        if d < pair_min:
            pair_min = d
        fe = formation_error_m(p.group, ps)
        formation2 += fe * fe
    return _Watched(e2, e2_max, y, clearance_min, pair_min, formation2)


def group_centre(s: SlaveTickState) -> tuple[Vec3, Vec3]:
    """The vehicles' mean position and velocity, what the operator steers (one vehicle: its
    own, as it is)."""
    first = s.laws[0].vehicle
    n = len(s.laws)
    if n == 1:
        return first.x, first.v
    x, v = first.x, first.v
    for i in range(1, n):
        xi, vi = s.laws[i].vehicle.x, s.laws[i].vehicle.v
        x = (x[0] + xi[0], x[1] + xi[1], x[2] + xi[2])
        v = (v[0] + vi[0], v[1] + vi[1], v[2] + vi[2])
    k = 1.0 / n
    return (x[0] * k, x[1] * k, x[2] * k), (v[0] * k, v[1] * k, v[2] * k)


def rms_tracking_error_m(mon: SlaveMonitors) -> float:
    """RMS of |x - p| over the ticks so far, m (nan before the first tick)."""
    return math.sqrt(mon.track_sq_sum_m2 / mon.ticks) if mon.ticks else math.nan
