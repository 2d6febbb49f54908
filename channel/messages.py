"""Wire messages and the latest-sample-wins receiver (README.md, "Real time over zenoh").

Every sample carries a sequence number and its sender's send time, so that the receiver can
drop stale and duplicated samples and measure the channel's delay and loss by itself, without
any help from the channel. The teleoperation streams q(k) and y(k) need only the newest
sample (the slave holds q(k) between receptions, the master holds ybar(k)), hence
`LatestReceiver` keeps one sample and never queues.

No clock is read here: receive times are arguments, so the same code serves the virtual-time
co-simulation and the real-time nodes (which pass `time.monotonic_ns() * 1e-9`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def clamp_norm(
    v: tuple[float, float, float], limit: float
) -> tuple[tuple[float, float, float], bool]:
    """(`v` scaled back onto the ball of radius `limit` if it lies outside, whether it did).

    What a receiver does with a vector that is valid on the wire but outside what it can
    safely act on (a q(k) beyond the stylus workspace, a hand target beyond reach). A
    non-finite vector, which the wire decoders never pass, becomes zero.
    """
    x, y, z = v
    n2 = x * x + y * y + z * z
    if n2 <= limit * limit:
        return v, False
    if not math.isfinite(n2):
        return (0.0, 0.0, 0.0), True
    s = limit / math.sqrt(n2)
    return (x * s, y * s, z * s), True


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


class LatestReceiver:
    """Latest-sample-wins receiver: keeps the newest sample, drops stale ones and duplicates.

    `accept` returns True only for a sample whose sequence number exceeds every one seen
    before. Older samples are dropped and classified, using a bitmap of the last `window`
    sequence numbers (bounded memory), as duplicates (that number was already received) or
    stale (first copy, overtaken by a newer sample). A sample older than the window cannot be
    classified and is counted as stale but not as unique, which biases the loss estimate up;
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

    __slots__ = (
        "latest",
        "latest_recv_time_s",
        "accepted",
        "stale",
        "duplicate",
        "unique",
        "first_seq",
        "jumped",
        "foreign",
        "switches",
        "max_rate_hz",
        "max_spread_s",
        "switch_after_s",
        "_window",
        "_mask",
        "_seen",
        "_delay",
        "_accepted_delay",
    )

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
        self.latest_recv_time_s: float = math.nan  # when `latest` arrived (s)
        self.accepted = 0
        self.stale = 0
        self.duplicate = 0
        self.unique = 0
        self.first_seq: int | None = None
        self.jumped = 0
        self.foreign = 0
        self.switches = 0
        self.max_rate_hz = max_rate_hz  # the sender's highest plausible rate, Hz (None: no bound)
        self.max_spread_s = max_spread_s  # delay spread the jump bound allows for, s
        self.switch_after_s = switch_after_s  # silence of the followed stream before another, s
        self._window = window
        self._mask = (1 << window) - 1
        # Bit i set <=> sequence number (newest - i) has been received.
        self._seen = 0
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
        latest = self.latest
        if latest is not None:
            silent = recv_time_s - self.latest_recv_time_s >= self.switch_after_s
            if sample.epoch != latest.epoch:
                if not silent:
                    self.foreign += 1
                    return False
                self._take_up()
                latest = None
            else:
                shift = seq - latest.seq
                rate = self.max_rate_hz
                if (
                    shift > self.JUMP_SLACK
                    and rate is not None
                    and shift
                    > self.JUMP_SLACK
                    + rate * (recv_time_s - self.latest_recv_time_s + self.max_spread_s)
                ):
                    self.jumped += 1
                    return False
                if shift <= 0 and silent and not (self._seen >> -shift) & 1:
                    # The stream this receiver follows has gone quiet, yet an older number
                    # arrives: the newest was a forgery (or the sender restarted in place).
                    self._take_up()
                    latest = None
        delay_s = recv_time_s - sample.send_time_s
        self._delay.add(delay_s)
        if latest is None:
            self.first_seq = seq
            self._seen = 1
        else:
            shift = seq - latest.seq
            if shift <= 0:
                age = -shift
                if age >= self._window:
                    self.stale += 1
                elif (self._seen >> age) & 1:
                    self.duplicate += 1
                else:
                    self._seen |= 1 << age
                    self.stale += 1
                    self.unique += 1
                    first = self.first_seq
                    if first is not None and seq < first:
                        self.first_seq = seq
                return False
            if shift >= self._window:
                self._seen = 1  # a jump past the window: nothing earlier can be classified
            else:
                # Keep only `window` bits so that memory stays bounded.
                self._seen = ((self._seen << shift) | 1) & self._mask
        self.latest = sample
        self.latest_recv_time_s = recv_time_s
        self.accepted += 1
        self.unique += 1
        self._accepted_delay.add(delay_s)
        return True

    def _take_up(self) -> None:
        """Forget the followed stream's numbering: the next sample starts a stream afresh."""
        self.switches += 1
        self.latest = None
        self.unique = 0
        self.first_seq = None
        self._seen = 0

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
