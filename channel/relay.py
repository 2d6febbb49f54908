"""The channel relay: forwards q and y through the impairment models, in real time.

    master --<prefix>/master/q--> relay --(delay, loss)--> <prefix>/relay/q --> slave
    master <--<prefix>/relay/y--- relay <-(delay, loss)--- <prefix>/slave/y --- slave

Each arriving sample is validated (the wire decoder), then the direction's `Impairment` draws
its fate: lost, or one or more delivery times. Deliveries go into a heap; one timer thread
sleeps until the earliest is due (then spins the last 0.3 ms) and publishes it, so the delay is
realised by a timer, never by sleeping in the receive callback. The relay publishes its
realised statistics on `<prefix>/channel/stats` every 0.5 s and takes a new profile (a
`ChannelProfile.to_dict()` as JSON, optionally `{"profile": ..., "seed": N}`) on
`<prefix>/channel/profile` while running; samples already in flight keep their times.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from dataclasses import dataclass, field

from channel.impairment import Impairment
from channel.messages import RunningStats
from channel.profiles import ChannelProfile, profile_from_dict
from channel.scheduler import TickStats
from channel.wire import Kind, Rejects, decode_json, decode_sample

SPIN_S = 0.0002  # the timer sleeps until this long before a delivery, then spins, s


@dataclass
class DirectionStats:
    """What one direction of the relay saw and did."""

    received: int = 0  # valid samples in
    rejected: int = 0  # payloads the decoder refused
    dropped: int = 0  # lost by the impairment
    forwarded: int = 0  # copies published
    injected_delay: RunningStats = field(default_factory=RunningStats)  # drawn delay, s
    end_to_end: RunningStats = field(default_factory=RunningStats)  # publish - sender stamp, s
    timer_error: TickStats = field(default_factory=TickStats)  # publish - due, ns

    def summary(self) -> dict:
        inj = self.injected_delay.summary()
        te = self.timer_error
        e2e = self.end_to_end.summary()
        return {
            "received": self.received,
            "rejected": self.rejected,
            "dropped": self.dropped,
            "forwarded": self.forwarded,
            "loss_rate": self.dropped / self.received if self.received else None,
            "delay_mean_ms": _ms(inj.mean_s),
            "delay_std_ms": _ms(inj.std_s),
            "delay_min_ms": _ms(inj.min_s),
            "delay_max_ms": _ms(inj.max_s),
            "end_to_end_mean_ms": _ms(e2e.mean_s),
            "timer_error_p50_us": _us_of_ns(te, te.percentile_ns(50.0)),
            "timer_error_p99_us": _us_of_ns(te, te.percentile_ns(99.0)),
            "timer_error_max_us": _us_of_ns(te, te.max_ns),
        }


def _ms(x: float) -> float | None:
    return None if math.isnan(x) else 1e3 * x


def _us_of_ns(stats: TickStats, x_ns: float) -> float | None:
    return 1e-3 * x_ns if stats.ticks else None


class Relay:
    """Impairs and forwards both directions; `publish(key_out, payload)` does the sending."""

    def __init__(self, profile: ChannelProfile, seed: int, publish) -> None:
        self._publish = publish
        self._lock = threading.Condition(threading.Lock())
        # (due time s, tie-break, direction, output key, payload, sender's stamp s)
        self._heap: list[tuple[float, int, str, str, bytes, float]] = []
        self._tie = itertools.count()
        self._stop = False
        self.rejects = Rejects()
        self.stats = {"q": DirectionStats(), "y": DirectionStats()}
        self.seed = seed
        self._configure(profile, seed)
        self._thread = threading.Thread(target=self._run, name="relay-timer", daemon=True)

    def _configure(self, profile: ChannelProfile, seed: int) -> None:
        self.profile = profile
        self.impairments: dict[str, Impairment] = {
            "q": profile.build(2 * seed),
            "y": profile.build(2 * seed + 1),
        }

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def reconfigure(self, profile: ChannelProfile, seed: int | None = None) -> None:
        """Take a new profile from now on (fresh statistics)."""
        with self._lock:
            self._configure(profile, self.seed if seed is None else seed)
            self.stats = {"q": DirectionStats(), "y": DirectionStats()}

    def offer(self, direction: str, key_out: str, payload: bytes, now_s: float) -> None:
        """A payload arrived for `direction` ("q" or "y"): validate, impair, schedule."""
        kind = Kind.MASTER_Q if direction == "q" else Kind.SLAVE_Y
        sample = decode_sample(payload, kind, self.rejects)
        with self._lock:
            st = self.stats[direction]
            if sample is None:
                st.rejected += 1
                return
            st.received += 1
            times = self.impairments[direction].deliveries(now_s)
            if not times:
                st.dropped += 1
                return
            if len(times) == 1 and times[0] <= now_s:
                # No delay drawn: forward at once, without a hand-off to the timer thread.
                st.injected_delay.add(0.0)
                immediate = True
            else:
                immediate = False
            for t_due in () if immediate else times:
                st.injected_delay.add(t_due - now_s)
                heapq.heappush(
                    self._heap,
                    (t_due, next(self._tie), direction, key_out, payload, sample.send_time_s),
                )
            self._lock.notify_all()
        if immediate:
            self._publish(key_out, payload)
            done = time.monotonic()
            with self._lock:
                st.forwarded += 1
                st.timer_error.record(round((done - now_s) * 1e9))
                st.end_to_end.add(done - sample.send_time_s)

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._stop and (
                    not self._heap or self._heap[0][0] - time.monotonic() > SPIN_S
                ):
                    timeout = None if not self._heap else self._heap[0][0] - time.monotonic()
                    self._lock.wait(None if timeout is None else max(0.0, timeout - SPIN_S))
                if self._stop:
                    return
                t_due, _, direction, key_out, payload, send_s = self._heap[0]
            while time.monotonic() < t_due:
                pass
            with self._lock:
                if not self._heap or self._heap[0][0] != t_due:
                    continue  # an earlier delivery arrived meanwhile: serve it first
                heapq.heappop(self._heap)
            self._publish(key_out, payload)
            now = time.monotonic()
            with self._lock:
                st = self.stats[direction]
                st.forwarded += 1
                st.timer_error.record(round((now - t_due) * 1e9))
                st.end_to_end.add(now - send_s)

    def summary(self) -> dict:
        with self._lock:
            return {
                "profile": self.profile.to_dict(),
                "seed": self.seed,
                "q": self.stats["q"].summary(),
                "y": self.stats["y"].summary(),
                "in_flight": len(self._heap),
                "rejects": self.rejects.as_dict(),
            }

    def handle_profile_message(self, payload: bytes) -> str | None:
        """A reconfiguration message; returns an error line (and changes nothing) if bad."""
        msg = decode_json(payload, self.rejects)
        if msg is None:
            return "channel/profile: not a valid JSON message"
        body = msg.body
        data = body.get("profile", body)
        seed = body.get("seed") if "profile" in body else None
        if seed is not None and not isinstance(seed, int):
            return "channel/profile: seed must be an integer"
        try:
            profile = profile_from_dict(data, "channel/profile")
        except (ValueError, TypeError) as exc:
            return str(exc)
        self.reconfigure(profile, seed)
        return None
