"""Samples, the latest-sample-wins receiver, and delay and loss statistics.

`LatestReceiver` keeps the newest sample of the one stream it follows, dropping stale and
duplicate copies; no clock is read here, so virtual and real time share the code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True, slots=True)
class Sample:
    """One message of a stream: sequence number, sender's clock at send time, payload."""

    seq: int  # sender's sequence number, strictly increasing along a stream
    send_time_s: float  # sender's clock when the sample was sent (s)
    values: tuple[float, ...]  # payload, in the units the stream defines (e.g. q in m)
    epoch: int = 0  # the sender's stream identity, drawn when it starts (channel.wire)


@dataclass(frozen=True, slots=True)
class DelayStats:
    """Summary of realised one-way delays (recv_time - send_time)."""

    count: int  # number of delays recorded
    mean_s: float  # mean delay (s); nan when count == 0
    std_s: float  # population standard deviation (s); nan when count == 0
    min_s: float  # smallest delay (s); nan when count == 0
    max_s: float  # largest delay (s); nan when count == 0


class RunningStats:
    """Count, mean, std, min and max of a stream of floats in O(1) memory.

    Welford's update rather than raw sums of x and x^2: delays are a few tens of ms with
    sub-ms spread, and the sum-of-squares form would cancel catastrophically.
    """

    __slots__ = ("count", "_mean", "_m2", "_min", "_max")

    def __init__(self) -> None:
        self.count = 0
        self._mean = 0.0
        self._m2 = 0.0
        self._min = math.inf
        self._max = -math.inf

    def add(self, x: float) -> None:
        """Record one value."""
        self.count += 1
        d = x - self._mean
        self._mean += d / self.count
        self._m2 += d * (x - self._mean)
        if x < self._min:
            self._min = x
        if x > self._max:
            self._max = x

    def summary(self) -> DelayStats:
        """Snapshot of the statistics (population std, i.e. divided by count)."""
        if self.count == 0:
            nan = math.nan
            return DelayStats(0, nan, nan, nan, nan)
        return DelayStats(
            count=self.count,
            mean_s=self._mean,
            std_s=math.sqrt(max(self._m2, 0.0) / self.count),
            min_s=self._min,
            max_s=self._max,
        )


@dataclass(frozen=True, slots=True)
class ReceiverStats:
    """What a `LatestReceiver` has measured, as one immutable record (for logs and reports)."""

    accepted: int  # samples newer than every earlier one: delivered to the application
    stale: int  # older than the newest, arrived late (reordered), first copy: dropped
    duplicate: int  # copies of a sequence number already received: dropped
    unique: int  # distinct sequence numbers of the followed stream (accepted + stale)
    first_seq: int | None  # smallest sequence number received; None before any sample
    newest_seq: int | None  # largest sequence number received; None before any sample
    loss_rate: float  # 1 - unique / (newest_seq - first_seq + 1); nan before any sample
    delay: DelayStats  # one-way delay of every copy that arrived (the channel's delay)
    accepted_delay: DelayStats  # one-way delay of accepted samples only (age when used)
    jumped: int = 0  # sequence numbers further ahead than the sender can have counted: dropped
    foreign: int = 0  # samples of another stream (epoch) while the followed one is live
    switches: int = 0  # times the receiver took up another stream (restart, or a forgery shed)


class ReceiverRule(NamedTuple):
    """The parameters of `receiver_take` (see `LatestReceiver`)."""

    window: int  # sequence numbers the duplicate/stale classification remembers
    max_rate_hz: float  # the sender's highest plausible rate, Hz (inf: no bound)
    max_spread_s: float  # delay spread the jump bound allows for, s
    switch_after_s: float  # silence of the followed stream before another is taken up, s
    jump_slack: int  # sequence numbers allowed ahead of the rate bound


class ReceiverState(NamedTuple):
    """The counters and the followed stream of `receiver_take` (the seen-ring aside)."""

    following: bool  # a stream is followed (a sample has been accepted since the last take-up)
    latest_seq: int  # the newest accepted sample's number
    latest_epoch: int  # its stream
    latest_recv_s: float  # when it arrived, s (nan before any)
    accepted: int
    stale: int
    duplicate: int
    unique: int
    has_first: bool  # first_seq is set
    first_seq: int  # the smallest number received of the followed stream
    jumped: int
    foreign: int
    switches: int


MAX_SEQ = 2**63  # sequence numbers are below this (the ring holds int64; channel.wire too)
RECEIVER_START = ReceiverState(False, 0, 0, math.nan, 0, 0, 0, 0, False, 0, 0, 0, 0)
FOREIGN, JUMPED, DROPPED, ACCEPTED = 0, 1, 2, 3  # verdicts of receiver_take


def _seen_before(rule: ReceiverRule, seen: np.ndarray, seq: int, age: int) -> bool:
    return age < rule.window and seen[seq % rule.window] == seq


def receiver_take(
    rule: ReceiverRule,
    s: ReceiverState,
    seen: np.ndarray,
    seq: int,
    epoch: int,
    recv_time_s: float,
) -> tuple[ReceiverState, int]:
    """The latest-wins rule for one arriving sample: the new state and the verdict (ACCEPTED:
    newer than all before it; DROPPED: stale or a duplicate, its delay still counts; FOREIGN
    or JUMPED: not trusted, no delay). `seen` (`window` int64s, -1 when empty) remembers the
    numbers received: slot seq % window holds seq once it came. Used by `LatestReceiver` and
    by the compiled co-simulation (core/jit.py)."""
    (following, latest_seq, latest_epoch, latest_recv, accepted, stale, duplicate, unique,
     has_first, first_seq, jumped, foreign, switches) = s  # fmt: skip
    window = rule.window
    if following:
        silent = recv_time_s - latest_recv >= rule.switch_after_s
        take_up = False
        if epoch != latest_epoch:
            if not silent:
                return ReceiverState(following, latest_seq, latest_epoch, latest_recv,
                                     accepted, stale, duplicate, unique, has_first, first_seq,
                                     jumped, foreign + 1, switches), FOREIGN  # fmt: skip
            take_up = True
        else:
            shift = seq - latest_seq
            rate = rule.max_rate_hz
            if (
                shift > rule.jump_slack
                and math.isfinite(rate)
                and shift > rule.jump_slack + rate * (recv_time_s - latest_recv + rule.max_spread_s)
            ):
                return ReceiverState(following, latest_seq, latest_epoch, latest_recv,
                                     accepted, stale, duplicate, unique, has_first, first_seq,
                                     jumped + 1, foreign, switches), JUMPED  # fmt: skip
            if shift <= 0 and silent and not _seen_before(rule, seen, seq, -shift):
                # The stream this receiver follows has gone quiet, yet an older number
                # arrives: the newest was a forgery (or the sender restarted in place).
                take_up = True
        if take_up:  # forget the followed stream's numbering: start afresh with this sample
            switches += 1
            following = False
            unique = 0
            has_first = False
    if not following:
        seen.fill(-1)
        first_seq, has_first = seq, True
    else:
        shift = seq - latest_seq
        if shift <= 0:
            age = -shift
            if age >= window:
                stale += 1
            elif seen[seq % window] == seq:
                duplicate += 1
            else:
                seen[seq % window] = seq
                stale += 1
                unique += 1
                if has_first and seq < first_seq:
                    first_seq = seq
            return ReceiverState(following, latest_seq, latest_epoch, latest_recv, accepted,
                                 stale, duplicate, unique, has_first, first_seq, jumped,
                                 foreign, switches), DROPPED  # fmt: skip
    seen[seq % window] = seq
    return ReceiverState(True, seq, epoch, recv_time_s, accepted + 1, stale, duplicate,
                         unique + 1, has_first, first_seq, jumped, foreign,
                         switches), ACCEPTED  # fmt: skip


class LatestReceiver:
    """Latest-sample-wins receiver: keeps the newest sample, drops stale ones and duplicates.

    `accept` returns True only for a sample whose sequence number exceeds every one seen
    before. Older samples are dropped and classified, using a ring of the last `window`
    sequence numbers (bounded memory, `receiver_take`), as duplicates (that number was
    already received) or stale (first copy, overtaken by a newer sample). A sample older
    than the window cannot be classified and is counted as stale but not as unique, which
    biases the loss estimate up;
    with the default window of 1024 and 500 Hz streams that takes a reordering of over 2 s.

    One stream at a time, so that no single packet can take the stream over for good:
    - the receiver follows one sender's stream, named by its epoch (`Sample.epoch`); samples
      of another epoch are dropped (`foreign`) while the followed stream is live;
    - with `max_rate_hz`, a sequence number further ahead than the sender can have counted
      since the newest one (`max_rate_hz` x (time since it arrived + `max_spread_s`) +
      `JUMP_SLACK`) is dropped (`jumped`): a forged number near 2**63 never becomes newest;
    - when nothing has been accepted for `switch_after_s` while samples keep arriving that
      these rules drop (a restarted sender's new epoch, or the real stream behind a forged,
      too-new number), the receiver takes up the arriving stream afresh (`switches`).
    A forgery can therefore hold the stream for at most about `switch_after_s`; keeping it
    longer takes a continuous stream of forgeries, which is what authentication (the zenoh
    access control of `channel.security`) prevents. Taking up a stream may accept a sample
    older than one accepted before: for the receivers here (q held by the slave, y modulated
    by PSPM) that is one more reordering, which the laws tolerate.

    Every copy of the followed stream that arrives, dropped or not, enters the delay
    statistics, because each is a realisation of the channel's delay; `accepted_delay` holds
    the accepted ones only. Foreign and jumped samples do not: their stamps are not trusted.
    """

    __slots__ = ("latest", "max_rate_hz", "max_spread_s", "switch_after_s", "rule", "state",
                 "_seen", "_delay", "_accepted_delay")  # fmt: skip

    JUMP_SLACK = 64  # sequence numbers allowed ahead of the rate bound

    def __init__(
        self,
        window: int = 1024,
        *,
        max_rate_hz: float | None = None,
        max_spread_s: float = 1.0,
        switch_after_s: float = 0.5,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if max_rate_hz is not None and not (math.isfinite(max_rate_hz) and max_rate_hz > 0):
            raise ValueError(f"max_rate_hz must be a finite number > 0, got {max_rate_hz!r}")
        if not (math.isfinite(max_spread_s) and max_spread_s >= 0):
            raise ValueError(f"max_spread_s must be a finite number >= 0, got {max_spread_s!r}")
        if not (math.isfinite(switch_after_s) and switch_after_s > 0):
            raise ValueError(f"switch_after_s must be a finite number > 0, got {switch_after_s!r}")
        self.latest: Sample | None = None  # newest sample accepted
        self.max_rate_hz = max_rate_hz  # the sender's highest plausible rate, Hz (None: no bound)
        self.max_spread_s = max_spread_s  # delay spread the jump bound allows for, s
        self.switch_after_s = switch_after_s  # silence of the followed stream before another, s
        rate = math.inf if max_rate_hz is None else float(max_rate_hz)
        self.rule = ReceiverRule(int(window), rate, float(max_spread_s), float(switch_after_s),
                                 self.JUMP_SLACK)  # fmt: skip
        self.state = RECEIVER_START
        self._seen = np.full(int(window), -1, dtype=np.int64)
        self._delay = RunningStats()
        self._accepted_delay = RunningStats()

    @property
    def newest_seq(self) -> int | None:
        """Largest sequence number received so far (None before any sample)."""
        return None if self.latest is None else self.latest.seq

    def accept(self, sample: Sample, recv_time_s: float) -> bool:
        """Take one arriving sample; True if it is newer than all before it (and is now `latest`).

        `recv_time_s` must be on the sender's clock (one clock per host, docs/equations.md,
        section 1) for the delay statistics to mean anything.
        """
        seq = sample.seq
        if not (isinstance(seq, int) and 0 <= seq < MAX_SEQ):
            raise ValueError(f"a sequence number must be an integer in [0, 2**63), got {seq!r}")
        self.state, verdict = receiver_take(
            self.rule, self.state, self._seen, seq, sample.epoch, recv_time_s
        )
        if not self.state.following:
            self.latest = None
        if verdict <= JUMPED:
            return False
        delay_s = recv_time_s - sample.send_time_s
        self._delay.add(delay_s)
        if verdict == DROPPED:
            return False
        self.latest = sample
        self._accepted_delay.add(delay_s)
        return True

    # The counters, as attributes (read-only).
    @property
    def latest_recv_time_s(self) -> float:
        return self.state.latest_recv_s

    @property
    def accepted(self) -> int:
        return self.state.accepted

    @property
    def stale(self) -> int:
        return self.state.stale

    @property
    def duplicate(self) -> int:
        return self.state.duplicate

    @property
    def unique(self) -> int:
        return self.state.unique

    @property
    def first_seq(self) -> int | None:
        return self.state.first_seq if self.state.has_first else None

    @property
    def jumped(self) -> int:
        return self.state.jumped

    @property
    def foreign(self) -> int:
        return self.state.foreign

    @property
    def switches(self) -> int:
        return self.state.switches

    def loss_rate(self, sent_count: int | None = None) -> float:
        """Estimated loss: 1 - unique / expected.

        `expected` is `sent_count` when the caller knows how many were sent, otherwise the span
        of sequence numbers seen (newest - first + 1): that estimate cannot see losses before
        the first or after the newest received sample. nan when nothing can be estimated.
        """
        if sent_count is not None:
            if sent_count <= 0:
                return math.nan
            return 1.0 - self.unique / sent_count
        if self.latest is None or self.first_seq is None:
            return math.nan
        return 1.0 - self.unique / (self.latest.seq - self.first_seq + 1)

    def delay_stats(self) -> DelayStats:
        """Realised one-way delay of every copy received (s)."""
        return self._delay.summary()

    def accepted_delay_stats(self) -> DelayStats:
        """Realised one-way delay of the accepted samples only (s)."""
        return self._accepted_delay.summary()

    def stats(self) -> ReceiverStats:
        """Snapshot of every counter and statistic."""
        return ReceiverStats(
            accepted=self.accepted,
            stale=self.stale,
            duplicate=self.duplicate,
            unique=self.unique,
            first_seq=self.first_seq,
            newest_seq=self.newest_seq,
            loss_rate=self.loss_rate(),
            delay=self.delay_stats(),
            accepted_delay=self.accepted_delay_stats(),
            jumped=self.jumped,
            foreign=self.foreign,
            switches=self.switches,
        )
