"""The seams: the ticks that real time, virtual time and these tests all run.

- hypothesis over `master_tick` behind an impaired link with adversarial feedback: E >= 0 and
  Theorem 2's bound on the hand's work, on the code that flies (and, without PSPM, the same
  check catches the violation, so it can fail);
- `slave_tick`'s y equals eq. (27) evaluated directly (`virtual_point.haptic_feedback`);
- the failsafe's timeline in virtual time, through a profile's outage;
- the ticks' rate division and the hand's reach and timeout.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.modes import Failsafe, Feedback
from core.vec import Vec3
from link.profiles import load_profile
from master.devices import VirtualStylusDevice
from master.pspm import PSPMState, pspm_limit
from master.tick import MasterParams, master_tick, master_tick_init, master_tick_params
from quadteleop.compose import build_slave, compose
from quadteleop.cosim import run_teleop
from slave.tick import slave_tick, slave_tick_init, with_failsafe, with_laws
from slave.virtual_point import VirtualPointParams, haptic_feedback
from tests.master_runs import fly_master
from tests.tiers import examples
from world.scenario import load_scenario

ZERO: Vec3 = (0.0, 0.0, 0.0)


vec = st.tuples(*[st.floats(-2.0, 2.0, allow_nan=False)] * 3)


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    y_values=st.lists(vec, min_size=1, max_size=40),
    hand_amp=st.floats(0.0, 0.12),  # up to past the 0.08 m workspace: against its wall
    hand_hz=st.floats(0.1, 5.0),
    profile=st.sampled_from(["none", "paper-35ms", "paper-500ms"]),
    seed=st.integers(0, 2**16),
)
def test_the_master_tick_is_passive_behind_an_impaired_link_for_any_feedback(
    y_values: list[Vec3], hand_amp: float, hand_hz: float, profile: str, seed: int
) -> None:
    f = fly_master(y_values, hand_amp, hand_hz, profile, seed)
    e_min, work_min, bound, reservoir_min = (
        f.e_min,
        f.state.mon.hand_work_min_J,
        f.bound,
        (f.state.mon.reservoir_min_J),
    )
    assert e_min >= 0.0
    assert reservoir_min == pytest.approx(e_min)  # the tick's monitor is E's minimum
    # Theorem 2 on the sampled loop: the hand extracts at most E(0) (device starts at rest).
    assert work_min >= bound - 1e-9, (work_min, bound)


def test_the_force_limit_does_not_make_the_master_active() -> None:
    """Found by the test above: y jumping by 1 m while the hand moves the handle 6 cm at 2 Hz
    drives (28) past the 12 N limit on most ticks; scaling tau down there let the hand extract
    0.57 J in 2 s (E(0) = 0.05 J). Moving ybar instead (pspm_limit) keeps the bound."""
    ys = [(0.5, 0.0, 0.0), (-0.5, 0.0, 0.0)]
    for profile in ("none", "paper-35ms", "paper-500ms"):
        f = fly_master(ys, 0.0625, 2.0, profile, 0)
        work_min, bound = f.state.mon.hand_work_min_J, f.bound
        assert work_min >= bound - 1e-9, (profile, work_min)


limits = st.floats(0.5, 50.0)


@settings(max_examples=examples(200))
@given(q=vec, ybar=vec, a=vec.map(lambda v: tuple(10 * x for x in v)), limit=limits,
       energy=st.floats(0.0, 0.1))  # fmt: skip
def test_pspm_limit_swaps_spring_energy_into_the_reservoir(
    q: Vec3, ybar: Vec3, a: Vec3, limit: float, energy: float
) -> None:
    p = master_tick_params(MasterParams(), rate_hz=2000.0, q_send_hz=500.0, hand_hz=250.0)
    K = p.passivity.K
    s0 = PSPMState(0.0, q, q, ybar, energy, 0, 0, 0.0)
    s1 = pspm_limit(p.passivity, s0, q, a, limit)

    def spring(yb: Vec3) -> float:
        return 0.5 * sum(k * (qi - yi) ** 2 for k, qi, yi in zip(K, q, yb, strict=True))

    tau = [ai - k * (qi - yi) for ai, k, qi, yi in zip(a, K, q, s1.ybar, strict=True)]
    if math.hypot(*a) < limit:
        assert math.hypot(*tau) <= limit * (1 + 1e-9) + 1e-12
    # ybar moved along the segment towards q, never past it
    sc = [(y1 - qi) / (y0 - qi) for y0, y1, qi in zip(ybar, s1.ybar, q, strict=True)
          if abs(y0 - qi) > 1e-9]  # fmt: skip
    assert (
        all(-1e-9 <= x <= 1 + 1e-9 for x in sc) and max(sc, default=0) - min(sc, default=0) < 1e-6
    )
    # the springs and the reservoir lose no energy, except what the cap drops
    before, after = spring(ybar) + energy, spring(s1.ybar) + s1.energy
    assert s1.energy >= energy - 1e-15 and s1.energy <= p.passivity.Ebar + 1e-15
    assert after <= before + 1e-12 * (1 + before)
    if s1.energy < p.passivity.Ebar - 1e-12:
        assert after == pytest.approx(before, rel=1e-9, abs=1e-12)


def test_without_pspm_the_same_check_catches_an_active_master() -> None:
    """The check can fail: feedback jumping between far set points pumps energy into the hand."""
    y_values = [(0.3, 0.0, 0.0)] * 10 + [(-0.3, 0.0, 0.0)] * 10  # a 25 Hz square wave
    f = fly_master(y_values, 0.0, 1.0, "none", 0, method="none")
    work_min, bound = f.state.mon.hand_work_min_J, f.bound
    assert work_min < 10 * bound, work_min
    f = fly_master(y_values, 0.0, 1.0, "none", 0)
    work_min_pspm, bound = f.state.mon.hand_work_min_J, f.bound
    assert work_min_pspm >= bound - 1e-9


@settings(max_examples=examples(20), deadline=None)
@given(
    qs=st.lists(st.tuples(*[st.floats(-0.12, 0.12, allow_nan=False)] * 3), min_size=1),
    hold=st.integers(1, 200),
)
def test_slave_tick_y_is_equation_27(qs: list[Vec3], hold: int) -> None:
    """y = (x' + grad phi(p)) / eta at the tick's own x' and p, near the paper's column."""
    scn = load_scenario("paper-task")
    p = build_slave(scn)
    s = slave_tick_init(p, (-0.75, 0.1, -1.0), scn.mass_init_kg)  # inside the influence
    worst = 0.0
    for k in range(len(qs) * hold):
        q = qs[k // hold]
        s, out = slave_tick(p, s, k, k % hold == 0, q)
        y27 = haptic_feedback(out.vehicles[0].v, out.refs[0].p_m, p.laws.potential, p.laws.vp)
        worst = max(worst, max(abs(a - b) for a, b in zip(out.y, y27, strict=True)))
    assert worst < 1e-9, worst


def test_y_of_27_feels_the_obstacle() -> None:
    """At rest inside the column's influence, y = grad phi(p) / eta: towards the column, so
    that the coupling holds the handle where the potential balances eta q (Sec. 4)."""
    scn = load_scenario("paper-task")
    p = build_slave(scn)
    s = slave_tick_init(p, (-0.5, 0.0, -1.0), scn.mass_init_kg)
    s, out = slave_tick(p, s, 0, True, ZERO)
    assert p.laws.potential.value(out.refs[0].p_m) > 0.0
    g = p.laws.potential.gradient(out.refs[0].p_m)
    assert out.y[0] > 1e-3 and abs(out.y[1]) < 1e-12  # south of the column: y points north
    assert out.y == pytest.approx(tuple(gi / p.laws.vp.eta_per_s for gi in g), abs=1e-15)


def test_failsafe_timeline_in_virtual_time() -> None:
    """outage-demo: both directions down from 5 s for 8 s, paper-35ms delay, no loss."""
    scn = load_scenario("paper-task")
    res = run_teleop(scn, load_profile("outage-demo"), seed=3, duration_s=16.0)
    m = res.metrics
    last_q = 5.0 + 0.050  # the last q(k) sent before 5 s arrives within the 50 ms max delay
    assert 5.0 + 1.5 < m["failsafe_hover_s"] <= last_q + 1.5 + 0.002
    assert m["failsafe_land_s"] == pytest.approx(m["failsafe_hover_s"] + 4.5, abs=0.002)
    assert 13.0 + 0.020 <= m["failsafe_resume_s"] <= 13.0 + 0.050 + 0.002  # first fresh q
    # Meanwhile the vehicle held its place, then descended at the failsafe's 0.3 m/s.
    t, x = res.series["t"], res.series["x"]
    i_h, i_l = (int(round(m[k] * 100)) for k in ("failsafe_hover_s", "failsafe_land_s"))
    assert max(abs(x[i_l - 1, j] - x[i_h + 100, j]) for j in range(3)) < 0.05
    descent = (x[i_l + 150, 2] - x[i_l + 50, 2]) / (t[i_l + 150] - t[i_l + 50])
    assert descent == pytest.approx(0.3, abs=0.03)


def test_the_failsafe_state_machine_tick_by_tick() -> None:
    p = with_failsafe(build_slave(load_scenario("paper-task")), 0.05, 0.1)
    s = slave_tick_init(p, (-1.5, 0.0, -1.0), 0.8)
    modes = []
    for k in range(300):
        fresh = k < 20 or k >= 250
        s, out = slave_tick(p, s, k, fresh, (0.01, 0.0, 0.0))
        modes.append(s.failsafe)
        assert out.failsafe_changed == (k > 0 and modes[-1] != modes[-2])
    # the last fresh q at tick 19 (19 ms): hover 50 ms later, land 100 ms later, resume at 250
    assert modes.index(Failsafe.HOVER) == 69 and modes.index(Failsafe.LAND) == 119
    assert modes[250:] == [Failsafe.NOMINAL] * 50 and set(modes[119:250]) == {Failsafe.LAND}
    assert (s.mon.hover_at_s, s.mon.land_at_s, s.mon.resume_at_s) == pytest.approx(
        (0.069, 0.119, 0.250)
    )


def test_the_operators_land_and_hold_override_a_fresh_stream() -> None:
    """With q fresh and pushing east: HOLD brings the VP to rest where it is (as fast as the
    filter (22) lets q go), LAND descends at the failsafe's speed, release follows q again;
    the link's own failsafe still wins when graver."""
    p = build_slave(load_scenario("paper-task"))
    s = slave_tick_init(p, (-1.5, 0.0, -1.0), 0.8)
    push = (0.0, 0.02, 0.0)  # east
    vp = []
    for k in range(3600):  # 3.6 s at 1 kHz
        if k == 1000:
            s = s._replace(operator=int(Failsafe.HOVER))
        if k == 2000:
            s = s._replace(operator=int(Failsafe.LAND))
        if k == 2800:
            s = s._replace(operator=int(Failsafe.NOMINAL))
        s, out = slave_tick(p, s, k, True, push)
        vp.append(out.refs[0].p_m)
        assert s.failsafe == (Failsafe.NOMINAL if k < 1000 or k >= 2800 else
                              Failsafe.HOVER if k < 2000 else Failsafe.LAND)  # fmt: skip
    east = [v[1] for v in vp]
    assert east[999] - east[500] > 0.05  # following q east
    assert abs(east[1999] - east[1900]) < 1e-4  # HOLD: at rest
    assert abs(vp[1999][2] - vp[1900][2]) < 1e-4
    sink = (vp[2700][2] - vp[2300][2]) / 0.4
    assert sink == pytest.approx(0.3, abs=0.05)  # LAND: down at the failsafe's speed (NED)
    assert east[3599] - east[3200] > 0.03  # released: east again
    # the link's failsafe is graver than HOLD: a stale stream lands even while held
    q = with_failsafe(p, 0.05, 0.1)
    s = slave_tick_init(q, (-1.5, 0.0, -1.0), 0.8)._replace(operator=int(Failsafe.HOVER))
    for k in range(200):
        s, _ = slave_tick(q, s, k, False, push)
    assert s.failsafe == Failsafe.LAND


def test_rate_division_reach_timeout_and_watchdog_of_the_master_tick() -> None:
    p = master_tick_params(
        MasterParams(),
        rate_hz=2000.0,
        q_send_hz=500.0,
        hand_hz=250.0,
        hand_timeout_s=0.01,
        feedback_stale_after_s=0.02,
    )
    s = master_tick_init(p)
    sent = []
    for k in range(200):
        fresh = k < 16
        s, out = master_tick(p, s, k, ZERO, ZERO, fresh, (1.0, 0.0, 0.0), k == 3, (0.01, 0, 0))
        sent.append(out.q_due)
        if k == 15:
            assert s.hand_m == pytest.approx((p.hand_reach_m, 0.0, 0.0))  # clamped to the reach
        if k == 10:
            assert s.feedback == Feedback.FRESH
    assert sum(sent) == 50 and s.mon.q_sent == 50  # 500 Hz of 2 kHz
    assert s.mon.hand_clamped == 2  # hand ticks 0 and 8 took the far target
    assert s.hand_m == ZERO  # released 10 ms after the last one
    assert s.feedback == Feedback.STALE and s.mon.y_taken == 1


def test_compose_builds_what_both_clocks_run() -> None:
    scn = load_scenario("paper-task")
    comp = compose(scn)
    assert comp.slave_every == 2 and comp.master.q_every == 4 and comp.slave.y_every == 2
    assert comp.master.hand_every == 8 and comp.slave.laws.q_max_m == pytest.approx(0.1)
    with pytest.raises(ValueError, match="eps"):
        bad = comp.slave.laws._replace(tracker=comp.slave.laws.tracker._replace(eps=100.0))
        build_slave(scn, laws=bad)


def test_with_a_small_eta_the_failsafe_lands_slower_not_clamped_silently() -> None:
    scn = load_scenario("paper-task")
    p = build_slave(scn)
    assert p.land_q_m == pytest.approx(0.3 / 10.0)  # 0.3 m/s at eta = 10
    slow = with_laws(p, p.laws._replace(vp=VirtualPointParams(eta_per_s=1.0)))
    assert slow.land_q_m == pytest.approx(0.9 * p.laws.q_max_m)  # 0.09 m/s: under the clamp
    s = slave_tick_init(slow, (-1.5, 0.0, -1.0), scn.mass_init_kg)
    zs = []
    for k in range(int(9.0 / slow.dt_s)):  # no q at all: hover at 1.5 s, land from 6 s
        s, out = slave_tick(slow, s, k, False, ZERO)
        zs.append(out.vehicles[0].x[2])
    rate = (zs[int(8.5 / slow.dt_s)] - zs[int(7.5 / slow.dt_s)]) / 1.0
    assert rate == pytest.approx(0.09, abs=0.01)


def test_an_outage_of_y_alone_makes_the_feedback_stale_and_leaves_the_slave_nominal(
    tmp_path,
) -> None:
    from link.profiles import load_profile as load

    text = (channel_dir() / "outage-demo.toml").read_text().replace('"both"', '"slave_to_master"')
    f = tmp_path / "y-cut.toml"
    f.write_text(text.replace('name = "outage-demo"', 'name = "y-cut"'))
    m = run_teleop(load_scenario("paper-task"), load(str(f)), seed=1, duration_s=16.0).metrics
    assert m["failsafe_hover_s"] is None and m["failsafe_land_s"] is None
    stale, back = m["feedback_stale_s"], m["feedback_resume_s"]
    assert isinstance(stale, float) and 5.0 + 1.5 < stale <= 5.05 + 1.5 + 0.001
    assert isinstance(back, float) and 13.0 < back <= 13.05 + 0.001


def channel_dir():
    from pathlib import Path

    import link

    return Path(link.__file__).parent / "profiles"


def _blend(a: float, b: float, u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return a + (b - a) * 0.5 * (1.0 - math.cos(math.pi * u))


def _hand_path(t: float) -> tuple[float, bool]:
    """A stiff hand's path: 5 Hz wiggles that saturate the damper (PSPM harvests), then a slow
    pass while y points far back (PSPM spends), over and over. Returns (x, spend phase)."""
    move, wiggle, spend = 0.1, 0.2, 0.1
    if t < move:
        return _blend(0.0, 0.02, t / move), False
    u = (t - move) % (2 * move + wiggle + spend)
    if u < wiggle:
        return 0.04 - 0.02 * math.cos(2 * math.pi * 5.0 * u), False
    u -= wiggle
    if u < move:
        return _blend(0.02, 0.005, u / move), False
    u -= move
    if u < spend:
        return _blend(0.005, -0.008, u / spend), True
    return _blend(-0.008, 0.02, (u - spend) / move), False


@pytest.mark.parametrize("K1", [40.0, 500.0, 2000.0])
def test_a_saturated_damper_is_charged_to_the_reservoir(K1: float) -> None:
    """|B q' + K1 q| beyond the 12 N limit: the force is scaled down, so the damper dissipates
    less than PSPM's D counts. Without charging the cut to the reservoir (pspm_charge) a stiff
    hand and an adversarial y extracted 0.54 J in 10 s at K1 = 2000 (E(0) = 0.05 J). The
    hand's work is summed here on the device's actual moves, and the tick's monitor agrees."""
    from master.coupling import CouplingParams
    from master.hand import HandParams

    kh = 3000.0
    laws = MasterParams(coupling=CouplingParams(K1=(K1,) * 3), hand=HandParams(K_h=kh, B_h=4.0))
    p = master_tick_params(laws, rate_hz=2000.0, q_send_hz=500.0, hand_hz=2000.0)
    dev = VirtualStylusDevice(laws.stylus)
    dev.open()
    dev.arm()
    s = master_tick_init(p)
    dt, M = p.dt_s, laws.stylus.mass_kg
    tau, work, work_min = ZERO, 0.0, 0.0
    for k in range(int(4.0 / dt)):
        t = k * dt
        q, qd = dev.read()
        x0, spend = _hand_path(t)
        x1, xm = _hand_path(t + dt)[0], _hand_path(max(t - dt, 0.0))[0]
        v, acc = (x1 - xm) / (2 * dt), (x1 - 2 * x0 + xm) / dt**2
        # the hand's target is placed so that its force makes the handle follow x(t)
        f = (
            -tau[0] + M * acc + kh * (x0 - q[0]) + 10.0 * (v - qd[0]),
            -tau[1] - kh * q[1] - 10.0 * qd[1],
            -tau[2] - kh * q[2] - 10.0 * qd[2],
        )
        hand = tuple(q[i] + (f[i] + 4.0 * qd[i]) / kh for i in range(3))
        y = (q[0] - 1.0, q[1], q[2]) if spend else q
        s, out = master_tick(p, s, k, q, qd, True, hand, k % 4 == 0, y)  # type: ignore[arg-type]
        tau = out.tau_N
        dev.apply_force(out.tau_N)
        dev.advance(dt, out.hand_N)
        work += sum(fi * (b - a) for fi, a, b in zip(out.hand_N, q, dev.state.q, strict=True))
        work_min = min(work_min, work)
        assert s.passivity.energy >= 0.0
    assert work_min >= -laws.E0_J - 1e-9, work_min
    if K1 > 100.0:
        assert s.mon.limited_ticks > 1000 and s.mon.shortfall_J > 0.0  # the case is exercised
    # the monitor sums f . dq one tick late: the same minimum up to the last tick's move
    assert s.mon.hand_work_min_J == pytest.approx(work_min, abs=1e-6)
