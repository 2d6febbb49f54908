"""The group's laws (docs/equations.md 14): the pair and formation terms of Phi against finite
differences (gradient, the Hessian's coupling blocks, its rate), the group kinematics against
finite differences along the motion, one VP bit for bit the lone VP's laws in both runtimes,
and the avoidance condition: refused where it fails, kept by the VPs where it holds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.jit import compiled, jit_enabled
from slave.group import (
    GroupParams,
    centred,
    check_avoidance,
    formation_error_m,
    group_gradient,
    group_hessian_rate_times,
    group_hessian_times,
    group_value,
    least_pair_distance_m,
    pair_distance_m,
)
from slave.leash import NO_DESCENT, DescentCommand
from slave.potential import ColumnObstacle, PotentialSum, SphereObstacle
from slave.smoothing_filter import FilterOutput, FilterParams, FilterState
from slave.smoothing_filter import step as filter_step
from slave.virtual_point import (
    VirtualPointParams,
    derivatives,
    group_derivatives,
    taylor_step,
)
from tests.tiers import examples

H = 1e-6
SQUARE = centred(((0.4, 0.4, 0.0), (0.4, -0.4, 0.0), (-0.4, -0.4, 0.0), (-0.4, 0.4, 0.0)))
GROUP = GroupParams(avoid_gain=400.0, avoid_distance_m=0.6, formation_gain=2.0, offsets_m=SQUARE)
FIELD = PotentialSum(
    (ColumnObstacle((0.0, 0.0)), SphereObstacle((1.2, 0.3, -1.0), radius_m=0.2, influence_m=0.5))
)

coord = st.floats(-0.5, 0.5, allow_nan=False)
vec = st.tuples(coord, coord, coord)


def _flat(vs):
    return np.array(vs, dtype=float).reshape(-1)


def _vecs(a):
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    return tuple((float(r[0]), float(r[1]), float(r[2])) for r in a)


def _close_group(seed: int, n: int = 4, spread: float = 0.35):
    """n points close enough that every pair lies within the avoidance's reach."""
    rng = np.random.default_rng(seed)
    return _vecs(rng.uniform(-spread, spread, (n, 3)) + np.array([1.0, 0.5, -1.0]))


@pytest.mark.parametrize("seed", range(6))
def test_the_gradient_is_the_derivative_of_the_value(seed):
    ps = _close_group(seed)
    x = _flat(ps)
    fd = np.zeros_like(x)
    for k in range(x.size):
        d = np.zeros_like(x)
        d[k] = H
        fd[k] = (group_value(GROUP, _vecs(x + d)) - group_value(GROUP, _vecs(x - d))) / (2 * H)
    assert np.allclose(_flat(group_gradient(GROUP, ps)), fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("seed", range(6))
def test_the_hessian_blocks_coupling_the_vps_are_the_gradients_derivative(seed):
    """sum_j H_ij w_j along any w, the off-diagonal blocks included (each VP's gradient moves
    with the others)."""
    ps = _close_group(seed)
    ws = _close_group(seed + 100, spread=1.0)
    x, w = _flat(ps), _flat(ws)
    fd = (
        _flat(group_gradient(GROUP, _vecs(x + H * w)))
        - _flat(group_gradient(GROUP, _vecs(x - H * w)))
    ) / (2 * H)
    assert np.allclose(_flat(group_hessian_times(GROUP, ps, ws)), fd, rtol=1e-5, atol=1e-6)
    # and the blocks one by one: moving VP 2 alone moves VP 0's gradient by H_02 w_2
    only = tuple(v if k == 2 else (0.0, 0.0, 0.0) for k, v in enumerate(ws))
    block = group_hessian_times(GROUP, ps, only)
    assert np.linalg.norm(block[0]) > 0.0


@pytest.mark.parametrize("seed", range(6))
def test_the_hessian_rate_is_the_hessians_derivative_along_the_motion(seed):
    ps = _close_group(seed)
    vs = _close_group(seed + 200, spread=1.0)
    ws = _close_group(seed + 300, spread=1.0)
    x, v = _flat(ps), _flat(vs)
    hp = _flat(group_hessian_times(GROUP, _vecs(x + 1e-5 * v), ws))
    hm = _flat(group_hessian_times(GROUP, _vecs(x - 1e-5 * v), ws))
    fd = (hp - hm) / 2e-5
    got = _flat(group_hessian_rate_times(GROUP, ps, vs, ws))
    assert np.allclose(got, fd, rtol=1e-5, atol=1e-5)


@settings(max_examples=examples(60), deadline=None)
@given(st.lists(vec, min_size=2, max_size=6))
def test_the_group_terms_are_internal_forces_and_never_negative(points):
    """sum_i dPhi/dp_i of pairs and formation is zero (each push has its reaction), and
    Psi + F >= 0: the command moves the group's mean, the group's terms never do."""
    ps = tuple((float(a), float(b), float(c)) for a, b, c in points)
    g = GroupParams(300.0, 0.5, 1.5, centred([(0.1 * k, 0.0, 0.0) for k in range(len(ps))]))
    total = np.sum(np.array(group_gradient(g, ps)), axis=0)
    assert np.allclose(total, 0.0, atol=1e-9)
    assert group_value(g, ps) >= 0.0


def _filt(seed):
    rng = np.random.default_rng(seed)
    q, qd, qa = (tuple(float(x) for x in rng.uniform(-s, s, 3)) for s in (0.08, 0.3, 3.0))
    return FilterOutput(q, qd, qa)


def _descent(seed):
    rng = np.random.default_rng(seed)
    return DescentCommand(float(rng.uniform(0.2, 0.6)), 0.5, float(rng.uniform(0.2, 0.9)), 1.3)


@pytest.mark.parametrize("seed", range(5))
def test_the_group_kinematics_are_21_23_24_along_the_motion(seed):
    """p'' is the rate of p' and p''' the rate of p'' along the group's own motion (the VPs at
    p + h p', the filter at qbar + h qbar'), every VP pushed by the others."""
    ps = _close_group(seed)
    filts = tuple(_filt(seed * 10 + i) for i in range(4))
    # (the descent limit's rates are its own, tested with one VP: tests/test_virtual_point.py)
    descents = (NO_DESCENT,) * 4
    params, decel = VirtualPointParams(8.0), 2.0
    refs = group_derivatives(ps, filts, FIELD, GROUP, params, descents, decel)

    def moved(h, order):
        p2 = tuple(
            tuple(float(ps[i][k] + h * refs[i].p_dot_m_s[k]) for k in range(3)) for i in range(4)
        )
        f2 = tuple(
            FilterOutput(
                tuple(f.qbar_m[k] + h * f.qbar_dot_m_s[k] for k in range(3)),
                tuple(f.qbar_dot_m_s[k] + h * f.qbar_ddot_m_s2[k] for k in range(3)),
                f.qbar_ddot_m_s2,
            )
            for f in filts
        )
        out = group_derivatives(p2, f2, FIELD, GROUP, params, descents, decel)
        return np.array([r.p_dot_m_s if order == 1 else r.p_ddot_m_s2 for r in out])

    h = 1e-6
    acc = (moved(h, 1) - moved(-h, 1)) / (2 * h)
    jerk = (moved(h, 2) - moved(-h, 2)) / (2 * h)
    for i in range(4):
        assert np.allclose(refs[i].p_ddot_m_s2, acc[i], rtol=1e-6, atol=1e-5)
        assert np.allclose(refs[i].p_dddot_m_s3, jerk[i], rtol=1e-6, atol=1e-3)


RUNTIMES = [pytest.param(False, id="cpython")]
if jit_enabled():
    RUNTIMES.append(pytest.param(True, id="compiled"))


@pytest.mark.parametrize("fast", RUNTIMES)
@pytest.mark.parametrize("seed", range(8))
def test_one_vp_is_the_lone_vps_laws_to_the_last_bit(fast, seed):
    """A group of one adds nothing: its VP's p', p'', p''' are those of `derivatives`, bit for
    bit, near obstacles and under the descent limit alike, in both runtimes."""
    rng = np.random.default_rng(seed)
    p = tuple(float(x) for x in rng.uniform(-0.6, 0.6, 3))
    filt, descent = _filt(seed), (_descent(seed) if seed % 2 else NO_DESCENT)
    one = GroupParams(400.0, 0.6, 2.0)
    params = VirtualPointParams(9.0)
    fn = compiled(group_derivatives) if fast else group_derivatives
    (ref,) = fn((p,), (filt,), FIELD, one, params, (descent,), 1.7)
    lone = derivatives(p, filt, FIELD, params, descent, 1.7)
    assert ref == lone


@pytest.mark.skipif(not jit_enabled(), reason="numba is not installed")
def test_the_compiled_group_is_the_cpython_group_to_the_last_bit():
    ps = _close_group(3)
    filts = tuple(_filt(30 + i) for i in range(4))
    descents = (NO_DESCENT, _descent(3), NO_DESCENT, _descent(4))
    args = (ps, filts, FIELD, GROUP, VirtualPointParams(8.0), descents, 2.0)
    assert compiled(group_derivatives)(*args) == group_derivatives(*args)


def test_the_group_record_refuses_bad_terms():
    with pytest.raises(ValueError, match="sum to zero"):
        GroupParams(100.0, 0.5, 1.0, ((0.1, 0.0, 0.0), (0.1, 0.0, 0.0)))
    with pytest.raises(ValueError, match="avoid_distance_m must be > 0"):
        GroupParams(100.0, 0.0)
    with pytest.raises(ValueError, match="formation_gain must be finite"):
        GroupParams(100.0, 0.5, math.nan)
    with pytest.raises(ValueError, match="1 to 16 vehicles"):
        GroupParams(offsets_m=((0.0, 0.0, 0.0),) * 17)
    assert centred(((1.0, 0.0, 0.0), (3.0, 2.0, 0.0))) == ((-1.0, -1.0, 0.0), (1.0, 1.0, 0.0))


def test_the_avoidance_condition_names_the_pair_and_the_numbers():
    weak = GroupParams(5.0, 0.5, 0.0, centred([(0.0, 0.0, 0.0), (0.6, 0.0, 0.0)]))
    with pytest.raises(
        ValueError, match=r"^vehicles\[0\] and vehicles\[1\]: the avoidance's push .* 0.625 m/s"
    ):
        check_avoidance(weak, 10.0, 0.1, 0.1, 0.3)
    # strong enough, but the VPs' distance less two leashes is short of the separation asked
    with pytest.raises(
        ValueError, match=r"^vehicles\[0\] and vehicles\[1\]: their VPs keep \d+ mm apart"
    ):
        check_avoidance(GROUP._replace(offsets_m=SQUARE[:2] and centred(SQUARE[:2])), 10.0, 0.1,
                        0.1, 0.5)  # fmt: skip
    kept = check_avoidance(GROUP, 10.0, 0.1, 0.1, 0.0)
    d = pair_distance_m(GROUP, 0, 2, 10.0, 0.1)
    assert 0.0 < d < 0.6
    # at d the push meets N eta q_max and the formation's pull
    r02 = math.dist(SQUARE[0], SQUARE[2])
    assert 400.0 * (0.6 - d) ** 3 == pytest.approx(4 * 1.0 + 2.0 * (d + r02), rel=1e-9)
    assert kept <= d - 0.2 + 1e-12


def _fly_vps(group, potential, starts, qs, eta=10.0, q_max=0.1, dt=1e-3, hold=40):
    """The VPs alone under (21)-(24) and the filter (22), each q held for `hold` periods; the
    least pair distance and the least clearance seen."""
    filt_p, vp_p = FilterParams(), VirtualPointParams(eta)
    f = FilterState()
    ps = starts
    least, clear = least_pair_distance_m(ps), math.inf
    n = len(ps)
    for q in qs:
        qn = np.array(q, dtype=float)
        norm = np.linalg.norm(qn)
        qc = tuple(float(x) for x in (qn if norm <= q_max else qn * (q_max / norm)))
        for _ in range(hold):
            f, fout = filter_step(f, qc, dt, filt_p)
            refs = group_derivatives(
                ps, (fout,) * n, potential, group, vp_p, (NO_DESCENT,) * n, 0.0
            )
            ps = tuple(taylor_step(r, dt).p_m for r in refs)
            least = min(least, least_pair_distance_m(ps))
            clear = min(clear, min(potential.clearance(p) for p in ps))
    return least, clear


@settings(max_examples=examples(25), deadline=None)
@given(
    st.lists(st.tuples(*(st.floats(-0.1, 0.1),) * 3), min_size=4, max_size=12),
    st.integers(0, 10_000),
)
def test_vps_meeting_the_condition_never_come_closer_than_it_states(qs, seed):
    """Any in-bounds q sequence, from random starts no closer than the stated distance: no
    two VPs come closer than `pair_distance_m` (the tolerance: the integration's)."""
    rng = np.random.default_rng(seed)
    group = GROUP
    d_star = min(pair_distance_m(group, i, j, 10.0, 0.1) for i in range(4) for j in range(i + 1, 4))
    while True:
        starts = _vecs(rng.uniform(-0.5, 0.5, (4, 3)) + np.array([1.5, 1.5, -1.0]))
        if least_pair_distance_m(starts) >= d_star:
            break
    least, clear = _fly_vps(group, FIELD, starts, qs)
    assert least >= d_star - 1e-3, (least, d_star)
    assert clear > 0.0


def test_the_formation_error_is_zero_in_formation_and_grows_out_of_it():
    ps = tuple((1.0 + r[0], 2.0 + r[1], -1.0 + r[2]) for r in SQUARE)
    assert formation_error_m(GROUP, ps) == pytest.approx(0.0, abs=1e-15)
    moved = ((ps[0][0] + 0.2, ps[0][1], ps[0][2]),) + ps[1:]
    # one VP 0.2 m out: the centre moves 0.05 m, the errors are 0.15 and 3 x 0.05
    assert formation_error_m(GROUP, moved) == pytest.approx(math.sqrt((0.15**2 + 3 * 0.05**2) / 4))


def test_a_group_pressed_into_the_column_keeps_its_distances_and_clearance():
    """The whole group driven at q_max into the column for 4 s (the formation and the
    neighbours pass every command on to the VPs in front): the pairs keep the stated distance,
    every VP its clearance from the column."""
    starts = tuple((1.2 + r[0], 0.05 + r[1], -1.0 + r[2]) for r in SQUARE)
    d_star = min(pair_distance_m(GROUP, i, j, 10.0, 0.1) for i in range(4) for j in range(i + 1, 4))
    least, clear = _fly_vps(GROUP, FIELD, starts, [(-0.1, 0.0, 0.0)] * 4, hold=1000)
    assert d_star - 1e-3 <= least < 0.75, (least, d_star)
    assert clear > 0.0


# -- the group in the slave tick and in virtual time ------------------------------------------

from quadteleop.compose import build_slave  # noqa: E402
from slave.tick import slave_tick, slave_tick_init  # noqa: E402
from world.scenario import load_scenario, scenario_from_dict  # noqa: E402


def _group_task_tick():
    scn = load_scenario("group-task")
    return scn, build_slave(scn)


@pytest.mark.slow
@settings(max_examples=examples(12), deadline=None)
@given(
    st.lists(st.tuples(*(st.floats(-0.1, 0.1),) * 3), min_size=3, max_size=8),
    st.integers(0, 10_000),
)
def test_a_group_under_any_q_keeps_its_distances_and_every_vehicle_its_clearance(qs, seed):
    """The packaged group's slave tick from random starts in the air (its pairs no closer than
    the stated distance, outside the obstacles' reach), any in-bounds q sequence: the VPs keep
    (25g)'s distance, the vehicles `separation_m`, and every vehicle its clearance."""
    scn, p = _group_task_tick()
    rng = np.random.default_rng(seed)
    g = p.group
    d_star = min(
        pair_distance_m(g, i, j, 5.0, p.laws.q_max_m) for i in range(4) for j in range(i + 1, 4)
    )
    pot = p.laws.potential
    while True:
        centre = rng.uniform([-1.0, -1.0, -1.5], [1.0, 2.0, -0.8])
        starts = _vecs(np.array(g.offsets_m) * rng.uniform(0.6, 1.2) + centre)
        if least_pair_distance_m(starts) >= d_star and all(not pot.active(x) for x in starts):
            break
    s = slave_tick_init(p, starts, (0.8, 0.8, 0.8, 0.9))
    least_vp = least_x = clear = math.inf
    k = 0
    for q in qs:
        for _ in range(250):
            s, out = slave_tick(p, s, k, k % 2 == 0, q)
            k += 1
            least_vp = min(least_vp, least_pair_distance_m([r.p_m for r in out.refs]))
            least_x = min(least_x, least_pair_distance_m([v.x for v in out.vehicles]))
            clear = min(clear, min(pot.clearance(v.x) for v in out.vehicles))
    assert least_vp >= d_star - 1e-3, (least_vp, d_star)
    assert least_x >= g.separation_m, least_x
    assert clear > 0.1, clear  # the reserve is 0.12 m outside the VP's standoff


def test_a_group_of_one_flies_the_lone_vehicle_to_the_last_digit():
    """The paper task with its vehicle given as a group of one ([[vehicles]]): every metric
    the lone vehicle reports is the same, to the last digit."""
    from link.profiles import load_profile
    from quadteleop.cosim import run_teleop
    from world.scenario import scenario_to_dict

    scn = load_scenario("paper-task")
    doc = scenario_to_dict(scn)
    start = doc.pop("start")
    doc["vehicles"] = [{"start": start}]
    one = scenario_from_dict(doc)
    profile = load_profile("none")
    a = run_teleop(scn, profile, duration_s=6.0, jit=False).metrics
    b = run_teleop(one, profile, duration_s=6.0, jit=False).metrics
    clock = {"wall_time_s", "wall_loop_s", "wall_draws_s", "real_time_factor"}
    for key, value in a.items():
        if key not in clock:
            assert b[key] == value or (value != value and b[key] != b[key]), key
    assert b["vehicles"] == 1 and b["vehicle_distance_min_m"] == math.inf


@pytest.mark.slow
def test_the_group_task_flies_in_formation_through_the_gap_and_lands_each_on_its_pad():
    """group-task, compiled, on paper-35ms: every goal, each vehicle on its own pad, the
    vehicles apart and clear, the formation squeezed in the gap and whole again."""
    from link.profiles import load_profile
    from quadteleop.cosim import run_teleop

    scn = load_scenario("group-task")
    r = run_teleop(scn, load_profile(scn.channel))
    m = r.metrics
    assert m["task_completed"] and m["goals_reached"] == 6, m
    assert m["vehicles_on_their_pads"] == 4
    assert m["task_time_s"] < 60.0
    assert 0.15 <= m["vehicle_distance_min_m"] < 0.7  # squeezed (0.8 m in formation)
    assert m["min_clearance_m"] > 0.15
    assert m["formation_error_rms_m"] < 0.05
    x = r.series["fleet_x"]
    assert x.shape[1:] == (4, 3)


@pytest.mark.slow  # (it compiles the group's kernels)
@pytest.mark.skipif(not jit_enabled(), reason="numba is not installed")
def test_the_group_in_virtual_time_is_the_same_in_both_runtimes():
    """Three seconds of group-task on paper-35ms: compiled and CPython agree to the last
    digit."""
    from link.profiles import load_profile
    from quadteleop.cosim import run_teleop

    scn = load_scenario("group-task")
    profile = load_profile(scn.channel)
    a = run_teleop(scn, profile, duration_s=3.0, jit=False).metrics
    b = run_teleop(scn, profile, duration_s=3.0, jit=True).metrics
    clock = {"wall_time_s", "wall_loop_s", "wall_draws_s", "real_time_factor", "jit"}
    assert {k: v for k, v in a.items() if k not in clock} == {
        k: v for k, v in b.items() if k not in clock
    }


def test_a_group_scenario_reads_back_from_what_it_writes():
    """scenario_to_dict then scenario_from_dict: group-task, its waypoints and vehicles."""
    import json

    from world.scenario import scenario_to_dict

    scn = load_scenario("group-task")
    doc = json.loads(json.dumps(scenario_to_dict(scn)))
    assert scenario_from_dict(doc) == scn
    assert "start" not in doc and len(doc["vehicles"]) == 4


@pytest.mark.slow
def test_the_failsafe_hovers_then_lands_every_vehicle_without_collisions():
    """The link goes silent with the group in flight, moving toward the column: at 1.5 s
    every VP stops (hover), at 6 s the group descends; every vehicle ends on the ground, no
    two closer than separation_m, none near an obstacle."""
    from core.modes import Failsafe

    scn, p = _group_task_tick()
    starts = tuple((r[0] - 0.3, r[1] - 0.9, -1.0) for r in p.group.offsets_m)
    s = slave_tick_init(p, starts, (0.8, 0.8, 0.8, 0.9))
    least_x = clear = math.inf
    modes = []
    for k in range(16_000):
        fresh = k < 2000  # 2 s of the stylus pushed north-east, then nothing
        s, out = slave_tick(p, s, k, fresh, (0.07, 0.05, 0.0))
        least_x = min(least_x, least_pair_distance_m([v.x for v in out.vehicles]))
        clear = min(clear, min(p.laws.potential.clearance(v.x) for v in out.vehicles))
        modes.append(s.failsafe)
    assert s.mon.hover_at_s == pytest.approx(2.0 - 1e-3 + 1.5, abs=2e-3)
    assert s.mon.land_at_s == pytest.approx(2.0 - 1e-3 + 6.0, abs=2e-3)
    assert modes[-1] == int(Failsafe.LAND)
    for v in s.laws:
        assert v.vehicle.x[2] >= 0.0 and abs(v.vehicle.v[2]) < 0.01  # down, at rest
    assert least_x >= p.group.separation_m and clear > 0.1, (least_x, clear)


@pytest.mark.slow
def test_the_path_figure_draws_every_vehicle_and_the_formations_centre(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from link.profiles import load_profile
    from quadteleop.cosim import run_teleop
    from quadteleop.figures import teleop_figures

    scn = load_scenario("group-task")
    res = run_teleop(scn, load_profile("none"), duration_s=2.0, jit=False)
    assert res.series["fleet_x"].shape[1:] == (4, 3)
    written = teleop_figures(res, scn, tmp_path)
    assert [p.name for p in written][0].endswith("_path3d.png") and written[0].stat().st_size > 0
