"""Measure a real zenoh link: the prober (pings at a fixed rate to an echo,
`channel.echo`) and the analysis that turns the answers into one-way delays, losses, bursts and
reordering (README.md, "Measuring a real link"); the wire and the validation of every answer
are in `channel.echo`.
"""

from __future__ import annotations

import itertools
import math
import statistics
import threading
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from channel.echo import (
    ACK_BITS,
    ECHO_KINDS,
    MAX_PROBE_DURATION_S,
    MAX_PROBE_RATE_HZ,
    MAX_PROBE_SAMPLES,
    PONG_SIZE,
    Ping,
    Pong,
    decode_pong,
    encode_ping,
)
from channel.transport import declare_teleop_publisher, new_epoch
from channel.wire import Reason, Rejects


class Reply(NamedTuple):
    pong: Pong
    recv_mono_ns: int  # the prober's monotonic clock when the pong arrived
    recv_real_ns: int  # the prober's wall clock when the pong arrived


class ProbeLog:
    """What a probe sent and what came back: the prober's record, filled by `send` (its loop)
    and `take` (the zenoh callback), read by `analyse` once the probe is over."""

    def __init__(self, rate_hz: float, echo: str = "any") -> None:
        if echo not in ("any", "peer", "relay"):
            raise ValueError(f"echo must be any, peer or relay, got {echo!r}")
        self.rate_hz = rate_hz
        self.epoch = new_epoch()
        self.echo = echo
        self.send_mono_ns = array("q")
        self.send_real_ns = array("q")
        self.replies: list[Reply] = []
        self.followed: tuple[int, int] | None = None  # (echo epoch, kind) answered by
        self.rejects = Rejects()
        self.ignored = {"other_probe": 0, "other_echo": 0, "forged": 0}
        self.interrupted = False  # Ctrl-C ended the probe before its duration
        self._lock = threading.Lock()

    def send(self, mono_ns: int, real_ns: int) -> Ping:
        with self._lock:
            seq = len(self.send_mono_ns)
            self.send_mono_ns.append(mono_ns)
            self.send_real_ns.append(real_ns)
        return Ping(self.epoch, seq, mono_ns, real_ns)

    def take(self, data: object, recv_mono_ns: int, recv_real_ns: int) -> bool:
        """Validate one pong and keep it; False (counted) when it is not an answer to this
        probe, from the echo it follows, to a ping it sent. The first valid answer chooses
        the echo to follow (of the kind `echo` asks for)."""
        pong = decode_pong(data, self.rejects)
        if pong is None:
            return False
        with self._lock:
            if pong.probe_epoch != self.epoch:
                self.ignored["other_probe"] += 1
                return False
            n = len(self.send_mono_ns)
            if (
                pong.ping_seq >= n
                or pong.ack_top >= n
                or pong.ack_top < pong.ping_seq
                or pong.seq > 2 * n + 16  # at most one answer per copy of a ping
                or self.send_mono_ns[pong.ping_seq] != pong.ping_send_mono_ns
                or recv_mono_ns < pong.ping_send_mono_ns
            ):
                self.ignored["forged"] += 1
                return False
            who = (pong.echo_epoch, pong.echo_kind)
            if self.followed is None and self.echo in ("any", ECHO_KINDS[pong.echo_kind]):
                self.followed = who
            if who != self.followed:
                self.ignored["other_echo"] += 1
                return False
            self.replies.append(Reply(pong, recv_mono_ns, recv_real_ns))
        return True


def probe_pings(rate_hz: float, duration_s: float, what: str = "rate x duration") -> int:
    """The pings of a probe at `rate_hz` for `duration_s`; a ValueError naming `what` beyond
    what one trace holds (MAX_PROBE_SAMPLES)."""
    n = max(1, round(rate_hz * duration_s))
    if n > MAX_PROBE_SAMPLES:
        raise ValueError(f"{what} is {n} pings, more than {MAX_PROBE_SAMPLES} (the longest trace)")
    return n


def run_probe(
    session: Any,
    key_ping: str,
    keys_pong: Sequence[str],
    rate_hz: float,
    duration_s: float,
    drain_s: float = 2.0,
    echo: str = "any",
    progress: Callable[[float], None] | None = None,
) -> ProbeLog:
    """Ping at `rate_hz` for `duration_s` (absolute deadlines: a late ping does not shift the
    next ones), listening for answers on `keys_pong`, then wait `drain_s` for the last ones.
    `echo` ("any", "peer" or "relay"): the kind of echo to follow (the first that answers)."""
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= MAX_PROBE_RATE_HZ):
        raise ValueError(f"rate must lie in (0, {MAX_PROBE_RATE_HZ:g}] Hz, got {rate_hz!r}")
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= MAX_PROBE_DURATION_S):
        raise ValueError(
            f"duration must lie in (0, {MAX_PROBE_DURATION_S:g}] s, got {duration_s!r}"
        )
    n = probe_pings(rate_hz, duration_s)
    log = ProbeLog(rate_hz, echo)

    def on_pong(sample: Any) -> None:
        if len(sample.payload) != PONG_SIZE:
            log.rejects.add(Reason.SIZE)
            return
        log.take(sample.payload.to_bytes(), time.monotonic_ns(), time.time_ns())

    pub = declare_teleop_publisher(session, key_ping)
    subs = [session.declare_subscriber(k, on_pong) for k in keys_pong]
    try:
        period_ns = 1e9 / rate_hz
        t0 = time.monotonic_ns() + 50_000_000  # 50 ms for the subscription to spread
        next_report = 1.0
        try:
            for i in range(n):
                due = t0 + round(i * period_ns)
                wait = (due - time.monotonic_ns()) * 1e-9
                if wait > 0:
                    time.sleep(wait)
                pub.put(encode_ping(log.send(time.monotonic_ns(), time.time_ns())))
                if progress is not None and (i + 1) / n >= next_report / 10:
                    progress((i + 1) / n)
                    next_report += 1
        except KeyboardInterrupt:  # Ctrl-C ends the probe early: what was sent is measured
            log.interrupted = True
        try:
            time.sleep(drain_s)
        except KeyboardInterrupt:  # a second Ctrl-C: no more waiting for the last answers
            log.interrupted = True
    finally:
        for sub in subs:
            sub.undeclare()
        pub.undeclare()
    return log


# ---------------------------------------------------------------------------------------
# Analysis (pure)


def _runs(lost: Sequence[bool]) -> list[int]:
    """The lengths of the runs of consecutive True."""
    runs, n = [], 0
    for x in lost:
        if x:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def _percentile(sorted_vals: Sequence[float], q: float) -> float:
    if not sorted_vals:
        return math.nan
    k = min(len(sorted_vals) - 1, max(0, math.ceil(q * len(sorted_vals)) - 1))
    return sorted_vals[k]


def delay_summary(delays_ms: Sequence[float]) -> dict[str, float]:
    s = sorted(delays_ms)
    if not s:
        return {k: math.nan for k in ("mean", "std", "min", "p50", "p90", "p99", "max")}
    return {
        "mean": statistics.fmean(s),
        "std": statistics.pstdev(s),
        "min": s[0],
        "p50": _percentile(s, 0.5),
        "p90": _percentile(s, 0.9),
        "p99": _percentile(s, 0.99),
        "max": s[-1],
    }


def _loss_summary(lost: Sequence[bool]) -> dict[str, float]:
    runs = _runs(lost)
    return {
        "samples": float(len(lost)),
        "lost": float(sum(lost)),
        "loss_rate": sum(lost) / len(lost) if lost else math.nan,
        "bursts": float(len(runs)),
        "burst_mean": statistics.fmean(runs) if runs else 0.0,
        "burst_max": float(max(runs, default=0)),
    }


def _fill(delays: list[float | None], delivered: Sequence[bool]) -> tuple[list[float | None], int]:
    """Per sample: None if lost, else its delay; a delivered sample whose delay is unknown
    (its answer was lost) takes the last known delay before it (else the first after it).
    Returns the records and how many delays were so filled in."""
    known = [d for d in delays if d is not None]
    if not known:
        raise ValueError("no round trip completed: nothing was measured (is the echo up?)")
    last = known[0]
    out: list[float | None] = []
    filled = 0
    for d, ok in zip(delays, delivered, strict=True):
        if not ok:
            out.append(None)
        elif d is None:
            out.append(last)
            filled += 1
        else:
            out.append(d)
            last = d
    return out, filled


@dataclass
class ProbeReport:
    """A probe's figures (`summary`, JSON-ready) and the per-sample records of the direction
    it was asked for (`records`: delay in ms, or None for a lost sample) for a trace profile."""

    summary: dict[str, Any]
    records: list[float | None]


class AckWindows:
    """Which of `n` pings the received acknowledgements acknowledge and cover (each window:
    the ACK_BITS pings up to its `ack_top`), in time linear in the replies: OR-ing every
    window into one n-bit integer was quadratic (7.4 s for a million replies)."""

    SPAN = 8192  # pings a run of windows may spread over before it is merged into the whole

    def __init__(self, n: int) -> None:
        self.n = n
        self._acked = bytearray((n + 7) // 8)
        self._cover = array("q", bytes(8 * (n + 1)))  # +1 where a window starts, -1 past it
        self._lo = 0  # the first ping of the run of windows gathered in `_run`
        self._run = 0

    def add(self, ack_top: int, ack: int) -> None:
        """One acknowledgement: bit k of `ack` set says ping ack_top - (ACK_BITS - 1) + k
        was received (0 <= ack_top < n, as `ProbeLog.take` keeps them)."""
        base = ack_top - (ACK_BITS - 1)
        lo, hi = max(base, 0), min(ack_top + 1, self.n)
        if lo < hi:
            self._cover[lo] += 1
            self._cover[hi] -= 1
        if base < 0:  # the window reaches before ping 0
            ack, base = ack >> -base, 0
        if self._run and not self._lo <= base < self._lo + self.SPAN:
            self._merge()
        if not self._run:  # a new run of windows, from here
            self._lo = base - base % 8
        self._run |= ack << (base - self._lo)

    def _merge(self) -> None:
        if self._run:  # (its bit 0 is ping _lo, a multiple of 8)
            start = self._lo // 8
            size = min((self._run.bit_length() + 7) // 8, len(self._acked) - start)
            held = int.from_bytes(self._acked[start : start + size], "little")
            merged = (held | self._run) & ((1 << (8 * size)) - 1)
            self._acked[start : start + size] = merged.to_bytes(size, "little")
        self._run = 0

    def acked(self) -> list[bool]:
        """Per ping: acknowledged by some window."""
        self._merge()
        return _bits(int.from_bytes(self._acked, "little"), self.n)

    def covered(self) -> list[bool]:
        """Per ping: inside some received window."""
        return [c > 0 for c in itertools.accumulate(self._cover[: self.n])]


def _bits(value: int, n: int) -> list[bool]:
    """Bits 0 .. n-1 of `value`."""
    text = bin(value)[2:][::-1][:n]
    return [c == "1" for c in text] + [False] * (n - len(text))


def analyse(log: ProbeLog, synchronised: bool = False, direction: str = "forward") -> ProbeReport:
    """One-way delays (half the round trip less the echo's hold time, or the wall clocks'
    differences when `synchronised`), losses, bursts, duplicates and reordering per
    direction. `direction`: "forward" (prober to echo: one record per ping) or "return" (echo
    to prober: one record per pong the echo sent). A ping is delivered when an answer to it,
    or an acknowledgement covering it, came back; a ping that no acknowledgement received
    covers has an unknown fate (a return blackout longer than the window): counted lost, and
    said in the warnings."""
    if direction not in ("forward", "return"):
        raise ValueError(f"direction must be forward or return, got {direction!r}")
    n = len(log.send_mono_ns)
    fwd: list[float | None] = [None] * n
    windows = AckWindows(n)  # which pings the acknowledgements received cover and acknowledge
    pong_seen: dict[int, float] = {}  # pong seq -> return delay (ms)
    order: list[int] = []
    rtts: list[float] = []
    reordered_fwd = duplicates_fwd = duplicates_ret = 0
    refused = [r.pong.refused for r in log.replies]
    negative = 0
    for r in log.replies:
        p = r.pong
        i = p.ping_seq
        hold_ns = p.send_mono_ns - p.recv_mono_ns
        rtt_ns = r.recv_mono_ns - log.send_mono_ns[i]
        if synchronised:
            d_fwd = (p.recv_real_ns - log.send_real_ns[i]) * 1e-6
            d_ret = (r.recv_real_ns - p.send_real_ns) * 1e-6
        else:
            d_fwd = d_ret = max(0.0, (rtt_ns - hold_ns) * 0.5e-6)
        negative += (d_fwd < 0.0) + (d_ret < 0.0)
        d_fwd, d_ret = max(0.0, d_fwd), max(0.0, d_ret)
        if fwd[i] is None:
            fwd[i] = d_fwd
            rtts.append(rtt_ns * 1e-6)
        if p.seq in pong_seen:
            duplicates_ret += 1
        else:
            pong_seen[p.seq] = d_ret
            order.append(p.seq)
        windows.add(p.ack_top, p.ack)
        reordered_fwd = max(reordered_fwd, p.reordered)
        duplicates_fwd = max(duplicates_fwd, p.duplicates)
    delivered = [a or d is not None for a, d in zip(windows.acked(), fwd, strict=True)]
    covered = windows.covered()
    fate_unknown = [i for i, d in enumerate(fwd) if d is None and not covered[i]]
    unknown = len(fate_unknown)
    last_acked = max((r.pong.ack_top for r in log.replies), default=-1)
    at_end = sum(i > last_acked for i in fate_unknown)  # after every answer's window
    pongs_sent = max(pong_seen, default=-1) + 1
    ret_lost = [j not in pong_seen for j in range(pongs_sent)]
    reordered_ret, top = 0, -1
    for j in order:
        if j < top:
            reordered_ret += 1
        top = max(top, j)
    fwd_lost = [not d for d in delivered]
    fwd_records, fwd_filled = _fill(fwd, delivered)
    ret_records = [None if lost else pong_seen[j] for j, lost in enumerate(ret_lost)]
    duration = (log.send_mono_ns[-1] - log.send_mono_ns[0]) * 1e-9 if n > 1 else 0.0
    gaps = sorted((log.send_mono_ns[k + 1] - log.send_mono_ns[k]) * 1e-3 for k in range(n - 1))
    refused_here = max(refused) - min(refused) if refused else 0
    summary: dict[str, Any] = {
        "method": "synchronised clocks" if synchronised else "round trip / 2",
        "echo": ECHO_KINDS[log.followed[1]] if log.followed else None,
        "rate_hz": log.rate_hz,
        "sent": n,
        "interrupted": log.interrupted,
        "duration_s": duration,
        "send_period_us": {"p50": _percentile(gaps, 0.5), "p99": _percentile(gaps, 0.99)},
        "answers": len(log.replies),
        "rtt_ms": delay_summary(rtts),
        "forward": {
            **_loss_summary(fwd_lost),
            "duplicates": float(duplicates_fwd),
            "reordered": float(reordered_fwd),
            "delay_ms": delay_summary([d for d in fwd if d is not None]),
            "delays_filled_in": float(fwd_filled),
            "fate_unknown": float(unknown),
        },
        "return": {
            **_loss_summary(ret_lost),
            "duplicates": float(duplicates_ret),
            "reordered": float(reordered_ret),
            "delay_ms": delay_summary([d for d in ret_records if d is not None]),
        },
        "echo_refused": float(refused_here),
        "ignored": dict(log.ignored) | {"invalid": log.rejects.total},
        "direction": direction,
        "warnings": [],
    }
    warn = summary["warnings"].append
    if negative:
        warn(f"{negative} one-way delays came out negative and were set to 0: the clocks are "
             "not synchronised to better than the delay (drop --synchronised-clocks)")  # fmt: skip
    if at_end:
        warn(f"the last {at_end} pings: no answer that came back acknowledges them (the "
             "answers to a probe's last pings, lost, look like their pings lost): counted "
             "lost, their fate unknown")  # fmt: skip
    if unknown - at_end:
        warn(f"{unknown - at_end} pings fell outside every acknowledgement that came back (a "
             f"return blackout over {ACK_BITS} pings long): counted lost, their fate "
             "unknown")  # fmt: skip
    if refused_here:
        warn(f"the echo refused {refused_here} pings over its rate limit (another probe, or a "
             "flood, at the same time): the forward loss is overstated")  # fmt: skip
    if log.ignored["other_echo"]:
        warn(f"{log.ignored['other_echo']} answers from another echo were ignored (this probe "
             "followed the first to answer; --echo peer or relay chooses)")  # fmt: skip
    if log.ignored["other_probe"]:
        warn(f"{log.ignored['other_probe']} answers to another probe were heard (two probes "
             "on one prefix share the echo's rate)")  # fmt: skip
    if log.ignored["forged"] or log.rejects.total:
        warn(f"{log.ignored['forged']} answers that match no ping sent and "
             f"{log.rejects.total} malformed ones were refused")  # fmt: skip
    if duplicates_fwd or duplicates_ret:
        warn("the link duplicates samples: the trace replays each sample's first copy only")
    if log.interrupted:
        warn(f"interrupted: {n} pings were sent before Ctrl-C")
    if n and not log.replies:
        warn("no answer came back: is an echo running on this prefix?")
    records = fwd_records if direction == "forward" else ret_records
    return ProbeReport(summary, records)
