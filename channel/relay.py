"""The channel relay: forwards q and y through the impairment models, in real time.

Each sample is validated, its fate drawn by its direction's `Impairment`, each copy published by
a timer thread when due. The relay publishes its statistics, takes a new profile while running
(never one naming a file), bounds what it holds, and answers link probes outside the impairment.
Design: docs/design.md, "The relay"; the models: docs/equations.md, section 11.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from channel.control import ChannelStats, LinkStats, RecordError, SetProfile, from_json
from channel.logs import Refusals
from channel.messages import RunningStats
from channel.scheduler import TickStats
from channel.transport import RateLimit
from channel.wire import Kind, Reason, Rejects, decode_json, decode_sample
from link.impairment import Impairment
from link.profiles import MAX_DELAY_MS, ChannelProfile

SPIN_S = 0.0002  # the timer sleeps until this long before a delivery, then spins, s
MAX_INPUT_HZ = 2000.0  # samples per second and direction taken in (q and y are sent at 500)
MAX_IN_FLIGHT = 20_000  # copies held at most (500 Hz x 2 directions x 10 s x duplicates)
MAX_HOLD_S = MAX_DELAY_MS * 1e-3  # no copy is held longer than the longest valid delay, s
MAX_PROFILES_PER_S = 5.0  # reconfigurations taken per second
MAX_PROFILE_BYTES = 24 * 1024  # a longer profile document is left out of channel/stats
LINK_DIRECTION = {"q": "master_to_slave", "y": "slave_to_master"}  # the outages' names


@dataclass
class DirectionStats:
    """What one direction of the relay saw and did."""

    received: int = 0  # valid samples in
    rejected: int = 0  # payloads the decoder refused, or over the input rate
    dropped: int = 0  # lost by the impairment (loss model or outage)
    outage_dropped: int = 0  # of which arrived while this direction was in an outage
    overflow: int = 0  # copies dropped because MAX_IN_FLIGHT or MAX_HOLD_S was reached
    forwarded: int = 0  # copies published
    injected_delay: RunningStats = field(default_factory=RunningStats)  # drawn delay, s
    end_to_end: RunningStats = field(default_factory=RunningStats)  # publish - sender stamp, s
    timer_error: TickStats = field(default_factory=TickStats)  # publish - due, ns

    def summary(self) -> dict[str, Any]:
        inj = self.injected_delay.summary()
        te = self.timer_error
        e2e = self.end_to_end.summary()
        return {
            "received": self.received,
            "rejected": self.rejected,
            "dropped": self.dropped,
            "outage_dropped": self.outage_dropped,
            "overflow": self.overflow,
            "forwarded": self.forwarded,
            "drop_rate": self.dropped / self.received if self.received else None,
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

    def __init__(
        self, profile: ChannelProfile, seed: int, publish: Callable[[str, bytes], object]
    ) -> None:
        self._publish = publish
        self._lock = threading.Condition(threading.Lock())
        # (due time s, tie-break, direction, output key, payload, sender's stamp s)
        self._heap: list[tuple[float, int, str, str, bytes, float]] = []
        self._tie = itertools.count()
        self._stop = False
        self.rejects = Rejects()
        self.stats = {"q": DirectionStats(), "y": DirectionStats()}
        self._input_limit = {"q": RateLimit(MAX_INPUT_HZ), "y": RateLimit(MAX_INPUT_HZ)}
        self._profile_limit = RateLimit(MAX_PROFILES_PER_S, burst=2.0)
        self.seed = seed
        # Until start(), the link's t = 0 is the construction (a relay driven by offer()
        # calls without its timer thread, in a test).
        self._configure(profile, seed, time.monotonic())
        self._thread = threading.Thread(target=self._run, name="relay-timer", daemon=True)

    def _configure(self, profile: ChannelProfile, seed: int, origin_s: float) -> None:
        self.profile = profile
        self.origin_s = origin_s  # t = 0 of the profile's outages, time.monotonic() s
        self.impairments: dict[str, Impairment] = {
            d: profile.build_link(seed, LINK_DIRECTION[d], origin_s=origin_s) for d in ("q", "y")
        }

    def start(self) -> None:
        """Start forwarding: t = 0 of the outages of the profile the relay was made with."""
        with self._lock:
            self.origin_s = time.monotonic()
            for imp in self.impairments.values():
                imp.origin_s = self.origin_s
        self._thread.start()

    def stop(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def reconfigure(self, profile: ChannelProfile, seed: int | None = None) -> None:
        """Take a new profile from now on (fresh statistics; t = 0 of its outages now)."""
        with self._lock:
            self._configure(profile, self.seed if seed is None else seed, time.monotonic())
            self.stats = {"q": DirectionStats(), "y": DirectionStats()}

    def offer(self, direction: str, key_out: str, payload: bytes, now_s: float) -> None:
        """A payload arrived for `direction` ("q" or "y"): validate, impair, schedule."""
        kind = Kind.MASTER_Q if direction == "q" else Kind.SLAVE_Y
        with self._lock:
            st = self.stats[direction]
            if not self._input_limit[direction].allow(now_s):
                self.rejects.add(Reason.RATE)
                st.rejected += 1
                return
            sample = decode_sample(payload, kind, self.rejects)
            if sample is None:
                st.rejected += 1
                return
            st.received += 1
            impairment = self.impairments[direction]
            times = impairment.deliveries(now_s)
            if not times:
                st.dropped += 1
                if impairment.in_outage(now_s):
                    st.outage_dropped += 1
                return
            room = MAX_IN_FLIGHT - len(self._heap)
            kept = tuple(t for t in times if t - now_s <= MAX_HOLD_S)[: max(0, room)]
            if len(kept) < len(times):
                st.overflow += len(times) - len(kept)
                if not kept:
                    return
                times = kept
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

    def summary(self) -> dict[str, Any]:
        with self._lock:
            now = time.monotonic()
            out: dict[str, Any] = {
                "profile": self.profile.to_dict(),
                "seed": self.seed,
                "link_time_s": now - self.origin_s,
                "outages": [o.to_dict() for o in self.profile.outages],
            }
            for d in ("q", "y"):
                out[d] = {**self.stats[d].summary(), "outage": self.impairments[d].in_outage(now)}
            out["in_flight"] = len(self._heap)
            out["rejects"] = self.rejects.as_dict()
            return out

    def reject_oversized(self, direction: str) -> None:
        """A payload too long to be a sample, dropped before it was copied or decoded."""
        with self._lock:
            self.rejects.add(Reason.SIZE)
            self.stats[direction].rejected += 1

    def channel_stats(self, refused: Refusals | None = None) -> ChannelStats:
        """The relay's status record, as published on channel/stats. The profile in force
        travels with it unless its document is longer than MAX_PROFILE_BYTES (a long trace,
        many outages): then only its name does, so that the record always fits a message."""
        s = self.summary()
        profile: ChannelProfile | None = self.profile
        if len(json.dumps(s["profile"])) > MAX_PROFILE_BYTES:
            profile = None
        return ChannelStats(
            profile_name=self.profile.name,
            profile=profile,
            seed=self.seed,
            link_time_s=s["link_time_s"],
            q=LinkStats(**s["q"]),
            y=LinkStats(**s["y"]),
            in_flight=s["in_flight"],
            rejects=s["rejects"],
            refused=None if refused is None else refused.latest,
            refusals=0 if refused is None else refused.count,
        )

    def handle_profile_message(self, payload: bytes, now_s: float | None = None) -> str | None:
        """A reconfiguration message; returns an error line (and changes nothing) if bad."""
        if not self._profile_limit.allow(time.monotonic() if now_s is None else now_s):
            self.rejects.add(Reason.RATE)
            return "channel/profile: more than 5 reconfigurations a second; ignored"
        msg = decode_json(payload, self.rejects)
        if msg is None:
            return "channel/profile: not a valid JSON message"
        try:
            # Never a file: a profile from the network names no path on this host.
            cmd = from_json(msg.body, (SetProfile,))
        except RecordError as exc:
            self.rejects.add(Reason.RECORD)
            return f"channel/profile: {exc}"
        if cmd.seed is not None and not 0 <= cmd.seed < 2**32:
            return "channel/profile: seed must be an integer in [0, 2**32)"
        self.reconfigure(cmd.profile, cmd.seed)
        return None
