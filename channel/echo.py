"""A link probe's wire and its echo: pings, pongs, their validating decoders, and the echo that
answers them (`quadteleop probe --serve`, and the relay).

The prober and the analysis are the `probe` package's. Usage: README.md, "Measuring a real
link"; layouts and validation: docs/design.md, "Keys and wire format" and "The link probe's
echo"; the delay arithmetic: docs/equations.md, section 11.
"""

from __future__ import annotations

import functools
import heapq
import itertools
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from channel.transport import RateLimit, declare_teleop_publisher, new_epoch
from channel.wire import MAGIC, VERSION, Kind, Reason, Rejects, read_header
from link.impairment import LINK_DIRECTIONS, MAX_TRACE_VALUES, Impairment
from link.profiles import ChannelProfile

PING = struct.Struct("<2sBBIQqq16x")
PONG = struct.Struct("<2sBBIQqIB3xQqqqqQIII4x128s")
PING_SIZE = PING.size  # 48: the size of a q(k) or y(k) sample
PONG_SIZE = PONG.size  # 232
ECHO_PEER = 1  # `quadteleop probe --serve`
ECHO_RELAY = 2  # the channel relay
ECHO_KINDS = {ECHO_PEER: "peer", ECHO_RELAY: "relay"}
MAX_PROBE_RATE_HZ = 10_000.0  # fastest probe, and the echo's answer budget, pings/s
MAX_PROBE_DURATION_S = 3600.0  # longest probe, s
MAX_HOLD_NS = 1_000_000_000  # an echo that held a ping longer than 1 s is not believed
ACK_BITS = 1024  # the acknowledgement window, pings
ACK_BYTES = ACK_BITS // 8
_U32 = (1 << 32) - 1  # the pong's counters saturate here
MAX_PROBES = 8  # probes an echo keeps a state for at once
MAX_SEQ_JUMP = 100_000  # a ping this far ahead of its probe's highest is refused
MAX_PROBE_SAMPLES = MAX_TRACE_VALUES  # most pings of one probe: what one trace holds


class Ping(NamedTuple):
    epoch: int  # the probe's identity
    seq: int  # ping number, from 0
    send_mono_ns: int  # the prober's monotonic clock at send
    send_real_ns: int  # the prober's wall clock at send


class Pong(NamedTuple):
    echo_epoch: int  # the echo's identity
    seq: int  # pong number for this probe, from 0
    send_mono_ns: int  # the echo's monotonic clock at send
    probe_epoch: int  # the probe it answers
    echo_kind: int  # ECHO_PEER or ECHO_RELAY
    ping_seq: int  # the ping it answers
    ping_send_mono_ns: int  # that ping's send time, echoed
    recv_mono_ns: int  # the echo's monotonic clock when the ping arrived
    recv_real_ns: int  # the echo's wall clock when the ping arrived
    send_real_ns: int  # the echo's wall clock at send
    ack_top: int  # the highest ping seq the echo has received
    reordered: int  # pings that arrived after a later one, so far
    duplicates: int  # pings that arrived a second time, so far
    refused: int  # pings of any probe the echo refused (its rate limit), so far
    ack: int  # bit k set: ping ack_top - (ACK_BITS - 1) + k received


def encode_ping(p: Ping) -> bytes:
    return PING.pack(MAGIC, VERSION, Kind.PROBE_PING, p.epoch, p.seq, p.send_mono_ns,
                     p.send_real_ns)  # fmt: skip


def decode_ping(data: object, rejects: Rejects) -> Ping | None:
    """A PROBE_PING, or None (the reason counted)."""
    h = read_header(data, rejects)
    if h is None:
        return None
    if h.kind != Kind.PROBE_PING:
        rejects.add(Reason.WRONG_KIND)
        return None
    if len(h.data) != PING_SIZE:
        rejects.add(Reason.LENGTH)
        return None
    real_ns = PING.unpack_from(h.data)[6]
    if real_ns < 0:
        rejects.add(Reason.TIME)
        return None
    return Ping(h.epoch, h.seq, h.send_time_ns, real_ns)


def encode_pong(p: Pong) -> bytes:
    return PONG.pack(MAGIC, VERSION, Kind.PROBE_PONG, p.echo_epoch, p.seq, p.send_mono_ns,
                     p.probe_epoch, p.echo_kind, p.ping_seq, p.ping_send_mono_ns,
                     p.recv_mono_ns, p.recv_real_ns, p.send_real_ns, p.ack_top, p.reordered,
                     p.duplicates, p.refused, p.ack.to_bytes(ACK_BYTES, "little"))  # fmt: skip


def decode_pong(data: object, rejects: Rejects) -> Pong | None:
    """A PROBE_PONG, or None (the reason counted): its own fields in range and in order
    (received before sent, held under a second); whether it answers this prober's ping is the
    prober's check (`ProbeLog.take`)."""
    h = read_header(data, rejects)
    if h is None:
        return None
    if h.kind != Kind.PROBE_PONG:
        rejects.add(Reason.WRONG_KIND)
        return None
    if len(h.data) != PONG_SIZE:
        rejects.add(Reason.LENGTH)
        return None
    (_, _, _, _, _, _, probe_epoch, kind, ping_seq, ping_send, recv_mono, recv_real, send_real,
     top, reordered, duplicates, refused, ack) = PONG.unpack_from(h.data)  # fmt: skip
    pong = Pong(h.epoch, h.seq, h.send_time_ns, probe_epoch, kind, ping_seq, ping_send,
                recv_mono, recv_real, send_real, top, reordered, duplicates, refused,
                int.from_bytes(ack, "little"))  # fmt: skip
    if pong.echo_kind not in ECHO_KINDS:
        rejects.add(Reason.RANGE)
        return None
    if pong.ping_seq >= 1 << 63 or pong.ack_top >= 1 << 63:
        rejects.add(Reason.SEQ)
        return None
    hold = pong.send_mono_ns - pong.recv_mono_ns
    if min(pong.ping_send_mono_ns, pong.recv_mono_ns, pong.recv_real_ns, pong.send_real_ns) < 0:
        rejects.add(Reason.TIME)
        return None
    if not 0 <= hold <= MAX_HOLD_NS:
        rejects.add(Reason.TIME)
        return None
    return pong


@dataclass
class _ProbeState:
    """What an echo keeps of one probe."""

    pongs: int = 0  # pongs sent for this probe
    top: int = -1  # highest ping seq received
    ack: int = 0  # bit k: ping top - (ACK_BITS - 1) + k received
    reordered: int = 0
    duplicates: int = 0


@dataclass
class EchoState:
    """The echo's rule: for each of the last MAX_PROBES probes (by epoch), number the pongs,
    acknowledge the last ACK_BITS pings, count the pings that arrived out of order and twice.
    `answer` returns None for a ping whose number jumps more than MAX_SEQ_JUMP ahead."""

    kind: int = ECHO_PEER
    epoch: int = field(default_factory=new_epoch)
    probes: dict[int, _ProbeState] = field(default_factory=dict)
    refused: int = 0  # pings refused, every probe (rate limit, jumps)

    def answer(self, ping: Ping, recv_mono_ns: int, recv_real_ns: int, send_mono_ns: int,
               send_real_ns: int) -> Pong | None:  # fmt: skip
        st = self.probes.pop(ping.epoch, None)
        if st is None:
            st = _ProbeState()
            if len(self.probes) >= MAX_PROBES:
                del self.probes[next(iter(self.probes))]  # the least recently heard
        self.probes[ping.epoch] = st  # (re)inserted: the most recently heard
        s = ping.seq
        if s > st.top + MAX_SEQ_JUMP:
            self.refused += 1
            return None
        if s > st.top:
            shift = s - st.top
            st.ack = ((st.ack >> shift) if shift < ACK_BITS else 0) | 1 << (ACK_BITS - 1)
            st.top = s
        else:
            k = s - st.top + ACK_BITS - 1
            if s == st.top or (k >= 0 and st.ack >> k & 1):
                st.duplicates += 1
            else:
                st.reordered += 1
                if k >= 0:
                    st.ack |= 1 << k
        sent_real = max(send_real_ns, recv_real_ns)
        pong = Pong(self.epoch, st.pongs, send_mono_ns, ping.epoch, self.kind, s,
                    ping.send_mono_ns, recv_mono_ns, recv_real_ns, sent_real, st.top,
                    min(st.reordered, _U32), min(st.duplicates, _U32),
                    min(self.refused, _U32), st.ack)  # fmt: skip
        st.pongs += 1
        return pong


class _Timer:
    """Runs each scheduled action at its monotonic time (sleeps, then spins the last 0.3 ms),
    in time order, on one thread."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._tie = itertools.count()
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="probe-echo-timer", daemon=True)
        self._thread.start()

    def at(self, due_s: float, action: Callable[[], None]) -> None:
        with self._cv:
            heapq.heappush(self._heap, (due_s, next(self._tie), action))
            self._cv.notify_all()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stop and (
                    not self._heap or self._heap[0][0] - time.monotonic() > 0.0003
                ):
                    wait = None if not self._heap else self._heap[0][0] - time.monotonic()
                    self._cv.wait(None if wait is None else max(0.0, wait - 0.0003))
                if self._stop:
                    return
                due, _, action = heapq.heappop(self._heap)
            while time.monotonic() < due:
                pass
            action()

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)


class Echo:
    """Answer the pings arriving on `key_in` with pongs on `key_out`, from the zenoh callback
    (at most MAX_PROBE_RATE_HZ a second; what fails validation is counted in `rejects`).

    `emulate`: answer as if the link were this channel profile (for trying the probe on one
    machine, or checking a measurement against a known link): each ping is taken when the
    profile's forward direction ("master_to_slave", seed rule of `ChannelProfile.build_link`
    with `seed`) delivers it, or never, and its pong leaves when the return direction
    ("slave_to_master") delivers it, or never; the pong's stamps are those of the moment the
    ping was taken, so that the return delay is on the wire. The emulated link starts (t = 0
    of the profile's outages) when the first ping arrives."""

    def __init__(
        self,
        session: Any,
        key_in: str,
        key_out: str,
        kind: int = ECHO_PEER,
        emulate: ChannelProfile | None = None,
        seed: int = 0,
    ) -> None:
        self.state = EchoState(kind)
        self.rejects = Rejects()
        self.answered = 0
        self._limit = RateLimit(MAX_PROBE_RATE_HZ)
        self._lock = threading.Lock()
        self._emulate, self._seed = emulate, seed
        self._links: tuple[Impairment, ...] | None = None
        self._timer: _Timer | None = None
        if emulate is not None:
            self._timer = _Timer()
        self._pub = declare_teleop_publisher(session, key_out)
        self._sub = session.declare_subscriber(key_in, self._on_ping)

    def _on_ping(self, sample: Any) -> None:
        recv_mono, recv_real = time.monotonic_ns(), time.time_ns()
        if len(sample.payload) != PING_SIZE:
            self.rejects.add(Reason.SIZE)
            return
        with self._lock:
            if not self._limit.allow(recv_mono * 1e-9):
                self.rejects.add(Reason.RATE)
                self.state.refused += 1
                return
            ping = decode_ping(sample.payload.to_bytes(), self.rejects)
            if ping is None:
                return
            if self._emulate is not None and self._timer is not None:
                if self._links is None:  # the emulated link starts at the first ping heard
                    self._links = tuple(
                        self._emulate.build_link(self._seed, d, origin_s=recv_mono * 1e-9)
                        for d in LINK_DIRECTIONS
                    )
                for t in self._links[0].deliveries(recv_mono * 1e-9):
                    self._timer.at(t, functools.partial(self._take, ping))
                return
            pong = self.state.answer(ping, recv_mono, recv_real, time.monotonic_ns(),
                                     time.time_ns())  # fmt: skip
            if pong is None:
                self.rejects.add(Reason.SEQ)
                return
            self.answered += 1
        self._pub.put(encode_pong(pong))

    def _take(self, ping: Ping) -> None:
        """Emulation: the ping arrives now; its pong goes out when the return link says."""
        assert self._links is not None and self._timer is not None
        now_mono, now_real = time.monotonic_ns(), time.time_ns()
        with self._lock:
            pong = self.state.answer(ping, now_mono, now_real, now_mono, now_real)
            if pong is None:
                self.rejects.add(Reason.SEQ)
                return
            self.answered += 1
            data = encode_pong(pong)
            for t in self._links[1].deliveries(now_mono * 1e-9):
                self._timer.at(t, functools.partial(self._pub.put, data))

    def close(self) -> None:
        if self._timer is not None:
            self._timer.close()
        self._sub.undeclare()
        self._pub.undeclare()
