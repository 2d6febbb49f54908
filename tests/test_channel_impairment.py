"""Impairment models: realised statistics, determinism, ordering, duplication, the link."""

import math
import random
import statistics
import warnings
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import truncnorm

from channel.messages import LatestReceiver, Sample
from link.impairment import (
    BernoulliLoss,
    ConstantDelay,
    GilbertElliottLoss,
    ImpairedLink,
    Impairment,
    NoLoss,
    Outage,
    OutageSchedule,
    TraceDelay,
    TruncatedNormalDelay,
    UniformDelay,
    in_outage,
    read_trace_ms,
)
from link.profiles import load_profile
from tests.tiers import examples

N = 200_000
PERIOD_S = 0.002  # q(k) and y(k) are sent at 500 Hz (README scenario defaults)


def run_stream(impairment: Impairment, n: int = N) -> tuple[LatestReceiver, ImpairedLink[Sample]]:
    """Send n samples at 500 Hz through a link; receive every copy at its delivery time."""
    link: ImpairedLink[Sample] = ImpairedLink(impairment)
    rx = LatestReceiver()
    for k in range(n):
        t = k * PERIOD_S
        link.send(t, Sample(k, t, ()))
        for t_recv, s in link.pop_due_timed(t):
            rx.accept(s, t_recv)
    for t_recv, s in link.pop_due_timed(math.inf):
        rx.accept(s, t_recv)
    return rx, link


# the paper's channels (docs/equations.md, section 11):
# (profile, lo_ms, hi_ms, mean_ms, std_ms, loss)
PAPER = [
    ("paper-35ms", 20.0, 50.0, 35.0, 6.1, 0.5962),
    ("paper-500ms", 400.0, 600.0, 500.1, 40.8, 0.8124),
]


@pytest.mark.parametrize(("name", "lo_ms", "hi_ms", "mean_ms", "std_ms", "loss"), PAPER)
def test_paper_profiles_realise_the_spec_delay(
    name: str, lo_ms: float, hi_ms: float, mean_ms: float, std_ms: float, loss: float
) -> None:
    # 200k delays drawn by the profile's own model (a stream of 200k sends delivers only
    # 38k copies under 81 % loss: too few for a 0.3 ms tolerance on a 40.8 ms std).
    model, rng = load_profile(name).build(seed=1).delay, random.Random(1)
    xs_ms = [model.sample_s(rng) * 1e3 for _ in range(N)]
    assert lo_ms <= min(xs_ms) and max(xs_ms) <= hi_ms
    assert abs(statistics.fmean(xs_ms) - mean_ms) < 0.3
    assert abs(statistics.pstdev(xs_ms) - std_ms) < 0.3


@pytest.mark.parametrize(("name", "lo_ms", "hi_ms", "mean_ms", "std_ms", "loss"), PAPER)
def test_paper_profiles_realise_the_spec_loss_end_to_end(
    name: str, lo_ms: float, hi_ms: float, mean_ms: float, std_ms: float, loss: float
) -> None:
    rx, link = run_stream(load_profile(name).build(seed=1))
    assert abs(link.dropped / link.sent - loss) < 0.005
    # The receiver's own estimates, from sequence numbers alone, agree.
    assert abs(rx.loss_rate(sent_count=N) - loss) < 0.005
    assert abs(rx.loss_rate() - loss) < 0.005
    assert rx.duplicate == 0 and link.duplicated == 0
    # Delays measured at the receiver (recv - send) stay within the profile's range, and
    # their mean within 4 standard errors of the profile's.
    d = rx.delay_stats()
    assert d.count == link.sent - link.dropped
    assert lo_ms <= d.min_s * 1e3 and d.max_s * 1e3 <= hi_ms
    assert abs(d.mean_s * 1e3 - mean_ms) < 4.0 * std_ms / math.sqrt(d.count)


@pytest.mark.parametrize(("name", "lo_ms", "hi_ms", "mean_ms", "std_ms", "loss"), PAPER)
def test_naive_normal_would_miss_the_std(
    name: str, lo_ms: float, hi_ms: float, mean_ms: float, std_ms: float, loss: float
) -> None:
    # Why the solve is needed: N(mean, std) truncated to [lo, hi] realises a smaller std,
    # by more than the tolerance the previous test allows.
    a, b = (lo_ms - mean_ms) / std_ms, (hi_ms - mean_ms) / std_ms
    naive_std = float(truncnorm.std(a, b, loc=mean_ms, scale=std_ms))
    assert std_ms - naive_std > 0.3
    model = TruncatedNormalDelay(mean_ms, std_ms, lo_ms, hi_ms)
    solved_std = truncnorm.std(
        (model.lo_s - model.mu_s) / model.sigma_s,
        (model.hi_s - model.mu_s) / model.sigma_s,
        loc=model.mu_s,
        scale=model.sigma_s,
    )
    assert solved_std == pytest.approx(std_ms / 1e3, rel=1e-9)


def test_truncated_normal_rejects_unreachable_moments() -> None:
    with pytest.raises(ValueError, match="std_ms = 8.7 is not reachable"):
        TruncatedNormalDelay(35.0, 8.7, 20.0, 50.0)  # above the uniform's 8.66 ms
    with pytest.raises(ValueError, match="std_ms = 2 is not reachable"):
        TruncatedNormalDelay(21.0, 2.0, 20.0, 50.0)  # too spread that close to a bound
    with pytest.raises(ValueError, match="mean_ms must lie"):
        TruncatedNormalDelay(60.0, 1.0, 20.0, 50.0)


def test_truncated_normal_far_in_a_tail_is_sampled_inside_its_bounds() -> None:
    # mean close to the lower bound: the underlying normal's mu lies below lo (reflected case).
    model = TruncatedNormalDelay(20.9, 0.8, 20.0, 50.0)
    assert model.mu_s < model.lo_s
    rng = random.Random(3)
    xs = [model.sample_s(rng) for _ in range(50_000)]
    assert min(xs) >= 0.020 and max(xs) <= 0.050
    assert statistics.fmean(xs) == pytest.approx(0.0209, abs=2e-5)
    assert statistics.pstdev(xs) == pytest.approx(0.0008, abs=2e-5)


def test_degenerate_truncated_normal_is_constant() -> None:
    model = TruncatedNormalDelay(30.0, 0.0, 20.0, 50.0)
    assert model.sample_s(random.Random(0)) == 0.03


def test_uniform_delay_statistics() -> None:
    model, rng = UniformDelay(400.0, 600.0), random.Random(7)
    xs = [model.sample_s(rng) for _ in range(N)]
    assert 0.4 <= min(xs) and max(xs) <= 0.6
    assert statistics.fmean(xs) == pytest.approx(0.5, abs=3e-4)
    assert statistics.pstdev(xs) == pytest.approx(0.2 / math.sqrt(12.0), abs=3e-4)


def test_constant_delay_and_no_loss_deliver_exactly() -> None:
    imp = Impairment(ConstantDelay(25.0), NoLoss(), seed=0)
    assert imp.deliveries(1.5) == (1.5 + 0.025,)


def test_trace_replays_cyclically(tmp_path: Path) -> None:
    f = tmp_path / "trace.csv"
    f.write_text("# recorded on loopback\ntime_s,delay_ms\n0.0,30\n0.002, 41.5\n\n0.004,22\n")
    assert read_trace_ms(f, column=1) == (30.0, 41.5, 22.0)
    model = TraceDelay.from_file(f, column=1).start()
    rng = random.Random(0)
    assert [model.sample_s(rng) for _ in range(7)] == pytest.approx(
        [0.030, 0.0415, 0.022, 0.030, 0.0415, 0.022, 0.030], abs=1e-15
    )


def test_trace_file_errors_name_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.txt"
    f.write_text("30\n31\nlots\n")
    with pytest.raises(ValueError, match=r"^bad.txt:3: not a delay in ms \(nor 'lost'\)$"):
        read_trace_ms(f)
    f.write_text("30\n-1\n")
    with pytest.raises(ValueError, match=r"^bad.txt:2: delay must be"):
        read_trace_ms(f)
    f.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no delays"):
        read_trace_ms(f)


@pytest.mark.parametrize(
    ("rate", "burst"), [(0.3, 5.0), (0.5962, 3.0), (0.8124, 10.0), (0.05, 1.0)]
)
def test_gilbert_elliott_realises_mean_loss_and_burst_length(rate: float, burst: float) -> None:
    model, rng = GilbertElliottLoss.from_rate_and_burst(rate, burst).start(), random.Random(11)
    lost = [model.lost(rng) for _ in range(N)]
    runs, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert abs(sum(lost) / N - rate) < 0.01
    assert statistics.fmean(runs) == pytest.approx(burst, rel=0.03)


def test_gilbert_elliott_general_mean_loss_matches_stationary_law() -> None:
    model, rng = GilbertElliottLoss(0.02, 0.1, loss_in_good=0.01, loss_in_bad=0.7), random.Random(5)
    expected = (0.1 / 0.12) * 0.01 + (0.02 / 0.12) * 0.7
    assert model.mean_loss_rate == pytest.approx(expected)
    sampler = model.start()
    lost = sum(sampler.lost(rng) for _ in range(N))
    assert abs(lost / N - expected) < 0.01


def test_gilbert_elliott_rejects_infeasible_burst() -> None:
    # At 81.24 % loss a good spell of one sample needs bursts of at least 4.33 samples.
    with pytest.raises(ValueError, match="mean_burst_length must be >= 4.33"):
        GilbertElliottLoss.from_rate_and_burst(0.8124, 3.0)
    with pytest.raises(ValueError, match="both|must be > 0"):
        GilbertElliottLoss(0.0, 0.0)


def test_bernoulli_loss_rate() -> None:
    model, rng = BernoulliLoss(0.25), random.Random(2)
    assert abs(sum(model.lost(rng) for _ in range(N)) / N - 0.25) < 0.005


def deliveries_of(name: str, seed: int, n: int = 20_000) -> list[tuple[float, ...]]:
    imp = load_profile(name).build(seed)
    return [imp.deliveries(k * PERIOD_S) for k in range(n)]


@pytest.mark.parametrize("name", ["paper-35ms", "paper-500ms"])
def test_same_seed_is_bit_identical_and_different_seed_differs(name: str) -> None:
    assert deliveries_of(name, 42) == deliveries_of(name, 42)
    assert deliveries_of(name, 42) != deliveries_of(name, 43)


def test_determinism_with_bursts_and_duplicates() -> None:
    def run(seed: int) -> list[tuple[float, ...]]:
        imp = Impairment(
            UniformDelay(0.0, 100.0),
            GilbertElliottLoss.from_rate_and_burst(0.3, 4.0),
            seed,
            duplicate_probability=0.2,
            in_order=True,
        )
        return [imp.deliveries(k * PERIOD_S) for k in range(20_000)]

    a = run(9)
    assert a == run(9) and a != run(10)
    assert any(len(d) == 2 for d in a) and any(len(d) == 0 for d in a)


def reorder_setup(in_order: bool) -> tuple[LatestReceiver, ImpairedLink[Sample], list[int]]:
    imp = Impairment(
        UniformDelay(0.0, 100.0),
        BernoulliLoss(0.2),
        4,
        duplicate_probability=0.2,
        in_order=in_order,
    )
    link: ImpairedLink[Sample] = ImpairedLink(imp)
    for k in range(20_000):
        link.send(k * PERIOD_S, Sample(k, k * PERIOD_S, ()))
    rx, order = LatestReceiver(), []
    for t, s in link.pop_due_timed(math.inf):
        rx.accept(s, t)
        order.append(s.seq)
    return rx, link, order


def test_independent_delays_reorder_like_udp() -> None:
    rx, _, order = reorder_setup(in_order=False)
    assert rx.stale > 1000
    assert order != sorted(order)


def test_in_order_never_reorders() -> None:
    rx, link, order = reorder_setup(in_order=True)
    assert order == sorted(order)
    assert rx.stale == 0
    assert rx.duplicate == link.duplicated > 0


def test_in_order_is_the_fifo_queue_of_the_free_delays() -> None:
    # in_order draws the same numbers; each delivery waits for the one before it:
    # t_fifo[k] = max(t_free[k], t_fifo[k - 1]).
    free = Impairment(UniformDelay(0.0, 100.0), BernoulliLoss(0.3), 1)
    fifo = Impairment(UniformDelay(0.0, 100.0), BernoulliLoss(0.3), 1, in_order=True)
    previous, queued = -math.inf, 0
    for k in range(20_000):
        t_free, t_fifo = free.deliveries(k * PERIOD_S), fifo.deliveries(k * PERIOD_S)
        assert len(t_free) == len(t_fifo)
        if t_free:
            assert t_fifo[0] == max(t_free[0], previous)
            queued += t_fifo[0] > t_free[0]
            previous = t_fifo[0]
    assert queued > 1000


def test_duplicates_have_their_own_delay_and_are_sorted() -> None:
    imp = Impairment(UniformDelay(20.0, 50.0), NoLoss(), 8, duplicate_probability=1.0)
    for k in range(2000):
        t1, t2 = imp.deliveries(k * PERIOD_S)
        assert k * PERIOD_S + 0.02 <= t1 <= t2 <= k * PERIOD_S + 0.05
    assert len({t2 - t1 for t1, t2 in (imp.deliveries(0.0) for _ in range(100))}) > 90


def test_link_pops_only_what_is_due_in_delivery_order_with_fifo_ties() -> None:
    link: ImpairedLink[str] = ImpairedLink(Impairment(ConstantDelay(10.0), NoLoss(), 0))
    for name in ("a", "b", "c"):
        link.send(1.0, name)  # same send time, same delay: ties
    link.send(0.5, "early")
    assert link.next_delivery_s() == pytest.approx(0.51)
    assert link.pop_due(0.5) == []
    assert link.pop_due(0.51) == ["early"]
    assert link.pop_due(1.0) == []
    assert len(link) == 3
    assert link.pop_due(1.01) == ["a", "b", "c"]
    assert link.next_delivery_s() is None
    assert (link.sent, link.dropped, link.duplicated, link.delivered) == (4, 0, 0, 4)


@settings(max_examples=examples(150), deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 400),
    loss=st.floats(0.0, 0.9),
    dup=st.floats(0.0, 1.0),
    max_delay_s=st.floats(0.0, 0.3),
    in_order=st.booleans(),
    pops=st.lists(st.floats(0.0, 1.2), max_size=30),
)
def test_duplicates_are_delivered_twice_but_accepted_once(
    seed: int,
    n: int,
    loss: float,
    dup: float,
    max_delay_s: float,
    in_order: bool,
    pops: list[float],
) -> None:
    imp = Impairment(UniformDelay(0.0, 1e3 * max_delay_s), BernoulliLoss(loss), seed, dup, in_order)
    link: ImpairedLink[Sample] = ImpairedLink(imp)
    schedules = {}
    for k in range(n):
        schedules[k] = link.send(k * PERIOD_S, Sample(k, k * PERIOD_S, ()))
    rx, accepted = LatestReceiver(), []
    copies: dict[int, int] = {}
    for t_pop in [*sorted(pops), math.inf]:
        for t, s in link.pop_due_timed(t_pop):
            assert t <= t_pop
            copies[s.seq] = copies.get(s.seq, 0) + 1
            if rx.accept(s, t):
                accepted.append(s.seq)
    assert copies == {k: len(ts) for k, ts in schedules.items() if ts}
    assert link.duplicated == sum(1 for ts in schedules.values() if len(ts) == 2)
    assert link.delivered == link.sent - link.dropped + link.duplicated
    assert len(accepted) == len(set(accepted)) and accepted == sorted(accepted)
    assert rx.duplicate == link.duplicated
    assert rx.unique == link.sent - link.dropped


OUTAGES = (
    Outage(1.0, 0.5),  # both directions
    Outage(1.2, 0.6, "master_to_slave"),  # overlaps the first: q is down from 1.0 to 1.8 s
    Outage(3.0, 0.25, "slave_to_master"),
)


def outage_run(
    outages: OutageSchedule | None, in_order: bool, bursty: bool = True, n: int = 2500
) -> list[tuple[float, ...]]:
    imp = Impairment(
        UniformDelay(20.0, 50.0),
        GilbertElliottLoss.from_rate_and_burst(0.3, 4.0) if bursty else BernoulliLoss(0.1),
        6,
        duplicate_probability=0.2,
        in_order=in_order,
        outages=outages,
    )
    return [imp.deliveries(k * PERIOD_S) for k in range(n)]


@pytest.mark.parametrize("direction", ["master_to_slave", "slave_to_master"])
def test_an_outage_drops_what_is_sent_during_it_and_changes_nothing_else(direction: str) -> None:
    free = outage_run(None, in_order=False)
    cut = outage_run(OutageSchedule(OUTAGES, direction), in_order=False)
    down = [in_outage(OUTAGES, direction, k * PERIOD_S) for k in range(len(free))]
    assert sum(down) == (400 if direction == "master_to_slave" else 250 + 125)
    for k, (f, c) in enumerate(zip(free, cut, strict=True)):
        assert c == (() if down[k] else f), k
    # Samples sent just before the outage still arrive, with their delay, during it.
    assert any(t > 1.0 for k, f in enumerate(cut) if k * PERIOD_S < 1.0 for t in f)


def test_an_outage_in_fifo_mode_queues_nobody_behind_the_lost_samples() -> None:
    free = outage_run(None, in_order=True, bursty=False)
    cut = outage_run(OutageSchedule(OUTAGES, "master_to_slave"), in_order=True, bursty=False)
    later = 0
    for k, (f, c) in enumerate(zip(free, cut, strict=True)):
        if in_outage(OUTAGES, "master_to_slave", k * PERIOD_S):
            assert c == ()
        else:
            assert len(c) == len(f) and all(tc <= tf for tc, tf in zip(c, f, strict=True))
            later += c != f
    assert later > 0  # samples after the outage no longer queue behind those it dropped
    flat = [t for d in cut for t in d]
    assert flat == sorted(flat)


def test_outage_bounds_are_half_open_and_timed_from_the_origin() -> None:
    sched = OutageSchedule((Outage(5.0, 3.0),), "slave_to_master")
    imp = Impairment(ConstantDelay(35.0), NoLoss(), 0, outages=sched, origin_s=1000.0)
    sent = (1004.999, 1005.0, 1007.999, 1008.0)
    assert [imp.deliveries(t) for t in sent] == [(1004.999 + 0.035,), (), (), (1008.0 + 0.035,)]
    assert [imp.in_outage(t) for t in sent] == [False, True, True, False]
    assert not Impairment(ConstantDelay(0.0), NoLoss(), 0).in_outage(5.0)


def test_link_counts_what_outages_drop() -> None:
    sched = OutageSchedule((Outage(1.0, 1.0),), "master_to_slave")
    link: ImpairedLink[int] = ImpairedLink(
        Impairment(ConstantDelay(10.0), BernoulliLoss(0.5), 2, outages=sched)
    )
    for k in range(1500):
        link.send(k * PERIOD_S, k)
    got = link.pop_due(math.inf)
    assert link.outage_dropped == 500  # every sample sent in [1, 2) s, lost or not anyway
    assert not [k for k in got if 500 <= k < 1000]
    assert link.dropped == link.sent - len(got) and 250 < link.dropped - 500 < 750


@settings(max_examples=examples(300), deadline=None)
@given(mu=st.floats(-1.0, 2.0), log_sigma=st.floats(-4.0, 2.0))
def test_the_standard_library_moments_are_scipys(mu: float, log_sigma: float) -> None:
    """The run path solves the truncated normal without scipy; scipy checks it here."""
    from link.impairment import truncated_normal_moments

    sigma = math.exp(log_sigma)
    mean, std = truncated_normal_moments(mu, sigma)
    if math.isnan(mean):  # an interval too far in a tail to have digits left: refused
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m, v = truncnorm.stats(-mu / sigma, (1.0 - mu) / sigma, mu, sigma, moments="mv")
    assert mean == pytest.approx(float(m), abs=1e-9)
    assert std == pytest.approx(math.sqrt(float(v)), abs=1e-9)


def test_the_paper_profiles_solve_as_they_did_with_scipy() -> None:
    from link.impairment import solve_truncated_normal

    # (mu, sigma) of the two paper profiles as scipy's root-finder solved them (7d9b938)
    assert solve_truncated_normal(0.035, 0.0061, 0.020, 0.050) == pytest.approx(
        (0.035, 0.006567553270789293), rel=1e-12
    )
    assert solve_truncated_normal(0.5001, 0.0408, 0.4, 0.6) == pytest.approx(
        (0.5001163246664125, 0.044004418307054), rel=1e-12
    )


@settings(max_examples=examples(300), deadline=None)
@given(mu=st.floats(-3.0, 4.0), log_sigma=st.floats(-2.5, 1.5))
def test_every_reachable_truncated_normal_is_solved_back(mu: float, log_sigma: float) -> None:
    """Moments of a drawn (mu, sigma) on [20, 50] ms solve back to them (a review found
    reachable targets refused: the line search stalled at the moments' rounding noise, and
    a skewed, nearly uniform law needs mu far outside the interval). Only the near-exponential
    corner (std within 1 % of the distance from the mean to a bound) may be refused."""
    from link.impairment import solve_truncated_normal, truncated_normal_moments

    sigma = 10.0**log_sigma
    m, s = truncated_normal_moments(mu, sigma)
    if math.isnan(m) or s > 0.99 * min(m, 1.0 - m):
        return
    lo, w = 0.020, 0.030
    mu_s, sigma_s = solve_truncated_normal(lo + w * m, w * s, lo, lo + w)
    m2, s2 = truncated_normal_moments((mu_s - lo) / w, sigma_s / w)
    assert m2 == pytest.approx(m, abs=1e-9) and s2 == pytest.approx(s, abs=1e-9)
