"""What the receivers enforce by themselves: one stream at a time, bounded q, bounded gains.

The wire decoders only say what is representable; these rules decide what is safe to act on
(README, "Security"). Real numbers throughout: streams at 500 Hz with forged samples mixed
in, Proposition 1 on the slave's own step, the master's gain bounds on its own coupling.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from channel.control import MASTER_COMMANDS, RecordError, SetCoupling, from_json
from channel.messages import LatestReceiver, Sample
from core.vec import clamp_norm
from master.node import GAIN_BOUNDS, _gains_update
from master.tick import MasterParams, MasterTickParams, master_tick_params
from slave.potential import check_proposition1, eta_limit
from slave.tick import slave_init, slave_step
from tests.tiers import examples
from world.scenario import load_scenario

RATE_HZ = 500.0
PERIOD_S = 1.0 / RATE_HZ


def real_stream(rx: LatestReceiver, epoch: int, seqs: range, t0: float = 0.0) -> list[bool]:
    """Feed seqs of one sender at RATE_HZ (arriving 20 ms after sending); accept flags."""
    return [
        rx.accept(Sample(n, t0 + n * PERIOD_S, (0.0, 0.0, 0.0), epoch), t0 + n * PERIOD_S + 0.02)
        for n in seqs
    ]


def test_a_sequence_number_near_2_63_is_dropped_and_the_real_stream_goes_on() -> None:
    rx = LatestReceiver(max_rate_hz=2 * RATE_HZ)
    assert all(real_stream(rx, 7, range(0, 100)))
    forged = Sample(2**63 - 1, 0.0, (10.0, 0.0, 0.0), 7)
    assert not rx.accept(forged, 99 * PERIOD_S + 0.021)
    assert rx.jumped == 1
    assert all(real_stream(rx, 7, range(100, 200)))
    assert rx.latest is not None and rx.latest.seq == 199


def test_another_epoch_is_refused_while_the_stream_is_live_and_taken_up_after_silence() -> None:
    rx = LatestReceiver(max_rate_hz=2 * RATE_HZ, switch_after_s=0.5)
    real_stream(rx, 1, range(0, 50))
    t_last = 49 * PERIOD_S + 0.02
    assert not rx.accept(Sample(0, 0.0, (0.0, 0.0, 0.0), 2), t_last + 0.1)
    assert rx.foreign == 1
    # The first sender stops (a restart): its successor numbers from 0 under a new epoch.
    assert not rx.accept(Sample(0, 0.0, (0.0, 0.0, 0.0), 2), t_last + 0.49)
    assert rx.accept(Sample(1, 0.0, (0.0, 0.0, 0.0), 2), t_last + 0.51)
    assert rx.switches == 1 and rx.latest is not None and rx.latest.epoch == 2


@settings(max_examples=examples(200), deadline=None)
@given(
    jump=st.integers(1, 2**62),
    forged_epoch_same=st.booleans(),
    forged_at=st.integers(10, 400),
    replay=st.booleans(),
)
def test_no_single_forged_sample_locks_the_real_sender_out(
    jump: int, forged_epoch_same: bool, forged_at: int, replay: bool
) -> None:
    """After any one forged sample, the real stream is accepted again within 0.5 s + 2 periods."""
    rx = LatestReceiver(max_rate_hz=2 * RATE_HZ, switch_after_s=0.5)
    real_stream(rx, 11, range(0, forged_at))
    t_f = (forged_at - 1) * PERIOD_S + 0.02
    seq = forged_at - 1 - min(jump, forged_at - 1) if replay else forged_at - 1 + jump
    epoch = 11 if forged_epoch_same else 12
    rx.accept(Sample(seq, t_f, (10.0, 0.0, 0.0), epoch), t_f + 1e-4)
    flags = real_stream(rx, 11, range(forged_at, forged_at + 1000))
    first_after = next(i for i in range(len(flags)) if all(flags[i:]))
    assert first_after * PERIOD_S <= 0.5 + 2 * PERIOD_S
    assert rx.latest is not None and rx.latest.seq == forged_at + 999 and rx.latest.epoch == 11


def test_rate_bound_leaves_a_lossy_reordered_stream_alone() -> None:
    """81 % loss and 400-600 ms of jitter: the guarded receiver accepts what the plain one does."""
    import random

    rng = random.Random(3)
    arrivals = [
        (n * PERIOD_S + rng.uniform(0.4, 0.6), n) for n in range(5000) if rng.random() > 0.81
    ]
    arrivals.sort()
    plain, guarded = LatestReceiver(), LatestReceiver(max_rate_hz=2 * RATE_HZ)
    for t, n in arrivals:
        s = Sample(n, n * PERIOD_S, (0.0, 0.0, 0.0), 5)
        assert plain.accept(s, t) == guarded.accept(s, t)
    assert guarded.jumped == guarded.switches == guarded.foreign == 0


@given(
    v=st.tuples(*[st.floats(-1e6, 1e6, allow_nan=False)] * 3),
    limit=st.floats(1e-3, 10.0),
)
def test_clamp_norm_keeps_direction_and_bounds_the_norm(v, limit) -> None:
    out, clamped = clamp_norm(v, limit)
    n, n_out = math.sqrt(sum(x * x for x in v)), math.sqrt(sum(x * x for x in out))
    assert n_out <= limit * (1 + 1e-12)
    assert clamped == (n > limit)
    if not clamped:
        assert out == v
    else:
        assert n_out == pytest.approx(limit, rel=1e-12)
        assert sum(a * b for a, b in zip(v, out, strict=True)) > 0


def test_clamp_norm_zeroes_a_non_finite_vector() -> None:
    assert clamp_norm((math.inf, 0.0, 0.0), 0.1) == ((0.0, 0.0, 0.0), True)
    assert clamp_norm((math.nan, 0.0, 0.0), 0.1) == ((0.0, 0.0, 0.0), True)


def test_a_10_m_q_cannot_push_the_vehicle_into_the_column() -> None:
    """The attack of the issue: |q| = 10 m aimed at the column, held for 20 s, at 1 kHz."""
    scn = load_scenario("paper-task")
    params = scn.slave
    standoff = check_proposition1(params.potential, params.vp.eta_per_s, params.q_max_m)
    ss = slave_init(params, scn.start, scn.mass_init_kg)
    q = (10.0, 0.0, 0.0)  # start (-1.5, 0, -1) north of it lies the column at the origin
    clearance, clamped = math.inf, 0
    for _ in range(20_000):
        ss, out = slave_step(params, ss, q, 1e-3)
        clamped += out.q_clamped
        clearance = min(clearance, params.potential.clearance(ss.vehicle.x))
        vp_clearance = params.potential.clearance(ss.vp.p_m)
        assert vp_clearance >= standoff - 1e-6
    assert clamped == 20_000
    assert clearance > 0.5 * standoff  # the vehicle tracks the VP within millimetres
    speed = math.sqrt(sum(v * v for v in ss.vehicle.v))
    assert speed < 0.2  # at rest against the potential, not at 22 m/s through it


def test_eta_limit_is_where_condition_25_still_holds() -> None:
    params = load_scenario("paper-task").slave
    e = eta_limit(params.potential, params.q_max_m)
    check_proposition1(params.potential, e, params.q_max_m)
    check_proposition1(params.potential, e / 0.9 * 0.999, params.q_max_m)
    with pytest.raises(ValueError, match="Proposition 1"):
        check_proposition1(params.potential, e / 0.9 * 1.001, params.q_max_m)


def _gain_change(body: dict[str, object]) -> MasterTickParams | str:
    """What the master makes of a set_coupling message: the codec first, then the bounds."""
    try:
        cmd = from_json({"type": "set_coupling", **body}, MASTER_COMMANDS)
    except RecordError as exc:
        return str(exc)
    assert isinstance(cmd, SetCoupling)
    params = master_tick_params(MasterParams(), rate_hz=2000.0, q_send_hz=500.0, hand_hz=250.0)
    return _gains_update(params, cmd)


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ({"K_N_per_m": math.inf}, "finite"),
        ({"K1_N_per_m": "40"}, "K1_N_per_m must be a number"),
        ({"B_Ns_per_m": True}, "B_Ns_per_m must be a number"),
        ({"K_N_per_m": 1e6}, "outside"),
        ({"B_Ns_per_m": 0.0}, "outside"),
        ({"B_Ns_per_m": 0.1, "K_N_per_m": 2000.0}, "too small"),
        ({"K_N_per_m": 100.0, "evil": 1}, "evil is not a known key"),
        ({"K_N_per_m": 100.0, "path": "/etc/passwd"}, "path is not a known key"),
    ],
)
def test_gain_changes_outside_the_bounds_are_refused_with_a_reason(
    body: dict[str, object], reason: str
) -> None:
    out = _gain_change(body)
    assert isinstance(out, str) and reason in out, out


def test_gain_changes_inside_the_bounds_are_taken() -> None:
    out = _gain_change({"K_N_per_m": 300.0, "K1_N_per_m": 20.0, "B_Ns_per_m": 6.0})
    assert isinstance(out, MasterTickParams)
    assert (out.laws.coupling.K, out.laws.coupling.K1, out.laws.coupling.B) == (
        (300.0,) * 3,
        (20.0,) * 3,
        (6.0,) * 3,
    )
    assert set(GAIN_BOUNDS) == {"K", "K1", "B"}
