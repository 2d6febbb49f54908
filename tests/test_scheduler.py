"""Scheduler: absolute deadlines, skipping after overruns, statistics, one short real run."""

from __future__ import annotations

import ast
import math
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from channel.scheduler import (
    CatchUp,
    Every,
    PeriodicScheduler,
    SchedulerParams,
    TickStats,
    _bucket,
    _bucket_bounds,
    apply_realtime,
    plan_tick,
)

ROOT = Path(__file__).resolve().parents[1]


@given(
    st.integers(1, 50),
    st.data(),
    st.lists(st.integers(1, 400), min_size=1, max_size=200),
)
def test_a_chore_runs_once_per_period_even_when_stalls_skip_its_tick(n, data, steps) -> None:
    """Every(n, phase) fires at tick k exactly when a chore tick phase + m n lies in
    (the previous tick served, k]: never twice for one, never lost to a skipped tick."""
    phase = data.draw(st.integers(0, n - 1))
    every = Every(n, phase)
    prev, k = -1, -1
    for step in steps:
        k = prev + step
        chore_between = any(prev < phase + m * n <= k for m in range(k // n + 2))
        assert every.due(k) == chore_between, (n, phase, prev, k)
        prev = k
    fired = Every(n, phase)
    assert sum(fired.due(j) for j in range(10 * n)) == 10  # no stall: once every n ticks


@given(
    st.lists(st.tuples(st.integers(1, 2000), st.floats(1e-6, 3e-3)), min_size=1, max_size=300),
    st.integers(0, 600),
)
def test_a_simulation_behind_the_clock_catches_up_within_its_share_of_each_period(
    steps, max_owed
) -> None:
    """At each served deadline k (skips between them), CatchUp runs the ticks from where
    the simulation is, without a gap, at most share x period of measured cost (and one), the
    last at most k; never more than max_owed behind after it; every index once, run or
    dropped; and, once stalls stop, caught up with the clock."""
    period = 1e-3
    c = CatchUp(period, max_owed, 0.5)
    k, expect_next, runs = -1, 0, 0
    for step, cost in steps:
        k += step
        cost_before = c.cost_s
        first, n = c.plan(k)
        assert first >= expect_next and n >= 1  # a gap only where ticks were dropped
        assert first + n - 1 <= k and k - (first + n - 1) <= max_owed
        if cost_before > 0.0:  # the tick due and a share's worth of owed ones
            assert n <= 1 + int(0.5 * period / cost_before)
        runs += n
        expect_next = first + n
        c.took(n, n * cost)
    assert runs + c.dropped == c.next == expect_next
    while c.next <= k:  # no more stalls: served deadlines one after the other
        k += 1
        first, n = c.plan(k)
        c.took(n, n * 1e-4)  # a cheap tick: 5 owed a period caught up, and this one
    assert c.next == k + 1


def test_a_costly_simulation_still_catches_up_after_a_stall() -> None:
    """A group's tick at 0.4 ms (under half the 1 ms period): after a 300-tick stall the lag
    shrinks by one a deadline (the tick due and one owed), caught up within 300 deadlines;
    a tick over the share runs only the one due (it cannot catch up, and says so)."""
    c = CatchUp(1e-3, 500, 0.5)
    c.took(1, 4e-4)
    first, n = c.plan(300)  # the stall: 300 behind
    assert (first, n) == (0, 2) and c.behind(300) == 299
    for k in range(301, 700):
        first, n = c.plan(k)
        c.took(n, n * 4e-4)
        if c.behind(k) == 0:
            break
    assert c.behind(k) == 0 and k < 601, k
    slow = CatchUp(1e-3, 500, 0.5)
    slow.took(1, 8e-4)
    assert slow.plan(100)[1] == 1 and slow.behind(100) == 100


def test_a_chore_is_refused_a_period_it_cannot_keep() -> None:
    for n, phase in ((0, 0), (5, 5), (5, -1)):
        with pytest.raises(ValueError, match="Every: n"):
            Every(n, phase)
    for period, owed, share in ((0.0, 5, 0.5), (1e-3, -1, 0.5), (1e-3, 5, 0.0)):
        with pytest.raises(ValueError, match="CatchUp: period_s"):
            CatchUp(period, owed, share)


P = 500_000  # 2 kHz period, ns
T0 = 1_000_000_000_000


class FakeTime:
    """A clock that advances a little per reading and sleeps that overshoot, in ns."""

    def __init__(self, seed: int = 0, read_ns: int = 2_000, overshoot_ns: int = 80_000):
        self.now = T0
        self.read_ns = read_ns
        self.overshoot_ns = overshoot_ns
        self.rng = random.Random(seed)
        self.stall_ns = 0  # added to the next sleep, once

    def clock_ns(self) -> int:
        self.now += self.read_ns
        return self.now

    def sleep_s(self, s: float) -> None:
        assert s >= 0.0
        self.now += round(s * 1e9) + self.rng.randrange(self.overshoot_ns) + self.stall_ns
        self.stall_ns = 0


def fake_scheduler(ft: FakeTime, rate_hz: float = 2000.0) -> PeriodicScheduler:
    return PeriodicScheduler(SchedulerParams(rate_hz=rate_hz), ft.clock_ns, ft.sleep_s)


def test_on_time_or_early_serves_the_due_deadline() -> None:
    for now in (T0 + 7 * P - 123_456, T0 + 7 * P, T0 + 7 * P + 1):
        t = plan_tick(T0, P, 7, now)
        assert (t.k, t.deadline_ns, t.skipped, t.late_ns) == (7, T0 + 7 * P, 0, now - T0 - 7 * P)


def test_late_by_up_to_a_period_serves_it_late_without_skipping() -> None:
    for late in (P // 2, P):
        t = plan_tick(T0, P, 7, T0 + 7 * P + late)
        assert (t.k, t.skipped, t.late_ns) == (7, 0, late)


def test_late_by_more_than_a_period_skips_to_the_latest_passed_deadline() -> None:
    t = plan_tick(T0, P, 7, T0 + 7 * P + 3 * P + P // 2)
    assert (t.k, t.skipped) == (10, 3)
    assert t.deadline_ns == T0 + 10 * P
    assert t.late_ns == 3 * P + P // 2  # the period error counts from the deadline that was due
    t = plan_tick(T0, P, 7, T0 + 9 * P)  # exactly two periods late: d_9 has just passed
    assert (t.k, t.skipped) == (9, 2)


@given(
    st.integers(0, 10**6),
    st.integers(1, 10**7),
    st.integers(0, 10**9),
    st.integers(0, 10**9),
)
def test_plan_never_serves_the_future_nor_more_than_a_period_behind(k, period, start, dt) -> None:
    now = start + k * period + dt
    t = plan_tick(start, period, k, now)
    assert t.k >= k and t.skipped == t.k - k
    assert t.deadline_ns == start + t.k * period <= now
    assert now - t.deadline_ns <= period


@pytest.mark.parametrize("rate_hz", [2000.0, 3000.0, 1234.5])
def test_deadlines_do_not_drift_over_many_periods(rate_hz: float) -> None:
    ft = FakeTime(seed=1)
    sched = fake_scheduler(ft, rate_hz)
    period = sched.period_ns
    sched.start(T0)
    for n in range(50_000):
        tick = sched.wait()
        assert tick.k == n and tick.skipped == 0
        assert tick.deadline_ns == T0 + n * period
        assert 0 <= tick.start_ns - tick.deadline_ns <= ft.read_ns  # spun onto it
        ft.now += ft.rng.randrange(period // 4)  # the tick's work
    assert sched.stats.ticks == 50_000 and sched.stats.late == 0
    assert plan_tick(T0, period, 10**9, T0 + 10**9 * period).deadline_ns == T0 + 10**9 * period


def test_a_stall_is_skipped_and_counted_never_caught_up_in_a_burst() -> None:
    ft = FakeTime(seed=2)
    sched = fake_scheduler(ft)
    sched.start(T0)
    starts, ks = [], []
    for n in range(1000):
        if n == 500:
            # A 5.45 ms stall of the machine in a sleep that was to end 0.3 ms before the
            # deadline: it wakes 10.3-10.5 periods late.
            ft.stall_ns = 10 * P + 9 * P // 10
        tick = sched.wait()
        starts.append(tick.start_ns)
        ks.append(tick.k)
        ft.now += 20_000
    gaps = [b - a for a, b in zip(starts, starts[1:], strict=False)]
    assert sched.stats.skipped == 10
    assert ks[-1] == 999 + 10  # the schedule kept its phase: tick indices jumped over the stall
    assert sum(g < P // 2 for g in gaps) == 0  # no back-to-back catch-up ticks
    assert sched.stats.late == 1  # the one tick that started after the stall
    assert sched.stats.max_ns >= 10 * P


def test_work_overrunning_a_period_runs_the_next_tick_late_then_skips_when_longer() -> None:
    ft = FakeTime(seed=3)
    sched = fake_scheduler(ft)
    sched.start(T0)
    sched.wait()
    ft.now += 3 * P // 2  # work of 1.5 periods: the next tick is due and served late
    t = sched.wait()
    assert (t.k, t.skipped) == (1, 0) and P // 2 <= t.late_ns < P
    t = sched.wait()
    assert (t.k, t.skipped) == (2, 0) and t.late_ns <= ft.read_ns  # back on schedule
    ft.now += 5 * P // 2  # 2.5 periods: deadline 3 is skipped
    t = sched.wait()
    assert (t.k, t.skipped) == (4, 1)


@given(st.integers(0, 2**40 - 1))
def test_histogram_buckets_hold_their_values_within_1_6_percent(v: int) -> None:
    lo, hi = _bucket_bounds(_bucket(v))
    assert lo <= v <= hi
    assert hi - lo <= max(lo, 1) / 64


def test_buckets_tile_the_line() -> None:
    prev_hi = -1
    for i in range(_bucket(2**20) + 1):
        lo, hi = _bucket_bounds(i)
        assert lo == prev_hi + 1 and _bucket(lo) == i == _bucket(hi)
        prev_hi = hi


def test_percentiles_match_exact_ones_in_bounded_memory() -> None:
    rng = random.Random(4)
    stats = TickStats(late_threshold_ns=1_000_000)
    values = [int(rng.lognormvariate(7.0, 1.5)) for _ in range(50_000)] + [90_000_000]
    size = len(stats._counts)
    for v in values:
        stats.record(v)
    assert len(stats._counts) == size
    values.sort()
    for p in (50.0, 99.0, 99.9):
        exact = values[math.ceil(p / 100.0 * len(values)) - 1]  # nearest rank
        assert stats.percentile_ns(p) == pytest.approx(exact, rel=0.016, abs=1.0)
    s = stats.summary()
    assert s.max_us == 90_000.0 and s.ticks == len(values)
    assert s.late == sum(v > 1_000_000 for v in values)
    assert s.mean_us == pytest.approx(sum(values) / len(values) / 1e3)


def test_real_time_half_second_at_2khz() -> None:
    sched = PeriodicScheduler(SchedulerParams(rate_hz=2000.0))
    work = []
    summary = sched.run(lambda tick: work.append(tick.k), 0.5)
    # every period of the half second is run or counted as skipped: a correctness bound (on
    # this shared machine a stall once skipped 289 of the 1000, p99 3.5 ms; CI runs here)
    assert abs(summary.ticks + summary.skipped - 1000) <= 2
    # every tick counted was run, but for a wake that found the window over after a stall
    # (counted, not run: a second copy of the suite beside it made one)
    assert summary.ticks >= 500 and summary.ticks - 1 <= len(work) <= summary.ticks
    assert summary.p50_us < 200.0  # loose: this is a shared machine; never assert the max


def test_apply_realtime_does_only_what_is_asked() -> None:
    assert apply_realtime() == apply_realtime(None, None)
    r = apply_realtime()
    assert (r.cpus, r.fifo_priority, r.notes) == (None, None, ())
    current = os.sched_getaffinity(0)
    r = apply_realtime(cpus=current)  # a no-op affinity: applied and reported
    assert r.cpus == frozenset(current) and r.notes == ()
    r = apply_realtime(fifo_priority=10_000)
    assert r.fifo_priority is None and "outside" in r.notes[0]
    assert os.sched_getscheduler(0) != os.SCHED_FIFO


def test_fifo_is_applied_or_reported_in_a_fresh_process() -> None:
    script = (
        "from channel.scheduler import apply_realtime\n"
        "r = apply_realtime(fifo_priority=1)\n"
        "print(repr((r.fifo_priority, r.notes)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    prio, notes = ast.literal_eval(out.stdout.strip())
    assert prio == 1 or (prio is None and "SCHED_FIFO" in notes[0])


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        SchedulerParams(rate_hz=0.0)
    with pytest.raises(ValueError, match="spin_s"):
        SchedulerParams(rate_hz=2000.0, spin_s=0.001)


def test_timer_slack_is_set_for_the_calling_thread_only() -> None:
    """PR_SET_TIMERSLACK on the loop's thread (Linux), read back with PR_GET_TIMERSLACK; what it
    buys (a shorter spin) is measured by bench/bench_scheduler.py, not here."""
    import ctypes
    import threading

    from channel.scheduler import set_timer_slack

    libc = ctypes.CDLL(None, use_errno=True)
    seen: dict[str, int] = {}

    def probe() -> None:
        assert set_timer_slack(7)
        seen["first"] = int(libc.prctl(30, 0, 0, 0, 0))
        assert set_timer_slack(1)
        seen["slack"] = int(libc.prctl(30, 0, 0, 0, 0))  # PR_GET_TIMERSLACK

    mine = int(libc.prctl(30, 0, 0, 0, 0))
    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert seen["first"] == 7 and seen["slack"] == 1
    assert int(libc.prctl(30, 0, 0, 0, 0)) == mine  # this thread's slack was left alone


def test_the_scheduler_reports_its_threads_cpu() -> None:
    sched = PeriodicScheduler(SchedulerParams(rate_hz=1000.0, spin_s=0.0009, timer_slack_ns=1))
    assert sched.cpu_fraction() is None
    sched.run(lambda tick: None, 0.3)
    busy = sched.cpu_fraction()
    assert busy is not None and 0.0 < busy <= 1.05  # spinning 0.9 of every 1 ms period
    lazy = PeriodicScheduler(SchedulerParams(rate_hz=1000.0, spin_s=0.0, timer_slack_ns=1))
    lazy.run(lambda tick: None, 0.3)
    idle = lazy.cpu_fraction()
    assert idle is not None and idle < busy


@pytest.mark.parametrize("slack", [0, -1, 2_000_000, 1.5, True])
def test_a_bad_timer_slack_is_refused_naming_it(slack: object) -> None:
    """0 would reset the thread's slack to the default, -1 never wakes the sleep."""
    with pytest.raises(ValueError, match="timer_slack_ns"):
        SchedulerParams(timer_slack_ns=slack)  # type: ignore[arg-type]


def test_the_spin_window_is_at_most_half_a_period() -> None:
    from channel.scheduler import spin_window_s

    assert spin_window_s(100.0, 5e-4) == pytest.approx(1e-4)
    assert spin_window_s(250.0, 5e-4) == pytest.approx(2.5e-4)
    for bad in (251.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"--spin-us must be in \[0, 250\] us"):
            spin_window_s(bad, 5e-4)
