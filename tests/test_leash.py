"""The vehicle keeps its clearance, not only its virtual point (docs/equations.md section 8.1).

The leash (`slave/leash.py`), the descent limit near the ground, the mass estimate in ground
contact and the eta they leave the slave to accept, on `slave_tick` itself.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.vec import Vec3
from quadteleop.compose import build_slave
from slave.backstepping import ControllerState
from slave.leash import (
    CLEARANCE_MARGIN_M,
    GUARD_DECEL_MPS2,
    GUARD_FRACTION,
    GUARD_GAIN_PER_S,
    GUARD_LEAD_S,
    LEVEL_GAIN_PER_S,
    LIFTOFF_TOLERANCE,
    TAKEOFF_IDLE_FRACTION,
    TRAIL_M,
    LeashParams,
    descent_command,
    descent_speeds,
    leash,
    level_rates,
    liftoff_mass_kg,
    takeoff_cap_N,
    touchdown_guard_N,
)
from slave.plant import make_plant
from slave.potential import (
    ColumnObstacle,
    PotentialSum,
    SphereObstacle,
    check_proposition1,
    potential_clearance,
)
from slave.smoothing_filter import FilterOutput
from slave.so3 import IDENTITY, expm_so3, matmul, rotate
from slave.tick import (
    SlaveTickParams,
    check_slave_params,
    eta_ceiling,
    slave_tick,
    slave_tick_init,
    vehicle_eta_cap,
    vehicle_reserve_m,
    with_laws,
)
from slave.tracker import tracker_step
from slave.virtual_point import VirtualPointParams, derivatives
from tests.tiers import examples
from world.scenario import load_scenario

BASE = build_slave(load_scenario("paper-task"))
ETA_SCENARIO = BASE.laws.vp.eta_per_s
ETA_TOP = eta_ceiling(BASE.laws)

finite = st.floats(-1.0, 1.0)
vec = st.tuples(finite, finite, finite)


def at_eta(eta: float, leash_params: LeashParams | None = None) -> SlaveTickParams:
    laws = BASE.laws._replace(vp=BASE.laws.vp._replace(eta_per_s=eta))
    if leash_params is not None:
        laws = laws._replace(leash=leash_params)
    return with_laws(BASE, laws)


def norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


# -- the leash's map ----------------------------------------------------------------------------


@given(q=vec, qd=vec, qa=vec, p=vec, x=vec)
def test_the_leash_is_a_contraction_that_turns_the_command_back_to_the_vehicle(
    q: Vec3, qd: Vec3, qa: Vec3, p: Vec3, x: Vec3
) -> None:
    params = LeashParams()
    out = leash(params, FilterOutput(q, qd, qa), p, x, 10.0)
    ql = out.filt.qbar_m
    assert norm(ql) <= norm(q) + 1e-12  # (25) still holds for the VP
    r = math.hypot(p[0] - x[0], p[1] - x[1])  # the horizontal leash
    lead_up = x[2] - p[2]  # how far the VP is above the vehicle
    if lead_up <= params.slack_m:
        assert ql[2] == q[2] and out.sigma_z == 1.0
    elif lead_up >= params.length_m:  # the VP waits for the vehicle below it
        assert ql[2] == 0.0 and out.sigma_z == 0.0
    else:
        assert 0.0 < out.sigma_z < 1.0 and ql[2] == out.sigma_z * q[2]
    if r <= params.slack_m:
        assert out.sigma == 1.0 and out.filt.qbar_m[:2] == q[:2]
        assert out.filt.qbar_dot_m_s[:2] == qd[:2] and out.filt.qbar_ddot_m_s2[:2] == qa[:2]
    if r >= params.length_m:
        u = ((p[0] - x[0]) / r, (p[1] - x[1]) / r)
        assert out.sigma == 0.0
        # straight back to the vehicle, at the operator's horizontal speed
        for i in range(2):
            assert ql[i] == pytest.approx(-math.hypot(q[0], q[1]) * u[i], abs=1e-12)
    # the turned-back part, which the tracker is not told of: qbar_L - sigma qbar
    back = out.back
    for i in range(2):
        assert back.qbar_m[i] == pytest.approx(ql[i] - out.sigma * q[i], abs=1e-12)
    assert back.qbar_m[2] == back.qbar_dot_m_s[2] == back.qbar_ddot_m_s2[2] == 0.0
    if out.sigma == 1.0:
        assert back.qbar_m == back.qbar_dot_m_s == back.qbar_ddot_m_s2 == (0.0, 0.0, 0.0)


def test_the_descent_limit_is_the_stated_profile_and_only_acts_on_the_way_down() -> None:
    params = LeashParams()
    filt = FilterOutput((0.0, 0.0, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for h in (0.0, 0.1, 0.4):
        got = leash(params, filt, (0.0, 0.0, -h), (0.0, 0.0, -h), 10.0).descent.command_mps
        want = math.sqrt((0.7 * params.touchdown_mps) ** 2 + 2.0 * params.descent_decel_mps2 * h)
        assert got == pytest.approx(want, rel=1e-12)
    # high enough, the full command (1 m/s) is below the limit; climbing is never limited
    assert leash(params, filt, (0.0, 0.0, -2.0), (0.0, 0.0, -2.0), 10.0).descent.command_mps == 0
    up = FilterOutput((0.0, 0.0, -0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert leash(params, up, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 10.0).descent.command_mps == 0


@given(down=st.floats(-2.0, 3.0), h=st.floats(0.0, 3.0))
def test_the_blend_onto_the_limit_is_c1_and_never_faster_than_the_hard_limit(
    down: float, h: float
) -> None:
    """V = L + g(d - L) lies in [L - w, min(d, L)] where it binds, and its derivative in d is
    the weight g' (central differences), its second the curvature g''."""
    p = LeashParams()
    (v0, w), a = descent_speeds(p), p.descent_decel_mps2
    cmd = descent_command(down, h, v0, a, w)
    lim = math.sqrt(v0 * v0 + 2.0 * a * h)
    assert cmd.limit_mps == pytest.approx(lim, rel=1e-12)
    if cmd.command_mps == 0.0:  # slack
        assert down <= lim - w
        return
    assert lim - w - 1e-12 <= cmd.command_mps <= min(down, lim) + 1e-12
    assert 0.0 <= cmd.weight <= 1.0
    eps = 1e-7

    def command(d: float) -> float:
        c = descent_command(d, h, v0, a, w)
        return c.command_mps if c.command_mps > 0.0 else d  # slack: V = d

    fd = (command(down + eps) - command(down - eps)) / (2 * eps)
    assert fd == pytest.approx(cmd.weight, abs=1e-5)
    fd2 = (
        descent_command(down + eps, h, v0, a, w).weight
        - descent_command(down - eps, h, v0, a, w).weight
    ) / (2 * eps)
    if abs(abs(down - lim) - w) > 1e-5:  # g'' jumps at the band's edges
        assert fd2 == pytest.approx(cmd.curvature, abs=1e-4)


def test_the_leashed_command_has_the_derivatives_of_the_held_map() -> None:
    """With sigma and u held, qbar_L' and qbar_L'' are the time derivatives of qbar_L along
    the filter's own motion (central differences)."""
    params = LeashParams()
    # r = 25 mm and the VP 25 mm above the vehicle: both between slack and length
    p, x = (0.02, 0.015, -1.0), (0.0, 0.0, -0.975)
    q, qd, qa = (0.02, -0.03, 0.01), (0.1, 0.05, -0.02), (-0.4, 0.3, 0.2)
    out = leash(params, FilterOutput(q, qd, qa), p, x, 10.0)
    assert 0.0 < out.sigma < 1.0 and 0.0 < out.sigma_z < 1.0
    h = 1e-6

    def at(s: float) -> FilterOutput:
        qs = tuple(q[i] + s * qd[i] + 0.5 * s * s * qa[i] for i in range(3))
        qds = tuple(qd[i] + s * qa[i] for i in range(3))
        return leash(params, FilterOutput(qs, qds, qa), p, x, 10.0).filt  # type: ignore[arg-type]

    def at_back(s: float) -> FilterOutput:
        qs = tuple(q[i] + s * qd[i] + 0.5 * s * s * qa[i] for i in range(3))
        qds = tuple(qd[i] + s * qa[i] for i in range(3))
        return leash(params, FilterOutput(qs, qds, qa), p, x, 10.0).back  # type: ignore[arg-type]

    up, down = at(h), at(-h)
    ub, db = at_back(h), at_back(-h)
    for i in range(3):  # the turned-back part's rates too
        assert (ub.qbar_m[i] - db.qbar_m[i]) / (2 * h) == pytest.approx(
            out.back.qbar_dot_m_s[i], rel=1e-6, abs=1e-9
        )
        assert (ub.qbar_dot_m_s[i] - db.qbar_dot_m_s[i]) / (2 * h) == pytest.approx(
            out.back.qbar_ddot_m_s2[i], rel=1e-5, abs=1e-8
        )
    for i in range(3):
        fd1 = (up.qbar_m[i] - down.qbar_m[i]) / (2 * h)
        fd2 = (up.qbar_dot_m_s[i] - down.qbar_dot_m_s[i]) / (2 * h)
        assert fd1 == pytest.approx(out.filt.qbar_dot_m_s[i], rel=1e-6, abs=1e-9)
        assert fd2 == pytest.approx(out.filt.qbar_ddot_m_s2[i], rel=1e-5, abs=1e-8)


# -- the descent limit's derivatives, against finite differences ------------------------------


@pytest.mark.parametrize(
    ("p0", "qz"),
    [((-1.5, 0.0, -0.2), 0.1), ((-0.55, 0.1, -0.15), 0.1), ((-1.5, 0.0, -0.2), 0.057)],
    ids=["free", "by-the-column", "in-the-blend"],
)
def test_the_descent_limited_reference_has_the_derivatives_of_its_own_motion(
    p0: Vec3, qz: float
) -> None:
    """The limited VP's p'' and p''' are the time derivatives of its p' and p'' along the VP's
    and the filter's own motion (central differences, h = 1e-5 s), on the limit and in its
    blend."""
    pot, params, vpp = BASE.laws.potential, LeashParams(), VirtualPointParams(10.0)
    q, qd, qa = (0.02, -0.01, qz), (0.05, 0.02, 0.01), (-0.3, 0.2, 0.1)
    (vz0, w), dec = descent_speeds(params), params.descent_decel_mps2
    blend = descent_command(10.0 * qz, -p0[2], vz0, dec, w)
    assert (0.0 < blend.weight < 1.0) == (qz < 0.1)

    def ref_at(p: Vec3, q: Vec3, qd: Vec3, qa: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        descent = leash(params, FilterOutput(q, qd, qa), p, p, 10.0).descent
        lim = descent.command_mps
        assert lim > 0.0
        r = derivatives(p, FilterOutput(q, qd, qa), pot, vpp, descent, dec)
        assert r.p_dot_m_s[2] + pot.gradient(p)[2] == pytest.approx(lim, rel=1e-12)
        return r.p_dot_m_s, r.p_ddot_m_s2, r.p_dddot_m_s3

    v, a, j = ref_at(p0, q, qd, qa)
    h = 1e-5

    def moved(s: float) -> tuple[Vec3, Vec3, Vec3]:
        p = tuple(p0[i] + s * v[i] + 0.5 * s * s * a[i] for i in range(3))
        qq = tuple(q[i] + s * qd[i] + 0.5 * s * s * qa[i] for i in range(3))
        qqd = tuple(qd[i] + s * qa[i] for i in range(3))
        return ref_at(p, qq, qqd, qa)  # type: ignore[arg-type]

    (v1, a1, _), (v0, a0, _) = moved(h), moved(-h)
    for i in range(3):
        assert (v1[i] - v0[i]) / (2 * h) == pytest.approx(a[i], rel=1e-5, abs=1e-6)
    # qbar''' is not held by the filter's output; the check of p''' uses qbar'' held, as above
    for i in range(3):
        assert (a1[i] - a0[i]) / (2 * h) == pytest.approx(j[i], rel=1e-4, abs=1e-5)


# -- the vehicle's clearance under the most hostile in-bounds stylus ---------------------------

# A segment: (duration s, inward, sideways, vertical) as fractions of q_max, aimed from the
# vehicle's own position at the column's axis; scaled into the ball if longer than 1.
segment = st.tuples(
    st.floats(0.1, 1.5), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)
)


def fly(p: SlaveTickParams, start: Vec3, plan: list[tuple[float, float, float, float]]):
    """Least vehicle clearance, least VP clearance, largest |x - p| over the plan, m."""
    q_max, pot = p.laws.q_max_m, p.laws.potential
    s = slave_tick_init(p, start, 0.8)
    least_x = least_p = math.inf
    lead = 0.0
    k = 0
    for duration, fin, fside, fz in plan:
        scale = q_max / max(1.0, math.sqrt(fin * fin + fside * fside + fz * fz))
        for _ in range(round(duration / p.dt_s)):
            x = s.laws[0].vehicle.x
            r = math.hypot(x[0], x[1]) or 1.0
            i0, i1 = -x[0] / r, -x[1] / r
            q = (scale * (fin * i0 - fside * i1), scale * (fin * i1 + fside * i0), scale * fz)
            s, out = slave_tick(p, s, k, k % 2 == 0, q)
            least_x = min(least_x, potential_clearance(pot, out.vehicles[0].x))
            least_p = min(least_p, potential_clearance(pot, out.refs[0].p_m))
            lead = max(lead, out.tracking_error_m)
            k += 1
    return least_x, least_p, lead


@pytest.mark.slow
@pytest.mark.parametrize("eta", [ETA_SCENARIO, ETA_TOP], ids=["eta-scenario", "eta-ceiling"])
@pytest.mark.parametrize("start", [(-1.5, 0.0, 0.0), (-1.2, 0.4, -1.0)], ids=["ground", "air"])
@settings(max_examples=examples(12), deadline=None)
@given(
    plan=st.lists(segment, min_size=1, max_size=4).map(
        lambda rest: [(1.5, 1.0, 0.0, 0.0), *rest]  # full reach at the column first
    )
)
def test_the_vehicle_keeps_the_stated_clearance_for_any_in_bounds_stylus(
    eta: float, start: Vec3, plan: list[tuple[float, float, float, float]]
) -> None:
    p = at_eta(eta)
    standoff = check_proposition1(p.laws.potential, eta, p.laws.q_max_m)
    least_x, least_p, _ = fly(p, start, plan)
    assert least_p >= standoff - 1e-3  # Proposition 1, for the VP
    assert least_x >= standoff - p.laws.leash.length_m - TRAIL_M


def test_the_red_team_attack_from_the_ground_leaves_the_vehicle_outside_the_column() -> None:
    """The attack of the finding (full reach at the axis for 1.5 s, then half inward and half
    sideways, flipping at 1.5 Hz) at the largest eta the slave accepts: the vehicle was 255 mm
    inside the column at eta = 38.6 before the leash."""
    p = at_eta(ETA_TOP)
    plan = [(1.5, 1.0, 0.0, 0.0)] + [(1 / 3.0, 0.5, (-1.0) ** n * 0.5, 0.0) for n in range(18)]
    least_x, least_p, lead = fly(p, (-1.5, 0.0, 0.0), plan)
    standoff = check_proposition1(p.laws.potential, ETA_TOP, p.laws.q_max_m)
    assert least_x >= standoff - p.laws.leash.length_m - TRAIL_M >= CLEARANCE_MARGIN_M - 1e-9
    assert lead < p.laws.leash.length_m + TRAIL_M


def test_in_normal_flight_the_leash_is_slack() -> None:
    """Cruising and turning at full reach in free air, the vehicle trails its VP by far less
    than the slack: the leash changes nothing there."""
    p = at_eta(ETA_SCENARIO)
    plan = [(2.0, 0.0, 1.0, 0.0), (1.0, 0.0, -1.0, -0.5), (1.0, 0.5, 0.5, 0.0)]
    _, _, lead = fly(p, (-3.0, 0.0, -1.5), plan)
    assert lead < 0.25 * p.laws.leash.slack_m


# -- the ground ----------------------------------------------------------------------------------


def touchdown(
    p: SlaveTickParams, height_m: float
) -> tuple[float, list[tuple[float, float]], float]:
    """Push straight down at full reach from `height_m`, and on for 3 s on the ground: the
    touchdown speed, mhat before and after each tick in contact, mhat at the end."""
    s = slave_tick_init(p, (-1.5, 0.0, -height_m), 0.8)
    speed, in_contact = 0.0, []
    for k in range(round((height_m / 0.3 + 3.0) / p.dt_s)):
        before = s.laws[0].ctrl.mass_kg
        s, out = slave_tick(p, s, k, k % 2 == 0, (0.0, 0.0, p.laws.q_max_m))
        v = out.vehicles[0]
        if v.x[2] >= -0.005:
            speed = max(speed, v.v[2])
        if v.x[2] >= 0.0:
            in_contact.append((before, s.laws[0].ctrl.mass_kg))
    return speed, in_contact, s.laws[0].ctrl.mass_kg


@pytest.mark.parametrize("eta", [ETA_SCENARIO, ETA_TOP], ids=["eta-scenario", "eta-ceiling"])
@pytest.mark.parametrize("bound", [0.3, 0.5, 0.8])
def test_touchdown_speed_is_bounded_by_its_parameter(eta: float, bound: float) -> None:
    p = at_eta(eta, LeashParams(touchdown_mps=bound))
    speed, in_contact, _ = touchdown(p, 1.5)
    assert in_contact, "the vehicle never landed"
    assert speed <= bound
    assert speed > 0.5 * bound  # it does come down, not hover above the ground


def _dynamic(eta: float) -> SlaveTickParams:
    """The paper task's slave with the dynamic plant (motor lag, rate loop, drag), at `eta` or
    at the dynamic plant's own ceiling if that is lower (its VP is held slower)."""
    laws = BASE.laws._replace(plant=make_plant("dynamic", BASE.laws.plant.mass_kg))
    eta = min(eta, eta_ceiling(laws))
    return with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))


DYNAMIC_AT = {eta: _dynamic(eta) for eta in (ETA_SCENARIO, ETA_TOP)}

# The stylus pumped up and down: a square wave of the vertical reach (frequency, duty, phase),
# with a steady horizontal part; the dives, reversals and hops that outran the tracker.
pump = st.tuples(
    st.sampled_from([0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0]),
    st.floats(0.5, 1.0),
    st.floats(0.3, 0.9),
    st.floats(0.0, 1.0),
    st.sampled_from([0.0, 0.2, 0.5]),
)


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
@pytest.mark.parametrize("eta", [ETA_SCENARIO, ETA_TOP], ids=["eta-scenario", "eta-ceiling"])
@pytest.mark.parametrize("height", [0.0, 0.1, 0.3, 1.0])
@settings(max_examples=examples(4), deadline=None)
@given(wave=pump, mass0=st.sampled_from([0.6, 0.8, 1.0]))
def test_the_vehicle_touches_down_below_its_bound_however_the_stylus_pumps(
    plant: str,
    eta: float,
    height: float,
    wave: tuple[float, float, float, float, float],
    mass0: float,
) -> None:
    """The finding's last gap: a full dive reversed near the ground, or hops from it, took the
    vehicle down at 0.69 m/s (the VP kept its limit; the vehicle trailed it). With the blend,
    the vertical leash and the guard, the vehicle's own speed at the ground stays below
    touchdown_mps (0.5 m/s), from the ground and from the air, for 8 s of pumping, with a wrong
    initial mass estimate, and with the dynamic plant's motor lag too."""
    f, reach, duty, phase, side = wave
    p = at_eta(eta) if plant == "mixed" else DYNAMIC_AT[eta]
    q_max = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, -height), mass0)
    speed = 0.0
    for k in range(round(8.0 / p.dt_s)):
        down = 1.0 if (f * k * p.dt_s + phase) % 1.0 < duty else -1.0
        s, out = slave_tick(p, s, k, k % 2 == 0, (side * q_max, 0.0, down * reach * q_max))
        if out.vehicles[0].x[2] > -0.005:
            speed = max(speed, out.vehicles[0].v[2])
    assert speed <= p.laws.leash.touchdown_mps


def test_the_guard_lifts_only_outside_its_curve_and_gives_up_when_tilted() -> None:
    p = LeashParams()
    vg = GUARD_FRACTION * p.touchdown_mps
    m, g = 0.8, 9.81
    assert touchdown_guard_N(p, m, g, -0.1, 0.3, 1.0) == 0.0  # slow: below the curve
    assert touchdown_guard_N(p, m, g, -0.1, -2.0, 1.0) == 0.0  # climbing
    assert touchdown_guard_N(p, m, g, 0.0, 2.0, 1.0) == 0.0  # on the ground
    w = 0.9  # read 0.1 - 0.9 GUARD_LEAD_S m up, where the lagging thrust acts from
    curve = math.sqrt(vg * vg + 2.0 * GUARD_DECEL_MPS2 * (0.1 - GUARD_LEAD_S * w))
    assert touchdown_guard_N(p, m, g, -0.1, w, 1.0) == pytest.approx(
        m * (g + GUARD_DECEL_MPS2 + GUARD_GAIN_PER_S * (w - curve))
    )
    assert touchdown_guard_N(p, m, g, -0.1, w, 0.9) == pytest.approx(
        m * (g + GUARD_DECEL_MPS2 + GUARD_GAIN_PER_S * (w - curve)) / 0.9
    )
    assert touchdown_guard_N(p, m, g, -0.1, w, 0.49) == 0.0  # tilted past 60 degrees
    assert touchdown_guard_N(p, m, g, -0.001, 0.2, 1.0) == 0.0  # below vg at the ground
    assert touchdown_guard_N(p, m, g, -0.001, vg + 0.01, 1.0) > m * (g + GUARD_DECEL_MPS2)


@pytest.mark.parametrize("eta", [ETA_SCENARIO, ETA_TOP], ids=["eta-scenario", "eta-ceiling"])
def test_ground_contact_never_lowers_the_mass_estimate(eta: float) -> None:
    p = at_eta(eta)
    _, in_contact, final = touchdown(p, 2.0)
    assert in_contact  # it landed (at eta = 10 it rests on the ground; at the ceiling it
    # bounces once and settles a fraction of a millimetre above it)
    assert all(after >= before for before, after in in_contact)
    assert final == pytest.approx(0.8, abs=0.01)


def test_in_contact_the_adaptation_is_held() -> None:
    """A vehicle on the ground whose reference descends below it (a hard landing: the ground
    stopped it) reads as light, one whose reference rises above it (held down until the thrust
    builds) as heavy: (1) does not hold while the ground carries it, and (11) is held; airborne,
    the same errors adapt mhat."""
    g, lim = BASE.laws.tracker, BASE.laws.limits
    state = ControllerState(thrust_N=0.8 * 9.81, mass_kg=0.8)
    x, v, zero = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for ref, ref_v in (((0.0, 0.0, 0.02), (0.0, 0.0, 0.5)), ((0.0, 0.0, -0.02), zero)):
        free, _ = tracker_step(g, lim, state, 1e-3, x, v, IDENTITY, ref, ref_v, zero, zero)
        held, _ = tracker_step(g, lim, state, 1e-3, x, v, IDENTITY, ref, ref_v, zero, zero, True)
        assert free.mass_kg != 0.8 and held.mass_kg == 0.8


# -- taking off --------------------------------------------------------------------------------


@given(
    mass=st.floats(0.3, 1.8),
    rest=st.floats(0.5, 20.0),
    step=st.floats(0.0, 0.02),
    tilt=st.floats(0.5, 1.0),
    mhat=st.floats(0.2, 2.0),
)
def test_the_lift_off_measure_is_the_bracket_midpoint_or_the_estimate_within_tolerance(
    mass: float, rest: float, step: float, tilt: float, mhat: float
) -> None:
    bounds = BASE.laws.limits.mass_bounds_kg
    got = liftoff_mass_kg(mhat, rest, rest + step, tilt, 9.81, bounds)
    mid = (rest + 0.5 * step) * tilt / 9.81
    if abs(mid - mhat) <= LIFTOFF_TOLERANCE * mhat:
        assert got == mhat
    else:
        assert got == pytest.approx(min(max(mid, bounds[0]), bounds[1]), rel=1e-12)
    assert bounds[0] <= got <= bounds[1]


def test_the_ramp_cap_is_lambda_plus_the_stated_rate() -> None:
    assert takeoff_cap_N(0.8, 9.81, 4.0, 1e-3) == pytest.approx(4.0 + 0.8 * 9.81 * 1e-3)


def climb_from_the_ground(
    p: SlaveTickParams, mass0: float, seconds: float, q: Vec3 | None = None
) -> tuple[float, float, float, float]:
    """From rest on the ground, the stylus held at q (default: a full climb): when the vehicle
    left the ground, mhat just after, the largest height before `seconds` and the least thrust
    on the ground."""
    q = (0.0, 0.0, -p.laws.q_max_m) if q is None else q
    s = slave_tick_init(p, (-1.5, 0.0, 0.0), mass0)
    lift_t, lift_m, top, least = math.nan, math.nan, 0.0, math.inf
    for k in range(round(seconds / p.dt_s)):
        grounded = s.laws[0].vehicle.x[2] >= 0.0
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        if grounded:
            least = min(least, out.commands[0].thrust_N)
        if math.isnan(lift_t) and s.laws[0].vehicle.x[2] < 0.0:
            lift_t, lift_m = out.t_s, s.laws[0].ctrl.mass_kg
        top = max(top, -s.laws[0].vehicle.x[2])
    return lift_t, lift_m, top, least


@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
@pytest.mark.parametrize("mass0", [0.3, 0.6, 0.8, 1.0, 1.5, 2.0])
def test_a_vehicle_taking_off_measures_its_mass_whatever_its_estimate(
    plant: str, mass0: float
) -> None:
    """The motors start at idle (half the least admissible mass's hover thrust), the thrust
    ramps while the VP waits on the ground, and the lift-off reads the mass: within 0.2 % on the
    mixed plant, and high on the dynamic one by what its motors lag the ramp (15 ms of
    mhat g per second: 3.6 % for a 2 kg estimate), from estimates between 0.3 and 2.0 kg of a
    0.8 kg vehicle; it then climbs."""
    p = BASE if plant == "mixed" else _dynamic(ETA_SCENARIO)
    lift_t, lift_m, top, least = climb_from_the_ground(p, mass0, 4.0)
    idle = TAKEOFF_IDLE_FRACTION * BASE.laws.limits.mass_bounds_kg[0] * 9.81
    assert least == pytest.approx(idle)
    # from idle to the weight at the ramp's rate, mhat g per second
    assert lift_t == pytest.approx((0.8 - 0.5 * 0.2) / mass0, rel=0.05, abs=0.01)
    high = 0.0016 if plant == "mixed" else 0.0016 + 0.015 * mass0
    if abs(mass0 - 0.8) > LIFTOFF_TOLERANCE * mass0:
        assert 0.8 - 1e-3 <= lift_m <= 0.8 + high
    assert top > 0.2


@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
@pytest.mark.parametrize("mass0", [0.6, 1.0, 1.5, 2.0])
def test_a_vehicle_at_rest_stays_on_the_ground_whatever_its_estimate(
    plant: str, mass0: float
) -> None:
    """With no climb asked (the stylus centred, or pushing down, or sideways) the thrust never
    rises on the ground: a 2 kg estimate of a 0.8 kg vehicle used to lift it at once (860 mm
    with its motors started at half the estimate's hover thrust)."""
    p = BASE if plant == "mixed" else _dynamic(ETA_SCENARIO)
    q_max = p.laws.q_max_m
    for q in ((0.0, 0.0, 0.0), (0.0, 0.0, q_max), (q_max, 0.0, 0.0)):
        _, _, top, _ = climb_from_the_ground(p, mass0, 3.0, q)
        assert top == 0.0


def test_until_the_lift_off_the_vp_waits_on_the_ground_and_then_leaves_with_the_vehicle() -> None:
    """Asked to climb, the VP stays on the ground while the motors ramp (the command is kept
    out of the filter), and the filter's climb starts from zero at the lift-off."""
    p = BASE
    s = slave_tick_init(p, (-1.5, 0.0, 0.0), 0.8)
    up = (0.0, 0.0, -p.laws.q_max_m)
    k = 0
    while s.laws[0].vehicle.x[2] >= 0.0:
        s, out = slave_tick(p, s, k, k % 2 == 0, up)
        assert out.refs[0].p_m[2] == 0.0 and s.laws[0].filt.qbar_m[2] == 0.0
        k += 1
    assert 0.8 < k * p.dt_s < 0.95  # (0.8 - 0.1) / 0.8 s of ramp
    for _ in range(200):
        s, out = slave_tick(p, s, k, k % 2 == 0, up)
        k += 1
    assert s.laws[0].filt.qbar_m[2] < 0.0 and out.tracking_error_m < 0.005


def test_the_red_teams_takeoff_under_a_sphere_keeps_the_stated_clearance() -> None:
    """A second red team's case: a sphere whose influence ends 0.245 m above the ground, the
    vehicle at rest beneath it, its mass estimate 25 % high, a full climb at the ceiling. The
    estimate lifted the vehicle at once and it overshot its VP by 0.2 m toward the sphere,
    47 mm (42 on the dynamic plant) inside promise - length - trail; the lift-off now measures
    the mass and the vehicle keeps at least 80 mm more than that (measured 86-100)."""
    sphere = SphereObstacle(
        centre_m=(0.449, 0.545, -1.918), radius_m=0.744, influence_m=1.673, gain=304152.0
    )
    for plant in ("mixed", "dynamic"):
        laws = BASE.laws._replace(
            potential=PotentialSum((sphere,)), plant=make_plant(plant, BASE.laws.plant.mass_kg)
        )
        eta = eta_ceiling(laws)
        p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))
        bound = check_proposition1(p.laws.potential, eta, p.laws.q_max_m) - 0.1
        for mass0 in (0.6, 0.8, 1.0):
            s = slave_tick_init(p, (0.449, 0.545, 0.0), mass0)
            least, lag = math.inf, 0.0
            for k in range(4000):
                s, out = slave_tick(p, s, k, k % 2 == 0, (0.0, 0.0, -p.laws.q_max_m))
                least = min(least, potential_clearance(p.laws.potential, out.vehicles[0].x))
                lag = max(lag, out.tracking_error_m)
            assert least >= bound + 0.08, (plant, mass0)
            assert lag < 0.025  # the VP left the ground with its vehicle (measured 17 mm)


# -- the eta the slave accepts ---------------------------------------------------------------


def test_an_eta_that_leaves_no_room_for_the_leash_is_refused_in_one_line() -> None:
    laws = BASE.laws._replace(vp=VirtualPointParams(ETA_TOP * 1.01))
    with pytest.raises(ValueError) as err:
        check_slave_params(laws, BASE.dt_s)
    msg = str(err.value)
    assert "\n" not in msg and "leash" in msg and f"{ETA_TOP:.4g}" in msg
    check_slave_params(BASE.laws._replace(vp=VirtualPointParams(ETA_TOP)), BASE.dt_s)
    standoff = check_proposition1(BASE.laws.potential, ETA_TOP, BASE.laws.q_max_m)
    assert standoff == pytest.approx(vehicle_reserve_m(BASE.laws), rel=1e-9)


def test_a_stiff_column_lowers_the_ceiling_to_where_the_vehicle_trail_was_measured() -> None:
    """A red team's stiff column (c = 1000, accepted at eta = 50) stopped the VP at its standoff
    at about 700 m/s^2, and the vehicle, arriving at 5 m/s, flew on to the column's axis. The
    ceiling now keeps the VP's stop within what the trail was measured for: eta = 50 is refused
    in one line, and at the new ceiling the same full push leaves the vehicle its clearance."""
    column = BASE.laws.potential.obstacles[0]._replace(gain=1000.0)
    laws = BASE.laws._replace(potential=PotentialSum((column,)))
    top = eta_ceiling(laws)
    assert top == pytest.approx(vehicle_eta_cap(laws)) and 7.0 < top < 9.0
    with pytest.raises(ValueError, match=r"at most 7\.8\d* 1/s here") as err:
        check_slave_params(laws._replace(vp=laws.vp._replace(eta_per_s=50.0)), BASE.dt_s)
    assert "\n" not in str(err.value)
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=top)))
    promised = check_proposition1(p.laws.potential, top, p.laws.q_max_m)
    s = slave_tick_init(p, (-1.5, 0.0, -1.0), 0.8)
    least = math.inf
    for k in range(3000):
        s, out = slave_tick(p, s, k, k % 2 == 0, (p.laws.q_max_m, 0.0, 0.0))
        least = min(least, potential_clearance(p.laws.potential, out.vehicles[0].x))
    assert least >= promised - p.laws.leash.length_m - TRAIL_M


@pytest.mark.slow
@pytest.mark.parametrize("height", [0.7, 2.0], ids=["low-sphere", "high-sphere"])
@settings(max_examples=examples(6), deadline=None)
@given(
    aim=st.tuples(
        st.floats(0.3, 1.0), st.sampled_from([0.0, 0.3, 0.6]), st.sampled_from([0.0, 0.5, 1.0])
    ),
    f=st.sampled_from([0.3, 0.7, 1.5, 3.0]),
    start=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 2 * math.pi), st.booleans()),
    mass0=st.sampled_from([0.6, 0.8, 1.0]),
)
def test_against_a_sphere_the_vehicle_keeps_the_stated_clearance(
    height: float,
    aim: tuple[float, float, float],
    f: float,
    start: tuple[float, float, bool],
    mass0: float,
) -> None:
    """A sphere (its influence clear of the ground, as the check requires) at the ceiling: the
    stylus aimed from the vehicle at its centre, with sideways and vertical square waves, from
    the ground beneath it or from the air beside it. The leash is horizontal, so the vertical
    lag counts here too (measured at most 34 mm beyond the VP's promise, from the ground under a
    sphere 0.7 m up): the vehicle stays outside promise - length - trail."""
    centre = (0.0, 0.0, -height)
    laws = BASE.laws._replace(potential=PotentialSum((SphereObstacle(centre_m=centre),)))
    eta = eta_ceiling(laws)
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))
    q_max, pot = p.laws.q_max_m, p.laws.potential
    promised = check_proposition1(pot, eta, q_max)
    mix, side, vert = aim
    r0, az, on_ground = start
    x0 = (
        (r0 * math.cos(az), r0 * math.sin(az), 0.0)
        if on_ground
        else ((1.0 + r0) * math.cos(az), (1.0 + r0) * math.sin(az), -height)
    )
    # a start in the air near obstacles is refused unless its estimate is within 1 % of the
    # mass (quadteleop.compose._check_mass_init: only a lift-off measures it); a second copy of
    # the suite's random search drew mass0 = 1.0 in the air, 8 mm inside, as docs/equations.md
    # 8.1 says of such starts
    s = slave_tick_init(p, x0, mass0 if on_ground else p.laws.plant.mass_kg)
    least = math.inf
    for k in range(round(8.0 / p.dt_s)):
        x = s.laws[0].vehicle.x
        d = (centre[0] - x[0], centre[1] - x[1], centre[2] - x[2])
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) or 1.0
        i = (d[0] / n, d[1] / n, d[2] / n)
        sg = 1.0 if math.sin(2.0 * math.pi * f * k * p.dt_s) >= 0.0 else -1.0
        q = (
            q_max * (mix * i[0] - side * sg * i[1]),
            q_max * (mix * i[1] + side * sg * i[0]),
            q_max * (mix * i[2] + vert * sg),
        )
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        least = min(least, potential_clearance(pot, out.vehicles[0].x))
    assert least >= promised - p.laws.leash.length_m - TRAIL_M


@pytest.mark.slow
def test_the_red_teams_flips_are_gone_the_rates_are_bounded_and_free_space_is_capped() -> None:
    """A second red team turned the vehicle over twice: near a soft sphere (dynamic plant, a full
    climb then a full descent) the body rates of (13) grew without bound until the rotation's
    exponential raised on an infinite angle; in free space at eta = 50 (the VP at 5 m/s) stylus
    reversals every 150 ms flipped it and it landed at 1.2-1.6 m/s. The rates are now bounded
    and the free-space ceiling is the VP speed the vehicle was measured to follow."""
    sphere = SphereObstacle(
        centre_m=(-0.6358, -0.8801, -1.7957), radius_m=0.2514, influence_m=1.0122, gain=151.35
    )
    plant = make_plant("dynamic", BASE.laws.plant.mass_kg)
    laws = BASE.laws._replace(potential=PotentialSum((sphere,)), plant=plant)
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta_ceiling(laws))))
    q_max = p.laws.q_max_m
    for up_ticks, mass0 in ((1150, 0.641), (1200, 0.8)):
        s = slave_tick_init(p, (-0.8195, -0.2709, 0.0), mass0)
        speed, upright = 0.0, 1.0
        for k in range(5000):
            q = (0.0, 0.0, -q_max) if k < up_ticks else (0.0, 0.0, q_max)
            s, out = slave_tick(p, s, k, k % 2 == 0, q)
            upright = min(upright, out.vehicles[0].R[8])
            if out.vehicles[0].x[2] > -0.005:
                speed = max(speed, out.vehicles[0].v[2])
        assert upright > 0.3 and speed <= p.laws.leash.touchdown_mps
    free = BASE.laws._replace(potential=PotentialSum(()))
    top = eta_ceiling(free)
    assert top == pytest.approx(1.25 / free.q_max_m)
    p = with_laws(BASE, free._replace(vp=free.vp._replace(eta_per_s=top)))
    q_max = p.laws.q_max_m
    cycle = [(0.0, 0.0, q_max), (q_max, 0.0, 0.0), (0.0, 0.0, -q_max), (-q_max, 0.0, 0.3 * q_max)]
    for mass0 in (0.8, 1.0):
        s = slave_tick_init(p, (0.0, 0.0, 0.0), mass0)
        speed, upright = 0.0, 1.0
        for k in range(6000):
            s, out = slave_tick(p, s, k, k % 2 == 0, cycle[(k // 150) % 4])
            upright = min(upright, out.vehicles[0].R[8])
            if out.vehicles[0].x[2] > -0.005:
                speed = max(speed, out.vehicles[0].v[2])
        assert upright > 0.5 and speed <= p.laws.leash.touchdown_mps


# -- the third red team's takeoffs ------------------------------------------------------------


@pytest.mark.parametrize(
    ("plant", "column"),
    [
        ("mixed", (0.259, 0.327, 5.54e4)),
        ("mixed", (0.221, 0.70, 8.05e5)),
        ("dynamic", (0.48, 0.769, 4.29e5)),
    ],
)
def test_a_takeoff_beside_a_stiff_column_keeps_the_stated_clearance(
    plant: str, column: tuple[float, float, float]
) -> None:
    """On the ground just outside a stiff column's influence, at the ceiling, the stylus at
    full reach at the column with a climb just asked: the VP used to lead the grounded vehicle
    sideways into the influence while the motors ramped, and the vehicle, once airborne,
    overshot it by up to 147 mm (30-47 mm inside the bound). The VP now waits on the ground."""
    radius, reach, gain = column
    col = ColumnObstacle((0.0, 0.0), radius, radius + reach, gain)
    laws = BASE.laws._replace(
        potential=PotentialSum((col,)), plant=make_plant(plant, BASE.laws.plant.mass_kg)
    )
    eta = eta_ceiling(laws)
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))
    q_max = p.laws.q_max_m
    bound = check_proposition1(p.laws.potential, eta, q_max) - 0.1
    s = slave_tick_init(p, (-(radius + reach + 0.02), 0.0, 0.0), 0.8)
    q = (0.99 * q_max, 0.0, -math.sqrt(1.0 - 0.99**2) * q_max)
    least = math.inf
    for k in range(3500):
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        least = min(least, potential_clearance(p.laws.potential, out.vehicles[0].x))
    assert least >= bound + 0.05  # measured +69 to +100 mm


@pytest.mark.parametrize("mass0", [0.2, 0.4, 0.6])
def test_a_climb_asked_on_and_off_still_lifts_a_vehicle_with_a_low_estimate(mass0: float) -> None:
    """A climb asked on and off (two ticks each; or a hand trembling on the threshold) used to
    let the tracker pull the thrust back below the weight between asks: it never left.
    Between asks the thrust is held, so the ramp's progress is kept."""
    p = BASE
    q_max = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, 0.0), mass0)
    lifted = math.nan
    for k in range(round(10.0 / p.dt_s)):
        t = k * p.dt_s
        # a full climb asked for two ticks, centred for two
        q = (0.0, 0.0, -q_max) if (k // 2) % 2 == 0 else (0.0, 0.0, 0.0)
        s, _ = slave_tick(p, s, k, True, q)
        if s.laws[0].vehicle.x[2] < 0.0:
            lifted = t
            break
    assert lifted < 2.0 * (0.8 - 0.1) / mass0 + 0.1  # half the ramp's rate, at worst
    assert s.laws[0].ctrl.mass_kg == pytest.approx(0.8, rel=0.01)


# -- the fourth red team's touchdowns -----------------------------------------------------------


@pytest.mark.parametrize(
    ("plant", "gain", "mass0", "down", "wait_ticks"),
    [
        ("dynamic", 1e4, 1.2, 0.8, 0),
        ("mixed", 1e4, 0.8, 0.5, 50),
        ("dynamic", 1e6, 0.8, 0.2, 0),
        ("mixed", 1e6, 0.8, 0.2, 0),
        ("dynamic", 1e4, 0.5, 0.2, 5),
    ],
)
def test_a_takeoff_right_after_a_dive_beside_a_stiff_column_keeps_the_bound(
    plant: str, gain: float, mass0: float, down: float, wait_ticks: int
) -> None:
    """Climb, dive at the column (gain 1e4, at the ceiling) until touchdown, then push at it
    with a climb just asked: the filter's momentum had carried the VP 20-25 mm past the
    stopped vehicle, the leash held that lead, and once airborne the vehicle overshot the VP
    where the column stopped it (11-14 mm inside the bound). On touchdown the filter now
    rests. The last case (a low estimate, a short wait) was still 15.9 mm inside: on the ground
    the tracker had tilted the vehicle 31 degrees toward its VP, the lift-off threw it back and
    it overshot the VP by 116 mm; on the ground it is now held level (+117 mm)."""
    col = ColumnObstacle((0.0, 0.0), 0.3, 0.65, gain)
    laws = BASE.laws._replace(
        potential=PotentialSum((col,)), plant=make_plant(plant, BASE.laws.plant.mass_kg)
    )
    eta = eta_ceiling(laws)
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta)))
    qm = p.laws.q_max_m
    bound = check_proposition1(p.laws.potential, eta, qm) - 0.1
    s = slave_tick_init(p, (-1.2, 0.0, 0.0), mass0)
    touchdown, least = -1, math.inf
    for k in range(9000):
        x = s.laws[0].vehicle.x
        r = math.hypot(x[0], x[1])
        u = (-x[0] / r, -x[1] / r)
        if k < 1500:
            q = (0.0, 0.0, -qm)
        elif touchdown < 0:
            if k > 1600 and x[2] >= 0.0:
                touchdown = k
            h = math.sqrt(1.0 - down * down) * qm * 0.999
            q = (h * u[0], h * u[1], down * qm)
        elif k < touchdown + wait_ticks:
            q = (0.0, 0.0, 0.0)
        else:
            h = math.sqrt(1.0 - 0.101**2) * qm * 0.999
            q = (h * u[0], h * u[1], -0.101 * qm)
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        least = min(least, potential_clearance(p.laws.potential, out.vehicles[0].x))
    assert touchdown > 0
    assert least >= bound + 0.05  # measured +62 to +100 mm


@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
@pytest.mark.parametrize("mass0", [0.6, 1.0, 2.0])
def test_after_a_touchdown_with_no_climb_asked_the_vehicle_stays_down(
    plant: str, mass0: float
) -> None:
    """Climb, then the stylus held down: the touchdown's braking thrust, held on the ground,
    bounced the vehicle 36 mm (mixed) and 70 mm (dynamic) back up; now held below the
    estimated weight: nothing on the mixed plant, at most 12 mm on the dynamic one, whose
    motors lag the command by 15 ms."""
    p = BASE if plant == "mixed" else _dynamic(ETA_SCENARIO)
    qm = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, 0.0), mass0)
    landed, top = False, 0.0
    for k in range(8000):
        s, out = slave_tick(p, s, k, True, (0.0, 0.0, -qm) if k < 1500 else (0.0, 0.0, qm))
        if k > 1500 and s.laws[0].vehicle.x[2] >= 0.0:
            landed = True
        if landed:
            top = max(top, -s.laws[0].vehicle.x[2])
    assert landed
    assert top <= (1e-4 if plant == "mixed" else 0.015)


@settings(max_examples=examples(60), deadline=None)
@given(a=st.floats(-1.2, 1.2), b=st.floats(-1.2, 1.2), c=st.floats(-3.0, 3.0))
def test_the_level_rates_turn_the_thrust_axis_to_the_vertical_at_the_stated_rate(
    a: float, b: float, c: float
) -> None:
    """b3 = R e3 under the body rates of `level_rates`: b3' = k (e3 - (b3 . e3) b3), checked by
    a finite difference of the rotation R expm(w h), and the tilt falls at k for small angles."""
    R = expm_so3(a, b, c)
    w1, w2 = level_rates(R, LEVEL_GAIN_PER_S)
    h = 1e-6
    e3 = (0.0, 0.0, 1.0)
    b3 = rotate(R, e3)
    b3h = rotate(matmul(R, expm_so3(w1 * h, w2 * h, 0.0)), e3)
    k, c3 = LEVEL_GAIN_PER_S, b3[2]
    want = (-k * c3 * b3[0], -k * c3 * b3[1], k * (1.0 - c3 * b3[2]))
    for i in range(3):
        assert (b3h[i] - b3[i]) / h == pytest.approx(want[i], abs=1e-4 * (1.0 + abs(want[i])))


def test_on_the_ground_the_vehicle_is_held_level() -> None:
    """The fourth red team's last case (dynamic plant, a dive at a stiff column until touchdown,
    a climb asked 5 ms later, the estimate 0.5 kg of 0.8): on the ground the tracker, its VP
    20 mm beyond the stopped vehicle, tilted it to R_33 = 0.858 while the motors ramped (here
    the climb is asked 150 ms after the touchdown). Now it
    is levelled at LEVEL_GAIN_PER_S: 0.1 s into the contact it is within 3 degrees of the
    vertical until it lifts off."""
    col = ColumnObstacle((0.0, 0.0), 0.3, 0.65, 1e4)
    laws = BASE.laws._replace(
        potential=PotentialSum((col,)), plant=make_plant("dynamic", BASE.laws.plant.mass_kg)
    )
    p = with_laws(BASE, laws._replace(vp=laws.vp._replace(eta_per_s=eta_ceiling(laws))))
    qm = p.laws.q_max_m
    s = slave_tick_init(p, (-1.2, 0.0, 0.0), 0.5)
    touchdown, contact, longest, least = -1, 0, 0, 1.0
    for k in range(4500):
        x = s.laws[0].vehicle.x
        r = math.hypot(x[0], x[1])
        u = (-x[0] / r, -x[1] / r)
        if touchdown < 0 and k > 1600 and x[2] >= 0.0:
            touchdown = k
        if k < 1500:
            q = (0.0, 0.0, -qm)
        elif touchdown < 0 or k < touchdown + 150:
            h = math.sqrt(1.0 - 0.2**2) * qm * 0.999
            q = (h * u[0], h * u[1], 0.2 * qm) if touchdown < 0 else (0.0, 0.0, 0.0)
        else:
            h = math.sqrt(1.0 - 0.101**2) * qm * 0.999
            q = (h * u[0], h * u[1], -0.101 * qm)
        s, _ = slave_tick(p, s, k, k % 2 == 0, q)
        contact = contact + 1 if touchdown > 0 and s.laws[0].vehicle.x[2] >= 0.0 else 0
        longest = max(longest, contact)
        if contact > 100:
            least = min(least, s.laws[0].vehicle.R[8])
    assert touchdown > 0 and longest > 150  # in contact for more than 0.1 s
    assert least >= math.cos(math.radians(3.0))


# -- the fifth red team's hops ------------------------------------------------------------------


@pytest.mark.parametrize("plant", ["mixed", "dynamic"])
@pytest.mark.parametrize(
    ("eta", "z0"), [(ETA_SCENARIO, 0.0), (ETA_TOP, 0.0), (ETA_SCENARIO, -1.0)],
    ids=["eta-scenario-ground", "eta-ceiling-ground", "eta-scenario-air"],
)  # fmt: skip
def test_hops_at_the_column_leave_the_vehicle_its_clearance(
    plant: str, eta: float, z0: float
) -> None:
    """The paper task's column and laws, the stylus at 0.8 q_max toward its axis with a 4 Hz
    vertical square wave (a climb asked, then a dive): each landing stopped the vehicle while
    the potential pushed its VP back out, and each hop the leash turned the VP back in, the
    tracker copying that motion instead of closing the lead: the vehicle walked 173-300 mm into
    the column (the lead 0.45-0.56 m) while the VP kept 209-306 mm. The tracker is no longer
    told of the turned-back part of the VP's motion (slave.tick._without): measured +115 to
    +202 mm beyond the bound."""
    p = at_eta(eta) if plant == "mixed" else _dynamic(eta)
    eta = p.laws.vp.eta_per_s
    qm, pot = p.laws.q_max_m, p.laws.potential
    bound = check_proposition1(pot, eta, qm) - p.laws.leash.length_m - TRAIL_M
    s = slave_tick_init(p, (-0.67 * 0.7071, -0.67 * 0.7071, z0), 0.8)
    least = math.inf
    for k in range(15000):
        x = s.laws[0].vehicle.x
        r = math.hypot(x[0], x[1])
        vz = -0.2 if (k * p.dt_s) % 0.25 < 0.125 else 0.5
        q = (-0.8 * qm * x[0] / r, -0.8 * qm * x[1] / r, vz * qm)
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        least = min(least, potential_clearance(pot, out.vehicles[0].x))
    assert least >= bound + 0.05


# -- the sixth red team's reversals ------------------------------------------------------------


def test_the_dynamic_plant_is_held_to_a_slower_vp_and_its_ceiling_is_refused_above() -> None:
    """Full-reach reversals at 4-6 Hz made the dynamic plant, whose motors lag, sink 0.4 m
    below its VP at 1.22 m/s (the mixed plant's ceiling), and turned it over when the stylus
    then went down (R33 -0.95). Its VP is held to VP_SPEED_MAX_LAGGING_MPS (1 m/s)."""
    laws = BASE.laws._replace(plant=make_plant("dynamic", BASE.laws.plant.mass_kg))
    top = eta_ceiling(laws)
    assert top * laws.q_max_m == pytest.approx(1.0)
    assert eta_ceiling(laws) < ETA_TOP
    with pytest.raises(ValueError, match=r"1 m/s with the dynamic plant.*at most 10 1/s") as e:
        check_slave_params(laws._replace(vp=laws.vp._replace(eta_per_s=ETA_TOP)), BASE.dt_s)
    assert "\n" not in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("freq_hz", [3.0, 4.0, 5.0, 6.0])
def test_fast_full_reach_reversals_leave_the_dynamic_plant_upright(freq_hz: float) -> None:
    """The red team's reversals (+-0.999 q_max along north, a square wave, 6 s) then the
    stylus held down, at the dynamic plant's ceiling: measured R33 >= 0.68 (it was -0.95 at
    4-5 Hz with the VP at 1.22 m/s)."""
    p = _dynamic(ETA_TOP)
    qm = p.laws.q_max_m
    s = slave_tick_init(p, (-1.5, 0.0, -1.0), 0.8)
    upright = 1.0
    for k in range(10000):
        t = k * p.dt_s
        side = 1.0 if math.sin(2.0 * math.pi * freq_hz * t) >= 0.0 else -1.0
        q = (0.999 * qm * side, 0.0, 0.0) if k < 6000 else (0.0, 0.0, 0.999 * qm)
        s, out = slave_tick(p, s, k, k % 2 == 0, q)
        upright = min(upright, out.vehicles[0].R[8])
    assert upright > 0.6
