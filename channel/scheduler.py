"""A periodic scheduler that holds 2 kHz in CPython, with O(1)-memory tick statistics.

Absolute deadlines, sleep then spin, missed deadlines skipped and counted; `apply_realtime`
sets CPU affinity and SCHED_FIFO. Design: docs/design.md, "The scheduler".
"""

from __future__ import annotations

import argparse
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from channel.control import Timing

SWITCH_INTERVAL_S = 2e-4  # GIL switch interval for processes with a real-time loop, s
MAX_TIMER_SLACK_NS = 1_000_000  # most timer slack a loop may ask for (1 ms), ns
MAX_SPIN_FRACTION = 0.5  # a loop's --spin-us is at most this fraction of its period


def spin_window_s(spin_us: float, period_s: float) -> float:
    """The spin window of a loop's `--spin-us` in s; ValueError (one line, with the value)
    unless it is in [0, MAX_SPIN_FRACTION of the period]: under SCHED_FIFO a loop that spins
    most of its period starves zenoh's threads and the relay, and the kernel throttles it."""
    s = float(spin_us) * 1e-6
    most = MAX_SPIN_FRACTION * period_s
    if not (math.isfinite(s) and 0.0 <= s <= most):
        raise ValueError(f"--spin-us must be in [0, {most * 1e6:g}] us, got {spin_us!r}")
    return s


@dataclass(frozen=True, slots=True)
class SchedulerParams:
    """Rate and wait strategy of the loop."""

    rate_hz: float = 2000.0  # tick rate, Hz (> 0)
    spin_s: float = 0.0003  # spin this long before each deadline after sleeping, s (>= 0)
    late_threshold_s: float = 0.001  # ticks later than this are counted as late, s (> 0)
    timer_slack_ns: int | None = None  # the loop thread's timer slack, set at start (None: kept)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ValueError("rate_hz must be finite and > 0")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s < 1.0 / self.rate_hz):
            raise ValueError("spin_s must be >= 0 and shorter than a period")
        if not (math.isfinite(self.late_threshold_s) and self.late_threshold_s > 0.0):
            raise ValueError("late_threshold_s must be finite and > 0")
        slack = self.timer_slack_ns
        # 0 would reset the thread to its default slack, a negative one never wakes the sleep.
        if slack is not None and not (
            type(slack) is int and 1 <= slack <= MAX_TIMER_SLACK_NS  # noqa: E721 (no bools)
        ):
            raise ValueError(
                f"timer_slack_ns must be an integer in [1, {MAX_TIMER_SLACK_NS}] ns, got {slack!r}"
            )

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)


@dataclass(frozen=True, slots=True)
class Tick:
    """One served deadline."""

    k: int  # index of the deadline served, d_k = start + k P
    start_ns: int  # clock reading when the tick began, ns
    deadline_ns: int  # d_k, ns
    late_ns: int  # period error: start_ns minus the deadline that was due, ns (>= 0)
    skipped: int  # deadlines skipped just before this one


def plan_tick(start_ns: int, period_ns: int, k_due: int, now_ns: int) -> Tick:
    """Which deadline to serve at now_ns when d_{k_due} = start + k_due P is the one due.

    Late by at most a period (or early): serve k_due. Later: skip to the latest passed
    deadline j = floor((now - start) / P) and count the j - k_due skipped ones.
    """
    due_ns = start_ns + k_due * period_ns
    late_ns = now_ns - due_ns
    if late_ns <= period_ns:
        return Tick(k_due, now_ns, due_ns, late_ns, 0)
    j = (now_ns - start_ns) // period_ns
    return Tick(j, now_ns, start_ns + j * period_ns, late_ns, j - k_due)


class Every:
    """A chore due once every `n` ticks, at phase `phase` (k = phase, phase + n, ...), told by
    count, not by `k % n == phase`: a stall skips ticks, and a chore whose tick was skipped
    runs on the first tick after it instead of waiting for the next multiple (a command
    polled at 10 Hz would otherwise be missed as long as the stalls last)."""

    __slots__ = ("n", "_next")

    def __init__(self, n: int, phase: int = 0) -> None:
        if n < 1 or not 0 <= phase < n:
            raise ValueError(f"Every: n = {n} must be >= 1 and phase = {phase} in [0, n)")
        self.n = n
        self._next = phase

    @classmethod
    def at(cls, loop_hz: float, chore_hz: float, phase: int = 0) -> Every:
        """A chore at about `chore_hz` in a `loop_hz` loop (at least once a tick), its phase
        taken within the period (chores of one rate spread over the ticks by phase)."""
        n = max(1, round(loop_hz / chore_hz))
        return cls(n, phase % n)

    def due(self, k: int) -> bool:
        """True once per period: at the first tick k at or past the chore's next tick."""
        if k < self._next:
            return False
        self._next += self.n * ((k - self._next) // self.n + 1)
        return True


class CatchUp:
    """Which simulated ticks a loop runs at each served deadline, when its simulation (a
    vehicle, a group of them) must keep up with the clock.

    After a stall the simulation is behind by the deadlines skipped. It catches up over the
    next deadlines within `share` of each period (the ticks' cost measured as it runs), not
    all at once: a group of eight costs about 0.4 ms a tick in CPython, and 500 owed ticks run
    at once would stall the loop for 0.2 s, and the next catch-up again (a spiral that left a
    loaded slave at 7 of its 60 states a second). It never falls more than `max_owed`
    ticks behind: older ones are dropped (a long stall is not replayed). The ticks' indices
    run on without a gap except where ticks are dropped.
    """

    __slots__ = ("period_s", "max_owed", "share", "next", "cost_s", "dropped")

    def __init__(self, period_s: float, max_owed: int, share: float = 0.5) -> None:
        if not (period_s > 0.0 and max_owed >= 0 and 0.0 < share <= 1.0):
            raise ValueError(
                f"CatchUp: period_s = {period_s!r} must be > 0, max_owed = {max_owed} >= 0 "
                f"and share = {share!r} in (0, 1]"
            )
        self.period_s, self.max_owed, self.share = period_s, max_owed, share
        self.next = 0  # the next simulated tick's index
        self.cost_s = 0.0  # one simulated tick's cost, s (a moving average; 0: not known yet)
        self.dropped = 0  # ticks never simulated (more than max_owed behind)

    def plan(self, k: int) -> tuple[int, int]:
        """(first index, count) of the ticks to run at served deadline k, the last of them
        the newest: the tick due, and as many owed ones as `share` of a period holds at the
        measured cost (so a lag shrinks whenever a tick costs less than share x period);
        count >= 1 unless the simulation is already at k."""
        if k - self.next > self.max_owed:
            self.dropped += k - self.max_owed - self.next
            self.next = k - self.max_owed
        lag = k + 1 - self.next  # ticks owed, this one included
        if lag <= 0:
            return self.next, 0
        budget = lag if self.cost_s <= 0.0 else 1 + int(self.share * self.period_s / self.cost_s)
        n = min(lag, budget)
        first = self.next
        self.next += n
        return first, n

    def behind(self, k: int) -> int:
        """Ticks the simulation is behind served deadline k, once k's ticks have run."""
        return max(0, k + 1 - self.next)

    def took(self, ticks: int, seconds: float) -> None:
        """`ticks` simulated ticks took `seconds`: the cost's moving average (1/8 a sample)."""
        if ticks > 0 and seconds >= 0.0:
            each = seconds / ticks
            self.cost_s = each if self.cost_s <= 0.0 else self.cost_s + (each - self.cost_s) / 8


_SUB_BITS = 6  # 64 sub-buckets per power of two: values kept to within 1/64 (1.6 %)
_EXACT = 2 << _SUB_BITS  # below 128 ns each value has its own bucket
_MAX_BITS = 40  # values up to 2^40 ns (18 min); larger ones share the last bucket


def _bucket(v: int) -> int:
    if v < _EXACT:
        return v
    e = v.bit_length() - _SUB_BITS - 1
    return (e << _SUB_BITS) + (v >> e)


def _bucket_bounds(i: int) -> tuple[int, int]:
    if i < _EXACT:
        return i, i
    e = (i >> _SUB_BITS) - 1
    lo = (i - (e << _SUB_BITS)) << e
    return lo, lo + (1 << e) - 1


_N_BUCKETS = _bucket((1 << _MAX_BITS) - 1) + 1


@dataclass(frozen=True, slots=True)
class TickSummary:
    """Period error statistics, us (percentiles within 1.6 %; max and mean exact)."""

    ticks: int  # ticks served
    skipped: int  # deadlines skipped after overruns
    late: int  # ticks whose period error exceeded the late threshold
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    mean_us: float

    def line(self) -> str:
        return (
            f"ticks {self.ticks}  period error p50 {self.p50_us:.2f} us  p99 {self.p99_us:.2f} us"
            f"  p99.9 {self.p999_us:.1f} us  max {self.max_us:.0f} us  late {self.late}"
            f"  skipped {self.skipped}"
        )


class TickStats:
    """Counters and a log-linear histogram of period errors: O(1) memory and time per tick."""

    def __init__(self, late_threshold_ns: int = 1_000_000):
        self.late_threshold_ns = late_threshold_ns
        self.ticks = 0
        self.skipped = 0
        self.late = 0
        self.max_ns = 0
        self.sum_ns = 0
        self._counts = [0] * _N_BUCKETS

    def record(self, late_ns: int, skipped: int = 0) -> None:
        v = late_ns if late_ns > 0 else 0
        self.ticks += 1
        self.skipped += skipped
        self.sum_ns += v
        if v > self.max_ns:
            self.max_ns = v
        if v > self.late_threshold_ns:
            self.late += 1
        self._counts[min(_bucket(v), _N_BUCKETS - 1)] += 1

    def percentile_ns(self, p: float) -> float:
        """Nearest-rank percentile p in [0, 100], the midpoint of its bucket (0 if empty)."""
        if self.ticks == 0:
            return 0.0
        rank = max(1, math.ceil(p / 100.0 * self.ticks))
        seen = 0
        for i, c in enumerate(self._counts):
            seen += c
            if seen >= rank:
                lo, hi = _bucket_bounds(i)
                return min(0.5 * (lo + hi), float(self.max_ns))
        return float(self.max_ns)

    def summary(self) -> TickSummary:
        return TickSummary(
            ticks=self.ticks,
            skipped=self.skipped,
            late=self.late,
            p50_us=self.percentile_ns(50.0) / 1e3,
            p99_us=self.percentile_ns(99.0) / 1e3,
            p999_us=self.percentile_ns(99.9) / 1e3,
            max_us=self.max_ns / 1e3,
            mean_us=self.sum_ns / self.ticks / 1e3 if self.ticks else 0.0,
        )


@dataclass(frozen=True, slots=True)
class RealtimeReport:
    """What apply_realtime did to the calling thread."""

    cpus: frozenset[int] | None  # the affinity now in force, None if not applied
    fifo_priority: int | None  # SCHED_FIFO priority now in force, None if not applied
    notes: tuple[str, ...]  # why a requested setting was not applied

    def line(self) -> str:
        cpus = "-" if self.cpus is None else ",".join(map(str, sorted(self.cpus)))
        fifo = "-" if self.fifo_priority is None else str(self.fifo_priority)
        notes = "".join(f"; {n}" for n in self.notes)
        return f"affinity {cpus}, SCHED_FIFO {fifo}{notes}"


PR_SET_TIMERSLACK = 29  # prctl option (linux/prctl.h)


def set_timer_slack(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (Linux; default 50 us): how late the kernel may
    wake a sleep to batch wake-ups. With 1 ns a sleep ends about when asked, so the loop needs
    to spin only for the scheduling latency, not for the slack. False where not available."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0)) == 0
    except (OSError, AttributeError, TypeError, ValueError):  # no libc or no prctl (not Linux)
        return False


def apply_realtime(
    cpus: Iterable[int] | None = None, fifo_priority: int | None = None
) -> RealtimeReport:
    """Pin the calling thread to `cpus` and/or give it SCHED_FIFO `fifo_priority`.

    Each is applied on request only, and where it is not permitted (no root or CAP_SYS_NICE,
    not Linux) the thread runs on as it was and the report says why.
    """
    notes: list[str] = []
    applied_cpus: frozenset[int] | None = None
    applied_prio: int | None = None
    if cpus is not None:
        wanted = frozenset(cpus)
        try:
            os.sched_setaffinity(0, wanted)
            applied_cpus = frozenset(os.sched_getaffinity(0))
        except AttributeError:
            notes.append("CPU affinity not available on this platform")
        except (OSError, ValueError) as e:
            notes.append(f"CPU affinity {sorted(wanted)} not applied: {e}")
    if fifo_priority is not None:
        try:
            lo = os.sched_get_priority_min(os.SCHED_FIFO)
            hi = os.sched_get_priority_max(os.SCHED_FIFO)
            if not lo <= fifo_priority <= hi:
                notes.append(f"SCHED_FIFO priority {fifo_priority} outside [{lo}, {hi}]")
            else:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
                applied_prio = fifo_priority
        except AttributeError:
            notes.append("SCHED_FIFO not available on this platform")
        except PermissionError:
            notes.append("SCHED_FIFO not permitted (needs root, CAP_SYS_NICE or an rtprio limit)")
        except OSError as e:
            notes.append(f"SCHED_FIFO not applied: {e}")
    return RealtimeReport(applied_cpus, applied_prio, tuple(notes))


class PeriodicScheduler:
    """Absolute-deadline periodic waits: `start()`, then `wait()` at the top of every tick."""

    def __init__(
        self,
        params: SchedulerParams | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep_s: Callable[[float], None] = time.sleep,
    ):
        self.params = params if params is not None else SchedulerParams()
        self.period_ns = self.params.period_ns
        self.period_s = self.period_ns / 1e9
        self.stats = TickStats(round(self.params.late_threshold_s * 1e9))
        self._clock_ns = clock_ns
        self._sleep_s = sleep_s
        self._spin_ns = round(self.params.spin_s * 1e9)
        self._start_ns: int | None = None
        self._k_due = 0
        self._cpu0_s = 0.0
        self._wall0_s = 0.0

    @property
    def start_ns(self) -> int | None:
        """d_0, ns (None before start)."""
        return self._start_ns

    def apply_realtime(
        self, cpus: Iterable[int] | None = None, fifo_priority: int | None = None
    ) -> RealtimeReport:
        """apply_realtime for the calling thread: call it from the loop's thread, when ready."""
        return apply_realtime(cpus, fifo_priority)

    def start(self, start_ns: int | None = None) -> None:
        """Set d_0 (default: now) and reset the statistics; the first wait serves d_0."""
        if self.params.timer_slack_ns is not None:
            set_timer_slack(self.params.timer_slack_ns)
        self._start_ns = self._clock_ns() if start_ns is None else start_ns
        self._k_due = 0
        self._cpu0_s = time.thread_time()
        self._wall0_s = time.monotonic()
        self.stats = TickStats(self.stats.late_threshold_ns)

    def wait(self) -> Tick:
        """Block until the next deadline is due (or skip past missed ones); record the tick."""
        if self._start_ns is None:
            self.start()
        start_ns = self._start_ns
        assert start_ns is not None
        due_ns = start_ns + self._k_due * self.period_ns
        now = self._clock_ns()
        if now < due_ns:
            remaining_ns = due_ns - now
            if remaining_ns > self._spin_ns:
                self._sleep_s((remaining_ns - self._spin_ns) / 1e9)
            now = self._clock_ns()
            while now < due_ns:
                now = self._clock_ns()
        tick = plan_tick(start_ns, self.period_ns, self._k_due, now)
        self.stats.record(tick.late_ns, tick.skipped)
        self._k_due = tick.k + 1
        return tick

    def cpu_fraction(self) -> float | None:
        """CPU time of the loop's thread per second since start (1.0: one core busy), or None
        before start. Call it from the loop's thread."""
        if self._start_ns is None:
            return None
        wall = time.monotonic() - self._wall0_s
        return (time.thread_time() - self._cpu0_s) / wall if wall > 0.0 else None

    def timing(self) -> Timing:
        """The loop's timing and CPU as a status carries them (call it from the loop's thread)."""
        s = self.stats.summary()
        cpu = self.cpu_fraction()
        return Timing(
            s.ticks, s.p50_us, s.p99_us, s.p999_us, s.max_us, s.late, s.skipped,
            None if cpu is None else 100.0 * cpu,
        )  # fmt: skip

    def run(self, step: Callable[[Tick], object], duration_s: float) -> TickSummary:
        """Call step(tick) on every tick whose deadline falls in [0, duration_s) from now."""
        self.start()
        n_deadlines = math.ceil(duration_s / self.period_s)
        while self._k_due < n_deadlines:
            tick = self.wait()
            if tick.k >= n_deadlines:
                break
            step(tick)
        return self.stats.summary()


EXIT_GRACE_S = 5.0  # a process asked to stop that has not exited after this long is ended


def stop_on_signals(
    stop: threading.Event, grace_s: float = EXIT_GRACE_S, hangup: bool = False
) -> None:
    """SIGINT and SIGTERM (and SIGHUP with `hangup`: a closed terminal) set `stop`; a
    process that then hangs in shutdown ends anyway.

    The launcher's children get SIGTERM when it dies (PR_SET_PDEATHSIG): a child whose clean
    shutdown blocks (a zenoh session closing towards a hub that is gone) must still exit and
    free its ports, so the first signal also arms a timer that ends the process.
    """
    import signal

    def handler(*_: object) -> None:
        if not stop.is_set():
            timer = threading.Timer(grace_s, os._exit, (3,))
            timer.daemon = True
            timer.start()
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    if hangup:
        signal.signal(signal.SIGHUP, handler)


def run_process(
    name: str,
    body: Callable[[threading.Event, Callable[[str], None]], object],
    errors: tuple[type[BaseException], ...],
) -> int:
    """Run a real-time process's `body(stop, log)`: SIGINT/SIGTERM set `stop`, `errors` are
    reported as one line (exit status 2), never as a traceback."""
    import sys

    # zenoh's callback threads and the loop share the GIL: switch often so that a callback
    # never holds the loop for the default 5 ms.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        body(stop, lambda m: print(m, file=sys.stderr, flush=True))
    except errors as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def apply_realtime_on(which_cpu: int, fifo_priority: int) -> RealtimeReport:
    """Pin the calling thread to one of the CPUs it may use (index, e.g. -1: the last) and
    give it SCHED_FIFO `fifo_priority`, each where permitted."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return apply_realtime(cpus=[cpus[which_cpu]] if cpus else None, fifo_priority=fifo_priority)


def add_loop_args(parser: argparse.ArgumentParser) -> None:
    """--rt and --duration, the options every real-time process shares."""
    parser.add_argument(
        "--rt", action="store_true", help="pin the loop to a CPU and use SCHED_FIFO where permitted"
    )
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--spin-us",
        type=float,
        metavar="US",
        help="spin this long before each deadline after sleeping (default: the process's)",
    )
